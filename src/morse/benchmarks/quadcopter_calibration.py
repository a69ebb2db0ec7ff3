"""Success criteria of the quadcopter by the paper's protocol (App. A.2), with deterministic evaluation.

``morse experiment isaac --calibrate``: train the Oracle (Isaac Lab's reward scales, rescaled into the box)
for ``--calibration-steps``, keeping its policy every ``--calibration-every`` steps, and evaluate each kept
policy deterministically (mean action) on fresh episodes. The paper's criteria for its Quadcopter
(``tab:definition``) bound the distance to the goal, the linear and the angular velocity; here they are,
per episode: survival to the time limit and the integrals ``sum |p - p*| dt``, ``sum |v_b|^2 dt`` and
``sum |w_b|^2 dt`` (the last two the negated sums of the two velocity terms). The Oracle is trained on
each of ``--calibration-seeds`` (held-out seeds, 100-102 by default: the experiments report 0-7), and
each limit is set at the 95th percentile of the pooled surviving episodes of the seeds' final policies
(rounded up to two significant digits), so that the Oracle passes all of them together in about 85-90 %
of its episodes (>= 80 % is the issue's floor) whichever seed trained it; the env steps to 80 % success
of each seed's kept policies under those criteria set the experiment's budget.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.calibration import _train_keeping_policies, oracle_config, write_calibration
from morse.utils.io import command_line

FINAL_EPISODES = 400
CURVE_EPISODES = 200
QUANTILE = 0.95
PASS = 0.8


def _round_up(x: float, digits: int = 2) -> float:
    """``x`` rounded up to ``digits`` significant digits."""
    if x <= 0:
        return float(x)
    scale = 10 ** (digits - 1 - math.floor(math.log10(x)))
    return math.ceil(x * scale) / scale


def rollout_stats(learner: Any, n: int, seed: int) -> np.ndarray:
    """``[n, 4]``: (survived, ``sum |p - p*| dt``, ``sum |v|^2 dt``, ``sum |w|^2 dt``) of ``n`` deterministic
    episodes of ``learner``'s policy, one per env, from resets seeded ``(seed, i)``."""
    import torch

    from morse.envs.quadcopter import QuadcopterEnvs

    env = QuadcopterEnvs(n, seed=seed)
    seeds = [int(s) for s in np.random.SeedSequence([seed, 0x51]).generate_state(n)]
    obs = env.reset(seeds)
    stats = np.full((n, 4), np.nan)
    finished = torch.zeros(n, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(env.max_episode_steps):
            out = env.step(learner.actor.mode(learner.transform_obs(obs, False)))
            new = out.done & ~finished
            for i in torch.nonzero(new)[:, 0].tolist():
                stats[i] = (
                    float(not out.terminated[i]),
                    float(env.ended_distance[i]),
                    float(-out.term_sums[i, 1]),
                    float(-out.term_sums[i, 2]),
                )
            finished |= out.done
            obs = out.obs
    return stats


def criteria(stats: np.ndarray) -> dict[str, float]:
    """The limits from the final policy's episode statistics (see the module docstring)."""
    surv = stats[:, 0] > 0
    pool = stats[surv] if surv.any() else stats
    keys = ("distance", "lin_vel", "ang_vel")
    return {k: _round_up(float(np.quantile(pool[:, j + 1], QUANTILE))) for j, k in enumerate(keys)}


def success(stats: np.ndarray, crit: dict[str, float]) -> float:
    ok = (stats[:, 0] > 0) & (stats[:, 1] < crit["distance"])
    ok &= (stats[:, 2] < crit["lin_vel"]) & (stats[:, 3] < crit["ang_vel"])
    return float(np.mean(ok))


def oracle_curve(steps: int, every: int, seed: int, run_root: str) -> list[tuple[int, np.ndarray]]:
    """Train (or reuse) the Oracle of ``seed`` and evaluate its kept policies: ``[(env steps, stats)]``
    (:func:`rollout_stats`; :data:`FINAL_EPISODES` for the last policy, :data:`CURVE_EPISODES` before)."""
    import torch

    from morse.envs.quadcopter import quadcopter_task
    from morse.trainer.trainer import Trainer

    torch.set_num_threads(1)
    task = quadcopter_task("easy")
    cfg = oracle_config(task, "quadcopter", seed, steps)
    out = Path(run_root) / f"calibrate_quadcopter_s{seed}"
    kept = _train_keeping_policies(cfg, task, out, steps, every)
    trainer = Trainer(cfg, task)
    curve: list[tuple[int, np.ndarray]] = []
    for i, (at, path) in enumerate(kept):
        trainer.learner.load_state_dict(torch.load(path, weights_only=False))
        n = FINAL_EPISODES if i == len(kept) - 1 else CURVE_EPISODES
        curve.append((at, rollout_stats(trainer.learner, n, 20_000 + seed)))
    trainer.runner.close()
    return curve


def _spread(x: np.ndarray) -> dict[str, float] | None:
    return {"min": float(x.min()), "mean": float(x.mean()), "max": float(x.max())} if len(x) else None


def calibration_entry(curves: dict[int, list[tuple[int, np.ndarray]]]) -> dict[str, Any]:
    """The calibration.json entry from the Oracle's curves per seed: the criteria from the pooled final
    policies, then each seed's final success and its curve under them."""
    finals = {seed: curve[-1][1] for seed, curve in curves.items()}
    pooled = np.concatenate(list(finals.values()))
    crit = criteria(pooled)
    per_seed = []
    for seed, curve in sorted(curves.items()):
        succ_curve = [{"steps": s, "success": success(st, crit)} for s, st in curve]
        per_seed.append(
            {
                "seed": seed,
                "steps": curve[-1][0],
                "oracle_success": success(finals[seed], crit),
                "curve": succ_curve,
                "steps_to_80": next((c["steps"] for c in succ_curve if c["success"] >= PASS), None),
            }
        )
    surv = pooled[:, 0] > 0
    oracle = success(pooled, crit)
    reached = [s["steps_to_80"] for s in per_seed]
    return {
        "env": "quadcopter",
        "seeds": sorted(curves),
        "steps": max(s["steps"] for s in per_seed),
        "episodes": len(pooled),
        "deterministic": True,
        "survival_rate": float(surv.mean()),
        "distance_integral": _spread(pooled[surv, 1]),
        "lin_vel_integral": _spread(pooled[surv, 2]),
        "ang_vel_integral": _spread(pooled[surv, 3]),
        "recalibrated": {**crit, "oracle_success": oracle},
        "passes_floor": oracle >= PASS and all(s["oracle_success"] >= PASS for s in per_seed),
        "per_seed": per_seed,
        "steps_to_80": None if None in reached else max(reached),
    }


def _curve_job(job: tuple[int, int, int, str]) -> list[tuple[int, np.ndarray]]:
    return oracle_curve(*job)


def calibrate(args: argparse.Namespace) -> int:
    """Calibrate the quadcopter into ``OUT/calibration.json`` (merged with the other envs of a file made by
    the same code)."""
    from morse.utils.procs import imap_processes

    out = Path(args.out) / "calibration.json"
    seeds = list(dict.fromkeys(args.calibration_seeds))
    jobs = [(args.calibration_steps, args.calibration_every, seed, args.runs_dir) for seed in seeds]
    done = dict(imap_processes(_curve_job, jobs, args.workers))  # {job index: curve}
    curves = {seed: done[i] for i, seed in enumerate(seeds)}
    row = calibration_entry(curves)
    protocol = (
        "App. A.2 with deterministic evaluation: train the Oracle for calibration_steps on each of the "
        "calibration seeds (held out from the experiments' seeds), evaluating its mean-action policy every "
        f"calibration_every steps ({CURVE_EPISODES} fresh episodes; {FINAL_EPISODES} at the end); each "
        "limit (sum |p - p*| dt, sum |v_b|^2 dt, sum |w_b|^2 dt) at the 95th percentile of the pooled "
        "surviving episodes of the seeds' final policies, rounded up to two significant digits; success "
        "also needs survival to the time limit; each seed's curve judges its kept policies by those criteria"
    )
    write_calibration(out, [row], command_line(args), protocol)
    print(out.read_text())
    return 0
