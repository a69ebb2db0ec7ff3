"""Stepping N environments: all in this process, the second half in a worker process on another core, or
inside Gymnasium's vector envs.

:class:`LocalEnvs` steps every env in turn. :class:`SplitEnvs` forks one worker that owns envs
``[n_local, N)``: at each step the worker's actions go out first, this process steps its own envs while the
worker steps the others, then the worker's results come back. Each env sees exactly the same calls in the
same order either way, so a run gives the same numbers with or without the worker; only wall time
changes (the worker needs a free core: on this 2-core machine it pays off for a single run, not when two
runs already share the cores). :class:`GymVectorEnvs` runs the same envs in Gymnasium's ``SyncVectorEnv``
or ``AsyncVectorEnv`` (``env_backend="gym-sync"`` / ``"gym-async"``), for envs that want them.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np

from morse.envs.batched_mujoco import StepResult, batched_or_none
from morse.inner.env_state import get_env_state, set_env_state
from morse.tasks.task import TaskError


def time_limit(env: gym.Env) -> int | None:
    """The episode limit of ``env``: its ``TimeLimit``'s, else its spec's ``max_episode_steps`` (or None)."""
    e = env
    while isinstance(e, gym.Wrapper):
        if type(e).__name__ == "TimeLimit":
            return int(e._max_episode_steps)
        e = e.env
    spec = getattr(env, "spec", None)
    return None if spec is None or spec.max_episode_steps is None else int(spec.max_episode_steps)


def _step_all(envs: Sequence[gym.Env], actions: Sequence[Any], first: int, name: str) -> list[StepResult]:
    """Step each env; an exception becomes a TaskError naming the task and the env's global index."""
    out = []
    for j, (env, a) in enumerate(zip(envs, actions, strict=True)):
        try:
            out.append(env.step(a))
        except Exception as exc:
            raise TaskError(
                f"task {name!r}: env {first + j}: step raised {type(exc).__name__}: {exc}"
            ) from exc
    return out


class LocalEnvs:
    """Every env in this process.

    Gymnasium's v5 Hopper / Walker2d / HalfCheetah are stepped together by
    :class:`morse.envs.batched_mujoco.BatchedLocomotion` (bit-identical results, less Python per step)
    unless ``batch=False``; any other env is stepped one by one.

    Args:
        make_env: Builds one env.
        n_envs: How many.
        name: Task name, for error messages.
        batch: Allow the batched MuJoCo path where it applies.
        first: Global index of env 0 (a worker's share of a split set), for error messages.
    """

    def __init__(
        self, make_env: Callable[[], gym.Env], n_envs: int, name: str, batch: bool = True, first: int = 0
    ) -> None:
        self.name, self.first = name, first
        try:
            self.envs = [make_env() for _ in range(n_envs)]
        except Exception as exc:
            raise TaskError(f"task {name!r}: make_env raised {type(exc).__name__}: {exc}") from exc
        self.n_envs = n_envs
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        self.batched = batched_or_none(self.envs) if batch else None
        self.max_episode_steps = time_limit(self.envs[0])

    def step(self, actions: Sequence[Any]) -> list[StepResult]:
        """``env_i.step(actions[i])`` for every env, in index order."""
        if self.batched is None:
            return _step_all(self.envs, actions, self.first, self.name)
        try:
            return self.batched.step(np.asarray(actions))
        except Exception as exc:
            last = self.first + len(self.envs) - 1
            raise TaskError(
                f"task {self.name!r}: batched step of envs {self.first}..{last} raised "
                f"{type(exc).__name__}: {exc}"
            ) from exc

    def reset(self, i: int, seed: int | None = None) -> tuple[Any, dict]:
        if self.batched is not None:
            return self.batched.reset(i, seed)
        return self.envs[i].reset(seed=seed)

    def get_state(self, i: int) -> dict[str, Any] | None:
        """Env ``i``'s mid-episode state (:func:`morse.inner.env_state.get_env_state`), None if unsavable."""
        state = get_env_state(self.envs[i])
        if state is not None and self.batched is not None:
            state["batched_elapsed"] = int(self.batched.elapsed[i])
        return state

    def set_state(self, i: int, state: dict[str, Any]) -> None:
        """Restore env ``i`` from :meth:`get_state` (replacing the env object where it was pickled)."""
        env = set_env_state(self.envs[i], state)
        if env is not self.envs[i]:
            self.envs[i].close()
            self.envs[i] = env
        if self.batched is not None:
            self.batched.elapsed[i] = state["batched_elapsed"]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _worker(conn: Connection, make_env: Callable[[], gym.Env], n_envs: int, first: int, name: str) -> None:
    """Serve ``step`` / ``reset`` / ``close`` for envs ``[first, first + n_envs)``; errors are sent back."""
    envs: LocalEnvs | None = None
    try:
        envs = LocalEnvs(make_env, n_envs, name, first=first)
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            try:
                if cmd == "step":
                    conn.send(("ok", envs.step(arg)))
                elif cmd == "reset":
                    j, seed = arg
                    conn.send(("ok", envs.reset(j, seed)))
                elif cmd == "get_state":
                    conn.send(("ok", envs.get_state(arg)))
                elif cmd == "set_state":
                    conn.send(("ok", envs.set_state(*arg)))
                else:
                    break
            except TaskError as exc:
                conn.send(("error", str(exc)))
            except Exception as exc:
                conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"))
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"))
    finally:
        if envs is not None:
            envs.close()
        conn.close()


