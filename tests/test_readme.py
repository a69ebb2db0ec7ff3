"""The README's task example runs as written (with a tiny budget)."""

from __future__ import annotations

import re
from pathlib import Path


def test_readme_task_example_runs(tmp_path, monkeypatch):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"## Declaring a task\n\n```python\n(.*?)```", text, re.S).group(1)
    assert "total_steps=1_000_000" in block
    code = block.replace("total_steps=1_000_000", "total_steps=32 * 512").replace(
        '"runs/hopper"', repr(str(tmp_path))
    )
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert set(result.weights) == {"task", "forward", "ctrl", "alive"}
    assert 0.0 <= result.success_rate <= 1.0
