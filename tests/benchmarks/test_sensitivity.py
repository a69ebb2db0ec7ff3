"""``morse experiment sensitivity``: the settings it scales, the pairing with the default, the report."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from morse.benchmarks import sensitivity
from morse.cli import main


def _args(**kw):
    base = dict(
        env="hopper", level="hard", param="outer_lr", factors=[0.1, 1.0, 10.0], method="morse", seeds=2
    )
    return SimpleNamespace(**{**base, "steps": 1000, **kw})


def test_outer_lr_scales_both_weight_learning_rates_and_x1_is_the_default_run():
    pytest.importorskip("mujoco")
    runs = sensitivity.specs(_args())
    assert [r.key for r in runs][:2] == [
        "hopper/hard/morse/outer_lr=x0.1/s0",
        "hopper/hard/morse/outer_lr=x0.1/s1",
    ]
    low, default, high = runs[0], runs[2], runs[4]
    assert low.config.lr_coef == pytest.approx(0.1 * default.config.lr_coef)
    assert high.config.lr_net == pytest.approx(10 * default.config.lr_net)
    assert default.meta["overrides"] == {} and low.meta["overrides"] == {
        "lr_coef": low.config.lr_coef,
        "lr_net": low.config.lr_net,
    }
    assert default.config.explore_every == low.config.explore_every  # nothing else moves


def test_explore_every_is_scaled_from_the_tasks_default_and_rounded():
    pytest.importorskip("mujoco")
    runs = sensitivity.specs(_args(param="explore_every", factors=[0.5, 1.0, 4.0], seeds=1))
    base = runs[1].config.explore_every
    assert [r.config.explore_every for r in runs] == [round(base / 2), base, 4 * base]
    assert sensitivity.setting("explore_every", 0.01, {"explore_every": 25}) == {"explore_every": 1}
    with pytest.raises(ValueError, match="not positive"):
        sensitivity.setting("outer_lr", 0.0, {"lr_coef": 1.0, "lr_net": 1.0})


def test_factors_are_paired_with_the_default_seed_by_seed():
    rows = [
        {"factor": f, "seed": s, "success_rate": v}
        for f, vals in {1.0: [1.0, 0.0, 1.0], 0.1: [1.0, 0.0, 0.0], 10.0: [1.0, 0.0, 1.0]}.items()
        for s, v in enumerate(vals)
    ]
    out = sensitivity.paired_to_default(rows, tolerance=0.1)
    by = {r["factor"]: r for r in out["factors"]}
    assert by[0.1]["vs_default"]["diff"] == pytest.approx(-1 / 3) and by[0.1]["vs_default"]["losses"] == 1
    assert by[10.0]["vs_default"]["diff"] == 0.0 and "vs_default" not in by[1.0]
    assert out["within_tolerance"] == [1.0, 10.0]
    with pytest.raises(ValueError, match="no finished run at factor 1"):
        sensitivity.paired_to_default([r for r in rows if r["factor"] != 1.0], 0.1)


def test_the_command_runs_resumes_and_reports(tmp_path, clean_commit):
    out = tmp_path / "sens"
    argv = ["experiment", "sensitivity", "--env", "cartpole-mo", "--level", "", "--param", "explore_every"]
    argv += ["--factors", "1", "4", "--seeds", "1", "--steps", "3000", "--out", str(out)]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--workers", "1"]
    assert main(argv) == 0
    data = json.loads((out / "results.json").read_text())
    assert sorted(r["factor"] for r in data["runs"]) == [1.0, 4.0]
    assert {r["values"]["explore_every"] for r in data["runs"]} == {25, 100}
    table = (out / "table_explore_every.md").read_text()
    assert "| x4 |" in table and "within 0.1 of the default" in table
    assert (out / "sensitivity_explore_every.png").stat().st_size > 0
    paired = json.loads((out / "paired_explore_every.json").read_text())
    assert paired["command"].startswith("morse experiment sensitivity") and len(paired["factors"]) == 2
    assert main(argv) == 0  # finished runs are skipped: the same rows
    assert json.loads((out / "results.json").read_text())["runs"] == data["runs"]
    # The other setting's figure shares the default's runs: only its own factor runs.
    other = [a if a != "explore_every" else "outer_lr" for a in argv]
    assert main([*other[: other.index("--factors") + 1], "1", "3", *other[other.index("--seeds") :]]) == 0
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert sorted((r["param"], r["factor"]) for r in runs) == [
        ("default", 1.0),
        ("explore_every", 4.0),
        ("outer_lr", 3.0),
    ]
    assert (out / "table_outer_lr.md").is_file() and (out / "table_explore_every.md").is_file()
