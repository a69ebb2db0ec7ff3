"""Training configuration and the method presets of the bi-level trainer (Alg. 2, Sec. 4, Sec. 5.2.3)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

METHODS = (
    "constant",
    "gradient",
    "gradient-reset",
    "morse-paper",
    "morse",
    "morse-no-gradient",
    "morse-no-performance",
    "morse-no-novelty",
    "morse-no-policy-reset",
    "morse-no-wait",
    "morse-bo",
    "oracle",
)
ALGOS = ("reinforce", "ppo")
#: Estimators of the weight step's ``dJ/dW``: the implicit function (ours, Sec. 3.2) or the meta-gradient
#: through unrolled inner steps (:mod:`morse.outer.metagrad`).
HYPER_ESTIMATORS = ("implicit", "unroll")
#: How a weight update turns the hypergradient into a step of the weights (``TrainConfig.weight_step``).
WEIGHT_STEPS = ("rms", "adam", "log")
#: How ``delta_psi`` corrects the constant weights (``TrainConfig.state_correction``).
STATE_CORRECTIONS = ("additive", "relative")


@dataclass(frozen=True)
class MethodSpec:
    """What a method switches on.

    Attributes:
        gradient: Hypergradient steps on the weights every ``grad_every`` epochs.
        explorer: Explorer preset (``paper``, ``morse``, ``periodic``) or None for no exploration.
        sampler: Sampler used when exploring.
        reset_policy: On a jump, reset the actor and the critic's last layer.
        random_reset_every: Gradient w/ Reset: random new weights every this many gradient updates.
        oracle: Use the task's oracle weights, constant.
        gate: Override of the explorer preset's gate (``always``: jump at every check, whatever P).
        wait: ``morse`` only: postpone checks while the inner loop is still improving (App. A.1).
    """

    gradient: bool = False
    explorer: str | None = None
    sampler: str = "rnd"
    reset_policy: bool = True
    random_reset_every: int = 0
    oracle: bool = False
    gate: str | None = None
    wait: bool = True


def method_spec(method: str) -> MethodSpec:
    """The preset of ``method``; ablations are of our default ``morse``.

    Raises:
        ValueError: For an unknown method (the message lists the valid ones).
    """
    specs = {
        "constant": MethodSpec(),
        "oracle": MethodSpec(oracle=True),
        "gradient": MethodSpec(gradient=True),
        "gradient-reset": MethodSpec(gradient=True, random_reset_every=5),
        "morse-paper": MethodSpec(gradient=True, explorer="paper"),
        "morse": MethodSpec(gradient=True, explorer="morse"),
        "morse-no-gradient": MethodSpec(gradient=False, explorer="morse"),
        "morse-no-performance": MethodSpec(gradient=True, explorer="morse", gate="always"),
        "morse-no-novelty": MethodSpec(gradient=True, explorer="morse", sampler="random"),
        "morse-no-policy-reset": MethodSpec(gradient=True, explorer="morse", reset_policy=False),
        "morse-no-wait": MethodSpec(gradient=True, explorer="morse", wait=False),
        "morse-bo": MethodSpec(gradient=True, explorer="morse", sampler="bo"),
    }
    if method not in specs:
        raise ValueError(f"unknown method {method!r}; valid choices: {', '.join(METHODS)}")
    return specs[method]


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (saved as ``config.json``; ``--resume`` reads it back).

    Attributes:
        task: Task spec (registered name or ``file.py:function``).
        task_kwargs: Passed to the task factory (e.g. ``{"level": "hard"}``).
        method: One of :data:`METHODS`.
        algo: Inner learner, ``reinforce`` or ``ppo``.
        total_steps: Environment steps of training.
        seed: Seeds everything: initial weights, networks, actions, env resets, exploration.
        n_envs: Parallel environments.
        n_steps: Steps per env per epoch (rollout length T).
        grad_every: T_grad, epochs between hypergradient steps (tab:hyperparameter).
        explore_every: T_explore, epochs between exploration checks (tab:hyperparameter).
        curvature: The matrix ``C`` inverted in ``dJ/dphi = g_J^T C^{-1} d2G/(dtheta dphi)``
            (:data:`morse.outer.hypergrad.CURVATURES`): ``fisher`` (the policy's Fisher information, positive
            semi-definite everywhere, solved by CG), ``hessian`` (``-d2G/dtheta2`` by truncated CG),
            ``neumann`` (the paper's Neumann series of the Hessian, Sec. 3.2; skipped where it diverges) or
            ``identity`` (first order, ``C = I``).
        curvature_damping: Solve with ``C + damping * rho(C) I``. Required > 0 for ``fisher`` / ``hessian``;
            for ``neumann`` 0 is the paper's series.
        cg_iters: Conjugate-gradient iterations (``fisher`` / ``hessian``).
        neumann_steps: K of the Neumann series (App. A.2: 5).
        neumann_lr: alpha of the Neumann series, relative to ``1 / rho(A)``.
        hyper_estimator: How the weight step estimates ``dJ/dW`` (:data:`HYPER_ESTIMATORS`): ``implicit`` (the
            implicit function with the ``curvature`` above; Sec. 3.2) or ``unroll`` (the meta-gradient of
            ``J`` through ``unroll_steps`` differentiable gradient-ascent steps on ``G``,
            :func:`morse.outer.metagrad.unrolled_hypergradient`; the alternative of the paper's appendix,
            Hu et al. 2020). ``unroll`` ignores the curvature settings.
        unroll_steps: k, the inner steps ``unroll`` differentiates through (k = 1: Hu et al.'s one-step
            meta-gradient).
        unroll_lr: Step of each unrolled inner step as the RMS change per actor parameter (the step size is
            ``unroll_lr * sqrt(P) / ||dG/dtheta||`` at the current policy, held over the k steps): the
            per-coordinate size of one Adam step of the PPO learner (``PPOConfig.lr``, App. A.2: 3e-4).
        lr_coef: Step of the constant weights c per weight update (App. A.2: 0.0025), as the RMS change per
            component of a step taken at full signal.
        lr_net: Learning rate of delta_psi relative to ``lr_coef``'s normalisation (App. A.2: 0.0005).
        weight_step: How an update turns the hypergradient into a step (:data:`WEIGHT_STEPS`): ``rms``
            normalises the whole step of ``c`` to ``lr_coef`` RMS per component (the direction is the
            hypergradient's); ``adam`` is Adam with ``lr_coef`` / ``lr_net`` (the paper's optimiser,
            App. A.2), each coordinate normalised by its own moments, which restart at every jump;
            ``log`` moves the magnitudes ``log |c_k|`` by ``lr_log`` RMS along their own hypergradient
            (``c_k dJ/dc_k``): each weight changes by a fraction of itself and keeps its sign, so weights
            decades apart move in proportion (``delta_psi`` steps as with ``rms``). All scale the step by
            the signal gate.
        lr_log: ``weight_step="log"`` only: the RMS change of ``log |c_k|`` per weight update at full
            signal (0.01: about 1 % of each weight).
        min_weight_updates: Least weight updates per outer step while the signal lasts (App. A.2: 3).
        max_weight_updates: Most weight updates per outer step (App. A.2: 10); each recomputes the
            hypergradient at the updated weights.
        hyper_signal_z: Signal gate of the weight step: the hypergradient of the constant weights is a sum
            of per-env contributions; with ``z`` their mean over its standard error, a step is scaled by
            ``clip((z - 1) / (hyper_signal_z - 1), 0, 1)``: no step at noise level (``z ~ 1``) or without
            task signal, a full step from ``z >= hyper_signal_z``. 0 disables the gate.
        state_dependent: Learn ``w(s) = clip(c + delta_psi(s))`` rather than constant weights.
        state_correction: How ``delta_psi`` corrects ``c`` (:data:`STATE_CORRECTIONS`): ``additive``,
            ``c + delta_psi(s)`` (App. A.2), or ``relative``, ``c * exp(delta_psi(s))``: each weight times a
            state-dependent factor, so the correction keeps the weight's sign and is the same fraction of a
            small weight as of a large one (a weight at 0 stays 0); with ``rms`` and ``log``, its step
            is normalised by its own gradient, each parameter of ``delta_psi`` moving by ``lr_net`` RMS
            per update at full signal (as the paper's Adam moves them), rather than by ``||dJ/dc||``.
        alpha: Improvement threshold of the exploration trigger.
        inner_converge_tol: ``morse`` only: postpone a check while the shaped episode return still grows by
            more than this (relative) from one check window to the next (the policy has not converged).
        inner_patience: ``morse`` only: postpone at most this many windows after a jump.
        wait_needs_success: ``morse`` only: postpone only while some episode since the jump succeeded
            (``P > 0``); for tasks where good weights show success within one check window (MuJoCo).
        min_try_epochs: ``morse`` only, with ``wait_needs_success``: a try (the weights since the last jump,
            or the initial ones) at ``P = 0`` is not judged before it has lasted this many epochs (the time
            a known-good reward needs to show success, e.g. the calibrated Oracle's epochs to 80 %); 0: no
            minimum.
        freeze_at_success: Skip the hypergradient step while ``P`` (judged) is at least this; None never
            skips (the paper). At saturated success the hypergradient is estimated from the few failures;
            freezing keeps the weights where the policy succeeds. Skipped steps are counted in
            ``frozen_steps``.
        explore_space: Where the jump sampler draws its targets (:data:`morse.outer.samplers.SPACES`):
            ``linear``, the box itself (the paper), or ``log``, a uniform sign and a log-uniform magnitude
            over ``explore_decades`` orders below the box's bound, the novelty measured in those units
            (:class:`~morse.outer.samplers.LogScaledSampler`).
        explore_decades: Orders of magnitude of ``explore_space="log"``.
        jump_floor_below: ``morse`` only: a stalled check jumps with probability 1 while P is below this and
            with the paper's ``1 - P`` at or above it (1.0, the default: with probability 1 at every P < 1).
        perf_episodes: P is the success rate over this many most recent episodes (since the last jump).
        eval_episodes: Episodes of the final evaluation (>= 100 for reported numbers; 0 skips it, e.g. for
            benchmarks that score returns, and reports NaN).
        checkpoint_every: Epochs between checkpoints.
        init_weights: Initial weights by name (default: uniform in the bounds, per seed).
        learner: Learner settings overriding the defaults (``ReinforceConfig`` / ``PPOConfig`` fields).
        tensorboard: Also write TensorBoard events (needs the ``tensorboard`` extra).
        persistent_episodes: Carry episodes across rollouts (the default, as SB3, CleanRL and rsl-rl do):
            episodes longer than ``n_steps`` finish in a later rollout; a checkpoint saves the envs'
            mid-episode state so resume continues them exactly (an env that cannot be saved restarts its
            episodes, recorded as ``episodes_restarted`` in the metrics row). False resets every env at each
            epoch (seeded from ``(seed, epoch, env)``) and cuts the episodes still running; then the task's
            episode limit must be <= ``n_steps`` (refused otherwise).
        env_workers: 0 steps every env in this process; 1 steps the second half of the envs in a worker
            process on another core (identical results; faster when a core is free, e.g. a single run).
        env_backend: ``"local"`` (ours: every env in this process, MuJoCo v5 locomotion stepped as one
            batch), ``"gym-sync"`` or ``"gym-async"`` (Gymnasium's ``SyncVectorEnv`` / ``AsyncVectorEnv``,
            one process per env). Identical results; only wall time differs.
        device: Torch device of the rollout buffers, the networks, the running normalisation and the
            hypergradient (``"cpu"``, ``"cuda"``, ``"cuda:1"``); a task with ``make_vec_env`` steps its envs
            there too, a Gymnasium task hands its observations over once per step. On ``"cpu"`` a run
            gives the numbers it gave before devices existed; another device gives equal numbers up to
            rounding.
    """

    task: str = "cartpole-mo"
    task_kwargs: dict[str, Any] = field(default_factory=dict)
    method: str = "morse"
    algo: str = "reinforce"
    total_steps: int = 200_000
    seed: int = 0
    n_envs: int = 10
    n_steps: int = 100
    grad_every: int = 1
    explore_every: int = 25
    curvature: str = "fisher"
    curvature_damping: float = 0.1
    cg_iters: int = 10
    neumann_steps: int = 5
    neumann_lr: float = 1.0
    hyper_estimator: str = "implicit"
    unroll_steps: int = 5
    unroll_lr: float = 3e-4
    lr_coef: float = 0.0025
    lr_net: float = 0.0005
    weight_step: str = "rms"
    lr_log: float = 0.01
    min_weight_updates: int = 3
    max_weight_updates: int = 10
    hyper_signal_z: float = 3.0
    state_dependent: bool = True
    state_correction: str = "additive"
    alpha: float = 0.05
    inner_converge_tol: float = 0.05
    inner_patience: int = 4
    wait_needs_success: bool = False
    min_try_epochs: int = 0
    freeze_at_success: float | None = None
    explore_space: str = "linear"
    explore_decades: float = 3.0
    jump_floor_below: float = 1.0
    perf_episodes: int = 50
    eval_episodes: int = 100
    checkpoint_every: int = 10
    init_weights: dict[str, float] | None = None
    learner: dict[str, Any] = field(default_factory=dict)
    tensorboard: bool = False
    persistent_episodes: bool = True
    env_workers: int = 0
    env_backend: str = "local"
    device: str = "cpu"

    def __post_init__(self) -> None:
        # Here, not at the top: ``morse train --help`` builds its parser from this module without torch.
        import torch

        from morse.inner.stepper import check_stepping
        from morse.outer.hypergrad import CURVATURES

        method_spec(self.method)
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; valid choices: {', '.join(ALGOS)}")
        for name in (
            "total_steps",
            "n_envs",
            "n_steps",
            "grad_every",
            "explore_every",
            "checkpoint_every",
            "perf_episodes",
            "max_weight_updates",
            "cg_iters",
            "unroll_steps",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if int(self.min_try_epochs) < 0:
            raise ValueError(f"min_try_epochs must be >= 0 (0: no minimum), got {self.min_try_epochs}")
        if int(self.eval_episodes) < 0:
            raise ValueError(
                f"eval_episodes must be >= 0 (0 skips the final evaluation), got {self.eval_episodes}"
            )
        if self.curvature not in CURVATURES:
            raise ValueError(f"unknown curvature {self.curvature!r}; valid: {', '.join(CURVATURES)}")
        if self.curvature_damping < 0 or (
            self.curvature in ("fisher", "hessian") and not self.curvature_damping
        ):
            raise ValueError(
                f"curvature_damping must be > 0 for curvature={self.curvature!r} (>= 0 otherwise), "
                f"got {self.curvature_damping}"
            )
        if self.hyper_estimator not in HYPER_ESTIMATORS:
            raise ValueError(
                f"unknown hyper_estimator {self.hyper_estimator!r}; valid: {', '.join(HYPER_ESTIMATORS)}"
            )
        from morse.outer.samplers import SPACES

        if self.explore_space not in SPACES:
            raise ValueError(f"unknown explore_space {self.explore_space!r}; valid: {', '.join(SPACES)}")
        if not float(self.explore_decades) > 0:
            raise ValueError(f"explore_decades must be > 0, got {self.explore_decades}")
        if self.weight_step not in WEIGHT_STEPS:
            raise ValueError(f"unknown weight_step {self.weight_step!r}; valid: {', '.join(WEIGHT_STEPS)}")
        if self.state_correction not in STATE_CORRECTIONS:
            raise ValueError(
                f"unknown state_correction {self.state_correction!r}; valid: {', '.join(STATE_CORRECTIONS)}"
            )
        if not float(self.lr_log) > 0:
            raise ValueError(f"lr_log must be > 0, got {self.lr_log}")
        if not float(self.unroll_lr) > 0:
            raise ValueError(f"unroll_lr must be > 0, got {self.unroll_lr}")
        if self.hyper_signal_z != 0 and self.hyper_signal_z <= 1:
            raise ValueError(f"hyper_signal_z must be 0 (no gate) or > 1, got {self.hyper_signal_z}")
        check_stepping(self.env_workers, self.env_backend)
        try:
            kind = torch.device(self.device).type
        except (RuntimeError, TypeError) as exc:
            raise ValueError(
                f"device must be a torch device such as 'cpu' or 'cuda', got {self.device!r}"
            ) from exc
        if kind not in ("cpu", "cuda"):
            raise ValueError(f"device must be 'cpu' or 'cuda[:index]', got {self.device!r}")
        if self.freeze_at_success is not None and not 0.0 < float(self.freeze_at_success) <= 1.0:
            raise ValueError(f"freeze_at_success must be in (0, 1] or None, got {self.freeze_at_success}")
        if not 0.0 <= float(self.jump_floor_below) <= 1.0:
            raise ValueError(f"jump_floor_below must be in [0, 1], got {self.jump_floor_below}")
        if self.min_weight_updates > self.max_weight_updates:
            raise ValueError("min_weight_updates must be <= max_weight_updates")

    @property
    def steps_per_epoch(self) -> int:
        return self.n_envs * self.n_steps

    @property
    def n_epochs(self) -> int:
        return max(1, -(-self.total_steps // self.steps_per_epoch))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def field_names(cls) -> set[str]:
        return {f.name for f in fields(cls)}

    #: Fields that change how a run is executed or logged, never its numbers.
    EXECUTION_ONLY = ("env_workers", "env_backend", "tensorboard", "checkpoint_every")

    @classmethod
    def identity(cls, d: dict[str, Any]) -> dict[str, Any]:
        """What makes two configs the same run: ``d`` (a saved ``config.json``; ``commit`` and missing
        fields allowed) with defaults filled in, JSON-normalised, execution-only fields dropped."""
        full = json.loads(json.dumps(cls.from_dict({k: v for k, v in d.items() if k != "commit"}).to_dict()))
        return {k: v for k, v in full.items() if k not in cls.EXECUTION_ONLY}

    def differences(self, saved: dict[str, Any]) -> list[str]:
        """Fields (by :meth:`identity`) in which the saved config ``saved`` differs from this one."""
        a, b = TrainConfig.identity(saved), TrainConfig.identity(self.to_dict())
        return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))

    @classmethod
    def parse_overrides(cls, items: list[str]) -> dict[str, Any]:
        """``["key=value", ...]`` (values JSON where they parse, else strings) -> ``{key: value}``.

        Raises:
            ValueError: An item without ``=``, or a key that is not a TrainConfig field (names it).
        """
        out: dict[str, Any] = {}
        for item in items:
            if "=" not in item:
                raise ValueError(f"--set expects key=value, got {item!r}")
            key, raw = item.split("=", 1)
            try:
                out[key] = json.loads(raw)
            except json.JSONDecodeError:
                out[key] = raw
        unknown = sorted(set(out) - cls.field_names())
        if unknown:
            raise ValueError(f"--set: unknown config keys {unknown}; valid: {sorted(cls.field_names())}")
        return out

    @classmethod
    def task_defaults(cls, defaults: dict[str, Any]) -> dict[str, Any]:
        """The TrainConfig fields among a task's ``defaults`` (the rest serve the runner or learner)."""
        names = cls.field_names()
        return {k: v for k, v in defaults.items() if k in names}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = cls.field_names()
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid keys: {sorted(known)}")
        return cls(**d)
