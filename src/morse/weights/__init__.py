"""Reward weights w(s) = clip(c + delta_psi(s))."""

from morse.weights.weights import RewardWeights

__all__ = ["RewardWeights"]
