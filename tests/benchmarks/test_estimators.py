"""``morse bench estimators``: implicit function and meta-gradient on shared batches, at tiny size."""

from __future__ import annotations

import argparse
import json

import pytest
from tests.pointmass import pointmass_midtraining_config, pointmass_task

from morse.benchmarks import estimators


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    cfg = pointmass_midtraining_config(14)
    return estimators.measure(
        cfg, warmup_epochs=12, batches=2, unroll_steps=(1, 3), eps=0.02, task=pointmass_task()
    )


def test_every_estimator_is_measured_on_each_shared_batch(rows):
    assert [r["batch"] for r in rows] == [0, 1] and rows[1]["epoch"] == rows[0]["epoch"] + 1
    assert all(r["successes"] > 0 for r in rows)  # mid-training: a task signal in every batch
    assert estimators.estimator_names(rows) == ["implicit", "unroll-1", "unroll-3", "identity"]
    for r in rows:
        assert len(r["lookahead"]) == 3
        for name in estimators.estimator_names(rows):
            e = r[name]
            assert not e["skipped"] and len(e["grad"]) == 3 and e["wall_s"] > 0
            for key in ("cos_implicit", "cos_implicit_w", "cos_lookahead"):
                assert -1 - 1e-9 <= e[key] <= 1 + 1e-9
            assert e["outer_step"]["wall_s"] > 0 and e["outer_step"]["updates"] >= 0
        assert r["implicit"]["cos_implicit"] == pytest.approx(1.0) and r["implicit"]["alpha"] is None
        assert r["unroll-1"]["alpha"] > 0 and r["unroll-1"]["alpha"] == r["unroll-3"]["alpha"]


def test_summary_counts_the_batches_with_signal(rows):
    s = estimators.summarise(rows)
    assert s["n"] == 2 and s["n_signal"] == 2
    for name in estimators.estimator_names(rows):
        assert s[name]["wall_s_median"] > 0 and s[name]["skip_rate"] == 0.0
        assert {"mean", "ci95", "positive"} <= set(s[name]["cos_lookahead"]) and "cos_implicit_w" in s[name]
        assert s[name]["outer_step_s_median"] > 0 and s[name]["updates_mean"] >= 0
    assert s["implicit"]["cos_implicit"]["mean"] == pytest.approx(1.0)
    meta = {"task": "pointmass", "method": "constant", "seeds": [1], "warmup_epochs": 12, "eps": 0.02}
    meta |= {"curvature": "fisher", "unroll_lr": 3e-4, "torch_threads": 1}
    meta |= {"command": "morse bench", "commit": "c", "code_hash": "h"}
    table = estimators.table({"summary": s, **meta})
    assert table.count("\n| `") == 4 and "2 with a successful episode" in table


def test_the_command_writes_results_and_table(tmp_path, monkeypatch, clean_commit):
    monkeypatch.setattr("morse.tasks.registry._REGISTRY", {"pointmass": lambda **_: pointmass_task()})
    monkeypatch.setattr("morse.tasks.registry._BUILTIN", {})
    p = argparse.ArgumentParser()
    estimators.add_arguments(p)
    out = tmp_path / "est"
    argv = ["--task", "pointmass", "--method", "constant", "--seeds", "0", "--warmup-epochs", "1"]
    argv += ["--batches", "1", "--eps", "0", "--set", 'learner={"hidden": [8]}', "n_steps=20", "n_envs=4"]
    argv += ["--out", str(out)]
    args = p.parse_args(argv)
    args.argv = ["bench", "estimators", *argv]
    assert estimators.run(args) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["command"].startswith("morse bench estimators") and data["commit"] == clean_commit
    assert data["code_hash"] and data["versions"] and data["n"] == 1 and data["unroll_steps"] == [1, 5]
    assert data["rows"][0]["lookahead"] is None and data["rows"][0]["unroll-5"]["cos_lookahead"] is None
    table = (out / "table.md").read_text()
    assert "| `unroll-5` |" in table and "morse bench estimators" in table
