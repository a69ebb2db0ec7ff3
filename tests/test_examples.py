"""The scripts in examples/ run as a user would run them (with tiny budgets)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_sb3_two_stage_runs_stage1_export_and_stage2(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "two-stage"
    argv = ["--stage1-steps", "2000", "--stage2-steps", "512", "--eval-episodes", "2", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "sb3_two_stage.py"), *argv],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "stage 1: MORSE weights" in proc.stdout
    assert f"wrote {out / 'weights.json'}" in proc.stdout
    assert "stage 2: SB3 PPO on ShapedReward, success" in proc.stdout
    exported = json.loads((out / "weights.json").read_text())
    summary = json.loads((out / "stage1" / "summary.json").read_text())
    assert exported["weights"] == pytest.approx(summary["final_weights"], abs=1e-7)
    assert exported["source"]["env_steps"] == summary["env_steps"] == 2000
