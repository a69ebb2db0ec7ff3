"""Implicit function against the meta-gradient on shared batches: ``morse bench estimators``.

The paper's appendix compares its implicit-function hypergradient with a meta-gradient estimator (Hu et al.
2020) by the success they reach. This measures the estimates themselves, on the same batches: a trainer
at the task's defaults runs ``warmup_epochs`` epochs, then on each further batch (before that epoch's policy
update, as in ``morse bench lookahead``) every estimator of :func:`variants` gives ``dJ/dW`` at the constant
weights (``dJ/dc`` is its sum over steps and envs):

* ``implicit``: the trainer's own estimator, ``TrainConfig.curvature``
  (:func:`morse.benchmarks.lookahead.estimate`, which takes the paper's undamped series for ``neumann``);
* ``unroll-k``: ``J`` differentiated through ``k`` unrolled inner steps
  (:func:`morse.outer.metagrad.unrolled_hypergradient` with ``TrainConfig.unroll_lr``), for each ``k`` asked;
* ``identity``: the first-order estimate (``C = I``), which ``unroll-k`` approaches when ``k alpha A`` is
  small.

Per estimator we record the cosine to ``implicit`` (of ``dJ/dc`` and of the whole ``dJ/dW``) and to the
finite-difference effect of one real inner update (:func:`morse.benchmarks.lookahead.lookahead`; ``eps = 0``
skips it), whether it was skipped, the wall time of one estimate, and one real outer step of the trainer
(:func:`morse.trainer.hyperstep.hyper_step`, timed, its weight updates undone): ``implicit`` solves once and
re-evaluates a cheap mixed product per weight update, ``unroll-k`` unrolls again per update.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morse.benchmarks.lookahead import _cos, _objectives, estimate, lookahead, seed_configs
from morse.benchmarks.markdown import captioned_table
from morse.outer.metagrad import unrolled_hypergradient
from morse.trainer.config import TrainConfig
from morse.trainer.hyperstep import hyper_step
from morse.trainer.trainer import Trainer
from morse.utils import provenance
from morse.utils.io import atomic_write_json, atomic_write_text, command_line
from morse.utils.stats import summarize


def variants(cfg: TrainConfig, unroll_steps: Sequence[int]) -> dict[str, TrainConfig]:
    """The run's config as each estimator: ``implicit`` (``cfg`` itself), ``unroll-<k>``, ``identity``."""
    out = {"implicit": dataclasses.replace(cfg, hyper_estimator="implicit")}
    for k in unroll_steps:
        out[f"unroll-{k}"] = dataclasses.replace(cfg, hyper_estimator="unroll", unroll_steps=k)
    out["identity"] = dataclasses.replace(cfg, hyper_estimator="implicit", curvature="identity")
    return out


def dj_dw(tr: Trainer, batch: Any, variant: TrainConfig) -> tuple[torch.Tensor | None, bool, float | None]:
    """``dJ/dW`` [T + 1, N, K] at the constant weights by ``variant``'s estimator (None when skipped), the
    skip flag, and ``unroll``'s absolute step size (None for ``implicit``)."""
    if variant.hyper_estimator != "unroll":
        g, skipped = estimate(tr, batch, variant.curvature, reduce=False)
        return g, skipped, None
    inner, outer, _, _, theta = _objectives(tr, batch)
    c = torch.as_tensor(tr.weights.constant(), dtype=torch.float32)
    w = c.expand(batch.n_steps + 1, batch.n_envs, len(c)).detach().requires_grad_(True)
    mg = unrolled_hypergradient(inner, outer, theta, [w], variant.unroll_steps, variant.unroll_lr)
    return (None if mg.skipped else mg.grads[0]), mg.skipped, mg.alpha


def outer_step(tr: Trainer, batch: Any, variant: TrainConfig) -> dict[str, Any]:
    """One real outer step (:func:`~morse.trainer.hyperstep.hyper_step`: the estimate, then 0..10 weight
    updates, each re-estimating) with ``variant``'s estimator, timed; the weights are restored after."""
    saved = copy.deepcopy((tr.weights.state_dict(), tr.weight_opt.state_dict()))
    t0 = time.perf_counter()
    step = hyper_step(tr.learner, tr.weights, tr.weight_opt, variant, batch)
    wall_s = time.perf_counter() - t0
    tr.weights.load_state_dict(saved[0])
    tr.weight_opt.load_state_dict(saved[1])
    return {"wall_s": wall_s, "updates": step.updates, "norm": step.norm, "gate": step.gate}


