"""`rallypoint simulate CONFIG`: the centralised reference run, summary.json and figures."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from rallypoint.cli.common import load_resolved, positive_float
from rallypoint.model.law import LawError
from rallypoint.model.metrics import assess
from rallypoint.model.reference import SimResult
from rallypoint.report.figures import write_run_figures
from rallypoint.report.summary import json_safe, outcome_fields, write_json
from rallypoint.scenario.reference_run import reference_run
from rallypoint.scenario.resolve import Resolved, conventional_variant, resolve

__all__ = ["add_parser", "render_summary", "run", "run_reference", "summarise"]


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "simulate",
        help="run the centralised sampled reference (no network) and write figures",
        description="Run the whole fleet in one process, sampled exactly as the vehicles run "
        "it, and write summary.json, paper-style PNG figures and reference.rrd (the live "
        "dashboard's Rerun layout, to open beside a run's recording.rrd).",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument("--out", type=Path, help="output directory (default runs/<name>-simulate)")
    p.add_argument("--duration", type=positive_float, help="override timing.duration [s]")
    p.add_argument("--sample-period", type=positive_float, help="override timing.sample_period [s]")
    p.add_argument(
        "--compare", choices=["conventional"], help="also run the paper's drifting baseline"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--no-rerun",
        action="store_true",
        help="skip reference.rrd (the run in the live dashboard's Rerun layout)",
    )
    p.add_argument("--json", action="store_true", help="print summary.json to stdout")
    p.set_defaults(run=run)


def run_reference(res: Resolved) -> SimResult:
    """The sampled reference run of a resolved scenario, whichever law it runs
    (:func:`rallypoint.scenario.reference_run.reference_run`); a user law breaking its
    contract raises :class:`~rallypoint.model.law.LawError`."""
    return reference_run(res, record_every=res.scenario.timing.record_every)


def summarise(res: Resolved, sim: SimResult, wall: float) -> dict[str, Any]:
    """The summary.json body of one reference run. A user law: ``controller`` is the
    reference as written and ``law`` its class; the prediction is the law's own (None
    without ``predict``: the verdict then rests on spread and speed alone)."""
    predicted = res.predicted_stop
    out = assess(sim.trajectory, res.tolerances, predicted)
    user = res.user_law is not None
    return {
        "scenario": res.scenario.name,
        "controller": res.scenario.controller if user else res.design.controller.value,
        **({"law": res.law_name} if user else {}),
        "mode": "reference",
        "vehicles": res.topology.n,
        "sample_period": res.law.sample_period,
        "duration": res.scenario.timing.duration,
        "steps": sim.steps,
        **outcome_fields(out, predicted),
        "predicted_agreement_continuous": res.predicted_stop_continuous,
        "max_spread": float(sim.trajectory.spread.max()),
        "wall_time_s": wall,
    }


def run(args: argparse.Namespace) -> int:
    """Simulate, write outputs; exit 0 if converged, 1 if not."""
    overrides = {"timing.duration": args.duration, "timing.sample_period": args.sample_period}
    res = load_resolved(args.config, overrides)
    out_dir: Path = args.out or Path("runs") / f"{res.scenario.name}-simulate"
    t0 = time.perf_counter()
    try:
        sim = run_reference(res)
    except LawError as exc:  # the user law broke its contract: one line, as a dead vehicle
        print(f"rallypoint simulate: error: {exc}", file=sys.stderr)
        return 1
    summary = summarise(res, sim, time.perf_counter() - t0)
    compare = None
    if args.compare:
        conv = resolve(conventional_variant(res.scenario))
        t1 = time.perf_counter()
        conv_sim = run_reference(conv)
        summary["compare"] = summarise(conv, conv_sim, time.perf_counter() - t1)
        compare = conv_sim.trajectory
    figures: list[Path] = []
    if not args.no_figures:
        figures = write_run_figures(
            sim.trajectory,
            out_dir,
            name=res.scenario.name,
            predicted_stop=res.predicted_stop if res.profile is None else None,
            compare=compare,
            tolerances=res.tolerances,
        )
    summary["figures"] = [p.name for p in figures]
    if not args.no_rerun:
        from rallypoint.dashboard.from_trajectory import facts_of, write_trajectory_rrd

        rrd = write_trajectory_rrd(
            sim.trajectory,
            facts_of(res),
            out_dir / "reference.rrd",
            recording=f"{res.scenario.name}-reference",
        )
        summary["recording"] = rrd.name
    path = write_json(out_dir / "summary.json", summary)
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
    else:
        print(render_summary(summary, path))
    return 0 if summary["converged"] else 1


def render_summary(s: dict[str, Any], path: Path) -> str:
    """A short human-readable verdict."""
    pa = s["predicted_agreement"]
    lines = [
        f"{s['scenario']} ({s['controller']}"
        + (f", law {s['law']}" if "law" in s else "")
        + f", N = {s['vehicles']}, {s['steps']} steps of "
        f"{s['sample_period'] * 1e3:g} ms, {s['wall_time_s']:.2f} s wall)",
        f"  reached {s['reached_agreement']:.6f}"
        + (
            f", predicted {pa:.6f} (error {s['stop_error']:.2e})"
            if pa is not None
            else (", no prediction" if "law" in s else "")
        )
        + f"; spread {s['final_spread']:.2e}, max |v| {s['final_max_speed']:.2e}",
        f"  settling time {s['settling_time']:.2f} s"
        if s["settling_time"] is not None
        else "  never settled",
        f"  converged: {'yes' if s['converged'] else 'NO'}",
    ]
    if "compare" in s:
        c = s["compare"]
        lines.append(
            f"  conventional: converged {'yes' if c['converged'] else 'NO'}, final max |v| "
            f"{c['final_max_speed']:.3g}, mean x {c['reached_agreement']:.4g} (drifts, paper §5.2)"
        )
    lines.append(f"  wrote {path}")
    return "\n".join(lines)
