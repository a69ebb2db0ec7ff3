"""``morse bench synthetic``: the CLI runs and writes the documented schema."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from morse.benchmarks.synthetic import LANDSCAPES, ROWS, _out_dir, run_one
from morse.cli import main

METHODS = [
    "No Exploration",
    "Periodic Exploration",
    "MORSE",
    "MORSE (paper)",
    "random",
    "CEM",
    "CMA",
    "RND",
    "BO",
    "random-search",
    "pycma",
    "optuna-tpe",
]
FAMILIES = ["RandomSpiky", "SmoothPolynomial", "FixedNN"]


@pytest.fixture(autouse=True)
def _shared_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Landscape ranges are cached in this session's temporary folder, not the user's cache."""
    monkeypatch.setenv("MORSE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "morse-cache"))


def _bench(out: Path, *extra: str) -> dict:
    assert main(["bench", "synthetic", "--functions", "1", "--runs", "1", "--out", str(out), *extra]) == 0
    return json.loads((out / "results.json").read_text())


def test_quick_bench_writes_the_schema(tmp_path: Path) -> None:
    res = _bench(tmp_path, "--workers", "1")
    for key in ("command", "commit", "budget", "wall_s", "n_functions", "n_runs", "cells"):
        assert key in res
    assert res["budget"] == 100 and res["n_functions"] == 1 and res["n_runs"] == 1
    assert res["command"].startswith("morse bench synthetic")
    cells = res["cells"]
    assert [r.label for r in ROWS] == METHODS and list(LANDSCAPES) == [*FAMILIES, "Average"]
    assert {c["method"] for c in cells} == set(METHODS)
    assert {c["landscape"] for c in cells} == {*FAMILIES, "Average"}
    assert len(cells) == len(METHODS) * 4
    for c in cells:
        assert c["table"] in (1, 2, 3)
        lo, hi = c["ci95"]
        assert 0.0 <= lo <= c["mean"] <= hi <= 1.0
        assert c["n"] == (3 if c["landscape"] == "Average" else 1)
        assert c["std"] >= 0 and 0.0 <= c["best_mean"] <= 1.0 and len(c["best_ci95"]) == 2
        assert c["best_mean"] >= c["mean"] - 1e-12
    by = {(c["method"], c["landscape"]): c for c in cells}
    for ls in LANDSCAPES:  # RND in Table 2 reports the very runs of MORSE in Table 1
        assert by[("RND", ls)]["mean"] == by[("MORSE", ls)]["mean"]
    table = (tmp_path / "table.md").read_text()
    for name in [*METHODS, *FAMILIES, "Average"]:
        assert f"| {name} |" in table or f"| {name}" in table
    for png in ["landscapes.png", *(f"paths_{f}.png" for f in FAMILIES)]:
        assert (tmp_path / png).stat().st_size > 10_000


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_workers(tmp_path: Path) -> None:
    one = _bench(tmp_path / "w1", "--workers", "1", "--no-figures")
    two = _bench(tmp_path / "w2", "--workers", "2", "--no-figures")
    assert one["cells"] == two["cells"]


def test_dim_flows_through_to_the_runs_and_the_files(tmp_path: Path) -> None:
    res = _bench(tmp_path, "--dim", "3", "--workers", "1")
    assert res["dim"] == 3 and "--dim 3" in res["command"]
    assert res["figures"] == [] and not list(tmp_path.glob("*.png"))  # the figures are 2-D only
    norm = res["normaliser"]
    assert norm["version"] >= 1 and norm["max_unclipped"] <= 1 + 1e-9
    for fam in FAMILIES:
        r = norm["ranges"][fam]["0"]
        assert r["hi"] >= r["set_hi"] > r["lo"]
    assert "d = 3." in (tmp_path / "table.md").read_text()
    assert run_one("morse/rnd", "FixedNN", 0, 0, budget=20, dim=3).path.shape == (20, 3)
    assert run_one("optuna-tpe", "FixedNN", 0, 0, budget=20, dim=3).path.shape == (20, 3)


def test_default_out_folder_names_the_dimension() -> None:
    ns = argparse.Namespace(out=None, dim=9)
    assert _out_dir(ns) == Path("results/synthetic_d9")
    assert _out_dir(argparse.Namespace(out=None, dim=2)) == Path("results/synthetic")


def test_bad_option_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "synthetic", "--runs", "0", "--out", str(tmp_path)]) == 2
    assert "--runs must be >= 1" in capsys.readouterr().err
    assert main(["bench", "synthetic", "--dim", "0", "--out", str(tmp_path)]) == 2
    assert "--dim must be >= 1" in capsys.readouterr().err
