"""The ``biped`` command: simulate a scenario, list scenarios, benchmark, compare saved runs,
make the paper's figures, map push recovery over a gait cycle (``push-sweep``), count the
acceptance lines kept over a family of perturbed runs (``family``), and state survival rates
with their uncertainty over random draws around case 1 (``montecarlo``), and show how much of
the torque range gravity alone takes in single support (``budget``), and whether a periodic
walk exists within the limits on a ground that only pushes (``gait``), and whether any
torques could catch each pushed draw of a Monte-Carlo report (``push-recovery``). The reports
run in parallel on a local Dask cluster, or on a cluster named by ``--scheduler``.

The reports on the cluster (push-sweep, family, plants, montecarlo, neighbourhood,
departures, push-recovery) keep each finished run in a journal beside their output folder,
``<out>.journal.jsonl``, so that an interrupted report resumes where it stopped; it is deleted
once the output is written (``--fresh`` starts over).

Exit codes: 0 success (also when the simulated robot fell: the summary says so), 1 the
compiled library is missing or stale (the message says ``make codegen``), 2 bad input (an
unknown scenario, an invalid TOML file, a run folder that is not a saved run, an --out that
cannot be written, an unreachable scheduler or a worker that fails the pre-flight check),
130 a report interrupted (Ctrl-C; its journal kept).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_LIBRARY, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

_EPILOG = """\
examples:
  biped scenarios
  biped simulate --scenario nominal
  biped simulate --config my_run.toml --out results/my_run --no-animate
  biped compare results/nominal results/nominal-monolithic --out compare.png
  biped figures --out results/paper
  biped push-sweep --magnitudes 0.5,1,2 --phases 4 --out results/push-sweep
  biped family --set controller.departures.w_torso_angle=1000 --out results/family-1000
  biped montecarlo --base push --n 100 --seed 1 --out results/montecarlo/push
  biped montecarlo --base noise --n 20 --scheduler tcp://10.0.0.5:8786 --out mc-noise
  biped budget --scale 1.5 --hip-band 0.688 0.700
  biped gait --only "case 1" --out results/gait
  biped push-recovery --from results/unload-pull/push --n 10 --set mu=0.8
  biped bench --quick

A TOML config holds the tables of a scenario (description, t_max, seed, [params],
[controller], [plant], [[disturbances]] with a `type`); `base = "NAME"` starts from a named
scenario and overrides only the keys given.

Parallel commands (push-sweep, family, montecarlo, push-recovery) start a local Dask cluster, one
worker process per core; --scheduler tcp://HOST:PORT (or $BIPED_SCHEDULER) uses an existing
cluster. A worker needs this package installed, `make codegen` done, a C compiler and a writable
generated/; each is checked on every worker before any run. The reports on the cluster keep each
finished run in OUT.journal.jsonl beside their --out folder: the same command run again after an
interruption resumes from it (--fresh starts over); it is deleted once OUT is written.

