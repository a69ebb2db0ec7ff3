"""The bi-level MORSE trainer (paper Alg. 2): rollout, inner update, hypergradient steps, exploration.

Per epoch: collect a rollout under the current policy; update the policy on the shaped reward; then the
outer loop (:class:`morse.trainer.outer_loop.OuterLoop`): every ``grad_every`` epochs move the reward
weights up the implicit hypergradient of task success, every ``explore_every`` epochs ask the explorer
whether to jump. A jump sets new constant weights, zeroes delta_psi and resets the actor and the critic's
last layer. For our ``morse`` method a "point" is the weights plus the policy trained under them: the best
one seen is kept in memory (and in the checkpoint), and returning to it restores both.
"""

from __future__ import annotations

import copy
import time
import warnings
from typing import Any

import numpy as np
import torch

from morse.inner.env_factory import resolve_device
from morse.inner.runner import TaskRunner
from morse.outer.explorer import Explorer
from morse.tasks.registry import make_task
from morse.tasks.task import Task
from morse.trainer.config import MethodSpec, TrainConfig, method_spec
from morse.trainer.learners import make_learner
from morse.trainer.outer_loop import EpochLog, OuterLoop, OuterStep
from morse.weights.weights import RewardWeights

__all__ = ["EpochLog", "Trainer"]


class _Stopwatch:
    """Context manager that adds the wall time spent inside it to ``total`` (seconds); a disabled one
    stays at 0 (a method without an outer loop has no outer-loop time)."""

    def __init__(self, enabled: bool = True) -> None:
        self.total, self.enabled = 0.0, enabled

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.total += time.perf_counter() - self._t0


