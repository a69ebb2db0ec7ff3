"""The ``morse`` command line: ``train``, ``experiment``, ``bench`` and ``demo``.

Each subcommand lives in the module that owns it and exposes ``add_arguments(parser)`` and ``run(args)``;
this file only wires them. User errors (bad specs, bad task definitions, invalid settings) end with a
one-line ``error: ...`` naming the culprit and exit code 2, never a bare traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# (command, sub-command or None, "module" or "module:name", help). A module exposes add_arguments / run;
# with ":name" it exposes add_<name>_arguments / run_<name> (one module owning two commands).
_COMMANDS: list[tuple[str, str | None, str, str]] = [
    ("train", None, "morse.trainer.cli", "train a policy and learn its reward weights"),
    ("demo", None, "morse.trainer.demo", "MORSE on the default task, with a plot of the run"),
    ("export", None, "morse.trainer.export", "a run's reward weights as a file for stage 2 (ShapedReward)"),
    (
        "experiment",
        "cartpole",
        "morse.benchmarks.cartpole",
        "multi-objective CartPole comparison (paper Sec. 4)",
    ),
    ("experiment", "mujoco", "morse.benchmarks.mujoco", "MuJoCo comparison and ablations (paper Sec. 5.2)"),
    (
        "experiment",
        "isaac",
        "morse.benchmarks.mujoco:isaac",
        "the same comparison on the Isaac-half tasks, vectorised (paper Sec. 5.2: quadcopter)",
    ),
    (
        "experiment",
        "sweep",
        "morse.benchmarks.sweep",
        "Optuna TPE over constant weights, one PPO run per trial",
    ),
    (
        "experiment",
        "compare",
        "morse.benchmarks.compare",
        "one setting against its baseline, seed by seed, across two results files",
    ),
    (
        "experiment",
        "collect",
        "morse.benchmarks.collect",
        "the headline MuJoCo report: one results file and env-step budget per env",
    ),
    (
        "bench",
        "synthetic",
        "morse.benchmarks.synthetic",
        "outer loop on synthetic landscapes (paper Tables 1-2)",
    ),
    (
        "bench",
        "ppo-vs-sb3",
        "morse.benchmarks.ppo_parity",
        "our PPO vs SB3 PPO: on --task SPEC's shaped reward (deterministic success), else standard Hopper-v5",
    ),
    (
        "bench",
        "lookahead",
        "morse.benchmarks.lookahead",
        "hypergradient curvatures against the finite-difference effect of one inner update",
    ),
    (
        "bench",
        "vec-throughput",
        "morse.benchmarks.vec_throughput",
        "env steps/s of a vectorised task's VecEnv (physics and terms, no learner)",
    ),
    ("bench", "throughput", "morse.benchmarks.ppo_reference:throughput", "env steps/s: SB3, our PPO, MORSE"),
    ("bench", "overhead", "morse.benchmarks.ppo_reference:overhead", "outer-loop cost on cartpole-mo"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="morse", description="Automatic reward shaping with MORSE.")
    sub = parser.add_subparsers(dest="command", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}
    for cmd, subcmd, target, help_ in _COMMANDS:
        module, _, name = target.partition(":")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                continue  # a command whose module is not part of this build
            raise
        if subcmd is None:
            p = sub.add_parser(cmd, help=help_, description=help_)
        else:
            if cmd not in groups:
                group = sub.add_parser(cmd, help=f"{cmd} commands")
                groups[cmd] = group.add_subparsers(dest="subcommand", required=True)
            p = groups[cmd].add_parser(subcmd, help=help_, description=help_)
        getattr(mod, f"add_{name}_arguments" if name else "add_arguments")(p)
        p.set_defaults(_run=getattr(mod, f"run_{name}" if name else "run"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``morse`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # what results files record as their "command" (morse.utils.io.command_line)
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        msg = exc
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
