"""``morse experiment sweep --search pbt``: Ray Tune's Population Based Training over the reward weights.

The anchor a practitioner would pick beside the Optuna TPE sweep (:mod:`morse.benchmarks.sweep`): per sweep
seed, a population of ``--population`` PPO runs, each under *constant* weights (one member:
:mod:`morse.benchmarks.pbt_member`), trained together by Ray Tune's PBT with ``synch=True`` (its exploit
and explore: :mod:`morse.benchmarks.pbt_scheduler`); the sweep's row and report:
:mod:`morse.benchmarks.pbt_report`. This module is the command and the sweep driver.

An interrupted sweep resumes when the same command runs again: :meth:`ray.tune.Tuner.restore` restarts the
members from their last checkpoints (after a crash: as of Tune's last save of its state),
:func:`~morse.benchmarks.pbt_scheduler.seeded_pbt` takes up PBT's state from their last reports, and a
member's re-run interval replaces its earlier report; a sweep interrupted with Ctrl-C and resumed gives the
uninterrupted sweep's row (tested, two members).

Provenance as in the TPE sweep: ``sweep.json`` in the sweep's folder records the code hash and the settings;
resuming a sweep another code made is refused, one of other settings is set aside (renamed) and run afresh.
Every member refuses to train where the code or package versions differ from the driver's
(:func:`morse.benchmarks.backends.check_worker`). Ray runs a local cluster of ``--workers`` CPUs by default,
or joins ``--backend ray --ray-address ADDR`` (then the runs directory must be on storage every node sees).
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from morse.benchmarks.backends import RayBackend, backend_from_args, driver_expect
from morse.benchmarks.experiment import merge_row
from morse.benchmarks.pbt_member import (
    SEED_STRIDE,
    _bounds,
    _names,
    _trial_name,
    initial_weights,
    member_config,
    train_member,
)
from morse.benchmarks.pbt_report import _results, sweep_row, write_report
from morse.benchmarks.pbt_scheduler import (
    FACTORS,
    QUANTILE,
    RESAMPLE,
    ClipWeights,
    _recorder,
    mutations,
    read_reports,
    seeded_pbt,
)
from morse.benchmarks.sweep import finish, pending_seeds
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line, read_json

#: The PBT-only flags and their defaults (None on the parser, so that ``--search tpe`` can refuse them).
PBT_DEFAULTS = {"population": 4, "member_steps": 500_000, "interval_steps": 100_000}
REPORTS_FILE = "reports.jsonl"
SWEEP_FILE = "sweep.json"
#: The settings that make two sweeps the same (with the seed); a row or folder of other settings is re-run.
SETTINGS = ("env", "level", "population", "member_steps", "interval_steps", "overrides")
RAY_TUNE_EXTRA = 'PBT needs Ray Tune, the "ray" extra: pip install "morse-rl[ray]"'


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The PBT flags of ``morse experiment sweep`` (the other flags are the TPE sweep's)."""
    p.add_argument("--population", type=int, default=None, help="pbt: members per sweep (default 4)")
    p.add_argument(
        "--member-steps",
        type=int,
        default=None,
        help="pbt: env steps of each member, rounded up to epochs (default 500000; a sweep trains "
        "population x member-steps)",
    )
    p.add_argument(
        "--interval-steps",
        type=int,
        default=None,
        help="pbt: env steps of a member between PBT's exploit/explore decisions, rounded to whole epochs "
        "(default 100000)",
    )


# ---------------------------------------------------------------------------------------------- a sweep
def schedule(args: dict[str, Any]) -> dict[str, int]:
    """``{"steps_per_epoch", "epochs", "interval_epochs"}`` of a member (the interval rounded to whole
    epochs, at least one)."""
    cfg = member_config(args, 0, 0, {})
    spe = cfg.steps_per_epoch
    return {
        "steps_per_epoch": spe,
        "epochs": cfg.n_epochs,
        "interval_epochs": max(1, round(args["interval_steps"] / spe)),
    }


def _sweep_dir(args: dict[str, Any], seed: int) -> Path:
    """``<runs-dir>/<env>_<level>_s<seed>`` (a ``file.py:function`` task by its function's name)."""
    env = str(args["env"]).rpartition(":")[2] or str(args["env"])
    return Path(args["runs_dir"]).resolve() / f"{env}_{args['level']}_s{seed}"


def _free_name(path: Path) -> Path:
    """``<path>.stale-<n>`` for the first free ``n``: where a folder is set aside (never deleted)."""
    n = 0
    while (dest := path.with_name(f"{path.name}.stale-{n}")).exists():
        n += 1
    return dest


