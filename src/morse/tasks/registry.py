"""Tasks by name, from a user file or from a package: ``"cartpole-mo"``, ``"path/to/file.py:function"`` or
``"prefix:rest"`` (e.g. ``"mjlab:Mjlab-Velocity-Flat-Unitree-Go1"``)."""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

from morse.tasks.task import Task, TaskError

#: Tasks the user registered (:func:`register`), by name.
_REGISTRY: dict[str, Callable[..., Task]] = {}

#: The shipped tasks as entry points ``(module, factory, fixed kwargs)``, imported on first use: the env
#: modules build on :class:`Task` and never import this registry (the layering stays one-way), and a
#: task whose extra is missing fails with its name and the extra rather than vanishing from the list.
_BUILTIN: dict[str, tuple[str, str, dict[str, Any], str | None]] = {
    "cartpole-mo": ("morse.envs.cartpole_mo", "cartpole_mo_task", {}, None),
    "pendulum-mo": ("morse.envs.classic_control", "pendulum_task", {}, None),
    "cartpole-balance": ("morse.envs.classic_control", "cartpole_balance_task", {}, None),
    "hopper": ("morse.envs.mujoco_tasks", "mujoco_task", {"name": "hopper"}, "mujoco"),
    "walker2d": ("morse.envs.mujoco_tasks", "mujoco_task", {"name": "walker2d"}, "mujoco"),
    "halfcheetah": ("morse.envs.mujoco_tasks", "mujoco_task", {"name": "halfcheetah"}, "mujoco"),
    "quadcopter": ("morse.envs.quadcopter", "quadcopter_task", {}, None),
    "go1-2obj": ("morse.envs.go1_tasks", "go1_task", {"n_obj": 2}, "mujoco"),
    "go1-9obj": ("morse.envs.go1_tasks", "go1_task", {"n_obj": 9}, "mujoco"),
    "go1-13obj": ("morse.envs.go1_tasks", "go1_task", {"n_obj": 13}, "mujoco"),
    "reach": ("morse.envs.yam_tasks", "yam_task", {"task": "reach"}, "mujoco"),
    "lift": ("morse.envs.yam_tasks", "yam_task", {"task": "lift"}, "mujoco"),
}


#: Entry-point group of task-spec prefixes: ``"prefix:rest"`` resolves to ``factory(rest, **kwargs)``, the
#: entry point named ``prefix``. morse-rl declares its own in pyproject.toml (``mjlab``), so this layer names
#: no module above it, and another package can add a prefix of its own.
PREFIX_GROUP = "morse.task_prefixes"


def prefixes() -> dict[str, importlib.metadata.EntryPoint]:
    """The installed task-spec prefixes (:data:`PREFIX_GROUP`), by name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=PREFIX_GROUP)}


def _prefix_task(prefix: str, rest: str, kwargs: dict[str, Any]) -> Task:
    """``factory(rest, **kwargs)`` of the prefix's entry point.

    Raises:
        TaskError: The entry point's module or its library is not installed (names both).
    """
    try:
        factory = prefixes()[prefix].load()
    except ImportError as exc:
        raise TaskError(f"task spec {prefix + ':' + rest!r}: {exc}") from exc
    return factory(rest, **kwargs)


def register(name: str, factory: Callable[..., Task]) -> None:
    """Register ``factory(**kwargs) -> Task`` under ``name`` (shadows a shipped task of that name)."""
    _REGISTRY[name] = factory


def registered() -> list[str]:
    """Names of the shipped and the registered tasks."""
    return sorted({*_BUILTIN, *_REGISTRY})


def _builtin_factory(name: str) -> Callable[..., Task]:
    """The shipped task's factory, its module imported now.

    Raises:
        TaskError: The module's extra is not installed (names the task, the missing module and the extra).
    """
    module, attr, fixed, extra = _BUILTIN[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if extra is None or exc.name is None or exc.name.startswith("morse"):
            raise
        raise TaskError(
            f"task {name!r} needs the {extra!r} extra (missing module {exc.name!r}): "
            f"pip install 'morse-rl[{extra}]'"
        ) from exc
    factory = getattr(mod, attr)
    return functools.partial(factory, **fixed) if fixed else factory


def _file_spec(spec: str) -> tuple[Path, str] | None:
    """``(file, function)`` of a ``file.py:function`` spec, else None."""
    if ":" in spec and spec.split(":", 1)[0].endswith(".py"):
        path, fn_name = spec.split(":", 1)
        return Path(path), fn_name
    return None


def portable_spec(spec: str) -> str:
    """``spec`` as a run's ``config.json`` keeps it, so that ``--resume`` and ``morse export`` rebuild the
    task from any working directory: a ``file.py:function`` spec whose file exists gets the file's absolute
    path; every other spec is returned unchanged."""
    parsed = _file_spec(spec)
    if parsed is None or not parsed[0].is_file():
        return spec
    return f"{parsed[0].resolve()}:{parsed[1]}"


def make_task(spec: str | Task, **kwargs: Any) -> Task:
    """Resolve a task.

    Args:
        spec: A :class:`Task`, a registered name, ``file.py:function`` where ``function(**kwargs)``
            returns a Task, or ``prefix:rest`` for an installed prefix (:func:`prefixes`).
        kwargs: Passed to the factory (e.g. ``level="hard"``).

    Raises:
        TaskError: Unknown name (the message lists the registered ones), missing file or function, or a
            factory that does not return a Task.
    """
    if isinstance(spec, Task):
        return spec
    if spec in _REGISTRY:
        task = _REGISTRY[spec](**kwargs)
    elif spec in _BUILTIN:
        task = _builtin_factory(spec)(**kwargs)
    elif (parsed := _file_spec(spec)) is not None:
        file, fn_name = parsed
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
    elif ":" in spec and spec.split(":", 1)[0] in prefixes():
        task = _prefix_task(*spec.split(":", 1), kwargs)
    else:
        extra = "".join(f", '{p}:...'" for p in sorted(prefixes()))
        raise TaskError(
            f"unknown task {spec!r}; registered: {', '.join(registered())}, or give 'file.py:function'{extra}"
        )
    if not isinstance(task, Task):
        raise TaskError(f"task spec {spec!r} returned {type(task).__name__}, not a morse.Task")
    return task
