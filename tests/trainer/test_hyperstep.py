"""The outer step's weight updates: no step without task signal, steps scaled by the signal."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.bandit import bandit_task

from morse.trainer.api import run_training
from morse.trainer.config import TrainConfig
from morse.trainer.hyperstep import _log_step, hyper_step, signal_gate
from morse.trainer.trainer import Trainer


def test_signal_gate_is_shut_for_noise_and_open_for_agreement():
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(5, 64, 3, generator=g)  # envs disagree at random: z ~ 1
    agree = noise * 0.1 + torch.tensor([1.0, -0.5, 0.2])  # every env pushes the same way
    assert signal_gate(noise, 3.0) < 0.3
    assert signal_gate(agree, 3.0) == 1.0
    assert signal_gate(torch.zeros(5, 64, 3), 3.0) == 0.0  # no signal at all
    assert signal_gate(noise, 0.0) == 1.0  # gate disabled


def _trainer_and_batch(success: bool, **overrides):
    task = bandit_task(success=lambda ep: success)
    tr = Trainer(TrainConfig(task="bandit", method="gradient", total_steps=640, seed=0, **overrides), task)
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


def test_the_adam_step_moves_every_weight_by_lr_coef_times_the_gate_on_its_first_update():
    """``weight_step="adam"``: Adam's first step is ``lr * sign(g)`` per coordinate, scaled by the gate; the
    ``rms`` step of the same hypergradient moves the weights by ``lr * gate`` RMS, unequally."""
    moved = {}
    for kind in ("rms", "adam"):
        tr, batch = _trainer_and_batch(
            success=True, weight_step=kind, min_weight_updates=1, max_weight_updates=1
        )
        before = tr.weights.constant()
        step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
        assert step.updates == 1 and step.gate > 0
        moved[kind] = np.abs(tr.weights.constant() - before)
        inside = (tr.weights.constant() > 0.0) & (tr.weights.constant() < 1.0)  # not clipped by the box
        assert inside.sum() >= 2
        want = tr.cfg.lr_coef * step.gate
        if kind == "adam":
            np.testing.assert_allclose(moved[kind][inside], want, rtol=1e-4)
        else:
            assert float(np.sqrt((moved[kind] ** 2).mean())) == pytest.approx(want, rel=1e-4)
    assert np.ptp(moved["rms"]) > 10 * np.ptp(moved["adam"])  # rms keeps the hypergradient's direction


def test_the_log_step_moves_each_weight_by_a_fraction_of_itself():
    """``weight_step="log"``: ``log |c|`` moves by ``lr_log * gate`` RMS, so a weight a hundred times smaller
    moves a hundred times less for the same relative push; ``rms`` moves it by the same absolute amounts."""
    init = {"task": 0.5, "a": 0.005, "b": 0.05}
    moved = {}
    for kind in ("rms", "log"):
        tr, batch = _trainer_and_batch(
            success=True, weight_step=kind, min_weight_updates=1, max_weight_updates=1, init_weights=init
        )
        before = tr.weights.constant().astype(np.float64)
        step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
        assert step.updates == 1 and step.gate > 0
        after = tr.weights.constant().astype(np.float64)
        moved[kind] = np.abs(np.log(after / before))
    want = TrainConfig().lr_log * step.gate
    assert float(np.sqrt((moved["log"] ** 2).mean())) == pytest.approx(want, rel=1e-3)
    # rms's absolute step is a large fraction of the smallest weight and a small one of the largest
    assert moved["rms"][1] > 10 * moved["rms"][0]
    assert moved["log"].max() < 0.2 * moved["rms"][1]


def test_the_log_step_keeps_signs_and_leaves_a_zero_weight_at_zero():
    c = torch.tensor([0.5, -0.02, 0.0])
    delta = _log_step(c, torch.tensor([-3.0, 5.0, 7.0]), gate=1.0, lr_log=0.5)
    new = c + delta
    assert new[0] < c[0] and 0 < float(new[0])  # pushed down, never through 0
    assert new[1] < 0 and abs(float(new[1])) < 0.02  # dJ/du = c dJ/dc < 0 for the negative weight
    assert float(new[2]) == 0.0
    u = torch.log(new[:2].abs()) - torch.log(c[:2].abs())
    assert float(u.pow(2).mean().sqrt()) == pytest.approx(0.5 * (3 / 2) ** 0.5, rel=1e-5)
    assert (_log_step(torch.zeros(3), torch.ones(3), 1.0, 0.1) == 0).all()
    with pytest.raises(ValueError, match=r"lr_log must be > 0, got 0"):
        TrainConfig(lr_log=0)


def test_the_adam_step_restarts_its_moments_at_a_jump():
    tr, batch = _trainer_and_batch(success=True, weight_step="adam")
    assert isinstance(tr.weight_opt, torch.optim.Adam)
    hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
    assert tr.weight_opt.state  # moments after the step
    tr.outer.jump(tr, np.full(tr.weights.k, 0.5), reset_policy=False)
    assert isinstance(tr.weight_opt, torch.optim.Adam) and not tr.weight_opt.state
    with pytest.raises(ValueError, match=r"unknown weight_step 'sgd'; valid: rms, adam, log"):
        TrainConfig(weight_step="sgd")


def test_the_unroll_estimator_takes_steps_of_the_same_size_in_its_own_direction():
    """``hyper_estimator="unroll"``: the same gate, step size and box, with dJ/dW through unrolled steps."""
    steps = {}
    for est in ("implicit", "unroll"):
        tr, batch = _trainer_and_batch(success=True, hyper_estimator=est, unroll_steps=2)
        before = tr.weights.constant()
        steps[est] = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
        moved = tr.weights.constant() - before
        assert not steps[est].skipped and steps[est].updates >= 1 and steps[est].norm > 0
        bound = tr.cfg.lr_coef * (len(before) ** 0.5) * steps[est].updates + 1e-6
        assert 0 < float((moved**2).sum() ** 0.5) <= bound
    assert steps["unroll"].norm != steps["implicit"].norm


def test_invalid_estimator_settings_name_the_field():
    with pytest.raises(ValueError, match=r"unknown hyper_estimator 'maml'; valid: implicit, unroll"):
        TrainConfig(hyper_estimator="maml")
    with pytest.raises(ValueError, match=r"unroll_steps must be >= 1, got 0"):
        TrainConfig(unroll_steps=0)
    with pytest.raises(ValueError, match=r"unroll_lr must be > 0, got -0\.1"):
        TrainConfig(unroll_lr=-0.1)


def test_a_run_with_the_unroll_estimator_takes_weight_steps_and_resumes_exactly(tmp_path):
    task = bandit_task()
    kw = dict(task="bandit", method="gradient", total_steps=64 * 30, seed=5, n_envs=8, n_steps=8)
    cfg = TrainConfig(
        **kw, checkpoint_every=3, hyper_estimator="unroll", unroll_steps=2, learner={"lr": 0.01}
    )
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=13)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("epoch_s", "outer_s")} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    assert resumed.weights == full.weights and resumed.success_rate == full.success_rate
    assert full.history[-1]["weight_updates"] > 0 and full.history[-1]["neumann_skips"] == 0
    implicit = run_training(
        TrainConfig(**kw, learner={"lr": 0.01}), tmp_path / "implicit", task=task, progress=False
    )
    assert implicit.weights != full.weights  # the option reaches the trainer's weight step


@pytest.mark.parametrize("kind", ["adam", "log"])
def test_a_run_with_another_weight_step_resumes_exactly_and_differs_from_rms(tmp_path, kind):
    task = bandit_task()
    kw = dict(task="bandit", method="gradient", total_steps=64 * 30, seed=5, n_envs=8, n_steps=8)
    cfg = TrainConfig(**kw, checkpoint_every=3, weight_step=kind, learner={"lr": 0.01})
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=13)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("epoch_s", "outer_s")} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    assert resumed.weights == full.weights and full.history[-1]["weight_updates"] > 0
    rms = run_training(TrainConfig(**kw, learner={"lr": 0.01}), tmp_path / "rms", task=task, progress=False)
    assert rms.weights != full.weights  # the option reaches the trainer's weight step


def test_a_relative_correction_is_the_same_fraction_of_the_weights_at_any_scale():
    """``state_correction="relative"``: with every weight 100 times smaller, the step of ``delta_psi`` changes
    ``w(s)`` by the same fractions (the shaped advantage is normalised, so ``c dJ/dc`` does not depend on the
    scale); the additive correction changes the smaller weights by 100 times the fraction."""
    big = {"task": 0.5, "a": 0.2, "b": 0.4}
    frac = {}
    for form in ("additive", "relative"):
        for scale in (1.0, 0.01):
            tr, batch = _trainer_and_batch(
                success=True,
                weight_step="log",
                state_correction=form,
                init_weights={k: v * scale for k, v in big.items()},
            )
            step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
            assert step.updates >= 1 and step.gate > 0
            with torch.no_grad():
                w = tr.weights(batch.weight_obs).reshape(-1, 3).double()
            c = torch.as_tensor(tr.weights.constant())
            frac[form, scale] = (w / c - 1).numpy()  # [T + 1 * N, K]: the correction as a fraction of c
            assert np.abs(frac[form, scale]).max() > 1e-5  # delta_psi moved
    np.testing.assert_allclose(frac["relative", 0.01], frac["relative", 1.0], rtol=1e-3, atol=1e-7)
    ratio = np.abs(frac["additive", 0.01]).max() / np.abs(frac["additive", 1.0]).max()
    assert ratio == pytest.approx(100, rel=0.05)
    with pytest.raises(ValueError, match=r"unknown state_correction 'log'; valid: additive, relative"):
        TrainConfig(state_correction="log")


def test_a_relative_correction_moves_its_parameters_by_lr_net_rms():
    tr, batch = _trainer_and_batch(
        success=True, state_correction="relative", min_weight_updates=1, max_weight_updates=1
    )
    before = torch.cat([p.detach().flatten().clone() for p in tr.weights.delta.parameters()])
    step = hyper_step(tr.learner, tr.weights, tr.weight_opt, tr.cfg, batch)
    assert step.updates == 1 and step.gate > 0
    after = torch.cat([p.detach().flatten() for p in tr.weights.delta.parameters()])
    rms = float((after - before).double().pow(2).mean().sqrt())
    assert rms == pytest.approx(tr.cfg.lr_net * step.gate, rel=1e-4)
