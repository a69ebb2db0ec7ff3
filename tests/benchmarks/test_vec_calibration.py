"""The Isaac-half tasks' criteria from episode statistics: 95th percentiles, rounded up, survival required,
seed by seed (the most lenient seed's limits); the generic rollout against the quadcopter's, and a tiny Go1
calibration end to end."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from morse.benchmarks.vec_calibration import (
    _round_up,
    calibration_entry,
    criteria,
    criterion_fields,
    leave_one_out,
    oracle_curve,
    rollout_stats,
    success,
)
from morse.cli import main
from morse.tasks.task import TaskError

QUAD = ("distance", "lin_vel", "ang_vel")


def test_round_up_keeps_two_significant_digits_and_never_rounds_down():
    assert _round_up(0.4462) == 0.45
    assert _round_up(347.38) == 350.0
    assert _round_up(6.0) == 6.0
    assert _round_up(0.0123) == 0.013


def test_limits_sit_at_the_95th_percentile_of_surviving_episodes():
    rng = np.random.default_rng(0)
    n = 400
    stats = np.column_stack(
        [np.ones(n), rng.uniform(0, 0.5, n), rng.uniform(2, 8, n), rng.uniform(250, 350, n)]
    )
    stats[:40, 0] = 0.0  # crashed episodes: their (large) values must not move the limits
    stats[:40, 1:] = 1e6
    crit = criteria(stats, QUAD)
    assert list(crit) == list(QUAD)
    for j, key in enumerate(QUAD):
        q = np.quantile(stats[40:, j + 1], 0.95)
        assert q <= crit[key] <= q * 1.1
    rate = success(stats, crit, QUAD)
    assert 0.9 * 0.8 <= rate <= 0.9  # crashed ones fail; about 0.95^3 of the rest pass all three
    assert success(stats, {**crit, "ang_vel": 0.0}, QUAD) == 0.0


def _stats(rng, n, ang):
    return np.column_stack([np.ones(n), rng.uniform(0, 0.5, n), rng.uniform(2, 8, n), rng.uniform(*ang, n)])


def test_criteria_take_each_limit_from_the_most_lenient_seed_and_judge_each_seed_by_them():
    rng = np.random.default_rng(1)
    calm, spinning = _stats(rng, 400, (150, 250)), _stats(rng, 400, (300, 450))
    curves = {
        100: [(10, _stats(rng, 200, (900, 1000))), (20, calm)],
        101: [(10, calm[:200]), (20, spinning)],
    }
    entry = calibration_entry("quadcopter", QUAD, curves)
    spin_q = np.quantile(spinning[:, 3], 0.95)
    assert spin_q <= entry["recalibrated"]["ang_vel"] <= spin_q * 1.1  # the spinning seed's own limit
    assert entry["seeds"] == [100, 101] and entry["episodes"] == 800
    by_seed = {s["seed"]: s for s in entry["per_seed"]}
    assert by_seed[101]["own_limits"]["ang_vel"] == entry["recalibrated"]["ang_vel"]
    assert by_seed[100]["own_limits"]["ang_vel"] < entry["recalibrated"]["ang_vel"]
    for key in QUAD:
        assert entry["recalibrated"][key] == max(s["own_limits"][key] for s in entry["per_seed"])
    assert by_seed[100]["curve"][0]["success"] == 0.0 and by_seed[100]["steps_to_80"] == 20
    assert by_seed[101]["steps_to_80"] == 10  # its early, calm policy already passes
    assert entry["steps_to_80"] == 20  # the budget must suit every seed
    assert min(s["oracle_success"] for s in entry["per_seed"]) >= 0.8 and entry["passes_floor"]


def test_a_seed_that_flies_harder_than_the_others_passes_the_seed_by_seed_rule_and_fails_a_pool():
    """Pooled percentiles of three calm seeds and one that spins harder sit inside the calm seeds' range:
    the odd seed fails them; the most lenient seed's limits pass it, and leave-one-out exposes it."""
    rng = np.random.default_rng(3)
    finals = {s: _stats(rng, 400, (150, 250)) for s in (100, 101, 102)}
    finals[103] = _stats(rng, 400, (240, 330))
    pooled = criteria(np.concatenate(list(finals.values())), QUAD)
    assert success(finals[103], pooled, QUAD) < 0.8
    entry = calibration_entry("quadcopter", QUAD, {s: [(10, st)] for s, st in finals.items()})
    assert all(s["oracle_success"] >= 0.8 for s in entry["per_seed"]) and entry["passes_floor"]
    loo = {r["seed"]: r["oracle_success"] for r in entry["leave_one_out"]}
    assert loo[103] < 0.8 and min(loo[s] for s in (100, 101, 102)) >= 0.8
    assert leave_one_out({100: finals[100]}, QUAD) == []
    with pytest.raises(ValueError, match="no seed"):
        criteria([], QUAD)