def _claim(root: Path, settings: dict[str, Any]) -> None:
    """Make ``root`` this sweep's folder: refuse one another code made, set aside one of other settings."""
    now = provenance.code_hash()
    if root.exists():
        meta = read_json(root / SWEEP_FILE) if (root / SWEEP_FILE).is_file() else {}
        if meta.get("settings") == settings and meta.get("code_hash") != now:
            raise ValueError(
                f"{root / SWEEP_FILE}: the sweep was made by code_hash {meta.get('code_hash')}, this code is "
                f"{now}; one sweep is made by one code: delete {root} to start the sweep afresh, or use "
                "another --runs-dir"
            )
        if meta.get("settings") != settings:
            root.rename(_free_name(root))
    if not root.exists():
        root.mkdir(parents=True)
        atomic_write_json(root / SWEEP_FILE, {"settings": settings, "code_hash": now})


def run_pbt_sweep(
    args: dict[str, Any], seed: int, resources: dict[str, float] | None = None, expect: dict | None = None
) -> dict[str, Any]:
    """One PBT sweep (resumed if its folder holds an interrupted one); returns its row.

    Args:
        args: The sweep's settings (``env``, ``level``, ``population``, ``member_steps``, ``interval_steps``,
            ``target``, ``runs_dir``, ``overrides``).
        seed: The sweep seed.
        resources: Ray resources of one member (default one CPU).
        expect: What every member must run (:func:`morse.benchmarks.backends.driver_expect`).

    Raises:
        ValueError: The sweep's folder was made by other code, or a member refused other code.
        RuntimeError: A member failed for good (its error attached).
    """
    from ray import tune

    sched = schedule(args)
    args = {**args, **sched}
    root = _sweep_dir(args, seed)
    _claim(root, {**{k: args[k] for k in SETTINGS}, "seed": seed})
    trainable = tune.with_resources(
        tune.with_parameters(train_member, args=args, seed=seed, expect=expect), resources or {"cpu": 1}
    )
    exp = root / "tune"
    with _tune_environment():
        if tune.Tuner.can_restore(exp):
            tuner = tune.Tuner.restore(str(exp), trainable, resume_unfinished=True, resume_errored=True)
        else:  # a fresh start (or one interrupted before Tune saved its state): no reports yet
            if exp.exists():
                exp.rename(_free_name(exp))
            (root / REPORTS_FILE).unlink(missing_ok=True)
            tuner = _new_tuner(args, seed, trainable, root)
        grid = tuner.fit()
    if grid.errors:
        _raise_member_error(root, grid.errors[0])
    reports = read_reports(root / REPORTS_FILE)
    budget = args["epochs"] * args["steps_per_epoch"]
    if any(not reports.get(m) or reports[m][-1]["env_steps"] < budget for m in range(args["population"])):
        raise KeyboardInterrupt(
            f"PBT sweep {root} stopped before its end: run the command again to resume it"
        )
    return sweep_row(args, seed, reports)


#: Environment of Ray Tune during a sweep: members keep the driver's working directory (relative paths
#: mean the same there), Tune's own per-trial result files are not written (``reports.jsonl`` is the
#: record: Tune's ``result.json`` can lose rows when PBT restarts a member), and its console output is the
#: legacy, quiet one (``verbose=0``).
TUNE_ENV = {
    "RAY_CHDIR_TO_TRIAL_DIR": "0",
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    "RAY_AIR_NEW_OUTPUT": "0",
}


@contextlib.contextmanager
def _tune_environment() -> Iterator[None]:
    """:data:`TUNE_ENV` set (where the user has not set them) for the block, restored afterwards; Tune's
    warning that no trial left a ``result.json`` silenced."""
    import logging

    saved = {k: os.environ.get(k) for k in TUNE_ENV}
    for k, v in TUNE_ENV.items():
        os.environ.setdefault(k, v)
    analysis = logging.getLogger("ray.tune.analysis.experiment_analysis")
    level = analysis.level
    analysis.setLevel(logging.ERROR)
    try:
        yield
    finally:
        analysis.setLevel(level)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _new_tuner(args: dict[str, Any], seed: int, trainable: Any, root: Path) -> Any:
    from ray import tune

    names, bounds = _names(args), _bounds(args)
    pbt = seeded_pbt(
        seed,
        time_attr="env_steps",
        metric="score",
        mode="max",
        perturbation_interval=args["interval_epochs"] * args["steps_per_epoch"],
        hyperparam_mutations=mutations(names, bounds),
        quantile_fraction=QUANTILE,
        resample_probability=RESAMPLE,
        perturbation_factors=FACTORS,
        custom_explore_fn=ClipWeights(*bounds),
        synch=True,
    )
    inits = initial_weights(args, seed)
    return tune.Tuner(
        trainable,
        param_space={
            "lineage": tune.grid_search(list(range(args["population"]))),
            "weights": tune.sample_from(_Initial(inits)),
        },
        tune_config=tune.TuneConfig(
            scheduler=pbt,
            trial_name_creator=_trial_name,
            trial_dirname_creator=_trial_name,
            reuse_actors=True,  # PBT pauses every member at every sync point: keep the processes
        ),
        run_config=tune.RunConfig(
            name="tune",
            storage_path=str(root),
            stop={"env_steps": args["epochs"] * args["steps_per_epoch"]},
            callbacks=[_recorder(root / REPORTS_FILE)],
            checkpoint_config=tune.CheckpointConfig(num_to_keep=4),
            failure_config=tune.FailureConfig(max_failures=args.get("max_failures", 3)),
            verbose=0,
        ),
    )


