"""Environments that ship with the library (the multi-objective CartPole; MuJoCo task wrappers)."""
