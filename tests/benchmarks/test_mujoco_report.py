"""The MuJoCo experiment report: table, success curves, weight PCA and success landscape from results rows."""

from __future__ import annotations

import json

import numpy as np

from morse.benchmarks.experiment import summarize_by
from morse.benchmarks.mujoco import write_report


def _run(method, seed, rng, jump_at=None):
    curve, w = [], rng.uniform(-1, 1, 4)
    for e in range(24):
        if e == jump_at:
            w = rng.uniform(-1, 1, 4)
        w = np.clip(w + rng.normal(0, 0.05, 4), -1, 1)
        curve.append(
            [
                16384 * (e + 1),
                float(rng.uniform()),
                float(rng.uniform()),
                w.tolist(),
                "jump" if e == jump_at else None,
            ]
        )
    return {
        "key": f"hopper/hard/{method}/s{seed}",
        "method": method,
        "seed": seed,
        "env": "hopper",
        "level": "hard",
        "success_rate": float(rng.uniform()),
        "curve": curve,
    }


def test_report_writes_table_and_figures(tmp_path):
    rng = np.random.default_rng(0)
    runs = [_run("MORSE", s, rng, jump_at=11) for s in range(2)] + [
        _run("Gradient", s, rng) for s in range(2)
    ]
    data = {
        "command": "test",
        "commit": "abc",
        "runs": runs,
        "summary": summarize_by(["env", "level", "method"])(runs),
    }
    write_report(data, tmp_path, "morse experiment mujoco --report-only")
    table = (tmp_path / "table.md").read_text()
    assert table.startswith("# hopper (PPO inner loop)\n")  # titled by its envs, not by one family
    assert "| hopper | hard | MORSE |" in table and "| hopper | hard | Gradient |" in table
    landing_file = json.loads((tmp_path / "landing.json").read_text())
    assert landing_file["command"] == "morse experiment mujoco --report-only" and landing_file["commit"]
    landing = landing_file["groups"]
    assert [g["method"] for g in landing] == ["MORSE"]  # Gradient never jumps: no landing row
    assert "| hopper | hard | MORSE | " in table.split("Landing:")[1]
    paired = json.loads((tmp_path / "paired.json").read_text())["groups"]
    assert [(g["method"], g["n"]) for g in paired] == [("Gradient", 2)]
    assert "| hopper | hard | Gradient | " in table.split("Paired by seed")[1]
    speed = json.loads((tmp_path / "speed.json").read_text())["groups"]
    assert [(g["method"], g["n"], "paired" in g) for g in speed] == [
        ("Gradient", 2, True),
        ("MORSE", 2, False),
    ]
    assert "| hopper | hard | Gradient | " in table.split("first reached 80%")[1]
    for name in ("success_hopper_hard.png", "weights_pca_hopper_hard.png", "landscape_hopper_hard.png"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_report_only_rewrites_from_results_and_names_a_missing_file(tmp_path, capsys):
    from morse.cli import main
    from morse.utils.io import atomic_write_json

    rng = np.random.default_rng(1)
    runs = [_run("MORSE", s, rng, jump_at=11) for s in range(2)]
    data = {
        "command": "t",
        "commit": "abc",
        "runs": runs,
        "summary": summarize_by(["env", "level", "method"])(runs),
    }
    atomic_write_json(tmp_path / "results.json", data)
    assert main(["experiment", "mujoco", "--report-only", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "landing.json").is_file() and "| hopper | hard | MORSE |" in capsys.readouterr().out
    missing = tmp_path / "nothing"
    assert main(["experiment", "mujoco", "--report-only", "--out", str(missing)]) == 2
    assert str(missing / "results.json") in capsys.readouterr().err


def test_report_refuses_dirty_or_mixed_rows_unless_allowed(tmp_path, capsys):
    from morse.cli import main
    from morse.utils.io import atomic_write_json

    rng = np.random.default_rng(2)
    runs = [_run("MORSE", s, rng) | {"commit": "c1", "code_hash": "aaaaaaaaaaaa"} for s in range(2)]
    runs[1]["commit"] = "c1-dirty"
    runs += [_run("Gradient", 0, rng) | {"commit": "c1", "code_hash": "bbbbbbbbbbbb"}]
    summary = summarize_by(["env", "level", "method"])(runs)
    atomic_write_json(tmp_path / "results.json", {"command": "t", "runs": runs, "summary": summary})
    assert main(["experiment", "mujoco", "--report-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert (
        str(tmp_path / "results.json") in err
        and "uncommitted code (commit c1-dirty): hopper/hard/MORSE/s1" in err
    )
    assert (
        "several code hashes: aaaaaaaaaaaa (2: " in err and "bbbbbbbbbbbb (1: hopper/hard/Gradient/s0)" in err
    )
    assert not (tmp_path / "table.md").exists()
    assert main(["experiment", "mujoco", "--report-only", "--allow-mixed", "--out", str(tmp_path)]) == 0
    assert "**Mixed provenance (--allow-mixed)" in (tmp_path / "table.md").read_text()
    assert json.loads((tmp_path / "paired.json").read_text())["rows"]["mixed"] is True


def test_skip_rates_per_cell():
    from morse.benchmarks.mujoco import skip_rates

    runs = [{"outer_steps": 100, "neumann_skips": 1}, {"outer_steps": 50, "neumann_skips": 5}]
    assert skip_rates(runs) == "6/150 (4.0 %), worst run 10.0 %"
    assert skip_rates([{"outer_steps": 0}]) == "-"


def test_report_pairs_gradient_with_constant_by_seed(tmp_path):
    rng = np.random.default_rng(1)
    runs = [_run(m, s, rng) for m in ("Gradient", "Constant") for s in range(3)]
    for r in runs:
        r["success_rate"] = float(r["method"] == "Gradient" or r["seed"] == 0)  # Constant wins only seed 0
    data = {
        "command": "t",
        "commit": "abc",
        "runs": runs,
        "summary": summarize_by(["env", "level", "method"])(runs),
    }
    write_report(data, tmp_path, "morse experiment mujoco --report-only")
    rows = json.loads((tmp_path / "paired.json").read_text())["gradient_vs_constant"]
    assert [(r["reference"], r["method"], r["n"], r["wins"], r["ties"]) for r in rows] == [
        ("Gradient", "Constant", 3, 2, 1)
    ]
    assert rows[0]["diff"] == 2 / 3
    assert "success of Gradient minus the method's" in (tmp_path / "table.md").read_text()
