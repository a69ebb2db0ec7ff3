"""The calibration rule of the MuJoCo success criteria (App. A.2 with deterministic evaluation)."""

from __future__ import annotations

import numpy as np

from morse.benchmarks.calibration import _success, criteria


def _stats(xs, a2s, a2_means=None, survived=None):
    n = len(xs)
    survived = np.ones(n) if survived is None else np.asarray(survived, dtype=float)
    a2_means = np.asarray(a2s, float) / 2 if a2_means is None else np.asarray(a2_means, float)
    return np.stack([survived, np.asarray(xs, float), np.asarray(a2s, float), a2_means], 1)


def test_x_threshold_kept_where_the_oracle_reaches_it_else_its_5th_percentile():
    xs = np.linspace(1.0, 2.0, 100)
    a2 = np.linspace(0.1, 1.0, 100)
    assert criteria("halfcheetah", _stats(xs, a2), 0.5, 6).x_final == 0.5  # every episode passes 0.5
    th = criteria("halfcheetah", _stats(xs, a2), 5.0, 6)  # none reaches 5
    assert th.x_final == np.floor(np.quantile(xs, 0.05) * 100) / 100
    assert np.mean(xs > th.x_final) >= 0.95


def test_the_oracle_passes_x_and_control_together_in_at_least_90_percent():
    g = np.random.default_rng(0)
    stats = _stats(g.normal(2.0, 0.2, 320), g.uniform(0.5, 1.5, 320))
    th = criteria("halfcheetah", stats, 5.0, 6)
    assert th.ctrl < 6 and th.ctrl_mean is None
    assert _success(stats, th) >= 0.9


def test_hopper_and_walker2d_keep_the_papers_x_even_when_the_oracle_misses_it():
    xs = np.linspace(0.0, 1.0, 100)
    for env in ("hopper", "walker2d"):
        assert criteria(env, _stats(xs, np.ones(100)), 0.8, 3).x_final == 0.8


def test_control_limit_binds_at_the_95th_percentile_of_the_passing_episodes():
    xs = np.r_[np.full(90, 2.0), np.full(10, 0.0)]  # 10 episodes fail x: their actions do not count
    a2 = np.r_[np.linspace(0.5, 1.5, 90), np.full(10, 2.9)]
    th = criteria("hopper", _stats(xs, a2), 0.8, 3)
    assert th.ctrl == np.ceil(np.quantile(a2[:90], 0.95) * 1000) / 1000 and th.ctrl < 3
    assert th.ctrl_mean is None


def test_a_saturating_oracle_gets_a_limit_on_the_episode_mean_instead():
    means = np.linspace(0.8, 1.6, 50)
    th = criteria("hopper", _stats(np.full(50, 2.0), np.full(50, 3.0), means), 0.8, 3)
    assert th.ctrl == 3.0 and th.ctrl_mean == np.ceil(np.quantile(means, 0.95) * 1000) / 1000


def test_mean_limit_is_part_of_the_task_success():
    from morse.envs.mujoco_tasks import Thresholds, make_success
    from morse.tasks.task import Episode

    def ep(a2: float) -> Episode:
        n = 100
        return Episode(
            np.zeros((n, 1)), np.zeros((n, 3)), np.zeros(1), [{"x_position": 1.0}] * n,
            {"ctrl": np.full(n, -a2)}, False, True,
        )  # fmt: skip

    ok = make_success(Thresholds(0.8, 3.0, 1.0))
    assert ok(ep(0.9)) and not ok(ep(1.1))
    assert make_success(Thresholds(0.8, 3.0))(ep(2.5))


