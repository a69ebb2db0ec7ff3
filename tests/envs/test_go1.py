"""The batched MuJoCo Go1 (mjlab's model, the paper's A1 terms): model, standing, terms against hand
computations, commands, seeded resets, exact resume, success."""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import io
import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")
import mujoco

from morse.envs import go1_model
from morse.envs.go1 import Criteria, Go1Envs, Go1Params
from morse.envs.go1_model import JOINT_NAMES, assets_available, build_model, default_joint_pos, go1_xml
from morse.envs.go1_tasks import go1_task, oracle
from morse.envs.go1_terms import (
    TERMS_9OBJ,
    AirTime,
    CommandParams,
    Commands,
    TermParams,
    air_time_reward,
    raw_terms,
)
from morse.tasks.task import TaskError

needs_assets = pytest.mark.skipif(
    not assets_available(), reason="mjlab's Go1 model is not installed (pip install --no-deps mjlab==1.6.0)"
)
REPO = Path(__file__).resolve().parents[2]


def _quat(axis: str, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = math.cos(angle / 2)
    q["xyz".index(axis) + 1] = math.sin(angle / 2)
    return q


@needs_assets
def test_the_model_loads_from_the_installed_package_with_mjlabs_actuators():
    xml = go1_xml()
    package = Path(next(iter(importlib.util.find_spec("mjlab").submodule_search_locations)))
    assert xml.is_relative_to(package) and "site-packages" in xml.parts
    assert not list((REPO / "src").rglob("*.stl")) and not list((REPO / "src").rglob("go1.xml"))
    m = build_model()
    assert (m.nq, m.nv, m.nu) == (19, 18, 12)
    assert tuple(m.actuator(i).name for i in range(m.nu)) == JOINT_NAMES
    # go1_constants.py: kp = I w^2, kv = 2 zeta I w with I = rotor inertia * gear^2, w = 10 Hz, zeta = 2.
    w = 10 * 2.0 * 3.1415926535
    for i, name in enumerate(JOINT_NAMES):
        gear, effort = (9.0, 35.55) if "calf" in name else (6.0, 23.7)
        inertia = 0.000111842 * gear**2
        assert m.actuator_gainprm[i, 0] == pytest.approx(inertia * w**2)
        assert m.actuator_biasprm[i, :3] == pytest.approx([0.0, -inertia * w**2, -2 * 2.0 * inertia * w])
        assert tuple(m.actuator_forcerange[i]) == (-effort, effort) and not m.actuator_ctrllimited[i]
        assert m.dof_armature[m.jnt_dofadr[m.joint(name).id]] == pytest.approx(inertia)
    assert m.opt.timestep == 0.005 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.impratio == 10
    env = Go1Envs(2, seed=0)
    np.testing.assert_array_equal(default_joint_pos(), [0.1, 0.9, -1.8, -0.1, 0.9, -1.8] * 2)
    np.testing.assert_array_equal(env.qpos[:, 7:], np.tile(default_joint_pos(), (2, 1)))
    assert np.all((env.qpos[:, 2] >= 0.288) & (env.qpos[:, 2] <= 0.328))  # 0.278 + U(0.01, 0.05)


def test_a_missing_model_names_the_fix(monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    with pytest.raises(TaskError, match=r"make setup.*pip install --no-deps mjlab==1\.6\.0"):
        go1_model.go1_xml("go1-2obj")
    with pytest.raises(TaskError, match="go1-9obj"):
        go1_task(9)


@needs_assets
def test_a_standing_policy_stays_up_for_a_whole_episode():
    env = Go1Envs(4, seed=3, n_obj=9)
    zero = torch.zeros(4, 12)
    for t in range(249):
        out = env.step(zero)
        assert not out.done.any(), f"episode ended at step {t + 1}"
    assert np.all(env.qpos[:, 2] > 0.24) and env.unstable_resets == 0
    out = env.step(zero)
    assert out.truncated.all() and not out.terminated.any() and (out.length == 250).all()


def test_terms_match_hand_computations_on_a_constructed_state():
    p = TermParams()
    qpos = np.zeros((2, 19))
    qpos[0, 3:7] = _quat("z", math.pi / 2)  # yawed 90 degrees: body x = world y
    qpos[1, 3:7] = _quat("x", math.pi / 6)  # rolled 30 degrees
    qvel = np.zeros((2, 18))
    qvel[0, :6] = [0.0, 0.8, 0.1, 0.2, -0.1, 0.3]  # world linear velocity, body angular velocity
    qvel[1, :3] = [0.0, 0.0, 1.0]
    qacc = np.zeros((2, 18))
    qacc[:, 6:] = 3.0
    torque = np.full((2, 12), 2.0)
    action, prev = np.ones((2, 12)), np.zeros((2, 12))
    prev[1] = 0.5
    command = np.array([[0.5, 0.4, 0.1], [0.0, 0.0, 0.0]])
    air = np.array([-0.195, 0.0])
    t = raw_terms(qpos, qvel, qacc, torque, action, prev, command, air, p)
    # Env 0: v_b = (0.8, 0, 0.1); |v* - v|^2 = 0.3^2 + 0.4^2 = 0.25 -> exp(-0.25 / 0.25).
    s, c = math.sin(math.pi / 6), math.cos(math.pi / 6)
    expected = {
        "track_lin_vel_xy": [math.exp(-1.0), math.exp(-(s**2) / 0.25)],  # env 1: v_b = (0, s, c)
        "track_ang_vel_z": [math.exp(-0.04 / 0.25), 1.0],
        "lin_vel_z": [-0.01, -(c**2)],
        "ang_vel_xy": [-0.05, 0.0],
        "joint_torque": [-48.0, -48.0],
        "joint_acc": [-108.0, -108.0],
        "action_rate": [-12.0, -3.0],
        "feet_air_time": [-0.195, 0.0],
        "flat_orientation": [0.0, -(s**2)],  # g_b = (0, -sin, -cos)
    }
    assert set(t) == set(TERMS_9OBJ)
    for name, value in expected.items():
        np.testing.assert_allclose(t[name], value, atol=1e-12, err_msg=name)


def test_air_time_rewards_each_touchdown_once_by_its_air_phase():
    air, p = AirTime.zeros(1), TermParams()
    contact = np.ones((1, 4), dtype=bool)
    swing = contact.copy()
    swing[0, 0] = False
    for _ in range(2):
        air.update(contact, 0.005)
    for _ in range(60):  # foot 0 in the air for 0.3 s
        air.update(swing, 0.005)
    walk, turn = np.array([[0.5, 0.0, 0.0]]), np.array([[0.05, 0.0, 0.4]])
    air.update(contact, 0.005)  # touchdown: Isaac Lab / mjlab count the landing step, 0.305 s
    np.testing.assert_allclose(air_time_reward(air, walk, 0.02, p), [0.305 - 0.5])
    np.testing.assert_array_equal(air_time_reward(air, turn, 0.02, p), [0.0])  # |v*_xy| <= 0.1
    for _ in range(3):
        air.update(contact, 0.005)
    np.testing.assert_allclose(air_time_reward(air, walk, 0.02, p), [0.305 - 0.5])  # 0.02 s in contact
    air.update(contact, 0.005)
    np.testing.assert_array_equal(air_time_reward(air, walk, 0.02, p), [0.0])  # counted once


@needs_assets
def test_step_terms_are_the_raw_terms_times_dt_and_2obj_are_9objs_columns():
    envs = {n: Go1Envs(3, seed=7, n_obj=n) for n in (2, 9)}
    gen = torch.Generator().manual_seed(0)
    for _ in range(12):
        a = 0.3 * torch.randn(3, 12, generator=gen)
        cmd = envs[9].commands.vel.copy()
        prev = envs[9].action.copy()
        out = {n: e.step(a) for n, e in envs.items()}
        e = envs[9]
        raw = raw_terms(
            e.qpos, e.qvel, e.qacc, e.torque, e.action, prev, cmd, out[9].terms[:, 7].double().numpy() / 0.02,
            TermParams(),
        )  # fmt: skip
        expect = np.stack([raw[n] for n in TERMS_9OBJ], axis=1) * 0.02
        np.testing.assert_allclose(out[9].terms.numpy(), expect, rtol=1e-6, atol=1e-9)
        torch.testing.assert_close(out[2].terms, out[9].terms[:, [0, 6]], rtol=0, atol=0)


@needs_assets
def test_observation_matches_mujocos_imu_sensors_after_a_forward_pass():
    env = Go1Envs(2, seed=1)
    gen = torch.Generator().manual_seed(1)
    for _ in range(15):
        out = env.step(0.5 * torch.randn(2, 12, generator=gen))
    for i, d in enumerate(env.datas):
        fresh = copy.copy(d)
        mujoco.mj_forward(env.model, fresh)
        lin = fresh.sensordata[env.model.sensor("imu_lin_vel").adr[0] :][:3]
        gyro = fresh.sensordata[env.model.sensor("imu_ang_vel").adr[0] :][:3]
        up = fresh.sensordata[env.model.sensor("imu_upvector").adr[0] :][:3]
        obs = out.obs[i].double().numpy()
        np.testing.assert_allclose(obs[0:3], lin, atol=1e-5)
        np.testing.assert_allclose(obs[3:6], gyro, atol=1e-5)
        np.testing.assert_allclose(obs[6:9], -up, atol=1e-5)  # projected gravity
        np.testing.assert_allclose(obs[9:21], d.qpos[7:] - default_joint_pos(), atol=1e-6)
        np.testing.assert_allclose(obs[33:45], env.action[i], atol=1e-6)
        np.testing.assert_allclose(obs[45:48], env.commands.vel[i], atol=1e-6)


def test_commands_follow_mjlabs_sampler():
    p = CommandParams()
    cmds = Commands(4000, p)
    rng = np.random.default_rng(0)
    for i in range(4000):
        cmds.resample(i, rng)
    assert np.all((cmds.time_left >= 3.0) & (cmds.time_left <= 8.0))
    assert abs(cmds.is_heading.mean() - 0.3) < 0.03 and abs(cmds.is_standing.mean() - 0.1) < 0.02
    forward = (cmds.vel[:, 1] == 0.0) & (cmds.vel[:, 2] == 0.0)
    assert abs(forward.mean() - 0.2) < 0.03 and np.all(cmds.vel[forward, 0] >= 0.3)
    assert np.abs(cmds.vel[:, :2]).max() <= 1.0 and np.abs(cmds.vel[:, 2]).max() <= 0.5
    idx = np.arange(4000)
    cmds.update(idx, np.zeros(4000))
    steer = cmds.is_heading & ~cmds.is_standing
    expected = np.clip(0.5 * cmds.heading_target[steer], -0.5, 0.5)  # heading error at yaw 0
    np.testing.assert_allclose(cmds.vel[steer, 2], expected)
    assert np.all(cmds.vel[cmds.is_standing] == 0.0)


@needs_assets
def test_commands_resample_deterministically_by_seed():
    a, b, c = Go1Envs(3, seed=11), Go1Envs(3, seed=11), Go1Envs(3, seed=12)
    np.testing.assert_array_equal(a.commands.vel, b.commands.vel)
    assert not np.array_equal(a.commands.vel, c.commands.vel)
    for e in (a, b):
        e.commands.time_left[:] = [0.01, 0.03, 100.0]  # env 0 redraws at the first step, env 1 at the second
    zero = torch.zeros(3, 12)
    first = a.commands.state_dict()
    for step in (1, 2):
        a.step(zero), b.step(zero)
        for key, value in a.commands.state_dict().items():
            np.testing.assert_array_equal(value, b.commands.state_dict()[key], err_msg=key)
        redrawn = (a.commands.time_left >= 3.0 - 2 * 0.02) & (a.commands.time_left <= 8.0)
        np.testing.assert_array_equal(redrawn, [True, step == 2, False])
    assert a.commands.heading_target[0] != first["heading_target"][0]
    assert a.commands.heading_target[2] == first["heading_target"][2]


@needs_assets
def test_seeded_resets_are_reproducible_and_leave_other_envs_alone():
    a, b = Go1Envs(3, seed=0), Go1Envs(3, seed=99)
    torch.testing.assert_close(a.reset([5, 6, 7]), b.reset([5, 6, 7]), rtol=0, atol=0)
    gen = torch.Generator().manual_seed(2)
    for _ in range(10):
        act = 0.4 * torch.randn(3, 12, generator=gen)
        oa, ob = a.step(act), b.step(act)
        torch.testing.assert_close(oa.obs, ob.obs, rtol=0, atol=0)
        torch.testing.assert_close(oa.terms, ob.terms, rtol=0, atol=0)
    before = a.qpos.copy()
    obs = a.reset([42], env_ids=[1])
    np.testing.assert_array_equal(a.qpos[[0, 2]], before[[0, 2]])
    torch.testing.assert_close(obs[1], Go1Envs(1, seed=3).reset([42])[0], rtol=0, atol=0)
    assert int(a.episode.length[1]) == 0 and int(a.episode.length[0]) == 10


@needs_assets
def test_state_dict_resumes_bit_for_bit_across_automatic_resets():
    params = Go1Params(episode_steps=15)  # the continuation crosses resets (the generators' states)
    a = Go1Envs(3, seed=4, n_obj=9, params=params)
    gen = torch.Generator().manual_seed(3)
    acts = [0.5 * torch.randn(3, 12, generator=gen) for _ in range(40)]
    for act in acts[:10]:
        a.step(act)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    ref = [a.step(act) for act in acts[10:]]
    b = Go1Envs(3, seed=123, n_obj=9, params=params)
    buf.seek(0)
    b.load_state_dict(torch.load(buf, weights_only=False))
    for r, act in zip(ref, acts[10:], strict=True):
        o = b.step(act)
        for f in ("obs", "final_obs", "terms", "terminated", "truncated", "success", "length", "term_sums"):
            torch.testing.assert_close(getattr(o, f), getattr(r, f), rtol=0, atol=0, msg=f)
    assert sum(int(r.done.sum()) for r in ref) >= 3


@needs_assets
def test_success_needs_survival_and_both_criteria_on_a_synthetic_episode():
    params = Go1Params(episode_steps=10)
    c = 0.1
    # Actions alternating +c / -c: |a_0 - 0|^2 = 12 c^2, then 12 (2c)^2 per step: sum 12 c^2 + 9 * 48 c^2.
    rate = 12 * c**2 + 9 * 48 * c**2
    acts = [torch.full((2, 12), c * (-1) ** t) for t in range(10)]

    def run(crit: Criteria) -> tuple[torch.Tensor, Go1Envs]:
        env = Go1Envs(2, seed=5, params=params, criteria=crit)
        for act in acts:
            out = env.step(act)
        assert out.truncated.all()
        return out, env

    out, env = run(Criteria())
    assert out.success.all()
    ended = env.ended_criteria()  # the calibration's statistics, keyed by the Criteria's fields
    assert list(ended) == ["tracking_error", "action_rate"] == [f.name for f in dataclasses.fields(Criteria)]
    assert ended["tracking_error"] is env.ended_tracking_error
    assert ended["action_rate"] is env.ended_action_rate
    np.testing.assert_allclose(env.ended_action_rate.numpy(), [rate, rate], rtol=1e-6)
    np.testing.assert_allclose(-out.term_sums[:, 1].numpy() / 0.02, [rate, rate], rtol=1e-6)
    err = env.ended_tracking_error.numpy()
    assert np.all(err > 0)
    assert run(Criteria(action_rate=rate * 1.001))[0].success.all()
    assert not run(Criteria(action_rate=rate * 0.999))[0].success.any()
    between = float(err.min() + err.max()) / 2
    ok = run(Criteria(tracking_error=between))[0].success.numpy()
    np.testing.assert_array_equal(ok, err < between)
    # A fall ends the episode as terminated: never a success.
    env = Go1Envs(1, seed=5, params=params)
    d = env.datas[0]
    d.qpos[3:7] = _quat("x", math.radians(100))
    out = env.step(torch.zeros(1, 12))
    assert out.terminated.all() and not out.success.any() and int(out.length[0]) == 1


@needs_assets
def test_the_tasks_carry_the_tables_oracle_and_the_papers_isaac_settings():
    t2, t9 = go1_task(2), go1_task(9, level="hard")
    assert t2.terms == ("track_lin_vel_xy", "action_rate") and t2.bounds == (0.0, 1.0)
    assert t9.terms == TERMS_9OBJ and t9.bounds == (-1.0, 1.0) and t9.name == "go1-9obj-hard"
    assert oracle(2) == pytest.approx({"track_lin_vel_xy": 1.0, "action_rate": 0.01 / 1.5})
    o9 = oracle(9)
    assert max(o9.values()) == 1.0 and o9["flat_orientation"] == 1.0
    assert o9["track_lin_vel_xy"] / o9["track_ang_vel_z"] == pytest.approx(2.0)
    assert o9["joint_acc"] == pytest.approx(2.5e-7 / 2.5) and o9["feet_air_time"] == pytest.approx(0.1)
    d = t2.defaults
    assert (d["n_envs"], d["episode_steps"], d["grad_every"], d["explore_every"]) == (50, 250, 20, 250)
    assert d["ppo_config"] == {
        "n_epochs": 20, "lr": 1e-3, "batch_size": 300, "desired_kl": 0.01, "vf_coef": 1.0, "ent_coef": 0.01,
    }  # fmt: skip
    calibrated = Criteria(tracking_error=0.3, action_rate=55.0)
    env = go1_task(9, criteria=calibrated).make_vec_env(2, 0, "cpu")
    assert env.criteria == calibrated and env.term_names == TERMS_9OBJ
    with pytest.raises(TaskError, match="unknown level"):
        go1_task(2, level="medium")
    with pytest.raises(TaskError, match="n_obj"):
        go1_task(3)


@needs_assets
def test_the_task_trains_through_the_vectorised_path_and_evaluates_n_episodes():
    import morse

    res = morse.train(go1_task(2, level="hard"), method="morse", total_steps=2 * 50 * 24, seed=0,
                      eval_episodes=4, progress=False)  # fmt: skip
    assert res.env_steps == 2 * 50 * 24 and 0.0 <= res.success_rate <= 1.0
    assert set(res.weights) == {"task", "track_lin_vel_xy", "action_rate"}
    assert all(-1.0 <= v <= 1.0 for v in res.weights.values())
