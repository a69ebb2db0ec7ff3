"""The resumable experiment runner: skips finished runs, reruns on changed overrides, merges writers."""

from __future__ import annotations

import json
import math
import os
import re
import signal

import pytest

from morse.benchmarks.experiment import RunSpec, run_experiment
from morse.trainer.config import TrainConfig


def _spec(key: str, seed: int, overrides: dict | None = None) -> RunSpec:
    cfg = TrainConfig(
        task="cartpole-mo",
        method="constant",
        seed=seed,
        n_envs=2,
        n_steps=10,
        total_steps=40,
        eval_episodes=2,
        **(overrides or {}),
    )
    return RunSpec(key, "Constant", cfg, {"overrides": overrides or {}})


def test_skips_finished_and_reruns_changed_overrides(tmp_path):
    res = tmp_path / "results.json"
    run_experiment([_spec("a", 0)], res, tmp_path / "runs", "cmd1", workers=1, log=lambda m: None)
    first = json.loads(res.read_text())["runs"][0]
    assert first["command"] == "cmd1" and first["overrides"] == {}
    assert first["outer_s"] == 0.0 < first["epoch_s"]  # constant weights: no outer-loop time

    msgs: list[str] = []
    run_experiment([_spec("a", 0)], res, tmp_path / "runs", "cmd2", workers=1, log=msgs.append)
    assert "0 to go" in msgs[0]
    assert json.loads(res.read_text())["runs"][0]["command"] == "cmd1"  # not rerun

    over = {"explore_every": 3}
    msgs.clear()
    run_experiment([_spec("a", 0, over)], res, tmp_path / "runs", "cmd3", workers=1, log=msgs.append)
    assert "1 to go" in msgs[0]
    rows = json.loads(res.read_text())["runs"]
    assert len(rows) == 1 and rows[0]["overrides"] == over and rows[0]["command"] == "cmd3"
    # The old run directory (other config, finished checkpoint) was set aside, not resumed.
    assert (tmp_path / "runs" / "a.stale-0" / "checkpoint.pt").is_file()
    assert json.loads((tmp_path / "runs" / "a" / "config.json").read_text())["explore_every"] == 3


def test_resume_under_another_config_is_refused(tmp_path):
    from morse.trainer.api import run_training

    cfg = _spec("a", 0).config
    run_training(cfg, tmp_path / "run", progress=False)
    other = TrainConfig(**{**cfg.to_dict(), "explore_every": 7})
    with pytest.raises(ValueError, match=r"explore_every: 25 -> 7"):
        run_training(other, tmp_path / "run", resume=True, progress=False)


def test_rows_written_by_another_process_are_kept(tmp_path):
    res = tmp_path / "results.json"
    foreign = {"key": "other", "method": "X", "seed": 9, "success_rate": 0.5}

    def log(msg: str) -> None:
        # Another experiment process appends its row to the same file while this one is running.
        if msg.startswith("[1/"):
            data = json.loads(res.read_text())
            data["runs"].append(foreign)
            res.write_text(json.dumps(data))

    out = run_experiment([_spec("a", 0), _spec("b", 1)], res, tmp_path / "runs", "c", workers=1, log=log)
    keys = sorted(r["key"] for r in out["runs"])
    assert keys == ["a", "b", "other"]
    assert sorted(r["key"] for r in json.loads(res.read_text())["runs"]) == ["a", "b", "other"]


def test_unknown_override_names_the_key():
    with pytest.raises(ValueError, match="explore_evry"):
        TrainConfig.parse_overrides(["explore_evry=10"])
    with pytest.raises(ValueError, match="key=value"):
        TrainConfig.parse_overrides(["explore_every"])
    assert TrainConfig.parse_overrides(["explore_every=10", "task=hopper"]) == {
        "explore_every": 10,
        "task": "hopper",
    }


