"""The paper's Figs. 4-12, each from the run of its scenario (PNG, headless).

=====  =====================================================  =====================
fig    what                                                   scenario
=====  =====================================================  =====================
4      CoM horizontal position and velocity                   slow-disturbance
5      hip and swing-tip horizontal and vertical positions    slow-disturbance
6      joint torques                                          slow-disturbance
7      estimated (dashed) vs true (solid) disturbance torques slow-disturbance
8      CoM position and velocity (and swing-tip x) with push  push
9      torso angular velocity with and without noise          noise, slow-disturbance
10     CoM position and velocity with measurement noise       noise
11     joint torques with measurement noise                   noise
12     swing-tip and hip horizontal and vertical positions    no-ndo
=====  =====================================================  =====================

Runs may fall: what happened is plotted and the fall is marked (a black line, labelled with
its reason, and "fell at t = ..." in the title). DSP is shaded grey (SSP unshaded);
touchdowns are green lines, lift-offs grey dotted, the push red. The nominal walk is drawn
thin and grey in the CoM figures as a reference (clipped to the run's duration).

Disturbances (Fig. 7) are logged as generalized forces T on theta; they are drawn as the
equivalent joint torques tau = R^-T T (the torque that, applied at the actuators, has the
same generalized force Q = R^T tau), so case 1's constant 30 N m shows as +30 N m on every
joint. Fig. 9 shows the plant's true torso rate of both runs: the noisy measurement the
controller saw is not logged; its standard deviation is given in the title.

:func:`make_paper_figures` runs (or takes) the scenarios, saves each run and writes the PNGs;
:func:`paper_figures` only builds the :class:`~matplotlib.figure.Figure` objects.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.transforms import blended_transform_factory

from biped_codegen.joints import joint_torque
from biped_codegen.plots import (
    DPI,
    DSP_COLOR,
    EVENT_STYLE,
    FIGSIZE,
    TORQUE_NAMES,
    decorate,
    save_figure,
)

#: The scenarios the figures need, each run once (nominal is the CoM figures' reference).
PAPER_SCENARIOS = ("nominal", "slow-disturbance", "push", "noise", "no-ndo")


JOINT_NAMES = ("τ1 stance ankle", "τ2 stance knee", "τ3 stance hip (torso)", "τ4 swing hip",
               "τ5 swing knee")
_JOINT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


@dataclass(frozen=True)
class _Run:
    name: str
    arrays: Mapping[str, np.ndarray]
    events: Sequence[Mapping[str, Any]]
    summary: Mapping[str, Any]
    scenario: Any

    @classmethod
    def of(cls, name: str, result: Any) -> _Run:
        return cls(str(result.summary.get("scenario", name)), result.log.arrays(),
                   list(result.log.events), result.summary, getattr(result, "scenario", None))

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.arrays["t"])

    def fall(self) -> Mapping[str, Any] | None:
        falls = [e for e in self.events if e.get("kind") == "fall"]
        return falls[0] if falls else None

    def status(self) -> str:
        """'fell at t = 2.44 s (hip below 0.5 m)' / 'walked, at rest after 5.56 s' / ..."""
        s = self.summary
        if s.get("fell"):
            t, why = s.get("fall_time_s"), s.get("fall_reason")
            text = f"fell at t = {t:.2f} s" if t is not None else "fell"
            return text + (f" ({why})" if why else "")
        if s.get("end_reason") == "rest":
            return f"walked, at rest (run ends at {float(self.t[-1]):.2f} s)"
        return f"no fall, run ends at t = {float(self.t[-1]):.2f} s ({s.get('end_reason', '?')})"


def joint_torques(generalized: np.ndarray) -> np.ndarray:
    """Generalized forces on theta (rows of 5, N m) as equivalent joint torques (N m), the
    tau with R^T tau = Q (:func:`biped_codegen.joints.joint_torque`)."""
    return joint_torque(generalized)


# -- building blocks --------------------------------------------------------------------------


def _figure(nrows: int, ncols: int = 1) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=FIGSIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    return fig, axes


def _title(fig: Figure, number: int, caption: str, run: _Run, extra: str = "") -> None:
    fig.suptitle(f"Fig. {number}: {caption}\nscenario {run.name}: {run.status()}{extra}",
                 fontsize=10)


def _label_events(ax: Any, events: Sequence[Mapping[str, Any]]) -> None:
    """Write 'push' / 'fall' beside their lines at the top of ``ax`` (outside the layout:
    the reasons are in the title)."""
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for e in events:
        kind = e.get("kind")
        if kind not in ("push", "fall"):
            continue
        txt = ax.text(float(e["t"]), 0.96, f"{kind} ", transform=trans, ha="right",
                      va="top", fontsize=7, color=EVENT_STYLE[kind]["color"], zorder=5,
                      clip_on=True)
        txt.set_in_layout(False)


def _context_handles(runs: Sequence[_Run]) -> list[Any]:
    """Legend entries of the shading and of the event kinds present in ``runs``."""
    handles: list[Any] = []
    if any(np.any(np.asarray(r.arrays["phase"]) == 1) for r in runs):
        handles.append(Patch(color=DSP_COLOR, label="DSP (SSP unshaded)"))
    kinds = {e.get("kind") for r in runs for e in r.events}
    for kind, style in EVENT_STYLE.items():
        if kind in kinds:
            handles.append(Line2D([], [], label=kind, **style))
    return handles


def _legend(ax: Any, runs: Sequence[_Run], handles: list | None = None, **kw: Any) -> None:
    handles = list(handles if handles is not None else ax.get_legend_handles_labels()[0])
    handles += _context_handles(runs)
    if handles:
        ax.legend(handles=handles, fontsize=7, loc=kw.pop("loc", "best"),
                  ncol=kw.pop("ncol", 2), framealpha=0.8, **kw)


def _reference(ref: _Run | None, until: float) -> tuple[np.ndarray, Mapping] | None:
    """The nominal run's samples up to ``until`` s (the reference line)."""
    if ref is None:
        return None
    keep = ref.t <= until + 1e-9
    if not keep.any():
        return None
    return ref.t[keep], {k: np.asarray(v)[keep] for k, v in ref.arrays.items()
                         if np.ndim(v) >= 1 and len(v) == len(ref.t)}


