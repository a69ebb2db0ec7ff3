"""``morse experiment cartpole`` end to end at a tiny budget: rows, the grid search's retraining of its best
point with every seed, the report, and skipping finished runs."""

from __future__ import annotations

import json

from morse.cli import main


def test_tiny_cartpole_experiment(tmp_path, capsys, clean_commit):
    args = ["experiment", "cartpole", "--seeds", "2", "--methods", "Constant", "MORSE", "Grid search"]
    args += ["--steps", "2000", "--grid", "0.5", "--workers", "1"]
    args += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert main(args) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["command"] == "morse " + " ".join(args).replace("Grid search", "'Grid search'")
    rows = {r["key"]: r for r in data["runs"]}
    point = {"task": 0.5, "survival": 0.5, "position": 0.5, "interference": 0.5}
    assert set(rows) == {
        "Constant/s0", "Constant/s1", "MORSE/s0", "MORSE/s1",
        "grid/0.5,0.5,0.5,0.5", "Grid search/s0", "Grid search/s1",
    }  # fmt: skip
    assert rows["grid/0.5,0.5,0.5,0.5"]["method"] == "grid-point"
    for s in (0, 1):  # the best grid point, retrained under every seed, never updated
        assert rows[f"Grid search/s{s}"]["final_weights"] == point
    assert rows["Constant/s0"]["final_weights"] != rows["Constant/s1"]["final_weights"]  # random per seed
    assert all(r["env_steps"] == 2000 and 0.0 <= r["success_rate"] <= 1.0 for r in rows.values())
    assert data["grid"]["points"] == 1 and data["grid"]["env_steps_total"] == 2000
    summary = {s["method"]: s for s in data["summary"]}
    assert set(summary) == {"Constant", "MORSE", "Grid search"}
    assert all(s["n"] == 2 and len(s["ci95"]) == 2 for s in summary.values())
    table = (tmp_path / "out" / "table.md").read_text()
    assert "1 constant-weight point (" in table and data["command"] in table
    assert f"Provenance: commit(s) `{clean_commit[:12]}`; code hash(es) `{data['code_hash']}`." in table
    assert "success of Gradient minus" not in table  # no Gradient runs: no Gradient - Constant table
    paired = table.split("success of MORSE minus")[1]
    assert "| cartpole-mo | - | Grid search |" in paired and "| MORSE |" not in paired
    d = rows["MORSE/s0"]["success_rate"] - rows["Constant/s0"]["success_rate"]
    d = (d + rows["MORSE/s1"]["success_rate"] - rows["Constant/s1"]["success_rate"]) / 2
    assert f"| cartpole-mo | - | Constant | {d:+.3f} |" in table  # paired by seed: mean of the differences
    assert "deterministic policy" in table
    assert (tmp_path / "out" / "success_curves.png").stat().st_size > 0
    capsys.readouterr()

    assert main(args) == 0
    assert json.loads((tmp_path / "out" / "results.json").read_text())["runs"] == data["runs"]


def test_cartpole_experiment_set_overrides(tmp_path, capsys, clean_commit):
    """``--set`` reaches every run's config, is recorded per row and in the report, and a finished run under
    other settings is trained again; an unknown key is refused by name."""
    base = ["experiment", "cartpole", "--seeds", "1", "--methods", "Gradient", "--steps", "2000"]
    base += ["--workers", "1", "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    setting = ["--set", "hyper_estimator=unroll", "unroll_steps=1"]
    assert main(base + setting) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    (row,) = data["runs"]
    assert row["overrides"] == {"hyper_estimator": "unroll", "unroll_steps": 1}
    assert data["overrides"] == row["overrides"]
    config = json.loads((tmp_path / "runs" / "Gradient_s0" / "config.json").read_text())
    assert config["hyper_estimator"] == "unroll" and config["unroll_steps"] == 1
    table = (tmp_path / "out" / "table.md").read_text()
    assert '`hyper_estimator="unroll"`, `unroll_steps=1`' in table
    capsys.readouterr()

    assert main(base) == 0  # the default estimator: a different run, trained again into the same row
    out = capsys.readouterr().out
    assert "0 runs already finished, 1 to go" in out
    (row,) = json.loads((tmp_path / "out" / "results.json").read_text())["runs"]
    assert row["overrides"] == {}
    assert "Settings on top of" not in (tmp_path / "out" / "table.md").read_text()

    assert main([*base, "--set", "no_such_field=1"]) == 2
    assert "no_such_field" in capsys.readouterr().err


def test_the_report_reads_the_settings_from_the_rows():
    """Runs kept from an earlier invocation under other ``--set`` fields are named by method, not hidden
    behind the last command's settings."""
    from morse.benchmarks.cartpole import _overrides_line

    plain = {"method": "MORSE", "overrides": {}}
    unroll = {"method": "Gradient", "overrides": {"hyper_estimator": "unroll", "unroll_steps": 1}}
    assert _overrides_line([plain, {"method": "Constant"}, {"method": "x", "error": "boom"}]) == []
    assert _overrides_line([unroll]) == [
        "", 'Settings on top of the task\'s defaults (`--set`): `hyper_estimator="unroll"`, `unroll_steps=1`.'
    ]  # fmt: skip
    assert _overrides_line([unroll, plain])[1] == (
        "Settings on top of the task's defaults (`--set`), by run: "
        'Gradient: `hyper_estimator="unroll"`, `unroll_steps=1`; MORSE: none.'
    )