class _Initial:
    """``tune.sample_from``: a trial's initial weights, by its ``lineage`` (= member index)."""

    def __init__(self, inits: list[dict[str, float]]) -> None:
        self.inits = inits

    def __call__(self, config: dict[str, Any]) -> dict[str, float]:
        return dict(self.inits[config["lineage"]])


def _raise_member_error(root: Path, error: BaseException) -> None:
    cause = getattr(error, "cause", None)
    if isinstance(cause, ValueError):  # a member refused other code: the user's error, as on the backends
        raise cause
    raise RuntimeError(f"PBT sweep {root}: a member failed ({type(error).__name__}: {error})") from error


# ---------------------------------------------------------------------------------------------- the command
@contextlib.contextmanager
def ray_cluster(backend: Any, workers: int) -> Iterator[dict[str, float]]:
    """Ray for the sweeps: the cluster this process is connected to, else ``backend``'s if it is a
    :class:`~morse.benchmarks.backends.RayBackend` (``--backend ray``), else a local one of ``workers`` CPUs
    (shut down afterwards). Yields one member's resources.

    Raises:
        ImportError: Ray Tune is not installed (names the extra).
    """
    try:
        import ray
        import ray.tune  # the tune extra's dependencies
    except ModuleNotFoundError as exc:
        raise ImportError(f"{RAY_TUNE_EXTRA} ({exc})") from exc
    started = False
    if not ray.is_initialized():
        if isinstance(backend, RayBackend):
            backend.connect()
        else:
            ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
            started = True
    resources = {"cpu": 1.0}
    if isinstance(backend, RayBackend):
        resources = {"cpu": backend.cpus_per_run, "gpu": backend.gpus_per_run}
    try:
        yield resources
    finally:
        if started:
            ray.shutdown()


def run(ns: argparse.Namespace) -> int:
    """``morse experiment sweep --search pbt`` (flags filled by :func:`morse.benchmarks.sweep.run`)."""
    args = {
        "env": ns.env,
        "level": ns.level,
        "population": ns.population,
        "member_steps": ns.member_steps,
        "interval_steps": ns.interval_steps,
        "target": ns.target,
        "runs_dir": ns.runs_dir,
        "overrides": TrainConfig.parse_overrides(ns.set),
        "command": command_line(ns),
        "max_failures": getattr(ns, "ray_max_retries", 3),
    }
    backend = backend_from_args(ns)  # refuses --ray-* flags without --backend ray
    if ns.population < 2 or ns.member_steps < 1 or ns.interval_steps < 1:
        raise ValueError(
            f"--population must be >= 2, --member-steps and --interval-steps >= 1; got {ns.population}, "
            f"{ns.member_steps} and {ns.interval_steps}"
        )
    if not 0 <= ns.seeds <= SEED_STRIDE:
        raise ValueError(f"--seeds must be at most {SEED_STRIDE} (members' seeds are seed + 1000 * member)")
    path = Path(ns.out) / "results.json"
    todo = pending_seeds(ns, args, set(SETTINGS), path)
    expect = driver_expect(ns.allow_mixed)
    with ray_cluster(backend, ns.workers) if todo else contextlib.nullcontext({}) as resources:
        for seed in todo:
            row = run_pbt_sweep(args, seed, resources, expect)
            row = {
                **row,
                "commit": args["provenance"]["commit"],
                "code_hash": provenance.code_hash(),
                "command": args["command"],
                "settings": {k: args[k] for k in SETTINGS},
            }
            merge_row(path, row, lambda runs: _results(runs, args))
            print(
                f"{row['key']}: best member {row['best_member']} success {row['best_success']:.2f}, steps to "
                f"target {row['steps_to_target']}, {row['exploits']} exploits"
            )
    return finish(ns, path, lambda runs: _results(runs, args), write_report)
