"""Atomic file writes and run metadata: an interrupted run never leaves a half-written file."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)  # mkstemp creates 0600; results are meant to be read by others
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON atomically; ``indent=None`` writes one compact line, no spaces after the
    separators (large results files)."""
    separators = (",", ":") if indent is None else None
    atomic_write_text(path, json.dumps(obj, indent=indent, separators=separators, sort_keys=False) + "\n")


def read_json(path: str | Path) -> Any:
    """Read a JSON file; a corrupt file raises ValueError naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc


def git_commit(default: str = "unknown", root: str | Path | None = None) -> str:
    """The current commit of the source tree, with ``-dirty`` when tracked files outside ``results/`` have
    uncommitted changes (results files are what experiments write: they do not change the code that ran).

    Args:
        default: Returned when ``root`` is not a git checkout (or git is missing).
        root: The checkout (default: the one this package is imported from).
    """
    root = Path(__file__).resolve().parents[3] if root is None else Path(root)
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
        return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return default


def command_line(args: argparse.Namespace) -> str:
    """The ``morse ...`` command that produced ``args``, for the ``command`` field of a results file.

    :func:`morse.cli.main` stores the argument list it parsed as ``args.argv`` (so a call like
    ``main(["experiment", "mujoco", ...])`` from Python records its own arguments, not the caller's
    ``sys.argv``); without it, the process's ``sys.argv`` is used.
    """
    argv = getattr(args, "argv", None)
    return "morse " + shlex.join(sys.argv[1:] if argv is None else argv)
