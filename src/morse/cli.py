"""The ``morse`` command line: ``train``, ``demo``, ``export``, ``plot``, ``experiment`` and ``bench``.

Each subcommand lives in the module that owns it and exposes ``add_arguments(parser)`` and ``run(args)``;
this file only wires them. A subcommand's module is imported (and its arguments added) only when that
subcommand is parsed, so ``morse --help`` and ``morse train --help`` answer without loading torch. User
errors (bad specs, bad task definitions, invalid settings) end with a one-line ``error: ...`` naming the
culprit and exit code 2, never a bare traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# (command, sub-command or None, "module" or "module:name", help). A module exposes add_arguments / run;
# with ":name" it exposes add_<name>_arguments / run_<name> (one module owning two commands).
_COMMANDS: list[tuple[str, str | None, str, str]] = [
    ("train", None, "morse.trainer.cli", "train a policy and learn its reward weights"),
    ("demo", None, "morse.trainer.demo", "MORSE on the default task, with a plot of the run"),
    ("export", None, "morse.trainer.export", "a run's reward weights as a file for stage 2 (ShapedReward)"),
    ("plot", None, "morse.trainer.plot", "a run's success, weights and term curves as a PNG"),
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
        "Optuna TPE (or --search pbt: Ray Tune PBT) over constant weights",
    ),
    (
        "experiment",
        "dr",
        "morse.benchmarks.dr",
        "stage 2 under domain randomisation: SB3 PPO on the Oracle's vs stage-1 MORSE weights",
    ),
    (
        "experiment",
        "sensitivity",
        "morse.benchmarks.sensitivity",
        "MORSE's success as the outer lr or T_explore is scaled (the paper's sensitivity figures)",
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
        "estimators",
        "morse.benchmarks.estimators",
        "implicit-function hypergradient vs the meta-gradient through k unrolled inner steps",
    ),
    (
        "bench",
        "vec-throughput",
        "morse.benchmarks.vec_throughput",
        "env steps/s of a vectorised task's VecEnv (physics and terms, no learner)",
    ),
    ("bench", "throughput", "morse.benchmarks.ppo_reference:throughput", "env steps/s: SB3, our PPO, MORSE"),
    ("bench", "overhead", "morse.benchmarks.ppo_reference:overhead", "outer-loop cost on cartpole-mo"),
    (
        "bench",
        "rsl-rl-overhead",
        "morse.benchmarks.rsl_rl_overhead",
        "MorsePPO's cost over rsl-rl's own PPO in one OnPolicyRunner (interleaved rounds)",
    ),
]


class _CommandParser(argparse.ArgumentParser):
    """A subcommand's parser that imports its module and adds the module's arguments on first use.

    Args:
        target: ``"module"`` or ``"module:name"`` (see :data:`_COMMANDS`); None for a parser that only
            groups sub-commands (``experiment``, ``bench``).
    """

    def __init__(self, *args: Any, target: str | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._target = target

    def _load(self) -> None:
        if self._target is None:
            return
        module, _, name = self._target.partition(":")
        self._target = None
        mod = importlib.import_module(module)
        getattr(mod, f"add_{name}_arguments" if name else "add_arguments")(self)
        self.set_defaults(_run=getattr(mod, f"run_{name}" if name else "run"))

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self._load()
        return super().parse_known_args(args, namespace)

    def format_usage(self) -> str:
        self._load()
        return super().format_usage()

    def format_help(self) -> str:
        self._load()
        return super().format_help()


def _available(module: str) -> bool:
    """Whether ``module`` is part of this build, found without importing it."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def build_parser() -> argparse.ArgumentParser:
    """The ``morse`` parser; each subcommand's module is imported when that subcommand is parsed."""
    parser = argparse.ArgumentParser(prog="morse", description="Automatic reward shaping with MORSE.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_CommandParser)
    groups: dict[str, argparse._SubParsersAction] = {}
    for cmd, subcmd, target, help_ in _COMMANDS:
        if not _available(target.partition(":")[0]):
            continue  # a command whose module is not part of this build
        if subcmd is None:
            sub.add_parser(cmd, help=help_, description=help_, target=target)
        else:
            if cmd not in groups:
                group = sub.add_parser(cmd, help=f"{cmd} commands")
                groups[cmd] = group.add_subparsers(dest="subcommand", required=True)
            groups[cmd].add_parser(subcmd, help=help_, description=help_, target=target)
    return parser


#: The file that marks a run directory made by ``morse train --algo rsl-rl``
#: (``morse.integrations.rsl_rl.train.RUNNER_FILE``; not imported here: it needs rsl-rl).
_RSL_RL_RUN_FILE = "rsl_rl.json"


def _runner(args: argparse.Namespace) -> Any:
    """What carries out the parsed command: its module's ``run``, except ``morse train --algo rsl-rl``
    (and ``--resume`` of such a run), which rsl-rl's OnPolicyRunner trains (``morse.integrations.rsl_rl``)."""
    if args.command == "train" and (
        args.algo == "rsl-rl" or (args.resume and (Path(args.resume) / _RSL_RL_RUN_FILE).is_file())
    ):
        from morse.integrations.rsl_rl.train import run

        return run
    return args._run


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``morse`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # what results files record as their "command" (morse.utils.io.command_line)
    try:
        return int(_runner(args)(args) or 0)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        msg = exc
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
