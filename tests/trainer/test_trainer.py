"""The bi-level trainer on the one-step bandit: learning, the outer loop, determinism and resume."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from tests.bandit import bandit_task

from morse.trainer.api import run_training, train
from morse.trainer.config import TrainConfig

WRONG = {"task": 0.1, "a": 0.9, "b": 0.1}  # shaped reward prefers arm 0; success needs arm 2


def test_reinforce_learns_with_oracle_weights(bandit):
    res = train(bandit, method="oracle", total_steps=6_000, seed=0, learner={"lr": 0.01})
    assert res.weights == {"task": 1.0, "a": 0.0, "b": 0.0}
    assert res.success_rate > 0.9


def test_hypergradient_moves_weights_towards_success(bandit):
    kw = dict(total_steps=12_000, seed=1, init_weights=WRONG, learner={"lr": 0.01}, lr_coef=0.05)
    const = train(bandit, method="constant", **kw)
    grad = train(bandit, method="gradient", **kw)
    assert const.weights == pytest.approx(WRONG)
    assert const.success_rate < 0.2
    assert grad.weights["a"] < WRONG["a"] - 0.3  # the weight that lures the policy away is lowered
    assert grad.success_rate > 0.8
    assert grad.history[-1]["hypergrad_norm"] is not None


def test_morse_explores_and_returns(bandit):
    res = train(
        bandit,
        method="morse",
        total_steps=8_000,
        seed=0,
        init_weights=WRONG,
        explore_every=5,
        learner={"lr": 0.01},
    )
    events = [r["event"] for r in res.history]
    assert "jump" in events
    assert res.best_weights is not None and set(res.best_weights) == {"task", "a", "b"}


def test_epoch_rows_time_the_outer_loop(bandit):
    const = train(bandit, method="constant", total_steps=1_600, seed=0, init_weights=WRONG)
    assert all(r["outer_s"] == 0.0 for r in const.history)
    res = train(bandit, method="morse", total_steps=8_000, seed=0, init_weights=WRONG, explore_every=5)
    outer_work = [r for r in res.history if r["hypergrad_norm"] is not None or r["event"] == "jump"]
    assert outer_work and all(r["outer_s"] > 0.0 for r in outer_work)
    assert all(0.0 <= r["outer_s"] < r["epoch_s"] for r in res.history)


def test_same_seed_same_result(bandit):
    a = train(bandit, method="morse-paper", total_steps=3_000, seed=3, explore_every=4)
    b = train(bandit, method="morse-paper", total_steps=3_000, seed=3, explore_every=4)
    c = train(bandit, method="morse-paper", total_steps=3_000, seed=4, explore_every=4)
    assert a.weights == b.weights and a.success_rate == b.success_rate
    assert a.initial_weights != c.initial_weights


@pytest.mark.parametrize("method", ["morse", "gradient-reset", "morse-no-policy-reset"])
def test_resume_is_bit_for_bit(tmp_path, method):
    task = bandit_task()
    cfg = TrainConfig(
        task="bandit",
        method=method,
        total_steps=3_200,
        seed=5,
        n_envs=8,
        n_steps=8,
        explore_every=4,
        checkpoint_every=3,
    )
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    part = run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=20)
    assert np.isnan(part.success_rate)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    assert resumed.weights == full.weights
    assert resumed.success_rate == full.success_rate
    timing = ("epoch_s", "outer_s")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    lines = (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == list(range(cfg.n_epochs))
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert {"final_weights", "best_weights", "success_rate", "env_steps", "wall_s"} <= set(summary)


def test_log_space_jump_targets_reach_the_trainer_and_resume_exactly(tmp_path):
    """``explore_space="log"``: the jumps land on log-spread weights (smaller than the box's uniform
    draws), and a run resumes bit for bit."""
    task = bandit_task()
    kw = dict(
        task="bandit", method="morse-paper", total_steps=3_200, seed=5, n_envs=8, n_steps=8, explore_every=2
    )
    cfg = TrainConfig(**kw, checkpoint_every=3, explore_space="log")
    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=20)
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("epoch_s", "outer_s")} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    linear = run_training(TrainConfig(**kw), tmp_path / "linear", task=task, progress=False)
    targets = {
        name: np.array([list(r["weights"].values()) for r in res.history if r["event"] == "jump"])
        for name, res in (("log", full), ("linear", linear))
    }
    assert len(targets["log"]) >= 3 and len(targets["linear"]) >= 3
    assert np.median(targets["log"]) < 0.5 * np.median(targets["linear"])


def test_invalid_settings_are_refused(bandit):
    with pytest.raises(ValueError, match=r"unknown method 'nope'; valid choices: constant, gradient"):
        train(bandit, method="nope", total_steps=100)
    with pytest.raises(ValueError, match=r"unknown explore_space 'polar'; valid: linear, log"):
        train(bandit, explore_space="polar", total_steps=100)
    with pytest.raises(ValueError, match=r"unknown algo 'dqn'"):
        train(bandit, algo="dqn", total_steps=100)
    with pytest.raises(ValueError, match=r"init_weights: \['a'\] outside the task's bounds"):
        train(bandit, method="constant", total_steps=100, init_weights={"a": 5.0})
    with pytest.raises(ValueError, match=r"has no oracle weights"):
        train(bandit_task(oracle=None), method="oracle", total_steps=100)
    with pytest.raises(ValueError, match=r"unknown reinforce settings \['bogus'\]"):
        train(bandit, total_steps=100, learner={"bogus": 1})
    with pytest.raises(ValueError, match=r"freeze_at_success must be in \(0, 1\] or None, got 1.5"):
        train(bandit, total_steps=100, freeze_at_success=1.5)
    with pytest.raises(ValueError, match=r"jump_floor_below must be in \[0, 1\], got -0.1"):
        train(bandit, total_steps=100, jump_floor_below=-0.1)


def test_jump_floor_below_reaches_the_explorer(bandit):
    from morse.trainer.trainer import Trainer

    cfg = dict(task="bandit", total_steps=640, seed=0, n_envs=8, n_steps=8)
    morse = Trainer(TrainConfig(method="morse", jump_floor_below=0.5, **cfg), bandit).explorer
    assert morse.trigger.min_prob == 1.0 and morse.trigger.floor_below == 0.5
    default = Trainer(TrainConfig(method="morse", **cfg), bandit).explorer
    assert default.trigger.floor_below == 1.0
    paper = Trainer(TrainConfig(method="morse-paper", jump_floor_below=0.5, **cfg), bandit).explorer
    assert paper.trigger.min_prob == 0.0  # no floor to limit: the paper's 1 - P everywhere


def test_freeze_at_success_holds_the_weights_while_success_is_saturated(bandit):
    """Same seed with and without the freeze: identical until P first reaches the threshold; after that the
    frozen run takes no hypergradient step while P stays there, and the free run keeps moving its weights."""
    kw = dict(method="gradient", total_steps=12_000, seed=1, init_weights=WRONG, learner={"lr": 0.01})
    free = train(bandit, lr_coef=0.05, **kw)
    held = train(bandit, lr_coef=0.05, freeze_at_success=0.6, **kw)
    first = next(i for i, r in enumerate(held.history) if r["frozen_steps"] > 0)
    assert held.history[first - 1]["weights"] == free.history[first - 1]["weights"]
    assert held.history[first]["perf"] >= 0.6 and free.history[first]["perf"] >= 0.6
    for prev, row in zip(held.history[first:], held.history[first + 1 :], strict=False):
        if row["frozen_steps"] > prev["frozen_steps"]:  # this epoch's outer step was skipped
            assert row["weights"] == prev["weights"] and row["hypergrad_norm"] is None
            assert row["perf"] >= 0.6
        else:  # an outer step was taken (or the series diverged): P was below the threshold
            assert row["perf"] < 0.6
    assert held.history[-1]["frozen_steps"] > 10 and free.history[-1]["frozen_steps"] == 0
    # Without the freeze the same epochs take their outer step (the hypergradient is computed).
    assert all(r["frozen_steps"] == 0 for r in free.history[first:])
    assert sum(r["hypergrad_norm"] is not None for r in free.history[first:]) > 10


def test_hypergradient_through_weights_tensor_equals_direct(bandit):
    """dJ/dphi via U = dJ/dW chained through w_phi(s) equals d/dphi [v . dG/dtheta] taken directly."""
    import torch

    from morse.outer.hypergrad import mixed_vjp, neumann_solve
    from morse.trainer.trainer import Trainer

    tr = Trainer(
        TrainConfig(task="bandit", method="gradient", total_steps=640, seed=0, n_envs=8, n_steps=8), bandit
    )
    with torch.no_grad():  # make w(s) state-dependent for real
        tr.weights.delta[-1].weight.normal_(0, 0.3)
    batch, _ = tr.runner.collect(tr.learner.act, 8, 0, tr.learner.transform_obs)
    batch.obs = batch.obs + torch.randn_like(batch.obs)  # varied states
    tr.learner.prepare(batch)
    names = [n for n, _ in tr.learner.actor.named_parameters()]
    theta = [p for _, p in tr.learner.actor.named_parameters()]
    phi = list(tr.weights.parameters())

    def g_direct(th, _ph):
        return tr.learner.inner_objective(
            dict(zip(names, th, strict=True)), batch, tr.weights(batch.weight_obs)
        )

    def j(th):
        return tr.learner.task_objective(dict(zip(names, th, strict=True)), batch)

    sol = neumann_solve(g_direct, j, theta, phi, growth_tol=1e9)
    direct = mixed_vjp(g_direct, theta, phi, sol.v)
    w = tr.weights(batch.weight_obs).detach().requires_grad_(True)
    (u,) = mixed_vjp(
        lambda th, ph: tr.learner.inner_objective(dict(zip(names, th, strict=True)), batch, ph[0]),
        theta,
        [w],
        sol.v,
    )
    chained = torch.autograd.grad(tr.weights(batch.weight_obs), phi, grad_outputs=u)
    assert all(float(g.abs().sum()) > 0 for g in direct)  # both c and delta_psi get a signal
    for a, b in zip(direct, chained, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_explorer_does_not_perturb_the_training_stream(bandit):
    """Same seed and no jump: gradient and morse see the same episodes (the explorer draws no torch RNG)."""
    kw = dict(total_steps=640, seed=2, explore_every=1000)
    a = train(bandit, method="gradient", **kw)
    b = train(bandit, method="morse", **kw)
    assert [r["success_rate"] for r in a.history] == [r["success_rate"] for r in b.history]


def test_no_wait_skips_the_inner_convergence_gate():
    kw = dict(total_steps=20_000, seed=1, eval_episodes=1, explore_every=2)
    waits = [r["event"] for r in train("cartpole-mo", method="morse", **kw).history]
    plain = [r["event"] for r in train("cartpole-mo", method="morse-no-wait", **kw).history]
    assert "wait" in waits  # the gate postpones checks while the policy is still learning
    assert "wait" not in plain and any(e in ("jump", "return") for e in plain)


def test_gate_never_waits_for_weights_that_have_not_succeeded():
    """P = 0 since the jump: the check goes ahead (and jumps), however fast the shaped return grows."""
    hopeless = bandit_task(success=lambda ep: False)
    kw = dict(total_steps=64 * 24, seed=0, eval_episodes=1, explore_every=2, inner_patience=10)
    waited = [r["event"] for r in train(hopeless, method="morse", **kw).history]
    events = [r["event"] for r in train(hopeless, method="morse", wait_needs_success=True, **kw).history]
    assert "wait" in waited  # without the option the gate waits: the shaped return still grows
    assert "wait" not in events and events.count("jump") >= 5
    # Episodes reset at every epoch (the paper's episodic CartPole): P > 0 within 40k steps, so the gate has
    # weights to wait for (with persistent episodes REINFORCE's P stays ~0 at this budget: nothing to test).
    kw = dict(total_steps=40_000, seed=0, eval_episodes=1, explore_every=10, wait_needs_success=True)
    hist = train("cartpole-mo", method="morse", persistent_episodes=False, **kw).history
    assert any(r["event"] == "wait" for r in hist)
    assert all(r["perf"] > 0 for r in hist if r["event"] == "wait")


def test_a_try_at_zero_success_lasts_min_try_epochs_before_it_is_judged():
    """With ``min_try_epochs`` the P = 0 check waits until the try (the initial weights, then each jump
    target) has lasted that long; every jump then comes at least that many epochs after the last one."""
    hopeless = bandit_task(success=lambda ep: False)
    kw = dict(total_steps=64 * 40, seed=0, eval_episodes=1, explore_every=2, wait_needs_success=True)
    plain = [r["event"] for r in train(hopeless, method="morse", **kw).history]
    hist = train(hopeless, method="morse", min_try_epochs=5, **kw).history
    jumps = [i for i, r in enumerate(hist) if r["event"] == "jump"]
    assert "wait" not in plain and plain.count("jump") >= 10  # without it: a jump at every check
    assert len(jumps) >= 3 and jumps[0] >= 5 - 1
    assert all(b - a >= 5 for a, b in itertools.pairwise(jumps))
    assert all(r["event"] in (None, "wait", "jump") for r in hist)


def test_the_minimum_try_outlasts_the_gates_patience():
    """A try at P = 0 lasts ``min_try_epochs`` even where that is longer than ``inner_patience`` windows
    (the patience caps the wait for a policy still improving, not the minimum try)."""
    hopeless = bandit_task(success=lambda ep: False)
    kw = dict(total_steps=64 * 40, seed=0, eval_episodes=1, explore_every=2, wait_needs_success=True)
    hist = train(hopeless, method="morse", min_try_epochs=12, inner_patience=2, **kw).history
    jumps = [i for i, r in enumerate(hist) if r["event"] == "jump"]
    assert len(jumps) >= 2 and jumps[0] >= 12 - 1  # not at the patience's 2 x 2 epochs
    assert all(b - a >= 12 for a, b in itertools.pairwise(jumps))


def test_min_try_epochs_must_not_be_negative():
    with pytest.raises(ValueError, match="min_try_epochs must be >= 0"):
        TrainConfig(task="cartpole-mo", min_try_epochs=-1)


def _resume_matches(tmp_path, cfg, task, stop):
    """Full run vs the same run cut after ``stop`` epochs and resumed: identical rows, weights, success."""
    import torch

    full = run_training(cfg, tmp_path / "full", task=task, progress=False)
    run_training(cfg, tmp_path / "cut", task=task, progress=False, stop_after_epochs=stop)
    saved = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)["runner"]["episodes"]
    assert saved is not None and any(tr.obs for tr in saved["env"]["traces"])  # episodes ran on at the cut
    resumed = run_training(cfg, tmp_path / "cut", task=task, resume=True, progress=False)
    timing = ("epoch_s", "outer_s")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]  # noqa: E731
    assert strip(resumed.history) == strip(full.history)
    assert resumed.weights == full.weights and resumed.success_rate == full.success_rate


def test_resume_is_exact_with_persistent_episodes_cartpole(tmp_path):
    cfg = TrainConfig(
        task="cartpole-mo", method="morse", total_steps=10 * 64 * 8, seed=2, n_envs=10, n_steps=64,
        explore_every=2, checkpoint_every=3, eval_episodes=20,
    )  # fmt: skip
    _resume_matches(tmp_path, cfg, None, stop=5)


def test_resume_is_exact_with_persistent_episodes_hopper(tmp_path):
    """Hopper-v5 (batched MuJoCo stepping) cut mid-episode: the simulator state, the env RNGs, the time
    limits and the traces in the checkpoint continue the episodes bit for bit."""
    pytest.importorskip("mujoco")
    from morse.envs.mujoco_tasks import mujoco_task

    cfg = TrainConfig(
        task="hopper", task_kwargs={"level": "easy"}, method="constant", algo="ppo", total_steps=4 * 48 * 6,
        seed=1, n_envs=4, n_steps=48, checkpoint_every=2, eval_episodes=4,
        learner={"batch_size": 64, "n_epochs": 2},
    )  # fmt: skip
    _resume_matches(tmp_path, cfg, mujoco_task("hopper", "easy"), stop=3)


def test_an_env_that_cannot_be_saved_restarts_its_episodes_on_resume_and_says_so(tmp_path):
    import threading

    import gymnasium as gym

    class Locked(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.lock = threading.Lock()  # does not pickle

    base = bandit_task()
    task = bandit_task(make_env=lambda: Locked(base.make_env()))
    cfg = TrainConfig(task="bandit", method="constant", total_steps=8 * 8 * 6, n_envs=8, n_steps=8)
    run_training(cfg, tmp_path / "r", task=task, progress=False, stop_after_epochs=2)
    with pytest.warns(RuntimeWarning, match=r"episodes in progress at epoch 2 restart from fresh resets"):
        res = run_training(cfg, tmp_path / "r", task=task, resume=True, progress=False)
    assert [r.get("episodes_restarted", False) for r in res.history] == [
        False,
        False,
        True,
        False,
        False,
        False,
    ]


def test_morse_bo_jumps_to_the_gaussian_process_pick_of_the_visited_weights():
    from morse.outer.samplers import BOSampler
    from morse.trainer.trainer import Trainer

    pytest.importorskip("sklearn")
    kw = dict(total_steps=20_000, seed=1, eval_episodes=1, explore_every=2)
    res = train("cartpole-mo", method="morse-bo", **kw)
    plain = train("cartpole-mo", method="morse", **kw)
    jumps = [r for r in res.history if r["event"] == "jump"]
    assert len(jumps) >= 2  # from the second jump on, the GP has two visited points to fit
    explorer = Trainer(TrainConfig(task="cartpole-mo", method="morse-bo", total_steps=1000, seed=1)).explorer
    assert isinstance(explorer.sampler, BOSampler)
    assert [r["weights"] for r in res.history] != [r["weights"] for r in plain.history]
