"""Provenance: the package code hash, the versions that shape numbers, the rule for the rows of one table."""

from __future__ import annotations

import shutil

import pytest

from morse.utils import provenance
from morse.utils.provenance import check_rows, code_hash, describe, package_root, package_versions


def _tree(tmp_path, name="pkg"):
    root = tmp_path / name
    (root / "sub").mkdir(parents=True)
    (root / "__init__.py").write_text("x = 1\n")
    (root / "sub" / "mod.py").write_text("def f():\n    return 2\n")
    return root


def test_code_hash_is_stable_and_follows_the_source(tmp_path):
    assert code_hash() == code_hash() and len(code_hash()) == 12
    assert code_hash(package_root()) == code_hash()  # the cached default is the package's own hash
    a = _tree(tmp_path, "a")
    b = shutil.copytree(a, tmp_path / "elsewhere" / "b")
    assert code_hash(a) == code_hash(b)  # where the package is installed does not matter
    (b / "__pycache__").mkdir()
    (b / "__pycache__" / "mod.cpython-312.pyc").write_bytes(b"\0\1")
    (b / "notes.txt").write_text("not code")
    assert code_hash(b) == code_hash(a)  # only *.py is code
    (b / "sub" / "mod.py").write_text("def f():\n    return 3\n")
    assert code_hash(b) != code_hash(a)
    shutil.copy(b / "sub" / "mod.py", a / "sub" / "mod.py")
    assert code_hash(b) == code_hash(a)
    (a / "sub" / "mod.py").rename(a / "sub" / "other.py")  # same contents, another path
    assert code_hash(b) != code_hash(a)
    with pytest.raises(FileNotFoundError, match="nope is not a directory"):
        code_hash(tmp_path / "nope")


def test_package_versions_name_what_is_installed(monkeypatch):
    monkeypatch.setattr(provenance, "VERSIONED", ("numpy", "no-such-distribution-xyz"))
    v = package_versions()
    assert v["python"] and v["numpy"] and v["no-such-distribution-xyz"] is None
    assert set(provenance.VERSIONED) | {"python"} == set(v)


def _r(key, commit=None, h=None):
    row = {"key": key}
    if commit is not None:
        row["commit"] = commit
    if h is not None:
        row["code_hash"] = h
    return row


def test_one_code_passes_and_says_so():
    same_hash = [_r("a", "c1", "h1"), _r("b", "c2", "h1")]  # one code hash: commits may differ
    s = check_rows(same_hash, "f.json")
    assert s["code_hashes"] == ["h1"] and s["commits"] == ["c1", "c2"] and not s["mixed"]
    old = [_r("a", "c1"), _r("b", "c1", "h1"), _r("c")]  # no hash / no commit: unknown, never disagree
    s = check_rows(old, "f.json")
    assert s["unknown_code_hash"] == 2 and not s["mixed"]
    assert "Provenance: commit(s) `c1`; code hash(es) `h1` (2 rows without one)." == describe(s)


@pytest.mark.parametrize(
    "rows, needles",
    [
        ([_r("a", "c1", "h1"), _r("b", "c1", "h2")], ["several code hashes", "h1 (1: a)", "h2 (1: b)"]),
        ([_r("a", "c1"), _r("b", "c2", "h1")], ["several commits", "c1 (1: a)", "c2 (1: b)"]),
        ([_r("a", "c1", "h1"), _r("b", "c1-dirty", "h1")], ["uncommitted code (commit c1-dirty): b"]),
    ],
)
def test_mixed_or_dirty_rows_are_refused_unless_allowed(rows, needles):
    with pytest.raises(ValueError) as info:
        check_rows(rows, "results/x.json", hint="Do this.")
    msg = str(info.value)
    assert msg.startswith("results/x.json: refusing rows") and msg.endswith("Do this.")
    assert all(n in msg for n in needles), msg
    s = check_rows(rows, "results/x.json", allow_mixed=True)
    assert s["mixed"] and any(needles[0] in r for r in s["reasons"])
    assert describe(s).startswith("**Mixed provenance (--allow-mixed): not a headline table**")
