"""Success criteria of the vectorised Isaac-half tasks by the paper's protocol (App. A.2), with deterministic
evaluation.

``morse experiment isaac --calibrate --env ENV``: train the Oracle of ``ENV`` (``make_task(ENV,
level="easy")``: Isaac Lab's reward scales, rescaled into the box) for ``--calibration-steps``, keeping its
policy every ``--calibration-every`` steps, and evaluate each kept policy deterministically (mean action) on
fresh episodes. The task's VecEnv says what its criteria are
(:class:`~morse.tasks.vec_env.CalibratableVecEnv`): its ``criteria`` dataclass names one limit per field, and
``ended_criteria()`` reports each ended episode's statistic of that name (the quadcopter: ``sum |p - p*| dt``,
``sum |v_b|^2 dt``, ``sum |w_b|^2 dt``; the Go1: ``mean_t |v*_xy - v_xy|``, ``sum_t |a_t - a_{t-1}|^2``). An
episode succeeds when it survives to the time limit and every statistic is below its limit. The Oracle is
trained on each of ``--calibration-seeds`` (held-out seeds, 100-102 by default: the experiments report 0-7).
Each seed's own limits are the 95th percentiles of its final policy's surviving episodes (rounded up to two
significant digits); the criteria are the most lenient over the seeds (each limit the highest seed's), as
:mod:`morse.benchmarks.calibration` does for the MuJoCo tasks, so that the Oracle passes all of them together
in most of its episodes (>= 80 % is the issue's floor) whichever seed trained it. A pool of all seeds'
episodes holds for the typical seed only: one whose Oracle flies harder than the others fails the pooled
percentiles (``leave_one_out`` shows how the rule holds on a seed it did not see). The env steps to 80 %
success of the seeds' kept policies under the criteria set the explorer's minimum try (the median seed's)
and the experiment's budget (the slowest seed's; :func:`morse.benchmarks.calibration.budget`, the MuJoCo
tasks' rule).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.calibration import (
    _train_keeping_policies,
    oracle_config,
    try_and_budget,
    write_calibration,
)
from morse.utils.io import command_line

FINAL_EPISODES = 400
QUANTILE = 0.95
PASS = 0.8


def _round_up(x: float, digits: int = 2) -> float:
    """``x`` rounded up to ``digits`` significant digits."""
    if x <= 0:
        return float(x)
    scale = 10 ** (digits - 1 - math.floor(math.log10(x)))
    return math.ceil(x * scale) / scale


def curve_episodes(final: int) -> int:
    """Episodes per kept policy before the last one: half the final policy's (200 of the default 400)."""
    return max(1, final // 2)


def _easy_task(env: str) -> Any:
    """``make_task(env, level="easy")``: where the Oracle trains (its weights fit both boxes).

    Raises:
        TaskError: ``env`` is not a registered task (from the registry, naming the registered ones).
        ValueError: Its factory takes no ``level``.
    """
    from morse.tasks.registry import make_task

    try:
        return make_task(env, level="easy")
    except TypeError as exc:
        raise ValueError(f"{env!r}: not a task with levels ({exc}); --calibrate here needs one") from exc


def criterion_fields(env: str) -> tuple[str, ...]:
    """The criteria of ``env``'s VecEnv, in its ``criteria`` dataclass's field order.

    Raises:
        TaskError: ``env`` is not a registered task (from the registry, naming the registered ones).
        ValueError: ``env``'s task has no VecEnv with calibratable criteria (names ``env``).
    """
    from morse.tasks.vec_env import CalibratableVecEnv

    task = _easy_task(env)
    if task.make_vec_env is None:
        raise ValueError(f"{env!r}: not a vectorised task (no make_vec_env); --calibrate here needs one")
    vec = task.make_vec_env(1, 0, "cpu")
    try:
        if not isinstance(vec, CalibratableVecEnv) or not dataclasses.is_dataclass(vec.criteria):
            raise ValueError(
                f"{env!r}: its VecEnv ({type(vec).__name__}) has no calibratable criteria (a `criteria` "
                "dataclass and `ended_criteria()`: morse.tasks.vec_env.CalibratableVecEnv)"
            )
        return tuple(f.name for f in dataclasses.fields(vec.criteria))
    finally:
        vec.close()


def rollout_stats(learner: Any, task: Any, n: int, seed: int) -> np.ndarray:
    """``[n, 1 + F]``: (survived, then the ``F`` criteria statistics in field order) of ``n`` deterministic
    episodes of ``learner``'s policy on ``task``'s VecEnv, one per env, from resets seeded ``(seed, i)``."""
    import torch

    env = task.make_vec_env(n, seed, "cpu")
    fields = [f.name for f in dataclasses.fields(env.criteria)]
    seeds = [int(s) for s in np.random.SeedSequence([seed, 0x51]).generate_state(n)]
    obs = env.reset(seeds)
    stats = np.full((n, 1 + len(fields)), np.nan)
    finished = torch.zeros(n, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(env.max_episode_steps):
            out = env.step(learner.actor.mode(learner.transform_obs(obs, False)))
            new = (out.done & ~finished).cpu()
            if new.any():
                ended = env.ended_criteria()
                for i in torch.nonzero(new)[:, 0].tolist():
                    stats[i] = (float(not out.terminated[i]), *(float(ended[f][i]) for f in fields))
            finished |= new
            obs = out.obs
    env.close()
    return stats


def _seed_limits(stats: np.ndarray, fields: tuple[str, ...]) -> dict[str, float]:
    """One seed's own limits ``{field: limit}`` from its final policy's episodes ``[n, 1 + F]``."""
    surv = stats[:, 0] > 0
    pool = stats[surv] if surv.any() else stats
    return {k: _round_up(float(np.quantile(pool[:, j + 1], QUANTILE))) for j, k in enumerate(fields)}


def criteria(stats: np.ndarray | Sequence[np.ndarray], fields: tuple[str, ...]) -> dict[str, float]:
    """The limits ``{field: limit}`` from the final policies' episode statistics: one seed's ``[n, 1 + F]``
    or a sequence of them, one per seed; each limit is the highest of the seeds' own (see the module
    docstring).

    Raises:
        ValueError: No seed's statistics.
    """
    seeds = [stats] if isinstance(stats, np.ndarray) else list(stats)
    if not seeds:
        raise ValueError("no seed's statistics to calibrate from")
    own = [_seed_limits(st, fields) for st in seeds]
    return {k: max(o[k] for o in own) for k in fields}


def leave_one_out(finals: dict[int, np.ndarray], fields: tuple[str, ...]) -> list[dict[str, Any]]:
    """For each seed, the criteria from the other seeds' final episodes and this seed's Oracle success
    under them (``[]`` with fewer than two seeds)."""
    if len(finals) < 2:
        return []
    out = []
    for seed in sorted(finals):
        crit = criteria([finals[s] for s in sorted(finals) if s != seed], fields)
        out.append({"seed": seed, "criteria": crit, "oracle_success": success(finals[seed], crit, fields)})
    return out


def success(stats: np.ndarray, crit: dict[str, float], fields: tuple[str, ...]) -> float:
    """The share of episodes ``[n, 1 + F]`` that survive with every statistic below its limit."""
    ok = stats[:, 0] > 0
    for j, k in enumerate(fields):
        ok &= stats[:, j + 1] < crit[k]
    return float(np.mean(ok))


def oracle_curve(
    env: str, steps: int, every: int, seed: int, run_root: str, episodes: int = FINAL_EPISODES
) -> list[tuple[int, np.ndarray]]:
    """Train (or reuse) the Oracle of ``env`` on ``seed`` and evaluate its kept policies:
    ``[(env steps, stats)]`` (:func:`rollout_stats`; ``episodes`` for the last policy,
    :func:`curve_episodes` before)."""
    import torch

    from morse.trainer.trainer import Trainer

    torch.set_num_threads(1)
    task = _easy_task(env)
    cfg = oracle_config(task, env, seed, steps)
    out = Path(run_root) / f"calibrate_{env}_s{seed}"
    kept = _train_keeping_policies(cfg, task, out, steps, every)
    trainer = Trainer(cfg, task)
    curve: list[tuple[int, np.ndarray]] = []
    for i, (at, path) in enumerate(kept):
        trainer.learner.load_state_dict(torch.load(path, weights_only=False))
        n = episodes if i == len(kept) - 1 else curve_episodes(episodes)
        curve.append((at, rollout_stats(trainer.learner, task, n, 20_000 + seed)))
    trainer.runner.close()
    return curve


def _spread(x: np.ndarray) -> dict[str, float] | None:
    return {"min": float(x.min()), "mean": float(x.mean()), "max": float(x.max())} if len(x) else None


def calibration_entry(
    env: str, fields: tuple[str, ...], curves: dict[int, list[tuple[int, np.ndarray]]]
) -> dict[str, Any]:
    """The calibration.json entry of ``env`` from the Oracle's curves per seed (stats ``[n, 1 + F]``,
    columns survival then ``fields``): the criteria from the final policies, seed by seed (:func:`criteria`),
    the spread of each statistic over the surviving pooled episodes, then each seed's final success, its own
    limits and its curve under the criteria, and :func:`leave_one_out`; ``steps_to_80`` is the slowest
    seed's."""
    finals = {seed: curve[-1][1] for seed, curve in curves.items()}
    pooled = np.concatenate([finals[s] for s in sorted(finals)])
    crit = criteria([finals[s] for s in sorted(finals)], fields)
    per_seed = []
    for seed, curve in sorted(curves.items()):
        succ_curve = [{"steps": s, "success": success(st, crit, fields)} for s, st in curve]
        per_seed.append(
            {
                "seed": seed,
                "steps": curve[-1][0],
                "oracle_success": success(finals[seed], crit, fields),
                "own_limits": _seed_limits(finals[seed], fields),
                "curve": succ_curve,
                "steps_to_80": next((c["steps"] for c in succ_curve if c["success"] >= PASS), None),
            }
        )
    surv = pooled[:, 0] > 0
    oracle = success(pooled, crit, fields)
    reached = [s["steps_to_80"] for s in per_seed]
    return {
        "env": env,
        "seeds": sorted(curves),
        "leave_one_out": leave_one_out(finals, fields),
        "steps": max(s["steps"] for s in per_seed),
        "episodes": len(pooled),
        "deterministic": True,
        "survival_rate": float(surv.mean()),
        "statistics": {k: _spread(pooled[surv, j + 1]) for j, k in enumerate(fields)},
        "recalibrated": {**crit, "oracle_success": oracle},
        "passes_floor": oracle >= PASS and all(s["oracle_success"] >= PASS for s in per_seed),
        "per_seed": per_seed,
        "steps_to_80": None if None in reached else max(reached),
    }


def _with_budget(env: str, row: dict[str, Any]) -> dict[str, Any]:
    """``row`` with the task's env steps per epoch, the explorer's minimum try and the budget of its
    experiments by the MuJoCo tasks' rule (:func:`morse.benchmarks.calibration.try_and_budget`); both None
    where a seed never reached 80 %."""
    from morse.trainer.config import TrainConfig

    task = _easy_task(env)
    cfg = TrainConfig(**{**TrainConfig.task_defaults(task.defaults), "task": env})
    epoch = cfg.steps_per_epoch
    return {**row, "epoch_steps": epoch, **try_and_budget(row, epoch, cfg.explore_every)}


def _curve_job(job: tuple[str, int, int, int, str, int]) -> list[tuple[int, np.ndarray]]:
    return oracle_curve(*job)


def calibrate(args: argparse.Namespace) -> int:
    """Calibrate each env of ``args.env`` (one worker process per env and seed) into ``OUT/calibration.json``
    (merged with the other envs of a file made by the same code).

    Raises:
        TaskError, ValueError: An env that is not a vectorised task with calibratable criteria
            (:func:`criterion_fields`), before anything trains.
    """
    from morse.utils.procs import imap_processes

    out = Path(args.out) / "calibration.json"
    envs = list(dict.fromkeys(args.env))
    fields = {env: criterion_fields(env) for env in envs}
    seeds = list(dict.fromkeys(args.calibration_seeds))
    episodes = int(args.calibration_episodes)
    if episodes < 1:
        raise ValueError(f"--calibration-episodes must be >= 1, got {episodes}")
    keys = [(env, seed) for env in envs for seed in seeds]
    steps, every = args.calibration_steps, args.calibration_every
    jobs = [(env, steps, every, seed, args.runs_dir, episodes) for env, seed in keys]
    done = dict(imap_processes(_curve_job, jobs, args.workers))  # {job index: curve}
    rows = [
        _with_budget(env, calibration_entry(env, fields[env], {s: done[keys.index((env, s))] for s in seeds}))
        for env in envs
    ]
    protocol = (
        "App. A.2 with deterministic evaluation: train the Oracle for calibration_steps on each of the "
        "calibration seeds (held out from the experiments' seeds), evaluating its mean-action policy every "
        f"calibration_every steps ({curve_episodes(episodes)} fresh episodes; {episodes} at the end); each "
        "limit (one per field of the env's Criteria, the episode statistic its VecEnv's ended_criteria() "
        "reports: quadcopter sum |p - p*| dt, sum |v_b|^2 dt, sum |w_b|^2 dt; go1 mean_t |v*_xy - v_xy|, "
        "sum_t |a_t - a_t-1|^2) per seed at the 95th percentile of its final policy's surviving episodes, "
        "rounded up to two significant digits; the criteria: the most lenient over the seeds (each limit "
        "the highest seed's); success also needs survival to the time limit; leave_one_out: each seed "
        "judged by the other seeds' criteria; each seed's curve judges its kept policies by the criteria; "
        "try_epochs (the explorer's minimum try): the upper-median seed's epochs to 80 % success; budget: "
        "the smallest multiple of 0.5M env steps that is >= 1.5 x the slowest seed's steps to 80 % success "
        "and holds 4 tries (a try: try_epochs rounded up to whole explore_every windows, at least one)"
    )
    write_calibration(out, rows, command_line(args), protocol)
    print(out.read_text())
    return 0