_REF_STYLE = {"color": "0.45", "lw": 0.9, "ls": "-", "alpha": 0.8}


# -- the figure kinds -------------------------------------------------------------------------


def _com(number: int, caption: str, run: _Run, ref: _Run | None,
         swing_x: bool = False, extra: str = "") -> Figure:
    """CoM x (m) and x-velocity (m/s) [and swing-tip x (m)] vs time."""
    fig, axes = _figure(3 if swing_x else 2)
    axes = list(axes[:, 0])
    t, a = run.t, run.arrays
    for ax in axes:
        decorate(ax, a, run.events)
    refd = _reference(ref, float(t[-1]))
    if refd is not None:
        axes[0].plot(refd[0], refd[1]["com"][:, 0], label="nominal (no disturbance)",
                     **_REF_STYLE)
        axes[1].plot(refd[0], refd[1]["dcom"][:, 0], **_REF_STYLE)
    axes[0].plot(t, a["com"][:, 0], color="tab:blue", label=f"CoM x ({run.name})")
    axes[0].set_ylabel("CoM x (m)")
    axes[1].plot(t, a["dcom"][:, 0], color="tab:blue")
    axes[1].axhline(0.3, color="tab:purple", ls="--", lw=0.9, label="0.3 m/s (paper's speed)")
    axes[1].set_ylabel("CoM ẋ (m/s)")
    axes[1].legend(fontsize=7, loc="lower right")
    if swing_x:
        axes[2].plot(t, a["swing_tip"][:, 0], color="tab:red", label="swing tip x")
        axes[2].plot(t, a["base_x"], color="tab:green", lw=0.9, ls="--",
                     label="stance (base) foot x")
        axes[2].set_ylabel("foot x (m)")
        axes[2].legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time (s)")
    _label_events(axes[0], run.events)
    _legend(axes[0], [run], loc="upper left")
    _title(fig, number, caption, run, extra)
    return fig


