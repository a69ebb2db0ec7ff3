"""The hypergradient in the trainer's regime: mid-training, where the surrogate's Hessian is indefinite."""

from __future__ import annotations

import json

import pytest
from tests.pointmass import pointmass_midtraining_config, pointmass_task

from morse.benchmarks.lookahead import measure, summarise
from morse.cli import main


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    cfg = pointmass_midtraining_config(24)
    return measure(cfg, warmup_epochs=20, batches=4, eps=0.02, task=pointmass_task())


def test_fisher_hypergradient_predicts_the_next_update_where_the_hessian_is_indefinite(rows):
    """Against the finite-difference change of J after one real PPO update under c +- eps e_k."""
    assert all(r["successes"] > 0 for r in rows)  # a real task signal in every batch
    assert all(r["hessian_eig"][0] < 0 < r["hessian_eig"][1] for r in rows)  # A is indefinite
    summary = summarise(rows)
    assert summary["fisher"]["skip_rate"] == 0.0
    assert summary["fisher"]["positive"] >= 0.75
    # The paper's undamped Neumann series diverges (skipped) or points elsewhere on most of them.
    paper_ok = [not r["neumann"]["skipped"] and r["neumann"]["cos"] > 0 for r in rows]
    assert sum(paper_ok) <= len(rows) // 2


def test_lookahead_cli_writes_its_results_file(tmp_path, monkeypatch):
    monkeypatch.setattr("morse.tasks.registry._REGISTRY", {"pointmass": lambda **_: pointmass_task()})
    monkeypatch.setattr("morse.tasks.registry._BUILTIN", {})
    out = tmp_path / "la"
    args = [
        "bench",
        "lookahead",
        "--task",
        "pointmass",
        "--level",
        "",
        "--seeds",
        "0",
        "--warmup-epochs",
        "1",
    ]
    args += ["--batches", "1", "--set", 'learner={"hidden": [8]}', "--out", str(out)]
    assert main(args) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["command"].startswith("morse bench lookahead") and data["commit"]
    assert data["n"] == 1 and "n_signal" in data["summary"] and data["code_hash"]
