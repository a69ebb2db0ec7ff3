"""``morse experiment collect``: one env per results file into one report, the targets table computed from
the rows, and the refusals (two budgets for one env, an env taken twice, a seed twice, a missing file)."""

from __future__ import annotations

import json

import pytest

from morse.benchmarks.collect import collect
from morse.cli import main


def _row(env, level, method, seed, success, steps=1000):
    return {
        "key": f"{env}/{level}/{method}/s{seed}",
        "env": env,
        "level": level,
        "method": method,
        "seed": seed,
        "success_rate": success,
        "env_steps": steps,
        "final_weights": {"task": 1.0},
        "commit": "abc1234def",
    }


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"command": "x", "commit": "y", "runs": rows, "summary": []}))
    return str(path)


def test_collect_writes_one_report_with_the_targets(tmp_path):
    hop = [_row("hopper", "hard", "Oracle", s, 1.0, 2000) for s in range(3)]
    hop += [_row("hopper", "hard", "MORSE", s, v, 2000) for s, v in enumerate([1.0, 0.8, 0.9])]
    hop += [_row("hopper", "hard", "Gradient", s, v, 2000) for s, v in enumerate([0.0, 1.0, 0.0])]
    hop += [
        _row("hopper", "easy", m, s, v, 2000)
        for m, v in (("Gradient", 1.0), ("MORSE", 0.5))
        for s in range(3)
    ]
    hop += [_row("hopper", "hard", "wo/ Reset Policy", s, 0.2, 2000) for s in range(3)]
    hop += [_row("halfcheetah", "hard", "MORSE", 0, 1.0, 5000)]  # another budget in this file: not taken
    a = _write(tmp_path / "a" / "results.json", hop)
    b = _write(tmp_path / "b" / "results.json", [_row("walker2d", "hard", "MORSE", 0, 0.5)])
    out = tmp_path / "out"
    args = ["experiment", "collect", "--take", a, "hopper", "--take", b, "walker2d", "--out", str(out)]
    assert main(args) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["command"] == "morse " + " ".join(args) and data["budgets"] == {
        "hopper": 2000,
        "walker2d": 1000,
    }
    assert {r["env"] for r in data["runs"]} == {"hopper", "walker2d"} and len(data["runs"]) == 19
    cell = {(s["env"], s["level"], s["method"]): s for s in data["summary"]}
    assert (
        cell[("hopper", "hard", "MORSE")]["mean"] == pytest.approx(0.9)
        and cell[("hopper", "hard", "MORSE")]["n"] == 3
    )
    md = (out / "headline.md").read_text()
    assert "| hopper | hard | 2000 | 1.000 [1.000, 1.000] (3) | 0.333" in md
    # MORSE / Oracle 0.9 (met); MORSE - Gradient paired +0.567; easy -> hard changes; 1 of 1 ablation below
    assert "| hopper | 0.90 (met) | +0.567 [" in md
    assert "| 1.000 -> 0.333 | 0.500 -> 0.900 | 1 / 1, 1 / 1 |" in md
    assert "| walker2d | - | - | - | - | - |" in md
    assert (out / "table.md").is_file() and (out / "paired.json").is_file()


def test_collect_refuses_ambiguous_input(tmp_path):
    two = _write(
        tmp_path / "two.json",
        [_row("hopper", "hard", "MORSE", 0, 1.0, 1000), _row("hopper", "hard", "MORSE", 1, 1.0, 2000)],
    )
    with pytest.raises(ValueError, match=r"two.json hopper: rows at 2 budgets \[1000, 2000\]; need one"):
        collect([(two, "hopper")])
    one = _write(tmp_path / "one.json", [_row("hopper", "hard", "MORSE", 0, 1.0)])
    with pytest.raises(ValueError, match="env 'hopper' taken twice"):
        collect([(one, "hopper"), (one, "hopper")])
    dup = _write(tmp_path / "dup.json", [_row("hopper", "hard", "MORSE", 0, 1.0)] * 2)
    with pytest.raises(ValueError, match="two rows for hopper/hard/MORSE/0"):
        collect([(dup, "hopper")])
    with pytest.raises(ValueError, match="no finished rows of env 'walker2d'"):
        collect([(one, "walker2d")])
    with pytest.raises(FileNotFoundError, match="no results file"):
        collect([(str(tmp_path / "nope.json"), "hopper")])


