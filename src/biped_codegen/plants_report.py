"""The scenario x plant report: every named scenario on the hybrid plant with ``ideal`` and
``strict`` contact and on the MuJoCo plant, in parallel (:mod:`biped_codegen.parallel`).

Writes ``plants.json`` (every run's outcome and contact figures) and ``plants.md`` (the
README's table). A report, not a test: ``make plants``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from biped_codegen.outputs import json_clean, write_atomic
from biped_codegen.parallel import run_jobs, run_summary

#: The plant settings of the report: (label, [plant] table).
PLANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("hybrid, ideal", {"engine": "hybrid", "contact_check": "ideal"}),
    ("hybrid, strict", {"engine": "hybrid", "contact_check": "strict"}),
    ("mujoco", {"engine": "mujoco", "contact_check": "ideal"}),
)

#: Summary keys kept per run.
KEYS = ("fell", "fall_reason", "fall_time_s", "end_reason", "ended_at_rest", "distance_m",
        "steps", "plant", "contact_check", "contact_violations", "first_contact_violation",
        "max_friction_ratio", "max_cop_excursion_m", "min_vertical_reaction_n",
        "min_swing_tip_height_m", "max_foot_slip_m", "max_liftoff_rear_load_n",
        "liftoff_refusals", "delay_s", "duration_s")


def jobs(names: Sequence[str]) -> list[dict[str, Any]]:
    """One scenario dict per (named scenario, plant setting); on MuJoCo a scenario's
    hybrid-only plant settings (``plant.HYBRID_ONLY``) are dropped (its contacts are its own)."""
    from biped_codegen.plant import HYBRID_ONLY
    from biped_codegen.scenarios import SCENARIOS, merge

    out = []
    for name in names:
        for _, plant in PLANTS:
            sc = merge({**SCENARIOS[name], "name": name}, {"plant": plant})
            if plant["engine"] == "mujoco":
                sc["plant"] = {k: v for k, v in sc["plant"].items() if k not in HYBRID_ONLY}
            out.append(sc)
    return out


@dataclass
class PlantsReport:
    """The report's rows (one per scenario and plant) and its wall time (s)."""

    rows: list[dict[str, Any]]
    wall_s: float

    def table(self) -> str:
        return table(self.rows)

    def save(self, folder: str | Path) -> list[Path]:
        return save(self.rows, folder)


def run(names: Sequence[str] | None = None, scheduler: str | None = None,
        workers: int | None = None, progress: Callable[[str], None] | None = None,
        journal: Path | None = None) -> PlantsReport:
    """Run the report; one row per (scenario, plant) with the summary's contact figures.
    Unknown names raise ValueError. ``journal`` keeps each run's outcome and resumes an
    interrupted report (see :func:`~biped_codegen.parallel.run_jobs`)."""
    from biped_codegen.scenarios import SCENARIOS

    names = list(names or SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"--only: unknown scenario {unknown[0]!r} (see `biped scenarios`)")
    batch = run_jobs(run_summary, jobs(names), scheduler=scheduler, workers=workers,
                     progress=progress, label="runs", journal=journal)
    rows = []
    for i, outcome in enumerate(batch.outcomes):
        name, (label, _) = names[i // len(PLANTS)], PLANTS[i % len(PLANTS)]
        s = outcome.value or {}
        rows.append({**{k: s.get(k) for k in KEYS}, "scenario": name, "setting": label,
                     "error": outcome.error})
    return PlantsReport(rows, batch.wall_s)


def _outcome(r: dict[str, Any]) -> str:
    if r["error"]:
        return f"error: {r['error'][:60]}"
    if r["fell"]:
        t = r["fall_time_s"]
        when = f"{t * 1e3:.2f} ms" if t < 0.1 else f"{t:.3f} s"
        return f"falls at {when}: {str(r['fall_reason']).replace('|', '∣')}"
    return "walks, at rest" if r["ended_at_rest"] else f"no fall ({r['end_reason']})"


def _episodes(r: dict[str, Any]) -> str:
    v = r.get("contact_violations") or {}
    kinds = ("lift", "slip", "cop", "impact", "penetration")
    return "/".join(str(v.get(k, 0)) for k in kinds)


def table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table: scenario x plant -> outcome, distance, contact figures."""
    head = ("| scenario | plant | outcome | distance (m) | steps | violation episodes "
            "lift/slip/cop/impact/penetration | max friction ratio | max CoP outside the "
            "foot (m) | min swing tip (mm) | max foot slip (mm) |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        def f(key: str, scale: float = 1.0, fmt: str = ".3f", r: dict = r) -> str:
            v = r.get(key)
            return "—" if v is None else format(v * scale, fmt)
        lines.append(f"| `{r['scenario']}` | {r['setting']} | {_outcome(r)} | {f('distance_m')} "
                     f"| {r.get('steps') if r.get('steps') is not None else '—'} | "
                     f"{_episodes(r)} | {f('max_friction_ratio', fmt='.2f')} | "
                     f"{f('max_cop_excursion_m')} | {f('min_swing_tip_height_m', 1e3, '.1f')} "
                     f"| {f('max_foot_slip_m', 1e3, '.1f')} |")
    return "\n".join(lines) + "\n"


def save(rows: Sequence[dict[str, Any]], folder: str | Path) -> list[Path]:
    """Write plants.json and plants.md into ``folder`` (atomically)."""
    folder = Path(folder)
    out = [folder / "plants.json", folder / "plants.md"]
    write_atomic(out[0], (json.dumps(json_clean(list(rows)), indent=1) + "\n").encode())
    write_atomic(out[1], table(rows).encode())
    return out
