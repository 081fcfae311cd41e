"""Stick-figure GIF of a logged run (matplotlib PillowWriter, no ffmpeg, headless).

The link end points come from the compiled model (``points_array`` of the logged theta,
base-relative; world x = point x + ``base_x``). The GIF plays in real time: frames are
subsampled to ``fps``, or coarser when that would exceed :data:`MAX_FRAMES`.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from biped_codegen.outputs import write_atomic
from biped_codegen.params import Params
from biped_codegen.types import POINT_INDEX

if TYPE_CHECKING:
    from biped_codegen.compiled import CompiledModel

#: Frame size: ANIM_FIGSIZE inches at ANIM_DPI, i.e. 360 x 180 pixels.
ANIM_FIGSIZE = (6.0, 3.0)
ANIM_DPI = 60
MAX_FRAMES = 150
#: Minimum height of the view (m); its width follows from the frame's aspect ratio, and a
#: walk wider than that is followed by the camera (centred on the hip).
VIEW_HEIGHT = 1.45

# Columns of the points array.
_ANKLE, _KNEE1, _HIP, _TOP, _KNEE2, _TIP, _COM = (
    POINT_INDEX[k] for k in ("ankle", "knee1", "hip", "torso_top", "knee2", "swing_tip", "com")
)


def frame_indices(t: np.ndarray, fps: float = 25.0,
                  max_frames: int = MAX_FRAMES) -> tuple[np.ndarray, float]:
    """Log rows to draw (one per frame) and the playback rate (frames/s) for real time:
    one frame every ``max(1/fps, duration/(max_frames-1))`` s of simulated time."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        raise ValueError("animate: the log is empty")
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"animate: fps must be > 0, got {fps}")
    duration = float(t[-1] - t[0])
    if duration <= 0:
        return np.array([0]), float(fps)
    interval = max(1.0 / fps, duration / max(max_frames - 1, 1))
    times = t[0] + np.arange(int(math.floor(duration / interval + 1e-9)) + 1) * interval
    idx = np.clip(np.searchsorted(t, times), 0, t.size - 1)
    idx = np.unique(idx)
    if idx[-1] != t.size - 1 and idx.size < max_frames:
        idx = np.append(idx, t.size - 1)  # always show the final pose
    return idx, 1.0 / interval


def world_points(log_arrays: Mapping[str, np.ndarray], params: Params | Sequence[float],
                 rows: np.ndarray | None = None,
                 model: CompiledModel | None = None) -> np.ndarray:
    """World positions (N, 2, 7), m, of ankle, knee1, hip, torso_top, knee2, swing_tip, com
    for the logged theta (all rows or ``rows``)."""
    if model is None:
        from biped_codegen.compiled import load_model

        model = load_model()
    theta = np.asarray(log_arrays["theta"], dtype=float)
    base_x = np.asarray(log_arrays["base_x"], dtype=float)
    if rows is not None:
        theta, base_x = theta[rows], base_x[rows]
    pts = np.array(model.points_array(np.ascontiguousarray(theta), params), dtype=float)
    pts = pts.reshape(theta.shape[0], 2, 7)
    pts[:, 0, :] += base_x[:, None]
    return pts


