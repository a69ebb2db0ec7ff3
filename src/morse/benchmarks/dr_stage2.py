"""One stage-2 run of ``morse experiment dr``: train, checkpoint and evaluate one seed and weight source.

A run trains SB3 PPO (:func:`morse.benchmarks.ppo_reference.sb3_ppo` with the task's PPO layout,
:func:`morse.benchmarks.parity_layout.task_layout`: the layout of ``morse bench ppo-vs-sb3 --task``) on
:class:`morse.integrations.gymnasium.ShapedReward` over the randomised env
(:func:`morse.envs.domain_randomization.with_domain_randomization`: masses, friction and damping drawn per
episode), a ``DummyVecEnv`` of ``n_envs`` envs with observation normalisation, then evaluates the
deterministic policy (observation statistics frozen) on ``--eval-episodes`` fresh episodes under
randomisation and as many on the nominal env, success by the task's criterion.

Seeds: stage-2 seed ``s`` pairs with the stage-1 run of seed ``s``; it seeds PPO, the training resets
(``s + i`` for env ``i``) and the randomisation draws (``default_rng([s, reset_seed])``). The evaluation
resets are seeded ``EVAL_SEED_BASE + EVAL_SEED_STRIDE * s + k`` for episode ``k``, distinct from every
training reset and the same for both weight sources, so Oracle and MORSE meet the same initial states and
the same drawn parameters.

Checkpoints and resume: every ``--checkpoint-every`` env steps (and at the end) a run saves SB3's model (its
policy and optimiser) and the ``VecNormalize`` statistics into a new folder of its run directory, then
``progress.json`` (the commit point: an interrupted write leaves the previous checkpoint). A restarted run
resumes from it, but the envs' states and the RNG streams cannot be restored: the rollout restarts from
fresh resets (reset seeds shifted by ``n_envs`` per resume, so the episodes are new) and the row lists
each resume under ``resumes``. A run whose checkpoint another setting made is set aside
(``<dir>.stale-<n>``) and starts afresh.
"""

from __future__ import annotations

import shutil
import time
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from morse.utils import provenance
from morse.utils.io import atomic_write_bytes, atomic_write_json, read_json

#: Evaluation reset seeds: ``EVAL_SEED_BASE + EVAL_SEED_STRIDE * seed + k`` (never a training reset seed).
EVAL_SEED_BASE = 1_000_000
EVAL_SEED_STRIDE = 10_000
RESUME_NOTE = (
    "resumed from a checkpoint: SB3 model, optimiser and VecNormalize statistics restored; env states and "
    "RNG streams cannot be, so the rollout restarted from fresh resets (reset seeds shifted by n_envs)"
)


# ------------------------------------------------------------------------------------------- evaluation
def _shaped(env: Any, task: Any, weights: Mapping[str, float]) -> Any:
    """``ShapedReward(env, task, weights)`` (one place, so the tests can see the weights it gets)."""
    from morse.integrations.gymnasium import ShapedReward

    return ShapedReward(env, task, weights)


def stage2_weights(job: dict[str, Any], task: Any) -> Mapping[str, float]:
    """The weights a job trains on: the task's oracle, or the stage-1 run's exported file."""
    if job["method"] == "Oracle":
        from morse.benchmarks.parity_layout import task_weights

        return task_weights(task)
    from morse.weights.exported import load_weights

    return load_weights(job["stage1"]["weights_file"], task)  # at() caches its network (one call per step)


def evaluate(
    act: Callable[[np.ndarray], np.ndarray],
    make_env: Callable[[], Any],
    task: Any,
    weights: Mapping[str, float],
    episodes: int,
    seed: int,
    slots: int = 32,
) -> dict[str, Any]:
    """Success and returns of ``act`` on exactly ``episodes`` fresh episodes, one per env slot per round.

    Args:
        act: ``obs [m, obs_dim] -> actions [m, act_dim]`` (deterministic, for what this reports).
        make_env: Builds one env (randomised or nominal).
        task: The task (terms and success).
        weights: The shaped reward's weights (for ``return``).
        episodes: Episodes.
        seed: Episode ``k`` is reset with seed ``seed + k``.
        slots: Envs stepped together.

    Returns:
        ``success`` (share judged successful by the task), ``return`` (mean shaped return under
        ``weights``), ``env_return`` (mean of the env's own reward), ``mean_length``, ``episodes`` and
        ``domain``: per randomised quantity the ``[min, max]`` factor drawn over the episodes (``{}``
        on the nominal env).
    """
    envs = [_shaped(make_env(), task, weights) for _ in range(max(1, min(slots, episodes)))]
    success, ret, env_ret, length = [], [], [], []
    drawn: dict[str, list[np.ndarray]] = {}
    try:
        k = 0
        while k < episodes:
            batch = envs[: min(len(envs), episodes - k)]
            obs = []
            for j, env in enumerate(batch):
                o, info = env.reset(seed=seed + k + j)
                obs.append(np.asarray(o).reshape(-1))  # as the VecEnv hands them to SB3 in training
                for q, f in info.get("domain", {}).items():
                    drawn.setdefault(q, []).append(np.asarray(f))
            r, er, n = np.zeros(len(batch)), np.zeros(len(batch)), np.zeros(len(batch), dtype=int)
            ok = [False] * len(batch)
            active = list(range(len(batch)))
            while active:
                actions = np.asarray(act(np.stack([obs[j] for j in active])))
                still = []
                for a, j in zip(actions, active, strict=True):
                    o, rew, terminated, truncated, info = batch[j].step(a)
                    r[j] += float(rew)
                    er[j] += info["morse_env_reward"]
                    n[j] += 1
                    if terminated or truncated:
                        ok[j] = bool(info["morse_success"])
                    else:
                        obs[j] = np.asarray(o).reshape(-1)
                        still.append(j)
                active = still
            success += ok
            ret += r.tolist()
            env_ret += er.tolist()
            length += n.tolist()
            k += len(batch)
    finally:
        for env in envs:
            env.close()
    return {
        "success": float(np.mean(success)),
        "return": float(np.mean(ret)),
        "env_return": float(np.mean(env_ret)),
        "mean_length": float(np.mean(length)),
        "episodes": len(success),
        "domain": {
            q: [float(np.min(np.concatenate(f))), float(np.max(np.concatenate(f)))] for q, f in drawn.items()
        },
    }


