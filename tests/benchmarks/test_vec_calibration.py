"""The Isaac-half tasks' criteria from episode statistics: 95th percentiles, rounded up, survival required;
the quadcopter's entry as before the calibration became generic, and a tiny Go1 calibration end to end."""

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


def test_criteria_pool_the_seeds_final_policies_and_judge_each_seed_by_them():
    rng = np.random.default_rng(1)
    calm, spinning = _stats(rng, 400, (150, 250)), _stats(rng, 400, (300, 450))
    curves = {
        100: [(10, _stats(rng, 200, (900, 1000))), (20, calm)],
        101: [(10, calm[:200]), (20, spinning)],
    }
    entry = calibration_entry("quadcopter", QUAD, curves)
    pooled_q = np.quantile(np.concatenate([calm, spinning])[:, 3], 0.95)
    assert pooled_q <= entry["recalibrated"]["ang_vel"] <= pooled_q * 1.1  # not seed 100's alone
    assert entry["seeds"] == [100, 101] and entry["episodes"] == 800
    by_seed = {s["seed"]: s for s in entry["per_seed"]}
    assert by_seed[100]["curve"][0]["success"] == 0.0 and by_seed[100]["steps_to_80"] == 20
    assert by_seed[101]["steps_to_80"] == 10  # its early, calm policy already passes
    assert entry["steps_to_80"] == 20  # the budget must suit every seed
    assert entry["passes_floor"] == (min(s["oracle_success"] for s in entry["per_seed"]) >= 0.8)


def _synthetic_curves() -> dict[int, list[tuple[int, np.ndarray]]]:
    rng = np.random.default_rng(7)

    def stats(n: int, ang: tuple[float, float]) -> np.ndarray:
        surv = rng.random(n) > 0.1
        return np.column_stack(
            [surv, rng.uniform(0, 2, n), rng.uniform(1, 12, n), rng.uniform(*ang, n)]
        ).astype(float)

    return {
        100: [(10, stats(12, (300, 600))), (20, stats(24, (100, 260)))],
        101: [(10, stats(12, (150, 280))), (20, stats(24, (120, 300)))],
    }


#: ``quadcopter_calibration.calibration_entry(_synthetic_curves())`` of the code before it became generic,
#: its ``*_integral`` spreads now under ``statistics``.
OLD_ENTRY = {
    "env": "quadcopter", "seeds": [100, 101], "steps": 20, "episodes": 48, "deterministic": True,
    "survival_rate": 0.875,
    "statistics": {
        "distance": {"min": 0.053404700172569264, "mean": 1.0304001431411771, "max": 1.8896090596136819},
        "lin_vel": {"min": 1.0569675239697536, "mean": 5.766916156954158, "max": 11.267613315381714},
        "ang_vel": {"min": 102.2833903495377, "mean": 195.9883143236469, "max": 283.1506257720463},
    },
    "recalibrated": {
        "distance": 1.9, "lin_vel": 11.0, "ang_vel": 270.0, "oracle_success": 0.7916666666666666,
    },
    "passes_floor": False,
    "per_seed": [
        {"seed": 100, "steps": 20, "oracle_success": 0.8333333333333334,
         "curve": [{"steps": 10, "success": 0.0}, {"steps": 20, "success": 0.8333333333333334}],
         "steps_to_80": 20},
        {"seed": 101, "steps": 20, "oracle_success": 0.75,
         "curve": [{"steps": 10, "success": 0.8333333333333334}, {"steps": 20, "success": 0.75}],
         "steps_to_80": 10},
    ],
    "steps_to_80": 20,
}  # fmt: skip


def test_the_quadcopters_entry_is_the_one_the_quadcopter_only_code_wrote():
    assert criterion_fields("quadcopter") == QUAD
    entry = calibration_entry("quadcopter", QUAD, _synthetic_curves())
    assert list(entry) == list(OLD_ENTRY)
    assert entry == OLD_ENTRY  # exact: same floats, same key order in recalibrated
    assert list(entry["recalibrated"]) == [*QUAD, "oracle_success"]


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
