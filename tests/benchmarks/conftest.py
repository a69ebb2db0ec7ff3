"""Fixtures of the experiment-command tests."""

from __future__ import annotations

import pytest

from morse.utils import provenance

CLEAN = "0" * 40


@pytest.fixture
def clean_commit(monkeypatch: pytest.MonkeyPatch) -> str:
    """The commands see a clean checkout at :data:`CLEAN`, whatever the state of this working tree (the
    experiment commands refuse to run uncommitted code); forked workers inherit it."""
    monkeypatch.setattr(provenance, "git_commit", lambda *a, **k: CLEAN)
    return CLEAN