# ------------------------------------------------------------------------------------------- checkpoints
def _set_aside(run_dir: Path) -> None:
    n = 0
    while (dest := run_dir.with_name(f"{run_dir.name}.stale-{n}")).exists():
        n += 1
    run_dir.rename(dest)


def load_progress(run_dir: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The run directory's ``progress.json`` if it holds a checkpoint of these ``settings`` and this code;
    otherwise the directory is set aside (``.stale-<n>``, never deleted) and None returned."""
    file = run_dir / "progress.json"
    if not file.is_file():
        return None
    progress = read_json(file)
    same = progress.get("settings") == settings and progress.get("code_hash") == provenance.code_hash()
    if same and (run_dir / str(progress.get("checkpoint")) / "model.zip").is_file():
        return progress
    _set_aside(run_dir)
    return None


def save_checkpoint(model: Any, venv: Any, run_dir: Path, progress: dict[str, Any]) -> dict[str, Any]:
    """Model and ``VecNormalize`` statistics into ``ckpt-<steps>/``, then ``progress.json`` pointing at it
    (atomic: the commit point), then the older checkpoint folders are removed. Returns the progress."""
    import pickle

    name = f"ckpt-{int(model.num_timesteps):010d}"
    folder = run_dir / name
    folder.mkdir(parents=True, exist_ok=True)
    # The last observations are left out: a resumed run must reset its fresh envs (SB3 keeps _last_obs).
    model.save(folder / "model.zip", exclude=["_last_obs", "_last_original_obs", "_last_episode_starts"])
    if hasattr(venv, "obs_rms"):
        atomic_write_bytes(folder / "vecnormalize.pkl", pickle.dumps(venv))
    progress = {**progress, "checkpoint": name, "num_timesteps": int(model.num_timesteps)}
    atomic_write_json(run_dir / "progress.json", progress, indent=None)
    for old in run_dir.glob("ckpt-*"):
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return progress


def _callback(steps: int, every: int, save: Callable[[dict[str, Any]], None], progress: dict[str, Any]):
    """SB3 callback: training episodes (curve per rollout, the last 10 % kept) and checkpoints."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.saved_at = int(progress.get("num_timesteps", 0))
            self.rollout: list[tuple[float, bool]] = []

        def _on_rollout_start(self) -> None:  # after the previous update: a consistent point to save
            if self.num_timesteps - self.saved_at >= every:
                save(progress)
                self.saved_at = self.num_timesteps

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    ok = bool(info.get("morse_success", False))
                    self.rollout.append((float(info["episode"]["r"]), ok))
                    if self.num_timesteps > 0.9 * steps:
                        progress["tail"].append(
                            [self.num_timesteps, round(float(info["episode"]["r"]), 4), ok]
                        )
            return True

        def _on_rollout_end(self) -> None:
            if self.rollout:
                r, ok = zip(*self.rollout, strict=True)
                progress["curve"].append(
                    [self.num_timesteps, round(float(np.mean(ok)), 4), round(float(np.mean(r)), 4), len(r)]
                )
            self.rollout = []

    return Progress()


# ------------------------------------------------------------------------------------------- one run
def train(job: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """Train (or resume, or find finished) one stage-2 run; returns its final ``progress``."""
    from morse.utils.optional import require

    require("stable_baselines3", "sb3", "Stage 2 of morse experiment dr")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from morse.benchmarks.parity_layout import sb3_settings
    from morse.benchmarks.ppo_reference import sb3_ppo
    from morse.envs.domain_randomization import with_domain_randomization
    from morse.tasks.registry import make_task

    task = make_task(job["env"], level=job["level"])
    weights = stage2_weights(job, task)
    cfg, seed = job["settings"], int(job["seed"])
    layout, steps = cfg["layout"], int(cfg["steps"])
    progress = load_progress(run_dir, cfg)
    if progress is not None and progress["done"]:
        return progress
    run_dir.mkdir(parents=True, exist_ok=True)
    if progress is None:
        progress = {
            "settings": cfg,
            "code_hash": provenance.code_hash(),
            "done": False,
            "wall_s": 0.0,
            "tail": [],
            "curve": [],
            "resumes": [],
        }
    else:
        progress["resumes"].append({"at_step": progress["num_timesteps"], "note": RESUME_NOTE})
    dr_task = with_domain_randomization(task, seed, **cfg["ranges"])
    venv_seed = seed + layout["n_envs"] * len(progress["resumes"])
    venv = make_vec_env(
        lambda: _shaped(dr_task.make_env(), task, weights), n_envs=layout["n_envs"], seed=venv_seed
    )
    if progress.get("checkpoint"):
        ck = run_dir / progress["checkpoint"]
        if layout["normalize_obs"]:
            venv = VecNormalize.load(str(ck / "vecnormalize.pkl"), venv)
            venv.training = True
        model = PPO.load(ck / "model.zip", env=venv, device="cpu")
        model._last_obs = None  # fresh resets (see save_checkpoint)
        model.set_random_seed(venv_seed)
    else:
        if layout["normalize_obs"]:
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, epsilon=1e-8)
        model = sb3_ppo(venv, seed, n_steps=layout["n_steps"], **sb3_settings(layout))
    t0, wall0 = time.perf_counter(), float(progress["wall_s"])

    def save(p: dict[str, Any]) -> None:
        p.update(save_checkpoint(model, venv, run_dir, {**p, "wall_s": wall0 + time.perf_counter() - t0}))

    cb = _callback(steps, int(job["checkpoint_every"]), save, progress)
    try:
        model.learn(total_timesteps=steps - model.num_timesteps, callback=cb, reset_num_timesteps=False)
        progress["done"] = True
        save(progress)
    finally:
        venv.close()
    return progress


def _load_policy(run_dir: Path, progress: dict[str, Any], normalize_obs: bool) -> Callable:
    """The deterministic policy of a run's last checkpoint, observation statistics frozen."""
    import pickle

    from stable_baselines3 import PPO

    ck = run_dir / progress["checkpoint"]
    model = PPO.load(ck / "model.zip", device="cpu")
    norm = pickle.loads((ck / "vecnormalize.pkl").read_bytes()) if normalize_obs else None

    def act(obs: np.ndarray) -> np.ndarray:
        o = norm.normalize_obs(obs) if norm is not None else obs  # frozen: normalize_obs never updates
        return model.predict(o, deterministic=True)[0]

    return act


def run_stage2(job: dict[str, Any]) -> dict[str, Any]:
    """One stage-2 run and its two evaluations; its row (a crash is returned as an ``error`` row)."""
    import torch

    torch.set_num_threads(1)
    run_dir = Path(job["run_dir"])
    try:
        from morse.envs.domain_randomization import with_domain_randomization
        from morse.tasks.registry import make_task

        t0 = time.perf_counter()
        progress = train(job, run_dir)
        task = make_task(job["env"], level=job["level"])
        weights = stage2_weights(job, task)
        cfg, seed = job["settings"], int(job["seed"])
        act = _load_policy(run_dir, progress, cfg["layout"]["normalize_obs"])
        dr_task = with_domain_randomization(task, seed, **cfg["ranges"])
        ev = {
            where: evaluate(
                act,
                make_env,
                task,
                weights,
                cfg["eval_episodes"],
                EVAL_SEED_BASE + EVAL_SEED_STRIDE * seed,
                cfg["layout"]["n_envs"],
            )
            for where, make_env in (("dr", dr_task.make_env), ("nominal", task.make_env))
        }
    except Exception as exc:  # recorded, never fatal to the experiment
        return _error_row(job, f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=8))
    tail = progress["tail"]
    return {
        **_row_head(job),
        "success_dr": ev["dr"]["success"],
        "success_nominal": ev["nominal"]["success"],
        "eval": ev,
        "final_return": float(np.mean([t[1] for t in tail])) if tail else None,
        "final_train_success": float(np.mean([t[2] for t in tail])) if tail else None,
        "env_steps": int(progress["num_timesteps"]),
        "train_wall_s": float(progress["wall_s"]),
        "wall_s": time.perf_counter() - t0,
        "resumes": progress["resumes"],
        "curve": progress["curve"],
        "run_dir": str(run_dir),
        "weights": {k: float(v) for k, v in weights.items()},
        "state_dependent": bool(getattr(weights, "state_dependent", False)),
        "settings": job["settings"],
        **provenance.current(),
        "versions": provenance.package_versions(),
    }


def _row_head(job: dict[str, Any]) -> dict[str, Any]:
    return {
        "key": job["key"],
        "env": job["env"],
        "level": job["level"],
        "method": job["method"],
        "seed": job["seed"],
        "stage1": job["stage1"],
        "command": job["command"],
    }


def _error_row(job: dict[str, Any], error: str, tb: str) -> dict[str, Any]:
    return {**_row_head(job), "error": error, "traceback": tb}
