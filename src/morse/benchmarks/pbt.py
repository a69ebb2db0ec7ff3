"""``morse experiment sweep --search pbt``: Ray Tune's Population Based Training over the reward weights.

The anchor a practitioner would pick beside the Optuna TPE sweep (:mod:`morse.benchmarks.sweep`): per sweep
seed, a population of ``--population`` PPO runs, each under *constant* weights (method ``constant``), trained
together by Ray Tune's :class:`~ray.tune.schedulers.PopulationBasedTraining` with ``synch=True``. After every
perturbation interval (``--interval-steps``, rounded to whole epochs) each member reports its training
success ``P`` (the success rate of its most recent ``perf_episodes`` episodes since its last change of
weights; the metrics row's ``perf``) and a checkpoint: a morse run directory (``config.json``,
``metrics.jsonl`` of the policy's lineage, ``checkpoint.pt``: learner (policy, optimiser, normalisers),
weights, envs and RNG streams) plus ``member.json``. Then Ray's PBT lets the bottom quarter of the population
(by ``P``) *exploit* a member of the top quarter: the member restarts from the donor's checkpoint, so it
continues the donor's policy, optimiser and normalisers, and *explore* perturbs the donor's weights (Ray's
defaults: per component, resampled uniformly in the task's bounds with probability 0.25, else multiplied by
0.8 or 1.2; then clipped to the bounds). A cloned member keeps the donor's envs (mid-episode) and minibatch
stream, and continues under the new weights with a fresh action-sampling stream (torch's global generator
reseeded from the member's seed and epoch), so it does not replay the donor's next rollout.

Budget and bookkeeping: each member trains ``--member-steps`` env steps (rounded up to epochs), a sweep
``population x member-steps``. Every report reaches this process through a Tune callback, which appends it
to ``<runs-dir>/<env>_<level>_s<seed>/reports.jsonl`` (the driver alone writes it). The env steps to the
target are counted on the population's clock: when the members stand at member step ``x`` the population
has spent ``sum_m min(x, steps_m)``; the sweep's ``steps_to_target`` is that count at the first epoch whose
training success (the epoch's ended episodes, as in the TPE sweep and the MORSE runs) reached ``--target``
in any member. At the end every member evaluates its deterministic policy on ``eval_episodes`` fresh
episodes; the sweep's pick is the member with the best final ``P`` (what PBT ranks by), and its success is
the sweep's ``best_success``.

Determinism: every member's training is a function of its seed (``seed + 1000 * member``; member 0 starts
from the initial weights of a MORSE run of the same seed), its config and the checkpoint it
starts from. Ray's PBT draws its decisions from Python's ``random``, which Ray's event loop also consumes
(it shuffles futures), so seeding it once per sweep does not fix them: :func:`seeded_pbt` reseeds a private
``random`` state from ``(seed, sync step)`` at every decision and breaks ties in the score by member index.
With ``synch=True`` decisions happen only when every member has reported at the same step, so two runs of
one sweep give identical rows whatever the order in which Ray schedules the members. An interrupted sweep
resumes when the same command runs again: :meth:`ray.tune.Tuner.restore` restarts the members from their
last checkpoints (after a crash: as of Tune's last save of its state), :func:`seeded_pbt` takes up PBT's
state from their last reports, and a member's re-run interval replaces its earlier report; a sweep
interrupted with Ctrl-C and resumed gives the uninterrupted sweep's row (both tested, four members on two
CPUs and two members).

Provenance as in the TPE sweep: ``sweep.json`` in the sweep's folder records the code hash and the settings;
resuming a sweep another code made is refused, one of other settings is set aside (renamed) and run afresh.
Every member refuses to train where the code or package versions differ from the driver's
(:func:`morse.benchmarks.backends.check_worker`). Ray runs a local cluster of ``--workers`` CPUs by default,
or joins ``--backend ray --ray-address ADDR`` (then the runs directory must be on storage every node sees).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib.metadata
import json
import os
import random
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.backends import RayBackend, backend_from_args, check_worker, driver_expect
from morse.benchmarks.experiment import curve_rows, merge_row
from morse.benchmarks.markdown import captioned_table
from morse.benchmarks.paired import paired_stats, paired_table
from morse.benchmarks.speed import first_crossing, speed_stats, speed_table
from morse.benchmarks.sweep import (
    as_run,
    budget_label,
    command_lines,
    constant_config,
    finish,
    pending_seeds,
)
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line, read_json
from morse.utils.stats import summarize

LABEL = "PBT (Ray Tune, constant weights)"
#: The PBT-only flags and their defaults (None on the parser, so that ``--search tpe`` can refuse them).
PBT_DEFAULTS = {"population": 4, "member_steps": 500_000, "interval_steps": 100_000}
#: Member ``m`` of sweep seed ``s`` trains with seed ``s + SEED_STRIDE * m`` (sweep seeds stay below it).
SEED_STRIDE = 1000
#: Ray's PBT defaults, written into every row: the share of the population that exploits (and is
#: exploited), the probability that explore resamples a component, the factors it otherwise multiplies by.
QUANTILE, RESAMPLE, FACTORS = 0.25, 0.25, (1.2, 0.8)
MEMBER_FILE = "member.json"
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


# ---------------------------------------------------------------------------------------------- a member
def member_seed(seed: int, member: int) -> int:
    """The training seed of ``member`` in the sweep of ``seed``."""
    return seed + SEED_STRIDE * member


def member_config(args: dict[str, Any], seed: int, member: int, weights: dict[str, float]) -> TrainConfig:
    """The member's constant-weights PPO run (the TPE trial's config, with the member's seed and budget)."""
    return constant_config(args, member_seed(seed, member), weights, steps=args["member_steps"])


