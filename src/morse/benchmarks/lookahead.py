"""Does the hypergradient predict what the weights do to the next policy update? ``morse bench lookahead``.

The implicit-function hypergradient assumes an inner optimum; the trainer runs mid-training, where the
surrogate's Hessian is indefinite. The reference here is what a weight change actually does: the
finite-difference change of ``J`` (the task surrogate on the batch) after one real inner update (the
learner's own ``update``, from the same optimiser and RNG state) under ``c +- eps e_k``. For each curvature
of :data:`morse.outer.hypergrad.CURVATURES` we record the cosine between its ``dJ/dc`` and that reference,
whether it was skipped, and the smallest and largest eigenvalue of ``A = -d2G/dtheta2`` where the actor is
small enough to form it.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morse.outer.hypergrad import CURVATURES, mixed_vjp, solve_inverse
from morse.trainer.config import TrainConfig
from morse.trainer.trainer import Trainer
from morse.utils import provenance
from morse.utils.io import atomic_write_json, command_line
from morse.utils.stats import summarize


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.double().flatten(), b.double().flatten()
    den = float(a.norm() * b.norm())
    return float(a @ b) / den if den > 0 else float("nan")


def _objectives(tr: Trainer, batch: Any) -> tuple[Any, Any, Any, list[str], list[torch.Tensor]]:
    names = [n for n, _ in tr.learner.actor.named_parameters()]
    theta = [p for _, p in tr.learner.actor.named_parameters()]

    def inner(th: list[torch.Tensor], ph: list[torch.Tensor]) -> torch.Tensor:
        return tr.learner.inner_objective(dict(zip(names, th, strict=True)), batch, ph[0])

    def outer(th: list[torch.Tensor]) -> torch.Tensor:
        return tr.learner.task_objective(dict(zip(names, th, strict=True)), batch)

    def kl(th: list[torch.Tensor]) -> torch.Tensor:
        return tr.learner.policy_kl(dict(zip(names, th, strict=True)), batch)

    return inner, outer, kl, names, theta


def estimate(
    tr: Trainer, batch: Any, curvature: str, reduce: bool = True
) -> tuple[torch.Tensor | None, bool]:
    """``dJ/dc`` [K] of the constant weights with ``curvature`` (None when skipped) and the skip flag;
    ``reduce=False``: ``dJ/dW`` [T + 1, N, K] at those weights (``dJ/dc`` is its sum over steps and envs)."""
    inner, outer, kl, _, theta = _objectives(tr, batch)
    c = torch.as_tensor(tr.weights.constant(), dtype=torch.float32)
    w = c.expand(batch.n_steps + 1, batch.n_envs, len(c)).detach().requires_grad_(True)
    cfg = tr.cfg
    iters = cfg.neumann_steps if curvature in ("neumann", "identity") else cfg.cg_iters
    damping = 0.0 if curvature in ("neumann", "identity") else cfg.curvature_damping
    sol = solve_inverse(inner, outer, theta, [w], curvature, kl, damping, iters, cfg.neumann_lr)
    if sol.skipped:
        return None, True
    (u,) = mixed_vjp(inner, theta, [w], sol.v)
    return (u.sum((0, 1)) if reduce else u), False


def lookahead(tr: Trainer, batch: Any, eps: float) -> torch.Tensor:
    """Central finite difference of ``J(theta')`` after one learner update, per constant weight, [K]."""
    state = copy.deepcopy(tr.learner.state_dict())
    _, outer, _, _, theta = _objectives(tr, batch)
    c = torch.as_tensor(tr.weights.constant(), dtype=torch.float32)
    out = []
    for k in range(len(c)):
        vals = []
        for sign in (1.0, -1.0):
            tr.learner.load_state_dict(copy.deepcopy(state))
            ck = c.clone()
            ck[k] += sign * eps
            tr.learner.update(batch, ck.expand(batch.n_steps + 1, batch.n_envs, len(c)))
            with torch.no_grad():
                vals.append(float(outer(theta)))
        out.append((vals[0] - vals[1]) / (2 * eps))
    tr.learner.load_state_dict(state)
    return torch.tensor(out)


def hessian_spectrum(tr: Trainer, batch: Any, max_params: int = 4000) -> tuple[float, float] | None:
    """Smallest and largest eigenvalue of ``A = -d2G/dtheta2`` (None when the actor is too large)."""
    inner, _, _, _, theta = _objectives(tr, batch)
    sizes = [p.numel() for p in theta]
    if sum(sizes) > max_params:
        return None
    c = torch.as_tensor(tr.weights.constant(), dtype=torch.float32)
    w = c.expand(batch.n_steps + 1, batch.n_envs, len(c))
    flat0 = torch.cat([p.detach().flatten() for p in theta])

    def g_flat(flat: torch.Tensor) -> torch.Tensor:
        parts, i = [], 0
        for p, n in zip(theta, sizes, strict=True):
            parts.append(flat[i : i + n].view_as(p))
            i += n
        return inner(parts, [w])

    h = torch.autograd.functional.hessian(g_flat, flat0)
    eig = torch.linalg.eigvalsh(-(h.double() + h.double().T) / 2)
    return float(eig[0]), float(eig[-1])


def measure(cfg: TrainConfig, warmup_epochs: int, batches: int, eps: float, task: Any = None) -> list[dict]:
    """Train ``warmup_epochs`` epochs (the run's method), then on each of ``batches`` further epochs compare
    every curvature's ``dJ/dc`` with the finite-difference look-ahead (before that epoch's update)."""
    tr = Trainer(cfg, task)
    for _ in range(warmup_epochs):
        tr.run_epoch()
    rows = []
    for b in range(batches):
        batch, records = tr.runner.collect(tr.learner.act, cfg.n_steps, tr.epoch, tr.learner.transform_obs)
        tr.learner.prepare(batch)
        ref = lookahead(tr, batch, eps)
        row: dict[str, Any] = {
            "batch": b,
            "epoch": tr.epoch,
            "successes": int(sum(r.success for r in records)),
            "episodes": len(records),
            "lookahead": ref.tolist(),
            "hessian_eig": hessian_spectrum(tr, batch),
        }
        for curv in CURVATURES:
            g, skipped = estimate(tr, batch, curv)
            row[curv] = {"skipped": skipped, "cos": None if g is None else _cos(g, ref)}
        rows.append(row)
        tr.learner.update(batch, tr.weights(batch.weight_obs))
        tr.epoch += 1
    tr.runner.close()
    return rows


def summarise(rows: list[dict]) -> dict[str, Any]:
    """Per curvature, over the batches with a task signal (some episode succeeded; without one the trainer
    takes no step): skip rate, mean cosine (a skip counts as 0) with a bootstrap CI, share of cos > 0."""
    rows = [r for r in rows if r["successes"] > 0]
    out: dict[str, Any] = {"n_signal": len(rows)}
    if not rows:
        return out
    for curv in CURVATURES:
        cos = [0.0 if r[curv]["cos"] is None or math.isnan(r[curv]["cos"]) else r[curv]["cos"] for r in rows]
        out[curv] = {
            "skip_rate": float(np.mean([r[curv]["skipped"] for r in rows])),
            "cos": summarize(cos),
            "positive": float(np.mean([c > 0 for c in cos])),
        }
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="hopper")
    p.add_argument("--level", default="hard")
    p.add_argument("--method", default="oracle", help="the run that brings the policy mid-training")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--warmup-epochs", type=int, default=10)
    p.add_argument("--batches", type=int, default=5)
    p.add_argument("--eps", type=float, default=0.05)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig overrides")
    p.add_argument("--out", default="results/hypergrad_lookahead")


