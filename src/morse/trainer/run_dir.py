"""The run directory: ``config.json``, ``metrics.jsonl``, ``checkpoint.pt``, ``summary.json``, TensorBoard.

Every file is written atomically (temporary file + rename), so a run killed at any moment leaves the last
complete checkpoint and metrics that match it; ``--resume`` truncates ``metrics.jsonl`` back to that
checkpoint before continuing.

``config.json`` holds the :class:`~morse.trainer.config.TrainConfig` fields and the run's provenance
(:data:`PROVENANCE`: ``commit``, ``code_hash``, ``versions``); :meth:`RunDir.read_config` returns the former,
:meth:`RunDir.read_provenance` the latter.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from morse.utils.io import atomic_write_bytes, atomic_write_json, read_json

#: Keys of ``config.json`` (and ``summary.json``) that record which code made the run, not what it does.
PROVENANCE = ("commit", "code_hash", "versions")


class RunDir:
    """Files of one training run.

    Args:
        path: The directory (created if missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)

    config_file = property(lambda self: self.path / "config.json")
    metrics_file = property(lambda self: self.path / "metrics.jsonl")
    checkpoint_file = property(lambda self: self.path / "checkpoint.pt")
    summary_file = property(lambda self: self.path / "summary.json")

    def write_config(self, config: dict[str, Any]) -> None:
        atomic_write_json(self.config_file, config)

    def _read_config_file(self) -> dict[str, Any]:
        if not self.config_file.is_file():
            raise FileNotFoundError(f"{self.path} is not a run directory: {self.config_file.name} is missing")
        return read_json(self.config_file)

    def read_config(self) -> dict[str, Any]:
        """The TrainConfig fields of ``config.json`` (its :data:`PROVENANCE` keys left out)."""
        return {k: v for k, v in self._read_config_file().items() if k not in PROVENANCE}

    def read_provenance(self) -> dict[str, Any]:
        """The :data:`PROVENANCE` keys of ``config.json`` that it has (none in runs made before them)."""
        return {k: v for k, v in self._read_config_file().items() if k in PROVENANCE}

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics_file.is_file():
            return []
        rows = []
        for n, line in enumerate(self.metrics_file.read_text().splitlines(), 1):
            if line.strip():
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise ValueError(f"{self.metrics_file}: line {n} is not valid JSON") from exc
        return rows

    def write_metrics(self, rows: list[dict[str, Any]]) -> None:
        """Rewrite the whole metrics file (atomic); used at checkpoints and on resume."""
        atomic_write_bytes(self.metrics_file, "".join(json.dumps(r) + "\n" for r in rows).encode())

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        import torch  # here, not at the top: reading a run's metrics (``morse plot``) needs no torch

        buf = io.BytesIO()
        torch.save(state, buf)
        atomic_write_bytes(self.checkpoint_file, buf.getvalue())

    def load_checkpoint(self) -> dict[str, Any] | None:
        if not self.checkpoint_file.is_file():
            return None
        import torch

        try:
            return torch.load(self.checkpoint_file, weights_only=False)
        except Exception as exc:
            raise ValueError(f"{self.checkpoint_file} is unreadable: {exc}") from exc

    def write_summary(self, summary: dict[str, Any]) -> None:
        atomic_write_json(self.summary_file, summary)