def initial_weights(args: dict[str, Any], seed: int) -> list[dict[str, float]]:
    """Per member, the weights a constant run of the member's seed would draw (the first draw of
    ``default_rng(seed)``, uniform in the bounds: :meth:`morse.trainer.trainer.Trainer._initial_weights`)."""
    names, (lo, hi) = _names(args), _bounds(args)
    out = []
    for m in range(args["population"]):
        draw = np.random.default_rng(member_seed(seed, m)).uniform(lo, hi, size=len(names))
        out.append({n: float(v) for n, v in zip(names, draw, strict=True)})
    return out


def state_digest(obj: Any) -> str:
    """A 12-hex digest of a nested state (dicts, lists, tensors, arrays, numbers): equal states, equal
    digests. Used to check that a cloned member starts from its donor's learner state."""
    import torch

    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, dict):
            for k in sorted(x, key=str):
                h.update(str(k).encode())
                feed(x[k])
        elif isinstance(x, list | tuple):
            h.update(b"[")
            for v in x:
                feed(v)
            h.update(b"]")
        elif isinstance(x, torch.Tensor):
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, np.ndarray):
            h.update(np.ascontiguousarray(x).tobytes())
        else:
            h.update(repr(x).encode())

    feed(obj)
    return h.hexdigest()[:12]


def open_member(
    cfg: TrainConfig, member: int, checkpoint_dir: str | Path | None
) -> tuple[Any, list[dict[str, Any]], int | None]:
    """The member's :class:`~morse.trainer.trainer.Trainer`, set up from the checkpoint PBT hands it.

    Args:
        cfg: The member's config; ``cfg.init_weights`` are the weights it trains under from now on.
        member: Its index in the population.
        checkpoint_dir: A checkpoint written by :func:`save_member` (None: a fresh start).

    Returns:
        ``(trainer, lineage rows, donor)``: the metrics rows of the checkpoint's policy so far, and the
        member whose checkpoint was cloned (None when the member continues its own checkpoint under its own
        weights: then the trainer continues bit for bit).
    """
    import torch

    from morse.trainer.run_dir import RunDir
    from morse.trainer.trainer import Trainer

    trainer = Trainer(cfg)
    if checkpoint_dir is None:
        return trainer, [], None
    run = RunDir(checkpoint_dir)
    meta = read_json(run.path / MEMBER_FILE)
    state = run.load_checkpoint()
    if state is None:
        raise ValueError(f"{run.path}: a PBT checkpoint without checkpoint.pt")
    state.pop("code_hash", None)
    trainer.load_state_dict(state)
    if meta["member"] == member and meta["weights"] == cfg.init_weights:
        return trainer, run.read_metrics(), None
    # Exploit (or explore of the member's own weights): the donor's learner, envs and counters, the new
    # constant weights, P forgotten, and an action stream of this member's own.
    c = trainer.task.weight_vector(cfg.init_weights, "PBT weights")
    trainer.outer.jump(trainer, c, reset_policy=False)
    torch.manual_seed(int(np.random.SeedSequence([cfg.seed, trainer.epoch]).generate_state(1)[0]))
    return trainer, run.read_metrics(), int(meta["member"])


