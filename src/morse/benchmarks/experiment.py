"""A resumable experiment runner: many training runs, two at a time, results appended as they finish.

Each run has its own run directory (checkpointed, so an interrupted run resumes from its last checkpoint)
and a key; ``results.json`` is rewritten atomically after every finished run, and runs whose key is already
in it (with the same config ``overrides``) are skipped. A crashing run is recorded as an error and never
takes finished results with it. Every write re-reads the file under a lock and merges by key, so two
experiment processes may append to one results file at the same time without losing each other's rows.
"""

from __future__ import annotations

import contextlib
import fcntl
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from morse.trainer.config import TrainConfig
from morse.utils.io import atomic_write_json, git_commit, read_json
from morse.utils.procs import WorkerDied, imap_processes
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
    """Whether ``out`` holds a checkpoint of this very config. A checkpoint of another config is set aside
    (renamed ``<name>.stale-<n>``, never deleted) so that the run starts afresh."""
    if not (out / "checkpoint.pt").is_file():
        return False
    if not config.differences(read_json(out / "config.json")):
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
) -> dict[str, Any]:
    """Run every spec not yet in ``results_path``; returns the final results dict.

    Args:
        specs: The runs.
        results_path: ``results.json`` to append to.
        run_root: Parent of the per-run directories.
        command: The command line, recorded in the file.
        workers: Parallel processes (2 on this machine's 2 cores).
        summarize_fn: ``runs -> summary rows`` (default: by method).
        extra: More top-level fields to write.
        log: Progress messages.
        aliases: ``{key: (source_key, meta)}``: runs that would be bit-identical to another spec's (e.g. the
            Oracle, whose weights do not depend on the level); after the runs, each is written as a copy of
            its source's row with ``meta`` applied and ``same_run_as = source_key``.
    """
    results_path = Path(results_path)
    specs = list(specs)
    rows = {r["key"]: r for r in load_results(results_path)["runs"]}
    todo = [s for s in specs if not (s.key in rows and _same_run(rows[s.key], s))]
    summarize_fn = summarize_fn or summarize_by(["method"])
    log(f"{len(specs) - len(todo)} runs already finished, {len(todo)} to go -> {results_path}")

    commit = git_commit()  # the code this invocation runs, taken once at launch (each run row has its own)

    def build(runs: list[dict[str, Any]]) -> dict[str, Any]:
        ok = [r for r in runs if "error" not in r]  # error rows stay in the file until their run succeeds
        return {
            "command": command,
            "commit": commit,
            **(extra or {}),
            "runs": runs,
            "summary": summarize_fn(ok),
        }

    def write(new_row: dict[str, Any] | None) -> dict[str, Any]:
        return merge_row(results_path, None if new_row is None else {**new_row, "command": command}, build)

    out = write(None)
    args = [(s, str(run_root), commit) for s in todo]
    finished = imap_processes(_star, args, max(1, min(workers, len(args) or 1)), on_death="yield")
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