def _hip_swing(number: int, caption: str, run: _Run) -> Figure:
    """Hip and swing-tip world x (m, top) and y (m, bottom) vs time."""
    fig, axes = _figure(2)
    ax1, ax2 = axes[:, 0]
    t, a = run.t, run.arrays
    for ax in (ax1, ax2):
        decorate(ax, a, run.events)
    ax1.plot(t, a["hip"][:, 0], color="tab:blue", label="hip")
    ax1.plot(t, a["swing_tip"][:, 0], color="tab:red", label="swing tip")
    ax1.set_ylabel("horizontal position x (m)")
    ax2.plot(t, a["hip"][:, 1], color="tab:blue")
    ax2.plot(t, a["swing_tip"][:, 1], color="tab:red")
    ax2.axhline(0.0, color="0.3", lw=0.8)
    ax2.axhline(0.5, color="0.3", lw=0.8, ls="--", label="fall: hip below 0.5 m")
    ax2.set_ylabel("vertical position y (m)")
    ax2.set_xlabel("time (s)")
    ax2.legend(fontsize=7, loc="center right")
    _label_events(ax1, run.events)
    _legend(ax1, [run], loc="upper left")
    _title(fig, number, caption, run)
    return fig


def _grid5(number: int, caption: str, run: _Run) -> tuple[Figure, list[Any], Any]:
    """3 x 2 panels: five joint panels (with labels and shading) and an info panel."""
    fig, axes = _figure(3, 2)
    flat = list(axes.ravel())
    panels, info = flat[:5], flat[5]
    for ax in panels:
        decorate(ax, run.arrays, run.events)
    info.set_axis_off()
    for ax in (panels[4], panels[3]):  # the lowest panel of each column
        ax.set_xlabel("time (s)", fontsize=8)
        ax.xaxis.set_tick_params(labelbottom=True)
    _label_events(panels[0], run.events)
    return fig, panels, info


def _torques(number: int, caption: str, run: _Run, other: _Run | None = None) -> Figure:
    """The five actuator torques (N m) vs time, one panel each, with the +-300 N m limits;
    the info panel gives the torque RMS above 10 Hz (and ``other``'s, for comparison)."""
    fig, panels, info = _grid5(number, caption, run)
    u = np.asarray(run.arrays["u"])
    for i, ax in enumerate(panels):
        ax.plot(run.t, u[:, i], lw=0.9, color=_JOINT_COLORS[i])
        for lim in (-300.0, 300.0):
            ax.axhline(lim, color="0.3", ls="--", lw=0.7)
        ax.set_ylabel(f"u{i + 1} (N m)", fontsize=8)
        ax.set_title(TORQUE_NAMES[i], fontsize=8, pad=2)
        ax.tick_params(labelsize=7)
    lines = ["torque RMS above 10 Hz (N m), u1..u5:",
             _rms_line(run.name, run.summary.get("torque_rms_above_10hz_nm"))]
    if other is not None:
        lines.append(_rms_line(other.name, other.summary.get("torque_rms_above_10hz_nm")))
    info.text(0.0, 1.0, "\n".join(lines), transform=info.transAxes, va="top", fontsize=7,
              family="monospace")
    handles = [Line2D([], [], color="0.3", ls="--", lw=0.7, label="limit ±300 N m")]
    info.legend(handles=handles + _context_handles([run]), loc="lower left", fontsize=7,
                ncol=3, frameon=False, borderaxespad=0.0)
    _title(fig, number, caption, run)
    return fig


def _rms_line(name: str, values: Sequence[float] | None) -> str:
    vals = " ".join(f"{float(v):6.1f}" for v in values) if values else "  -"
    return f"{name[:16]:<16}{vals}"