def seed_configs(args: argparse.Namespace) -> tuple[Any, list[tuple[int, TrainConfig]]]:
    """The task of ``--task`` / ``--level`` and, per ``--seeds`` seed, the config of a run that trains
    ``--warmup-epochs`` epochs and then yields ``--batches`` measured batches (task defaults + ``--set``)."""
    from morse.tasks.registry import make_task

    task = make_task(args.task, level=args.level) if args.level else make_task(args.task)
    base = {**TrainConfig.task_defaults(task.defaults), **TrainConfig.parse_overrides(args.set)}
    configs = []
    for seed in args.seeds:
        cfg = TrainConfig(
            task=args.task,
            task_kwargs={"level": args.level} if args.level else {},
            method=args.method,
            seed=seed,
            eval_episodes=0,
            **base,
        )
        epochs = args.warmup_epochs + args.batches
        configs.append((seed, dataclasses.replace(cfg, total_steps=cfg.steps_per_epoch * epochs)))
    return task, configs


def run(args: argparse.Namespace) -> int:
    task, configs = seed_configs(args)
    rows = []
    for seed, cfg in configs:
        for r in measure(cfg, args.warmup_epochs, args.batches, args.eps, task):
            rows.append({"seed": seed, **r})
            print(
                f"seed {seed} batch {r['batch']}: "
                + ", ".join(
                    f"{c} {r[c]['cos'] if r[c]['cos'] is None else round(r[c]['cos'], 3)}" for c in CURVATURES
                )
                + f"  eig {r['hessian_eig']}",
                flush=True,
            )
    out = Path(args.out)
    atomic_write_json(
        out / "results.json",
        {
            "command": command_line(args),
            **provenance.current(),
            "versions": provenance.package_versions(),
            "task": task.name,
            "method": args.method,
            "warmup_epochs": args.warmup_epochs,
            "eps": args.eps,
            "n": len(rows),
            "summary": summarise(rows),
            "rows": rows,
        },
    )
    print(f"wrote {out / 'results.json'}")
    return 0
