"""The PPO reference benchmarks end to end at a tiny budget: the files issue 4 asks for have their fields
(``results/ppo_vs_sb3.json``, ``results/throughput.json``) and a rerun of ppo-vs-sb3 skips finished seeds.
Nothing here asserts a speed or a return: those are measured by the full commands, not by tests."""

from __future__ import annotations

import json
import math

import pytest

from morse.cli import main

pytest.importorskip("mujoco")
pytest.importorskip("stable_baselines3")


def test_ppo_vs_sb3_file_and_resume(tmp_path, capsys):
    out = tmp_path / "vs.json"
    args = ["bench", "ppo-vs-sb3", "--steps", "16384", "--seeds", "1", "--workers", "1", "--out", str(out)]
    assert main(args) == 0
    data = json.loads(out.read_text())
    assert data["command"] == "morse " + " ".join(args) and data["commit"]
    assert data["env"] == "Hopper-v5" and data["steps"] == 16384
    for impl in ("morse_ppo", "sb3_ppo"):
        block = data[impl]
        assert set(block) >= {"mean", "std", "ci95", "seeds"} and block["seeds"] == [0]
        assert math.isfinite(block["mean"]) and block["ci95"] == [block["mean"], block["mean"]]
    assert data["ratio_of_means"] == pytest.approx(data["morse_ppo"]["mean"] / data["sb3_ppo"]["mean"])
    capsys.readouterr()
    assert main(args) == 0  # both seeds finished: nothing runs again
    assert "seed 0: return" not in capsys.readouterr().out
    again = json.loads(out.read_text())
    assert again["morse_ppo"]["runs"] == data["morse_ppo"]["runs"]
    assert again["sb3_ppo"]["runs"] == data["sb3_ppo"]["runs"]


def test_throughput_file(tmp_path):
    out = tmp_path / "throughput.json"
    assert main(["bench", "throughput", "--epochs", "1", "--repeats", "1", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    configs = {
        "sb3_ppo",
        "morse_ppo_constant",
        "hard_constant",
        "morse_full",
        "morse_ppo_constant_env_worker",
        "morse_ppo_constant_gym_sync",
        "morse_ppo_constant_gym_async",
    }
    assert set(data["steps_per_s"]) == configs
    assert all(v["mean"] > 0 and v["n"] == 1 for v in data["steps_per_s"].values())
    assert data["layout"]["n_envs"] == 32 and data["layout"]["n_steps"] == 512 and data["torch_threads"] == 1
    for key in ("speedup_vs_sb3", "speedup_vs_sb3_env_worker", "morse_overhead", "gym_sync_vs_local"):
        assert math.isfinite(data[key])
    assert data["steps_per_s"]["morse_ppo_constant_gym_async"]["rounds"][0]["env_backend"] == "gym-async"
    assert data["morse_overhead_within_run"]["mean"] >= 0.0
    assert "cores" in data["machine"]


def test_overhead_file(tmp_path):
    out = tmp_path / "overhead.json"
    assert main(["bench", "overhead", "--steps", "2000", "--repeats", "1", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data["wall_s"]) == {"constant", "gradient", "morse"}
    assert all(v["n"] == 1 and v["mean"] > 0 for v in data["wall_s"].values())
    assert set(data["overhead_vs_constant"]) == {"gradient", "morse"}
    assert all(math.isfinite(v) for v in data["overhead_vs_constant"].values())