class SplitEnvs(LocalEnvs):
    """Envs ``[0, n_local)`` here, ``[n_local, N)`` in one forked worker process, stepped concurrently.

    Args:
        make_env: Builds one env (called in both processes; with ``fork`` it need not be picklable).
        n_envs: How many in all (>= 2).
        name: Task name, for error messages.

    Raises:
        ValueError: Fewer than 2 envs, or no ``fork`` start method on this platform.
    """

    def __init__(self, make_env: Callable[[], gym.Env], n_envs: int, name: str) -> None:
        if n_envs < 2:
            raise ValueError(f"env_workers=1 needs n_envs >= 2, got {n_envs}")
        if "fork" not in mp.get_all_start_methods():
            raise ValueError("env_workers=1 needs the 'fork' start method (Linux); use env_workers=0")
        self.n_local = n_envs // 2
        super().__init__(make_env, self.n_local, name)
        self.n_envs = n_envs
        self._conn, child = mp.get_context("fork").Pipe()
        self._proc = mp.get_context("fork").Process(
            target=_worker, args=(child, make_env, n_envs - self.n_local, self.n_local, name), daemon=True
        )
        self._proc.start()
        child.close()
        self._recv("starting")

    def _recv(self, what: str) -> Any:
        try:
            status, payload = self._conn.recv()
        except EOFError as exc:
            raise TaskError(f"task {self.name!r}: the env worker process died while {what}") from exc
        if status == "error":
            raise TaskError(f"task {self.name!r}: env worker failed while {what}: {payload}")
        return payload

    def step(self, actions: Sequence[Any]) -> list[StepResult]:
        self._conn.send(("step", np.asarray(actions[self.n_local :])))
        try:
            local = super().step(actions[: self.n_local])
        except TaskError:
            self._conn.recv()  # the worker's answer to this step: keep the pipe in step
            raise
        return local + self._recv(f"stepping envs {self.n_local}..{self.n_envs - 1}")

    def reset(self, i: int, seed: int | None = None) -> tuple[Any, dict]:
        if i < self.n_local:
            return super().reset(i, seed)
        self._conn.send(("reset", (i - self.n_local, seed)))
        return self._recv(f"resetting env {i}")

    def get_state(self, i: int) -> dict[str, Any] | None:
        if i < self.n_local:
            return super().get_state(i)
        self._conn.send(("get_state", i - self.n_local))
        return self._recv(f"saving the state of env {i}")

    def set_state(self, i: int, state: dict[str, Any]) -> None:
        if i < self.n_local:
            return super().set_state(i, state)
        self._conn.send(("set_state", (i - self.n_local, state)))
        return self._recv(f"restoring the state of env {i}")

    def close(self) -> None:
        super().close()
        if self._proc.is_alive():
            try:
                self._conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
        self._conn.close()


