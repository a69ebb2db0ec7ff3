"""A run directory records which code made it, and ``--resume`` refuses a checkpoint of other code."""

from __future__ import annotations

import json

import pytest

from morse.cli import main
from morse.trainer.api import run_training
from morse.trainer.config import TrainConfig
from morse.trainer.run_dir import RunDir
from morse.utils.provenance import code_hash


def _cfg() -> TrainConfig:
    return TrainConfig(
        task="cartpole-mo", method="constant", seed=0, n_envs=2, n_steps=10, total_steps=40, eval_episodes=2
    )


def test_config_summary_and_checkpoint_carry_the_code_hash(tmp_path):
    res = run_training(_cfg(), tmp_path / "run", progress=False)
    assert res.code_hash == code_hash()
    for name in ("config.json", "summary.json"):
        d = json.loads((tmp_path / "run" / name).read_text())
        assert d["code_hash"] == code_hash() and d["commit"] and "torch" in d["versions"], name
    run = RunDir(tmp_path / "run")
    assert run.load_checkpoint()["code_hash"] == code_hash()
    assert TrainConfig.from_dict(run.read_config()) == _cfg()  # provenance is not config
    assert run.read_provenance()["code_hash"] == code_hash()


def test_resume_refuses_a_checkpoint_of_other_code(tmp_path, capsys):
    out = tmp_path / "run"
    run_training(_cfg(), out, progress=False, stop_after_epochs=1)
    run = RunDir(out)
    state = run.load_checkpoint()
    run.save_checkpoint({**state, "code_hash": "0123456789ab"})
    with pytest.raises(ValueError) as info:
        run_training(_cfg(), out, resume=True, progress=False)
    msg = str(info.value)
    assert f"cannot resume {out}" in msg and "code_hash 0123456789ab" in msg and code_hash() in msg
    assert "new run directory" in msg
    # From the command line: the same refusal, exit status 2, and the run is left untouched.
    assert main(["train", "--resume", str(out), "--no-progress"]) == 2
    assert "code_hash 0123456789ab" in capsys.readouterr().err
    assert run.load_checkpoint()["code_hash"] == "0123456789ab"


def test_resume_refuses_a_run_that_predates_code_hashes(tmp_path):
    out = tmp_path / "run"
    run_training(_cfg(), out, progress=False, stop_after_epochs=1)
    run = RunDir(out)
    state = run.load_checkpoint()
    del state["code_hash"]
    run.save_checkpoint(state)
    cfg = json.loads(run.config_file.read_text())
    run.write_config({k: v for k, v in cfg.items() if k not in ("code_hash", "versions")})
    with pytest.raises(ValueError, match=r"code_hash unknown \(the run predates code hashes\)"):
        run_training(_cfg(), out, resume=True, progress=False)


def test_resume_under_the_same_code_goes_on(tmp_path):
    out = tmp_path / "run"
    run_training(_cfg(), out, progress=False, stop_after_epochs=1)
    res = run_training(_cfg(), out, resume=True, progress=False)
    assert res.env_steps == 40 and json.loads((out / "summary.json").read_text())["code_hash"] == code_hash()
    assert len(res.history) == _cfg().n_epochs
