"""Exported reward weights: the file ``morse export`` writes and :func:`load_weights` reads.

Stage 2 of the paper's two-stage pipeline (App. "Applying MORSE to real-world robotic training") trains the
final policy elsewhere on the weights stage 1 found. The file is JSON (readable without torch or morse, and
diffable): the weight names and constant weights ``c``, the task's bounds, where they came from and, for
state-dependent weights, the ``delta_psi`` network with the observation normalisation it was trained on::

    {"format": "morse-weights", "version": 1, "task": "cartpole-mo", "names": ["task", ...],
     "weights": {"task": 0.41, ...}, "bounds": [0.0, 1.0], "which": "final", "source": {...},
     "network": null | {"hidden": 32, "obs_dim": 4, "state_dict": {"0.weight": [[...]], ...},
                        "form": "additive" | "relative",
                        "obs_norm": null | {"mean": [...], "var": [...], "clip": 10.0, "eps": 1e-8}}}

:class:`ExportedWeights` is a read-only mapping name -> constant weight, so it is what
:class:`morse.ShapedReward` takes (``ShapedReward(env, task, morse.load_weights(path))``); ShapedReward
applies the constant weights ``c``. :meth:`ExportedWeights.at` gives the state-dependent
``w(s) = clip(c + delta_psi(norm(s)), lo, hi)`` (``form`` relative: ``c * exp(delta_psi(norm(s)))``, a file
without ``form`` is additive) as the trainer computed it, for a learner that wants it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from morse.utils.io import atomic_write_json, read_json
from morse.weights.weights import RewardWeights

FORMAT = "morse-weights"
VERSION = 1
_NORM_KEYS = ("mean", "var", "clip", "eps")
_FORMS = ("additive", "relative")


class NamedTask(Protocol):
    """What :meth:`ExportedWeights.check` reads of a :class:`morse.Task` (this layer sits below tasks/)."""

    name: str

    @property
    def weight_names(self) -> Sequence[str]: ...


@dataclass(frozen=True, eq=False)
class ExportedWeights(Mapping[str, float]):
    """Reward weights exported from a run: a mapping name -> constant weight, plus where they came from.

    Attributes:
        task: Name of the task they were learned on.
        names: Weight names in storage order (``"task"`` then the term names), ``[K]``.
        constant: Constant weights ``c``, ``[K]``.
        bounds: The task's ``(lo, hi)`` box (``w(s)`` is clipped to it).
        which: ``"final"`` (the run's final point), ``"best"`` (the explorer's best point) or
            ``"checkpoint"`` (the last checkpoint of an unfinished run).
        source: Provenance: run directory, method, seed, epoch, env steps, success rate, commit, code hash.
        network: ``None`` for constant weights, else ``{"hidden", "obs_dim", "state_dict", "form",
            "obs_norm"}``
            (``state_dict`` of ``delta_psi`` as nested lists; ``obs_norm`` the frozen normalisation of the
            observations it reads, or None).
    """

    task: str
    names: tuple[str, ...]
    constant: np.ndarray
    bounds: tuple[float, float]
    which: str = "final"
    source: dict[str, Any] = field(default_factory=dict)
    network: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if len(self.names) != len(self.constant):
            raise ValueError(f"exported weights: {len(self.names)} names but {len(self.constant)} values")

    def __getitem__(self, name: str) -> float:
        try:
            return float(self.constant[self.names.index(name)])
        except ValueError:
            raise KeyError(name) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        w = ", ".join(f"{n}={v:+.4f}" for n, v in self.items())
        return f"ExportedWeights({self.task!r}, {self.which}, {w}, state_dependent={self.state_dependent})"

    @property
    def state_dependent(self) -> bool:
        return self.network is not None

    def check(self, task: NamedTask) -> None:
        """Refuse a task whose weight names differ from these (another task, or terms renamed).

        Raises:
            ValueError: Naming both lists.
        """
        if list(self.names) != list(task.weight_names):
            raise ValueError(
                f"weights exported from task {self.task!r} have names {list(self.names)}; task {task.name!r} "
                f"has {task.weight_names}"
            )

    def module(self) -> RewardWeights:
        """The weights as the trainer's :class:`~morse.weights.weights.RewardWeights` (eval mode)."""
        net = self.network
        w = RewardWeights(
            self.constant,
            self.bounds,
            obs_dim=0 if net is None else int(net["obs_dim"]),
            state_dependent=net is not None,
            hidden=32 if net is None else int(net["hidden"]),
            relative=net is not None and net.get("form", "additive") == "relative",
        )
        if net is not None:
            state = {
                f"delta.{k}": torch.as_tensor(np.asarray(v, dtype=np.float32))
                for k, v in net["state_dict"].items()
            }
            w.load_state_dict({"coef": torch.as_tensor(self.constant, dtype=torch.float32), **state})
        return w.eval()

    def at(self, obs: np.ndarray) -> np.ndarray:
        """``w(s)`` at raw (flattened) observations.

        Args:
            obs: Observations, ``[..., obs_dim]`` (as the env returns them, flattened).

        Returns:
            Weights ``[..., K]``: the constant ``c`` everywhere for constant weights.
        """
        x = np.asarray(obs, dtype=np.float32)
        if self.network is None:
            return np.broadcast_to(self.constant, (*x.shape[:-1], len(self.names))).copy()
        module, norm = self._frozen()
        if norm is not None:  # as morse.inner.normalize.RunningNorm, statistics frozen
            mean, std, clip = norm
            x = np.clip((x - mean) / std, -clip, clip).astype(np.float32)
        with torch.no_grad():
            return module(torch.as_tensor(x)).double().numpy()

    def _frozen(self) -> tuple[RewardWeights, tuple[np.ndarray, np.ndarray, float] | None]:
        """The network and its observation normalisation ``(mean, std, clip)``, built once (``at`` runs at
        every env step of a :class:`~morse.integrations.gymnasium.ShapedReward`)."""
        cached = self.__dict__.get("_frozen_cache")
        if cached is None:
            norm = self.network.get("obs_norm")
            stats = None
            if norm is not None:
                mean, var = np.asarray(norm["mean"]), np.asarray(norm["var"])
                stats = (mean, np.sqrt(var + norm["eps"]), norm["clip"])
            cached = (self.module(), stats)
            object.__setattr__(self, "_frozen_cache", cached)  # a cache: the weights stay frozen
        return cached

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "task": self.task,
            "names": list(self.names),
            "weights": {n: float(v) for n, v in zip(self.names, self.constant, strict=True)},
            "bounds": [float(self.bounds[0]), float(self.bounds[1])],
            "which": self.which,
            "source": self.source,
            "network": self.network,
        }


