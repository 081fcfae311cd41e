"""Figures and the GIF of a short run: written, non-empty, of the expected pixel size, with
axis labels on every axes."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest
from PIL import Image

from biped_codegen import animation, plots
from biped_codegen.scenarios import run_scenario


@pytest.fixture(scope="module")
def short_run():
    result = run_scenario({"name": "short", "t_max": 0.6})
    return result, result.log.arrays()


def _png_size(path) -> tuple[int, int]:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img.shape[1], img.shape[0]  # width, height in pixels


def test_plot_run_writes_labelled_png_figures(short_run, tmp_path):
    result, arrays = short_run
    paths = plots.plot_run(arrays, result.log.events, result.summary, tmp_path / "figs")
    assert [p.name for p in paths] == list(plots.FIGURE_FILES)
    want = (round(plots.FIGSIZE[0] * plots.DPI), round(plots.FIGSIZE[1] * plots.DPI))
    for p in paths:
        assert p.is_file() and p.stat().st_size > 5000, p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert _png_size(p) == want, p.name
        img = mpimg.imread(p)
        assert float(np.std(img[..., :3])) > 0.01, f"{p.name} looks blank"


def test_figures_have_axis_labels_titles_and_phase_shading(short_run):
    result, arrays = short_run
    assert np.any(arrays["phase"] == 1), "the start is in DSP: some shading is expected"
    figs = plots.run_figures(arrays, result.log.events, result.summary)
    assert set(figs) == set(plots.FIGURE_FILES)
    for name, fig in figs.items():
        assert "short" in fig.get_suptitle(), name
        axes = fig.get_axes()
        assert axes, name
        for ax in axes:
            assert ax.get_ylabel(), f"{name}: an axes lacks a y label"
            assert "(" in ax.get_ylabel(), f"{name}: y label without a unit"
            assert ax.patches, f"{name}: no DSP shading"
        assert axes[-1].get_xlabel() == "time (s)", name
    assert len(figs["torques.png"].axes[0].get_lines()) >= 5


def test_disturbance_figure_draws_the_estimate_dashed(short_run):
    result, arrays = short_run
    with_est = dict(arrays, estimate=arrays["disturbance"] + 1.0)
    fig = plots.figure_disturbance(with_est, result.log.events, result.summary)
    dashed = [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "--"
              and len(ln.get_xdata()) == len(arrays["t"])]
    assert len(dashed) == 5


def test_plot_compare_one_legend_entry_per_run(short_run, tmp_path):
    result, arrays = short_run
    run_a = result.save(tmp_path / "a")
    fig = plots.figure_compare([run_a, ("other", arrays)])
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert labels == ["short", "other"]
    for ax in fig.axes:
        assert ax.get_ylabel()
    out = plots.plot_compare([run_a, ("other", arrays)], tmp_path / "cmp.png")
    assert _png_size(out) == (800, 500)


def test_animate_writes_a_small_gif(short_run, tmp_path):
    result, arrays = short_run
    out = animation.animate(arrays, result.scenario.params, tmp_path / "run.gif", fps=25)
    assert out.is_file() and out.stat().st_size > 1000
    with Image.open(out) as im:
        assert im.format == "GIF"
        want = (round(animation.ANIM_FIGSIZE[0] * animation.ANIM_DPI),
                round(animation.ANIM_FIGSIZE[1] * animation.ANIM_DPI))
        assert im.size == want
        n = im.n_frames
    # 0.6 s at 25 fps: 16 frames (every 0.04 s plus the start).
    assert 10 <= n <= animation.MAX_FRAMES
    assert not list(tmp_path.glob(".*")), "temporary files left behind"


def test_frame_indices_cap_and_real_time():
    t = np.arange(0, 20.0 + 1e-9, 0.02)
    idx, fps = animation.frame_indices(t, fps=25, max_frames=150)
    assert len(idx) <= 150 and idx[0] == 0 and idx[-1] == len(t) - 1
    assert fps == pytest.approx((len(idx) - 1) / 20.0, rel=0.05)
    idx, fps = animation.frame_indices(t[:51], fps=25)  # 1 s: every other 0.02 s sample
    assert fps == pytest.approx(25.0) and len(idx) == 26
