"""``morse bench vec-throughput`` writes one row per env count with its provenance; Gym tasks are refused."""

from __future__ import annotations

import json

import pytest

from morse.cli import main
from morse.tasks.task import TaskError


def test_rows_per_env_count_with_provenance(tmp_path):
    out = tmp_path / "t.json"
    argv = ["bench", "vec-throughput", "--num-envs", "4", "16", "--steps", "5", "--repeats", "2"]
    assert main([*argv, "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["num_envs"] for r in data["rows"]] == [4, 16]
    assert all(r["steps_per_s"] > 0 and len(r["blocks_s"]) == 2 for r in data["rows"])
    assert {"commit", "code_hash", "versions", "command"} <= set(data)


def test_a_gymnasium_task_is_refused_by_name():
    from morse.benchmarks.vec_throughput import measure

    with pytest.raises(TaskError, match="'cartpole-mo' has no make_vec_env"):
        measure("cartpole-mo", 4, 2, 1, "cpu")


@pytest.mark.skipif(
    __import__("torch").cuda.is_available(), reason="checks the message where there is no GPU"
)
def test_a_missing_cuda_device_is_named(tmp_path, capsys):
    argv = [
        "bench",
        "vec-throughput",
        "--num-envs",
        "4",
        "--device",
        "cuda",
        "--out",
        str(tmp_path / "t.json"),
    ]
    assert main(argv) == 2
    assert "device='cuda': this torch build or machine has no CUDA device" in capsys.readouterr().err
    assert not (tmp_path / "t.json").exists()
