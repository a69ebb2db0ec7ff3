"""The Ray backend of the experiment commands: the local backend's rows seed by seed, a killed worker's run
resumed from its checkpoint, other code refused, and the flags wired into every experiment command."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.pointmass import PointMassEnv, pointmass_task

from morse.benchmarks.backends import LocalBackend, RayBackend, backend_from_args
from morse.benchmarks.experiment import RunSpec, run_experiment
from morse.cli import build_parser
from morse.trainer.config import TrainConfig
from morse.utils import provenance

needs_ray = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason='ray is not installed (pip install "morse-rl[ray]")'
)
TIMING = ("wall_s", "epoch_s", "outer_s")  # wall-clock fields: the only ones allowed to differ


def killer_task(log: str, watch: str, marker: str):
    """The point-mass task whose ``ctrl`` term logs each call's pid to ``log`` and, once ``watch`` (the
    run's checkpoint) exists and ``marker`` does not, creates ``marker`` and SIGKILLs its own process:
    a worker killed mid-run, after its first checkpoint, on the first attempt only."""
    base = pointmass_task()

    def ctrl(o, a, n, i) -> float:
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        if Path(watch).is_file() and not Path(marker).exists():
            Path(marker).touch()
            os.kill(os.getpid(), signal.SIGKILL)
        return -float(np.square(np.clip(a, -1, 1)).sum())

    return dataclasses.replace(base, make_env=PointMassEnv, terms={"forward": "dx", "ctrl": ctrl})


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster of 2 CPUs for this module (the backends join it instead of starting one)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _spec(key: str, seed: int, method: str = "morse") -> RunSpec:
    cfg = TrainConfig(
        task="cartpole-mo",
        method=method,
        seed=seed,
        n_envs=2,
        n_steps=10,
        total_steps=60,
        explore_every=2,
        eval_episodes=2,
    )
    return RunSpec(key, method, cfg, {"overrides": {}})


def _killer_spec(tmp_path: Path, name: str, marker: Path) -> RunSpec:
    runs = tmp_path / "runs"
    kwargs = {"log": str(tmp_path / f"{name}.calls"), "watch": str(runs / name / "checkpoint.pt")}
    cfg = TrainConfig(
        task=f"{Path(__file__).resolve()}:killer_task",
        task_kwargs={**kwargs, "marker": str(marker)},
        method="morse",
        algo="ppo",
        seed=3,
        n_envs=2,
        n_steps=20,
        total_steps=200,
        explore_every=2,
        checkpoint_every=1,
        eval_episodes=2,
        learner={"batch_size": 20, "n_epochs": 2},
    )
    return RunSpec(name, "MORSE", cfg, {"overrides": {}})


def _strip(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in (*TIMING, "key")}


def _rows(out: dict) -> dict[str, dict]:
    return {r["key"]: r for r in out["runs"]}


def _quiet(msg: str) -> None:
    pass


@needs_ray
def test_ray_rows_are_the_local_rows_seed_by_seed(tmp_path, ray_cluster):
    specs = [_spec(f"MORSE/s{s}", s) for s in (0, 1)] + [_spec("Constant/s0", 0, "constant")]
    local = run_experiment(specs, tmp_path / "local.json", tmp_path / "local", "c", workers=2, log=_quiet)
    ray = run_experiment(
        specs, tmp_path / "ray.json", tmp_path / "ray", "c", log=_quiet, backend=RayBackend(max_retries=0)
    )
    local_rows, ray_rows = _rows(local), _rows(ray)
    assert sorted(ray_rows) == sorted(s.key for s in specs)
    assert all("error" not in r for r in ray_rows.values())
    for key, row in local_rows.items():
        assert _strip(ray_rows[key]) == _strip(row), key
        assert ray_rows[key]["code_hash"] == provenance.code_hash()  # computed by the Ray worker
    assert local["summary"] == ray["summary"]
    assert json.loads((tmp_path / "ray.json").read_text())["runs"] == ray["runs"]  # written by the driver


@needs_ray
def test_a_killed_worker_resumes_from_its_checkpoint_and_gives_the_uninterrupted_row(tmp_path, ray_cluster):
    never = tmp_path / "never-kill"
    never.touch()
    ref = run_experiment(
        [_killer_spec(tmp_path, "ref", never)], tmp_path / "ref.json", tmp_path / "runs", "c", log=_quiet
    )["runs"][0]
    assert "error" not in ref
    marker = tmp_path / "killed"
    out = run_experiment(
        [_killer_spec(tmp_path, "cut", marker)],
        tmp_path / "results.json",
        tmp_path / "runs",
        "c",
        log=_quiet,
        backend=RayBackend(max_retries=2),
    )
    row = out["runs"][0]
    assert marker.exists()  # the first attempt was killed mid-run
    assert "error" not in row, row.get("error")
    assert _strip(row) == _strip(ref)
    # Resumed, not restarted: the retry's worker made fewer term calls than a whole run makes.
    calls = (tmp_path / "cut.calls").read_text().split()
    pids = list(dict.fromkeys(calls))
    n_ref = len((tmp_path / "ref.calls").read_text().split())
    assert len(pids) == 2
    assert 0 < calls.count(pids[1]) < n_ref
    assert calls.count(pids[0]) + calls.count(pids[1]) > n_ref  # the killed epoch's calls were redone
    assert not list((tmp_path / "runs").glob("cut.stale-*"))  # its checkpoint was resumed, not set aside


@needs_ray
def test_a_worker_killed_on_every_retry_is_recorded_and_finished_rows_are_kept(tmp_path, ray_cluster):
    res = tmp_path / "results.json"
    run_experiment([_spec("done", 0, "constant")], res, tmp_path / "runs", "c", log=_quiet)
    out = run_experiment(
        [_spec("done", 0, "constant"), _killer_spec(tmp_path, "cut", tmp_path / "killed")],
        res,
        tmp_path / "runs",
        "c",
        log=_quiet,
        backend=RayBackend(max_retries=0),
    )
    rows = _rows(out)
    assert "error" not in rows["done"]
    assert rows["cut"]["error"].startswith("WorkerDied: the worker of job 0")
    assert "died on Ray after 0 retries" in rows["cut"]["error"]
    assert _rows(json.loads(res.read_text())) == rows


@needs_ray
def test_sweep_command_on_ray_gives_the_local_rows(tmp_path, ray_cluster):
    """``morse experiment sweep --backend ray`` end to end (the CLI wiring, the sweep's own job loop)."""
    pytest.importorskip("optuna")
    pytest.importorskip("mujoco")
    from morse.cli import main

    rows = {}
    for backend in ("local", "ray"):
        argv = ["experiment", "sweep", "--seeds", "2", "--trials", "2", "--trial-steps", "40"]
        argv += ["--startup-trials", "1", "--out", str(tmp_path / backend), "--backend", backend]
        argv += ["--runs-dir", str(tmp_path / f"runs-{backend}"), "--compare", str(tmp_path / "none.json")]
        argv += ["--set", "n_envs=2", "n_steps=20", "eval_episodes=2"]
        assert main(argv) == 0
        data = json.loads((tmp_path / backend / "results.json").read_text())
        rows[backend] = [{k: v for k, v in r.items() if k != "command"} for r in data["runs"]]
    assert [r["seed"] for r in rows["ray"]] == [0, 1]
    assert rows["ray"] == rows["local"]


@needs_ray
def test_a_worker_of_other_code_is_refused_naming_both_hashes(ray_cluster):
    import math

    expect = {"code_hash": "000000000000", "versions": provenance.package_versions()}
    with pytest.raises(ValueError, match=rf"code_hash: driver 000000000000, worker {provenance.code_hash()}"):
        list(RayBackend().imap(math.sqrt, [4.0], 1, expect=expect))
    expect = {"code_hash": provenance.code_hash(), "versions": {"torch": "0.0"}}
    with pytest.raises(ValueError, match=r"runs other code than the driver - versions: driver \{'torch'"):
        list(RayBackend().imap(math.sqrt, [4.0], 1, expect=expect))
    good = {"code_hash": provenance.code_hash(), "versions": provenance.package_versions()}
    assert list(RayBackend().imap(math.sqrt, [4.0, 9.0], 1, expect=good)) in (
        [(0, 2.0), (1, 3.0)],
        [(1, 3.0), (0, 2.0)],
    )


@needs_ray
def test_a_job_error_is_raised_as_on_the_local_backend(ray_cluster):
    import math

    for backend in (LocalBackend(), RayBackend()):
        with pytest.raises(ValueError, match="math domain error"):
            list(backend.imap(math.sqrt, [-1.0], 1))


def test_bad_ray_flags_name_the_culprit(tmp_path, capsys):
    from morse.cli import main

    argv = ["experiment", "cartpole", "--backend", "ray", "--ray-address", "nonsense", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "error: --ray-address 'nonsense': expected 'auto', HOST:PORT" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()  # refused before anything ran
    with pytest.raises(ValueError, match=r"--ray-address 'nonsense': expected 'auto', HOST:PORT"):
        RayBackend("nonsense")
    with pytest.raises(ValueError, match=r"--ray-cpus-per-run must be > 0.*got 0"):
        RayBackend(cpus_per_run=0)
    parser = build_parser()
    args = parser.parse_args(["experiment", "sweep", "--ray-address", "auto"])
    with pytest.raises(ValueError, match=r"--ray-address: only with --backend ray"):
        backend_from_args(args)


@pytest.mark.parametrize("command", ["cartpole", "mujoco", "isaac", "sweep"])
def test_every_experiment_command_takes_the_backend_flags(command):
    parser = build_parser()
    args = parser.parse_args(["experiment", command])
    assert isinstance(backend_from_args(args), LocalBackend)
    flags = ["--backend", "ray", "--ray-address", "10.0.0.1:6379", "--ray-cpus-per-run", "2"]
    args = parser.parse_args(["experiment", command, *flags, "--ray-gpus-per-run", "0.5"])
    assert backend_from_args(args) == RayBackend("10.0.0.1:6379", 2.0, 0.5, 3)


def test_the_core_imports_without_ray_and_the_backend_names_the_extra(monkeypatch):
    code = (
        "import sys, morse.cli, morse.benchmarks.experiment, morse.benchmarks.backends\n"
        "morse.cli.build_parser()\nprint('ray' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(ImportError, match=r'the "ray" extra: pip install "morse-rl\[ray\]"'):
        RayBackend().connect()


@needs_ray
@pytest.mark.slow
def test_an_unreachable_cluster_is_named(ray_cluster):
    ray_cluster.shutdown()
    try:
        with pytest.raises(
            ValueError, match=r"--ray-address 10.255.255.1:6379: no Ray cluster could be joined"
        ):
            RayBackend("10.255.255.1:6379").connect()
    finally:
        ray_cluster.shutdown()
        ray_cluster.init(num_cpus=2, include_dashboard=False, log_to_driver=False)


@needs_ray
def test_local_workers_are_not_forked_from_a_ray_driver(ray_cluster):
    from morse.utils.procs import default_start_method

    assert default_start_method() == "forkserver"  # fork would copy Ray's running threads' locks