def test_aliases_copy_the_source_row(tmp_path):
    res = tmp_path / "results.json"
    out = run_experiment(
        [_spec("oracle/easy", 0)],
        res,
        tmp_path / "runs",
        "c",
        workers=1,
        log=lambda m: None,
        aliases={"oracle/hard": ("oracle/easy", {"level": "hard"}), "x": ("missing", {})},
    )
    rows = {r["key"]: r for r in out["runs"]}
    assert set(rows) == {"oracle/easy", "oracle/hard"}  # an alias without a finished source is skipped
    assert rows["oracle/hard"]["same_run_as"] == "oracle/easy" and rows["oracle/hard"]["level"] == "hard"
    assert rows["oracle/hard"]["success_rate"] == rows["oracle/easy"]["success_rate"]


def test_a_crashing_run_is_recorded_and_the_finished_ones_are_kept(tmp_path):
    """Issue 4 sec. 5: a run that crashes mid-way never costs another run's result, and is retried."""
    from tests.bandit import bandit_task

    from morse.tasks.registry import register

    calls = {"n": 0}

    def flaky(o, a, n, i):  # fine for 12 steps, then NaN from the "simulator"
        calls["n"] += 1
        return math.nan if calls["n"] > 12 else 0.0

    register(
        "crashing-bandit", lambda **kw: bandit_task(name="crashing-bandit", terms={"a": flaky, "b": "b"})
    )
    good = TrainConfig(task="bandit-ok", method="constant", seed=0, total_steps=64, eval_episodes=4)
    register("bandit-ok", lambda **kw: bandit_task(name="bandit-ok"))
    specs = [
        RunSpec("first", "Constant", good, {"overrides": {}}),
        RunSpec("crash", "Constant", TrainConfig(**{**good.to_dict(), "task": "crashing-bandit"}), {}),
        RunSpec("last", "Constant", TrainConfig(**{**good.to_dict(), "seed": 1}), {"overrides": {}}),
    ]
    res = tmp_path / "results.json"
    run_experiment(specs, res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    rows = {r["key"]: r for r in json.loads(res.read_text())["runs"]}
    assert set(rows) == {"first", "crash", "last"}
    assert "success_rate" in rows["first"] and "success_rate" in rows["last"]
    assert "error" not in rows["first"] and "error" not in rows["last"]
    assert re.search(r"term 'a' returned nan at env \d+, step \d+", rows["crash"]["error"])
    summary = json.loads(res.read_text())["summary"]
    assert summary[0]["n"] == 2  # the error row is not counted

    msgs: list[str] = []
    run_experiment(specs, res, tmp_path / "runs", "c", workers=1, log=msgs.append)
    assert "1 to go" in msgs[0]  # only the crashed run is tried again
    again = {r["key"]: r for r in json.loads(res.read_text())["runs"]}
    assert again["first"] == rows["first"] and again["last"] == rows["last"]


def test_a_killed_worker_is_recorded_and_the_others_run(tmp_path):
    """A run whose process is killed (out of memory, a simulator segfault) becomes an error row naming the
    signal; the runner neither hangs nor loses the other runs."""
    from tests.bandit import bandit_task

    from morse.tasks.registry import register

    def killer(o, a, n, i):
        os.kill(os.getpid(), signal.SIGKILL)

    register("killed-bandit", lambda **kw: bandit_task(name="killed-bandit", terms={"a": killer, "b": "b"}))
    register("bandit-ok", lambda **kw: bandit_task(name="bandit-ok"))
    good = TrainConfig(task="bandit-ok", method="constant", seed=0, total_steps=64, eval_episodes=4)
    specs = [
        RunSpec("killed", "Constant", TrainConfig(**{**good.to_dict(), "task": "killed-bandit"}), {}),
        RunSpec("fine", "Constant", good, {}),
    ]
    res = tmp_path / "results.json"
    run_experiment(specs, res, tmp_path / "runs", "c", workers=2, log=lambda m: None)
    rows = {r["key"]: r for r in json.loads(res.read_text())["runs"]}
    assert "success_rate" in rows["fine"] and "error" not in rows["fine"]
    assert rows["killed"]["error"].startswith("WorkerDied: the worker of job 0")
    assert "killed by SIGKILL" in rows["killed"]["error"] and rows["killed"]["seed"] == 0


def test_rows_carry_the_code_hash_and_the_file_the_versions(tmp_path):
    from morse.utils.provenance import code_hash

    res = tmp_path / "results.json"
    run_experiment([_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    data = json.loads(res.read_text())
    assert data["code_hash"] == code_hash() and data["versions"]["torch"] and data["versions"]["numpy"]
    row = data["runs"][0]
    assert row["code_hash"] == code_hash() and row["commit"] == data["commit"]
    assert "versions" not in row  # once, at the top level


def _foreign_file(res, **fields):
    row = {"key": "old", "method": "Constant", "seed": 0, "success_rate": 0.5, "commit": "c0", **fields}
    res.write_text(json.dumps({"command": "c", "runs": [row], "summary": []}))


def test_rows_of_other_code_are_refused_unless_mixing_is_allowed(tmp_path):
    res = tmp_path / "results.json"
    _foreign_file(res, code_hash="0123456789ab")
    with pytest.raises(ValueError) as info:
        run_experiment([_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    msg = str(info.value)
    assert str(res) in msg and "several code hashes" in msg and "0123456789ab (1: old)" in msg
    assert "--allow-mixed" in msg and "new --out" in msg
    assert not (tmp_path / "runs").exists()  # refused before anything ran
    out = run_experiment(
        [_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None, allow_mixed=True
    )
    assert [r["key"] for r in out["runs"]] == ["old", "a"]  # the other code's row kept, not re-run
    # A finished row that this command re-runs anyway (other overrides) is no conflict.
    _foreign_file(res, code_hash="0123456789ab", key="a", overrides={"explore_every": 3})
    out = run_experiment([_spec("a", 0)], res, tmp_path / "runs2", "c", workers=1, log=lambda m: None)
    assert [r.get("code_hash") for r in out["runs"]] == [out["code_hash"]]


def test_rows_without_a_code_hash_are_identified_by_their_commit(tmp_path, monkeypatch):
    from morse.utils import provenance

    res = tmp_path / "results.json"
    _foreign_file(res)  # written before code hashes, at commit c0
    monkeypatch.setattr(provenance, "git_commit", lambda *a, **k: "c1")
    with pytest.raises(ValueError, match=r"several commits .*c0 \(1: old\); c1 \(1: \(the rows this command"):
        run_experiment([_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    monkeypatch.setattr(provenance, "git_commit", lambda *a, **k: "c0-dirty")  # the same commit, edited
    run_experiment([_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    with pytest.raises(ValueError, match="uncommitted code"):  # for callers whose report refuses it
        run_experiment(
            [_spec("b", 1)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None, refuse_dirty=True
        )


def test_other_package_versions_are_refused_unless_allowed(tmp_path):
    res = tmp_path / "results.json"
    run_experiment([_spec("a", 0)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    data = json.loads(res.read_text())
    data["versions"]["torch"] = "0.0.1"
    res.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"other package versions \(torch: 0.0.1 -> "):
        run_experiment([_spec("b", 1)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None)
    out = run_experiment(
        [_spec("b", 1)], res, tmp_path / "runs", "c", workers=1, log=lambda m: None, allow_mixed=True
    )
    rows = {r["key"]: r for r in out["runs"]}
    assert out["versions"]["torch"] == "0.0.1" and rows["b"]["versions"]["torch"] != "0.0.1"


def test_a_checkpoint_of_other_code_is_set_aside(tmp_path):
    from morse.benchmarks.experiment import resumable
    from morse.trainer.api import run_training
    from morse.trainer.run_dir import RunDir

    cfg = _spec("a", 0).config
    out = tmp_path / "runs" / "a"
    run_training(cfg, out, progress=False, stop_after_epochs=1)
    assert resumable(out, cfg)
    run = RunDir(out)
    run.write_config({**run.read_config(), **run.read_provenance(), "code_hash": "0123456789ab"})
    assert not resumable(out, cfg)
    assert json.loads((tmp_path / "runs" / "a.stale-0" / "config.json").read_text())["code_hash"] == (
        "0123456789ab"
    )
