"""One member of a PBT sweep (:mod:`morse.benchmarks.pbt`): Ray Tune's function trainable
:func:`train_member`, a PPO run under *constant* weights (method ``constant``) with the seed ``seed + 1000 *
member`` (member 0 starts from the initial weights of a MORSE run of the same seed). After every perturbation
interval it reports its training success ``P`` (the success rate of its most recent ``perf_episodes``
episodes since its last change of weights; the metrics row's ``perf``) and a checkpoint: a morse run
directory (``config.json``, ``metrics.jsonl`` of the policy's lineage, ``checkpoint.pt``: learner (policy,
optimiser, normalisers), weights, envs and RNG streams) plus ``member.json``. A member that PBT's exploit
hands a donor's checkpoint continues the donor's policy, optimiser and normalisers, keeps the donor's envs
(mid-episode) and minibatch stream, and continues under the new weights with a fresh action-sampling stream
(torch's global generator reseeded from the member's seed and epoch), so it does not replay the donor's next
rollout. A member's training is a function of its seed, its config and the checkpoint it starts from.
"""

from __future__ import annotations

import contextlib
import hashlib
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from morse.benchmarks.backends import check_worker
from morse.benchmarks.experiment import curve_rows
from morse.benchmarks.sweep import constant_config
from morse.trainer.config import TrainConfig
from morse.utils import provenance
from morse.utils.io import atomic_write_json, read_json

#: Member ``m`` of sweep seed ``s`` trains with seed ``s + SEED_STRIDE * m`` (sweep seeds stay below it).
SEED_STRIDE = 1000
MEMBER_FILE = "member.json"


def _task(args: dict[str, Any]) -> Any:
    from morse.tasks.registry import make_task

    return make_task(args["env"], **({} if args["level"] is None else {"level": args["level"]}))


def _names(args: dict[str, Any]) -> list[str]:
    return list(_task(args).weight_names)


def _bounds(args: dict[str, Any]) -> tuple[float, float]:
    lo, hi = _task(args).bounds
    return float(lo), float(hi)


def member_seed(seed: int, member: int) -> int:
    """The training seed of ``member`` in the sweep of ``seed``."""
    return seed + SEED_STRIDE * member


def member_config(args: dict[str, Any], seed: int, member: int, weights: dict[str, float]) -> TrainConfig:
    """The member's constant-weights PPO run (the TPE trial's config, with the member's seed and budget)."""
    return constant_config(args, member_seed(seed, member), weights, steps=args["member_steps"])


def initial_weights(args: dict[str, Any], seed: int) -> list[dict[str, float]]:
    """Per member, the weights a constant run of the member's seed would draw (the first draw of
    ``default_rng(seed)``, uniform in the bounds: :meth:`morse.trainer.trainer.Trainer._initial_weights`)."""
    names, (lo, hi) = _names(args), _bounds(args)
    out = []
    for m in range(args["population"]):
        draw = np.random.default_rng(member_seed(seed, m)).uniform(lo, hi, size=len(names))
        out.append({n: float(v) for n, v in zip(names, draw, strict=True)})
    return out


def state_digest(obj: Any) -> str:
    """A 12-hex digest of a nested state (dicts, lists, tensors, arrays, numbers): equal states, equal
    digests. Used to check that a cloned member starts from its donor's learner state."""
    import torch

    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, dict):
            for k in sorted(x, key=str):
                h.update(str(k).encode())
                feed(x[k])
        elif isinstance(x, list | tuple):
            h.update(b"[")
            for v in x:
                feed(v)
            h.update(b"]")
        elif isinstance(x, torch.Tensor):
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, np.ndarray):
            h.update(np.ascontiguousarray(x).tobytes())
        else:
            h.update(repr(x).encode())

    feed(obj)
    return h.hexdigest()[:12]


