"""morse-rl: automatic reward shaping from multi-objective human heuristics (MORSE).

Front doors: :func:`optimize` (the outer loop alone, on a known performance function) and :func:`train`
(the bi-level loop on a :class:`Task`).
"""

from morse.integrations.gymnasium import ShapedReward
from morse.outer.optimize import OptimizeResult, optimize
from morse.tasks import Episode, Task, TaskError, make_task, register
from morse.trainer.api import TrainResult, train
from morse.weights.exported import load_weights

__version__ = "0.1.0"
__all__ = [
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
