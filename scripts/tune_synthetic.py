"""Tune the ``morse`` method's defaults on landscape seeds the benchmark does not report (100..109).

Each config is a JSON object of overrides: ``lr``, ``rnd`` (sampler kwargs, over MORSE_RND_DEFAULTS) and
``explorer`` (fields of the ``morse`` ExplorerConfig preset). Prints one line per config: the mean of
``f_final`` per family and on average over 3 families x ``--functions`` x ``--runs``.

    .venv/bin/python scripts/tune_synthetic.py '{}' '{"rnd": {"n_pick": 5}}' '{"explorer": {"reserve": 20}}'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch

from morse.benchmarks.landscapes import FAMILIES, make_landscape
from morse.outer import explorer as explorer_mod
from morse.outer.optimize import optimize

_PRESET = explorer_mod.ExplorerConfig.preset


def evaluate(cfg: dict, function_seeds: list[int], run_seeds: list[int]) -> dict[str, float]:
    overrides = cfg.get("explorer", {})

    def preset(name: str, explore_every: int, alpha: float = 0.01) -> explorer_mod.ExplorerConfig:
        base = _PRESET(name, explore_every, alpha)
        return dataclasses.replace(base, **overrides) if name == "morse" else base

    explorer_mod.ExplorerConfig.preset = staticmethod(preset)  # type: ignore[method-assign]
    try:
        out = {}
        for fam in FAMILIES:
            vals = []
            for s in function_seeds:
                f = make_landscape(fam, s)
                for r in run_seeds:
                    res = optimize(f, 2, method="morse", sampler="rnd", lr=cfg.get("lr", 0.05),
                                                seed=r, sampler_kwargs=cfg.get("rnd"))
                    vals.append(res.f_final)
            out[fam] = float(np.mean(vals))
        out["Average"] = float(np.mean([out[f] for f in FAMILIES]))
        return out
    finally:
        explorer_mod.ExplorerConfig.preset = _PRESET  # type: ignore[method-assign]


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("configs", nargs="+", help="JSON override objects")
    parser.add_argument("--functions", type=int, default=10)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    fseeds = list(range(args.first_seed, args.first_seed + args.functions))
    for c in args.configs:
        t0 = time.perf_counter()
        res = evaluate(json.loads(c), fseeds, list(range(args.runs)))
        cells = "  ".join(f"{k[:6]} {v:.3f}" for k, v in res.items())
        print(f"{cells}  ({time.perf_counter() - t0:.0f} s)  {c}", flush=True)


if __name__ == "__main__":
    main()
