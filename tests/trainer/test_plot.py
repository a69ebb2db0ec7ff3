"""``morse plot RUN_DIR``: a readable PNG of a run's curves; a bad run directory is named, no traceback."""

from __future__ import annotations

import json
import sys

import pytest

from morse.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def metrics_row(epoch: int, event: str | None = None) -> dict:
    """A ``metrics.jsonl`` row as the trainer writes it (the keys ``morse plot`` reads, and a few others)."""
    return {
        "epoch": epoch,
        "env_steps": 1000 * (epoch + 1),
        "episodes": 40,
        "success_rate": min(1.0, epoch / 10),
        "perf": None if epoch == 0 else min(1.0, epoch / 12),
        "terms": {"survival": 18.0 + epoch, "position": 0.0, "interference": -8.0 - 0.5 * epoch},
        "weights": {"task": 0.6, "survival": 0.27 - 0.01 * epoch, "position": 0.04, "interference": 0.02},
        "event": event,
        "jumps": int(epoch >= 4),
        "returns": int(epoch >= 9),
        "train/pg_objective": 265.7,
    }


@pytest.fixture
def run_dir(tmp_path):
    run = tmp_path / "cp-morse-s0"
    run.mkdir()
    rows = [metrics_row(i, {4: "jump", 9: "return"}.get(i)) for i in range(12)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "config.json").write_text(json.dumps({"task": "cartpole-mo", "method": "morse", "seed": 0}))
    return run


def test_plot_writes_a_png_of_three_panels_into_the_run(run_dir, capsys):
    mpimg = pytest.importorskip("matplotlib.image")
    assert main(["plot", str(run_dir)]) == 0
    png = run_dir / "curves.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(png)
    assert img.shape[:2] == (880, 770)  # 7 x 8 in at 110 dpi: success, weights, terms
    assert float(img[..., :3].std()) > 0.01
    assert f"{png}: 12 epochs, 12000 env steps, 1 jumps, 1 returns" in capsys.readouterr().out
    assert not [p for p in run_dir.iterdir() if p.name.endswith(".tmp")]


def test_plot_out_writes_elsewhere_and_needs_no_config(run_dir, tmp_path):
    pytest.importorskip("matplotlib")
    (run_dir / "config.json").unlink()
    out = tmp_path / "figs" / "run.png"
    assert main(["plot", str(run_dir), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert not (run_dir / "curves.png").exists()


def with_metrics(text: str):
    """A maker of a run directory whose ``metrics.jsonl`` holds ``text``."""

    def make(d):
        (d / "metrics.jsonl").write_text(text)
        return d

    return make


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "missing", "{d}/missing is not a run directory (no such directory)"),
        (
            lambda d: d,
            "{d} is not a run directory, or its run has not finished an epoch: metrics.jsonl is missing",
        ),
        (with_metrics("\n"), "{d}/metrics.jsonl is empty: the run has not finished an epoch"),
        (with_metrics('{"epoch": 0\n'), "{d}/metrics.jsonl: line 1 is not valid JSON"),
        (with_metrics('{"epoch": 0}\n'), "{d}/metrics.jsonl: line 1 is not a metrics row (no 'env_steps')"),
    ],
    ids=["no-dir", "no-metrics", "empty", "bad-json", "not-a-row"],
)
def test_a_bad_run_directory_is_named(tmp_path, capsys, make, message):
    path = make(tmp_path)
    assert main(["plot", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: " + message.format(d=tmp_path)) and "Traceback" not in err
    assert not list(tmp_path.rglob("*.png"))


def test_without_matplotlib_the_error_names_the_extra(run_dir, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    assert main(["plot", str(run_dir)]) == 2
    assert "pip install 'morse-rl[plot]'" in capsys.readouterr().err
    assert not (run_dir / "curves.png").exists()
