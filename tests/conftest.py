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
    torch.set_num_threads(1)
    yield