def _cos_or_none(a: torch.Tensor | None, b: Any) -> float | None:
    return None if a is None or b is None else _cos(a, b)


def measure(
    cfg: TrainConfig,
    warmup_epochs: int,
    batches: int,
    unroll_steps: Sequence[int] = (1, 5),
    eps: float = 0.05,
    task: Any = None,
) -> list[dict]:
    """Train ``warmup_epochs`` epochs (the run's method), then on each of ``batches`` further epochs compare
    the estimators on that epoch's batch (before its update). One row per batch, with one entry per
    estimator (:func:`variants`): ``grad`` (``dJ/dc``), its cosines to ``implicit`` (``dJ/dc`` and the whole
    ``dJ/dW``) and to the look-ahead, ``wall_s`` of the estimate and the timed ``outer_step``."""
    tr = Trainer(cfg, task)
    for _ in range(warmup_epochs):
        tr.run_epoch()
    rows = []
    for b in range(batches):
        batch, records = tr.runner.collect(tr.learner.act, cfg.n_steps, tr.epoch, tr.learner.transform_obs)
        tr.learner.prepare(batch)
        ref = lookahead(tr, batch, eps) if eps > 0 else None
        row: dict[str, Any] = {
            "batch": b,
            "epoch": tr.epoch,
            "successes": int(sum(r.success for r in records)),
            "episodes": len(records),
            "lookahead": None if ref is None else ref.tolist(),
        }
        imp_w = None
        for name, variant in variants(cfg, unroll_steps).items():
            t0 = time.perf_counter()
            g_w, skipped, alpha = dj_dw(tr, batch, variant)
            wall_s = time.perf_counter() - t0
            imp_w = g_w if name == "implicit" else imp_w
            g = None if g_w is None else g_w.sum((0, 1))
            imp = None if imp_w is None else imp_w.sum((0, 1))
            row[name] = {
                "skipped": skipped,
                "wall_s": wall_s,
                "alpha": alpha,
                "grad": None if g is None else g.tolist(),
                "cos_implicit": _cos_or_none(g, imp),
                "cos_implicit_w": _cos_or_none(g_w, imp_w),
                "cos_lookahead": _cos_or_none(g, ref),
                "outer_step": outer_step(tr, batch, variant),
            }
        rows.append(row)
        tr.learner.update(batch, tr.weights(batch.weight_obs))
        tr.epoch += 1
    tr.runner.close()
    return rows


def estimator_names(rows: list[dict]) -> list[str]:
    """The estimator keys of ``rows``, in their order (``implicit``, ``unroll-<k>``..., ``identity``)."""
    return [k for k in rows[0] if isinstance(rows[0][k], dict) and "wall_s" in rows[0][k]] if rows else []


def summarise(rows: list[dict]) -> dict[str, Any]:
    """Per estimator, over the batches with a task signal (some episode succeeded; without one the trainer
    takes no step): skip rate; cosines to ``implicit`` (``dJ/dc``, ``dJ/dW``) and to the look-ahead (mean
    with a bootstrap CI, a skip counting as 0; share > 0); median wall time of an estimate and of an outer
    step, mean weight updates per outer step."""
    signal = [r for r in rows if r["successes"] > 0]
    out: dict[str, Any] = {"n": len(rows), "n_signal": len(signal)}
    for name in estimator_names(rows):
        entry: dict[str, Any] = {"wall_s_median": float(np.median([r[name]["wall_s"] for r in rows]))}
        if signal:
            entry["skip_rate"] = float(np.mean([r[name]["skipped"] for r in signal]))
            keys = ["cos_implicit", "cos_implicit_w"]
            keys += ["cos_lookahead"] if signal[0]["lookahead"] is not None else []
            for key in keys:
                vals = [r[name][key] for r in signal]
                cos = [0.0 if v is None or math.isnan(v) else v for v in vals]
                entry[key] = {**summarize(cos), "positive": float(np.mean([c > 0 for c in cos]))}
            steps = [r[name]["outer_step"] for r in signal]
            entry["outer_step_s_median"] = float(np.median([st["wall_s"] for st in steps]))
            entry["updates_mean"] = float(np.mean([st["updates"] for st in steps]))
        out[name] = entry
    return out


def _cell(entry: dict[str, Any], key: str) -> str:
    if key not in entry:
        return "-"
    s = entry[key]
    lo, hi = s["ci95"]
    return f"{s['mean']:.3f} [{lo:.3f}, {hi:.3f}], > 0: {s['positive']:.0%}"


