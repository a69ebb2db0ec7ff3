"""The process-per-job runner: results in completion order, a worker's exception re-raised in the parent,
a worker that dies without answering reported (never waited for forever)."""

from __future__ import annotations

import os
import signal

import pytest

from morse.utils.procs import WorkerDied, imap_processes


def _square(x: int) -> int:
    return x * x


def _boom(x: int) -> int:
    if x == 1:
        raise ValueError(f"bad job {x}")
    return x


def _die(x: int) -> int:
    if x == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if x == 2:
        os._exit(3)
    return x


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_every_job_once_with_its_index(method):
    got = dict(imap_processes(_square, [3, 1, 4, 1, 5], workers=2, start_method=method))
    assert got == {0: 9, 1: 1, 2: 16, 3: 1, 4: 25}


def test_fork_runs_closures():
    offset = 10
    assert dict(imap_processes(lambda x: x + offset, [1, 2], workers=1)) == {0: 11, 1: 12}


def test_a_worker_exception_is_reraised_with_its_traceback():
    with pytest.raises(ValueError, match="bad job 1") as info:
        list(imap_processes(_boom, [0, 1, 2], workers=1))
    assert "in the worker of job 1" in str(info.value.__cause__) and "_boom" in str(info.value.__cause__)


def test_a_dead_worker_is_named_not_waited_for():
    # One worker: job 1 is the first to die (with two, jobs 1 and 2 run together and either may die first).
    with pytest.raises(WorkerDied, match=r"job 1 \(1\) was killed by SIGKILL \(out of memory\?\)"):
        list(imap_processes(_die, [0, 1, 2, 3], workers=1))
    with pytest.raises(WorkerDied, match=r"job [12] \([12]\) (was killed by SIGKILL|exited with code 3)"):
        list(imap_processes(_die, [0, 1, 2, 3], workers=2))
    got = dict(imap_processes(_die, [0, 1, 2, 3], workers=2, on_death="yield"))
    assert got[0] == 0 and got[3] == 3
    assert isinstance(got[1], WorkerDied) and got[1].exitcode == -signal.SIGKILL
    assert isinstance(got[2], WorkerDied) and "exited with code 3 before sending a result" in str(got[2])


def test_unpicklable_result_and_bad_workers():
    with pytest.raises(TypeError, match="could not be sent"):
        list(imap_processes(lambda x: lambda: x, [0], workers=1))
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        list(imap_processes(_square, [1], workers=0))