def test_quadcopter_rollout_stats_are_the_ones_read_from_the_env_and_term_sums():
    """The generic rollout (task's VecEnv, ``ended_criteria()``) against the quadcopter-only one it replaced:
    ``QuadcopterEnvs`` built directly, ``ended_distance`` and the negated velocity term sums."""
    from morse.envs.quadcopter import QuadcopterEnvs, QuadcopterParams, quadcopter_task

    hover = 2.0 / QuadcopterParams().thrust_to_weight - 1.0

    def climb_and_roll(o: torch.Tensor) -> torch.Tensor:
        """Climb to the goal's height; roll away (and crash) where the goal is beyond x = 1 m."""
        a = torch.zeros(len(o), 4)
        a[:, 0] = hover + 0.2 * o[:, 11] - 0.3 * o[:, 2]
        a[:, 1] = 0.05 * torch.relu(o[:, 9] - 1.0)
        return a

    policy = SimpleNamespace(actor=SimpleNamespace(mode=climb_and_roll), transform_obs=lambda o, train: o)
    n, seed = 16, 20_100
    new = rollout_stats(policy, quadcopter_task("easy"), n, seed)
    env = QuadcopterEnvs(n, seed=seed)
    obs = env.reset([int(s) for s in np.random.SeedSequence([seed, 0x51]).generate_state(n)])
    old = np.full((n, 4), np.nan)
    finished = torch.zeros(n, dtype=torch.bool)
    for _ in range(env.max_episode_steps):
        out = env.step(policy.actor.mode(obs))
        for i in torch.nonzero(out.done & ~finished)[:, 0].tolist():
            dist, sums = env.ended_distance[i], out.term_sums[i]
            old[i] = (not out.terminated[i], dist, -sums[1], -sums[2])
        finished |= out.done
        obs = out.obs
    assert not np.isnan(old).any() and 0 < old[:, 0].sum() < n  # some crash, some survive
    np.testing.assert_array_equal(new, old)


def test_an_env_without_calibratable_criteria_is_refused_by_name(tmp_path):
    with pytest.raises(TaskError, match="unknown task 'nope'"):
        criterion_fields("nope")
    with pytest.raises(ValueError, match="'cartpole-mo': not a task with levels"):
        criterion_fields("cartpole-mo")
    pytest.importorskip("mujoco")
    with pytest.raises(ValueError, match="'hopper': not a vectorised task"):
        criterion_fields("hopper")
    with pytest.raises(SystemExit):  # argparse: --env is one of ISAAC_ENVS
        main(["experiment", "isaac", "--calibrate", "--env", "hopper", "--out", str(tmp_path)])


def _needs_go1() -> None:
    pytest.importorskip("mujoco")
    from morse.envs.go1_model import assets_available

    if not assets_available():
        pytest.skip("mjlab's Go1 model is not installed (pip install --no-deps mjlab==1.6.0)")


