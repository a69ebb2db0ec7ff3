"""``morse experiment compare``: pairing two results files by (env, level, method, seed)."""

from __future__ import annotations

import json

import pytest

from morse.benchmarks.compare import compare_runs
from morse.cli import main


def row(seed: int, success: float, curve: list, method: str = "MORSE", **kw) -> dict:
    return {"env": "hopper", "level": "hard", "method": method, "seed": seed, "success_rate": success,
            "curve": curve, "jumps": 1, "overrides": kw.pop("overrides", {}), **kw}  # fmt: skip


def write(path, runs) -> str:
    path.write_text(json.dumps({"command": "c", "commit": "x", "runs": runs}))
    return str(path)


def curve(n: int, tail: float = 0.0) -> list:
    return [[i, 0.1 * i, 0.1 * i, [0.0], None] for i in range(n)] + [[n, tail, tail, [0.0], None]]


def test_pairs_shared_seeds_and_finds_where_runs_part(tmp_path, capsys):
    base = write(
        tmp_path / "b.json", [row(0, 0.5, curve(3, 0.2)), row(1, 1.0, curve(3, 0.9)), row(2, 0.0, [])]
    )
    new = write(
        tmp_path / "n.json",
        [
            row(0, 0.9, curve(3, 0.7), overrides={"freeze_at_success": 0.9}),  # parts at row 3
            row(1, 1.0, curve(3, 0.9)),  # identical
            row(5, 1.0, curve(2)),  # no baseline: left out
            {"method": "MORSE", "env": "hopper", "level": "hard", "seed": 2, "error": "boom"},  # crashed
        ],
    )
    assert main(["experiment", "compare", "--base", base, "--new", new, "--out", str(tmp_path / "out")]) == 0
    data = json.loads((tmp_path / "out" / "compare.json").read_text())
    seeds = {s["seed"]: s for s in data["seeds"]}
    assert set(seeds) == {0, 1}
    assert seeds[0]["diff"] == pytest.approx(0.4) and seeds[0]["same_until"] == 3
    assert seeds[1]["diff"] == 0.0 and seeds[1]["same_until"] == seeds[1]["curve_rows"] == 4
    (g,) = data["groups"]
    assert (g["n"], g["wins"], g["ties"], g["losses"]) == (2, 1, 1, 0)
    assert g["diff"] == pytest.approx(0.2) and g["ci95"][0] <= 0.2 <= g["ci95"][1]
    md = (tmp_path / "out" / "compare.md").read_text()
    assert (
        "| hopper | hard | MORSE | 0 | 0.50 | 0.90 | +0.40 | 3 / 4 | 1, 1 | - | freeze_at_success: 0.9 |"
        in md
    )
    assert data["command"].startswith("morse experiment compare --base ")


def test_nothing_shared_or_not_a_results_file_is_refused(tmp_path, capsys):
    base = write(tmp_path / "b.json", [row(0, 0.5, [])])
    other = write(tmp_path / "n.json", [row(0, 0.5, [], method="Gradient")])
    assert main(["experiment", "compare", "--base", base, "--new", other, "--out", str(tmp_path)]) == 2
    assert "share no (env, level, method, seed)" in capsys.readouterr().err
    (tmp_path / "x.json").write_text(json.dumps({"groups": []}))
    assert (
        main(["experiment", "compare", "--base", base, "--new", str(tmp_path / "x.json"), "--out", "o"]) == 2
    )
    assert "x.json has no 'runs' list" in capsys.readouterr().err
    assert (
        main(["experiment", "compare", "--base", base, "--new", str(tmp_path / "nope.json"), "--out", "o"])
        == 2
    )
    assert "no results file" in capsys.readouterr().err
    dup = write(tmp_path / "d.json", [row(0, 0.5, []), row(0, 0.6, [])])
    assert main(["experiment", "compare", "--base", base, "--new", dup, "--out", str(tmp_path)]) == 2
    assert "two rows for hopper/hard/MORSE/0" in capsys.readouterr().err


def test_compare_runs_is_a_pure_function():
    b = {("e", "l", "m", 0): row(0, 0.2, [])}
    assert compare_runs(b, b)["groups"][0]["diff"] == 0.0
