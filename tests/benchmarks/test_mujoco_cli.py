"""``morse experiment mujoco`` end to end at a tiny budget: the results schema of issue 4, the Oracle alias,
the report files, skipping finished runs, and the command recorded from the arguments actually parsed."""

from __future__ import annotations

import json

import pytest

from morse.cli import main

pytest.importorskip("mujoco")

TINY = ["--steps", "400", "--workers", "1", "--set", "n_envs=2", "n_steps=100", "eval_episodes=2"]


def test_tiny_experiment_writes_the_results_schema_and_skips_finished_runs(tmp_path, capsys, clean_commit):
    from morse.utils.provenance import code_hash

    args = ["experiment", "mujoco", "--env", "hopper", "--level", "hard", "--methods", "Oracle", "MORSE"]
    args += ["--seeds", "1", *TINY, "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert main(args) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["command"] == "morse " + " ".join(args)
    assert data["commit"] == clean_commit and data["code_hash"] == code_hash() and data["versions"]["mujoco"]
    rows = {r["key"]: r for r in data["runs"]}
    assert set(rows) == {"hopper/easy/Oracle/s0", "hopper/hard/Oracle/s0", "hopper/hard/MORSE/s0"}
    for r in rows.values():
        assert r["env"] == "hopper" and r["seed"] == 0 and r["env_steps"] == 400
        assert 0.0 <= r["success_rate"] <= 1.0
        assert set(r["final_weights"]) == {"task", "survival", "forward", "ctrl"}
        assert r["overrides"] == {"n_envs": 2, "n_steps": 100, "eval_episodes": 2}
        assert r["commit"] == clean_commit and r["code_hash"] == code_hash()
    oracle_hard, oracle_easy = rows["hopper/hard/Oracle/s0"], rows["hopper/easy/Oracle/s0"]
    assert oracle_hard["level"] == "hard" and oracle_easy["level"] == "easy"  # run once, reported at both
    assert oracle_hard["success_rate"] == oracle_easy["success_rate"]
    assert (
        rows["hopper/hard/MORSE/s0"]["level"] == "hard" and rows["hopper/hard/MORSE/s0"]["method"] == "MORSE"
    )
    summary = {(s["env"], s["level"], s["method"]): s for s in data["summary"]}
    assert set(summary) == {
        ("hopper", "easy", "Oracle"),
        ("hopper", "hard", "Oracle"),
        ("hopper", "hard", "MORSE"),
    }
    assert all(set(s) >= {"mean", "std", "ci95", "n"} and s["n"] == 1 for s in summary.values())
    for name in (
        "table.md",
        "landing.json",
        "paired.json",
        "success_hopper_hard.png",
        "landscape_hopper_hard.png",
    ):
        assert (tmp_path / "out" / name).stat().st_size > 0
    capsys.readouterr()

    assert main(args) == 0  # everything finished: nothing is run again
    assert "2 runs already finished, 0 to go" in capsys.readouterr().out
    again = json.loads((tmp_path / "out" / "results.json").read_text())
    assert again["runs"] == data["runs"]


def test_an_unknown_override_is_refused_before_anything_runs(tmp_path, capsys):
    args = ["experiment", "mujoco", "--env", "hopper", "--seeds", "1", "--set", "explor_every=10"]
    assert main([*args, "--out", str(tmp_path / "out"), "--runs-dir", str(tmp_path / "runs")]) == 2
    assert "unknown config keys ['explor_every']" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()


def test_uncommitted_code_is_refused_before_anything_runs(tmp_path, capsys, monkeypatch):
    from morse.utils import provenance

    monkeypatch.setattr(provenance, "git_commit", lambda *a, **k: "f00-dirty")
    args = ["experiment", "mujoco", "--env", "hopper", "--methods", "Gradient", "--seeds", "1", *TINY]
    args += ["--out", str(tmp_path / "out"), "--runs-dir", str(tmp_path / "runs")]
    assert main(args) == 2
    assert "uncommitted code (commit f00-dirty)" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_seed_list_runs_exactly_those_seeds(tmp_path, capsys, clean_commit):
    args = ["experiment", "mujoco", "--env", "hopper", "--methods", "Gradient", "--seed-list", "2", *TINY]
    assert main([*args, "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["key"] for r in data["runs"]] == ["hopper/hard/Gradient/s2"]
    bad = [
        *args[: -len(TINY)],
        "--seed-list",
        "-1",
        "--out",
        str(tmp_path / "o2"),
        "--runs-dir",
        str(tmp_path),
    ]
    assert main(bad) == 2
    assert "--seed-list: seeds must be >= 0, got [-1]" in capsys.readouterr().err


def test_calibrate_writes_both_thresholds_per_env(tmp_path):
    """App. A.2 protocol at a tiny budget: one Oracle per env and held-out seed (each in its own worker),
    both the table's and the recalibrated thresholds with the Oracle's measured success, in the order of
    ``--env``."""
    args = ["experiment", "mujoco", "--calibrate", "--env", "hopper", "halfcheetah", "--workers", "2"]
    args += ["--calibration-steps", "32768", "--calibration-every", "16384", "--calibration-seeds", "100"]
    args += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path)]
    assert main(args) == 0
    data = json.loads((tmp_path / "calibration.json").read_text())
    assert data["command"] == "morse " + " ".join(args) and data["commit"]
    assert [e["env"] for e in data["envs"]] == ["hopper", "halfcheetah"]
    for e in data["envs"]:
        assert e["seeds"] == [100] and [s["seed"] for s in e["per_seed"]] == [100]
        assert e["steps"] >= 16384 and e["episodes"] >= 320 and 0.0 <= e["survival_rate"] <= 1.0
        rec = e["recalibrated"]
        assert 0.0 <= rec["oracle_success"] <= 1.0 and isinstance(rec["ctrl_vacuous"], bool)
        assert e["deterministic"] is True
        assert [c["steps"] for c in e["per_seed"][0]["curve"]] == [16384, 32768]
        assert rec["ctrl"] <= e["action_dim_max_sq"]
        assert e["budget"] is None if e["steps_to_80"] is None else e["budget"] % 500_000 == 0
        if e["steps_to_80"] is not None:
            assert (
                e["epochs_to_80"] * e["epoch_steps"]
                >= e["steps_to_80"]
                > (e["epochs_to_80"] - 1) * e["epoch_steps"]
            )
    assert data["envs"][0]["recalibrated"]["x_final"] == 0.8  # Hopper keeps the paper's x threshold
    # A longer calibration reuses the kept policies and trains only the steps beyond them; a second seed
    # joins the pool.
    kept = tmp_path / "runs" / "calibrate_hopper_s100" / "policy_16384.pt"
    before = kept.stat().st_mtime_ns
    longer = ["experiment", "mujoco", "--calibrate", "--env", "hopper", "--calibration-steps", "49152"]
    longer += ["--calibration-every", "16384", "--calibration-seeds", "100", "101"]
    longer += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path)]
    assert main(longer) == 0
    merged = json.loads((tmp_path / "calibration.json").read_text())
    entry = {e["env"]: e for e in merged["envs"]}
    hop = entry["hopper"]
    assert hop["seeds"] == [100, 101] and hop["episodes"] == 2 * data["envs"][0]["episodes"]
    assert [r["seed"] for r in hop["leave_one_out"]] == [100, 101] and data["envs"][0]["leave_one_out"] == []
    assert [[c["steps"] for c in s["curve"]] for s in hop["per_seed"]] == [[16384, 32768, 49152]] * 2
    assert kept.stat().st_mtime_ns == before
    assert entry["halfcheetah"] == data["envs"][1]  # the other env of the same code is kept
    assert merged["commands"] == [data["command"], "morse " + " ".join(longer)]