def test_collect_refuses_dirty_and_mixed_rows_unless_allowed(tmp_path):
    clean = [_row("hopper", "hard", "MORSE", s, 1.0) | {"code_hash": "aaaaaaaaaaaa"} for s in range(2)]
    dirty = _write(tmp_path / "d" / "results.json", [clean[0], clean[1] | {"commit": "abc1234def-dirty"}])
    with pytest.raises(ValueError) as info:
        collect([(dirty, "hopper")])
    msg = str(info.value)
    assert "uncommitted code (commit abc1234def-dirty)" in msg and f"{dirty}: hopper/hard/MORSE/s1" in msg
    a = _write(tmp_path / "a" / "results.json", clean)
    b = _write(
        tmp_path / "b" / "results.json",
        [_row("walker2d", "hard", "MORSE", 0, 0.5) | {"code_hash": "bbbbbbbbbbbb"}],
    )
    with pytest.raises(ValueError) as info:
        collect([(a, "hopper"), (b, "walker2d")])
    msg = str(info.value)
    assert "several code hashes: aaaaaaaaaaaa (2: " in msg and f"bbbbbbbbbbbb (1: {b}: walker2d/hard" in msg
    # Rows from before code hashes: their commits must agree.
    old = _write(
        tmp_path / "o" / "results.json", [_row("walker2d", "hard", "MORSE", 0, 0.5) | {"commit": "f00"}]
    )
    with pytest.raises(ValueError, match=r"several commits \(1 without a code hash"):
        collect([(a, "hopper"), (old, "walker2d")])
    out = tmp_path / "out"
    args = ["experiment", "collect", "--take", a, "hopper", "--take", b, "walker2d", "--out", str(out)]
    assert main(args) == 2  # refused, nothing written
    assert not (out / "results.json").exists()
    assert main([*args, "--allow-mixed"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["provenance"]["mixed"] and data["provenance"]["code_hashes"] == [
        "aaaaaaaaaaaa",
        "bbbbbbbbbbbb",
    ]
    assert [s["code_hashes"] for s in data["sources"]] == [["aaaaaaaaaaaa"], ["bbbbbbbbbbbb"]]
    assert "**Mixed provenance (--allow-mixed): not a headline table**" in (out / "headline.md").read_text()
    assert "**Mixed provenance" in (out / "table.md").read_text()


def test_collect_of_one_code_states_it(tmp_path):
    rows = [_row("hopper", "hard", "MORSE", s, 1.0) | {"code_hash": "aaaaaaaaaaaa"} for s in range(2)]
    a = _write(tmp_path / "a" / "results.json", rows)
    out = tmp_path / "out"
    assert main(["experiment", "collect", "--take", a, "hopper", "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["code_hash"] and not data["provenance"]["mixed"] and data["versions"] is None  # not in file
    md = (out / "headline.md").read_text()
    assert "Provenance: commit(s) `abc1234def`; code hash(es) `aaaaaaaaaaaa`." in md
    assert "code hashes aaaaaaaaaaaa" in md


def test_collect_takes_a_subset_of_methods_and_levels(tmp_path):
    """``--methods`` / ``--levels`` keep only those rows (a comparison drawn from an experiment's file); a
    filter that leaves an env without rows is refused by name."""
    rows = [
        _row("hopper", lv, m, s, 1.0)
        for lv in ("easy", "hard")
        for m in ("MORSE", "Gradient")
        for s in (0, 1)
    ]
    rows += [_row("hopper", "hard", "MORSE (BO sampler)", s, 0.5) for s in (0, 1)]
    a = _write(tmp_path / "a" / "results.json", rows)
    out = tmp_path / "out"
    args = ["experiment", "collect", "--take", a, "hopper", "--out", str(out)]
    assert main([*args, "--methods", "MORSE", "MORSE (BO sampler)", "--levels", "hard"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert sorted((r["level"], r["method"]) for r in data["runs"]) == [
        ("hard", "MORSE"), ("hard", "MORSE"), ("hard", "MORSE (BO sampler)"), ("hard", "MORSE (BO sampler)")
    ]  # fmt: skip
    md = (out / "headline.md").read_text()
    assert md.startswith("# hopper: one budget per env (hard; MORSE, MORSE (BO sampler))")
    assert "| hopper | hard | MORSE (BO sampler) | +0.500 |" in (out / "table.md").read_text()
    with pytest.raises(ValueError, match="no finished rows of env 'hopper' with methods \\['Oracle'\\]"):
        collect([(a, "hopper")], methods=["Oracle"])