def network_dict(weights: RewardWeights, obs_norm: Mapping[str, Any] | None, clip: float, eps: float) -> dict:
    """The ``network`` entry of a state-dependent :class:`RewardWeights` (JSON-ready).

    Args:
        weights: State-dependent weights (``weights.delta`` is not None).
        obs_norm: :meth:`morse.inner.normalize.RunningNorm.state_dict` of the learner's observation
            normalisation at the same point, or None (the learner acts on raw observations).
        clip: The normalisation's clip range.
        eps: Its variance floor.
    """
    if weights.delta is None:
        raise ValueError("network_dict: the weights are constant (no delta_psi network)")
    first = weights.delta[0]
    return {
        "hidden": int(first.out_features),
        "obs_dim": int(first.in_features),
        "state_dict": {k: v.detach().double().tolist() for k, v in weights.delta.state_dict().items()},
        "form": "relative" if weights.relative else "additive",
        "obs_norm": None
        if obs_norm is None
        else {
            "mean": np.asarray(obs_norm["mean"], dtype=np.float64).tolist(),
            "var": np.asarray(obs_norm["var"], dtype=np.float64).tolist(),
            "clip": float(clip),
            "eps": float(eps),
        },
    }


def save_weights(path: str | Path, weights: ExportedWeights) -> Path:
    """Write ``weights`` to ``path`` as JSON, atomically (temporary file + rename); returns the path."""
    path = Path(path)
    atomic_write_json(path, weights.to_dict())
    return path


def load_weights(path: str | Path, task: NamedTask | None = None) -> ExportedWeights:
    """Read a file written by ``morse export``.

    Args:
        path: The JSON file.
        task: When given, the weight names must be the task's (:meth:`ExportedWeights.check`).

    Raises:
        FileNotFoundError: No such file (naming it).
        ValueError: Not JSON, not a morse weights file, a newer format version, or a malformed entry
            (each naming the file).
            Also when the names differ from ``task``'s.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} does not exist")
    data = read_json(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(
            f'{path} is not a morse weights file (no "format": "{FORMAT}"); make one with morse export'
        )
    if int(data.get("version", 0)) > VERSION:
        raise ValueError(
            f"{path} has format version {data['version']}; this morse reads up to {VERSION}: upgrade"
        )
    try:
        names = tuple(str(n) for n in data["names"])
        values = np.array([float(data["weights"][n]) for n in names])
        lo, hi = (float(b) for b in data["bounds"])
        out = ExportedWeights(
            str(data["task"]),
            names,
            values,
            (lo, hi),
            str(data.get("which", "final")),
            dict(data.get("source") or {}),
            data.get("network"),
        )
        if out.network is not None:
            if set(out.network.get("obs_norm") or {}) not in (set(), set(_NORM_KEYS)):
                raise KeyError("network.obs_norm")
            if out.network.get("form", "additive") not in _FORMS:
                raise ValueError(f"network.form {out.network['form']!r} is not one of {', '.join(_FORMS)}")
            out.module()  # the network's shapes must fit its obs_dim and hidden
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{path} is a malformed morse weights file: {type(exc).__name__}: {exc}") from exc
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{path}: non-finite weights {dict(zip(names, values.tolist(), strict=True))}")
    if task is not None:
        out.check(task)
    return out