def _disturbance(number: int, caption: str, run: _Run) -> Figure:
    """True (solid) and estimated (dashed) disturbance as joint torques (N m), five panels."""
    fig, panels, info = _grid5(number, caption, run)
    truth = joint_torques(run.arrays["disturbance"])
    est = run.arrays.get("estimate")
    est = joint_torques(est) if est is not None else None
    for i, ax in enumerate(panels):
        color = _JOINT_COLORS[i]
        ax.plot(run.t, truth[:, i], lw=1.0, color=color)
        if est is not None:
            ax.plot(run.t, est[:, i], lw=1.0, ls="--", color=color)
        ax.set_ylabel(f"τ{i + 1} dist. (N m)", fontsize=8)
        ax.set_title(JOINT_NAMES[i], fontsize=8, pad=2)
        ax.tick_params(labelsize=7)
    handles = [Line2D([], [], color="0.2", lw=1.0, label="true (plant)")]
    if est is not None:
        handles.append(Line2D([], [], color="0.2", lw=1.0, ls="--", label="NDO estimate"))
    s = run.summary
    err, tru = s.get("observer_rms_error_nm"), s.get("observer_rms_truth_nm")
    text = ("as joint torques τ = R⁻ᵀ T\n(T: generalized force on θ)\n")
    if est is None:
        text += "no estimate: the observer was off"
    elif err is not None and tru is not None:
        text += f"RMS |T̂ − T| in SSP: {err:.1f} N m\n(RMS |T| {tru:.1f} N m)"
    info.text(0.0, 1.0, text, transform=info.transAxes, va="top", fontsize=7)
    info.legend(handles=handles + _context_handles([run]), loc="lower left", fontsize=7,
                ncol=3, frameon=False, borderaxespad=0.0)
    _title(fig, number, caption, run)
    return fig


def _noise_sigma(run: _Run) -> float | None:
    """Standard deviation (rad/s) of the torso-rate measurement noise of ``run``'s scenario."""
    for d in getattr(run.scenario, "disturbances", ()) or ():
        var = getattr(d, "dtheta3_var", None)
        if var is not None:
            return math.sqrt(float(var))
    return None


def _torso_rate(number: int, caption: str, noisy: _Run, clean: _Run | None) -> Figure:
    """True torso rate theta3' (rad/s) of the noisy run and of the run without noise,
    overlaid; shading and events of the noisy run, falls of both."""
    fig, axes = _figure(1)
    ax = axes[0, 0]
    decorate(ax, noisy.arrays, noisy.events)
    handles = []
    if clean is not None:
        (ln,) = ax.plot(clean.t, np.asarray(clean.arrays["dtheta"])[:, 2], color="tab:blue",
                        lw=1.0, label=f"without noise ({clean.name})")
        handles.append(ln)
        fall = clean.fall()
        if fall is not None:
            ax.axvline(float(fall["t"]), color="tab:blue", lw=1.6, ls="--", zorder=1)
    (ln,) = ax.plot(noisy.t, np.asarray(noisy.arrays["dtheta"])[:, 2], color="tab:red",
                    lw=1.0, label=f"with noise ({noisy.name})")
    handles.append(ln)
    ax.set_ylabel("torso angular velocity θ̇3 (rad/s)")
    ax.set_xlabel("time (s)")
    ctx = _context_handles([noisy])
    for h in ctx:  # the shading and events drawn are the noisy run's
        h.set_label(f"{h.get_label()}, {noisy.name}")
    if clean is not None and clean.fall() is not None:
        ctx.append(Line2D([], [], color="tab:blue", lw=1.6, ls="--",
                          label=f"fall, {clean.name}"))
    ax.legend(handles=handles + ctx, fontsize=7, loc="best", ncol=2, framealpha=0.8)
    sigma = _noise_sigma(noisy)
    note = (f" (true θ̇3; the measured θ̇3 has noise of σ = {sigma:.2f} rad/s)"
            if sigma is not None else " (true θ̇3)")
    status = f"{noisy.name}: {noisy.status()}"
    if clean is not None:
        status += f"; {clean.name}: {clean.status()}"
    fig.suptitle(f"Fig. {number}: {caption}{note}\n{status}", fontsize=10)
    return fig


def _push_note(run: _Run) -> str:
    s = run.summary
    tp = s.get("push_time_s")
    if tp is None:
        return "; no push in this run"
    note = f"; push at {tp:.2f} s in {s.get('push_phase', '?')}"
    step = s.get("push_step_length_m")
    if step is not None:
        note += f", next step {step:.2f} m"
    return note


# -- the list ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures: its number, file, the scenarios it needs, a caption."""

    number: int
    file: str
    scenarios: tuple[str, ...]
    caption: str
    build: Callable[[Mapping[str, _Run], int, str], Figure]


