"""Where an experiment's runs execute: two local worker processes (the default) or Ray tasks on a cluster.

Every experiment command (``morse experiment cartpole|mujoco|isaac|sweep``) takes the same flags
(:func:`add_backend_arguments`) and builds its backend with :func:`backend_from_args`; the runners hand
their jobs to :meth:`Backend.imap` and get ``(index, result)`` back in the order the jobs finish. The
driver (the ``morse`` process) alone writes the results file, so the guarantees of
:func:`morse.benchmarks.experiment.run_experiment` hold on either backend: a row is merged into
``results.json`` as soon as its run finishes, and the run directories' checkpoints make a restarted job
resume where it stopped.

The Ray backend runs each job as one Ray task with its CPU (and GPU) share. A task whose worker dies (killed,
out of memory, its node lost) is retried by Ray (``max_retries``); the retry finds the run directory's
checkpoint and resumes it, so its row is the row an uninterrupted run gives. On a cluster of several
machines the run directories must be on storage every node sees, and each node must run the same code and
package versions as the driver: a worker whose ``code_hash`` (:func:`morse.utils.provenance.code_hash`) or
package versions differ refuses the job before training (``ValueError`` naming the node and both values),
as the local path refuses to add rows of other code to a results file. Ray is imported only when this
backend is used (the ``ray`` extra).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from morse.utils import provenance
from morse.utils.procs import WorkerDied, imap_processes

OnDeath = Literal["raise", "yield"]
RAY_EXTRA = 'the Ray backend needs the "ray" extra: pip install "morse-rl[ray]"'
_ADDRESS = re.compile(r"^(ray://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


class Backend(Protocol):
    """Runs ``fn(job)`` for every job; yields ``(index, result)`` in the order the jobs finish."""

    name: str

    def imap(
        self,
        fn: Callable[[Any], Any],
        jobs: Sequence[Any],
        workers: int,
        on_death: OnDeath = "raise",
        expect: dict[str, Any] | None = None,
    ) -> Iterator[tuple[int, Any]]:
        """Args:
            fn: The job function (module-level: it is pickled by reference).
            jobs: The jobs, each passed to ``fn`` as is.
            workers: Jobs at a time on the local backend (Ray schedules by the tasks' resource shares).
            on_death: A job whose worker died for good raises :class:`~morse.utils.procs.WorkerDied`
                (``"raise"``) or yields ``(index, WorkerDied)`` (``"yield"``).
            expect: ``{"code_hash", "versions"}`` every worker must run (None: not checked); a worker of
                other code refuses the job with a ``ValueError``.

        Raises:
            Exception: Whatever ``fn`` raised, as on the local backend.
        """
        ...


@dataclass(frozen=True)
class LocalBackend:
    """Fresh processes on this machine (:func:`morse.utils.procs.imap_processes`: forked, or started by a
    fork server while this process is a Ray driver). Both run this checkout's code, so ``expect`` is not
    checked here."""

    name: str = "local"

    def imap(
        self,
        fn: Callable[[Any], Any],
        jobs: Sequence[Any],
        workers: int,
        on_death: OnDeath = "raise",
        expect: dict[str, Any] | None = None,
    ) -> Iterator[tuple[int, Any]]:
        return imap_processes(fn, jobs, max(1, min(workers, len(jobs) or 1)), on_death=on_death)


def driver_expect(allow_mixed: bool) -> dict[str, Any] | None:
    """What every worker must run: this process's ``code_hash`` and package versions (None with
    ``allow_mixed``: rows of other code are then accepted, each carrying its worker's ``code_hash``)."""
    if allow_mixed:
        return None
    return {"code_hash": provenance.code_hash(), "versions": provenance.package_versions()}


def check_worker(expect: dict[str, Any] | None) -> None:
    """Refuse to run where the code or the package versions differ from ``expect`` (the driver's).

    Raises:
        ValueError: Names this node, the values that differ and what to do.
    """
    if expect is None:
        return
    here = {"code_hash": provenance.code_hash(), "versions": provenance.package_versions()}
    diff = [
        f"{k}: driver {expect.get(k)}, worker {here[k]}"
        for k in ("code_hash", "versions")
        if expect.get(k) != here[k]
    ]
    if diff:
        import socket

        raise ValueError(
            f"Ray worker on {socket.gethostname()} (morse at {provenance.package_root()}) runs other code "
            f"than the driver - {'; '.join(diff)}. Install the driver's code and packages on every node "
            "(or pass --allow-mixed to accept rows of other code)"
        )


def _ray_job(fn: Callable[[Any], Any], job: Any, expect: dict[str, Any] | None) -> Any:
    """The body of one Ray task: the provenance check, then the job."""
    check_worker(expect)
    return fn(job)


def _import_ray() -> Any:
    try:
        import ray
    except ModuleNotFoundError as exc:
        if exc.name != "ray":
            raise
        raise ImportError(RAY_EXTRA) from exc
    return ray


@dataclass(frozen=True)
class RayBackend:
    """One Ray task per job.

    Attributes:
        address: Cluster to join (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``); None starts a local
            cluster on this machine, unless this process is already connected to one (then that one).
        cpus_per_run: CPUs reserved per task (Ray's ``num_cpus``).
        gpus_per_run: GPUs reserved per task (``num_gpus``; the run's ``device`` setting uses it).
        max_retries: Retries of a task whose worker died (its run resumes from its checkpoint).
    """

    address: str | None = None
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    max_retries: int = 3
    name: str = "ray"

    def __post_init__(self) -> None:
        if (
            self.address is not None
            and self.address not in ("auto", "local")
            and not _ADDRESS.match(self.address)
        ):
            raise ValueError(
                f"--ray-address {self.address!r}: expected 'auto', HOST:PORT or ray://HOST:PORT (the head "
                "node's address, as `ray start --head` prints it)"
            )
        if self.cpus_per_run <= 0 or self.gpus_per_run < 0 or self.max_retries < 0:
            raise ValueError(
                f"--ray-cpus-per-run must be > 0, --ray-gpus-per-run and --ray-max-retries >= 0; got "
                f"{self.cpus_per_run}, {self.gpus_per_run} and {self.max_retries}"
            )

    def connect(self) -> Any:
        """The ``ray`` module, connected to the cluster (joining or starting it once per process).

        Raises:
            ImportError: Ray is not installed (names the extra).
            ValueError: No cluster at ``address`` (names it).
        """
        ray = _import_ray()
        if not ray.is_initialized():
            try:
                ray.init(address=self.address, log_to_driver=False)
            except (ConnectionError, RuntimeError, TimeoutError) as exc:
                if self.address is None:
                    raise ValueError(
                        f"--backend ray: a local Ray cluster could not be started ({exc})"
                    ) from exc
                raise ValueError(
                    f"--ray-address {self.address}: no Ray cluster could be joined there ({exc}). Start one "
                    "with `ray start --head`, or leave out --ray-address for a local cluster"
                ) from exc
        return ray

    def imap(
        self,
        fn: Callable[[Any], Any],
        jobs: Sequence[Any],
        workers: int,
        on_death: OnDeath = "raise",
        expect: dict[str, Any] | None = None,
    ) -> Iterator[tuple[int, Any]]:
        if not jobs:
            return
        ray = self.connect()
        task = ray.remote(_ray_job).options(
            num_cpus=self.cpus_per_run,
            num_gpus=self.gpus_per_run,
            max_retries=self.max_retries,
            retry_exceptions=False,  # a job's own error is its answer; only a lost worker is retried
        )
        index = {task.remote(fn, job, expect): i for i, job in enumerate(jobs)}
        pending = list(index)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                i = index[ready[0]]
                try:
                    result = ray.get(ready[0])
                except ray.exceptions.RayTaskError as exc:  # fn raised: re-raised as the local path does
                    cause = exc.cause if isinstance(exc.cause, Exception) else exc
                    raise cause from RuntimeError(f"in the Ray task of job {i}:\n{exc}")
                except ray.exceptions.RayError as exc:  # the worker (or its node) died, retries spent
                    how = f"died on Ray after {self.max_retries} retries ({type(exc).__name__}: {exc})"
                    died = WorkerDied(i, jobs[i], None, how=how)
                    if on_death == "raise":
                        raise died from exc
                    result = died
                yield i, result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)