def test_the_isaac_experiment_runs_the_quadcopter_and_writes_its_report(tmp_path, capsys, clean_commit):
    args = ["experiment", "isaac", "--level", "hard", "--methods", "Oracle", "MORSE", "--seeds", "1"]
    args += ["--steps", "2400", "--workers", "1", "--set", "n_envs=8", "n_steps=50", "eval_episodes=8"]
    args += ["--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]
    assert main(args) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    rows = {r["key"]: r for r in data["runs"]}
    assert set(rows) == {"quadcopter/easy/Oracle/s0", "quadcopter/hard/Oracle/s0", "quadcopter/hard/MORSE/s0"}
    assert set(rows["quadcopter/hard/MORSE/s0"]["final_weights"]) == {
        "task", "distance_to_goal", "lin_vel", "ang_vel",
    }  # fmt: skip
    for name in ("table.md", "success_quadcopter_hard.png", "landscape_quadcopter_hard.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert (tmp_path / "out" / "table.md").read_text().startswith("# quadcopter (PPO inner loop)")
    capsys.readouterr()


def test_the_isaac_experiment_defaults_to_the_papers_isaac_weight_box_and_mujoco_to_hard():
    """Sec. 5.2: Isaac Sim weights start and stay in [0, 1] (the Easy box); the MuJoCo headline is Hard."""
    import argparse

    from morse.benchmarks.mujoco import add_arguments, add_isaac_arguments

    isaac, mujoco = argparse.ArgumentParser(), argparse.ArgumentParser()
    add_isaac_arguments(isaac)
    add_arguments(mujoco)
    assert isaac.parse_args([]).level == ["easy"] and isaac.parse_args([]).env == ["quadcopter"]
    assert mujoco.parse_args([]).level == ["hard"]