def test_entry_derives_the_criteria_seed_by_seed_and_judges_each_seeds_curve_by_them():
    from morse.benchmarks.calibration import calibration_entry

    g = np.random.default_rng(1)

    def final(mean_x: float, a2_hi: float) -> np.ndarray:
        return _stats(g.normal(mean_x, 0.1, 320), g.uniform(0.5, a2_hi, 320))

    early = _stats(np.zeros(100), np.ones(100))  # falls short of x
    curves = {
        101: [(1000, early), (2000, final(2.0, 1.0))],
        100: [(1000, final(2.0, 1.4)), (2000, final(2.0, 1.4))],
    }
    e = calibration_entry("halfcheetah", 6, curves)
    pooled = np.concatenate([curves[100][-1][1], curves[101][-1][1]])
    th = criteria("halfcheetah", [curves[100][-1][1], curves[101][-1][1]], 5.0, 6)
    assert e["seeds"] == [100, 101] and e["episodes"] == 640 and e["deterministic"] is True
    assert (e["recalibrated"]["x_final"], e["recalibrated"]["ctrl"]) == (th.x_final, th.ctrl)
    assert e["recalibrated"]["oracle_success"] == _success(pooled, th) >= 0.9
    assert e["table"]["oracle_success"] == 0.0  # nobody reaches the table's x = 5
    by_seed = {s["seed"]: s for s in e["per_seed"]}
    assert by_seed[101]["curve"][0]["success"] == 0.0
    assert by_seed[100]["steps_to_80"] == 1000 and by_seed[101]["steps_to_80"] == 2000
    assert e["steps_to_80"] == 2000  # the budget waits for the slowest seed
    # The seed whose actions are larger sets the limit: its own, which covers the other seed too.
    assert th.ctrl == by_seed[100]["own_limits"]["ctrl"] > by_seed[101]["own_limits"]["ctrl"]
    assert by_seed[100]["oracle_success"] >= 0.9 and by_seed[101]["oracle_success"] >= 0.9


def test_every_calibration_seeds_oracle_passes_where_one_pool_would_fail_the_odd_seed():
    """Three seeds act gently, one pushes harder: the 95th percentile of the pooled episodes sits inside
    the odd seed's range (it fails most of its episodes), the seed-by-seed rule covers it."""
    g = np.random.default_rng(3)
    gentle = [_stats(g.normal(1.7, 0.05, 320), g.uniform(4.0, 4.5, 320)) for _ in range(3)]
    hard = _stats(g.normal(1.7, 0.05, 320), g.uniform(4.8, 5.6, 320))
    pooled_limit = np.quantile(np.concatenate([*gentle, hard])[:, 2], 0.95)
    assert np.mean(hard[:, 2] <= pooled_limit) < 0.9
    th = criteria("walker2d", [*gentle, hard], 0.8, 6)
    assert th.ctrl < 6 and th.ctrl_mean is None
    assert all(_success(st, th) >= 0.9 for st in [*gentle, hard])


def test_the_slowest_seed_sets_halfcheetahs_x():
    g = np.random.default_rng(4)
    fast = _stats(g.normal(15.0, 0.3, 320), np.ones(320))
    slow = _stats(g.normal(3.0, 0.3, 320), np.ones(320))  # its Oracle never reaches the table's 5
    th = criteria("halfcheetah", [fast, slow], 5.0, 6)
    assert th.x_final == np.floor(np.quantile(slow[:, 1], 0.05) * 100) / 100
    assert criteria("halfcheetah", [fast], 5.0, 6).x_final == 5.0
    assert _success(slow, th) >= 0.9


def test_mujoco_calibration_takes_held_out_seeds():
    import argparse

    from morse.benchmarks.mujoco import add_arguments, add_isaac_arguments

    for add in (add_arguments, add_isaac_arguments):
        p = argparse.ArgumentParser()
        add(p)
        assert p.parse_args([]).calibration_seeds == [100, 101, 102]
        assert p.parse_args(["--calibration-seeds", "7"]).calibration_seeds == [7]


def test_budget_is_the_larger_of_the_margin_and_the_explorer_checks_in_half_millions():
    from morse.benchmarks.calibration import budget

    assert budget(245_760, 16_384, 25) == 2_000_000  # 4 checks x 25 epochs = 1.64M -> 2M
    assert budget(3_440_640, 16_384, 25) == 5_500_000  # 1.5 x 3.44M = 5.16M -> 5.5M
    assert budget(1_000_000, 16_384, 1) == 1_500_000  # exactly 1.5M stays
    assert budget(1_000_001, 16_384, 1) == 2_000_000
    # A minimum try of 60 epochs is judged at the check of epoch 75: 4 tries x 75 x 16384 = 4.9M -> 5M.
    assert budget(983_040, 16_384, 25, min_try_epochs=60) == 5_000_000
    assert budget(983_040, 16_384, 25, min_try_epochs=25) == budget(983_040, 16_384, 25) == 2_000_000


