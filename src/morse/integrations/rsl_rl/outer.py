"""MORSE's outer loop between rsl-rl iterations: :class:`morse.trainer.outer_loop.OuterLoop`, built from
the runner config's ``algorithm.morse`` section.

The loop is the one our trainer runs (the same weight step, trigger, jumps and best point); ``MorsePPO`` is
its :class:`~morse.trainer.outer_loop.Host`. This module only adds what differs inside rsl-rl: the initial
weights (by component name, or the env's configured weights for ``oracle``) and weights built without
touching rsl-rl's RNG stream.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from morse.integrations.rsl_rl.config import MorseConfig
from morse.trainer.config import method_spec
from morse.trainer.outer_loop import OuterLoop, OuterStep
from morse.weights.weights import RewardWeights


def initial_weights(
    cfg: MorseConfig, names: Sequence[str], rng: np.random.Generator, configured: dict[str, float] | None
) -> np.ndarray:
    """The initial constant weights ``[K]``: ``init_weights`` by name, the env's configured weights for
    ``oracle``, else uniform in the box.

    Raises:
        ValueError: Unknown names, values outside the box, or ``oracle`` without weights to use.
    """
    lo, hi = cfg.bounds
    given = cfg.init_weights
    if given is None and method_spec(cfg.method).oracle:
        if configured is None:
            raise ValueError(
                "MorsePPO: method 'oracle' needs algorithm.morse.init_weights, or an env with configured "
                "weights (MorseVecEnv over a RewardManager)"
            )
        given = configured
    if given is None:
        return rng.uniform(lo, hi, size=len(names))
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise ValueError(
            f"algorithm.morse.init_weights: unknown components {unknown}; the env has {list(names)}"
        )
    c = np.array([float(given.get(n, 0.0)) for n in names])
    bad = {n: float(v) for n, v in zip(names, c, strict=True) if not (np.isfinite(v) and lo <= v <= hi)}
    if bad:
        raise ValueError(f"algorithm.morse.init_weights: {bad} outside the bounds [{lo}, {hi}]")
    return c


def make_outer_loop(
    cfg: MorseConfig,
    names: Sequence[str],
    obs_dim: int,
    device: str | torch.device,
    configured: dict[str, float] | None = None,
) -> OuterLoop:
    """The outer loop of a ``MorsePPO`` run.

    Args:
        cfg: MORSE's settings.
        names: The reward components' names, ``("task", *terms)``.
        obs_dim: Size of ``w(s)``'s input (for state-dependent weights).
        device: Where the weights live.
        configured: The env's configured weights (for ``oracle``), or None.
    """
    spec = method_spec(cfg.method)
    rng = np.random.default_rng(cfg.seed)
    init = initial_weights(cfg, tuple(names), rng, configured)
    # delta_psi's layers draw from the global RNG: fork it, so rsl-rl's stream (actions, minibatches) is the
    # one plain PPO would see.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        weights = RewardWeights(
            init,
            cfg.bounds,
            obs_dim,
            cfg.state_dependent and spec.gradient and not spec.oracle,
            relative=cfg.state_correction == "relative",
        ).to(device)
    return OuterLoop(cfg.train_config(), spec, weights, init, rng)


def outer_stats(loop: OuterLoop, step: OuterStep, names: Sequence[str]) -> dict[str, Any]:
    """One iteration's outer-loop statistics (``MorsePPO.last_stats``)."""
    return {
        "perf": loop.last_perf,
        "hypergrad_norm": step.hypergrad_norm,
        "event": step.event,
        "weights": dict(zip(names, loop.weights.constant().tolist(), strict=True)),
        **dataclasses.asdict(loop.log),
    }
