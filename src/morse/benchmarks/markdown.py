"""Markdown sections of the experiment reports: a caption, then a table."""

from __future__ import annotations

from collections.abc import Sequence


def captioned_table(caption: str, header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """Lines of ``caption`` and a table (empty when there are no rows), starting with a blank line.

    Args:
        caption: One paragraph above the table.
        header: Column names.
        rows: Cells per row, already formatted; each as long as ``header``.

    Raises:
        ValueError: A row whose length differs from the header's (names the row).
    """
    if not rows:
        return []
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"row {i} has {len(row)} cells, the header {len(header)}: {list(row)}")
    return [
        "",
        caption,
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(row) + " |" for row in rows),
    ]