def open_member(
    cfg: TrainConfig, member: int, checkpoint_dir: str | Path | None
) -> tuple[Any, list[dict[str, Any]], int | None]:
    """The member's :class:`~morse.trainer.trainer.Trainer`, set up from the checkpoint PBT hands it.

    Args:
        cfg: The member's config; ``cfg.init_weights`` are the weights it trains under from now on.
        member: Its index in the population.
        checkpoint_dir: A checkpoint written by :func:`save_member` (None: a fresh start).

    Returns:
        ``(trainer, lineage rows, donor)``: the metrics rows of the checkpoint's policy so far, and the
        member whose checkpoint was cloned (None when the member continues its own checkpoint under its own
        weights: then the trainer continues bit for bit).
    """
    import torch

    from morse.trainer.run_dir import RunDir
    from morse.trainer.trainer import Trainer

    trainer = Trainer(cfg)
    if checkpoint_dir is None:
        return trainer, [], None
    run = RunDir(checkpoint_dir)
    meta = read_json(run.path / MEMBER_FILE)
    state = run.load_checkpoint()
    if state is None:
        raise ValueError(f"{run.path}: a PBT checkpoint without checkpoint.pt")
    state.pop("code_hash", None)
    trainer.load_state_dict(state)
    if meta["member"] == member and meta["weights"] == cfg.init_weights:
        return trainer, run.read_metrics(), None
    # Exploit (or explore of the member's own weights): the donor's learner, envs and counters, the new
    # constant weights, P forgotten, and an action stream of this member's own.
    c = trainer.task.weight_vector(cfg.init_weights, "PBT weights")
    trainer.outer.jump(trainer, c, reset_policy=False)
    torch.manual_seed(int(np.random.SeedSequence([cfg.seed, trainer.epoch]).generate_state(1)[0]))
    return trainer, run.read_metrics(), int(meta["member"])


def save_member(
    path: str | Path,
    trainer: Any,
    cfg: TrainConfig,
    member: int,
    history: list[dict[str, Any]],
) -> None:
    """Write the member's checkpoint as a morse run directory (``config.json`` with provenance,
    ``metrics.jsonl`` of the lineage, ``checkpoint.pt``) plus ``member.json`` (who wrote it, under which
    weights, at which env step)."""
    from morse.trainer.run_dir import RunDir

    run = RunDir(path)
    made_by = {**provenance.current(), "versions": provenance.package_versions()}
    run.write_config({**cfg.to_dict(), **made_by})
    run.write_metrics(history)
    run.save_checkpoint({**trainer.state_dict(), "code_hash": made_by["code_hash"]})
    meta = {"member": member, "weights": cfg.init_weights, "env_steps": trainer.log.env_steps}
    atomic_write_json(run.path / MEMBER_FILE, meta)


def _score(row: dict[str, Any]) -> float:
    """PBT's metric after an interval: ``P`` (else the epoch's success, else 0: no episode ended yet)."""
    for key in ("perf", "success_rate"):
        if row.get(key) is not None:
            return float(row[key])
    return 0.0


def train_member(config: dict[str, Any], args: dict[str, Any], seed: int, expect: dict | None) -> None:
    """Ray Tune's function trainable: one member, from the checkpoint Tune hands it to the end, reporting
    after every interval (``config``: ``{"lineage": int, "weights": {name: float}}``)."""
    import torch
    from ray import tune

    check_worker(expect)
    torch.set_num_threads(1)
    member = member_index(tune.get_context().get_trial_name())
    cfg = member_config(args, seed, member, {n: float(config["weights"][n]) for n in _names(args)})
    checkpoint = tune.get_checkpoint()
    with checkpoint.as_directory() if checkpoint is not None else contextlib.nullcontext() as d:
        trainer, history, donor = open_member(cfg, member, d)
    k = args["interval_epochs"]
    while trainer.epoch < cfg.n_epochs:
        start = {"env_steps": trainer.log.env_steps, "state": state_digest(trainer.learner.state_dict())}
        end = min(cfg.n_epochs, (trainer.epoch // k + 1) * k)
        rows = []
        while trainer.epoch < end:
            rows.append(trainer.run_epoch())
        history += rows
        report = {
            "member": member,
            "env_steps": trainer.log.env_steps,
            "score": _score(rows[-1]),
            "weights": dict(cfg.init_weights),
            "donor": donor,
            "start": start,
            "end_state": state_digest(trainer.learner.state_dict()),
            "epochs": curve_rows(rows),
        }
        if trainer.epoch >= cfg.n_epochs and cfg.eval_episodes > 0:
            report["eval_success"] = trainer.evaluate()
        with tempfile.TemporaryDirectory(prefix="morse-pbt-") as tmp:
            save_member(tmp, trainer, cfg, member, history)
            tune.report(report, checkpoint=tune.Checkpoint.from_directory(tmp))
        donor = None
    trainer.runner.close()


def member_index(trial_name: str) -> int:
    """``"member3"`` -> 3 (trials are named by :func:`_trial_name`)."""
    return int(trial_name.removeprefix("member"))


def _trial_name(trial: Any) -> str:
    """A trial's name and folder: ``member<i>``, from its initial config (PBT's exploit later replaces a
    trial's config with the donor's, ``lineage`` included; the name stays)."""
    return f"member{trial.config['lineage']}"