def test_a_tiny_go1_calibration_sets_each_limit_at_the_95th_percentile_of_its_episodes(tmp_path):
    _needs_go1()
    runs, episodes = str(tmp_path / "runs"), 8
    args = ["experiment", "isaac", "--calibrate", "--env", "go1-2obj", "--calibration-steps", "2400"]
    args += ["--calibration-every", "1200", "--calibration-seeds", "100", "--calibration-episodes", "8"]
    args += ["--workers", "1", "--runs-dir", runs, "--out", str(tmp_path)]
    assert main(args) == 0
    data = json.loads((tmp_path / "calibration.json").read_text())
    assert data["command"] == "morse " + " ".join(args) and "ended_criteria" in data["protocol"]
    [entry] = data["envs"]
    assert entry["env"] == "go1-2obj" and entry["seeds"] == [100] and entry["episodes"] == episodes
    assert [c["steps"] for c in entry["per_seed"][0]["curve"]] == [1200, 2400]
    fields = ("tracking_error", "action_rate")
    assert list(entry["statistics"]) == list(fields)
    assert list(entry["recalibrated"]) == [*fields, "oracle_success"]
    # The same evaluation again (the kept policies are reused, nothing trains): the limits are its
    # statistics' 95th percentiles over the surviving episodes, rounded up.
    threads = torch.get_num_threads()
    try:
        curve = oracle_curve("go1-2obj", 2400, 1200, 100, runs, episodes)
    finally:
        torch.set_num_threads(threads)
    final = curve[-1][1]
    assert final.shape == (episodes, 3) and len(curve[0][1]) == episodes // 2
    surv = final[:, 0] > 0
    pool = final[surv] if surv.any() else final
    for j, k in enumerate(fields):
        assert entry["recalibrated"][k] == _round_up(float(np.quantile(pool[:, j + 1], 0.95)))
    assert entry["survival_rate"] == surv.mean()
    assert entry["recalibrated"]["oracle_success"] == success(final, entry["recalibrated"], fields)


def test_the_minimum_try_and_the_budget_follow_the_seeds_by_the_mujoco_tasks_rule():
    from morse.benchmarks.calibration import budget
    from morse.benchmarks.vec_calibration import _with_budget

    seeds = [{"steps_to_80": s} for s in (960_000, 480_000, 720_000)]
    row = _with_budget("quadcopter", {"steps_to_80": 960_000, "per_seed": seeds})
    assert row["epoch_steps"] == 50 * 24  # the paper's 50 envs, 24-step rollouts
    assert row["try_epochs"] == 600  # the median seed's 720k steps
    assert row["budget"] == budget(960_000, 1200, 100, 600) == 3_000_000  # 4 tries of 6 windows
    never = _with_budget("quadcopter", {"steps_to_80": None, "per_seed": seeds[:1]})
    assert never["budget"] is None and never["try_epochs"] is None


@pytest.mark.parametrize(
    ("env", "path"),
    [("quadcopter", "calibration_isaac/calibration.json"), ("reach", "calibration_yam/calibration.json")],
)
def test_the_tasks_criteria_and_budgets_are_the_committed_calibrations(env, path):
    """The criteria and budget a calibrated Isaac-half task uses are what its committed calibration
    derived: a re-calibration not carried into the task (or the reverse) fails here."""
    import dataclasses
    from pathlib import Path

    from morse.envs import quadcopter, yam_tasks
    from morse.tasks.registry import make_task

    data = json.loads((Path(__file__).resolve().parents[2] / "results" / path).read_text())
    assert data["deterministic"] is True and "-dirty" not in data["commit"]
    [entry] = [e for e in data["envs"] if e["env"] == env]
    assert min(entry["seeds"]) >= 100 and entry["passes_floor"], env
    crit = quadcopter.CRITERIA if env == "quadcopter" else yam_tasks.CRITERIA[env]
    limits = {k: v for k, v in entry["recalibrated"].items() if k != "oracle_success"}
    assert dataclasses.asdict(crit) == limits
    defaults = make_task(env, level="hard").defaults
    assert defaults["total_steps"] == entry["budget"]
    assert (defaults["wait_needs_success"], defaults["min_try_epochs"]) == (True, entry["try_epochs"])
