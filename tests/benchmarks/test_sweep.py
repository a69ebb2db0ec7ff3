"""The Optuna sweep over constant weights: resumable, reproducible, and its steps-to-target bookkeeping."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("optuna")
pytest.importorskip("mujoco")

from morse.benchmarks.sweep import run_sweep


def _args(tmp_path, trials):
    return {
        "env": "hopper",
        "level": "hard",
        "trials": trials,
        "trial_steps": 40,
        "startup_trials": 1,
        "target": 0.8,
        "runs_dir": str(tmp_path / "runs"),
        "overrides": {"n_envs": 2, "n_steps": 20, "eval_episodes": 2},
        "command": "test",
    }


def test_sweep_resumes_to_the_same_result(tmp_path):
    full = run_sweep(_args(tmp_path / "a", 3), seed=1)
    assert len(full["trials"]) == 3
    assert full["cumulative_env_steps"] == [40, 80, 120]
    for t in full["trials"]:
        assert set(t["weights"]) == {"task", "survival", "forward", "ctrl"}
        assert all(-1.0 <= v <= 1.0 for v in t["weights"].values())
    # Interrupt after two trials: the third is suggested after replaying the first two through TPE.
    part = run_sweep(_args(tmp_path / "b", 2), seed=1)
    resumed = run_sweep(_args(tmp_path / "b", 3), seed=1)
    assert [t["weights"] for t in part["trials"]] == [t["weights"] for t in full["trials"][:2]]
    assert json.dumps(resumed["trials"]) == json.dumps(full["trials"])


def test_a_tampered_state_file_is_refused(tmp_path):
    args = _args(tmp_path, 1)
    run_sweep(args, seed=0)
    state = tmp_path / "runs" / "hopper_hard_s0" / "sweep_state.json"
    data = json.loads(state.read_text())
    data["trials"][0]["weights"]["forward"] = 0.123
    state.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="does not replay"):
        run_sweep({**args, "trials": 2}, seed=0)


def test_cli_writes_results_and_table(tmp_path):
    from morse.cli import main

    argv = ["experiment", "sweep", "--seeds", "1", "--trials", "2", "--trial-steps", "40", "--workers", "1"]
    argv += ["--startup-trials", "1", "--out", str(tmp_path / "out"), "--runs-dir", str(tmp_path / "runs")]
    argv += ["--compare", str(tmp_path / "none.json"), "--set", "n_envs=2", "n_steps=20", "eval_episodes=2"]
    assert main(argv) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [s["trials"] for s in data["summary"]] == [1, 2]
    assert {"mean", "std", "ci95", "n", "env_steps"} <= set(data["summary"][0])
    assert data["runs"][0]["settings"]["overrides"] == {"n_envs": 2, "n_steps": 20, "eval_episodes": 2}
    assert data["runs"][0]["code_hash"] == data["code_hash"] and data["versions"]["mujoco"]
    table = (tmp_path / "out" / "table.md").read_text()
    assert "Optuna TPE" in table and "| hopper | hard | 2 | 80 |" in table
    # A second call finds the sweep finished and runs nothing.
    assert main(argv) == 0


def test_comparison_lists_the_other_budgets_that_the_paired_tables_leave_out():
    from morse.benchmarks.sweep_report import LABEL, _comparison

    def sweep(steps):
        return {
            "key": "hopper/hard/s0",
            "env": "hopper",
            "level": "hard",
            "seed": 0,
            "steps_to_target": 300,
            "cumulative_env_steps": [steps // 2, steps],
            "best_success": 1.0,
            "trials": [{"curve": [[steps // 2, 0.5]]}, {"curve": [[steps // 2, 0.9]]}],
        }

    def row(seed, steps, curve):
        return {
            "env": "hopper",
            "level": "hard",
            "method": "MORSE",
            "seed": seed,
            "env_steps": steps,
            "curve": curve,
        }

    others = [
        row(0, 1_000_000, [[500_000, 0.1], [1_000_000, 0.5]]),
        row(0, 2_000_000, [[500_000, 0.1], [1_500_000, 0.9], [2_000_000, 0.95]]),
        {
            "env": "halfcheetah",
            "level": "hard",
            "method": "MORSE",
            "seed": 0,
            "env_steps": 1,
            "curve": [[1, 1.0]],
        },
    ]
    # One sweep budget (2.0M): the runs at it are paired elsewhere; the 1.0M run is listed here.
    lines = _comparison({"target": 0.8, "runs": [sweep(2_000_000)]}, others)
    assert "| hopper | hard | MORSE, 1.0M steps | 0/1 | - |" in lines
    assert not any("2.0M" in line or LABEL in line or "halfcheetah" in line for line in lines)
    # Every other run at the sweeps' budget: nothing left to list.
    assert _comparison({"target": 0.8, "runs": [sweep(1_000_000)]}, others[:1]) == []
    # Sweeps of two budgets are not paired: every group is listed, the sweeps' too.
    lines = _comparison({"target": 0.8, "runs": [sweep(2_000_000), sweep(1_000_000)]}, others)
    assert f"| hopper | hard | {LABEL} | 2/2 | 300, 300 |" in lines
    assert "| hopper | hard | MORSE, 2.0M steps | 1/1 | 1,500,000 |" in lines


def test_a_sweep_of_other_code_is_not_resumed(tmp_path):
    from morse.utils.provenance import code_hash

    args = _args(tmp_path, 1)
    row = run_sweep(args, seed=0)
    assert row["trials"][0]["code_hash"] == code_hash()
    state = tmp_path / "runs" / "hopper_hard_s0" / "sweep_state.json"
    data = json.loads(state.read_text())
    data["trials"][0]["code_hash"] = "0123456789ab"
    state.write_text(json.dumps(data))
    with pytest.raises(
        ValueError, match=rf"trial 0 was made by code_hash 0123456789ab, this code is {code_hash()}"
    ):
        run_sweep({**args, "trials": 2}, seed=0)


def test_the_report_pairs_the_sweep_with_morse_at_its_budget(tmp_path):
    from morse.benchmarks.sweep_report import LABEL, write_report

    tpe = {
        "key": "hopper/hard/s0", "env": "hopper", "level": "hard", "seed": 0, "best_success": 0.5,
        "cumulative_env_steps": [1_000_000, 2_000_000], "steps_to_target": 1_500_000,
        "command": "c", "commit": "k", "code_hash": "h",
        "trials": [{"curve": [[1_000_000, 0.1]]}, {"curve": [[500_000, 0.8], [1_000_000, 1.0]]}],
    }  # fmt: skip
    data = {"target": 0.8, "runs": [tpe], "summary": []}
    morse = {"env": "hopper", "level": "hard", "method": "MORSE", "seed": 0, "env_steps": 2_015_232,
             "success_rate": 1.0, "curve": [[300_000, 0.9], [2_015_232, 1.0]]}  # fmt: skip
    write_report(data, tmp_path, [morse])
    table = (tmp_path / "table.md").read_text()
    # Success MORSE - TPE = +0.5 on the one seed; TPE's crossing at 1.5M against MORSE's 0.3M.
    assert f"| hopper | hard | {LABEL}, 2.0M steps | +0.500 | [+0.500, +0.500] | 1 | 1 / 0 / 0 |" in table
    assert f"| hopper | hard | {LABEL}, 2.0M steps | 1/1 | 1.50 |" in table
