"""Report sections: caption and table."""

from __future__ import annotations

import pytest

from morse.benchmarks.markdown import captioned_table


def test_caption_header_separator_and_rows():
    assert captioned_table("Cap.", ["a", "b"], [["1", "2"], ["3", "4"]]) == [
        "",
        "Cap.",
        "",
        "| a | b |",
        "|---|---|",
        "| 1 | 2 |",
        "| 3 | 4 |",
    ]
    assert captioned_table("Cap.", ["a"], []) == []


def test_a_short_row_is_refused_naming_it():
    with pytest.raises(ValueError, match=r"row 1 has 1 cells, the header 2"):
        captioned_table("Cap.", ["a", "b"], [["1", "2"], ["3"]])