def _info_at(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s own info dict out of a vector env's batched infos (``key`` arrays with ``_key`` masks)."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _info_at(value, i)
        elif (mask := infos.get(f"_{key}")) is None or mask[i]:
            v = value[i]
            out[key] = v.item() if isinstance(v, np.generic) else v
    return out


class GymVectorEnvs:
    """The envs inside Gymnasium's ``SyncVectorEnv`` (``mode="sync"``) or ``AsyncVectorEnv`` (``"async"``:
    one process per env), with autoreset disabled: the rollout resets each finished env itself, with its
    own seed, through ``reset_mask``. Each env sees the same calls as under :class:`LocalEnvs` (without the
    batched MuJoCo path), so a run gives the same numbers; only wall time changes.

    Args:
        make_env: Builds one env (with ``"async"`` and a start method other than ``fork`` it must pickle).
        n_envs: How many.
        name: Task name, for error messages.
        mode: ``"sync"`` or ``"async"``.
    """

    def __init__(self, make_env: Callable[[], gym.Env], n_envs: int, name: str, mode: str = "sync") -> None:
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

        if mode not in ("sync", "async"):
            raise ValueError(f"vector env mode must be 'sync' or 'async', got {mode!r}")
        self.name, self.n_envs, self.mode = name, n_envs, mode
        cls = SyncVectorEnv if mode == "sync" else AsyncVectorEnv
        try:
            self.venv = cls([make_env] * n_envs, autoreset_mode=AutoresetMode.DISABLED)
        except Exception as exc:
            raise TaskError(
                f"task {name!r}: building the {mode} vector env raised {type(exc).__name__}: {exc}"
            ) from exc
        self.observation_space = self.venv.single_observation_space
        self.action_space = self.venv.single_action_space
        # A masked reset needs every env to have an observation already: reset all once (seeds 0..N-1).
        # The rollout resets each env with its own seed before its first step, so this leaves no trace.
        self.venv.reset(seed=list(range(n_envs)))
        if mode == "sync":
            self.max_episode_steps = time_limit(self.venv.envs[0])
        else:
            spec = self.venv.get_attr("spec")[0]
            self.max_episode_steps = None if spec is None else spec.max_episode_steps

    def step(self, actions: Sequence[Any]) -> list[StepResult]:
        """Every env steps its action (one ``VectorEnv.step``)."""
        try:
            obs, rew, term, trunc, infos = self.venv.step(np.asarray(actions))
        except Exception as exc:
            raise TaskError(
                f"task {self.name!r}: {self.mode} vector env step raised {type(exc).__name__}: {exc}"
            ) from exc
        return [
            (obs[i], float(rew[i]), bool(term[i]), bool(trunc[i]), _info_at(infos, i))
            for i in range(self.n_envs)
        ]

    def reset(self, i: int, seed: int | None = None) -> tuple[Any, dict]:
        mask = np.zeros(self.n_envs, dtype=bool)
        mask[i] = True
        seeds: list[int | None] = [None] * self.n_envs
        seeds[i] = seed
        obs, infos = self.venv.reset(seed=seeds, options={"reset_mask": mask})
        return obs[i], _info_at(infos, i)

    def get_state(self, i: int) -> dict[str, Any] | None:
        """Env ``i``'s state (``sync`` only; the ``async`` envs live in their processes: None)."""
        return get_env_state(self.venv.envs[i]) if self.mode == "sync" else None

    def set_state(self, i: int, state: dict[str, Any]) -> None:
        if self.mode != "sync":
            raise ValueError("the async vector env's states cannot be restored")
        self.venv.envs[i] = set_env_state(self.venv.envs[i], state)

    def close(self) -> None:
        self.venv.close()


#: ``env_backend`` values: ours (in-process, batched MuJoCo where it applies) or Gymnasium's vector envs.
BACKENDS = ("local", "gym-sync", "gym-async")


def check_stepping(workers: int, backend: str) -> None:
    """Refuse an ``env_workers`` / ``env_backend`` pair :func:`make_envs` cannot build (names the value)."""
    if workers not in (0, 1):
        raise ValueError(f"env_workers must be 0 or 1, got {workers}")
    if backend not in BACKENDS:
        raise ValueError(f"env_backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers and backend != "local":
        raise ValueError(f"env_workers=1 splits the 'local' backend only, not env_backend={backend!r}")


def make_envs(
    make_env: Callable[[], gym.Env], n_envs: int, name: str, workers: int = 0, backend: str = "local"
) -> LocalEnvs | GymVectorEnvs:
    """:class:`LocalEnvs` (``workers = 0``), :class:`SplitEnvs` (``workers = 1``) or, with ``backend``
    ``"gym-sync"`` / ``"gym-async"``, :class:`GymVectorEnvs`."""
    check_stepping(workers, backend)
    if backend != "local":
        return GymVectorEnvs(make_env, n_envs, name, backend.removeprefix("gym-"))
    return SplitEnvs(make_env, n_envs, name) if workers else LocalEnvs(make_env, n_envs, name)
