"""Every figure is a readable image written atomically; figures of nothing are refused with a clear error."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")
import matplotlib.image as mpimg
import matplotlib.pyplot as plt

from morse.plotting.curves import plot_success_curves
from morse.plotting.figure import pyplot, save_figure
from morse.plotting.mujoco import plot_success_landscape, plot_weight_pca
from morse.plotting.training import plot_run


def fake_run(method: str, seed: int, n: int = 30, jump_at: int = 10, constant: bool = False) -> dict:
    """A results row as the runner writes it: curve rows ``[steps, success, P, weights, event]``."""
    rng = np.random.default_rng(seed)
    curve = []
    for i in range(n):
        w = [0.5, 0.5, 0.5] if constant else rng.uniform(-1, 1, size=3).tolist()
        s = float(min(1.0, i / n + 0.1 * rng.random()))
        curve.append([1000 * (i + 1), s, s, w, "jump" if i == jump_at else None])
    return {"method": method, "seed": seed, "curve": curve}


def assert_png(path, width: int, height: int) -> None:
    img = mpimg.imread(path)
    assert img.shape[:2] == (height, width)
    assert float(img[..., :3].std()) > 0.01  # something was drawn
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_success_curves_png(tmp_path):
    groups = [("MORSE", [fake_run("MORSE", s) for s in range(3)]), ("Gradient", []), ("Oracle", [{"x": 1}])]
    out = plot_success_curves(groups, tmp_path / "curves.png", "test")
    assert out == tmp_path / "curves.png"
    assert_png(out, 770, 440)  # 7 x 4 in at 110 dpi


def test_weight_pca_and_landscape_png(tmp_path):
    runs = [fake_run(m, s) for m in ("MORSE", "wo/ Gradient") for s in range(2)]
    assert_png(plot_weight_pca(runs, tmp_path / "pca.png", "t"), 880, 396)  # 2 panels of 4 x 3.6 in
    oracle = np.array([0.1, -0.2, 0.3])
    assert_png(plot_success_landscape(runs, tmp_path / "land.png", "t", oracle), 605, 495)


def test_landscape_of_constant_weights_falls_back_to_nearest(tmp_path):
    """Oracle-only data: every point is the same weight vector, so there is no triangulation."""
    runs = [fake_run("Oracle", s, constant=True) for s in range(2)]
    assert plot_success_landscape(runs, tmp_path / "land.png", "t").stat().st_size > 0


@pytest.mark.parametrize(
    ("plot", "match"),
    [
        (plot_weight_pca, "plot_weight_pca: none of the 2 runs"),
        (plot_success_landscape, "no run has an epoch"),
    ],
)
def test_runs_without_curves_are_refused(tmp_path, plot, match):
    with pytest.raises(ValueError, match=match):
        plot([{"method": "MORSE"}, {"method": "MORSE", "curve": []}], tmp_path / "x.png", "t")
    assert not list(tmp_path.iterdir())


def test_weight_vectors_of_different_lengths_are_refused(tmp_path):
    a, b = fake_run("MORSE", 0), fake_run("MORSE", 1)
    b["curve"][3][3] = [0.0, 0.0]
    with pytest.raises(ValueError, match=r"differ in length \(\[2, 3\]\)"):
        plot_weight_pca([a, b], tmp_path / "x.png", "t")


def test_training_plot_png(tmp_path):
    history = [
        {"env_steps": 100 * i, "success_rate": i / 20, "perf": None if i == 0 else i / 20,
         "weights": {"task": 0.1 * i, "ctrl": -0.05 * i}, "event": "jump" if i == 7 else None}
        for i in range(20)
    ]  # fmt: skip
    out = plot_run(history, tmp_path / "sub" / "run.png", title="t")
    assert_png(out, 770, 605)


def test_training_plot_with_terms_has_a_third_panel_and_tolerates_missing_names(tmp_path):
    history = [
        {"env_steps": 100 * i, "success_rate": None, "perf": i / 10, "event": "return" if i == 5 else None,
         "weights": {"task": 0.1 * i} | ({"ctrl": -0.1} if i > 3 else {}),
         "terms": {"ctrl": -float(i)} if i else {}}
        for i in range(10)
    ]  # fmt: skip
    assert_png(plot_run(history, tmp_path / "run.png"), 770, 880)


def test_training_plot_of_no_rows_is_refused(tmp_path):
    with pytest.raises(ValueError, match="plot_run: no metrics rows to plot"):
        plot_run([], tmp_path / "run.png")
    assert not list(tmp_path.iterdir())


def test_a_figure_that_fails_to_render_leaves_the_old_file_and_is_closed(tmp_path):
    path = tmp_path / "fig.png"
    path.write_bytes(b"previous figure")
    fig, ax = pyplot().subplots()
    ax.plot([0, 1], [0, 1])
    with pytest.raises(TypeError):
        save_figure(fig, path, not_a_savefig_option=True)
    assert path.read_bytes() == b"previous figure"
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_the_suffix_picks_the_format(tmp_path):
    fig, ax = pyplot().subplots()
    ax.plot([0, 1], [1, 0])
    svg = save_figure(fig, tmp_path / "fig.svg")
    assert svg.read_text().lstrip().startswith("<?xml")
    fig, _ = pyplot().subplots()
    assert save_figure(fig, tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
