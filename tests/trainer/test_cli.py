"""``morse train`` / ``morse train --resume`` from the command line, and its error handling."""

from __future__ import annotations

import json

from morse.cli import main


def test_train_and_resume_cli(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "cartpole-mo",
            "--method",
            "morse",
            "--steps",
            "3000",
            "--seed",
            "1",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "explore_every=1",
            "eval_episodes=100",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "final weights: task=" in printed and "success rate" in printed
    for name in ("config.json", "metrics.jsonl", "checkpoint.pt", "summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 3000 and 0.0 <= summary["success_rate"] <= 1.0
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and {
        "env_steps",
        "success_rate",
        "terms",
        "weights",
        "hypergrad_norm",
        "neumann_skips",
        "event",
    } <= set(rows[0])
    # Resuming a finished run re-evaluates it and ends at the same place.
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert json.loads((out / "summary.json").read_text())["final_weights"] == summary["final_weights"]


def test_cli_errors_exit_nonzero_with_a_message(tmp_path, capsys):
    assert main(["train", "no-such-task", "--out", str(tmp_path / "x")]) == 2
    assert "error: unknown task 'no-such-task'" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "cartpole-mo",
                "--method",
                "oracle",
                "--steps",
                "1000",
                "--out",
                str(tmp_path / "y"),
                "--no-progress",
            ]
        )
        == 2
    )
    assert "has no oracle weights" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "nothing-here")]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    assert main(["train", "cartpole-mo", "--set", "bogus_key=1", "--out", str(tmp_path / "z")]) == 2
    assert "bogus_key" in capsys.readouterr().err


def test_user_task_file_with_a_broken_term(tmp_path, capsys):
    f = tmp_path / "task.py"
    f.write_text(
        "import gymnasium as gym\nimport morse\n"
        "def build():\n"
        "    return morse.Task(name='broken',\n"
        "        make_env=lambda: gym.make('CartPole-v1', max_episode_steps=20),\n"
        "        terms={'speed': 'x_velocity'}, success=lambda ep: True)\n"
    )
    assert main(["train", f"{f}:build", "--steps", "200", "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "term 'speed': info key 'x_velocity' missing at env 0, step 0" in err


def test_tensorboard_events_are_written(tmp_path):
    out = tmp_path / "tb-run"
    assert (
        main(
            [
                "train",
                "cartpole-mo",
                "--method",
                "gradient",
                "--steps",
                "2000",
                "--out",
                str(out),
                "--no-progress",
                "--set",
                "tensorboard=true",
                "eval_episodes=10",
            ]
        )
        == 0
    )
    events = list((out / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
