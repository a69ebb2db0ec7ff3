"""The bi-level MORSE trainer (paper Alg. 2): rollout, inner update, hypergradient steps, exploration.

Per epoch: collect a rollout under the current policy; every ``grad_every`` epochs move the reward weights
up the implicit hypergradient of task success (3..10 updates, early stop); update the policy on the shaped
reward; every ``explore_every`` epochs ask the explorer whether to jump. A jump sets new constant weights,
zeroes delta_psi and resets the actor and the critic's last layer. For our ``morse`` method a "point" is the
weights plus the policy trained under them: the best one seen is kept in memory (and in the checkpoint), and
returning to it restores both.
"""

from __future__ import annotations

import copy
import dataclasses
import time
import warnings
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from morse.inner.env_factory import resolve_device
from morse.inner.runner import TaskRunner
from morse.outer.explorer import Explorer, ExplorerConfig
from morse.outer.samplers import make_sampler
from morse.tasks.registry import make_task
from morse.tasks.task import Task
from morse.trainer.config import MethodSpec, TrainConfig, method_spec
from morse.trainer.hyperstep import hyper_step
from morse.trainer.learners import make_learner
from morse.weights.weights import RewardWeights


@dataclass
class EpochLog:
    """Counters that persist across epochs (and checkpoints)."""

    env_steps: int = 0
    neumann_skips: int = 0
    weight_updates: int = 0
    grad_steps: int = 0
    frozen_steps: int = 0
    jumps: int = 0
    returns: int = 0


class _Stopwatch:
    """Context manager that adds the wall time spent inside it to ``total`` (seconds)."""

    def __init__(self) -> None:
        self.total = 0.0

    def __enter__(self) -> None:
        self._t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.total += time.perf_counter() - self._t0


