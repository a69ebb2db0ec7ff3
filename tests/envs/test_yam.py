"""The batched MuJoCo YAM arm (mjlab's model, the paper's Reach and Lift terms): model, terms against hand
computations, goals, seeded resets, termination, exact resume, success, the registered tasks."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")
import mujoco

from morse.envs import yam_model
from morse.envs.yam import LiftCriteria, ReachCriteria, YamEnvs
from morse.envs.yam_model import ARM_JOINTS, GRIPPER_JOINT, assets_available, build_model, drive_of, yam_xml
from morse.envs.yam_tasks import oracle, yam_task
from morse.envs.yam_terms import TermParams, lift_terms, quat_error, reach_terms
from morse.tasks.registry import make_task
from morse.tasks.task import TaskError

needs_assets = pytest.mark.skipif(
    not assets_available(), reason="mjlab's YAM model is not installed (pip install --no-deps mjlab==1.6.0)"
)
REPO = Path(__file__).resolve().parents[2]


@needs_assets
def test_the_model_loads_from_the_installed_package_with_mjlabs_actuators():
    xml = yam_xml()
    package = Path(next(iter(importlib.util.find_spec("mjlab").submodule_search_locations)))
    assert xml.is_relative_to(package) and not list((REPO / "src").rglob("yam.xml"))
    arm, lift = build_model(False), build_model(True)
    assert (arm.nq, arm.nu) == (8, 7) and (lift.nq, lift.nv) == (15, 14)
    assert tuple(arm.actuator(i).name for i in range(arm.nu)) == (*ARM_JOINTS, GRIPPER_JOINT)
    # yam_constants.py: kp = I w^2, kv = 2 zeta I w; joint1 is a DM 4340 (28 N m), joint6 a DM 4310 (10 N m).
    w = 2 * 2.0 * 3.1415926535
    assert arm.actuator_gainprm[0, 0] == pytest.approx(0.123153 * w**2)
    assert arm.actuator_biasprm[0, 2] == pytest.approx(-2 * 2.0 * 0.123153 * w)
    assert tuple(arm.actuator_forcerange[0]) == (-28.0, 28.0) and tuple(arm.actuator_forcerange[5]) == (
        -10,
        10,
    )
    # The gripper: the crank reflected to the slide joint (F = tau / r), at 10 % force; mjlab's action scale.
    r = 0.071 / 2.7
    assert arm.actuator_forcerange[6, 1] == pytest.approx(10.0 / r * 0.1)
    assert drive_of("joint1").action_scale == pytest.approx(0.25 * 28.0 / (0.123153 * w**2))
    assert arm.opt.timestep == 0.005 and arm.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    # GRIPPER_ONLY_COLLISION: the arm links never collide, fingertips are soft and grippy.
    assert arm.geom("link2_1_collision").contype == 0 and arm.geom("lf_down6_collision").condim == 6
    assert arm.geom("link6_1_collision").contype == 1 and arm.geom("lf_down1_collision").condim == 3


def test_a_missing_model_names_the_fix(monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    with pytest.raises(TaskError, match=r"YAM.*make setup.*pip install --no-deps mjlab==1\.6\.0"):
        yam_model.yam_xml("reach")
    with pytest.raises(TaskError, match="'lift'"):
        yam_task("lift")


def test_reach_and_lift_terms_match_hand_computations():
    p = TermParams()
    ee, goal = np.array([[0.3, 0.0, 0.2]]), np.array([[0.3, 0.04, 0.17]])  # 5 cm apart
    half = math.sin(0.3), math.cos(0.3)  # a 0.6 rad rotation about z
    q, q_goal = np.array([[1.0, 0, 0, 0]]), np.array([[half[1], 0, 0, half[0]]])
    a, prev = np.array([[1.0, 0, 0, 0, 0, 2.0]]), np.zeros((1, 6))
    t = reach_terms(ee, q, goal, q_goal, a, prev, p)
    assert t["position_error"][0] == pytest.approx(-0.05)
    assert t["position_fine"][0] == pytest.approx(1 - math.tanh(0.5))
    assert t["orientation_error"][0] == pytest.approx(-0.6)
    assert t["action_rate"][0] == pytest.approx(-5.0)
    assert quat_error(q_goal, -q_goal)[0] == pytest.approx(0.0, abs=1e-6)  # q and -q are one rotation
    obj = np.array([[0.3, 0.0, 0.05], [0.3, 0.0, 0.02]])  # lifted 5 cm / resting on the ground
    lt = lift_terms(
        np.array([[0.3, 0.0, 0.1]] * 2),
        obj,
        np.array([[0.3, 0.0, 0.35]] * 2),
        a[:, :2].repeat(2, 0),
        prev[:, :2].repeat(2, 0),
        p,
    )
    assert lt["reaching_object"] == pytest.approx([1 - math.tanh(0.5), 1 - math.tanh(0.8)])
    np.testing.assert_array_equal(lt["lifting_object"], [1.0, 0.0])
    assert lt["object_goal"] == pytest.approx([1 - math.tanh(1.0), 0.0])
    assert lt["object_goal_fine"] == pytest.approx([1 - math.tanh(6.0), 0.0])


@needs_assets
@pytest.mark.parametrize("task", ["reach", "lift"])
def test_seeded_resets_repeat_and_steps_report_the_raw_terms_times_dt(task):
    env, other = YamEnvs(3, seed=5, task=task), YamEnvs(3, seed=6, task=task)
    obs = env.reset([1, 2, 3])
    np.testing.assert_array_equal(obs.numpy(), other.reset([1, 2, 3]).numpy())
    assert not np.array_equal(obs.numpy(), other.reset([4, 5, 6]).numpy())
    a = torch.full((3, env.n_act), 0.3)
    out = env.step(a)
    raw, _ = env._raw_terms(a.double().numpy())
    for k, name in enumerate(env.term_names):
        np.testing.assert_allclose(out.terms[:, k].numpy(), raw[name] * 0.02, rtol=1e-5, atol=1e-8)
    assert out.obs.shape == (3, env.obs_dim) and not out.done.any()


@needs_assets
def test_reach_goals_are_reachable_poses_above_the_floor():
    env = YamEnvs(64, seed=0, task="reach")
    assert (env.goal_pos[:, 2] >= 0.08).all()
    assert np.allclose(np.linalg.norm(env.goal_quat, axis=1), 1.0)
    # Reachable: each goal is the site's pose at joint positions drawn around home (the generator's first
    # draw where that pose clears the floor).
    r = np.asarray(env.p.goals.reach_joint_range)
    d = mujoco.MjData(env.model)
    for seed in range(10):
        q = np.random.default_rng(seed).uniform(-r, r) + env.home[:6]
        d.qpos[:] = env.home
        d.qpos[:6] = np.clip(q, env._arm_limits[:, 0], env._arm_limits[:, 1])
        mujoco.mj_kinematics(env.model, d)
        if d.site("grasp_site").xpos[2] >= 0.08:
            break
    pos, quat = env._reach_goal(np.random.default_rng(seed))
    np.testing.assert_allclose(pos, d.site("grasp_site").xpos)
    want = np.zeros(4)
    mujoco.mju_mat2Quat(want, d.site("grasp_site").xmat)
    np.testing.assert_allclose(quat, want)


@needs_assets
def test_pressing_the_wrist_into_the_ground_terminates_the_episode():
    env = YamEnvs(1, seed=0, task="lift")
    # Shoulder and elbow driven hard towards the floor: the wrist hits the ground within the episode.
    a = torch.zeros(1, 7)
    a[0, 1], a[0, 2] = 10.0, -10.0
    for _ in range(250):
        out = env.step(a)
        if out.done.any():
            break
    assert bool(out.terminated[0]) and not bool(out.success[0]) and int(out.length[0]) < 250


@needs_assets
def test_success_follows_the_criteria_and_the_ended_statistics():
    loose = YamEnvs(2, seed=0, task="reach", criteria=ReachCriteria())
    strict = YamEnvs(2, seed=0, task="reach", criteria=ReachCriteria(position_error=1e-4))
    a = torch.zeros(2, 6)
    for _ in range(250):
        lo, st = loose.step(a), strict.step(a)
    assert lo.truncated.all() and lo.success.all() and not st.success.any()
    stats = loose.ended_criteria()
    assert list(stats) == [f.name for f in dataclasses.fields(ReachCriteria)]
    assert (stats["position_error"] > 0).all() and (stats["action_rate"] == 0).all()  # zero actions: no rate
    # A resting cube never lifts: the lift terms stay 0 and its mean distance is the goal's from the ground.
    env = YamEnvs(2, seed=1, task="lift", criteria=LiftCriteria())
    for _ in range(250):
        out = env.step(torch.zeros(2, 7))
        assert (out.terms[:, 1:4] == 0).all()
    assert (env.ended_criteria()["object_error"] > 0.1).all()


@needs_assets
@pytest.mark.parametrize("task", ["reach", "lift"])
def test_resume_continues_bit_for_bit(task):
    env = YamEnvs(4, seed=2, task=task)
    g = torch.Generator().manual_seed(0)
    for _ in range(30):
        env.step(torch.randn(4, env.n_act, generator=g))
    state = env.state_dict()
    actions = [torch.randn(4, env.n_act, generator=g) for _ in range(240)]  # crosses the episode end
    first = [env.step(a) for a in actions]
    env2 = YamEnvs(4, seed=99, task=task)
    env2.load_state_dict(state)
    for a, want in zip(actions, first, strict=True):
        got = env2.step(a)
        assert torch.equal(got.obs, want.obs) and torch.equal(got.terms, want.terms)
        assert torch.equal(got.success, want.success) and torch.equal(got.done, want.done)


@needs_assets
def test_the_registered_tasks_carry_isaac_labs_weights_and_the_papers_schedule():
    reach, lift = make_task("reach", level="hard"), make_task("lift", level="easy")
    assert reach.terms == ("position_error", "position_fine", "orientation_error", "action_rate")
    assert reach.oracle == pytest.approx(
        {"position_error": 1.0, "position_fine": 0.5, "orientation_error": 0.5, "action_rate": 5e-4}
    )
    assert oracle("lift")["object_goal"] == 1.0 and oracle("lift")["lifting_object"] == pytest.approx(15 / 16)
    assert reach.bounds == (-1.0, 1.0) and lift.bounds == (0.0, 1.0)
    assert (reach.defaults["grad_every"], reach.defaults["explore_every"]) == (20, 250)
    assert (lift.defaults["grad_every"], lift.defaults["explore_every"]) == (50, 500)
    with pytest.raises(TaskError, match="LiftCriteria"):
        yam_task("lift", criteria=ReachCriteria())
    with pytest.raises(ValueError, match="criteria must be a ReachCriteria"):
        YamEnvs(1, task="reach", criteria=LiftCriteria())
    with pytest.raises(TaskError, match="unknown level 'medium'"):
        yam_task("reach", level="medium")