exit codes: 0 success (also if the robot fell: see the summary), 1 compiled library missing
or stale (run `make codegen`), 2 bad input (also an unreachable scheduler or a bad worker),
130 a report interrupted (Ctrl-C; its journal kept).
"""


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30)


class _SubFormatter(argparse.HelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="biped",
        description="Five-link planar biped: closed-loop NMPC walking simulations on a "
        "compiled model.",
        epilog=_EPILOG,
        formatter_class=_Formatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "simulate", formatter_class=_SubFormatter,
        help="run a scenario in closed loop and save summary, log, figures and a GIF",
        description="Run a scenario (plant + controller) until rest, a fall or t_max; save "
        "summary.json, log.npz, log.csv and scenario.json to the output folder, with figures "
        "(PNG) and a stick-figure animation (GIF), and print a summary table. Progress lines "
        "go to stderr.",
    )
    which = sim.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", metavar="NAME",
                       help="a named scenario (see `biped scenarios`)")
    which.add_argument("--config", metavar="FILE.toml", type=Path,
                       help="a TOML scenario file (may start from `base = \"NAME\"`)")
    sim.add_argument("--plant", metavar="ENGINE", choices=("hybrid", "mujoco"), default=None,
                     help="the plant: 'hybrid' (the rigid model, default) or 'mujoco' (an "
                     "independent engine with unilateral contact and real feet; needs "
                     "pip install '.[mujoco]'); the same as --set plant.engine=ENGINE")
    sim.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                     dest="overrides", help="a scenario override, repeatable: KEY is a dotted "
                     "path into the scenario (plant.contact_check=strict, t_max=5, "
                     "controller.departures.swing_speed_cap=inf); VALUE is read as a TOML "
                     "value when it parses, else as text")
    sim.add_argument("--out", metavar="DIR", type=Path, default=None,
                     help="output folder (default: results/<scenario name>); replaced "
                     "atomically")
    sim.add_argument("--no-plots", action="store_true",
                     help="do not write the PNG figures")
    sim.add_argument("--animate", action=argparse.BooleanOptionalAction, default=True,
                     help="write animation.gif, a stick-figure animation of the run "
                     "(default: on; --no-animate to skip)")
    sim.add_argument("--quiet", action="store_true",
                     help="no progress lines on stderr (the summary table is still printed)")

    sub.add_parser(
        "scenarios", formatter_class=_SubFormatter,
        help="list the named scenarios with a one-line description",
        description="List the named scenarios (usable with `biped simulate --scenario`, or "
        "as `base` in a TOML file) with their descriptions.",
    )

    sub.add_parser(
        "bench", add_help=False,
        help="benchmark the compiled model and the plant (arguments go to "
        "biped_codegen.bench; `biped bench --help` lists them)",
    )

    cmp_ = sub.add_parser(
        "compare", formatter_class=_SubFormatter, help="overlay saved runs in one PNG",
        description="Overlay saved runs (folders written by `biped simulate`): CoM x and "
        "speed, hip height and swing-tip height vs time, one legend entry per run (its "
        "scenario name).",
    )
    cmp_.add_argument("dirs", metavar="DIR", nargs="+", type=Path,
                      help="saved run folders (with summary.json and log.npz)")
    cmp_.add_argument("--out", metavar="FILE.png", type=Path, required=True,
                      help="the PNG file to write")

    figs = sub.add_parser(
        "figures", formatter_class=_SubFormatter,
        help="run the paper's scenarios once each and write its Figs. 4-12 (PNG)",
        description="Run nominal, slow-disturbance, push, noise and no-ndo once each, save "
        "each run to DIR/<scenario>/ (summary.json, log.npz, log.csv, scenario.json: "
        "`biped compare` reads them) and write the paper's figures fig04_*.png ... "
        "fig12_*.png into DIR. Runs that fall are plotted up to the fall, which is marked.",
    )
    figs.add_argument("--out", metavar="DIR", type=Path, default=Path("results/paper"),
                      help="output folder (default: results/paper)")
    figs.add_argument("--quiet", action="store_true",
                      help="no progress lines on stderr (the run table is still printed)")

    ps = sub.add_parser(
        "push-sweep", formatter_class=_SubFormatter,
        help="the push-recovery map: push sizes x push times across one gait cycle",
        description="Run the base scenario once without a push (the reference) and take one "
        "gait cycle from it (touchdowns k and k+2 of the steady walk, before the stop); then, "
        "in parallel (a local Dask cluster on all cores, or the cluster at --scheduler), one "
        "closed-loop run per push magnitude x phase, the push "
        "being a jump of the torso rate theta3-dot by MAGNITUDE rad/s (theta3 itself "
        "unchanged) at t = t_start + phase * T_cycle, phase = 0, 1/N, ..., (N-1)/N. Writes "
        "sweep.csv, sweep.json and push_map.png (survived/fell, each cell annotated with the "
        "change of the step closed by the first touchdown after the push, in % of the "
        "reference's mean steady step) into the output folder, and prints the table and the "
        "largest push survived at each phase. A run that raises is a row with its error; the "
        "others go on. A progress bar goes to stderr.",
    )
    ps.add_argument("--base", metavar="NAME", default="nominal",
                    help="the scenario to push (see `biped scenarios`; default: nominal)")
    ps.add_argument("--magnitudes", metavar="LIST", default="0.5,1,1.5,2,2.5,3",
                    help="comma-separated push magnitudes, jumps of theta3-dot in rad/s, each "
                    "finite and > 0 (default: 0.5,1,1.5,2,2.5,3)")
    ps.add_argument("--phases", metavar="N", type=int, default=8,
                    help="number of push times, evenly spaced over one gait cycle, >= 1 "
                    "(default: 8)")
    _cluster_args(ps)
    ps.add_argument("--out", metavar="DIR", type=Path, default=Path("results/push-sweep"),
                    help="output folder (default: results/push-sweep); its sweep.* and "
                    "push_map.png are replaced")
    ps.add_argument("--quiet", action="store_true",
                    help="no progress bar on stderr (the table is still printed)")

    fam = sub.add_parser(
        "family", formatter_class=_SubFormatter,
        help="the acceptance lines over a family of runs: nominal, case 1 and 11 versions of "
        "it, the push on three",
        description="Run, in parallel (a local Dask cluster on all cores, or the cluster at "
        "--scheduler), the nominal walk, case 1 and 11 perturbed "
        "versions of it (mass/inertia/CoM scale 1.4-1.6, Coulomb friction 40-60 N m, constant "
        "torque 25 or 35 N m, 48 plant sub-steps) and the push on case 1 and on its scale-1.45 "
        "and 1.55 versions, all with the same --set overrides; print which acceptance "
        "lines each run keeps and how many runs keep each, and write family.json.",
    )
    fam.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                     dest="overrides", help=_SET_HELP)
    fam.add_argument("--only", metavar="LABEL", action="append", default=None,
                     help="run only this member (its label in the table), repeatable")
    _cluster_args(fam)
    fam.add_argument("--out", metavar="DIR", type=Path, default=Path("results/family"),
                     help="output folder (default: results/family); family.json is replaced")
    fam.add_argument("--quiet", action="store_true",
                     help="no progress lines on stderr (the table is still printed)")

    pl = sub.add_parser(
        "plants", formatter_class=_SubFormatter,
        help="run every named scenario on the hybrid plant (ideal, strict) and on MuJoCo",
        description="Run each named scenario (or --only ones) on the hybrid plant with ideal "
        "and with strict contact, and on the MuJoCo plant, in parallel; print the table and "
        "write plants.json and plants.md (make plants).",
    )
    pl.add_argument("--only", metavar="NAME", action="append", default=None,
                    help="run only this named scenario, repeatable")
    _cluster_args(pl)
    pl.add_argument("--out", metavar="DIR", type=Path, default=Path("results/plants"),
                    help="output folder (default: results/plants)")
    pl.add_argument("--quiet", action="store_true", help="no progress bar on stderr")

    mc = sub.add_parser(
        "montecarlo", formatter_class=_SubFormatter,
        help="survival and at-rest rates (95 %% Wilson intervals) over random draws around "
        "case 1",
        description="Run N closed-loop runs of the base scenario, each with values drawn "
        "uniform in ranges: mass, inertia and CoM scales 1.3-1.7 (each drawn on its own), "
        "Coulomb friction 30-60 N m, viscous friction 3-9 N m s/rad, constant torque 15-40 N m, "
        "for a base with a push its time 1.5-3.0 s and rate jump 0.5-1.5 rad/s (the 5 deg "
        "angle jump kept), for a base with measurement noise a fresh noise seed. A factor "
        "whose disturbance the base lacks is not drawn. Survival: no fall and |distance - "
        "1.2 m| <= 0.1 m (a run that raised counts as not survived). Writes montecarlo.json "
        "(rates with 95 % Wilson intervals, every run with its draw, scenario and worker), "
        "montecarlo.csv, survival.png and scenarios/run-NNNN.toml (each re-runnable with "
        "`biped simulate --config`). The same --seed gives the same draws and results "
        "whatever the number of workers. With --paired (a base with a push) each draw also "
        "runs without its push, and the step closed by the first touchdown after the push is "
        "compared with the same step of that paired run: the rate of steps shortened by >= "
        "10 % among the survivors (`shortened`, 95 % Wilson), and per run the two steps and "
        "their change.",
    )
    mc.add_argument("--base", metavar="NAME", required=True,
                    help="the scenario drawn around (e.g. slow-disturbance, push, noise)")
    mc.add_argument("--n", metavar="N", type=int, required=True, help="number of draws, >= 1")
    mc.add_argument("--seed", metavar="S", type=int, default=0,
                    help="seed of the draws, >= 0 (default: 0)")
    mc.add_argument("--config", metavar="RANGES.toml", type=Path, default=None,
                    help="ranges replacing the defaults: FACTOR = [low, high] at top level or "
                    "in [ranges]; factors: mass_scale, inertia_scale, com_scale, coulomb_nm, "
                    "viscous_nms, torque_nm, push_time_s, push_rate_rad_s")
    mc.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    dest="overrides", help=_SET_HELP)
    mc.add_argument("--paired", action="store_true",
                    help="also run each draw without its push (same draw, disturbances and "
                    "seed) and report the steps shortened >= 10 %% by the push; the base must "
                    "have a Push")
    _cluster_args(mc)
    mc.add_argument("--out", metavar="DIR", type=Path, required=True,
                    help="output folder, replaced atomically")
    mc.add_argument("--quiet", action="store_true",
                    help="no progress bar on stderr (the rates are still printed)")
    nb = sub.add_parser(
        "neighbourhood", formatter_class=_SubFormatter,
        help="each tuned setting of the default controller at -10 %% and +10 %%, one at a "
        "time: which acceptance lines hold",
        description="Move each tuned setting of the default controller (the departures with a "
        "number, the cost weights, the estimate filter, the speed rows' soft scale) by -10 % "
        "and +10 %, one at a time, and run nominal, slow-disturbance, push and noise at each "
        "neighbour (and at the defaults once), in parallel (a local Dask cluster on all "
        "cores, or the cluster at --scheduler). Lines: nominal the walking issue's, "
        "slow-disturbance case 1's, push the push's, noise no fall, 1.2 +- 0.1 m and at rest. "
        "A setting with no +-10 % neighbour (infinite, zero, not a number) is skipped with "
        "the reason. Writes neighbourhood.json (every run: setting, factor, value, scenario, "
        "lines, key summary fields) and neighbourhood.md (the table, also printed).",
    )
    nb.add_argument("--only", metavar="SETTING", action="append", default=None,
                    help="vary only this setting (its dotted key or last part, e.g. "
                    "w_torso_angle), repeatable")
    nb.add_argument("--scenario", metavar="NAME", action="append", default=None,
                    dest="scenarios", help="run only this scenario (nominal, "
                    "slow-disturbance, push, noise), repeatable")
    nb.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                    dest="overrides", help=_SET_HELP + "; applied before the neighbours, "
                    "which are taken around the values it gives")
    _cluster_args(nb)
    nb.add_argument("--out", metavar="DIR", type=Path, default=Path("results/neighbourhood"),
                    help="output folder (default: results/neighbourhood), written atomically")
    nb.add_argument("--quiet", action="store_true",
                    help="no progress lines on stderr (the table is still printed)")

    bud = sub.add_parser(
        "budget", formatter_class=_SubFormatter,
        help="the static torque budget of single support: the least largest knee or hip "
        "torque gravity needs, at the best pose Table 2 and the sole allow",
        description="For the Table 1 robot with its link masses, inertias and CoM distances "
        "each scaled by --scale (1.5: case 1's robot), over a grid of hip positions (-0.10 to "
        "+0.10 m from the stance ankle) and swing-tip positions (-0.30 to +0.30 m): the pose "
        "with the joint angles in Table 2's ranges, the hip height in its band (or "
        "--hip-band), the torso within +-3 deg, the swing tip >= 0.02 m up and the static "
        "centre of pressure on the sole with --cop-margin to spare that needs the least "
        "largest static knee or hip torque (CasADi/IPOPT), and that torque against Table 2's "
        "300 N m. Prints the table; with --out writes budget.json.",
    )
    bud.add_argument("--scale", metavar="S", type=float, action="append", default=None,
                     help="scale of every link's mass, inertia and CoM distance, repeatable "
                     "(default: 1 and 1.5)")
    bud.add_argument("--hip-band", metavar=("LO", "HI"), type=float, nargs=2, default=None,
                     help="hip-height band, m (default: Table 2's 0.68 0.72)")
    bud.add_argument("--cop-margin", metavar="M", type=float, default=0.01,
                     help="the static CoP stays this far inside the sole, m (default: 0.01)")
    bud.add_argument("--out", metavar="DIR", type=Path, default=None,
                     help="also write DIR/budget.json")

    gt = sub.add_parser(
        "gait", formatter_class=_SubFormatter,
        help="does a walk exist? periodic single-support steps at 0.3 m/s within Table 2's "
        "limits on a ground that only pushes, for the nominal robot and case 1's",
        description="For each named robot and disturbance set (the nominal robot; case 1's "
        "x1.5 links, joint friction and 30 N m; case 1 with the period fixed at 0.36 s, with "
        "mu 0.6, without friction), one periodic step of length 0.3 T solved by multiple "
        "shooting with CasADi/IPOPT on the true model: torques within +-300 N m, Table 2's "
        "joint ranges, hip and torso bands and swing height, the base foot's force >= 20 N, "
        "in the friction cone (mu 0.8) and its CoP on the sole with 1 cm to spare, a landing "
        "impulse in the cone that releases the old base foot, the state periodic after the "
        "legs swap. Then two starts from rest (nominal, case 1): from the standing start pose in "
        "double support, the rear foot unloaded to <= 1 N, then one step to a touchdown the "
        "ground accepts (contact rows at mu 0.6). Each one found is replayed open loop on the "
        "hybrid plant with strict contact. Prints the table; with --out writes gait.json.",
    )
    gt.add_argument("--only", metavar="NAME", action="append", default=None,
                    help="solve only this gait (repeatable): "
                    "'nominal', 'case 1', 'case 1, T = 0.36 s', 'case 1, mu 0.6', "
                    "'case 1 without friction', 'nominal, from rest', 'case 1, from rest'")
    gt.add_argument("--out", metavar="DIR", type=Path, default=None,
                    help="also write DIR/gait.json")

    pr = sub.add_parser(
        "push-recovery", formatter_class=_SubFormatter,
        help="does any controller recover the pushes? for each pushed draw of a `biped "
        "montecarlo` folder, whether a recovery in a few steps exists on the strict ground",
        description="For each draw of a Monte-Carlo folder whose scenarios hold one Push (e.g. "
        "`make unload-pull`'s results/unload-pull/push), run it without its push up to the "
        "push's time, apply the push's jump, and solve (CasADi/IPOPT, multiple shooting on the "
        "draw's true model) for torques that catch the robot in --steps single-support steps "
        "with released touchdowns: every contact row the strict plant checks at every node "
        "(by default with the controller's planning margins: mu 0.6, 20 N, 1 cm), torques "
        "within +-300 N m, Table 2's joint ranges, the hip at least 0.68 m up, and at the end "
        "the capture point over the new sole with the torso within 6 deg and 0.5 rad/s. Each "
        "recovery found is replayed on the hybrid plant with strict contact, open loop and "
        "tracked by time-varying LQR feedback on the exact state and model. Prints "
        "the table; writes DIR/recovery.json. A solve shows a recovery exists; a failure is "
        "evidence, not proof, that none does.",
    )
    pr.add_argument("--from", dest="source", metavar="DIR", type=Path, required=True,
                    help="a `biped montecarlo` output folder (its montecarlo.json)")
    pr.add_argument("--n", type=int, default=None,
                    help="study only the first N draws (default: all)")
    pr.add_argument("--steps", type=int, default=2, help="steps to catch the robot in (>= 1)")
    pr.add_argument("--set", dest="overrides", metavar="FIELD=VALUE", action="append",
                    default=[], help="a recovery field (repeatable), e.g. mu=0.8 or hip_min=0.55: "
                    "n_intervals, substeps, duration, mu, normal_margin, cop_margin, hip_min, "
                    "torso_max_deg, min_step, end_torso_deg, end_rate (steps: --steps)")
    _cluster_args(pr)
    pr.add_argument("--out", metavar="DIR", type=Path, default=Path("results/push-recovery"),
                    help="output folder (default: results/push-recovery); its recovery.json "
                    "is replaced, a journal beside it resumes an interrupted study")
    pr.add_argument("--quiet", action="store_true", help="no progress bar on stderr")

    dep = sub.add_parser(
        "departures", formatter_class=_SubFormatter,
        help="what each departure from the paper buys: survival and at-rest rates (95 %% "
        "Wilson) over the same random draws without it",
        description="For each departure from the paper (the fields where Departures() and "
        "Departures.paper() differ; w_torso_angle and w_torso_rate as one, torso regulation), "
        "run N Monte-Carlo draws of slow-disturbance and of push (the draws and ranges of "
        "`biped montecarlo`) with that departure at its paper value, and the defaults on the "
        "same draws: the same --seed gives the same draws in every row (a paired "
        "comparison). Survival (no fall, |distance - 1.2 m| <= 0.1 m) and at rest with 95 % "
        "Wilson intervals, and the draws lost or gained against the defaults. Writes "
        "departures.json and departures.md (the table, also printed).",
    )
    dep.add_argument("--n", metavar="N", type=int, default=30,
                     help="draws per scenario, >= 1 (default: 30)")
    dep.add_argument("--seed", metavar="S", type=int, default=1,
                     help="seed of the draws, >= 0 (default: 1)")
    dep.add_argument("--only", metavar="DEPARTURE", action="append", default=None,
                     help="run only this departure (its name, e.g. 'torso regulation', or one "
                     "of its fields, e.g. swing_speed_cap), repeatable; the defaults always run")
    dep.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                     dest="overrides", help=_SET_HELP)
    _cluster_args(dep)
    dep.add_argument("--out", metavar="DIR", type=Path, default=Path("results/departures"),
                     help="output folder (default: results/departures), written atomically")
    dep.add_argument("--quiet", action="store_true",
                     help="no progress lines on stderr (the table is still printed)")
    return parser


_SET_HELP = ("a scenario override for every run, repeatable: KEY is a dotted path into the "
             "scenario (t_max=5, observer.c=800, controller.departures.swing_speed_cap=inf, "
             "disturbances.0.mass_scale=1.4); VALUE is read as a TOML value when it parses "
             "(numbers, true, inf, [0.69, 0.72], \"text\"), else as text")


def _cluster_args(p: argparse.ArgumentParser) -> None:
    """--workers, --scheduler and --fresh of the commands that run on the Dask runner."""
    p.add_argument("--workers", metavar="N", type=int, default=None,
                   help="worker processes of the local cluster, >= 1 (default: the number "
                   "of cores; not used with --scheduler)")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="run on the Dask cluster at ADDR (tcp://HOST:PORT; default: "
                   "$BIPED_SCHEDULER, else a local cluster)")
    p.add_argument("--fresh", action="store_true",
                   help="start over: discard the journal <out>.journal.jsonl (kept if the "
                   "command is refused before any run). Without "
                   "it an interrupted run resumes from that journal (beside the output "
                   "folder, deleted once the folder is written); only runs of the same "
                   "settings (scenario, overrides, seed, draw) are reused, so changed "
                   "settings run anew anyway")


# -- output helpers --------------------------------------------------------------------------


def _fmt(value: Any, spec: str = ".3f", unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return f"{value:{spec}}{(' ' + unit) if unit else ''}"
    return str(value)


def _range(pair: Any, spec: str, unit: str) -> str:
    if not pair or any(v is None for v in pair):
        return "-"
    return f"{pair[0]:{spec}} .. {pair[1]:{spec}} {unit}"


def _lengths(values: Sequence[float] | None) -> str:
    if not values:
        return "-"
    a = [float(v) for v in values]
    return (f"n {len(a)}, mean {sum(a) / len(a):.3f} m, "
            f"min {min(a):.3f} m, max {max(a):.3f} m")


def summary_table(summary: dict[str, Any]) -> str:
    """A short human-readable table of a run's summary (SI units, angles in degrees)."""
    s = summary
    fell = _fmt(s.get("fell"))
    if s.get("fell"):
        fell += f" ({s.get('fall_reason')}, t = {_fmt(s.get('fall_time_s'), '.2f', 's')})"
    step_ms = s.get("control_step_ms") or {}
    rows = [
        ("scenario", str(s.get("scenario", "-"))),
        ("end", f"{s.get('end_reason', '-')} at t = {_fmt(s.get('duration_s'), '.2f', 's')}"),
        ("distance", _fmt(s.get("distance_m"), ".3f", "m")),
        ("steady speed", _fmt(s.get("steady_speed_mps"), ".3f", "m/s")),
        ("steps", _fmt(s.get("steps"), "d")),
        ("step lengths", _lengths(s.get("step_lengths_m"))),
        ("steady step lengths", _lengths(s.get("steady_step_lengths_m"))),
        ("fell", fell),
        ("torso range", _range(s.get("torso_deg"), ".2f", "deg")),
        ("hip height range", _range(s.get("hip_height_m"), ".3f", "m")),
        ("min vertical reaction", _fmt(s.get("min_vertical_reaction_n"), ".1f", "N")),
        ("solver failures / solves",
         f"{_fmt(s.get('solver_failures'), 'd')} / {_fmt(s.get('solves'), 'd')}"),
        ("control step median / p99",
         f"{_fmt(step_ms.get('median'), '.2f')} / {_fmt(step_ms.get('p99'), '.2f')} ms"),
        ("wall time", _fmt(s.get("wall_s"), ".2f", "s")),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _err(msg: str) -> None:
    print(f"biped: {msg}", file=sys.stderr, flush=True)


def _refuse_out(path: Path | None, is_file: bool = False) -> bool:
    """Print the error and return True when ``--out`` cannot be written (an existing file
    where a folder is meant, or a place without write permission); checked before any run."""
    from biped_codegen.outputs import check_output_dir

    if path is None:
        return False
    try:
        if is_file:
            if path.is_dir():
                raise ValueError(f"--out: {path} is a folder; name a file such as "
                                 f"{path / 'compare.png'}")
            check_output_dir(path.parent if str(path.parent) else Path("."), "--out")
        else:
            check_output_dir(path, "--out")
    except ValueError as exc:
        _err(str(exc))
        return True
    return False


# -- commands --------------------------------------------------------------------------------


def _cmd_scenarios() -> int:
    from biped_codegen.scenarios import SCENARIOS

    width = max(len(n) for n in SCENARIOS)
    for name, data in SCENARIOS.items():
        print(f"{name:<{width}}  {data.get('description', '')}")
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    from biped_codegen.compiled import LibraryError
    from biped_codegen.overrides import apply_overrides, parse_overrides
    from biped_codegen.scenarios import ScenarioError, get_scenario, run_scenario

    source = args.scenario if args.scenario is not None else args.config
    try:
        sc = get_scenario(source)
        sets = parse_overrides(args.overrides)
        if args.plant is not None:
            sets["plant.engine"] = args.plant
        if sets:
            data = apply_overrides(sc.raw, sets)
            sc = get_scenario({**data, "name": sc.name})
    except (ScenarioError, ValueError) as exc:
        _err(f"invalid scenario: {exc}")
        return EXIT_INPUT
    out = args.out if args.out is not None else Path("results") / sc.name
    if _refuse_out(out):
        return EXIT_INPUT

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    if not args.quiet:
        progress(f"simulating {sc.name} (t_max {sc.t_max:g} s) -> {out}")
    try:
        result = run_scenario(sc, progress=None if args.quiet else progress)
    except LibraryError as exc:
        _err(str(exc))
        return EXIT_LIBRARY
    except ScenarioError as exc:
        _err(f"invalid scenario: {exc}")
        return EXIT_INPUT
    try:
        folder = result.save(out)
    except OSError as exc:
        _err(f"cannot write the output folder {out}: {exc}")
        return EXIT_INPUT
    written = ["summary.json", "log.npz", "log.csv"]
    arrays = result.log.arrays()
    if not args.no_plots:
        from biped_codegen.plots import plot_run

        t0 = time.perf_counter()
        paths = plot_run(arrays, result.log.events, result.summary, folder)
        written += [p.name for p in paths]
        if not args.quiet:
            progress(f"  figures: {time.perf_counter() - t0:.1f} s")
    if args.animate:
        from biped_codegen.animation import animate

        t0 = time.perf_counter()
        try:
            gif = animate(arrays, sc.params, folder / "animation.gif", title=sc.name)
        except LibraryError as exc:
            _err(str(exc))
            return EXIT_LIBRARY
        written.append(gif.name)
        if not args.quiet:
            progress(f"  animation: {time.perf_counter() - t0:.1f} s")
    print(summary_table(result.summary))
    print(f"  wrote {folder}/: {', '.join(written)}")
    return EXIT_OK


def _cmd_compare(args: argparse.Namespace) -> int:
    from biped_codegen.plots import load_run, plot_compare

    if _refuse_out(args.out, is_file=True):
        return EXIT_INPUT
    for d in args.dirs:
        try:
            load_run(d)
        except (OSError, ValueError) as exc:
            _err(str(exc))
            return EXIT_INPUT
    path = plot_compare(list(args.dirs), args.out)
    print(f"wrote {path}")
    return EXIT_OK


def _cmd_figures(args: argparse.Namespace) -> int:
    from biped_codegen.compiled import LibraryError
    from biped_codegen.paper_figures import PAPER_SCENARIOS, make_paper_figures
    from biped_codegen.results import load_summary

    if _refuse_out(args.out):
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    progress(f"paper figures -> {args.out}")
    try:
        paths = make_paper_figures(args.out, progress=progress)
    except LibraryError as exc:
        _err(str(exc))
        return EXIT_LIBRARY
    except OSError as exc:
        _err(f"cannot write the output folder {args.out}: {exc}")
        return EXIT_INPUT
    width = max(len(n) for n in PAPER_SCENARIOS)
    for name in PAPER_SCENARIOS:
        s = load_summary(Path(args.out) / name)
        fell = (f"fell at {_fmt(s.get('fall_time_s'), '.2f', 's')} ({s.get('fall_reason')})"
                if s.get("fell") else f"no fall ({s.get('end_reason')})")
        print(f"  {name:<{width}}  {_fmt(s.get('distance_m'), '.3f', 'm'):>8}  "
              f"{_fmt(s.get('steps'), 'd'):>2} steps  {_fmt(s.get('duration_s'), '.2f', 's'):>7}"
              f"  {fell}")
    print(f"  wrote {args.out}/: {', '.join(p.name for p in paths)}")
    print(f"  and the runs {', '.join(f'{args.out}/{n}/' for n in PAPER_SCENARIOS)}")
    return EXIT_OK


def _parse_magnitudes(text: str) -> list[float]:
    """Comma-separated floats (rad/s); ValueError naming the bad item."""
    items = [x.strip() for x in text.split(",")]
    out = []
    for item in items:
        try:
            out.append(float(item))
        except ValueError:
            raise ValueError(f"--magnitudes: {item!r} is not a number (expected a comma-"
                             f"separated list such as 0.5,1,2)") from None
    return out


def _stderr_progress(quiet: bool) -> Callable[[str], None]:
    """Progress lines to stderr, unless ``quiet``."""
    def progress(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)
    return progress


def _run_and_save(name: str, run: Callable[[Path], Any], out: Path,
                  input_errors: tuple[type[Exception], ...],
                  fresh: bool = False) -> tuple[Any, Any] | int:
    """``run(journal)`` then ``result.save(out)``: (result, what save returned), or the exit
    code after printing the error (a missing/stale library, one of ``input_errors``, a
    cluster that cannot run, an unwritable folder, an interruption). ``out`` is checked
    before the run. ``journal`` is ``<out>.journal.jsonl`` (:func:`~biped_codegen.parallel.
    journal_path`), discarded when ``fresh`` (kept if the command stops on its input before
    any run) and removed after a successful save."""
    from biped_codegen.compiled import LibraryError
    from biped_codegen.parallel import ClusterError, journal_path

    if _refuse_out(out):
        return EXIT_INPUT
    journal = journal_path(out)

    def kept() -> str:
        return (f"; the finished runs are kept in {journal}: the same command resumes from "
                f"there (--fresh starts over)" if journal.exists() else "")

    # --fresh: the old journal is set aside, and put back if the command stops on its input
    # (or the library, or the cluster) before recording any run.
    aside = journal.with_name(journal.name + ".discarded")
    if fresh and journal.exists():
        journal.replace(aside)

    def put_back() -> None:
        if aside.exists() and not journal.exists():
            aside.replace(journal)

    try:
        result = run(journal)
    except KeyboardInterrupt:
        aside.unlink(missing_ok=True)
        _err(f"{name}: interrupted{kept()}")
        return EXIT_INTERRUPTED
    except LibraryError as exc:
        put_back()
        _err(str(exc))
        return EXIT_LIBRARY
    except ClusterError as exc:
        put_back()
        _err(f"{name}: {exc}")
        return EXIT_INPUT
    except input_errors as exc:
        put_back()
        _err(f"{name}: {exc}")
        return EXIT_INPUT
    aside.unlink(missing_ok=True)
    try:
        saved = result.save(out)
    except OSError as exc:
        _err(f"cannot write the output folder {out}: {exc}{kept()}")
        return EXIT_INPUT
    journal.unlink(missing_ok=True)
    return result, saved


def _cmd_push_sweep(args: argparse.Namespace) -> int:
    from biped_codegen.scenarios import ScenarioError
    from biped_codegen.sweep import SweepError, push_sweep

    try:
        mags = _parse_magnitudes(args.magnitudes)
    except ValueError as exc:
        _err(f"push-sweep: {exc}")
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    done = _run_and_save("push-sweep", lambda journal: push_sweep(
        args.base, mags, args.phases, args.workers, progress=progress,
        scheduler=args.scheduler, journal=journal), args.out,
        (SweepError, ScenarioError, ValueError), args.fresh)
    if isinstance(done, int):
        return done
    result, paths = done
    print(result.table())
    failed = sum(r["error"] is not None for r in result.records)
    print(f"  {len(result.records)} runs on {result.workers} workers in {result.wall_s:.1f} s "
          f"(reference included), {failed} raised")
    print(f"  wrote {args.out}/: {', '.join(p.name for p in paths)}")
    return EXIT_OK


def _cmd_family(args: argparse.Namespace) -> int:
    from biped_codegen.overrides import parse_overrides
    from biped_codegen.robustness import FamilyError, run_family

    try:
        overrides = parse_overrides(args.overrides)
    except ValueError as exc:
        _err(f"family: {exc}")
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    done = _run_and_save("family", lambda journal: run_family(
        overrides, args.workers, progress=progress, only=args.only,
        scheduler=args.scheduler, journal=journal), args.out, (FamilyError, ValueError),
        args.fresh)
    if isinstance(done, int):
        return done
    result, path = done
    print(result.table())
    print(f"  {len(result.rows)} runs on {result.workers} workers in {result.wall_s:.1f} s")
    print(f"  wrote {path}")
    return EXIT_OK


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from biped_codegen.montecarlo import MonteCarloError, read_ranges, run_montecarlo
    from biped_codegen.overrides import parse_overrides

    try:
        overrides = parse_overrides(args.overrides)
        ranges = read_ranges(args.config) if args.config is not None else None
    except ValueError as exc:
        _err(f"montecarlo: {exc}")
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    done = _run_and_save("montecarlo", lambda journal: run_montecarlo(
        args.base, args.n, args.seed, ranges, overrides, scheduler=args.scheduler,
        workers=args.workers, progress=progress, paired=args.paired, journal=journal),
        args.out, (MonteCarloError, ValueError), args.fresh)
    if isinstance(done, int):
        return done
    result, paths = done
    print(result.table())
    where = result.scheduler or "local cluster"
    runs = f"{2 * result.n} runs ({result.n} paired)" if result.paired else f"{result.n} runs"
    print(f"  {runs} on {result.workers} workers ({where}) in {result.wall_s:.1f} s")
    print(f"  wrote {args.out}/: {', '.join(p.name for p in paths)}, scenarios/")
    return EXIT_OK


def _cmd_plants(args: argparse.Namespace) -> int:
    from biped_codegen import plants_report

    progress = _stderr_progress(args.quiet)
    done = _run_and_save("plants", lambda journal: plants_report.run(
        args.only, scheduler=args.scheduler, workers=args.workers, progress=progress,
        journal=journal), args.out, (ValueError,), args.fresh)
    if isinstance(done, int):
        return done
    result, paths = done
    print(result.table())
    print(f"  {len(result.rows)} runs in {result.wall_s:.1f} s; wrote "
          f"{', '.join(str(p) for p in paths)}")
    return EXIT_OK


def _cmd_region_report(name: str, args: argparse.Namespace, run, n_runs) -> int:
    """The neighbourhood / departures commands: parse --set, run ``run(overrides,
    progress, journal)`` on the cluster, save, print the table and ``n_runs(result)``."""
    from biped_codegen.overrides import parse_overrides
    from biped_codegen.regions import RegionsError

    try:
        overrides = parse_overrides(args.overrides)
    except ValueError as exc:
        _err(f"{name}: {exc}")
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    done = _run_and_save(name, lambda journal: run(overrides, progress, journal), args.out,
                         (RegionsError, ValueError), args.fresh)
    if isinstance(done, int):
        return done
    result, paths = done
    print(result.table(), end="")
    print(f"  {n_runs(result)} runs on {result.workers} workers in {result.wall_s:.1f} s")
    print(f"  wrote {', '.join(str(p) for p in paths)}")
    return EXIT_OK


def _cmd_neighbourhood(args: argparse.Namespace) -> int:
    from biped_codegen.regions import run_neighbourhood

    return _cmd_region_report("neighbourhood", args, lambda overrides, progress, journal: (
        run_neighbourhood(args.only, args.scenarios, overrides, workers=args.workers,
                          scheduler=args.scheduler, progress=progress, journal=journal)),
        lambda result: len(result.runs))


def _cmd_departures(args: argparse.Namespace) -> int:
    from biped_codegen.regions import run_departures

    return _cmd_region_report("departures", args, lambda overrides, progress, journal: (
        run_departures(args.n, args.seed, args.only, overrides, workers=args.workers,
                       scheduler=args.scheduler, progress=progress, journal=journal)),
        lambda result: sum(len(r) for r in result.runs.values()))


def _cmd_budget(args: argparse.Namespace) -> int:
    import json

    from biped_codegen import budget
    from biped_codegen.compiled import LibraryError
    from biped_codegen.outputs import check_output_dir, write_atomic

    try:
        if args.out is not None:
            check_output_dir(args.out)
        result = budget.report(tuple(args.scale or (1.0, 1.5)),
                               hip_band=None if args.hip_band is None else tuple(args.hip_band),
                               cop_margin=args.cop_margin)
    except LibraryError as exc:
        _err(str(exc))
        return EXIT_LIBRARY
    except ValueError as exc:
        _err(f"budget: {exc}")
        return EXIT_INPUT
    print(result.table(), end="")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "budget.json"
        write_atomic(path, (json.dumps(result.to_dict(), indent=1) + "\n").encode())
        print(f"  wrote {path}")
    return EXIT_OK


def _cmd_gait(args: argparse.Namespace) -> int:
    import json

    from biped_codegen import gait
    from biped_codegen.compiled import LibraryError
    from biped_codegen.outputs import check_output_dir, write_atomic

    try:
        if args.out is not None:
            check_output_dir(args.out)
        result = gait.report(tuple(args.only) if args.only else None,
                             progress=lambda m: print(m, file=sys.stderr, flush=True))
    except LibraryError as exc:
        _err(str(exc))
        return EXIT_LIBRARY
    except ValueError as exc:
        _err(f"gait: {exc}")
        return EXIT_INPUT
    print(gait.table(result), end="")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "gait.json"
        write_atomic(path, (json.dumps(result, indent=1) + "\n").encode())
        print(f"  wrote {path}")
    return EXIT_OK


def _cmd_push_recovery(args: argparse.Namespace) -> int:
    from biped_codegen import recovery
    from biped_codegen.overrides import parse_overrides

    try:
        if args.n is not None and args.n < 1:
            raise ValueError(f"--n: must be >= 1, got {args.n}")
        if args.steps < 1:
            raise ValueError(f"--steps: must be >= 1, got {args.steps}")
        fields = parse_overrides(args.overrides)
        if "steps" in fields:
            raise ValueError("--set steps: give the number of steps as --steps N")
        fields["steps"] = args.steps
        scenarios = recovery.read_draws(args.source, args.n)
    except ValueError as exc:
        _err(f"push-recovery: {exc}")
        return EXIT_INPUT
    progress = _stderr_progress(args.quiet)
    done = _run_and_save("push-recovery", lambda journal: recovery.run_study(
        scenarios, fields, args.scheduler, args.workers, progress=progress, journal=journal,
        source=str(args.source)), args.out, (ValueError, RuntimeError), args.fresh)
    if isinstance(done, int):
        return done
    result, path = done
    print(result.table(), end="")
    print(f"  {result.summary['draws']} draws on {result.workers} workers in "
          f"{result.wall_s:.1f} s")
    print(f"  wrote {path}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``biped``; returns the exit code (0 ok, 1 library, 2 bad input, 130 a
    report interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "bench":  # all further arguments belong to the bench module
        from biped_codegen import bench

        try:
            return int(bench.main(argv[1:]) or 0)
        except SystemExit as exc:  # its argparse: --help or a usage error
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if args.command == "scenarios":
        return _cmd_scenarios()
    if args.command == "simulate":
        return _cmd_simulate(args)
    if args.command == "compare":
        return _cmd_compare(args)
    if args.command == "figures":
        return _cmd_figures(args)
    if args.command == "push-sweep":
        return _cmd_push_sweep(args)
    if args.command == "family":
        return _cmd_family(args)
    if args.command == "montecarlo":
        return _cmd_montecarlo(args)
    if args.command == "plants":
        return _cmd_plants(args)
    if args.command == "neighbourhood":
        return _cmd_neighbourhood(args)
    if args.command == "departures":
        return _cmd_departures(args)
    if args.command == "budget":
        return _cmd_budget(args)
    if args.command == "gait":
        return _cmd_gait(args)
    if args.command == "push-recovery":
        return _cmd_push_recovery(args)
    parser.error(f"unknown command {args.command!r}")  # pragma: no cover
    return EXIT_INPUT  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