class Trainer:
    """One training run; :func:`morse.train` is the convenient front door.

    The trainer owns the envs and the policy (it is the outer loop's :class:`~morse.trainer.outer_loop.Host`);
    the reward weights, ``P``, the explorer and the best point belong to :attr:`outer`.

    Args:
        config: The run's configuration.
        task: The task (default: resolved from ``config.task``).
    """

    def __init__(self, config: TrainConfig, task: Task | None = None) -> None:
        self.cfg = config
        self.spec: MethodSpec = method_spec(config.method)
        self.task = task if task is not None else make_task(config.task, **config.task_kwargs)
        self.device = resolve_device(config.device)
        torch.manual_seed(config.seed)  # seeds every CUDA device too
        self.rng = np.random.default_rng(config.seed)
        self.runner = TaskRunner(
            self.task,
            config.n_envs,
            config.seed,
            config.persistent_episodes,
            config.env_workers,
            config.env_backend,
            n_steps=config.n_steps,
            device=self.device,
        )
        self.names = self.task.weight_names
        init_weights = self._initial_weights()
        weights = RewardWeights(
            init_weights,
            self.task.bounds,
            self.runner.obs_dim,
            config.state_dependent and not self.spec.oracle and self.spec.gradient,
            relative=config.state_correction == "relative",
        ).to(self.device)
        self.learner = make_learner(
            config.algo,
            self.runner.obs_dim,
            self.runner.action_space,
            len(self.names),
            self.task,
            config.learner,
            seed=config.seed,
            device=self.device,
        )
        self.outer = OuterLoop(config, self.spec, weights, init_weights, self.rng)
        self._restarted = False  # a resume restarted the episodes in progress (recorded in the next row)
        self.epoch = 0

    # ----------------------------------------------------------------------------------------- set-up
    def _initial_weights(self) -> np.ndarray:
        lo, hi = self.task.bounds
        if self.spec.oracle:
            if self.task.oracle is None:
                raise ValueError(f"task {self.task.name!r} has no oracle weights; method 'oracle' needs them")
            return self.task.weight_vector(self.task.oracle, "oracle weights")
        if self.cfg.init_weights is not None:
            return self.task.weight_vector(self.cfg.init_weights, "init_weights")
        return self.rng.uniform(lo, hi, size=len(self.names))

    @property
    def weights(self) -> RewardWeights:
        """The reward weights (the outer loop's)."""
        return self.outer.weights

    @property
    def weight_opt(self) -> torch.optim.Optimizer:
        return self.outer.weight_opt

    @property
    def log(self) -> EpochLog:
        return self.outer.log

    @property
    def init_weights(self) -> np.ndarray:
        return self.outer.init_weights

    @property
    def best_state(self) -> dict[str, Any] | None:
        return self.outer.best_state

    @property
    def explorer(self) -> Explorer | None:
        return self.outer.explorer

    def weights_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, self.weights.constant(), strict=True)}

    def perf(self) -> float | None:
        """P: success rate over the most recent ``perf_episodes`` episodes started since the last jump, in
        the order they started (:class:`morse.inner.episodes.StartOrder`: no short-episode bias); None
        before any was released."""
        return self.outer.perf()

    # ----------------------------------------------------------------------------------------- the host
    @property
    def global_step(self) -> int:
        """The runner's steps (per env): P's episodes are those that start after a jump's step."""
        return self.runner.steps

    def snapshot(self) -> dict[str, Any]:
        return {"learner": copy.deepcopy(self.learner.state_dict())}

    def restore(self, snap: dict[str, Any]) -> None:
        self.learner.load_state_dict(copy.deepcopy(snap["learner"]))

    def reset_policy(self, index: int) -> None:
        """A jump's reset (:meth:`morse.inner.base.Learner.reset_policy`, from the seeded global stream)."""
        self.learner.reset_policy()

    # ----------------------------------------------------------------------------------------- one epoch
    def run_epoch(self) -> dict[str, Any]:
        """Run one epoch and return its metrics row."""
        cfg, e = self.cfg, self.epoch
        t0 = time.perf_counter()
        batch, records = self.runner.collect(self.learner.act, cfg.n_steps, e, self.learner.transform_obs)
        self.log.env_steps += cfg.steps_per_epoch
        self.learner.prepare(batch)
        released = self.runner.take_released()
        self.outer.record_episodes((r.success for _, r in released), (start for start, _ in released))
        # The outer loop's share of this epoch: hypergradient, explorer, jumps.
        outer = _Stopwatch(enabled=self.spec.gradient or self.explorer is not None)
        with outer:
            self.outer.before_update(self)
        # Alg. 2's order: the policy update on the shaped reward, then the weight step.
        train_stats = self.learner.update(batch, self.weights(batch.weight_obs))
        window = [[float(r.success), *(r.term_sums[n] for n in self.task.term_names)] for r in records]
        with outer:
            step = self.outer.after_update(self, self.learner, batch, cfg.n_epochs - e - 1, window)
        self.epoch += 1
        return self._row(e, records, step, train_stats, time.perf_counter() - t0, outer.total)

    def _row(
        self,
        epoch: int,
        records: list[Any],
        step: OuterStep,
        train_stats: dict[str, Any],
        epoch_s: float,
        outer_s: float,
    ) -> dict[str, Any]:
        """The epoch's metrics row."""
        succ = [r.success for r in records]
        return {
            "epoch": epoch,
            "env_steps": self.log.env_steps,
            "episodes": len(records),
            "success_rate": float(np.mean(succ)) if succ else None,
            "perf": self.outer.last_perf,
            "terms": {
                n: float(np.mean([r.term_sums[n] for r in records])) if records else None
                for n in self.task.term_names
            },
            "weights": self.weights_dict(),
            "hypergrad_norm": step.hypergrad_norm,
            "grad_steps": self.log.grad_steps,
            "neumann_skips": self.log.neumann_skips,
            "weight_updates": self.log.weight_updates,
            "hyper_gate": step.gate,
            "frozen_steps": self.log.frozen_steps,
            "event": step.event,
            "jumps": self.log.jumps,
            "returns": self.log.returns,
            **train_stats,
            "epoch_s": epoch_s,
            "outer_s": outer_s,
            **self._restart_note(),
        }

    def _restart_note(self) -> dict[str, Any]:
        """``{"episodes_restarted": True}`` in the first row after a resume that restarted episodes."""
        note, self._restarted = ({"episodes_restarted": True} if self._restarted else {}), False
        return note

    def finish(self) -> bool:
        """For ``morse``: go back to the best point if it beats the current one; returns whether it did."""
        return self.outer.finish(self)

    def evaluate(self, n_episodes: int | None = None) -> float:
        """Success rate of the deterministic policy (mean action; argmax for Discrete) over exactly
        ``n_episodes`` fresh episodes, one per env slot per round (:meth:`TaskRunner.evaluation_episodes`),
        in envs of the evaluation's own and with the observation normalisation frozen: training's episodes
        in progress, RNG streams and statistics are left as they were."""
        n = n_episodes or self.cfg.eval_episodes
        return self.runner.evaluate(self.learner.actor.mode, n, self.cfg.seed, self.learner.transform_obs)

    # ----------------------------------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "learner": self.learner.state_dict(),
            **self.outer.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None,
            "runner": self.runner.state_dict(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.epoch = s["epoch"]
        self.learner.load_state_dict(s["learner"])
        self.outer.load_state_dict(s)
        torch.set_rng_state(s["torch_rng"])
        if s.get("cuda_rng") is not None and self.device.type == "cuda":
            torch.cuda.set_rng_state(s["cuda_rng"], self.device)
        if not self.runner.load_state_dict(s["runner"]):
            self._restarted = True
            warnings.warn(
                f"task {self.task.name!r}: the envs' mid-episode state could not be saved; the episodes in "
                f"progress at epoch {self.epoch} restart from fresh resets (recorded as episodes_restarted "
                f"in that epoch's metrics row)",
                RuntimeWarning,
                stacklevel=2,
            )