def animate(log_arrays: Mapping[str, np.ndarray], params: Params | Sequence[float],
            out_file: str | Path, fps: float = 25.0, *, title: str = "",
            max_frames: int = MAX_FRAMES, model: CompiledModel | None = None) -> Path:
    """Write a stick-figure GIF of the run to ``out_file`` (atomically); returns the path.

    ``params``: the model parameters (Params or the vector p) used for the link geometry;
    ``fps``: frames per simulated second (lowered so that at most ``max_frames`` frames are
    drawn); frames are ANIM_FIGSIZE * ANIM_DPI pixels.
    """
    out_file = Path(out_file)
    t = np.asarray(log_arrays["t"], dtype=float)
    idx, play_fps = frame_indices(t, fps, max_frames)
    pts = world_points(log_arrays, params, idx, model)
    phase = np.asarray(log_arrays["phase"])[idx]
    foot = params if isinstance(params, Params) else Params()  # heel and toe, m
    heel, toe = foot.heel, foot.toe

    x_all = pts[:, 0, :]
    x_lo, x_hi = float(np.nanmin(x_all)) - 0.3, float(np.nanmax(x_all)) + 0.3
    y_lo = -0.08
    y_top = max(y_lo + VIEW_HEIGHT, float(np.nanmax(pts[:, 1, :])) + 0.1)
    width = (y_top - y_lo) * ANIM_FIGSIZE[0] / ANIM_FIGSIZE[1]  # equal scale in x and y
    follow = x_hi - x_lo > width

    fig = Figure(figsize=ANIM_FIGSIZE, dpi=ANIM_DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_axis_off()
    ground_x = np.arange(math.floor(x_lo * 4) / 4, x_hi + 0.5, 0.25)
    ax.axhline(0.0, color="0.35", lw=1.5, zorder=1)
    for gx in ground_x:  # hatch marks so that a followed walk visibly moves
        ax.plot([gx, gx - 0.05], [0.0, -0.05], color="0.6", lw=0.8, zorder=1)
    (stance,) = ax.plot([], [], "-", color="tab:blue", lw=3, solid_capstyle="round", zorder=3)
    (swing,) = ax.plot([], [], "-", color="tab:red", lw=3, solid_capstyle="round", zorder=3)
    (torso,) = ax.plot([], [], "-", color="0.15", lw=4, solid_capstyle="round", zorder=3)
    (joints,) = ax.plot([], [], "o", color="0.15", ms=3, zorder=4)
    (base_foot,) = ax.plot([], [], "-", color="tab:blue", lw=3, zorder=3)
    (swing_foot,) = ax.plot([], [], "-", color="tab:red", lw=3, zorder=3)
    (com,) = ax.plot([], [], "o", mfc="gold", mec="black", ms=7, zorder=5)
    stamp = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=9, va="top",
                    family="monospace")
    if title:
        ax.text(0.98, 0.95, title, transform=ax.transAxes, fontsize=9, va="top", ha="right")

    writer = PillowWriter(fps=play_fps)
    with tempfile.TemporaryDirectory(prefix="biped-gif-") as tmp_dir:
        tmp = Path(tmp_dir) / "anim.gif"
        with writer.saving(fig, str(tmp), dpi=ANIM_DPI):
            for k, row in enumerate(idx):
                x, y = pts[k, 0], pts[k, 1]
                stance.set_data(x[[_ANKLE, _KNEE1, _HIP]], y[[_ANKLE, _KNEE1, _HIP]])
                swing.set_data(x[[_HIP, _KNEE2, _TIP]], y[[_HIP, _KNEE2, _TIP]])
                torso.set_data(x[[_HIP, _TOP]], y[[_HIP, _TOP]])
                joints.set_data(x[[_KNEE1, _HIP, _KNEE2]], y[[_KNEE1, _HIP, _KNEE2]])
                base_foot.set_data([x[_ANKLE] - heel, x[_ANKLE] + toe], [y[_ANKLE], y[_ANKLE]])
                swing_foot.set_data([x[_TIP] - heel, x[_TIP] + toe], [y[_TIP], y[_TIP]])
                com.set_data([x[_COM]], [y[_COM]])
                cx = x[_HIP] if follow else 0.5 * (x_lo + x_hi)
                ax.set_xlim(cx - width / 2, cx + width / 2)
                ax.set_ylim(y_lo, y_top)
                stamp.set_text(f"t = {t[row]:5.2f} s  {'DSP' if phase[k] == 1 else 'SSP'}")
                writer.grab_frame()
        write_atomic(out_file, tmp.read_bytes())  # readable like every output, not 0600
    return out_file
