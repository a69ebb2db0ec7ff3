"""Tasks by name, or from a user file: ``"cartpole-mo"`` or ``"path/to/file.py:function"``."""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

from morse.tasks.task import Task, TaskError

_REGISTRY: dict[str, Callable[..., Task]] = {}


def register(name: str, factory: Callable[..., Task]) -> None:
    """Register ``factory(**kwargs) -> Task`` under ``name``."""
    _REGISTRY[name] = factory


def registered() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def _load_builtin() -> None:
    if "cartpole-mo" not in _REGISTRY:
        from morse.envs.cartpole_mo import cartpole_mo_task

        register("cartpole-mo", cartpole_mo_task)
    importlib.import_module("morse.envs.classic_control")  # registers pendulum-mo, cartpole-balance
    try:  # MuJoCo tasks register themselves when their module is present
        importlib.import_module("morse.envs.mujoco_tasks")
    except ModuleNotFoundError:
        pass


def make_task(spec: str | Task, **kwargs: Any) -> Task:
    """Resolve a task.

    Args:
        spec: A :class:`Task`, a registered name, or ``file.py:function`` where ``function(**kwargs)``
            returns a Task.
        kwargs: Passed to the factory (e.g. ``level="hard"``).

    Raises:
        TaskError: Unknown name (the message lists the registered ones), missing file or function, or a
            factory that does not return a Task.
    """
    if isinstance(spec, Task):
        return spec
    _load_builtin()
    if spec in _REGISTRY:
        task = _REGISTRY[spec](**kwargs)
    elif ":" in spec and spec.split(":", 1)[0].endswith(".py"):
        path, fn_name = spec.split(":", 1)
        file = Path(path)
        if not file.is_file():
            raise TaskError(f"task file {file} does not exist")
        mod_spec = importlib.util.spec_from_file_location(f"morse_user_task_{file.stem}", file)
        module = importlib.util.module_from_spec(mod_spec)
        try:
            mod_spec.loader.exec_module(module)
        except Exception as exc:
            raise TaskError(f"task file {file} failed to import: {type(exc).__name__}: {exc}") from exc
        factory = getattr(module, fn_name, None)
        if not callable(factory):
            raise TaskError(f"task file {file} has no function {fn_name!r}")
        task = factory(**kwargs)
    else:
        raise TaskError(
            f"unknown task {spec!r}; registered: {', '.join(sorted(_REGISTRY))}, or give 'file.py:function'"
        )
    if not isinstance(task, Task):
        raise TaskError(f"task spec {spec!r} returned {type(task).__name__}, not a morse.Task")
    return task
