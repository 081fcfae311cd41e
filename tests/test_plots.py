"""Figures and the GIF of a short run, and the paper's Figs. 4-12 from short runs of their
scenarios: written, non-empty, of the expected pixel size, with axis labels on every axes."""

from __future__ import annotations

import copy

import matplotlib.image as mpimg
import numpy as np
import pytest
from PIL import Image

from biped_codegen import animation, paper_figures, plots
from biped_codegen.results import Result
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


def test_compare_names_the_plant_of_a_hybrid_and_a_mujoco_run(tmp_path):
    pytest.importorskip("mujoco")
    hybrid = run_scenario({"name": "short", "t_max": 0.2}).save(tmp_path / "hybrid")
    mujoco = run_scenario({"name": "short", "t_max": 0.2, "plant": {"engine": "mujoco"}})
    assert mujoco.summary["plant"] == "mujoco"
    fig = plots.figure_compare([hybrid, mujoco.save(tmp_path / "mujoco")])
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert [lab.split(" (")[0] for lab in labels] == ["short on hybrid", "short on mujoco"]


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


# -- the paper's figures ---------------------------------------------------------------------


def _short(name: str, t_max: float = 0.6) -> dict:
    """A named scenario cut to ``t_max`` s (the push moved to 0.3 s so it happens)."""
    from biped_codegen.scenarios import SCENARIOS

    data = copy.deepcopy(SCENARIOS[name])
    for d in data.get("disturbances", []):
        if d["type"] == "Push":
            d["t"] = 0.3
    return {**data, "name": name, "t_max": t_max}


@pytest.fixture(scope="module")
def paper_runs():
    return {name: run_scenario(_short(name)) for name in paper_figures.PAPER_SCENARIOS}


def _fallen(result):
    """A copy of ``result`` that 'fell' at its last sample (to check the fall marking)."""
    log = copy.deepcopy(result.log)
    t_fall = float(log.arrays()["t"][-1])
    log.event(t_fall, "fall", reason="hip below 0.5 m")
    summary = dict(result.summary, fell=True, fall_time_s=t_fall,
                   fall_reason="hip below 0.5 m")
    return Result(result.scenario, summary, log), t_fall


def test_make_paper_figures_writes_pngs_and_the_runs(paper_runs, tmp_path):
    out = tmp_path / "paper"
    paths = paper_figures.make_paper_figures(out, results=paper_runs)
    assert [p.name for p in paths] == list(paper_figures.PAPER_FIGURE_FILES)
    assert [p.name[:5] for p in paths] == [f"fig{n:02d}" for n in range(4, 13)]
    want = (round(plots.FIGSIZE[0] * plots.DPI), round(plots.FIGSIZE[1] * plots.DPI))
    for p in paths:
        assert p.parent == out and p.is_file() and p.stat().st_size > 5000, p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", p.name
        assert _png_size(p) == want, p.name
        assert float(np.std(mpimg.imread(p)[..., :3])) > 0.01, f"{p.name} looks blank"
    for name in paper_figures.PAPER_SCENARIOS:  # saved runs, readable by `biped compare`
        summary, arrays, _ = plots.load_run(out / name)
        assert summary["scenario"] == name and len(arrays["t"]) > 10
    assert not list(out.glob(".*")), "temporary files left behind"


def test_paper_figures_have_labelled_axes_titles_and_shading(paper_runs):
    figs = paper_figures.paper_figures(paper_runs)
    assert list(figs) == list(paper_figures.PAPER_FIGURE_FILES)
    for spec, (name, fig) in zip(paper_figures.PAPER_FIGURES, figs.items(), strict=True):
        assert fig.get_suptitle().startswith(f"Fig. {spec.number}: "), name
        data_axes = [ax for ax in fig.get_axes() if ax.axison]
        assert data_axes, name
        for ax in data_axes:
            assert "(" in ax.get_ylabel() and ")" in ax.get_ylabel(), \
                f"{name}: y label {ax.get_ylabel()!r} without a unit"
            assert ax.get_lines(), f"{name}: an empty axes"
            assert ax.patches, f"{name}: no DSP shading (the start is in DSP)"
        assert any(ax.get_xlabel() == "time (s)" for ax in data_axes), name
        assert data_axes[-1].get_xlabel() == "time (s)", name


def test_paper_figure_contents(paper_runs):
    figs = paper_figures.paper_figures(paper_runs)
    # Fig. 7: five joint panels, truth solid and the NDO estimate dashed in each.
    panels = [ax for ax in figs["fig07_disturbance_estimate_slow_disturbance.png"].axes
              if ax.axison]
    n = len(paper_runs["slow-disturbance"].log)
    assert len(panels) == 5
    for ax in panels:
        full = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == n]
        assert sorted(ln.get_linestyle() for ln in full) == ["-", "--"]
    # Fig. 8: the push is marked (a labelled line) and named in the title.
    fig8 = figs["fig08_com_push.png"]
    assert "push at 0.30 s" in fig8.get_suptitle()
    assert any(t.get_text().strip() == "push" for t in fig8.axes[0].texts)
    # Fig. 9: both runs overlaid, the noise level noted.
    fig9 = figs["fig09_torso_rate_noise.png"]
    labels = [ln.get_label() for ln in fig9.axes[0].get_lines()]
    assert any("noise" in lb for lb in labels) and any("slow-disturbance" in lb for lb in labels)
    assert "σ = 0.32 rad/s" in fig9.get_suptitle()
    # Figs. 6 and 11: one panel per torque.
    for name in ("fig06_torques_slow_disturbance.png", "fig11_torques_noise.png"):
        assert [ax.get_ylabel() for ax in figs[name].axes if ax.axison] == \
            [f"u{i} (N m)" for i in range(1, 6)]


def test_paper_figures_mark_a_fall(paper_runs):
    fallen, t_fall = _fallen(paper_runs["no-ndo"])
    fig = paper_figures.paper_figures(dict(paper_runs, **{"no-ndo": fallen}))[
        "fig12_hip_swing_no_ndo.png"]
    assert "fell at t = " in fig.get_suptitle() and "hip below 0.5 m" in fig.get_suptitle()
    top = fig.axes[0]
    assert any(t.get_text().strip() == "fall" for t in top.texts)
    assert any(list(ln.get_xdata()) == [t_fall, t_fall] for ln in top.get_lines()), \
        "no vertical line at the fall"


def test_paper_figures_need_their_scenario(paper_runs):
    runs = {k: v for k, v in paper_runs.items() if k != "noise"}
    with pytest.raises(KeyError, match="noise"):
        paper_figures.paper_figures(runs)


def test_joint_torques_invert_the_generalized_force():
    tau = np.array([[1.0, -2.0, 3.0, 30.0, 5.0]])
    R = np.eye(5) - np.eye(5, k=-1)
    assert np.allclose(paper_figures.joint_torques(tau @ R), tau)  # rows: Q^T = tau^T R
    assert np.allclose(paper_figures.joint_torques(np.array([0, 0, 0, 0, 30.0])), 30.0)