class Trainer:
    """One training run; :func:`morse.train` is the convenient front door.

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
        lo, hi = self.task.bounds
        self.init_weights = self._initial_weights()
        self.weights = RewardWeights(
            self.init_weights,
            self.task.bounds,
            self.runner.obs_dim,
            config.state_dependent and not self.spec.oracle and self.spec.gradient,
        ).to(self.device)
        self.weight_opt = self._weight_optimizer()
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
        self._gate: float | None = None  # the signal gate of the last outer step's first update (logged)
        self.explorer: Explorer | None = None
        if self.spec.explorer is not None:
            kw = {"normalize": True} if (self.spec.explorer == "morse" and self.spec.sampler == "rnd") else {}
            sampler = make_sampler(
                self.spec.sampler,
                np.full(len(self.names), lo),
                np.full(len(self.names), hi),
                seed=config.seed,
                **kw,
            )
            if sampler.needs_evaluation:
                raise ValueError(
                    f"sampler {self.spec.sampler!r} needs candidate evaluations, which RL does "
                    f"not provide; use random, rnd or bo"
                )
            ecfg = ExplorerConfig.preset(self.spec.explorer, config.explore_every, config.alpha)
            if self.spec.gate is not None:
                ecfg = dataclasses.replace(ecfg, gate=self.spec.gate)
            ecfg = dataclasses.replace(ecfg, floor_below=config.jump_floor_below)
            self.explorer = Explorer(sampler, ecfg, self.rng)
        self.log = EpochLog()
        # P's episodes: released by the runner in start order (no short-episode bias), started since the last
        # jump or return (``recent_since``, a runner step), the most recent ``perf_episodes`` of them.
        self.recent: deque[bool] = deque(maxlen=config.perf_episodes)
        self.recent_since = 0
        self._restarted = False  # a resume restarted the episodes in progress (recorded in the next row)
        self.best_state: dict[str, Any] | None = None
        # Per-episode (success, term sums) of the current and previous check windows, for the inner gate.
        self.win_prev: list[list[float]] = []
        self.win_cur: list[list[float]] = []
        self.since_jump = 0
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

    def _weight_optimizer(self) -> torch.optim.Optimizer:
        """Plain SGD: :meth:`_hyper_step` hands it gradients already scaled to the step it wants."""
        return torch.optim.SGD(self.weights.param_groups(self.cfg.lr_coef, self.cfg.lr_net))

    def weights_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, self.weights.constant(), strict=True)}

    # ----------------------------------------------------------------------------------------- outer steps
    def _hyper_step(self, batch: Any) -> float | None:
        """One outer step (:func:`morse.trainer.hyperstep.hyper_step`), counted in the log; returns the
        first hypergradient's norm (None without task signal or when the solve failed)."""
        self.log.grad_steps += 1
        step = hyper_step(self.learner, self.weights, self.weight_opt, self.cfg, batch)
        self.log.neumann_skips += int(step.skipped)
        self.log.weight_updates += step.updates
        self._gate = step.gate
        return step.norm

    def _snapshot(self) -> dict[str, Any]:
        return copy.deepcopy(
            {
                "learner": self.learner.state_dict(),
                "weights": self.weights.state_dict(),
                "weight_opt": self.weight_opt.state_dict(),
            }
        )

    def _restore(self, snap: dict[str, Any]) -> None:
        self.learner.load_state_dict(copy.deepcopy(snap["learner"]))
        self.weights.load_state_dict(copy.deepcopy(snap["weights"]))
        self.weight_opt.load_state_dict(copy.deepcopy(snap["weight_opt"]))

    def _jump(self, c: np.ndarray, reset_policy: bool) -> None:
        self.weights.set_constant(c)
        self.weight_opt = self._weight_optimizer()
        if reset_policy:
            self.learner.reset_policy()
        self._clear_recent()
        self.win_prev, self.win_cur, self.since_jump = [], [], 0

    def _inner_still_improving(self) -> bool:
        """Our ``morse`` only: is the policy still improving its shaped return (so not converged yet)?

        The paper's first deployment guideline (App. A.1) is to let the inner loop converge before judging
        the weights; a jump while the policy is still learning discards weights before they had a chance.
        We compare the mean shaped episode return (under the current constant weights) of the episodes since
        the previous check with those of the window before; while it still grows by more than
        ``inner_converge_tol`` (relative), or fewer than two windows passed since the last jump, the check is
        postponed, for at most ``inner_patience`` windows after a jump.

        With ``wait_needs_success`` (the MuJoCo tasks' default) only weights that have shown some success
        are waited for: at ``P = 0`` the check goes ahead. That suits tasks where a policy under good weights
        succeeds within one check window (MuJoCo), not those where success comes late and waiting at
        ``P = 0`` pays off (REINFORCE on CartPole).
        """
        if (
            self.spec.explorer != "morse"
            or not self.spec.wait
            or self.since_jump > self.cfg.inner_patience * self.cfg.explore_every
            or (self.cfg.wait_needs_success and (self.perf() or 0.0) <= 0.0)
        ):
            return False
        if not self.win_prev or not self.win_cur:
            return True  # fewer than two windows since the jump: too early to call it converged
        c = self.weights.constant()
        prev, cur = (
            float(np.mean(np.asarray(self.win_prev) @ c)),
            float(np.mean(np.asarray(self.win_cur) @ c)),
        )
        return cur - prev > self.cfg.inner_converge_tol * 0.5 * (abs(prev) + abs(cur)) + 1e-9

    def _clear_recent(self) -> None:
        """Forget P's episodes: from now on only episodes that start from the next step count."""
        self.recent.clear()
        self.recent_since = self.runner.steps

    def perf(self) -> float | None:
        """P: success rate over the most recent ``perf_episodes`` episodes started since the last jump, in
        the order they started (:class:`morse.inner.episodes.StartOrder`: no short-episode bias); None
        before any was released."""
        return float(np.mean(self.recent)) if self.recent else None

    # ----------------------------------------------------------------------------------------- one epoch
    def _outer_gradient_step(
        self, batch: Any, judged: bool, perf: float | None
    ) -> tuple[float | None, str | None]:
        """Every ``grad_every`` epochs: the hypergradient step (unless frozen at success), and Gradient
        w/ Reset's random reset. Returns ``(first hypergradient norm or None, event or None)``."""
        cfg, spec = self.cfg, self.spec
        if not spec.gradient or self.epoch % cfg.grad_every != 0:
            return None, None
        # freeze_at_success: while the judged success is saturated, the weights that gave it are kept.
        if judged and cfg.freeze_at_success is not None and perf >= cfg.freeze_at_success:
            self.log.frozen_steps += 1
            return None, None
        hyper_norm = self._hyper_step(batch)
        if spec.random_reset_every and self.log.grad_steps % spec.random_reset_every == 0:
            self._jump(self.rng.uniform(*self.task.bounds, size=len(self.names)), reset_policy=False)
            return hyper_norm, "random-reset"
        return hyper_norm, None

    def _explore_step(self, perf: float | None, judged: bool) -> str | None:
        """Every ``explore_every`` epochs (once P is judged): wait, jump or return to the best point."""
        cfg, spec = self.cfg, self.spec
        if self.explorer is None or (self.epoch + 1) % cfg.explore_every != 0 or not judged:
            return None
        if self._inner_still_improving():
            self.win_prev, self.win_cur = self.win_cur, []
            return "wait"
        decision = self.explorer.check(perf, cfg.n_epochs - self.epoch - 1)
        self.win_prev, self.win_cur = self.win_cur, []
        if decision.action == "jump":
            self._jump(decision.candidates[0], spec.reset_policy)
            self.log.jumps += 1
            return "jump"
        if decision.action == "return" and self.best_state is not None:
            self._restore(self.best_state)
            self._clear_recent()
            self.win_prev, self.win_cur, self.since_jump = [], [], 0
            self.log.returns += 1
            return "return"
        return None

    def run_epoch(self) -> dict[str, Any]:
        """Run one epoch and return its metrics row."""
        cfg, e = self.cfg, self.epoch
        t0 = time.perf_counter()
        batch, records = self.runner.collect(self.learner.act, cfg.n_steps, e, self.learner.transform_obs)
        self.log.env_steps += cfg.steps_per_epoch
        self.learner.prepare(batch)
        self.recent.extend(
            r.success for start, r in self.runner.take_released() if start >= self.recent_since
        )
        perf = self.perf()
        # P is judged (recorded, and checked below) only once enough episodes finished since the last jump.
        judged = perf is not None and len(self.recent) >= min(cfg.perf_episodes, 10)
        outer = _Stopwatch()  # the outer loop's share of this epoch: hypergradient, explorer, jumps
        if self.explorer is not None and judged:
            with outer:
                if self.explorer.record(self.weights.constant(), perf):
                    self.best_state = self._snapshot()
        # Alg. 2's order: the policy update on the shaped reward, then the weight step.
        train_stats = self.learner.update(batch, self.weights(batch.weight_obs))
        self._gate, hyper_norm, event = None, None, None
        if self.spec.gradient:
            with outer:
                hyper_norm, event = self._outer_gradient_step(batch, judged, perf)
        self.win_cur.extend(
            [float(r.success), *(r.term_sums[n] for n in self.task.term_names)] for r in records
        )
        self.since_jump += 1
        if self.explorer is not None:
            with outer:
                event = self._explore_step(perf, judged) or event
        self.epoch += 1
        succ = [r.success for r in records]
        return {
            "epoch": e,
            "env_steps": self.log.env_steps,
            "episodes": len(records),
            "success_rate": float(np.mean(succ)) if succ else None,
            "perf": perf,
            "terms": {
                n: float(np.mean([r.term_sums[n] for r in records])) if records else None
                for n in self.task.term_names
            },
            "weights": self.weights_dict(),
            "hypergrad_norm": hyper_norm,
            "grad_steps": self.log.grad_steps,
            "neumann_skips": self.log.neumann_skips,
            "weight_updates": self.log.weight_updates,
            "hyper_gate": self._gate,
            "frozen_steps": self.log.frozen_steps,
            "event": event,
            "jumps": self.log.jumps,
            "returns": self.log.returns,
            **train_stats,
            "epoch_s": time.perf_counter() - t0,
            "outer_s": outer.total,
            **self._restart_note(),
        }

    def _restart_note(self) -> dict[str, Any]:
        """``{"episodes_restarted": True}`` in the first row after a resume that restarted episodes."""
        note, self._restarted = ({"episodes_restarted": True} if self._restarted else {}), False
        return note

    def finish(self) -> bool:
        """For ``morse``: go back to the best point if it beats the current one; returns whether it did."""
        if self.explorer is None or self.best_state is None:
            return False
        perf = self.perf()
        _, _, returned = self.explorer.final(self.weights.constant(), -1.0 if perf is None else perf)
        if returned:
            self._restore(self.best_state)
        return returned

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
            "weights": self.weights.state_dict(),
            "weight_opt": self.weight_opt.state_dict(),
            "explorer": None if self.explorer is None else self.explorer.state_dict(),
            "best_state": self.best_state,
            "recent": list(self.recent),
            "recent_since": self.recent_since,
            "windows": (self.win_prev, self.win_cur, self.since_jump),
            "log": self.log.__dict__.copy(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None,
            "runner": self.runner.state_dict(),
            "init_weights": self.init_weights.tolist(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.epoch = s["epoch"]
        self.learner.load_state_dict(s["learner"])
        self.weights.load_state_dict(s["weights"])
        self.weight_opt = self._weight_optimizer()
        self.weight_opt.load_state_dict(s["weight_opt"])
        if self.explorer is not None:
            self.explorer.load_state_dict(s["explorer"])
        self.best_state = s["best_state"]
        self.recent = deque(s["recent"], maxlen=self.cfg.perf_episodes)
        self.recent_since = s["recent_since"]
        self.win_prev, self.win_cur, self.since_jump = s["windows"]
        self.log = EpochLog(**s["log"])
        self.rng.bit_generator.state = s["rng"]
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
        self.init_weights = np.asarray(s["init_weights"])
