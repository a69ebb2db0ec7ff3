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
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from morse.inner.runner import TaskRunner
from morse.outer.explorer import Explorer, ExplorerConfig
from morse.outer.hypergrad import mixed_vjp, neumann_solve
from morse.outer.samplers import make_sampler
from morse.tasks.registry import make_task
from morse.tasks.task import Task
from morse.trainer.config import MethodSpec, TrainConfig, method_spec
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
        torch.manual_seed(config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.runner = TaskRunner(
            self.task,
            config.n_envs,
            config.seed,
            config.persistent_episodes,
            config.env_workers,
            config.env_backend,
        )
        self.names = self.task.weight_names
        lo, hi = self.task.bounds
        self.init_weights = self._initial_weights()
        self.weights = RewardWeights(
            self.init_weights,
            self.task.bounds,
            self.runner.obs_dim,
            config.state_dependent and not self.spec.oracle and self.spec.gradient,
        )
        self.weight_opt = self._weight_optimizer()
        self.learner = make_learner(
            config.algo,
            self.runner.obs_dim,
            self.runner.action_space,
            len(self.names),
            self.task,
            config.learner,
            seed=config.seed,
        )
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
        self.recent: deque[bool] = deque(maxlen=config.perf_episodes)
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
        return torch.optim.Adam(self.weights.param_groups(self.cfg.lr_coef, self.cfg.lr_net))

    def weights_dict(self) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self.names, self.weights.constant(), strict=True)}

    # ----------------------------------------------------------------------------------------- outer steps
    def _hyper_step(self, batch: Any) -> float | None:
        """One outer step: solve ``v = A^{-1} g_J`` once, then 3..10 weight updates up the hypergradient.

        ``G`` depends on phi only through the weights tensor ``W = w_phi(s)`` (``[T, N, K]``) and is linear in
        it, so ``U = dJ/dW = d/dW [v . dG/dtheta]`` is computed once per outer step (:func:`mixed_vjp` with
        ``W`` as the outer variable) and each update only back-propagates ``U`` through the weights network:
        ``dJ/dphi = U . dW/dphi``. Returns the norm of the first hypergradient, or None when the Neumann
        series diverged (skipped).
        """
        cfg = self.cfg
        names = [n for n, _ in self.learner.actor.named_parameters()]
        theta = [p for _, p in self.learner.actor.named_parameters()]
        phi = list(self.weights.parameters())
        w_tensor = self.weights(batch.obs).detach().requires_grad_(True)

        def inner(th: list[torch.Tensor], ph: list[torch.Tensor]) -> torch.Tensor:
            return self.learner.inner_objective(dict(zip(names, th, strict=True)), batch, ph[0])

        def outer(th: list[torch.Tensor]) -> torch.Tensor:
            return self.learner.task_objective(dict(zip(names, th, strict=True)), batch)

        self.log.grad_steps += 1
        sol = neumann_solve(
            inner,
            outer,
            theta,
            [w_tensor],
            neumann_steps=cfg.neumann_steps,
            neumann_lr=cfg.neumann_lr,
            first_order=cfg.first_order,
            damping=cfg.neumann_damping,
        )
        if sol.skipped:
            self.log.neumann_skips += 1
            return None
        (dj_dw,) = mixed_vjp(inner, theta, [w_tensor], sol.v)
        if not torch.isfinite(dj_dw).all():
            self.log.neumann_skips += 1
            return None
        first_norm = None
        for it in range(cfg.max_weight_updates):
            before = self.weights.constant()
            grads = torch.autograd.grad(self.weights(batch.obs), phi, grad_outputs=dj_dw, allow_unused=True)
            grads = [torch.zeros_like(p) if g is None else g for g, p in zip(grads, phi, strict=True)]
            norm = float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads)))
            first_norm = norm if first_norm is None else first_norm
            scale = min(1.0, cfg.hyper_max_norm / norm) if norm > 0 else 0.0
            self.weight_opt.zero_grad(set_to_none=True)
            for p, g in zip(phi, grads, strict=True):
                p.grad = -g * scale  # the optimiser minimises; we ascend J
            self.weight_opt.step()
            self.weights.project()
            self.log.weight_updates += 1
            change = float(np.linalg.norm(self.weights.constant() - before))
            if it + 1 >= cfg.min_weight_updates and change < cfg.weight_tol:
                break
        return first_norm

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
        self.recent.clear()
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
        succeeds within one check window: on Hopper-hard (1M steps, seeds 0-2) none of the 23 checks the
        gate postponed at ``P = 0`` saw success above 0.03 in the next window, while 6 of the 7 postponed at
        ``P > 0`` reached 0.85 or more (the Oracle succeeds after 4-5 of its 10-epoch window). On CartPole
        with REINFORCE success comes late, and waiting at ``P = 0`` often paid off (e.g. 0 -> 0.45).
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

    def perf(self) -> float | None:
        """P: success rate over the most recent episodes since the last jump (None before any finished)."""
        return float(np.mean(self.recent)) if self.recent else None

    # ----------------------------------------------------------------------------------------- one epoch
    def run_epoch(self) -> dict[str, Any]:
        """Run one epoch and return its metrics row."""
        cfg, spec, e = self.cfg, self.spec, self.epoch
        t0 = time.perf_counter()
        batch, records = self.runner.collect(self.learner.act, cfg.n_steps, e, self.learner.transform_obs)
        self.log.env_steps += cfg.steps_per_epoch
        self.learner.prepare(batch)
        self.recent.extend(r.success for r in records)
        perf = self.perf()
        event = None
        # P is judged (recorded, and checked below) only once enough episodes finished since the last jump.
        judged = perf is not None and len(self.recent) >= min(cfg.perf_episodes, 10)
        outer = _Stopwatch()  # the outer loop's share of this epoch: hypergradient, explorer, jumps
        if self.explorer is not None and judged:
            with outer:
                if self.explorer.record(self.weights.constant(), perf):
                    self.best_state = self._snapshot()
        hyper_norm = None
        # freeze_at_success: while the judged success is saturated, the weights that gave it are kept.
        frozen = judged and cfg.freeze_at_success is not None and perf >= cfg.freeze_at_success
        if spec.gradient and e % cfg.grad_every == 0 and frozen:
            self.log.frozen_steps += 1
        elif spec.gradient and e % cfg.grad_every == 0:
            with outer:
                hyper_norm = self._hyper_step(batch)
                if spec.random_reset_every and self.log.grad_steps % spec.random_reset_every == 0:
                    self._jump(self.rng.uniform(*self.task.bounds, size=len(self.names)), reset_policy=False)
                    event = "random-reset"
        train_stats = self.learner.update(batch, self.weights(batch.obs))
        self.win_cur.extend(
            [float(r.success), *(r.term_sums[n] for n in self.task.term_names)] for r in records
        )
        self.since_jump += 1
        decision = None
        if self.explorer is not None and (e + 1) % cfg.explore_every == 0 and judged:
            with outer:
                if self._inner_still_improving():
                    event = "wait"
                else:
                    decision = self.explorer.check(perf, cfg.n_epochs - e - 1)
                self.win_prev, self.win_cur = self.win_cur, []
        if decision is not None:
            with outer:
                if decision.action == "jump":
                    self._jump(decision.candidates[0], spec.reset_policy)
                    self.log.jumps += 1
                    event = "jump"
                elif decision.action == "return" and self.best_state is not None:
                    self._restore(self.best_state)
                    self.recent.clear()
                    self.win_prev, self.win_cur, self.since_jump = [], [], 0
                    self.log.returns += 1
                    event = "return"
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
            "frozen_steps": self.log.frozen_steps,
            "event": event,
            "jumps": self.log.jumps,
            "returns": self.log.returns,
            **train_stats,
            "epoch_s": time.perf_counter() - t0,
            "outer_s": outer.total,
        }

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
        """Success rate of the current policy over fresh episodes."""
        n = n_episodes or self.cfg.eval_episodes
        return self.runner.evaluate(self.learner.act, n, self.cfg.seed, self.learner.transform_obs)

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
            "windows": (self.win_prev, self.win_cur, self.since_jump),
            "log": self.log.__dict__.copy(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "episodes_done": self.runner.episodes_done,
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
        self.win_prev, self.win_cur, self.since_jump = s["windows"]
        self.log = EpochLog(**s["log"])
        self.rng.bit_generator.state = s["rng"]
        torch.set_rng_state(s["torch_rng"])
        self.runner.episodes_done = s["episodes_done"]
        self.init_weights = np.asarray(s["init_weights"])
