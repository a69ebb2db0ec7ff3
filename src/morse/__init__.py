"""morse-rl: automatic reward shaping from multi-objective human heuristics (MORSE)."""

from morse.outer.optimize import OptimizeResult, optimize

__version__ = "0.1.0"
__all__ = ["OptimizeResult", "__version__", "optimize"]
