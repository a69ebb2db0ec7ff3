"""One fresh process per job, a few at a time, results in the order they finish.

The benchmark runners used ``multiprocessing.Pool(maxtasksperchild=1)``, which waits forever when a worker
dies without answering (killed for memory, a segfault in a simulator, ``os._exit``): the job is lost and
``imap`` never returns. Here every job has its own process and pipe; a worker that exits without sending
its result is reported as :class:`WorkerDied` (naming the job and the signal), and the other jobs go on.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import signal
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any, Literal


class WorkerDied(RuntimeError):
    """A worker process exited without sending its job's result.

    Attributes:
        index: Position of the job in the job list.
        exitcode: The process's exit code (negative: killed by that signal; None: unknown, e.g. on Ray).
    """

    def __init__(self, index: int, job: Any, exitcode: int | None, how: str | None = None) -> None:
        """``how`` says how it died where the caller knows (a remote backend); else it is read from
        ``exitcode``."""
        self.index, self.exitcode = index, exitcode
        super().__init__(f"the worker of job {index} ({_short(job)}) {how or _how(exitcode)}")


def _how(exitcode: int | None) -> str:
    if exitcode is None or exitcode >= 0:
        return f"exited with code {exitcode} before sending a result"
    try:
        how = f"was killed by {signal.Signals(-exitcode).name}"
    except ValueError:
        how = f"was killed by signal {-exitcode}"
    return how + (" (out of memory?)" if exitcode == -signal.SIGKILL else "")


def _short(job: Any, n: int = 120) -> str:
    s = repr(job)
    return s if len(s) <= n else s[: n - 3] + "..."


def _child(fn: Callable[[Any], Any], job: Any, conn: Connection) -> None:
    try:
        msg: tuple = ("ok", fn(job))
    except BaseException as exc:  # sent back to the parent, which re-raises it
        tb = traceback.format_exc()
        try:
            pickle.dumps(exc)
        except Exception:
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        msg = ("err", exc, tb)
    try:
        conn.send(msg)
    except Exception as exc:  # an unpicklable result
        conn.send(("err", TypeError(f"the job's result could not be sent: {exc}"), traceback.format_exc()))
    conn.close()


def default_start_method() -> str:
    """``fork`` on Linux (runtime-registered tasks and closures reach the worker), ``spawn`` elsewhere; and
    ``forkserver`` while this process is a Ray driver: forking a process that runs Ray's threads can leave
    the child with a lock held or crash it (a local worker started by fork beside a Ray cluster died of
    SIGSEGV in the Ray backend's test)."""
    if not sys.platform.startswith("linux"):
        return "spawn"
    ray = sys.modules.get("ray")
    if ray is not None and getattr(ray, "is_initialized", lambda: False)():
        return "forkserver"
    return "fork"


def imap_processes(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int,
    start_method: str | None = None,
    on_death: Literal["raise", "yield"] = "raise",
) -> Iterator[tuple[int, Any]]:
    """Run ``fn(job)`` for every job, each in a fresh process, at most ``workers`` at a time.

    Args:
        fn: The job function (module-level unless the start method is ``fork``).
        jobs: The jobs; each is passed to ``fn`` as is.
        workers: Processes at a time (at least 1).
        start_method: ``fork``, ``spawn`` or ``forkserver`` (default: :func:`default_start_method`).
        on_death: A worker that dies without a result raises :class:`WorkerDied` (``"raise"``, after the
            running workers are terminated) or yields ``(index, WorkerDied)`` and goes on (``"yield"``).

    Yields:
        ``(index, result)`` in the order the jobs finish.

    Raises:
        WorkerDied: See ``on_death``.
        Exception: Whatever ``fn`` raised in a worker, with the worker's traceback as its ``__cause__``.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    ctx = mp.get_context(start_method or default_start_method())
    pending = list(enumerate(jobs))[::-1]
    running: dict[int, tuple[Any, Any, Connection]] = {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                i, job = pending.pop()
                parent_end, child_end = ctx.Pipe(duplex=False)
                # not daemonic: a training run may fork its own env worker (``env_workers=1``)
                proc = ctx.Process(target=_child, args=(fn, job, child_end), daemon=False)
                proc.start()
                child_end.close()  # a dead child then reads as EOF on parent_end
                running[i] = (job, proc, parent_end)
            wait([c for _, _, c in running.values()] + [p.sentinel for _, p, _ in running.values()])
            for i in [i for i, (_, p, c) in running.items() if c.poll() or not p.is_alive()]:
                job, proc, conn = running.pop(i)
                try:
                    msg = conn.recv() if conn.poll() else None
                except EOFError:
                    msg = None
                conn.close()
                proc.join()
                if msg is None:
                    died = WorkerDied(i, job, proc.exitcode)
                    if on_death == "raise":
                        raise died
                    yield i, died
                elif msg[0] == "err":
                    raise msg[1] from RuntimeError(f"in the worker of job {i} ({_short(job)}):\n{msg[2]}")
                else:
                    yield i, msg[1]
    finally:
        for _, proc, conn in running.values():
            proc.terminate()
            proc.join()
            conn.close()
