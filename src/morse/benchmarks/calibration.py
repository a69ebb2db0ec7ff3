"""Success criteria of the MuJoCo tasks by the paper's protocol (App. A.2), with deterministic evaluation.

``morse experiment mujoco --calibrate``: train the Oracle (the table's weights) for ``--calibration-steps`` on
each of ``--calibration-seeds`` (held-out seeds, 100-102 by default: the experiments report 0-7), keeping its
policy every ``--calibration-every`` steps (``policy_<steps>.pt`` in its run directory: a longer calibration
resumes from the last one, and a changed rule re-derives everything without training), and evaluate each
kept policy deterministically (mean action) on fresh episodes. From each seed's final policy (320
episodes), derive that seed's criteria, then keep the most lenient over the seeds, so that every
calibration seed's Oracle succeeds in >= 90 % of its episodes (the paper's protocol takes the *maximum*
action features of the Oracle's rollouts; where the control weight is small, an Oracle's action magnitude
is a property of its seed, so the percentile of one pool would hold for the typical seed only):

* final ``x``: the table's threshold where >= 95 % of the seed's episodes reach it (Hopper and Walker2d
  keep the paper's 0.8 regardless: a miss there is reported, not lowered); otherwise the seed's 5th
  percentile, rounded down to 0.01; the lowest over the seeds;
* control: the per-step limit on ``||a_t||^2`` at the 95th percentile of the seed's episodes' largest
  ``||a_t||^2`` among those passing ``x`` (rounded up to 0.001), so that ``x`` and control together pass
  >= 90 %; the highest over the seeds. Where that is the action dimension (an Oracle saturates the box
  at some step of its episodes: no per-step limit binds), the limit is instead on the episode's *mean*
  ``||a_t||^2`` (``ctrl_mean``, its 95th percentile among the seed's passing episodes, the highest over
  the seeds).

:func:`leave_one_out` judges each seed's Oracle by the criteria of the other seeds: how the rule holds on an
Oracle it did not see.

Each seed's kept policies are then judged under those criteria: the Oracle's success curve per seed, and the
env steps to 80 % success (the slowest seed's) that set the experiment's budget.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.envs.mujoco_tasks import Thresholds
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line, read_json
from morse.utils.procs import imap_processes

#: Envs whose ``x`` threshold stays the table's (tab:definition) whatever the Oracle reaches.
KEEP_X = ("hopper", "walker2d")
FINAL_EPISODES = 320
CURVE_EPISODES = 100
PASS = 0.9
#: The Oracle's runs are configured with this horizon and stopped at the requested steps, so that a longer
#: calibration resumes the same run (PPO here has no schedule that depends on the horizon).
HORIZON = 50_000_000
X_QUANTILE = 0.05  # x at the 5th percentile, control at the 95th among those: >= 0.95 * 0.95 > PASS
#: The experiment's budget: at least this many times the Oracle's env steps to 80 % success ...
BUDGET_MARGIN = 1.5
#: ... and room for this many of the explorer's checks (``explore_every`` epochs each) ...
BUDGET_CHECKS = 4
#: ... rounded up to a multiple of this.
BUDGET_UNIT = 500_000


def _rollout_stats(trainer: Any, task: Any, n: int, seed: int) -> np.ndarray:
    """``[n, 4]``: (survived, final x, largest and mean ``||a_t||^2``) of ``n`` deterministic episodes."""
    from morse.envs.mujoco_tasks import EPISODE_STEPS
    from morse.inner.runner import TaskRunner
    from morse.tasks.task import Task

    stats: list[tuple[float, float, float, float]] = []

    def record(ep: Any) -> bool:
        survived = ep.length >= EPISODE_STEPS and not ep.terminated
        a2 = -ep.terms["ctrl"]
        stats.append((float(survived), float(ep.infos[-1]["x_position"]), float(a2.max()), float(a2.mean())))
        return False

    probe = Task(
        task.name, task.make_env, task.terms, record, task.bounds, task.oracle, defaults=task.defaults
    )
    runner = TaskRunner(probe, 32, seed=10_000 + seed)
    try:
        runner.evaluate(trainer.learner.actor.mode, n, seed=seed, obs_transform=trainer.learner.transform_obs)
    finally:
        runner.close()
    return np.asarray(stats)


def _seed_criteria(
    env: str, stats: np.ndarray, table_x: float, act_dim: int, x_thr: float | None = None
) -> tuple[float, float, float]:
    """One seed's ``(x, largest ||a_t||^2, mean ||a_t||^2)`` limits from its ``[n, 4]`` statistics; with
    ``x_thr`` given, the control limits among the episodes passing it."""
    surv, xf, a2, a2_mean = stats[:, 0] > 0, stats[:, 1], stats[:, 2], stats[:, 3]
    if x_thr is None:
        x_thr = table_x
        if env not in KEEP_X and surv.any() and np.mean(surv & (xf > table_x)) < 1 - X_QUANTILE:
            x_thr = float(np.floor(np.quantile(xf[surv], X_QUANTILE) * 100) / 100)
    passing = surv & (xf > x_thr)
    pool = passing if passing.any() else surv if surv.any() else np.ones(len(stats), bool)
    c_max = float(np.ceil(np.quantile(a2[pool], 0.95) * 1000) / 1000)
    c_mean = float(np.ceil(np.quantile(a2_mean[pool], 0.95) * 1000) / 1000)
    return x_thr, c_max, c_mean


def criteria(env: str, stats: np.ndarray | Sequence[np.ndarray], table_x: float, act_dim: int) -> Thresholds:
    """The success criteria from the final policies' episode statistics: ``stats`` is one seed's ``[n, 4]``
    or a sequence of them, one per seed (see the module docstring)."""
    seeds = [stats] if isinstance(stats, np.ndarray) else list(stats)
    if not seeds:
        raise ValueError(f"{env}: no seed's statistics to calibrate from")
    x_thr = min(_seed_criteria(env, st, table_x, act_dim)[0] for st in seeds)
    limits = [_seed_criteria(env, st, table_x, act_dim, x_thr) for st in seeds]
    c_thr = min(max(c for _, c, _ in limits), float(act_dim))
    c_mean = max(m for _, _, m in limits) if c_thr >= act_dim else None
    return Thresholds(x_thr, c_thr, c_mean)


def budget(steps_to_80: int, epoch_steps: int, explore_every: int, min_try_epochs: int = 0) -> int:
    """Env steps per run of an env's experiments: the smallest multiple of :data:`BUDGET_UNIT` that is at
    least :data:`BUDGET_MARGIN` x the Oracle's env steps to 80 % success and holds :data:`BUDGET_CHECKS`
    tries of the explorer (``epoch_steps`` env steps per epoch). A try at ``P = 0`` lasts until the first
    check (every ``explore_every`` epochs) once it has lasted ``min_try_epochs``: one window without it."""
    windows = max(1, -(-int(min_try_epochs) // explore_every))
    need = max(BUDGET_MARGIN * steps_to_80, BUDGET_CHECKS * windows * explore_every * epoch_steps)
    return int(-(-need // BUDGET_UNIT) * BUDGET_UNIT)


def try_epochs(steps_to_80: Sequence[int], epoch_steps: int) -> int:
    """The explorer's minimum try: the upper-median seed's epochs to 80 % success (``steps_to_80`` per
    seed, env steps), how long a known-good reward takes to show success on a typical seed."""
    epochs = sorted(-(-int(s) // epoch_steps) for s in steps_to_80)
    return epochs[len(epochs) // 2]


def try_and_budget(row: dict[str, Any], epoch_steps: int, explore_every: int) -> dict[str, int | None]:
    """``{"try_epochs", "budget"}`` of a calibration entry ``row`` (its ``steps_to_80``, the slowest
    seed's, and each of its ``per_seed`` ``steps_to_80``): :func:`try_epochs` and the :func:`budget` that
    holds four such tries; both None where a seed never reached 80 %."""
    if row["steps_to_80"] is None:
        return {"try_epochs": None, "budget": None}
    tried = try_epochs([s["steps_to_80"] for s in row["per_seed"]], epoch_steps)
    return {"try_epochs": tried, "budget": budget(row["steps_to_80"], epoch_steps, explore_every, tried)}


def _success(stats: np.ndarray, th: Thresholds) -> float:
    ok = (stats[:, 0] > 0) & (stats[:, 1] > th.x_final) & (stats[:, 2] <= th.ctrl)
    if th.ctrl_mean is not None:
        ok &= stats[:, 3] <= th.ctrl_mean
    return float(np.mean(ok))


def oracle_config(task: Any, spec: str, seed: int, steps: int) -> TrainConfig:
    """The Oracle's calibration run of ``spec`` (its easy level): the task's defaults and PPO settings, the
    :data:`HORIZON` as its length (so that a longer calibration resumes the same run), no final evaluation.

    Raises:
        ValueError: ``steps`` is beyond the horizon.
    """
    if steps > HORIZON:
        raise ValueError(f"--calibration-steps {steps} is beyond the calibration horizon {HORIZON}")
    return TrainConfig(
        **{
            **TrainConfig.task_defaults(task.defaults),
            "task": spec,
            "task_kwargs": {"level": "easy"},
            "method": "oracle",
            "seed": seed,
            "total_steps": HORIZON,
            "learner": dict(task.defaults["ppo_config"]),
            "eval_episodes": 0,
            "checkpoint_every": 10**9,
        }
    )


def _train_keeping_policies(
    cfg: TrainConfig, task: Any, out: Path, steps: int, every: int
) -> list[tuple[int, Path]]:
    """Train to ``steps``, keeping the learner every ``every`` steps; ``[(env steps, file)]``.

    Kept policies are reused: training resumes from the run's checkpoint past the last one kept.
    """
    import torch

    from morse.trainer.api import run_training
    from morse.trainer.run_dir import RunDir

    chunk = max(1, every // cfg.steps_per_epoch)
    last = max(1, -(-steps // cfg.steps_per_epoch))
    marks = [*range(chunk, last, chunk), last]
    kept = []
    for epoch in marks:
        steps = epoch * cfg.steps_per_epoch
        path = out / f"policy_{steps}.pt"
        if not path.is_file():
            state = RunDir(out).load_checkpoint() if (out / "checkpoint.pt").is_file() else None
            at = 0 if state is None else int(state["epoch"])
            if at > epoch:
                raise RuntimeError(f"{out}: checkpoint at epoch {at} is past the missing {path.name}")
            run_training(cfg, out, task=task, resume=at > 0, progress=False, stop_after_epochs=epoch - at)
            state = RunDir(out).load_checkpoint()
            torch.save(state["learner"], path)
        kept.append((steps, path))
    return kept


def oracle_curve(env: str, steps: int, every: int, seed: int, run_root: str) -> list[tuple[int, np.ndarray]]:
    """Train (or reuse) the Oracle of ``env`` on ``seed`` and evaluate its kept policies:
    ``[(env steps, stats [n, 4])]`` (:func:`_rollout_stats`; :data:`FINAL_EPISODES` for the last policy,
    :data:`CURVE_EPISODES` before)."""
    import torch

    from morse.envs.mujoco_tasks import TABLE_THRESHOLDS, mujoco_task
    from morse.trainer.trainer import Trainer

    torch.set_num_threads(1)
    task = mujoco_task(env, "easy", TABLE_THRESHOLDS[env])
    cfg = oracle_config(task, env, seed, steps)
    out = Path(run_root) / f"calibrate_{env}_s{seed}"
    kept = _train_keeping_policies(cfg, task, out, steps, every)
    trainer = Trainer(cfg, task)
    curve: list[tuple[int, np.ndarray]] = []
    for i, (at, path) in enumerate(kept):
        trainer.learner.load_state_dict(torch.load(path, weights_only=False))
        n = FINAL_EPISODES if i == len(kept) - 1 else CURVE_EPISODES
        curve.append((at, _rollout_stats(trainer, task, n, seed)))
    trainer.runner.close()
    return curve


def _spread(x: np.ndarray) -> dict[str, float]:
    return {"min": float(x.min()), "mean": float(x.mean()), "max": float(x.max())}


def calibration_entry(
    env: str, act_dim: int, curves: dict[int, list[tuple[int, np.ndarray]]]
) -> dict[str, Any]:
    """The calibration.json entry of ``env`` from the Oracle's curves per seed (stats ``[n, 4]``): the
    criteria from the final policies' episodes, seed by seed (:func:`criteria`), the spread of their pooled
    statistics, the success under the table's and the recalibrated criteria, then each seed's final
    success, its own limits and its curve under the recalibrated criteria, and :func:`leave_one_out`;
    ``steps_to_80`` is the slowest seed's."""
    from morse.envs.mujoco_tasks import TABLE_THRESHOLDS

    finals = {seed: curve[-1][1] for seed, curve in curves.items()}
    pooled = np.concatenate([finals[s] for s in sorted(finals)])
    table = TABLE_THRESHOLDS[env]
    th = criteria(env, [finals[s] for s in sorted(finals)], table.x_final, act_dim)
    per_seed = []
    for seed, curve in sorted(curves.items()):
        own = _seed_criteria(env, finals[seed], table.x_final, act_dim)
        succ_curve = [{"steps": s, "success": _success(st, th)} for s, st in curve]
        per_seed.append(
            {
                "seed": seed,
                "steps": curve[-1][0],
                "oracle_success": _success(finals[seed], th),
                "own_limits": dict(zip(("x_final", "ctrl", "ctrl_mean"), own, strict=True)),
                "table_success": _success(finals[seed], table),
                "curve": succ_curve,
                "steps_to_80": next((c["steps"] for c in succ_curve if c["success"] >= 0.8), None),
            }
        )
    reached = [s["steps_to_80"] for s in per_seed]
    return {
        "env": env,
        "seeds": sorted(curves),
        "leave_one_out": leave_one_out(env, act_dim, finals, table.x_final),
        "steps": max(s["steps"] for s in per_seed),
        "episodes": len(pooled),
        "deterministic": True,
        "survival_rate": float((pooled[:, 0] > 0).mean()),
        "final_x": _spread(pooled[:, 1]),
        "max_action_sq_per_episode": _spread(pooled[:, 2]),
        "mean_action_sq_per_episode": _spread(pooled[:, 3]),
        "table": {"x_final": table.x_final, "ctrl": table.ctrl, "oracle_success": _success(pooled, table)},
        "action_dim_max_sq": act_dim,
        "recalibrated": {
            "x_final": th.x_final,
            "ctrl": th.ctrl,
            "ctrl_vacuous": bool(th.ctrl >= act_dim),
            "ctrl_mean": th.ctrl_mean,
            "oracle_success": _success(pooled, th),
        },
        "per_seed": per_seed,
        "steps_to_80": None if None in reached else max(reached),
    }


def leave_one_out(
    env: str, act_dim: int, finals: dict[int, np.ndarray], table_x: float
) -> list[dict[str, Any]]:
    """How the rule holds on an Oracle it did not see: for each seed, the criteria from the other seeds'
    final episodes and this seed's Oracle success under them (``[]`` with fewer than two seeds)."""
    if len(finals) < 2:
        return []
    out = []
    for seed in sorted(finals):
        rest = [finals[s] for s in sorted(finals) if s != seed]
        th = criteria(env, rest, table_x, act_dim)
        out.append(
            {
                "seed": seed,
                "criteria": {"x_final": th.x_final, "ctrl": th.ctrl, "ctrl_mean": th.ctrl_mean},
                "oracle_success": _success(finals[seed], th),
            }
        )
    return out


def _task_layout(env: str) -> tuple[int, int, int]:
    """``(action dim, env steps per epoch, explore_every)`` of ``env``'s task at its defaults: the size of
    its action box (the largest ``||a||^2`` a clipped action reaches) and what its budget depends on."""
    from morse.envs.mujoco_tasks import TABLE_THRESHOLDS, mujoco_task

    task = mujoco_task(env, "easy", TABLE_THRESHOLDS[env])
    cfg = TrainConfig(**{**TrainConfig.task_defaults(task.defaults), "task": env})
    gym_env = task.make_env()
    try:
        return int(np.prod(gym_env.action_space.shape)), cfg.steps_per_epoch, cfg.explore_every
    finally:
        gym_env.close()


def _entry(env: str, curves: dict[int, list[tuple[int, np.ndarray]]]) -> dict[str, Any]:
    """:func:`calibration_entry` with the task's epoch length, the slowest seed's ``steps_to_80`` in epochs,
    the explorer's minimum try and the budget they give (:func:`try_and_budget`); all None where a seed
    never reached 80 %."""
    act_dim, epoch_steps, explore_every = _task_layout(env)
    row = calibration_entry(env, act_dim, curves)
    reached = row["steps_to_80"]
    return {
        **row,
        "epoch_steps": epoch_steps,
        "epochs_to_80": None if reached is None else -(-reached // epoch_steps),
        **try_and_budget(row, epoch_steps, explore_every),
    }


def _curve_job(job: tuple[str, int, int, int, str]) -> list[tuple[int, np.ndarray]]:
    return oracle_curve(*job)


def _merged(out: Path, rows: list[dict[str, Any]], command: str) -> tuple[list[dict[str, Any]], list[str]]:
    """The envs of an existing ``calibration.json`` made by this code, with ``rows`` replacing theirs, and
    the commands behind them; another code's file is replaced whole."""
    old = read_json(out) if out.is_file() else None
    if not old or old.get("code_hash") != provenance.code_hash():
        return rows, [command]
    ran = {r["env"] for r in rows}
    kept = [e for e in old.get("envs", []) if e["env"] not in ran]
    commands = [c for c in old.get("commands", [old.get("command")]) if c and c != command]
    return kept + rows, [*commands, command]


def write_calibration(out: Path, rows: list[dict[str, Any]], command: str, protocol: str) -> None:
    """``out`` (a calibration.json) with ``rows`` merged into the envs of a file made by the same code, the
    commands behind them, the provenance and the protocol, written atomically."""
    envs, commands = _merged(out, rows, command)
    atomic_write_json(
        out,
        {
            "command": command,
            "commands": commands,
            **provenance.current(),
            "versions": provenance.package_versions(),
            "deterministic": True,
            "protocol": protocol,
            "envs": envs,
        },
    )


def calibrate(args: argparse.Namespace) -> int:
    """Calibrate each env of ``args.env`` on each of ``args.calibration_seeds`` (one worker process per env
    and seed) into ``OUT/calibration.json`` (merged with the other envs of a file made by the same code)."""
    out = Path(args.out) / "calibration.json"
    envs = list(dict.fromkeys(args.env))
    seeds = list(dict.fromkeys(args.calibration_seeds))
    keys = [(env, seed) for env in envs for seed in seeds]
    jobs = [(env, args.calibration_steps, args.calibration_every, seed, args.runs_dir) for env, seed in keys]
    done = dict(imap_processes(_curve_job, jobs, args.workers))  # {job index: curve}
    rows = [_entry(env, {seed: done[keys.index((env, seed))] for seed in seeds}) for env in envs]
    protocol = (
        "App. A.2 with deterministic evaluation: train the Oracle (table weights) for calibration_steps on "
        "each of the calibration seeds (held out from the experiments' seeds), evaluating its mean-action "
        f"policy every calibration_every steps ({CURVE_EPISODES} fresh episodes; {FINAL_EPISODES} at the "
        "end); per seed from its final episodes: final x: the table's threshold if >= 95 % of them pass "
        "it (Hopper, Walker2d: always the table's), else their 5th percentile; ctrl: the 95th percentile of "
        "the per-episode max ||a||^2 of the episodes passing x; where that is the action dim (no per-step "
        "limit binds), ctrl_mean: the 95th percentile of the per-episode mean ||a||^2; the criteria: the "
        "most lenient over the seeds (lowest x, highest limits), so that every seed's Oracle passes >= 90 %; "
        "leave_one_out: each seed judged by the other seeds' criteria; each seed's curve "
        "judges its kept policies by those criteria; try_epochs (the explorer's minimum try): the "
        "upper-median seed's epochs to 80 % success; budget: the smallest multiple of 0.5M env steps that "
        "is >= 1.5 x the slowest seed's steps to 80 % success and holds 4 tries (a try: try_epochs rounded "
        "up to whole explore_every windows, at least one)"
    )
    write_calibration(out, rows, command_line(args), protocol)
    print(out.read_text())
    return 0
