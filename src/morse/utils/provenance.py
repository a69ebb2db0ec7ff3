"""Provenance of runs and tables: which code made a number.

Every run row carries ``commit`` (:func:`morse.utils.io.git_commit`: the checkout's commit, ``-dirty`` when
tracked code has uncommitted changes) and ``code_hash`` (:func:`code_hash`: a hash of the ``morse`` package's
own source, independent of git, so an installed copy and a checkout of the same code agree). Results files
carry :func:`package_versions` once at the top level.

:func:`check_rows` is the rule every table builder applies to the rows it reports (``morse experiment
collect``, the MuJoCo report) and the experiment runners apply before appending to a results file:

1. No row's commit ends in ``-dirty`` (the code that ran is recorded nowhere).
2. The rows' *known* code hashes are one. A row without ``code_hash`` (written before code hashes were
   recorded) counts as unknown and never disagrees on the hash.
3. When every row carries that one code hash, their commits may differ (the package source was identical;
   the commits differ outside it: results, docs, tests). Otherwise (some row has no code hash) the rows'
   known commits must be one: the commit is then the only identity of the code. A row without ``commit``
   counts as unknown.

``allow_mixed=True`` (the ``--allow-mixed`` flag) accepts a violation; the returned summary then says
``mixed: true`` with the reasons, and the table states it.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import platform
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from morse.utils.io import git_commit

#: Distributions whose versions shape the numbers of a run.
VERSIONED = ("torch", "numpy", "gymnasium", "mujoco", "stable-baselines3")

UNKNOWN = "unknown"
HASH_LEN = 12


def package_root() -> Path:
    """The directory of the imported ``morse`` package (a checkout's ``src/morse`` or site-packages)."""
    import morse

    return Path(morse.__file__).resolve().parent


def _hash_tree(root: Path) -> str:
    h = hashlib.sha256()
    for rel in sorted(p.relative_to(root).as_posix() for p in root.rglob("*.py") if p.is_file()):
        data = (root / rel).read_bytes()
        h.update(rel.encode("utf-8") + b"\0" + str(len(data)).encode() + b"\0" + data)
    return h.hexdigest()[:HASH_LEN]


@functools.lru_cache(maxsize=1)
def _package_hash() -> str:
    return _hash_tree(package_root())


def code_hash(root: str | Path | None = None) -> str:
    """A short sha256 (12 hex) of the package source: every ``*.py`` under ``root``, by sorted relative
    path, each path with its contents.

    Args:
        root: A package directory (default: the imported ``morse`` package; that hash is computed once
            per process and cached, so a process reports the code it imported even if the files change
            while it runs).

    Returns:
        12 hex digits; equal for equal source trees wherever they are installed.
    """
    if root is None:
        return _package_hash()
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"code_hash: {root} is not a directory")
    return _hash_tree(root)


def package_versions() -> dict[str, str | None]:
    """Versions of Python and of the packages that shape numbers (:data:`VERSIONED`); None when absent."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def current() -> dict[str, str]:
    """``{"commit", "code_hash"}`` of the code this process runs (the fields every run row carries)."""
    return {"commit": git_commit(), "code_hash": code_hash()}


def is_dirty(commit: Any) -> bool:
    return isinstance(commit, str) and commit.endswith("-dirty")


def short_commit(commit: str) -> str:
    """The first 12 characters of a commit, keeping its ``-dirty`` mark."""
    return commit[:12] + ("-dirty" if is_dirty(commit) and len(commit) > 18 else "")


def _known(value: Any) -> str | None:
    return None if value in (None, "", UNKNOWN, "?") else str(value)


def _name(row: dict[str, Any], i: int) -> str:
    return str(row.get("key", f"row {i}"))


def _listed(names: Sequence[str], limit: int = 6) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_rows(
    rows: Iterable[dict[str, Any]], where: str, allow_mixed: bool = False, hint: str = ""
) -> dict[str, Any]:
    """Apply the provenance rule of this module to ``rows``.

    Args:
        rows: Run rows (``commit`` and ``code_hash`` read where present).
        where: What the rows are, for the error (e.g. the results file).
        allow_mixed: Accept a violation (``--allow-mixed``) instead of raising.
        hint: Appended to the error: how to proceed.

    Returns:
        ``{"commits", "code_hashes", "unknown_code_hash", "dirty", "mixed", "reasons"}``: the sorted known
        commits and code hashes, the number of rows without a code hash, the keys of ``-dirty`` rows,
        whether the rule was violated (only possible with ``allow_mixed``) and why.

    Raises:
        ValueError: The rule is violated and ``allow_mixed`` is false; names ``where``, the rows, the
            commits and the hashes.
    """
    rows = list(rows)
    by_hash: dict[str, list[str]] = {}
    by_commit: dict[str, list[str]] = {}
    dirty: list[str] = []
    dirty_commits: set[str] = set()
    unknown_hash = 0
    for i, r in enumerate(rows):
        name = _name(r, i)
        h, c = _known(r.get("code_hash")), _known(r.get("commit"))
        if h is None:
            unknown_hash += 1
        else:
            by_hash.setdefault(h, []).append(name)
        if c is not None:
            by_commit.setdefault(c, []).append(name)
            if is_dirty(c):
                dirty.append(name)
                dirty_commits.add(c)
    reasons = []
    if dirty:
        reasons.append(
            f"{len(dirty)} row(s) made from uncommitted code (commit {', '.join(sorted(dirty_commits))}): "
            + _listed(dirty)
        )
    if len(by_hash) > 1:
        reasons.append(
            "rows of several code hashes: "
            + "; ".join(f"{h} ({len(k)}: {_listed(k, 3)})" for h, k in sorted(by_hash.items()))
        )
    elif unknown_hash and len(by_commit) > 1:
        reasons.append(
            f"rows of several commits ({unknown_hash} without a code hash, so the commit identifies their "
            "code): "
            + "; ".join(
                f"{short_commit(c)} ({len(k)}: {_listed(k, 3)})" for c, k in sorted(by_commit.items())
            )
        )
    if reasons and not allow_mixed:
        msg = f"{where}: refusing rows of mixed or unrecorded provenance - " + "; ".join(reasons)
        raise ValueError(msg + (f". {hint}" if hint else ""))
    return {
        "commits": sorted(by_commit),
        "code_hashes": sorted(by_hash),
        "unknown_code_hash": unknown_hash,
        "dirty": dirty,
        "mixed": bool(reasons),
        "reasons": reasons,
    }


def describe(summary: dict[str, Any]) -> str:
    """One markdown line stating a :func:`check_rows` summary (for the top of a table)."""
    commits = ", ".join(f"`{short_commit(c)}`" for c in summary["commits"]) or "unknown"
    hashes = ", ".join(f"`{h}`" for h in summary["code_hashes"]) or "unknown"
    if summary["unknown_code_hash"] and summary["code_hashes"]:
        hashes += f" ({summary['unknown_code_hash']} rows without one)"
    line = f"Provenance: commit(s) {commits}; code hash(es) {hashes}."
    if summary["mixed"]:
        line = (
            "**Mixed provenance (--allow-mixed): not a headline table** - "
            + "; ".join(summary["reasons"])
            + ". "
            + line
        )
    return line
