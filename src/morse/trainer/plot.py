"""``morse plot RUN_DIR [--out FILE]``: a run's success, weights and term curves as one figure.

The figure is :func:`morse.plotting.training.plot_run` (the one ``morse demo`` draws) on the rows of the
run's ``metrics.jsonl``, so it works on a run in progress or one that was interrupted as well as on a
finished one. It needs the ``plot`` extra (matplotlib); without it the command says which to install.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from morse.trainer.run_dir import RunDir

#: File name of the figure in the run directory when ``--out`` is not given.
DEFAULT_NAME = "curves.png"


def read_run(path: str | Path) -> tuple[list[dict[str, Any]], str]:
    """The metrics rows of the run in ``path`` and a title for its figure (task / method / seed).

    Raises:
        FileNotFoundError: ``path`` is not a directory, or has no ``metrics.jsonl``.
        ValueError: ``metrics.jsonl`` has no rows, or a row that is not a JSON object with ``env_steps``.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path} is not a run directory (no such directory)")
    run = RunDir(path)
    if not run.metrics_file.is_file():
        raise FileNotFoundError(
            f"{path} is not a run directory, or its run has not finished an epoch: "
            f"{run.metrics_file.name} is missing"
        )
    rows = run.read_metrics()
    if not rows:
        raise ValueError(f"{run.metrics_file} is empty: the run has not finished an epoch")
    for n, row in enumerate(rows, 1):
        if not isinstance(row, dict) or "env_steps" not in row:
            raise ValueError(f"{run.metrics_file}: line {n} is not a metrics row (no 'env_steps')")
    title = path.name
    try:
        config = run.read_config()
    except (FileNotFoundError, ValueError):
        config = {}  # metrics without config.json still plot, under the folder's name
    if {"task", "method", "seed"} <= config.keys():
        title = f"{config['task']} / {config['method']} / seed {config['seed']}"
    return rows, title


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (morse train --out)")
    p.add_argument(
        "--out",
        default=None,
        metavar="FILE",
        help=f"image to write; its suffix picks the format (default: RUN_DIR/{DEFAULT_NAME})",
    )


def run(args: argparse.Namespace) -> int:
    from morse.plotting.training import plot_run

    rows, title = read_run(args.run_dir)
    out = Path(args.out) if args.out else Path(args.run_dir) / DEFAULT_NAME
    png = plot_run(rows, out, title=title)
    events = [r.get("event") for r in rows]
    print(
        f"{png}: {len(rows)} epochs, {rows[-1]['env_steps']} env steps, "
        f"{events.count('jump')} jumps, {events.count('return')} returns"
    )
    return 0
