"""``go1-13obj``: mjlab's 13 Go1 terms against hand computations, the foot readings against MuJoCo, exact
resume, the task's Oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")
import mujoco

from morse.envs.go1_mjlab import Go1MjlabEnvs
from morse.envs.go1_mjlab_terms import TERMS_13OBJ, FeetState, MjlabTermParams, mjlab_raw_terms, update_peaks
from morse.envs.go1_model import assets_available, default_joint_pos
from morse.tasks.registry import make_task

needs_assets = pytest.mark.skipif(not assets_available(), reason="mjlab's Go1 model is not installed")


def _feet(n: int = 1, **kw) -> FeetState:
    base = dict(
        found=np.ones((n, 4)),
        height=np.full((n, 4), 0.023),
        vel_xy=np.zeros((n, 4, 2)),
        force=np.zeros((n, 4)),
        first_contact=np.zeros((n, 4), dtype=bool),
        current_air=np.zeros((n, 4)),
    )
    return FeetState(**{**base, **kw})


def _terms(command, feet=None, qpos=None, qvel=None, action=None, peak=None, angmom=None):
    p = MjlabTermParams()
    q0 = default_joint_pos()
    if qpos is None:
        qpos = np.zeros((1, 19))
        qpos[0, 3] = 1.0
        qpos[0, 7:] = q0
    limits = np.stack([q0 - 0.5, q0 + 0.5], axis=1)
    is_calf = np.array([i % 3 == 2 for i in range(12)])
    return mjlab_raw_terms(
        qpos,
        np.zeros((1, 18)) if qvel is None else qvel,
        np.zeros((1, 12)) if action is None else action,
        np.zeros((1, 12)),
        np.asarray(command, dtype=float).reshape(1, 3),
        feet or _feet(),
        np.zeros((1, 4)) if peak is None else peak,
        np.zeros((1, 3)) if angmom is None else angmom,
        q0,
        limits,
        is_calf,
        p,
    )


def test_tracking_upright_and_pose_match_mjlabs_kernels():
    qpos = np.zeros((1, 19))
    qpos[0, 3:7] = [math.cos(math.pi / 12), math.sin(math.pi / 12), 0, 0]  # rolled 30 degrees
    qpos[0, 7:] = default_joint_pos()
    qpos[0, 7] += 0.1  # one hip 0.1 rad off its default
    qpos[0, 9] += 0.7  # one calf 0.7 rad off: beyond its soft limit by 0.2
    qvel = np.zeros((1, 18))
    qvel[0, 0] = 0.5  # world x = body x (roll leaves x alone)
    qvel[0, 3:6] = [0.2, 0.0, 0.1]
    t = _terms([1.0, 0.0, 0.3], qpos=qpos, qvel=qvel, angmom=np.array([[0.1, 0.2, 0.2]]))
    assert t["track_linear_velocity"][0] == pytest.approx(math.exp(-0.25 / 0.25))
    assert t["track_angular_velocity"][0] == pytest.approx(math.exp(-(0.04 + 0.04) / 0.5))
    assert t["upright"][0] == pytest.approx(math.exp(-0.25 / 0.2))  # |g_xy|^2 = sin^2(30)
    # Walking regime (speed 1.3): std 0.3 for hips and thighs, 0.6 for calves; mean over 12 joints.
    assert t["pose"][0] == pytest.approx(math.exp(-((0.1 / 0.3) ** 2 + (0.7 / 0.6) ** 2) / 12))
    assert t["dof_pos_limits"][0] == pytest.approx(-0.2)
    assert t["angular_momentum"][0] == pytest.approx(-0.09)
    # The trunk's world angular velocity: (0.2, 0, 0.1) rolled 30 degrees about x.
    assert t["body_ang_vel"][0] == pytest.approx(-(0.2**2 + (0.1 * math.sin(math.pi / 6)) ** 2))
    assert set(t) == set(TERMS_13OBJ)
    standing = _terms([0.0, 0.0, 0.0], qpos=qpos)  # standing: std 0.05 / 0.1
    assert standing["pose"][0] == pytest.approx(math.exp(-((0.1 / 0.05) ** 2 + (0.7 / 0.1) ** 2) / 12))


def test_foot_terms_follow_mjlabs_definitions_and_command_gates():
    feet = _feet(
        found=np.array([[1.0, 1.0, 0.0, 0.0]]),
        height=np.array([[0.023, 0.023, 0.12, 0.05]]),
        vel_xy=np.array([[[0.3, 0.4], [0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]]),
        force=np.array([[80.0, 20.0, 0.0, 0.0]]),
        first_contact=np.array([[True, False, False, False]]),
        current_air=np.array([[0.0, 0.0, 0.3, 0.6]]),
    )
    peak = np.array([[0.05, 0.0, 0.0, 0.0]])
    t = _terms([0.6, 0.0, 0.0], feet=feet, peak=peak)
    assert t["foot_clearance"][0] == pytest.approx(-(0.077 * 0.5 + 0.077 * 0.0 + 0.02 * 1.0 + 0.05 * 2.0))
    assert t["foot_slip"][0] == pytest.approx(-0.25)  # only feet in contact: |v|^2 = 0.25 and 0
    assert t["foot_swing_height"][0] == pytest.approx(-((0.05 / 0.1 - 1) ** 2))  # the landing foot
    assert t["soft_landing"][0] == pytest.approx(-80.0)
    assert t["air_time"][0] == 1.0  # one foot airborne in (0.05, 0.5) s; command speed 0.6 > 0.5
    slow = _terms([0.3, 0.0, 0.0], feet=feet, peak=peak)
    assert slow["air_time"][0] == 0.0 and slow["foot_slip"][0] == pytest.approx(-0.25)  # 0.3 > 0.05
    still = _terms([0.0, 0.0, 0.0], feet=feet, peak=peak)
    assert all(
        still[k][0] == 0.0 for k in ("foot_clearance", "foot_slip", "foot_swing_height", "soft_landing")
    )


def test_peak_swing_heights_grow_in_the_air_and_reset_at_landing():
    peak = np.zeros((1, 4))
    for h in (0.05, 0.09, 0.07):
        scored, peak = update_peaks(peak, _feet(found=np.zeros((1, 4)), height=np.full((1, 4), h)))
    assert peak[0, 0] == pytest.approx(0.09)
    landing = _feet(first_contact=np.array([[True, False, False, False]]))
    scored, peak = update_peaks(peak, landing)
    assert scored[0, 0] == pytest.approx(0.09) and peak[0, 0] == 0.0 and peak[0, 1] == pytest.approx(0.09)


@needs_assets
def test_foot_readings_agree_with_mujoco_on_a_standing_robot():
    env = Go1MjlabEnvs(2, seed=1)
    for _ in range(60):
        out = env.step(torch.zeros(2, 12))
    assert not out.done.any()
    np.testing.assert_allclose(env.foot_height, 0.023, atol=3e-3)  # foot sites at the sphere's centre
    mass = float(env.model.body_subtreemass[env.model.body("trunk").id])
    total = env.foot_force.sum(axis=1)
    np.testing.assert_allclose(total, mass * 9.81, rtol=0.1)  # standing still: the feet carry the weight
    assert np.abs(env.foot_vel).max() < 0.05
    d = env.datas[0]
    mujoco.mj_forward(env.model, d)
    np.testing.assert_allclose(env.angmom[0], d.sensor("root_angmom").data, atol=1e-3)


@needs_assets
def test_resume_is_exact_and_the_terms_fire_under_random_actions():
    env = Go1MjlabEnvs(3, seed=4)
    g = torch.Generator().manual_seed(1)
    for _ in range(40):
        env.step(torch.randn(3, 12, generator=g) * 0.5)
    state = env.state_dict()
    actions = [torch.randn(3, 12, generator=g) * 0.5 for _ in range(230)]  # crosses the episode end
    first = [env.step(a) for a in actions]
    env2 = Go1MjlabEnvs(3, seed=77)
    env2.load_state_dict(state)
    for a, want in zip(actions, first, strict=True):
        got = env2.step(a)
        assert torch.equal(got.terms, want.terms) and torch.equal(got.obs, want.obs)
        assert torch.equal(got.done, want.done)
    assert any(bool(o.done.any()) for o in first)
    fired = torch.stack([o.terms for o in first]).abs().sum((0, 1)) > 0
    # Every term but dof_pos_limits (it needs a joint past 90 % of its range: these actions never get there).
    assert fired.tolist() == [name != "dof_pos_limits" for name in TERMS_13OBJ]


@needs_assets
def test_the_task_weights_are_mjlabs_go1_weights_over_two():
    task = make_task("go1-13obj", level="hard")
    assert task.terms == TERMS_13OBJ and task.bounds == (-1.0, 1.0)
    assert task.oracle["track_linear_velocity"] == 1.0 and task.oracle["foot_swing_height"] == 0.125
    assert task.oracle["air_time"] == 0.0 and task.oracle["soft_landing"] == pytest.approx(5e-6)
    env = task.make_vec_env(2, 0, "cpu")
    assert isinstance(env, Go1MjlabEnvs) and env.term_names == TERMS_13OBJ