def save_member(
    path: str | Path,
    trainer: Any,
    cfg: TrainConfig,
    member: int,
    history: list[dict[str, Any]],
) -> None:
    """Write the member's checkpoint as a morse run directory (``config.json`` with provenance,
    ``metrics.jsonl`` of the lineage, ``checkpoint.pt``) plus ``member.json`` (who wrote it, under which
    weights, at which env step)."""
    from morse.trainer.run_dir import RunDir

    run = RunDir(path)
    made_by = {**provenance.current(), "versions": provenance.package_versions()}
    run.write_config({**cfg.to_dict(), **made_by})
    run.write_metrics(history)
    run.save_checkpoint({**trainer.state_dict(), "code_hash": made_by["code_hash"]})
    meta = {"member": member, "weights": cfg.init_weights, "env_steps": trainer.log.env_steps}
    atomic_write_json(run.path / MEMBER_FILE, meta)


def _score(row: dict[str, Any]) -> float:
    """PBT's metric after an interval: ``P`` (else the epoch's success, else 0: no episode ended yet)."""
    for key in ("perf", "success_rate"):
        if row.get(key) is not None:
            return float(row[key])
    return 0.0


def train_member(config: dict[str, Any], args: dict[str, Any], seed: int, expect: dict | None) -> None:
    """Ray Tune's function trainable: one member, from the checkpoint Tune hands it to the end, reporting
    after every interval (``config``: ``{"lineage": int, "weights": {name: float}}``)."""
    import torch
    from ray import tune

    check_worker(expect)
    torch.set_num_threads(1)
    member = member_index(tune.get_context().get_trial_name())
    cfg = member_config(args, seed, member, {n: float(config["weights"][n]) for n in _names(args)})
    checkpoint = tune.get_checkpoint()
    with checkpoint.as_directory() if checkpoint is not None else contextlib.nullcontext() as d:
        trainer, history, donor = open_member(cfg, member, d)
    k = args["interval_epochs"]
    while trainer.epoch < cfg.n_epochs:
        start = {"env_steps": trainer.log.env_steps, "state": state_digest(trainer.learner.state_dict())}
        end = min(cfg.n_epochs, (trainer.epoch // k + 1) * k)
        rows = []
        while trainer.epoch < end:
            rows.append(trainer.run_epoch())
        history += rows
        report = {
            "member": member,
            "env_steps": trainer.log.env_steps,
            "score": _score(rows[-1]),
            "weights": dict(cfg.init_weights),
            "donor": donor,
            "start": start,
            "end_state": state_digest(trainer.learner.state_dict()),
            "epochs": curve_rows(rows),
        }
        if trainer.epoch >= cfg.n_epochs and cfg.eval_episodes > 0:
            report["eval_success"] = trainer.evaluate()
        with tempfile.TemporaryDirectory(prefix="morse-pbt-") as tmp:
            save_member(tmp, trainer, cfg, member, history)
            tune.report(report, checkpoint=tune.Checkpoint.from_directory(tmp))
        donor = None
    trainer.runner.close()


def member_index(trial_name: str) -> int:
    """``"member3"`` -> 3 (trials are named by :func:`_trial_name`)."""
    return int(trial_name.removeprefix("member"))


def _trial_name(trial: Any) -> str:
    """A trial's name and folder: ``member<i>``, from its initial config (PBT's exploit later replaces a
    trial's config with the donor's, ``lineage`` included; the name stays)."""
    return f"member{trial.config['lineage']}"


# ---------------------------------------------------------------------------------------------- PBT
class UniformResample:
    """Explore's resampling distribution of one weight: uniform in ``[lo, hi]`` from Python's ``random``
    (the stream :func:`seeded_pbt` seeds; Tune's own ``tune.uniform`` would draw from numpy's)."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = float(lo), float(hi)

    def __call__(self) -> float:
        return random.uniform(self.lo, self.hi)


class ClipWeights:
    """Tune's ``custom_explore_fn``: after explore, each weight clipped into the task's bounds."""

    def __init__(self, lo: float, hi: float) -> None:
        self.lo, self.hi = float(lo), float(hi)

    def __call__(self, config: dict[str, Any]) -> dict[str, Any]:
        w = config["weights"]
        return {**config, "weights": {n: min(max(float(v), self.lo), self.hi) for n, v in w.items()}}


def mutations(names: Sequence[str], bounds: tuple[float, float]) -> dict[str, Any]:
    """PBT's ``hyperparam_mutations``: every weight component, resampled within ``bounds``."""
    return {"weights": {n: UniformResample(*bounds) for n in names}}


def decision_seed(seed: int, step: Any) -> int:
    """The seed of PBT's decisions at one sync step of the sweep of ``seed``."""
    return int(np.random.SeedSequence([seed, int(step or 0)]).generate_state(1)[0])


def seeded_pbt(seed: int, **kwargs: Any) -> Any:
    """Ray Tune's ``PopulationBasedTraining(**kwargs)`` (``synch=True``) with three changes.

    Its decisions draw from a ``random`` state seeded from ``(seed, the reported step)`` at every result,
    the process's own ``random`` state left as it was: Ray's event loop shuffles its futures with Python's
    ``random`` a timing-dependent number of times, so a generator seeded once gives other exploit/explore
    draws from run to run.

    Ties in the score are broken by member index (Ray breaks them in the order it added the trials, which a
    restore changes).

    It picks up where a restored experiment stopped: :meth:`ray.tune.Tuner.restore` restores the trials but
    not the scheduler, whose fresh state (no member has reported; the next sync at the first interval) then
    stalls synchronous PBT for good once the members report past it (no member is below the next sync
    point). Before the first trial runs, each restored member's last report sets its PBT state (time,
    score), the last sync point is taken to be the earliest of them (its decisions were made: they are made
    when the last member reports) and the next one an interval later.
    """
    from ray.tune.schedulers import PopulationBasedTraining

    class SeededPBT(PopulationBasedTraining):
        def __init__(self, **kw: Any) -> None:
            super().__init__(**kw)
            self._picked_up = False

        def on_trial_add(self, tune_controller: Any, trial: Any) -> None:
            super().on_trial_add(tune_controller, trial)
            # PBT ranks the members by score, ties in the order of this dict: keep it the members' order
            # (a restore re-adds the trials most recently active first).
            self._trial_state = dict(
                sorted(self._trial_state.items(), key=lambda kv: member_index(str(kv[0])))
            )

        def on_trial_result(self, tune_controller: Any, trial: Any, result: dict) -> str:
            outer = random.getstate()
            random.seed(decision_seed(seed, result.get(self._time_attr)))
            try:
                return super().on_trial_result(tune_controller, trial, result)
            finally:
                random.setstate(outer)

        def choose_trial_to_run(self, tune_controller: Any) -> Any:
            if not self._picked_up:
                self._picked_up = True
                self._pick_up(tune_controller.get_trials())
            return super().choose_trial_to_run(tune_controller)

        def _pick_up(self, trials: list) -> None:
            times = {t: t.last_result[self._time_attr] for t in trials if self._time_attr in t.last_result}
            if not times:  # a fresh experiment
                return
            last_sync = min(times.values()) if len(times) == len(trials) else 0
            for t, time in times.items():
                state = self._trial_state[t]
                state.last_train_time, state.last_perturbation_time = time, last_sync
                if self._metric in t.last_result:
                    state.last_score = self._metric_op * t.last_result[self._metric]
                    state.last_result = t.last_result
            self._next_perturbation_sync = max(
                self._next_perturbation_sync, last_sync + self._perturbation_interval
            )

    return SeededPBT(**kwargs)


#: What a member reports after each interval (beside Tune's own fields), as ``reports.jsonl`` keeps it.
REPORT_KEYS = (
    "member",
    "env_steps",
    "score",
    "weights",
    "donor",
    "start",
    "end_state",
    "epochs",
    "eval_success",
)


def _recorder(path: Path) -> Any:
    """A Tune callback that appends every member's report (with its ``member`` and ``env_steps``) to
    ``path`` as one JSON line, in the driver."""
    from ray import tune

    keys = REPORT_KEYS

    class Recorder(tune.Callback):
        def on_trial_result(
            self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
        ) -> None:
            row = {k: result[k] for k in keys if k in result}
            with open(path, "a") as fh:
                fh.write(json.dumps(row) + "\n")
                fh.flush()

    return Recorder()


def read_reports(path: Path) -> dict[int, list[dict[str, Any]]]:
    """Per member, its reports by env step: a report made again (an interval re-run after a failure or a
    resume) replaces the earlier one; a line cut short by a crash is skipped."""
    by: dict[int, dict[int, dict[str, Any]]] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            by.setdefault(int(r["member"]), {})[int(r["env_steps"])] = r
    return {m: [rs[s] for s in sorted(rs)] for m, rs in sorted(by.items())}


# ---------------------------------------------------------------------------------------------- a sweep
def _task(args: dict[str, Any]) -> Any:
    from morse.tasks.registry import make_task

    return make_task(args["env"], **({} if args["level"] is None else {"level": args["level"]}))


def _names(args: dict[str, Any]) -> list[str]:
    return list(_task(args).weight_names)


def _bounds(args: dict[str, Any]) -> tuple[float, float]:
    lo, hi = _task(args).bounds
    return float(lo), float(hi)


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


def population_curve(curves: Sequence[Sequence[Sequence[Any]]]) -> list[list[Any]]:
    """The population's curve on its clock: per member step ``x`` (the members' epochs, in order), the env
    steps the population has spent, ``sum_m min(x, steps_m)``, and the best training success of an epoch
    ending at ``x`` (None where none had ended episodes).

    Args:
        curves: Per member, its curve rows ``[env_steps, success, ...]`` in order.
    """
    budgets = [int(c[-1][0]) if c else 0 for c in curves]
    best: dict[int, float | None] = {}
    for curve in curves:
        for row in curve:
            x = int(row[0])
            s = best.get(x)
            best[x] = row[1] if s is None else (s if row[1] is None else max(s, row[1]))
    return [[sum(min(x, b) for b in budgets), best[x]] for x in sorted(best)]


def sweep_row(args: dict[str, Any], seed: int, reports: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """The sweep's results row from its members' reports (:func:`read_reports`)."""
    members = []
    for m in range(args["population"]):
        reps = reports[m]
        final = reps[-1]
        members.append(
            {
                "member": m,
                "seed": member_seed(seed, m),
                "initial_weights": reps[0]["weights"],  # a member is first exploited after its first report
                "final_weights": final["weights"],
                "final_score": final["score"],
                "eval_success": final.get("eval_success"),
                "env_steps": final["env_steps"],
                "curve": [row for r in reps for row in r["epochs"]],
                "exploits": [
                    {
                        "env_steps": r["start"]["env_steps"],
                        "donor": r["donor"],
                        "weights": r["weights"],
                        "state": r["start"]["state"],
                    }
                    for r in reps
                    if r["donor"] is not None
                ],
                "intervals": [
                    {k: r[k] for k in ("env_steps", "score", "weights", "donor", "start", "end_state")}
                    for r in reps
                ],
            }
        )
    curve = population_curve([m["curve"] for m in members])
    best = max(range(len(members)), key=lambda i: (members[i]["final_score"], -i))
    total = int(sum(m["env_steps"] for m in members))
    success = members[best]["eval_success"]
    return {
        "key": f"{args['env']}/{args['level']}/s{seed}",
        "env": args["env"],
        "level": args["level"],
        "seed": seed,
        "method": LABEL,
        "overrides": args["overrides"],
        "population": args["population"],
        "interval_env_steps": args["interval_epochs"] * args["steps_per_epoch"],
        # Ray's version shapes the decisions (its PBT), and is not among the file's ``versions``.
        "pbt": {
            "ray": importlib.metadata.version("ray"),
            "quantile_fraction": QUANTILE,
            "resample_probability": RESAMPLE,
            "factors": list(FACTORS),
        },
        "members": members,
        "exploits": sum(len(m["exploits"]) for m in members),
        "env_steps": total,
        "cumulative_env_steps": total,
        "curve": curve,
        "steps_to_target": first_crossing([curve], args["target"]),
        "best_member": best,
        "best_weights": members[best]["final_weights"],
        "best_success": float("nan") if success is None else float(success),
        "success_rate": float("nan") if success is None else float(success),
    }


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


def _results(runs: list[dict[str, Any]], args: dict[str, Any]) -> dict[str, Any]:
    """Top-level file: per-sweep rows plus, per env and level, the best members' success and the sweeps that
    reached the target."""
    runs = sorted(runs, key=lambda r: (r["env"], r["level"], r["seed"]))
    summary = []
    for env, level in sorted({(r["env"], r["level"]) for r in runs}):
        group = [r for r in runs if (r["env"], r["level"]) == (env, level)]
        summary.append(
            {
                "env": env,
                "level": level,
                "method": LABEL,
                "population": sorted({r["population"] for r in group}),
                "env_steps": int(np.mean([r["env_steps"] for r in group])),
                "reached": sum(r["steps_to_target"] is not None for r in group),
                **summarize([r["best_success"] for r in group]),
            }
        )
    return {
        "command": args["command"],
        **args.get("provenance", {}),
        "target": args["target"],
        "runs": runs,
        "summary": summary,
    }


def comparable_runs(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows of experiment, TPE-sweep and PBT-sweep results files as run rows labelled ``"method, N.NM
    steps"`` (one method is compared with another at one budget), for the paired reports."""
    out = []
    for r in rows:
        if "error" in r:
            continue
        if "trials" in r and "cumulative_env_steps" in r:  # a TPE sweep
            r = as_run(r)
        if "curve" not in r or "method" not in r or "success_rate" not in r:
            continue
        out.append({**r, "method": budget_label(r["method"], r.get("env_steps", r["curve"][-1][0]))})
    return out


def write_report(data: dict[str, Any], out: Path, others: list[dict[str, Any]] | None = None) -> None:
    """``table.md``: the best members' success (mean, CI, n), env steps to the target per sweep, and the
    sweeps beside the runs of ``others`` (MORSE, TPE sweeps, ... on the same env and level): env steps to the
    target and final success, paired by seed with MORSE at the PBT sweeps' budget."""
    runs = data["runs"]
    lines = [
        "# Ray Tune PBT over constant weights (a population of PPO runs per sweep)",
        "",
        *command_lines(runs),
        "",
        "| env | level | population | env steps | best member's success (mean) | 95 % CI | n |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in data["summary"]:
        lines.append(
            f"| {s['env']} | {s['level']} | {', '.join(map(str, s['population']))} | {s['env_steps']:,} | "
            f"{s['mean']:.3f} | [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}] | {s['n']} |"
        )
    lines += [
        "",
        f"Env steps (all members together) until a member's training success first reached "
        f"{data['target']:.0%}, and the sweep's exploits:",
        "",
    ]
    for r in runs:
        hit = r["steps_to_target"]
        lines.append(
            f"- {r['env']} {r['level']} seed {r['seed']}: "
            + (f"{hit:,}" if hit is not None else f"not within {r['env_steps']:,}")
            + f"; {r['exploits']} exploits, best member {r['best_member']}"
        )
    lines += paired_sections(runs, others or [], data["target"])
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")


def paired_sections(
    runs: Sequence[dict[str, Any]], others: Sequence[dict[str, Any]], target: float
) -> list[str]:
    """Env steps to ``target`` and final success of every method at the budget of the sweeps ``runs`` (on
    their env and level; the runs of ``others`` at other budgets are left out), each paired by seed with
    MORSE at that budget (when ``others`` has such MORSE runs)."""
    budgets = sorted({budget_label("MORSE", r["env_steps"]) for r in runs})
    if len(budgets) != 1:
        return ["", f"Sweeps of several budgets ({', '.join(budgets)}): no comparison at equal env steps."]
    reference = budgets[0]
    at = reference.removeprefix("MORSE")  # ", 2.0M steps"
    cells = {(r["env"], r["level"]) for r in runs}
    all_runs = [
        r
        for r in comparable_runs([*runs, *others])
        if (r["env"], r["level"]) in cells and r["method"].endswith(at)
    ]
    lines: list[str] = []
    if not any(r["method"] == reference for r in all_runs):
        lines += ["", f"No MORSE runs at the sweeps' budget ({reference}) to pair with."]
    lines += speed_table(speed_stats(all_runs, target, reference=reference))
    groups: dict[tuple[str, str, str], list[float]] = {}
    for r in all_runs:
        groups.setdefault((r["env"], r["level"], r["method"]), []).append(float(r["success_rate"]))
    lines += captioned_table(
        "Final success (deterministic policy on fresh episodes: a sweep's pick, a run's final policy), "
        "bootstrap 95 % CI over seeds.",
        ["env", "level", "method", "success (mean)", "95 % CI", "n"],
        [
            [e, lv, m, f"{s['mean']:.3f}", f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]", str(s["n"])]
            for (e, lv, m), v in sorted(groups.items())
            for s in [summarize(v)]
        ],
    )
    return lines + paired_table(paired_stats(all_runs, reference=reference))