def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    """The flags that choose where the runs execute (one place for every experiment command)."""
    g = p.add_argument_group("backend", "where the runs execute (see morse.benchmarks.backends)")
    g.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: --workers fresh processes on this machine; ray: one Ray task per run (the ray extra)",
    )
    g.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="Ray cluster to join (auto, HOST:PORT, ray://HOST:PORT); default: a local cluster",
    )
    g.add_argument("--ray-cpus-per-run", type=float, default=1.0, help="CPUs reserved per run")
    g.add_argument("--ray-gpus-per-run", type=float, default=0.0, help="GPUs reserved per run")
    g.add_argument(
        "--ray-max-retries",
        type=int,
        default=3,
        help="retries of a run whose worker died; a retry resumes from the run's checkpoint",
    )


def backend_from_args(args: argparse.Namespace) -> Backend:
    """The backend the flags of :func:`add_backend_arguments` name.

    Raises:
        ValueError: A ``--ray-*`` flag without ``--backend ray``, or a bad value (named).
    """
    if getattr(args, "backend", "local") == "local":
        set_ray = [
            flag
            for flag, value, default in [
                ("--ray-address", getattr(args, "ray_address", None), None),
                ("--ray-cpus-per-run", getattr(args, "ray_cpus_per_run", 1.0), 1.0),
                ("--ray-gpus-per-run", getattr(args, "ray_gpus_per_run", 0.0), 0.0),
                ("--ray-max-retries", getattr(args, "ray_max_retries", 3), 3),
            ]
            if value != default
        ]
        if set_ray:
            raise ValueError(f"{', '.join(set_ray)}: only with --backend ray")
        return LocalBackend()
    return RayBackend(args.ray_address, args.ray_cpus_per_run, args.ray_gpus_per_run, args.ray_max_retries)
