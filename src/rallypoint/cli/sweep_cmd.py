"""`rallypoint sweep CONFIG --loss 0,0.1,0.3,0.5 --delay 0,20ms,50ms,100ms`: a grid of fleets.

Every (loss, delay, seed) is a real fleet: ``rallypoint up`` in a subprocess with a unique
``--fleet`` name and its own runs folder under ``OUT/runs/``; up to ``--jobs`` at once. Writes
``OUT/sweep.csv`` (one row per run), ``OUT/sweep.json`` (the same plus per-cell aggregates
over seeds and the predicted delay margin of ``rallypoint design``) and three heatmaps.
``--staleness hold,predict,aligned`` makes the policy an axis too (every run gets
``--staleness P``): three heatmaps per policy, each with that policy's own margin.
Before the first run, every cell whose impairment is random gets its stop point's predicted
distribution (``--stop-samples`` lockstep runs of the model, sweep/prediction.py); each run
is judged against its cell's 90 % interval, ``stop_calibration.png`` draws them, and the
calibration (the share of runs inside) is printed and in sweep.json. A run that did not
converge says whether it diverged, did not settle in time, or neither.
Exit 0 when the grid completed (whether or not every cell converged), 1 on Ctrl-C (the
finished runs are kept), 2 for bad input.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from rallypoint.cli.common import load_resolved, positive_float
from rallypoint.cli.up_cmd import up_supports
from rallypoint.scenario.load import load_scenario
from rallypoint.sweep.grid import (
    SweepMeta,
    format_delay,
    parse_delay,
    parse_delays,
    parse_losses,
    parse_policies,
)
from rallypoint.sweep.loop import SweepResult, run_sweep
from rallypoint.sweep.margin import DesignProbe
from rallypoint.sweep.outputs import write_heatmaps
from rallypoint.sweep.prediction import PREDICTION_SAMPLES, SweepModel
from rallypoint.sweep.results import calibration
from rallypoint.sweep.run import UpRunner
from rallypoint.sweep.stop_figure import write_stop_figure

__all__ = ["CHILD_ENV", "DEFAULT_DELAY", "DEFAULT_LOSS", "add_parser", "run"]

DEFAULT_LOSS = "0,0.1,0.3,0.5"
DEFAULT_DELAY = "0,20ms,50ms,100ms"
# Each run is several single-threaded processes: BLAS thread pools only fight over the cores.
CHILD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _arg_type(parse: Any, what: str) -> Any:
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = what
    return convert


def _positive_int(text: str) -> int:
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if val < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return val


def _nonnegative_int(text: str) -> int:
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if val < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return val


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def add_parser(sub: Any) -> None:
    """Register the sub-command."""
    p = sub.add_parser(
        "sweep",
        help="run a loss × delay grid of fleets; CSV, JSON and heatmaps",
        description="Run the fleet once per (loss, delay, seed) of a grid, each a real fleet "
        "of processes (`rallypoint up` with --loss/--delay/--seed), several at once; write "
        "sweep.csv, sweep.json (per run and per cell over seeds) and heatmaps of the converged "
        "fraction, settling time and stop-point error with the predicted delay margin of "
        "`rallypoint design` drawn on them. Exit 0 when the grid completed, 1 on Ctrl-C "
        "(finished runs are kept), 2 for bad input.",
    )
    p.add_argument("config", help="scenario TOML file")
    p.add_argument(
        "--loss",
        type=_arg_type(parse_losses, "loss list"),
        default=parse_losses(DEFAULT_LOSS),
        help=f"comma list of loss probabilities in [0, 1) (default {DEFAULT_LOSS})",
    )
    p.add_argument(
        "--delay",
        type=_arg_type(parse_delays, "delay list"),
        default=parse_delays(DEFAULT_DELAY),
        help=f"comma list of fixed delays: 0, 20ms, 0.05s, 250us (default {DEFAULT_DELAY})",
    )
    p.add_argument(
        "--jitter",
        type=_arg_type(parse_delay, "jitter"),
        default=0.0,
        help="delay jitter for every run (default 0)",
    )
    p.add_argument(
        "--staleness",
        type=_arg_type(parse_policies, "staleness list"),
        help="comma list of staleness policies to sweep, e.g. hold,predict,aligned "
        "(default: the scenario's policy, not swept)",
    )
    p.add_argument("--seeds", type=_positive_int, default=1, help="seeds per cell (default 1)")
    p.add_argument("--seed", type=_int, help="first seed (default: the scenario's seed)")
    p.add_argument(
        "--clock", choices=["lockstep", "realtime"], default="lockstep", help="default lockstep"
    )
    p.add_argument("--duration", type=positive_float, help="simulated seconds per run")
    p.add_argument(
        "--jobs",
        type=_positive_int,
        default=os.cpu_count() or 1,
        help="runs at once (default: the core count)",
    )
    p.add_argument("--out", type=Path, help="output folder (default sweeps/<scenario>-<time>)")
    p.add_argument(
        "--run-timeout",
        type=positive_float,
        default=600.0,
        help="wall seconds before one run is stopped and counted as failed (default 600)",
    )
    p.add_argument(
        "--stop-samples",
        type=_nonnegative_int,
        default=PREDICTION_SAMPLES,
        help="lockstep runs of the model per random cell for the predicted stop distribution "
        f"(default {PREDICTION_SAMPLES}; 0: no prediction)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="run even if a pre-flight check FAILs")
    p.set_defaults(run=run)


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM stops the sweep the way Ctrl-C does (finished runs kept, children stopped)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _table(result: SweepResult, swept: bool) -> str:
    head = f"{'policy':>8} " if swept else ""
    lines = [
        f"{head}{'loss':>6} {'delay':>8} {'conv':>6} {'settling s':>10} {'spread':>9} "
        f"{'|stop err|':>10} {'meas. loss':>10} {'meas. delay':>11} {'in 90 %':>9}"
    ]

    def f(x: float | None, fmt: str) -> str:
        return "-" if x is None else format(x, fmt)

    for c in result.cells:
        if not c.runs:
            continue
        inside = f"{c.stop_inside}/{c.stop_judged}" if c.stop_judged else "-"
        why = f"  {c.status_reason}" if c.status_reason else ""
        lines.append(
            (f"{c.staleness:>8} " if swept else "")
            + f"{c.loss:>6g} {format_delay(c.delay_s):>8} {f'{c.converged}/{c.runs}':>6} "
            f"{f(c.settling_time_mean, '.2f'):>10} {f(c.final_spread_mean, '.2e'):>9} "
            f"{f(c.stop_error_abs_mean, '.2e'):>10} {f(c.measured_loss_mean, '.4f'):>10} "
            f"{f(c.mean_delay_s_mean, '.4f'):>11} {inside:>9}{why}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the grid; print a table per cell and where the files are."""
    overrides = {"timing.duration": args.duration, "timing.clock": args.clock}
    res = load_resolved(args.config, overrides)  # bad scenario: one line, exit 2 (main)
    scn = res.scenario
    for policy in args.staleness or []:
        # A policy the scenario rejects (aligned with a leader) fails here, not in every run.
        load_scenario(args.config, {"network.staleness": policy})
    first_seed = args.seed if args.seed is not None else int(scn.seed)
    out: Path = args.out or Path("sweeps") / (
        f"{scn.name}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}"
    )
    from rallypoint.cli.check_cmd import sweep_gate

    at_once = min(args.jobs, len(args.loss) * len(args.delay) * args.seeds)
    if not sweep_gate(res, out / "runs", at_once, force=args.force):
        return 2
    meta = SweepMeta(
        scenario=scn.name,
        config=str(args.config),
        clock=args.clock,
        duration=args.duration,
        losses=list(args.loss),
        delays_s=list(args.delay),
        seeds=list(range(first_seed, first_seed + args.seeds)),
        jitter_s=args.jitter,
        jobs=args.jobs,
        sample_period=float(scn.timing.sample_period),
        staleness=str(scn.network.staleness),
        policies=list(args.staleness) if args.staleness else None,
    )
    env = {k: v for k, v in CHILD_ENV.items() if k not in os.environ}
    runner = UpRunner(
        str(args.config),
        out / "runs",
        clock=args.clock,
        duration=args.duration,
        jitter_s=args.jitter,
        no_dashboard=up_supports("--no-dashboard"),
        timeout_s=args.run_timeout,
        env=env,
    )
    n_runs = meta.run_count()
    axis = f"{len(meta.policies)} staleness × " if meta.policies else ""
    print(
        f"rallypoint sweep: {scn.name}, {axis}{len(meta.losses)} loss × {len(meta.delays_s)} delay "
        f"× {len(meta.seeds)} seed{'s' if len(meta.seeds) != 1 else ''} = {n_runs} runs, "
        f"{args.clock}, {args.jobs} at once, into {out}",
        file=sys.stderr,
    )
    model = SweepModel(str(args.config), meta, samples=args.stop_samples)
    with _sigterm_as_interrupt():
        probe = DesignProbe(str(args.config), out, env={**os.environ, **env})
        result = run_sweep(
            meta,
            runner,
            out,
            margin_source=probe,
            progress=None if args.quiet else sys.stderr,
            model=model,
        )
        pngs = write_heatmaps(out, meta, result.cells, result.margin)
        stop_png = write_stop_figure(out, meta, result.records, model)
        if stop_png is not None:
            pngs.append(stop_png)
    if result.abort_error is not None:
        print(f"rallypoint sweep: error: {result.abort_error}", file=sys.stderr)
        return 2
    print(_table(result, meta.policies is not None))
    for policy in meta.policy_axis:
        own = result.margin.for_policy(policy) if result.margin is not None else None
        if own is not None and own.seconds is not None:
            print(
                f"predicted delay margin ({policy}): {own.periods} periods = "
                f"{format_delay(own.seconds)}"
            )
        elif own is not None and own.error:
            print(f"predicted delay margin ({policy}): unknown ({own.error})")
    if model.distributions():
        for policy in meta.policy_axis if meta.policies is not None else []:
            print(f"stop calibration ({policy}): {calibration(result.records, policy).line()}")
        print(
            f"stop calibration: {calibration(result.records).line()}; predicted from "
            f"{model.samples} lockstep runs per random cell in {model.seconds:.1f} s"
        )
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, " + ", ".join(p.name for p in pngs))
    if result.interrupted:
        print(
            f"rallypoint sweep: interrupted; kept {len(result.records)} of {n_runs} runs",
            file=sys.stderr,
        )
        return 1
    return 0
