"""``MorseConfig``: the ``algorithm.morse`` section of an rsl-rl runner config.

The outer-loop fields have the names, meanings and defaults of :class:`morse.trainer.config.TrainConfig`
(the defaults are read from it, so the two cannot drift apart); :meth:`MorseConfig.train_config` builds the
``TrainConfig`` that validates them and that :func:`morse.trainer.hyperstep.hyper_step` reads.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from morse.trainer.config import TrainConfig

_D = TrainConfig()
CRITICS = ("k-head", "scalar")


@dataclass(frozen=True)
class MorseConfig:
    """MORSE's settings inside an rsl-rl ``OnPolicyRunner`` config (``cfg["algorithm"]["morse"]``).

    Attributes:
        method: One of :data:`morse.trainer.config.METHODS` (``constant`` and ``oracle`` keep the weights
            fixed: rsl-rl's PPO on the shaped reward).
        critic: ``"k-head"``: one value head per reward component, each regressing its return normalised by
            running statistics (paper Sec. 5.2; rsl-rl #223, Isaac Lab #220); ``"scalar"``: rsl-rl's own
            critic on the shaped reward. The hypergradient's task advantage comes from the task head with
            ``k-head`` and from the task return within the rollout (no bootstrap, batch mean removed) with
            ``scalar``, so ``k-head`` is the one to use for MORSE.
        normalize_returns: ``k-head`` only: per-head running return normalisation (as morse's PPO).
        bounds: ``(lo, hi)`` box of every weight (the paper's Isaac tasks: ``[0, 1]``, Sec. 5.2.1).
        init_weights: Initial weights by component name (missing names -> 0); default: uniform in the box
            per seed, or, for ``oracle``, the env's configured weights
            (:meth:`~morse.integrations.rsl_rl.MorseVecEnv.configured_weights`).
        seed: Seeds the initial weights, the explorer and the policy resets of jumps.
        total_iterations: Iterations of the run, for the explorer's budget reserve (default: the runner
            config's ``max_iterations``; None: unlimited).
        grad_every: Iterations between hypergradient steps (``TrainConfig.grad_every``).
        explore_every: Iterations between exploration checks (``TrainConfig.explore_every``).
        curvature: As ``TrainConfig.curvature``.
        curvature_damping: As ``TrainConfig.curvature_damping``.
        cg_iters: As ``TrainConfig.cg_iters``.
        neumann_steps: As ``TrainConfig.neumann_steps``.
        neumann_lr: As ``TrainConfig.neumann_lr``.
        lr_coef: As ``TrainConfig.lr_coef``.
        lr_net: As ``TrainConfig.lr_net``.
        weight_step: As ``TrainConfig.weight_step``.
        lr_log: As ``TrainConfig.lr_log``.
        min_weight_updates: As ``TrainConfig.min_weight_updates``.
        max_weight_updates: As ``TrainConfig.max_weight_updates``.
        hyper_signal_z: As ``TrainConfig.hyper_signal_z``.
        state_dependent: As ``TrainConfig.state_dependent``; ``delta_psi`` reads the actor's (normalised)
            observation.
        state_correction: As ``TrainConfig.state_correction``.
        alpha: As ``TrainConfig.alpha``.
        inner_converge_tol: As ``TrainConfig.inner_converge_tol``.
        inner_patience: As ``TrainConfig.inner_patience``.
        wait_needs_success: As ``TrainConfig.wait_needs_success``.
        freeze_at_success: As ``TrainConfig.freeze_at_success``.
        explore_space: As ``TrainConfig.explore_space``.
        explore_decades: As ``TrainConfig.explore_decades``.
        jump_floor_below: As ``TrainConfig.jump_floor_below``.
        perf_episodes: As ``TrainConfig.perf_episodes`` (episodes counted in the order they end).
    """

    method: str = "morse"
    critic: str = "k-head"
    normalize_returns: bool = True
    bounds: tuple[float, float] = (0.0, 1.0)
    init_weights: dict[str, float] | None = None
    seed: int = 0
    total_iterations: int | None = None
    grad_every: int = _D.grad_every
    explore_every: int = _D.explore_every
    curvature: str = _D.curvature
    curvature_damping: float = _D.curvature_damping
    cg_iters: int = _D.cg_iters
    neumann_steps: int = _D.neumann_steps
    neumann_lr: float = _D.neumann_lr
    lr_coef: float = _D.lr_coef
    lr_net: float = _D.lr_net
    weight_step: str = _D.weight_step
    lr_log: float = _D.lr_log
    min_weight_updates: int = _D.min_weight_updates
    max_weight_updates: int = _D.max_weight_updates
    hyper_signal_z: float = _D.hyper_signal_z
    state_dependent: bool = _D.state_dependent
    state_correction: str = _D.state_correction
    alpha: float = _D.alpha
    inner_converge_tol: float = _D.inner_converge_tol
    inner_patience: int = _D.inner_patience
    wait_needs_success: bool = _D.wait_needs_success
    freeze_at_success: float | None = _D.freeze_at_success
    explore_space: str = _D.explore_space
    explore_decades: float = _D.explore_decades
    jump_floor_below: float = _D.jump_floor_below
    perf_episodes: int = _D.perf_episodes

    #: Fields that are not TrainConfig's.
    OWN = ("critic", "normalize_returns", "bounds", "init_weights", "total_iterations")

    def __post_init__(self) -> None:
        if self.critic not in CRITICS:
            raise ValueError(f"morse.critic must be one of {CRITICS}, got {self.critic!r}")
        lo, hi = (float(b) for b in self.bounds)
        if not lo < hi:
            raise ValueError(f"morse.bounds must satisfy lo < hi, got {self.bounds}")
        object.__setattr__(self, "bounds", (lo, hi))
        if self.total_iterations is not None and int(self.total_iterations) < 1:
            raise ValueError(f"morse.total_iterations must be >= 1 or None, got {self.total_iterations}")
        self.train_config()  # TrainConfig validates the shared fields (and names the culprit)

    def train_config(self) -> TrainConfig:
        """The shared fields as a :class:`TrainConfig` (what ``hyper_step`` reads)."""
        return TrainConfig(**{f.name: getattr(self, f.name) for f in fields(self) if f.name not in self.OWN})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | MorseConfig | None) -> MorseConfig:
        """From the runner config's ``algorithm.morse`` dict (None: all defaults).

        Raises:
            ValueError: An unknown key (the message lists the valid ones) or an invalid value.
        """
        if isinstance(d, MorseConfig):
            return d
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"algorithm.morse: unknown keys {unknown}; valid keys: {sorted(known)}")
        if "bounds" in d:
            d["bounds"] = tuple(d["bounds"])
        return cls(**d)
