"""A resumable experiment runner: many training runs, two at a time, results appended as they finish.

Each run has its own run directory (checkpointed, so an interrupted run resumes from its last checkpoint)
and a key; ``results.json`` is rewritten atomically after every finished run, and runs whose key is already
in it (with the same config ``overrides``) are skipped. A crashing run is recorded as an error and never
takes finished results with it. Every write re-reads the file under a lock and merges by key, so two
experiment processes may append to one results file at the same time without losing each other's rows.
The runs execute on a :mod:`~morse.benchmarks.backends` backend (local processes by default, or Ray tasks);
whichever it is, this process alone writes the results file, and a restarted run resumes its checkpoint.

Provenance: every row carries ``commit`` and ``code_hash`` (:mod:`morse.utils.provenance`; the hash is the
one the run's worker computed), the file carries ``commit``, ``code_hash`` and ``versions`` (of the packages
that shape numbers) once at the top level. A results file holds the rows of one code: before running
anything, :func:`run_experiment` refuses (``ValueError`` naming the file, the rows and the hashes) to add
rows of this code to a file whose finished rows it keeps come from another code hash (or, for rows written
before code hashes were recorded, another commit), or whose recorded ``versions`` differ from this
process's; the user writes to a new ``--out`` or passes ``allow_mixed`` (``--allow-mixed``), and then the
finished rows of the other code are kept and skipped, not re-run. A run directory whose checkpoint another
code hash made is set aside (like one of another config) and the run starts afresh.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from morse.benchmarks.backends import Backend, LocalBackend, driver_expect
from morse.trainer.config import TrainConfig
from morse.trainer.run_dir import RunDir
from morse.utils import provenance
from morse.utils.io import atomic_write_json, read_json
from morse.utils.procs import WorkerDied
from morse.utils.stats import summarize


@dataclass(frozen=True)
class RunSpec:
    """One training run of an experiment.

    Attributes:
        key: Unique id in ``results.json`` (e.g. ``"MORSE/s3"``).
        label: Method name as written in the results files.
        config: The training configuration.
        meta: Extra fields copied into the result row (env, level, ...). ``meta["overrides"]`` (config
            fields set on top of the task's defaults) is part of the run's identity: a finished row with
            other overrides is run again and replaced.
    """

    key: str
    label: str
    config: TrainConfig
    meta: dict[str, Any] = field(default_factory=dict)


def curve_rows(history: list[dict[str, Any]]) -> list[list[Any]]:
    """Per epoch: ``[env_steps, success_rate, P, [weights...], event]``, rounded to 4 decimals (file size)."""

    def rnd(x: float | None) -> float | None:
        return None if x is None else round(float(x), 4)

    return [
        [
            r["env_steps"],
            rnd(r["success_rate"]),
            rnd(r["perf"]),
            [rnd(v) for v in r["weights"].values()],
            r["event"],
        ]
        for r in history
    ]


def _error_row(spec: RunSpec, error: str, tb: str) -> dict[str, Any]:
    return {
        "key": spec.key,
        "method": spec.label,
        "seed": spec.config.seed,
        **spec.meta,
        "error": error,
        "traceback": tb,
    }


def _run_one(spec: RunSpec, run_root: str, commit: str) -> dict[str, Any]:
    import torch

    from morse.trainer.api import run_training

    torch.set_num_threads(1)
    out = Path(run_root) / spec.key.replace("/", "_").replace(" ", "_")
    t0 = time.perf_counter()
    try:
        res = run_training(spec.config, out, resume=resumable(out, spec.config), progress=False)
    except Exception as exc:  # recorded, never fatal to the experiment
        return _error_row(spec, f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=5))
    return {
        "key": spec.key,
        "method": spec.label,
        "seed": spec.config.seed,
        **spec.meta,
        "commit": commit,
        "code_hash": res.code_hash,
        "success_rate": res.success_rate,
        "env_steps": res.env_steps,
        "final_weights": res.weights,
        "initial_weights": res.initial_weights,
        "best_weights": res.best_weights,
        "wall_s": time.perf_counter() - t0,
        "curve": curve_rows(res.history),
        "jumps": sum(r["event"] == "jump" for r in res.history),
        "neumann_skips": res.history[-1]["neumann_skips"] if res.history else 0,
        "outer_steps": res.history[-1].get("grad_steps", 0) if res.history else 0,
        "returned_to_best": bool(read_json(out / "summary.json").get("returned_to_best", False)),
        "epoch_s": _total(res.history, "epoch_s"),
        "outer_s": _total(res.history, "outer_s"),
    }


def _total(history: list[dict[str, Any]], key: str) -> float | None:
    """Sum of ``key`` over the epoch rows; None if a row lacks it (written by older code, then resumed)."""
    if not history or any(key not in r for r in history):
        return None
    return float(sum(r[key] for r in history))


def resumable(out: Path, config: TrainConfig) -> bool:
    """Whether ``out`` holds a checkpoint of this very config made by this very code (``code_hash`` of its
    ``config.json``). A checkpoint of another config or code is set aside (renamed ``<name>.stale-<n>``,
    never deleted) so that the run starts afresh."""
    if not (out / "checkpoint.pt").is_file():
        return False
    run = RunDir(out)
    same_code = run.read_provenance().get("code_hash") == provenance.code_hash()
    if same_code and not config.differences(run.read_config()):
        return True
    n = 0
    while (dest := out.with_name(f"{out.name}.stale-{n}")).exists():
        n += 1
    out.rename(dest)
    return False


def _star(args: tuple[RunSpec, str, str]) -> dict[str, Any]:
    return _run_one(*args)


def load_results(path: Path) -> dict[str, Any]:
    return read_json(path) if path.is_file() else {"runs": []}


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``path``'s sidecar ``.lock`` file (one writer at a time)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def merge_row(
    path: Path, row: dict[str, Any] | None, build: Callable[[list[dict[str, Any]]], dict[str, Any]]
) -> dict[str, Any]:
    """Under the file lock: put ``row`` into the rows of ``path`` as the file is now (replacing its key;
    other writers' rows kept), write ``build(rows)`` atomically (compact JSON) and return it."""
    with locked(path):
        rows = list(load_results(path)["runs"])
        if row is not None:
            rows = [r for r in rows if r["key"] != row["key"]] + [row]
        out = build(rows)
        atomic_write_json(path, out, indent=None)
    return out


def _same_run(row: dict[str, Any], spec: RunSpec) -> bool:
    return "error" not in row and (row.get("overrides") or {}) == (spec.meta.get("overrides") or {})


MIXED_HINT = (
    "Write the rows of this code to a new --out (one results file per code version), or pass --allow-mixed "
    "to add them anyway (finished rows of the other code are then kept, not re-run, and the reports say "
    "the table is mixed)"
)


def check_append(
    path: Path,
    kept: list[dict[str, Any]],
    allow_mixed: bool = False,
    refuse_dirty: bool = False,
    file_versions: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Before adding rows of this code to the results file ``path``: apply
    :func:`morse.utils.provenance.check_rows` to its finished rows that stay (``kept``) and a row of this
    process's ``commit`` / ``code_hash``, and compare the file's ``versions`` with this process's.

    Args:
        path: The results file (named in the error).
        kept: Its finished rows that this command keeps.
        allow_mixed: Accept mixing (``--allow-mixed``).
        refuse_dirty: Also refuse uncommitted code (for a command whose own report would refuse it).
        file_versions: The ``versions`` recorded in the file (None: not recorded).

    Returns:
        The :func:`~morse.utils.provenance.check_rows` summary.

    Raises:
        ValueError: Mixed provenance without ``allow_mixed``; names the file, the rows and the hashes.
    """
    rows = [*kept, {"key": "(the rows this command adds)", **provenance.current()}]
    if not refuse_dirty:  # uncommitted code is left to the reports; mixing is checked here
        rows = [{**r, "commit": _clean(r.get("commit"))} for r in rows]
    where = f"{path} (its {len(kept)} finished rows and the rows this command adds)"
    summary = provenance.check_rows(rows, where, allow_mixed, hint=MIXED_HINT)
    now = provenance.package_versions()
    if kept and file_versions is not None and file_versions != now:
        diff = ", ".join(
            f"{k}: {file_versions.get(k)} -> {now.get(k)}"
            for k in sorted(set(file_versions) | set(now))
            if file_versions.get(k) != now.get(k)
        )
        if not allow_mixed:
            raise ValueError(f"{path}: its rows were made with other package versions ({diff}). {MIXED_HINT}")
        summary = {**summary, "mixed": True, "reasons": [*summary["reasons"], f"package versions {diff}"]}
    return summary


def _clean(commit: Any) -> Any:
    """``commit`` without ``-dirty`` (for a check that leaves uncommitted code to the reports)."""
    return commit[: -len("-dirty")] if provenance.is_dirty(commit) else commit


def run_experiment(
    specs: Iterable[RunSpec],
    results_path: str | Path,
    run_root: str | Path,
    command: str,
    workers: int = 2,
    summarize_fn: Callable[[list[dict[str, Any]]], list[dict[str, Any]]] | None = None,
    extra: dict[str, Any] | None = None,
    log: Callable[[str], None] = print,
    aliases: dict[str, tuple[str, dict[str, Any]]] | None = None,
    allow_mixed: bool = False,
    refuse_dirty: bool = False,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Run every spec not yet in ``results_path``; returns the final results dict.

    Args:
        specs: The runs.
        results_path: ``results.json`` to append to.
        run_root: Parent of the per-run directories.
        command: The command line, recorded in the file.
        workers: Parallel processes of the local backend (2 on this machine's 2 cores).
        summarize_fn: ``runs -> summary rows`` (default: by method).
        extra: More top-level fields to write.
        log: Progress messages.
        aliases: ``{key: (source_key, meta)}``: runs that would be bit-identical to another spec's (e.g. the
            Oracle, whose weights do not depend on the level); after the runs, each is written as a copy of
            its source's row with ``meta`` applied and ``same_run_as = source_key``.
        allow_mixed: Add rows to a file whose finished rows come from other code (see the module
            docstring); otherwise that is refused before anything runs.
        refuse_dirty: Refuse to run uncommitted code (``-dirty``) unless ``allow_mixed``: for callers whose
            report refuses such rows.
        backend: Where the runs execute (:mod:`morse.benchmarks.backends`; default: local processes).
            This process alone writes ``results_path``, whichever the backend; a Ray worker whose code or
            package versions differ from this process's refuses its run unless ``allow_mixed``.

    Raises:
        ValueError: Mixed provenance (:func:`check_append`), before anything runs.
    """
    results_path = Path(results_path)
    specs = list(specs)
    existing = load_results(results_path)
    rows = {r["key"]: r for r in existing["runs"]}
    todo = [s for s in specs if not (s.key in rows and _same_run(rows[s.key], s))]
    redo = {s.key for s in todo} | set(aliases or {})
    kept = [r for r in existing["runs"] if "error" not in r and r["key"] not in redo]
    file_versions = existing.get("versions")
    check_append(results_path, kept, allow_mixed, refuse_dirty, file_versions)
    summarize_fn = summarize_fn or summarize_by(["method"])
    log(f"{len(specs) - len(todo)} runs already finished, {len(todo)} to go -> {results_path}")

    # The code this invocation runs, taken once at launch (each run row has its own).
    here = provenance.current()
    commit = here["commit"]
    versions = provenance.package_versions()
    top_versions = file_versions if (kept and file_versions is not None) else versions

    def build(runs: list[dict[str, Any]]) -> dict[str, Any]:
        ok = [r for r in runs if "error" not in r]  # error rows stay in the file until their run succeeds
        return {
            "command": command,
            "commit": commit,
            "code_hash": here["code_hash"],
            "versions": top_versions,
            **(extra or {}),
            "runs": runs,
            "summary": summarize_fn(ok),
        }

    def write(new_row: dict[str, Any] | None) -> dict[str, Any]:
        if new_row is None:
            return merge_row(results_path, None, build)
        # Rows of other package versions than the file's (only with allow_mixed) carry their own.
        mine = {"versions": versions} if versions != top_versions else {}
        return merge_row(results_path, {**new_row, **mine, "command": command}, build)

    out = write(None)
    args = [(s, str(run_root), commit) for s in todo]
    backend = backend or LocalBackend()
    finished = backend.imap(_star, args, workers, on_death="yield", expect=driver_expect(allow_mixed))
    for i, (j, row) in enumerate(finished, 1):
        if isinstance(row, WorkerDied):  # killed, segfault: recorded like a crash, the other runs go on
            row = _error_row(todo[j], f"WorkerDied: {row}", "")
        out = write(row)
        status = row.get("error") or f"success {row['success_rate']:.2f} ({row['wall_s']:.0f} s)"
        log(f"[{i}/{len(args)}] {row['key']}: {status}")
    for key, (source, meta) in (aliases or {}).items():
        src = next((r for r in out["runs"] if r["key"] == source and "error" not in r), None)
        if src is not None:
            out = write({**src, **meta, "key": key, "same_run_as": source})
    return out


def add_set_argument(p: argparse.ArgumentParser, example: str) -> None:
    """``--set KEY=VALUE ...``: TrainConfig fields for every run of an experiment (parsed by
    :meth:`~morse.trainer.config.TrainConfig.parse_overrides`, recorded per row as ``overrides``)."""
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="TrainConfig fields on top of the task's defaults for every run (recorded in each row as "
        f"'overrides'; a finished run with other overrides is run again), e.g. {example}",
    )


def summarize_by(keys: list[str]) -> Callable[[list[dict[str, Any]]], list[dict[str, Any]]]:
    """Summary rows ``{*keys, mean, std, ci95, n}`` of ``success_rate`` grouped by ``keys``."""

    def fn(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        groups: dict[tuple, list[float]] = {}
        for r in runs:
            groups.setdefault(tuple(r.get(k) for k in keys), []).append(r["success_rate"])
        return [
            {**dict(zip(keys, g, strict=True)), **summarize(v)} for g, v in sorted(groups.items(), key=str)
        ]

    return fn
