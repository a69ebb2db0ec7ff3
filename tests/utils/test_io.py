"""Results files: the commit (dirty only when code, not results, changed); JSON compact or indented."""

from __future__ import annotations

import json
import subprocess

from morse.utils.io import atomic_write_json, git_commit


def _git(root, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout


def test_dirty_means_code_changed_not_results(tmp_path):
    _git(tmp_path, "init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "r.json").write_text("{}")
    (tmp_path / "a.py").write_text("x = 1\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "init")
    sha = _git(tmp_path, "rev-parse", "HEAD").strip()
    assert git_commit(root=tmp_path) == sha
    (tmp_path / "results" / "r.json").write_text('{"new": 1}')  # an experiment wrote its results
    assert git_commit(root=tmp_path) == sha
    (tmp_path / "a.py").write_text("x = 2\n")
    assert git_commit(root=tmp_path) == sha + "-dirty"


def test_outside_a_checkout_gives_the_default(tmp_path):
    assert git_commit("n/a", root=tmp_path) == "n/a"


def test_compact_json_is_one_line_without_separator_spaces(tmp_path):
    obj = {"runs": [{"curve": [[1200, 0.5, None]], "key": "a/b"}]}
    atomic_write_json(tmp_path / "c.json", obj, indent=None)
    text = (tmp_path / "c.json").read_text()
    assert text == '{"runs":[{"curve":[[1200,0.5,null]],"key":"a/b"}]}\n' and json.loads(text) == obj
    atomic_write_json(tmp_path / "i.json", obj)
    assert (
        json.loads((tmp_path / "i.json").read_text()) == obj and "\n  " in (tmp_path / "i.json").read_text()
    )
