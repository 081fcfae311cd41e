"""Figures of a run (PNG, headless): CoM, hip and swing tip, torques, disturbance, torso.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas (no pyplot, no
display, no global state), :data:`FIGSIZE` inches at :data:`DPI`, so every PNG is
``FIGSIZE * DPI`` pixels. SSP/DSP phases are shaded (DSP grey), events are vertical lines.

Inputs are the arrays of :meth:`biped_codegen.log.Log.arrays` (``t`` s, ``phase`` 0 SSP /
1 DSP, ``com``/``hip``/``swing_tip`` world m, ``dcom`` m/s, ``u`` N m, ``theta`` rad, ...),
the log's events (dicts with ``t`` and ``kind``) and the run's summary dict.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from biped_codegen.outputs import write_atomic

#: Figure size (inches) and resolution (dots per inch): PNGs are 800 x 500 pixels.
FIGSIZE = (8.0, 5.0)
DPI = 100

#: Joint torque names, u1..u5 (phi = R theta: ankle, stance knee, stance hip, swing hip, knee).
TORQUE_NAMES = ("u1 stance ankle", "u2 stance knee", "u3 stance hip (torso)",
                "u4 swing hip", "u5 swing knee")
DISTURBANCE_NAMES = tuple(f"on θ{i}" for i in range(1, 6))

#: Event kind -> line style of its vertical marker (others are not drawn).
EVENT_STYLE: dict[str, dict[str, Any]] = {
    "touchdown": {"color": "tab:green", "lw": 1.0, "ls": "-", "alpha": 0.7},
    "lift-off": {"color": "0.55", "lw": 0.7, "ls": ":", "alpha": 0.6},
    "push": {"color": "tab:red", "lw": 1.6, "ls": "-", "alpha": 0.9},
    "fall": {"color": "black", "lw": 2.0, "ls": "-", "alpha": 1.0},
    "fault": {"color": "tab:orange", "lw": 1.2, "ls": "--", "alpha": 0.9},
}
DSP_COLOR = "0.88"

FIGURE_FILES = ("com.png", "hip_swing.png", "torques.png", "disturbance.png", "torso.png")


def _new_figure(nrows: int = 1) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def _phase_spans(t: np.ndarray, phase: np.ndarray) -> list[tuple[float, float]]:
    """Time intervals (s) of DSP (phase == 1): each from its first sample to the next one."""
    if t.size == 0:
        return []
    dsp = np.asarray(phase) == 1
    edges = np.diff(np.concatenate([[False], dsp, [False]]).astype(int))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    t_end = np.append(t, t[-1])
    return [(float(t[a]), float(t_end[b])) for a, b in zip(starts, stops, strict=True)]


def decorate(ax: Any, arrays: Mapping[str, np.ndarray], events: Sequence[Mapping]) -> None:
    """Shade the DSP intervals (``arrays["t"]`` s, ``arrays["phase"]``), draw the event lines
    (:data:`EVENT_STYLE`) and a light grid on ``ax``."""
    for a, b in _phase_spans(np.asarray(arrays["t"]), np.asarray(arrays["phase"])):
        ax.axvspan(a, b, color=DSP_COLOR, lw=0, zorder=0)
    for e in events:
        style = EVENT_STYLE.get(e.get("kind", ""))
        if style is not None:
            ax.axvline(float(e["t"]), zorder=1, **style)
    ax.grid(True, lw=0.4, alpha=0.5)


def _context_legend(ax: Any, arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                    handles: list | None = None) -> None:
    """Legend of the data lines plus the phase shading and the event kinds present."""
    handles = list(handles if handles is not None else ax.get_legend_handles_labels()[0])
    if np.any(np.asarray(arrays["phase"]) == 1):
        handles.append(Patch(color=DSP_COLOR, label="DSP (SSP unshaded)"))
    kinds = {e.get("kind") for e in events}
    for kind, style in EVENT_STYLE.items():
        if kind in kinds:
            handles.append(Line2D([], [], label=kind, **style))
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="best", ncol=2, framealpha=0.8)


def _title(fig: Figure, summary: Mapping[str, Any], what: str) -> None:
    name = summary.get("scenario", "run")
    fell = "  (fell)" if summary.get("fell") else ""
    fig.suptitle(f"{name}: {what}{fell}", fontsize=11)


def figure_com(arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
               summary: Mapping[str, Any]) -> Figure:
    """CoM horizontal position (m) and velocity (m/s) vs time (s)."""
    t = arrays["t"]
    fig, (ax1, ax2) = _new_figure(2)
    for ax in (ax1, ax2):
        decorate(ax, arrays, events)
    ax1.plot(t, arrays["com"][:, 0], color="tab:blue", label="CoM x")
    ax1.set_ylabel("CoM x (m)")
    ax2.plot(t, arrays["dcom"][:, 0], color="tab:blue", label="CoM ẋ")
    steady = summary.get("steady_speed_mps")
    if steady is not None:
        ax2.axhline(steady, color="tab:purple", ls="--", lw=1,
                    label=f"steady {steady:.3f} m/s")
    ax2.set_ylabel("CoM ẋ (m/s)")
    ax2.set_xlabel("time (s)")
    _context_legend(ax1, arrays, events)
    ax2.legend(fontsize=7, loc="best")
    _title(fig, summary, "centre of mass")
    return fig


def figure_hip_swing(arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                     summary: Mapping[str, Any]) -> Figure:
    """Hip and swing-tip world x (m) and y (m) vs time (s)."""
    t = arrays["t"]
    fig, (ax1, ax2) = _new_figure(2)
    for ax in (ax1, ax2):
        decorate(ax, arrays, events)
    ax1.plot(t, arrays["hip"][:, 0], color="tab:blue", label="hip")
    ax1.plot(t, arrays["swing_tip"][:, 0], color="tab:red", label="swing tip")
    ax1.set_ylabel("x (m)")
    ax2.plot(t, arrays["hip"][:, 1], color="tab:blue", label="hip")
    ax2.plot(t, arrays["swing_tip"][:, 1], color="tab:red", label="swing tip")
    ax2.axhline(0.0, color="0.3", lw=0.8)
    ax2.set_ylabel("y (m)")
    ax2.set_xlabel("time (s)")
    _context_legend(ax1, arrays, events)
    _title(fig, summary, "hip and swing tip")
    return fig


def figure_torques(arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                   summary: Mapping[str, Any]) -> Figure:
    """The five actuator torques (N m) vs time (s), with the +-300 N m limits."""
    t = arrays["t"]
    fig, (ax,) = _new_figure(1)
    decorate(ax, arrays, events)
    u = np.asarray(arrays["u"])
    for i in range(u.shape[1]):
        ax.plot(t, u[:, i], lw=1.0, label=TORQUE_NAMES[i] if i < 5 else f"u{i + 1}")
    for k, lim in enumerate((-300.0, 300.0)):
        ax.axhline(lim, color="0.3", ls="--", lw=0.8, label="limit ±300 N m" if k else None)
    ax.set_ylabel("torque (N m)")
    ax.set_xlabel("time (s)")
    _context_legend(ax, arrays, events)
    _title(fig, summary, "joint torques")
    return fig


def figure_disturbance(arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                       summary: Mapping[str, Any]) -> Figure:
    """True generalized disturbance (N m) per coordinate vs time (s); the observer's
    ``estimate`` (same shape) dashed if the arrays have it."""
    t = arrays["t"]
    fig, (ax,) = _new_figure(1)
    decorate(ax, arrays, events)
    d = np.asarray(arrays["disturbance"])
    est = arrays.get("estimate")
    handles = []
    for i in range(d.shape[1]):
        (line,) = ax.plot(t, d[:, i], lw=1.0, label=f"true {DISTURBANCE_NAMES[i]}")
        handles.append(line)
        if est is not None:
            ax.plot(t, np.asarray(est)[:, i], lw=1.0, ls="--", color=line.get_color())
    if est is not None:
        handles.append(Line2D([], [], color="0.3", ls="--", label="estimate (dashed)"))
    ax.set_ylabel("generalized disturbance (N m)")
    ax.set_xlabel("time (s)")
    _context_legend(ax, arrays, events, handles)
    _title(fig, summary, "disturbance")
    return fig


def figure_torso(arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                 summary: Mapping[str, Any]) -> Figure:
    """Torso angle theta3 (deg from vertical, + forward) and rate (deg/s) vs time (s)."""
    t = arrays["t"]
    fig, (ax1, ax2) = _new_figure(2)
    for ax in (ax1, ax2):
        decorate(ax, arrays, events)
    ax1.plot(t, np.degrees(arrays["theta"][:, 2]), color="tab:brown", label="θ3 torso")
    for k, lim in enumerate((-3.0, 3.0)):
        ax1.axhline(lim, color="0.3", ls="--", lw=0.8, label="limit ±3 deg" if k else None)
    ax1.set_ylabel("torso angle (deg, + forward)")
    ax2.plot(t, np.degrees(arrays["dtheta"][:, 2]), color="tab:brown", label="θ3 rate")
    ax2.set_ylabel("torso rate (deg/s)")
    ax2.set_xlabel("time (s)")
    _context_legend(ax1, arrays, events)
    _title(fig, summary, "torso")
    return fig


FIGURES: dict[str, Callable[..., Figure]] = dict(
    zip(FIGURE_FILES, (figure_com, figure_hip_swing, figure_torques, figure_disturbance,
                       figure_torso), strict=True)
)


def run_figures(log_arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
                summary: Mapping[str, Any]) -> dict[str, Figure]:
    """File name -> Figure for every figure of :func:`plot_run` (not saved)."""
    return {name: fn(log_arrays, events, summary) for name, fn in FIGURES.items()}


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG at :data:`DPI`, atomically (readers never see half a file)."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    write_atomic(path, buf.getvalue())
    return path


def plot_run(log_arrays: Mapping[str, np.ndarray], events: Sequence[Mapping],
             summary: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Write com.png, hip_swing.png, torques.png, disturbance.png and torso.png into
    ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [save_figure(fig, out_dir / name)
            for name, fig in run_figures(log_arrays, events, summary).items()]


# -- comparison ------------------------------------------------------------------------------


def load_run(folder: str | Path) -> tuple[dict, dict[str, np.ndarray], list[dict]]:
    """(summary, log arrays, events) of a saved run folder (summary.json, log.npz).
    Raises FileNotFoundError or ValueError naming the folder when it is not a saved run."""
    folder = Path(folder)
    summary_path, log_path = folder / "summary.json", folder / "log.npz"
    for p in (summary_path, log_path):
        if not p.is_file():
            raise FileNotFoundError(f"{folder}: not a saved run ({p.name} missing)")
    try:
        summary = json.loads(summary_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{summary_path}: not valid JSON ({exc})") from None
    with np.load(log_path) as data:
        arrays = {k: data[k] for k in data.files if k != "events"}
        events = json.loads(str(data["events"])) if "events" in data.files else []
    for key in ("t", "com", "dcom", "hip", "swing_tip"):
        if key not in arrays:
            raise ValueError(f"{log_path}: array {key!r} missing")
    return summary, arrays, events


RunSpec = str | Path | tuple[str, Mapping[str, np.ndarray]]


def figure_compare(runs: Sequence[RunSpec]) -> Figure:
    """Overlay of runs: CoM x (m), CoM speed (m/s), hip height (m), swing-tip height (m)
    vs time (s). ``runs``: saved run folders (labelled by their summary's scenario name) or
    ``(label, log_arrays)`` pairs. One legend entry per run."""
    loaded: list[tuple[str, Mapping[str, np.ndarray]]] = []
    summaries = [None if isinstance(run, tuple) else load_run(run) for run in runs]
    plants = {s[0].get("plant", "hybrid") for s in summaries if s is not None}
    for run, saved in zip(runs, summaries, strict=True):
        if saved is None:
            loaded.append((str(run[0]), run[1]))
        else:
            summary, arrays, _ = saved
            name = str(summary.get("scenario", Path(run).name))
            if len(plants) > 1:  # a hybrid and a MuJoCo run of one scenario, say
                name += f" on {summary.get('plant', 'hybrid')}"
            loaded.append((name + (" (fell)" if summary.get("fell") else ""), arrays))
    labels = [label for label, _ in loaded]
    for i, run in enumerate(runs):  # disambiguate equal names by the folder
        if labels.count(loaded[i][0]) > 1 and not isinstance(run, tuple):
            labels[i] = f"{loaded[i][0]} ({Path(run).name})"
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True)
    panels = (
        (axes[0, 0], "com", 0, "CoM x (m)"),
        (axes[0, 1], "dcom", 0, "CoM ẋ (m/s)"),
        (axes[1, 0], "hip", 1, "hip height (m)"),
        (axes[1, 1], "swing_tip", 1, "swing-tip height (m)"),
    )
    handles = []
    for k, ((_, arrays), label) in enumerate(zip(loaded, labels, strict=True)):
        color = f"C{k % 10}"
        for ax, key, col, _ in panels:
            ax.plot(arrays["t"], np.asarray(arrays[key])[:, col], color=color, lw=1.0)
        handles.append(Line2D([], [], color=color, label=label))
    for ax, _, _, ylabel in panels:
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.4, alpha=0.5)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4),
               fontsize=8)
    fig.suptitle("comparison: " + ", ".join(labels) if len(labels) <= 4
                 else f"comparison of {len(labels)} runs", fontsize=11)
    return fig


def plot_compare(runs: Sequence[RunSpec], out_file: str | Path) -> Path:
    """Write the overlay of :func:`figure_compare` to ``out_file`` (PNG); returns the path."""
    out_file = Path(out_file)
    return save_figure(figure_compare(runs), out_file)
