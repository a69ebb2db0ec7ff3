"""mjlab tasks as morse Tasks, on CPU at smoke size (3 envs, episodes of 10 steps, ~25 steps).

Needs the ``mjlab`` extra, which lives in its own venv (``make setup-mjlab``):
``.venv-mjlab/bin/python -m pytest tests/integrations/test_mjlab.py``. Skipped in the main venv.
"""

from __future__ import annotations

import math

import pytest
import torch

pytest.importorskip("mjlab")

import morse
from morse.integrations.mjlab import (
    EpisodeStats,
    MjlabVecEnv,
    RewardTerms,
    VelocityCriteria,
    oracle_weights,
    task,
)
from morse.tasks.registry import make_task
from morse.tasks.task import TaskError

GO1 = "Mjlab-Velocity-Flat-Unitree-Go1"
N, STEPS, EPISODE = 3, 25, 10  # envs, steps, episode length (0.2 s at 50 Hz): resets inside the run
ZERO = ("body_ang_vel", "angular_momentum", "air_time")  # Go1's weight-0 terms
FIELDS = ("obs", "final_obs", "terms", "terminated", "truncated", "success", "length", "term_sums")


def short_cfg(**weights: float):
    """Go1 flat with 10-step episodes (and, optionally, some weights changed)."""
    from mjlab.tasks.registry import load_env_cfg

    cfg = load_env_cfg(GO1)
    cfg.episode_length_s = EPISODE * cfg.sim.mujoco.timestep * cfg.decimation
    for name, w in weights.items():
        cfg.rewards[name].weight = w
    return cfg


def actions(t: int) -> torch.Tensor:
    return 0.5 * torch.randn(N, 12, generator=torch.Generator().manual_seed(1000 + t))


def roll(env: MjlabVecEnv, seeds: list[int]) -> dict[str, list[torch.Tensor]]:
    out: dict[str, list[torch.Tensor]] = {"obs0": [env.reset(seeds)]}
    for t in range(STEPS):
        step = env.step(actions(t))
        for field in FIELDS:
            out.setdefault(field, []).append(getattr(step, field))
        out.setdefault("reward", []).append(env.reward)
    return out


@pytest.fixture(scope="module")
def go1():
    return task(GO1, env_cfg=short_cfg())


@pytest.fixture(scope="module")
def env(go1):
    e = go1.make_vec_env(N, 0, "cpu")
    yield e
    e.close()


@pytest.fixture(scope="module")
def rollout(env):
    return roll(env, [11, 12, 13])


def test_terms_are_every_reward_manager_term_weight_zero_included(go1, env):
    rm = env.env.reward_manager
    assert go1.term_names == list(rm._term_names) == list(env.term_names)
    assert set(ZERO) <= set(go1.term_names)
    assert {n for n, c in zip(rm._term_names, rm._term_cfgs, strict=True) if c.weight == 0} == set(ZERO)


def test_oracle_is_the_configured_weights_scaled_into_the_bounds(go1, env):
    weights = dict(zip(env.terms.names, env.terms.weights, strict=True))
    oracle, c = oracle_weights(env.terms, go1.bounds)
    assert go1.oracle == oracle and oracle["task"] == 0.0
    assert c == pytest.approx(0.5)  # Go1's largest weight is 2, the box [0, 1]
    assert max(oracle.values()) == pytest.approx(go1.bounds[1])
    for n, w in weights.items():
        assert oracle[n] == pytest.approx(abs(w) * c)  # ratios kept
    assert all(oracle[n] == 0.0 for n in ZERO)
    wide = oracle_weights(env.terms, (-1.0, 4.0))
    assert wide[1] == 1.0 and wide[0]["track_linear_velocity"] == 2.0


def test_oracle_shaped_reward_equals_mjlabs_reward_step_for_step(go1, rollout):
    oracle, c = oracle_weights(RewardTerms.from_cfg(short_cfg()), go1.bounds)
    w = torch.tensor([oracle[n] for n in go1.term_names])
    done = torch.stack(rollout["terminated"]) | torch.stack(rollout["truncated"])
    assert done.any(), "the run should cross an episode end"
    for t, (terms, reward) in enumerate(zip(rollout["terms"], rollout["reward"], strict=True)):
        shaped = terms @ w / c
        assert torch.allclose(shaped, reward, rtol=1e-5, atol=1e-6), f"step {t}: {shaped} vs {reward}"


def test_weight_zero_terms_are_finite_signed_and_match_mjlabs_own_evaluation(go1, rollout):
    """A twin env whose weight-0 terms have weights computes them through mjlab's RewardManager: with the
    same seed and actions, its components equal what the hook evaluated."""
    terms = torch.stack(rollout["terms"])
    idx = [go1.term_names.index(n) for n in ZERO]
    assert torch.isfinite(terms).all()
    assert (terms[..., idx[:2]] <= 0).all() and (terms[..., idx[:2]] < 0).any()  # costs: sign -1
    assert (terms[..., idx[2]] >= 0).all()  # feet_air_time: a reward, sign +1
    twin = task(GO1, env_cfg=short_cfg(body_ang_vel=-1.0, angular_momentum=-1.0, air_time=1.0))
    twin_env = twin.make_vec_env(N, 0, "cpu")
    try:
        twin_terms = torch.stack(roll(twin_env, [11, 12, 13])["terms"])
    finally:
        twin_env.close()
    torch.testing.assert_close(twin_terms, terms, rtol=1e-5, atol=1e-7)


