"""The torch quadcopter against closed forms: hover, free fall, a constant roll moment, resets, resume."""

from __future__ import annotations

import math

import pytest
import torch

from morse.envs.quadcopter import (
    Criteria,
    QuadcopterEnvs,
    QuadcopterParams,
    quat_rotate,
    quat_rotate_inverse,
)

P = QuadcopterParams()
HOVER = 2.0 / P.thrust_to_weight - 1.0  # thrust = m g


def _act(n: int, a0: float, roll: float = 0.0) -> torch.Tensor:
    a = torch.zeros(n, 4)
    a[:, 0], a[:, 1] = a0, roll
    return a


def test_hover_thrust_holds_the_body_at_rest_for_a_whole_episode():
    env = QuadcopterEnvs(3, seed=0)
    for _ in range(P.episode_steps - 1):
        out = env.step(_act(3, HOVER))
        assert not (out.terminated | out.truncated).any()
    torch.testing.assert_close(env.state.pos, torch.tensor([P.start] * 3), atol=1e-4, rtol=0)
    torch.testing.assert_close(out.obs[:, 6:9], torch.tensor([[0.0, 0.0, -1.0]] * 3))
    out = env.step(_act(3, HOVER))
    assert out.truncated.all() and not out.terminated.any()
    assert (out.length == P.episode_steps).all()


def test_zero_thrust_falls_as_semi_implicit_euler_predicts_and_terminates_below_z_min():
    env = QuadcopterEnvs(2, seed=0)
    dt, g, z0 = P.physics_dt, P.gravity, P.start[2]
    # z after n physics steps: z0 - g dt^2 n (n + 1) / 2; first control step k with z < z_min.
    k = next(k for k in range(1, 100) if z0 - g * dt**2 * (2 * k) * (2 * k + 1) / 2 < P.z_min)
    for step in range(1, k + 1):
        out = env.step(_act(2, -1.0))
        if step < k:
            n = 2 * step
            torch.testing.assert_close(
                env.state.pos[:, 2], torch.full((2,), z0 - g * dt**2 * n * (n + 1) / 2), atol=1e-5, rtol=0
            )
    assert out.terminated.all() and not out.truncated.any() and not out.success.any()
    assert (out.length == k).all()
    torch.testing.assert_close(env.state.pos, torch.tensor([P.start] * 2))  # reset after the end


def test_a_constant_roll_moment_spins_up_at_tau_over_ixx_and_rotates_the_thrust():
    env = QuadcopterEnvs(1, seed=0)
    steps = 5
    for _ in range(steps):
        env.step(_act(1, HOVER, roll=1.0))
    n = steps * P.decimation
    wx = P.moment_scale / P.inertia[0] * P.physics_dt * n
    torch.testing.assert_close(env.state.omega, torch.tensor([[wx, 0.0, 0.0]]), rtol=1e-5, atol=1e-6)
    angle = P.moment_scale / P.inertia[0] * P.physics_dt**2 * n * (n + 1) / 2  # integrated omega
    q = env.state.quat
    assert abs(float(q.norm()) - 1.0) < 1e-6
    torch.testing.assert_close(
        q, torch.tensor([[math.cos(angle / 2), math.sin(angle / 2), 0, 0]]), atol=2e-3, rtol=0
    )


def test_rotations_are_inverse_and_match_axis_angle():
    gen = torch.Generator().manual_seed(1)
    q = torch.randn(16, 4, generator=gen)
    q = q / q.norm(dim=1, keepdim=True)
    v = torch.randn(16, 3, generator=gen)
    torch.testing.assert_close(quat_rotate_inverse(q, quat_rotate(q, v)), v, atol=1e-5, rtol=0)
    a = 0.7  # about z: x -> (cos a, sin a, 0)
    qz = torch.tensor([[math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]])
    torch.testing.assert_close(
        quat_rotate(qz, torch.tensor([[1.0, 0, 0]])), torch.tensor([[math.cos(a), math.sin(a), 0]])
    )


def test_goals_are_seeded_within_the_box_and_terms_read_the_distance():
    a, b, c = QuadcopterEnvs(256, seed=4), QuadcopterEnvs(256, seed=4), QuadcopterEnvs(256, seed=5)
    assert torch.equal(a.goal, b.goal) and not torch.equal(a.goal, c.goal)
    assert (a.goal[:, :2].abs() <= P.goal_xy).all()
    assert ((a.goal[:, 2] >= P.goal_z[0]) & (a.goal[:, 2] <= P.goal_z[1])).all()
    out = a.step(_act(256, HOVER))
    d = (a.goal - a.state.pos).norm(dim=1)
    torch.testing.assert_close(
        out.terms[:, 0], (1 - torch.tanh(d / P.distance_scale)) * P.dt, atol=1e-6, rtol=0
    )
    assert (out.terms[:, 1:] <= 0).all()


