"""Shared fixtures."""

from __future__ import annotations

import pytest
import torch
from tests.bandit import bandit_task

from morse.tasks.task import Task


@pytest.fixture
def bandit() -> Task:
    return bandit_task()


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread, and torch's global generator at seed 0: an unseeded draw in a test (a network's
    init, ``torch.randn``) is the same whichever tests ran before it."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
