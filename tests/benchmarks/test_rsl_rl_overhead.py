"""``morse bench rsl-rl-overhead``: the runners it compares, the interleaving, the results file."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("rsl_rl")
from rsl_rl.algorithms import PPO

from morse.benchmarks import rsl_rl_overhead
from morse.cli import main
from morse.integrations.rsl_rl import MorsePPO
from morse.tasks.registry import make_task


def test_the_runners_are_rsl_rls_ppo_and_morse_ppo_on_the_same_weights():
    task = make_task("quadcopter", level="easy")
    plain = rsl_rl_overhead.build_runner(task, "quadcopter", "easy", "rsl_rl_ppo", 4, 0)
    morse = rsl_rl_overhead.build_runner(task, "quadcopter", "easy", "morse_ppo_constant", 4, 0)
    assert type(plain.alg) is PPO and isinstance(morse.alg, MorsePPO)
    assert "morse" not in plain.cfg["algorithm"] and morse.cfg["algorithm"]["morse"]["method"] == "constant"
    assert morse.cfg["algorithm"]["morse"]["init_weights"] == task.oracle
    # The rest of the runner config is one and the same.
    strip = {k: v for k, v in morse.cfg["algorithm"].items() if k not in ("class_name", "morse")}
    assert strip == {k: v for k, v in plain.cfg["algorithm"].items() if k != "class_name"}
    with pytest.raises(ValueError, match=r"unknown variant 'ppo'.*rsl_rl_ppo"):
        rsl_rl_overhead.build_runner(task, "quadcopter", "easy", "ppo", 4, 0)


def test_rounds_rotate_the_order_and_skip_the_warm_up():
    calls: list[str] = []

    class Fake:
        def __init__(self, name: str) -> None:
            self.name = name

        def learn(self, n: int) -> None:
            calls.append(f"{self.name}{n}")

    walls = rsl_rl_overhead.timed_rounds({"a": Fake("a"), "b": Fake("b")}, 3, 2)
    assert calls == ["a3", "b3", "b3", "a3", "a3", "b3"]
    assert [len(w) for w in walls.values()] == [2, 2]


def test_the_command_writes_overheads_per_round(tmp_path):
    out = tmp_path / "ovh.json"
    argv = [
        "bench",
        "rsl-rl-overhead",
        "--n-envs",
        "4",
        "--iterations",
        "1",
        "--rounds",
        "2",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    body = json.loads(out.read_text())
    assert body["command"].startswith("morse bench rsl-rl-overhead") and body["code_hash"]
    assert set(body["wall_s"]) == {"rsl_rl_ppo", "morse_ppo_constant"}
    o = body["overhead_vs_rsl_rl_ppo"]["morse_ppo_constant"]
    walls = body["wall_s"]
    assert o["n"] == 2 and o["rounds"][0] == pytest.approx(
        walls["morse_ppo_constant"]["rounds"][0] / walls["rsl_rl_ppo"]["rounds"][0] - 1
    )
    assert body["env_steps_per_round"] == 4 * body["iterations_per_round"] * 24 and body["versions"]["torch"]
    assert body["device"] == "cpu"


@pytest.mark.skipif(
    __import__("torch").cuda.is_available(), reason="checks the message where there is no GPU"
)
def test_a_missing_cuda_device_is_named(tmp_path, capsys):
    argv = [
        "bench",
        "rsl-rl-overhead",
        "--n-envs",
        "4",
        "--device",
        "cuda",
        "--out",
        str(tmp_path / "o.json"),
    ]
    assert main(argv) == 2
    assert "device='cuda': this torch build or machine has no CUDA device" in capsys.readouterr().err
