"""The two steps every figure shares: a headless pyplot, and an atomic save.

matplotlib (extra ``plot``) is imported only when a figure is drawn, with the ``Agg`` backend, so importing
the plotting modules costs nothing and a missing matplotlib gives an error that names the extra to install.
A figure is rendered into memory and written with :func:`morse.utils.io.atomic_write_bytes`: a report that
is interrupted (or fails while drawing) never leaves a truncated PNG next to its results.
"""

from __future__ import annotations

import importlib
import io
from pathlib import Path
from typing import Any

from morse.utils.io import atomic_write_bytes
from morse.utils.optional import require


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the headless ``Agg`` backend (ImportError naming the extra if absent)."""
    mpl = require("matplotlib", "plot", "Plotting")
    mpl.use("Agg")
    return importlib.import_module("matplotlib.pyplot")


def save_figure(fig: Any, path: str | Path, dpi: int = 110, **savefig_kwargs: Any) -> Path:
    """Render ``fig`` to ``path`` atomically and close it (also when rendering fails).

    Args:
        fig: A matplotlib figure.
        path: File to write; its suffix picks the format (``.png``, ``.pdf``, ``.svg``; none: PNG).
        dpi: Resolution.
        **savefig_kwargs: Passed to ``Figure.savefig`` (e.g. ``bbox_inches="tight"``).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format=path.suffix.lstrip(".").lower() or "png", dpi=dpi, **savefig_kwargs)
    finally:
        pyplot().close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path
