"""Success criteria of the quadcopter by the paper's protocol (App. A.2), with deterministic evaluation.

``morse experiment isaac --calibrate``: train the Oracle (Isaac Lab's reward scales, rescaled into the box)
for ``--calibration-steps``, keeping its policy every ``--calibration-every`` steps, and evaluate each kept
policy deterministically (mean action) on fresh episodes. The paper's criteria for its Quadcopter
(``tab:definition``) bound the distance to the goal, the linear and the angular velocity; here they are,
per episode: survival to the time limit and the integrals ``sum |p - p*| dt``, ``sum |v_b|^2 dt`` and
``sum |w_b|^2 dt`` (the last two the negated sums of the two velocity terms). Each limit is set
at the 95th percentile of the final policy's surviving episodes (rounded up to two significant digits),
so that the Oracle passes all of them together in about 85-90 % of its episodes (>= 80 % is the issue's
floor); the env steps to 80 % success of the kept policies under the final criteria set the experiment's
budget.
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


def calibrate_one(steps: int, every: int, seed: int, run_root: str) -> dict[str, Any]:
    """Train (or reuse) the Oracle, evaluate its kept policies; the calibration.json entry."""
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
    final = curve[-1][1]
    crit = criteria(final)
    succ_curve = [{"steps": s, "success": success(st, crit)} for s, st in curve]

    def spread(x: np.ndarray) -> dict[str, float]:
        return {"min": float(x.min()), "mean": float(x.mean()), "max": float(x.max())}

    surv = final[:, 0] > 0
    return {
        "env": "quadcopter",
        "seed": seed,
        "steps": kept[-1][0],
        "episodes": len(final),
        "deterministic": True,
        "survival_rate": float(surv.mean()),
        "distance_integral": spread(final[surv, 1]) if surv.any() else None,
        "lin_vel_integral": spread(final[surv, 2]) if surv.any() else None,
        "ang_vel_integral": spread(final[surv, 3]) if surv.any() else None,
        "recalibrated": {**crit, "oracle_success": success(final, crit)},
        "passes_floor": success(final, crit) >= PASS,
        "curve": succ_curve,
        "steps_to_80": next((c["steps"] for c in succ_curve if c["success"] >= PASS), None),
    }


def calibrate(args: argparse.Namespace) -> int:
    """Calibrate the quadcopter into ``OUT/calibration.json`` (merged with the other envs of a file made by
    the same code)."""
    out = Path(args.out) / "calibration.json"
    row = calibrate_one(args.calibration_steps, args.calibration_every, 0, args.runs_dir)
    protocol = (
        "App. A.2 with deterministic evaluation: train the Oracle for calibration_steps, evaluating its "
        f"mean-action policy every calibration_every steps ({CURVE_EPISODES} fresh episodes; "
        f"{FINAL_EPISODES} at the end); each limit (sum |p - p*| dt, sum |v_b|^2 dt, sum |w_b|^2 dt) at "
        "the 95th percentile of the final policy's surviving episodes, rounded up to two significant "
        "digits; success also needs survival to the time limit; the curve judges every kept policy by "
        "the final criteria"
    )
    write_calibration(out, [row], command_line(args), protocol)
    print(out.read_text())
    return 0
