"""Bridges from MORSE to the RL libraries people already use (Gymnasium wrappers, ...)."""

from morse.integrations.gymnasium import ShapedReward

__all__ = ["ShapedReward"]