def _specs() -> tuple[PaperFigure, ...]:
    sd, ref = "slow-disturbance", "nominal"
    return (
        PaperFigure(4, "fig04_com_slow_disturbance.png", (sd,),
                    "CoM horizontal position and velocity with slow varying disturbances",
                    lambda r, n, c: _com(n, c, r[sd], r.get(ref))),
        PaperFigure(5, "fig05_hip_swing_slow_disturbance.png", (sd,),
                    "hip and swing-tip horizontal and vertical positions with slow varying "
                    "disturbances",
                    lambda r, n, c: _hip_swing(n, c, r[sd])),
        PaperFigure(6, "fig06_torques_slow_disturbance.png", (sd,),
                    "joint torques with slow varying disturbances",
                    lambda r, n, c: _torques(n, c, r[sd])),
        PaperFigure(7, "fig07_disturbance_estimate_slow_disturbance.png", (sd,),
                    "disturbance torques: NDO estimate (dashed) and truth (solid)",
                    lambda r, n, c: _disturbance(n, c, r[sd])),
        PaperFigure(8, "fig08_com_push.png", ("push",),
                    "CoM horizontal position and velocity with a sudden push",
                    lambda r, n, c: _com(n, c, r["push"], r.get(ref), swing_x=True,
                                         extra=_push_note(r["push"]))),
        PaperFigure(9, "fig09_torso_rate_noise.png", ("noise", sd),
                    "torso angular velocity with and without measurement noise",
                    lambda r, n, c: _torso_rate(n, c, r["noise"], r.get(sd))),
        PaperFigure(10, "fig10_com_noise.png", ("noise",),
                    "CoM horizontal position and velocity with measurement noise",
                    lambda r, n, c: _com(n, c, r["noise"], r.get(ref))),
        PaperFigure(11, "fig11_torques_noise.png", ("noise",),
                    "joint torques with measurement noise",
                    lambda r, n, c: _torques(n, c, r["noise"], r.get(sd))),
        PaperFigure(12, "fig12_hip_swing_no_ndo.png", ("no-ndo",),
                    "swing-tip and hip horizontal and vertical positions without NDO",
                    lambda r, n, c: _hip_swing(n, c, r["no-ndo"])),
    )


#: The figures in order. ``scenarios[0]`` is required, the others (and the nominal
#: reference) are drawn when present.
PAPER_FIGURES: tuple[PaperFigure, ...] = _specs()
PAPER_FIGURE_FILES = tuple(f.file for f in PAPER_FIGURES)


def paper_figures(results: Mapping[str, Any]) -> dict[str, Figure]:
    """File name -> Figure of every paper figure, from ``results`` (scenario name ->
    :class:`~biped_codegen.results.Result`); not saved. Raises KeyError naming a missing
    scenario."""
    runs = {name: _Run.of(name, res) for name, res in results.items()}
    out = {}
    for spec in PAPER_FIGURES:
        missing = [s for s in spec.scenarios[:1] if s not in runs]
        if missing:
            raise KeyError(f"Fig. {spec.number} needs the run of scenario {missing[0]!r}")
        out[spec.file] = spec.build(runs, spec.number, spec.caption)
    return out


def make_paper_figures(out_dir: str | Path, results: Mapping[str, Any] | None = None,
                       progress: Callable[[str], None] | None = None) -> list[Path]:
    """Run each of :data:`PAPER_SCENARIOS` once (those not given in ``results``, a mapping
    scenario name -> Result), save every run to ``out_dir/<scenario>/`` (summary.json,
    log.npz, log.csv, scenario.json) and write ``fig04_*.png`` ... ``fig12_*.png`` into
    ``out_dir``. Returns the figure paths in figure order."""
    from biped_codegen import scenarios

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs: dict[str, Any] = dict(results or {})
    for name in PAPER_SCENARIOS:
        if name not in runs:
            if progress is not None:
                progress(f"running {name}")
            runs[name] = scenarios.run_scenario(name)
    for name, result in runs.items():
        result.save(out_dir / name)
    return [save_figure(fig, out_dir / file) for file, fig in paper_figures(runs).items()]


__all__ = ["PAPER_FIGURES", "PAPER_FIGURE_FILES", "PAPER_SCENARIOS", "PaperFigure",
           "joint_torques", "make_paper_figures", "paper_figures"]
