"""The outer loop: exploration (RND novelty, samplers, trigger, explorer) and the hypergradient."""

from morse.outer.explorer import Decision, Explorer, ExplorerConfig
from morse.outer.optimize import METHODS, OptimizeResult, optimize
from morse.outer.rnd import RNDNovelty, softmax_choice
from morse.outer.samplers import SAMPLERS, Sampler, make_sampler
from morse.outer.trigger import ExplorationTrigger

__all__ = [
    "METHODS",
    "SAMPLERS",
    "Decision",
    "ExplorationTrigger",
    "Explorer",
    "ExplorerConfig",
    "OptimizeResult",
    "RNDNovelty",
    "Sampler",
    "make_sampler",
    "optimize",
    "softmax_choice",
]
