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

# (command, sub-command or None, module, help)
_COMMANDS: list[tuple[str, str | None, str, str]] = [
    (
        "bench",
        "synthetic",
        "morse.benchmarks.synthetic",
        "outer loop on synthetic landscapes (paper Tables 1-2)",
    ),
    ("train", None, "morse.trainer.cli", "train a policy and learn its reward weights"),
    (
        "experiment",
        "cartpole",
        "morse.benchmarks.cartpole",
        "multi-objective CartPole comparison (paper Sec. 4)",
    ),
    ("demo", None, "morse.trainer.demo", "MORSE on the default task, with a plot of the run"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="morse", description="Automatic reward shaping with MORSE.")
    sub = parser.add_subparsers(dest="command", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}
    for cmd, subcmd, module, help_ in _COMMANDS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("morse"):
                continue  # a part of the library not built yet
            raise
        if subcmd is None:
            p = sub.add_parser(cmd, help=help_, description=help_)
        else:
            if cmd not in groups:
                group = sub.add_parser(cmd, help=f"{cmd} commands")
                groups[cmd] = group.add_subparsers(dest="subcommand", required=True)
            p = groups[cmd].add_parser(subcmd, help=help_, description=help_)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``morse`` console script."""
    args = build_parser().parse_args(argv)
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
