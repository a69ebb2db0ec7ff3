"""morse-rl: automatic reward shaping from multi-objective human heuristics (MORSE).

Front doors: :func:`optimize` (the outer loop alone, on a known performance function) and :func:`train`
(the bi-level loop on a :class:`Task`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from morse.integrations.gymnasium import ShapedReward
    from morse.outer.optimize import OptimizeResult, optimize
    from morse.tasks import ENV_REWARD, Episode, Task, TaskError, make_task, register
    from morse.trainer.api import TrainResult, train
    from morse.weights.exported import load_weights

__version__ = "0.1.0"

# Public name -> the module that defines it. The names load on first use (PEP 562, ``__getattr__`` below),
# so that ``import morse.cli`` and ``morse --help`` do not pay for torch and gymnasium.
_LAZY: dict[str, str] = {
    "ShapedReward": "morse.integrations.gymnasium",
    "OptimizeResult": "morse.outer.optimize",
    "optimize": "morse.outer.optimize",
    "ENV_REWARD": "morse.tasks",
    "Episode": "morse.tasks",
    "Task": "morse.tasks",
    "TaskError": "morse.tasks",
    "make_task": "morse.tasks",
    "register": "morse.tasks",
    "TrainResult": "morse.trainer.api",
    "train": "morse.trainer.api",
    "load_weights": "morse.weights.exported",
}

__all__ = [
    "ENV_REWARD",
    "Episode",
    "OptimizeResult",
    "ShapedReward",
    "Task",
    "TaskError",
    "TrainResult",
    "__version__",
    "load_weights",
    "make_task",
    "optimize",
    "register",
    "train",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'morse' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
