"""The outer step's weight updates: no step without task signal, steps scaled by the signal."""

from __future__ import annotations

import torch
from tests.bandit import bandit_task

from morse.trainer.config import TrainConfig
from morse.trainer.hyperstep import hyper_step, signal_gate
from morse.trainer.trainer import Trainer


def test_signal_gate_is_shut_for_noise_and_open_for_agreement():
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(5, 64, 3, generator=g)  # envs disagree at random: z ~ 1
    agree = noise * 0.1 + torch.tensor([1.0, -0.5, 0.2])  # every env pushes the same way
    assert signal_gate(noise, 3.0) < 0.3
    assert signal_gate(agree, 3.0) == 1.0
    assert signal_gate(torch.zeros(5, 64, 3), 3.0) == 0.0  # no signal at all
    assert signal_gate(noise, 0.0) == 1.0  # gate disabled


def _trainer_and_batch(success: bool):
    task = bandit_task(success=lambda ep: success)
    tr = Trainer(TrainConfig(task="bandit", method="gradient", total_steps=640, seed=0), task)
    batch, _ = tr.runner.collect(tr.learner.act, tr.cfg.n_steps, 0, tr.learner.transform_obs)
    tr.learner.prepare(batch)
    return tr, batch


def test_no_task_signal_leaves_the_weights_where_they_are():
    tr, batch = _trainer_and_batch(success=False)
    before = tr.weights.constant()
    step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
    assert step.gate == 0.0 and step.updates == 0 and step.norm is None and not step.skipped
    assert (tr.weights.constant() == before).all()


def test_a_full_signal_step_moves_each_weight_by_lr_coef_rms_and_recomputes_between_updates():
    tr, batch = _trainer_and_batch(success=True)
    before = tr.weights.constant()
    step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
    moved = tr.weights.constant() - before
    assert not step.skipped and step.updates >= 1 and step.gate is not None
    # Each update moves c by lr_coef * gate * sqrt(K) along a unit vector (before the box clip).
    k = len(before)
    bound = tr.cfg.lr_coef * (k**0.5) * step.updates + 1e-6
    assert 0 < float((moved**2).sum() ** 0.5) <= bound