def test_vec_env_contract(env, rollout):
    k1 = len(env.term_names)
    assert env.max_episode_steps == EPISODE and env.obs_dim == 48
    assert rollout["obs0"][0].shape == (N, env.obs_dim)
    for t in range(STEPS):
        assert rollout["obs"][t].shape == rollout["final_obs"][t].shape == (N, env.obs_dim)
        assert rollout["obs"][t].dtype == torch.float32
        assert rollout["terms"][t].shape == rollout["term_sums"][t].shape == (N, k1)
        for f in ("terminated", "truncated", "success"):
            assert rollout[f][t].shape == (N,) and rollout[f][t].dtype == torch.bool
        assert rollout["length"][t].shape == (N,)
    truncated = torch.stack(rollout["truncated"])
    lengths = torch.stack(rollout["length"])
    assert (lengths[truncated] == EPISODE).all()  # the time limit, judged with the 10 steps summed
    t, i = truncated.nonzero()[0].tolist()
    assert not torch.equal(rollout["obs"][t][i], rollout["final_obs"][t][i])  # reset after the end
    sums = torch.stack(rollout["terms"])[t - EPISODE + 1 : t + 1, i].double().sum(0)
    torch.testing.assert_close(rollout["term_sums"][t][i], sums)
    assert rollout["obs"][1].data_ptr() != rollout["obs"][2].data_ptr()  # new tensors every step


def test_success_is_the_users_criterion_at_episode_end():
    seen: list[EpisodeStats] = []

    def success(ep: EpisodeStats) -> torch.Tensor:
        seen.append(ep)
        return ep.term_mean("upright") > 0.0

    env = task(GO1, success=success, env_cfg=short_cfg()).make_vec_env(2, 0, "cpu")
    try:
        env.reset([1, 2])
        steps = [env.step(0.5 * torch.randn(2, 12)) for _ in range(EPISODE)]
    finally:
        env.close()
    assert len(seen) == EPISODE and "upright" in seen[0].names
    last = steps[-1]
    assert last.truncated.all() and last.success.all()  # upright > 0 every step: success where it ended
    assert not any(s.success.any() for s in steps[:-1])  # nothing judged before the end


def test_velocity_criteria_are_the_papers_a1_thresholds_on_episode_means():
    terms = RewardTerms.from_cfg(short_cfg())
    k_track, k_rate = terms.names.index("track_linear_velocity"), terms.names.index("action_rate_l2")
    std = terms.params[k_track]["std"]
    edge = math.exp(-((0.22 / std) ** 2))  # the kernel's mean at a 0.22 m/s tracking error
    success = VelocityCriteria().success_fn(terms)
    length = torch.tensor([100, 100, 100, 100])
    sums = torch.zeros(4, len(terms.names), dtype=torch.float64)
    # components are sign * raw * dt: tracking +kernel * dt, action rate -||da||^2 * dt
    sums[:, k_track] = torch.tensor([edge + 0.01, edge - 0.01, edge + 0.01, edge + 0.01]) * terms.scale * 100
    sums[:, k_rate] = -torch.tensor([39.0, 39.0, 41.0, 39.0]) * terms.scale * 100
    time_out = torch.tensor([True, True, True, False])
    stats = EpisodeStats(terms.names, sums, length, time_out, torch.ones(4, dtype=torch.bool))
    assert success(stats).tolist() == [True, False, False, False]


def test_seeded_resets_repeat_and_leave_the_global_rng_alone(env):
    state = torch.get_rng_state()
    a, b = roll(env, [5, 6, 7]), roll(env, [5, 6, 7])
    assert torch.equal(torch.get_rng_state(), state)  # the env draws from its own generator
    for f in ("obs0", "obs", "terms"):
        for x, y in zip(a[f], b[f], strict=True):
            torch.testing.assert_close(x, y)
    other = env.reset([8, 9, 10])
    assert not torch.equal(other, a["obs0"][0])
    assert env.state_dict() is None


def test_registry_prefix_and_errors():
    t = make_task(f"mjlab:{GO1}", level="hard")
    assert t.name == GO1 and t.bounds == (-1.0, 1.0) and t.defaults["n_envs"] == 50
    assert t.defaults["ppo_config"]["lr"] == 1e-3 and t.defaults["explore_every"] == 250
    with pytest.raises(TaskError, match="unknown mjlab task"):
        make_task("mjlab:No-Such-Task")
    with pytest.raises(TaskError, match="give success"):
        task("Mjlab-Cartpole-Balance")
    with pytest.raises(TaskError, match="not weight-0"):
        task(GO1, zero_weight_signs={"upright": -1})


def test_a_short_morse_training_run_completes(tmp_path):
    go1 = task(GO1, num_envs=2, env_cfg=short_cfg())
    res = morse.train(
        go1,
        method="constant",
        total_steps=2 * 24 * 2,
        seed=0,
        out=tmp_path / "run",
        n_envs=2,
        eval_episodes=2,
        learner={"hidden": [32, 32]},
    )
    assert res.env_steps >= 96 and 0.0 <= res.success_rate <= 1.0
    assert set(res.weights) == {"task", *go1.term_names}