def test_success_needs_the_time_limit_and_the_criteria():
    near = Criteria(distance=10.0 * 20 * P.dt)  # goals are within 10 m: hovering to the limit succeeds
    env = QuadcopterEnvs(4, seed=0, params=QuadcopterParams(episode_steps=20), criteria=near)
    total = torch.zeros(4, 3)
    d0 = (env.goal - env.state.pos).norm(dim=1)  # hovering: the distance stays what the reset drew
    for _ in range(20):
        out = env.step(_act(4, HOVER))
        total += out.terms
    torch.testing.assert_close(env.ended_distance, (d0 * 20 * P.dt).double(), atol=1e-4, rtol=0)
    assert out.success.all() and out.truncated.all()
    torch.testing.assert_close(out.term_sums, total.double(), atol=1e-6, rtol=0)
    strict = QuadcopterEnvs(
        4, seed=0, params=QuadcopterParams(episode_steps=20), criteria=Criteria(distance=0.01)
    )
    for _ in range(20):
        out = strict.step(_act(4, HOVER))
    assert not out.success.any() and out.truncated.all()


def test_ended_criteria_are_the_criteria_fields_of_the_episodes_that_ended():
    """The calibration's statistics (:class:`~morse.tasks.vec_env.CalibratableVecEnv`): ``distance`` is
    ``ended_distance``, the velocity criteria the negated term sums; 0 where no episode ended."""
    import dataclasses

    from morse.tasks.vec_env import CalibratableVecEnv

    env = QuadcopterEnvs(3, seed=0, params=QuadcopterParams(episode_steps=5))
    assert isinstance(env, CalibratableVecEnv)
    a = _act(3, HOVER, roll=0.3)
    a[0, 1] = 0.0
    out = env.step(a)
    ended = env.ended_criteria()
    assert list(ended) == [f.name for f in dataclasses.fields(Criteria)]
    assert all(v.dtype == torch.float64 and v.shape == (3,) and not v.any() for v in ended.values())
    for _ in range(4):
        out = env.step(a)
    ended = env.ended_criteria()
    assert out.truncated.all()
    torch.testing.assert_close(ended["distance"], env.ended_distance, rtol=0, atol=0)
    torch.testing.assert_close(ended["lin_vel"], -out.term_sums[:, 1], rtol=0, atol=0)
    torch.testing.assert_close(ended["ang_vel"], -out.term_sums[:, 2], rtol=0, atol=0)
    assert ended["ang_vel"][0] == 0.0 and (ended["ang_vel"][1:] > 0).all()  # only envs 1, 2 roll


def test_state_dict_resumes_bit_for_bit():
    gen = torch.Generator().manual_seed(0)
    acts = [torch.rand(8, 4, generator=gen) * 2 - 1 for _ in range(60)]
    ref = QuadcopterEnvs(8, seed=2, params=QuadcopterParams(episode_steps=25))
    for a in acts[:30]:
        ref.step(a)
    snap = ref.state_dict()
    tail_ref = [ref.step(a).obs for a in acts[30:]]
    other = QuadcopterEnvs(8, seed=99, params=QuadcopterParams(episode_steps=25))
    other.load_state_dict(snap)
    tail = [other.step(a).obs for a in acts[30:]]
    assert all(torch.equal(x, y) for x, y in zip(tail_ref, tail, strict=True))


def test_bad_actions_are_refused_with_the_shape():
    env = QuadcopterEnvs(2)
    with pytest.raises(ValueError, match=r"actions must be \[2, 4\], got \[2, 3\]"):
        env.step(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="num_envs must be >= 1"):
        QuadcopterEnvs(0)


def test_saturated_random_actions_keep_the_state_finite_and_the_rates_capped():
    gen = torch.Generator().manual_seed(3)
    env = QuadcopterEnvs(64, seed=1)
    for _ in range(400):
        env.step(torch.randint(0, 2, (64, 4), generator=gen).float() * 2 - 1)
        assert float(env.state.omega.norm(dim=1).max()) <= P.max_angular_speed * (1 + 1e-5)
    assert torch.isfinite(env.state.quat).all()


def test_seeded_resets_give_each_env_the_goal_of_its_seed_whatever_the_order():
    a, b = QuadcopterEnvs(4, seed=0), QuadcopterEnvs(4, seed=9)
    a.reset([11, 12], env_ids=[3, 1])
    b.reset([12, 11], env_ids=[1, 3])
    torch.testing.assert_close(a.goal[[1, 3]], b.goal[[1, 3]])
    assert not torch.equal(a.goal[1], a.goal[3])
    full = QuadcopterEnvs(4, seed=0).reset([1, 2, 3, 4])
    assert full.shape == (4, 12)
    with pytest.raises(ValueError, match="2 seeds for 4 envs"):
        a.reset([1, 2])


def test_the_task_trains_through_the_vectorised_path_and_evaluates_n_episodes():
    import morse

    task = morse.make_task("quadcopter", level="hard")
    assert task.name == "quadcopter-hard" and task.bounds == (-1.0, 1.0)
    assert task.weight_names == ["task", "distance_to_goal", "lin_vel", "ang_vel"]
    assert max(task.oracle.values()) == 1.0  # Isaac Lab's scales over the largest, ratios kept
    res = morse.train(task, method="morse", total_steps=4 * 50 * 24, seed=0, eval_episodes=30, progress=False)
    assert res.env_steps == 4 * 50 * 24 and 0.0 <= res.success_rate <= 1.0
    assert all(-1.0 <= v <= 1.0 for v in res.weights.values())