def table(data: dict[str, Any]) -> str:
    """``table.md`` of a results dict: one row per estimator."""
    summary = data["summary"]
    names = [n for n in summary if isinstance(summary[n], dict)]
    rows = []
    for name in names:
        e = summary[name]
        step = (
            f"{e['outer_step_s_median'] * 1e3:.0f} ({e['updates_mean']:.1f})" if "updates_mean" in e else "-"
        )
        rows.append(
            [
                f"`{name}`",
                _cell(e, "cos_implicit"),
                _cell(e, "cos_implicit_w"),
                _cell(e, "cos_lookahead"),
                f"{e['skip_rate']:.0%}" if "skip_rate" in e else "-",
                f"{e['wall_s_median'] * 1e3:.0f}",
                step,
            ]
        )
    caption = (
        f"Estimators on {summary['n']} shared batches of `{data['task']}` ({summary['n_signal']} with a "
        f"successful episode; the cosines and outer steps are over those, a skip counting as 0), "
        f"{data['method']} runs (seeds {data['seeds']}) after {data['warmup_epochs']} epochs. `implicit`: "
        f"curvature `{data['curvature']}`; `unroll-k`: `J` through k inner steps "
        f"(`unroll_lr = {data['unroll_lr']}`); `identity`: first order. Cosines of `dJ/dc` and of the whole "
        f"`dJ/dW`; look-ahead: central difference (eps {data['eps']}) of `J` after one real inner update. "
        "Wall times (medians, ms): one estimate; one outer step of the trainer (the weight updates per step "
        "in brackets; `implicit` solves once and re-evaluates a cheap product per update, `unroll-k` "
        f"re-unrolls), with {data['torch_threads']} torch thread(s)."
    )
    lines = [
        f"# Hypergradient estimators: implicit function vs meta-gradient ({data['task']})",
        "",
        f"Command: `{data['command']}` at commit `{data['commit']}` (code {data['code_hash']}).",
        *captioned_table(
            caption,
            [
                "estimator",
                "cos dJ/dc to implicit",
                "cos dJ/dW to implicit",
                "cos dJ/dc to look-ahead",
                "skipped",
                "estimate ms",
                "outer step ms (updates)",
            ],
            rows,
        ),
    ]
    return "\n".join(lines) + "\n"


def _progress(row: dict[str, Any]) -> str:
    """``name cos <to implicit>/<to look-ahead> (<ms>)`` per estimator of one row."""
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    cells = []
    for n in estimator_names([row]):
        e = row[n]
        cos = f"{fmt(e['cos_implicit'])}/{fmt(e['cos_lookahead'])}"
        cells.append(f"{n} cos {cos} ({e['wall_s'] * 1e3:.0f} ms)")
    return ", ".join(cells)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="cartpole-mo", metavar="SPEC", help="a task name or file.py:function")
    p.add_argument("--level", default="", help="the task's level (e.g. hard for the MuJoCo tasks); '' none")
    p.add_argument("--method", default="gradient", help="the run that brings the policy mid-training")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--warmup-epochs", type=int, default=10)
    p.add_argument("--batches", type=int, default=5)
    p.add_argument("--unroll-steps", type=int, nargs="+", default=[1, 5], metavar="K")
    p.add_argument(
        "--eps", type=float, default=0.05, help="look-ahead finite-difference step (0: no look-ahead)"
    )
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig overrides")
    p.add_argument("--out", default="results/estimators")


def run(args: argparse.Namespace) -> int:
    if any(k < 1 for k in args.unroll_steps):
        raise ValueError(f"--unroll-steps must be >= 1, got {args.unroll_steps}")
    task, configs = seed_configs(args)
    rows, cfg = [], None
    for seed, cfg in configs:
        for r in measure(cfg, args.warmup_epochs, args.batches, args.unroll_steps, args.eps, task):
            rows.append({"seed": seed, **r})
            print(f"seed {seed} batch {r['batch']} ({r['successes']} successes): {_progress(r)}", flush=True)
    out = Path(args.out)
    data = {
        "command": command_line(args),
        **provenance.current(),
        "versions": provenance.package_versions(),
        "task": task.name,
        "method": args.method,
        "seeds": list(args.seeds),
        "warmup_epochs": args.warmup_epochs,
        "unroll_steps": list(args.unroll_steps),
        "unroll_lr": cfg.unroll_lr,
        "curvature": cfg.curvature,
        "eps": args.eps,
        "torch_threads": torch.get_num_threads(),
        "n": len(rows),
        "summary": summarise(rows),
        "rows": rows,
    }
    atomic_write_json(out / "results.json", data)
    atomic_write_text(out / "table.md", table(data))
    print(table(data))
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0