def test_the_tasks_criteria_and_budgets_are_the_committed_calibrations():
    """``THRESHOLDS``, ``BUDGETS`` and ``MIN_TRY_EPOCHS`` are what ``results/calibration/calibration.json``
    derived: a re-calibration that is not carried into the tasks (or the reverse) fails here."""
    import json
    from pathlib import Path

    from morse.envs.mujoco_tasks import BUDGETS, MIN_TRY_EPOCHS, THRESHOLDS, Thresholds, mujoco_task

    path = Path(__file__).resolve().parents[2] / "results" / "calibration" / "calibration.json"
    data = json.loads(path.read_text())
    assert data["deterministic"] is True and "-dirty" not in data["commit"]
    entries = {e["env"]: e for e in data["envs"]}
    assert set(entries) == set(THRESHOLDS) == set(BUDGETS) == set(MIN_TRY_EPOCHS)
    for env, e in entries.items():
        assert min(e["seeds"]) >= 100, f"{env}: calibrated on a reported seed {e['seeds']}"
        rec = e["recalibrated"]
        assert THRESHOLDS[env] == Thresholds(rec["x_final"], rec["ctrl"], rec["ctrl_mean"]), env
        assert BUDGETS[env] == e["budget"], env
        assert MIN_TRY_EPOCHS[env] == e["try_epochs"], env
        defaults = mujoco_task(env, "hard").defaults
        assert (defaults["total_steps"], defaults["min_try_epochs"]) == (e["budget"], e["try_epochs"]), env
        assert rec["oracle_success"] >= 0.9, env


def test_leave_one_out_exposes_a_seed_whose_oracle_pushes_harder_than_the_others():
    """Criteria from the other seeds judge each seed's Oracle: a seed whose largest ||a_t||^2 sits above the
    others' fails them, which the pooled success (that seed included) hides."""
    from morse.benchmarks.calibration import calibration_entry, leave_one_out

    g = np.random.default_rng(2)
    finals = {
        100: _stats(g.normal(1.7, 0.05, 320), g.uniform(4.5, 5.0, 320)),
        101: _stats(g.normal(1.7, 0.05, 320), g.uniform(4.6, 5.1, 320)),
        102: _stats(g.normal(1.7, 0.05, 320), g.uniform(5.4, 5.8, 320)),  # pushes harder
    }
    rows = {r["seed"]: r for r in leave_one_out("walker2d", 6, finals, 0.8)}
    assert set(rows) == {100, 101, 102}
    assert rows[102]["oracle_success"] == 0.0 and rows[102]["criteria"]["ctrl"] < 5.4
    assert rows[100]["oracle_success"] == 1.0  # the others' limit (seed 102 among them) covers seed 100
    e = calibration_entry("walker2d", 6, {s: [(1000, st)] for s, st in finals.items()})
    assert e["recalibrated"]["oracle_success"] >= 0.9 and e["leave_one_out"] == list(rows.values())
    assert leave_one_out("walker2d", 6, {100: finals[100]}, 0.8) == []


def test_entry_gives_the_oracles_epochs_to_80_percent_the_minimum_try_and_the_budget_from_them():
    """The budget waits for the slowest seed; the minimum try is the median seed's epochs to 80 %."""
    from morse.benchmarks.calibration import _entry, budget

    g = np.random.default_rng(5)
    good = _stats(g.normal(15.0, 0.3, 320), g.uniform(0.5, 1.0, 320))
    bad = _stats(np.zeros(100), np.ones(100))
    slow = [(500_000, bad), (1_000_000, good)]
    e = _entry("halfcheetah", {100: slow, 101: [(500_000, good)], 102: [(500_000, good)]})
    n = e["epoch_steps"]
    assert e["steps_to_80"] == 1_000_000 and e["epochs_to_80"] == -(-1_000_000 // n)
    assert e["try_epochs"] == -(-500_000 // n) < e["epochs_to_80"]
    assert e["budget"] == budget(1_000_000, n, 25, e["try_epochs"])
    e2 = _entry("halfcheetah", {100: slow, 101: slow, 102: [(500_000, good)]})
    assert e2["try_epochs"] == e2["epochs_to_80"] and e2["budget"] > e["budget"]
    never = _entry("halfcheetah", {100: [(500_000, bad)]})
    assert never["epochs_to_80"] is None and never["try_epochs"] is None and never["budget"] is None
