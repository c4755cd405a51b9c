"""`rallypoint sweep`: grid expansion, parsing, files, aggregates, heatmaps, Ctrl-C.

The fast tests drive the real sweep loop (``run_sweep``) with a fake runner that finishes
runs after a few polls with made-up summaries. The slow ones run real fleets:
a 2 × 2 sweep of paper-leaderless (measured loss against the configured one) and a sweep
that is Ctrl-C'd after its first run finished (kept rows, no process left, checked by pid).

Measured-loss bound: over ``n`` messages with i.i.d. loss ``p`` the measured fraction has
standard deviation ``sqrt(p (1 - p) / n)``; the test allows 5 of them (a false failure
about once in 1.7 million runs). With no loss configured it must be exactly 0.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from matplotlib import image as mpimg
from matplotlib.lines import Line2D
from matplotlib.text import Annotation, Text

from rallypoint.cli.main import main
from rallypoint.report.heatmaps import (
    MARGIN_GID,
    HeatmapSpec,
    colorbar_label,
    margin_position,
    plot_heatmap,
)
from rallypoint.sweep.grid import (
    RunSpec,
    SweepMeta,
    expand_grid,
    format_delay,
    parse_delay,
    parse_delays,
    parse_losses,
    parse_policies,
)
from rallypoint.sweep.loop import run_sweep
from rallypoint.sweep.margin import FixedMargin, Margin
from rallypoint.sweep.outputs import HEATMAP_FILES, heatmap_files, write_heatmaps
from rallypoint.sweep.results import CSV_COLUMNS, RunOutcome, aggregate, record_from_outcome
from rallypoint.sweep.run import UpRunner
from rallypoint.sweep.stop_figure import STOP_FIGURE

REPO = Path(__file__).resolve().parents[1]
LEADERLESS = REPO / "configs" / "paper-leaderless.toml"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
T_S = 0.01  # paper-leaderless sample period

# ---------------------------------------------------------------- parsing


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("0", 0.0),
        ("20ms", 0.02),
        ("0.05s", 0.05),
        ("250us", 250e-6),
        ("1.5s", 1.5),
        (" 100 ms ", 0.1),
        ("1e-3s", 1e-3),
    ],
)
def test_parse_delay(text: str, seconds: float) -> None:
    assert parse_delay(text) == pytest.approx(seconds, rel=1e-12, abs=0)


@pytest.mark.parametrize(
    "text", ["", "ms", "20xs", "-1ms", "nan", "inf", "20 m s", "1,2", "1.5", "1e999s"]
)
def test_parse_delay_rejects(text: str) -> None:
    with pytest.raises(ValueError, match=r"expected a (finite )?duration"):
        parse_delay(text)


def test_parse_lists() -> None:
    assert parse_losses("0,0.1,0.3,0.5") == [0.0, 0.1, 0.3, 0.5]
    assert parse_losses("0.3, 0") == [0.0, 0.3]  # sorted
    assert parse_delays("0,20ms,50ms,100ms") == pytest.approx([0.0, 0.02, 0.05, 0.1])
    assert parse_delays("0.1s,20ms") == pytest.approx([0.02, 0.1])


@pytest.mark.parametrize("text", ["1", "-0.1", "a", "0,,0.1", "", "0,0", "1.0", "nan"])
def test_parse_losses_rejects(text: str) -> None:
    with pytest.raises(ValueError):
        parse_losses(text)


@pytest.mark.parametrize("text", ["0,,20ms", "20ms,0.02s", "x"])
def test_parse_delays_rejects(text: str) -> None:
    with pytest.raises(ValueError):
        parse_delays(text)


def test_format_delay_round_trips() -> None:
    assert format_delay(0.0) == "0"
    assert format_delay(0.02) == "20ms"
    assert format_delay(1.5) == "1.5s"
    for d in [0.02, 0.05, 0.1, 250e-6, 1.5, 0.41, 1e-9]:
        assert parse_delay(format_delay(d)) == pytest.approx(d, rel=1e-9)


@pytest.mark.parametrize(
    "argv",
    [
        ["--loss", "0,1"],
        ["--loss", "0,0.1,x"],
        ["--loss", "-0.2"],
        ["--delay", "0,20xs"],
        ["--delay", "0,,20ms"],
        ["--seeds", "0"],
        ["--jobs", "-1"],
        ["--clock", "sometimes"],
        ["--staleness", "hold,bogus"],
        ["--staleness", "hold,hold"],
        ["--staleness", ""],
        ["--stop-samples", "-1"],
        ["--stop-samples", "many"],
    ],
)
def test_bad_flags_one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", str(LEADERLESS), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rallypoint sweep: error:"), err
    assert len(err.splitlines()) == 1, err


def test_bad_config_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")])
    assert code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- the grid


def test_expand_grid() -> None:
    losses, delays, seeds = [0.0, 0.1, 0.3, 0.5], [0.0, 0.02, 0.05, 0.1], [0, 1, 2]
    specs = expand_grid(losses, delays, seeds)
    assert len(specs) == 48
    assert [s.index for s in specs] == list(range(48))
    assert {(s.loss, s.delay_s, s.seed) for s in specs} == {
        (p, d, s) for p in losses for d in delays for s in seeds
    }
    assert len({s.tag for s in specs}) == 48
    # Cell by cell, seeds innermost: a cell's runs are adjacent (the bar counts cells).
    assert [(s.loss, s.delay_s) for s in specs[:3]] == [(0.0, 0.0)] * 3
    assert specs[3].delay_s == 0.02
    for s in specs:
        assert losses[s.loss_index] == s.loss and delays[s.delay_index] == s.delay_s


def test_up_command_line(tmp_path: Path) -> None:
    runner = UpRunner(str(LEADERLESS), tmp_path, clock="lockstep", duration=8.0, jitter_s=0.0)
    specs = expand_grid([0.0, 0.3], [0.0, 0.05], [0, 1])
    cmds = [runner.command(s, tmp_path / s.tag) for s in specs]

    def flag(cmd: list[str], name: str) -> str:
        return cmd[cmd.index(name) + 1]

    assert cmds[0][3:5] == ["up", str(LEADERLESS)]
    assert {flag(c, "--fleet") for c in cmds} == {f"sweep-{runner.token}-{i}" for i in range(8)}
    last = cmds[-1]
    assert flag(last, "--clock") == "lockstep"
    assert float(flag(last, "--loss")) == 0.3
    assert parse_delay(flag(last, "--delay")) == pytest.approx(0.05)
    assert flag(last, "--seed") == "1"
    assert flag(last, "--jitter") == "0"
    assert float(flag(last, "--duration")) == 8.0
    assert "--quiet" in last and "--no-dashboard" in last
    assert flag(last, "--runs") == str(tmp_path / specs[-1].tag)
    other = UpRunner(str(LEADERLESS), tmp_path, no_dashboard=False)
    assert "--no-dashboard" not in other.command(specs[0], tmp_path)
    assert "--duration" not in other.command(specs[0], tmp_path)
    assert other.token != runner.token  # two sweeps never share a fleet name


FAKE_UP = """
import json, sys, time
from pathlib import Path
args = sys.argv[1:]
runs = Path(args[args.index("--runs") + 1])
loss = float(args[args.index("--loss") + 1])
if loss == 0.9:
    print("rallypoint up: error: argument --loss: rejected", file=sys.stderr)
    sys.exit(2)
if loss == 0.5:
    time.sleep(120)
run = runs / "fake-run-0001"
run.mkdir(parents=True)
summary = {"converged": True, "settling_time": 3.0, "final_spread": 1e-5, "stop_error": 1e-9,
           "interrupted": False, "network": {"totals": {"sent": 10, "dropped": 1,
           "delivered": 9, "measured_loss": 0.1, "mean_delay_s": 0.02}}}
(run / "summary.json").write_text(json.dumps(summary))
print("done")
"""


def _poll_until(handle: Any, timeout: float = 60.0) -> RunOutcome:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = handle.poll()
        if out is not None:
            return cast(RunOutcome, out)
        time.sleep(0.02)
    raise AssertionError("the run did not finish")


def test_up_runner_processes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """UpRunner with a stand-in for `up`: summary read back, stop and timeout by pid."""
    script = tmp_path / "fake_up.py"
    script.write_text(FAKE_UP)
    runner = UpRunner(str(LEADERLESS), tmp_path / "runs", timeout_s=60.0)
    real = runner.command
    monkeypatch.setattr(
        runner, "command", lambda spec, runs: [sys.executable, str(script), *real(spec, runs)[4:]]
    )
    specs = expand_grid([0.1, 0.5, 0.9], [0.02], [0])

    out = _poll_until(runner.start(specs[0]))
    assert out.exit_code == 0 and not out.interrupted and out.error is None
    assert out.summary is not None and out.summary["converged"] is True
    assert out.run_dir == tmp_path / "runs" / specs[0].tag / "fake-run-0001"
    rec = record_from_outcome(specs[0], out, tmp_path)
    assert rec.measured_loss == 0.1 and rec.sent == 10 and rec.mean_delay_s == 0.02
    assert "done" in (tmp_path / "runs" / specs[0].tag / "up.log").read_text()

    slow = runner.start(specs[1])
    pid = cast(Any, slow).proc.pid
    assert slow.poll() is None
    runner.stop([])  # stops every run of the runner still going, even one not handed in
    out = _poll_until(slow)
    assert out.interrupted and out.summary is None
    assert not _alive({pid})

    runner.timeout_s = 0.3
    late = runner.start(specs[1])
    out = _poll_until(late)
    assert not out.interrupted and out.error is not None and "timed out" in out.error
    assert not _alive({cast(Any, late).proc.pid})

    out = _poll_until(runner.start(specs[2]))
    assert out.exit_code == 2 and out.summary is None
    assert out.error == "rallypoint up: error: argument --loss: rejected"


# ---------------------------------------------------------------- a fake runner


def fake_summary(spec: RunSpec) -> dict[str, Any]:
    """A made-up summary.json: seed 1 at loss 0.5 does not converge."""
    converged = not (spec.loss == 0.5 and spec.seed == 1)
    sent = 1000
    dropped = round(spec.loss * sent) + spec.seed
    return {
        "converged": converged,
        "settling_time": 30.0 + 10 * spec.loss + spec.seed if converged else None,
        "final_spread": 1e-4 * (1 + spec.seed) if converged else 3.0,
        "stop_error": -1e-3 * (1 + spec.seed) * (1 + spec.loss),
        "predicted_agreement": 40.0,
        "reached_agreement": 40.0,
        "sample_period": T_S,
        "network": {
            "totals": {
                "sent": sent,
                "delivered": sent - dropped,
                "dropped": dropped,
                "delayed": sent if spec.delay_s else 0,
                "duplicated": 0,
                "reordered": 0,
                "measured_loss": dropped / sent,
                "mean_delay_s": spec.delay_s,
            },
            "links": {},
        },
    }


@dataclass
class FakeHandle:
    spec: RunSpec
    runner: FakeRunner
    polls_left: int
    stopped: bool = False

    def poll(self) -> RunOutcome | None:
        if self.stopped:
            return RunOutcome(1, None, None, "stopped", interrupted=True)
        self.polls_left -= 1
        if self.polls_left > 0:
            return None
        return self.runner.finish(self)


@dataclass
class FakeRunner:
    """Finishes each run after ``polls`` polls with ``outcome(spec)``."""

    outcome: Callable[[RunSpec], RunOutcome]
    polls: int = 3
    interrupt_after: int | None = None  # raise KeyboardInterrupt when this many finished
    started: list[RunSpec] = field(default_factory=list)
    live: list[FakeHandle] = field(default_factory=list)
    finished: int = 0
    max_live: int = 0
    stopped: list[RunSpec] = field(default_factory=list)

    def start(self, spec: RunSpec) -> FakeHandle:
        h = FakeHandle(spec, self, self.polls + (spec.index % 2))
        self.started.append(spec)
        self.live.append(h)
        self.max_live = max(self.max_live, len(self.live))
        return h

    def finish(self, h: FakeHandle) -> RunOutcome | None:
        if self.interrupt_after is not None and self.finished >= self.interrupt_after:
            raise KeyboardInterrupt  # Ctrl-C arrives while the sweep polls
        self.live.remove(h)
        self.finished += 1
        return self.outcome(h.spec)

    def stop(self, handles: Sequence[Any]) -> None:
        for h in handles:
            h.stopped = True
            self.stopped.append(h.spec)
            if h in self.live:
                self.live.remove(h)


def ok_outcome(spec: RunSpec) -> RunOutcome:
    s = fake_summary(spec)
    return RunOutcome(0 if s["converged"] else 1, s, Path("/nowhere") / spec.tag, wall_s=1.0)


def meta(losses: list[float], delays: list[float], seeds: int, jobs: int = 2) -> SweepMeta:
    return SweepMeta(
        scenario="fake",
        config="fake.toml",
        clock="lockstep",
        duration=8.0,
        losses=losses,
        delays_s=delays,
        seeds=list(range(seeds)),
        jitter_s=0.0,
        jobs=jobs,
        sample_period=T_S,
    )


MARGIN = FixedMargin(Margin(periods=41, sample_period=T_S))


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_fake_sweep_files_and_aggregates(tmp_path: Path) -> None:
    m = meta([0.0, 0.5], [0.0, 0.05], seeds=2, jobs=3)
    runner = FakeRunner(ok_outcome)
    stream = io.StringIO()
    res = run_sweep(m, runner, tmp_path, margin_source=MARGIN, progress=stream, poll_s=0)
    assert res.complete and not res.interrupted and res.abort_error is None
    assert len(runner.started) == 8 and runner.max_live == 3  # --jobs honoured, and used

    rows = read_csv(tmp_path / "sweep.csv")
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == 8
    # Grid order whatever the completion order: loss, delay, seed.
    keys = [(float(r["loss"]), float(r["delay_s"]), int(r["seed"])) for r in rows]
    assert keys == sorted(keys)
    r = next(r for r in rows if r["loss"] == "0.5" and r["seed"] == "1" and r["delay_s"] == "0.05")
    assert r["converged"] == "false" and r["status"] == "not converged"
    assert r["settling_time"] == "" and float(r["final_spread"]) == 3.0
    assert float(r["measured_loss"]) == pytest.approx(0.501)
    assert float(r["mean_delay_s"]) == pytest.approx(0.05)
    assert int(r["sent"]) == 1000 and int(r["dropped"]) == 501

    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["complete"] is True and doc["interrupted"] is False
    assert doc["runs_expected"] == doc["runs_finished"] == 8
    assert doc["delay_margin_periods"] == 41
    assert doc["delay_margin_s"] == pytest.approx(0.41)
    assert doc["losses"] == [0.0, 0.5] and doc["delays_s"] == [0.0, 0.05]
    assert len(doc["runs"]) == 8 and len(doc["cells"]) == 4
    cell = next(c for c in doc["cells"] if c["loss"] == 0.5 and c["delay_s"] == 0.05)
    assert cell["runs"] == 2 and cell["converged"] == 1
    assert cell["converged_fraction"] == 0.5
    assert cell["settling_time_mean"] == pytest.approx(35.0)  # the converged seed only
    assert cell["final_spread_mean"] == pytest.approx((1e-4 + 3.0) / 2)
    assert cell["final_spread_max"] == 3.0
    assert cell["stop_error_abs_mean"] == pytest.approx(1.5e-3 * 1.5)  # |.| of seeds 0 and 1
    assert cell["measured_loss_mean"] == pytest.approx(0.5005)
    assert cell["mean_delay_s_mean"] == pytest.approx(0.05)
    clean = next(c for c in doc["cells"] if c["loss"] == 0.0 and c["delay_s"] == 0.0)
    assert clean["converged_fraction"] == 1.0
    assert clean["settling_time_mean"] == pytest.approx(30.5)
    assert clean["settling_time_max"] == pytest.approx(31.0)

    for name in HEATMAP_FILES:  # run_sweep itself writes no figures
        assert not (tmp_path / name).exists()
    bar = stream.getvalue()
    assert "4/4 cells, 8/8 runs" in bar
    assert "[" + "#" * 30 + "]" in bar


def test_aggregate_empty_and_failed_cells() -> None:
    specs = expand_grid([0.0, 0.3], [0.0], [0, 1])
    recs = [record_from_outcome(specs[0], ok_outcome(specs[0]))]
    recs.append(record_from_outcome(specs[1], RunOutcome(1, None, None, "died")))
    cells = aggregate(recs, [0.0, 0.3], [0.0])
    assert [c.loss for c in cells] == [0.0, 0.3]
    first, empty = cells
    assert first.runs == 2 and first.failed == 1 and first.converged == 1
    assert first.converged_fraction == 0.5
    assert empty.runs == 0 and empty.converged_fraction is None
    assert empty.settling_time_mean is None and empty.measured_loss_mean is None


def test_record_from_summary_without_network() -> None:
    spec = expand_grid([0.1], [0.02], [7])[0]
    summary = {"converged": True, "settling_time": 12.5, "final_spread": 1e-5, "stop_error": 0.0}
    rec = record_from_outcome(spec, RunOutcome(0, summary, Path("/o/runs/x/run"), wall_s=2.0))
    assert rec.converged and rec.status == "converged" and rec.seed == 7
    assert rec.measured_loss is None and rec.sent is None
    rel = record_from_outcome(spec, RunOutcome(0, summary, Path("/o/runs/x/run")), Path("/o"))
    assert rel.run_dir == "runs/x/run"
    assert rec.process_faults is None and rec.vehicles_lost is None


def test_a_record_counts_the_process_faults_and_the_vehicles_left_behind() -> None:
    spec = expand_grid([0.0], [0.0], [1])[0]
    summary = {
        "converged": True,
        "faults": [{"process": "vehicle-3", "what": "killed by SIGKILL"}],
        "lost_vehicles": {"3": 501},
    }
    rec = record_from_outcome(spec, RunOutcome(0, summary, None))
    assert (rec.process_faults, rec.vehicles_lost) == (1, 1)


def test_failed_run_is_a_row_and_the_sweep_completes(tmp_path: Path) -> None:
    def outcome(spec: RunSpec) -> RunOutcome:
        if spec.loss == 0.3:
            return RunOutcome(1, None, None, "vehicle-3 died")
        return ok_outcome(spec)

    res = run_sweep(
        meta([0.0, 0.3], [0.0], 1), FakeRunner(outcome), tmp_path, margin_source=MARGIN, poll_s=0
    )
    assert res.complete
    rows = read_csv(tmp_path / "sweep.csv")
    assert [r["status"] for r in rows] == ["converged", "failed"]
    assert rows[1]["error"] == "vehicle-3 died" and rows[1]["converged"] == "false"


def test_bad_input_from_up_aborts(tmp_path: Path) -> None:
    def outcome(spec: RunSpec) -> RunOutcome:
        return RunOutcome(2, None, None, "rallypoint up: error: argument --loss: nope")

    runner = FakeRunner(outcome)
    res = run_sweep(meta([0.0, 0.3], [0.0, 0.05], 1), runner, tmp_path, margin_source=MARGIN)
    assert not res.complete and res.abort_error is not None
    assert "argument --loss: nope" in res.abort_error
    assert len(runner.started) == 2  # nothing new started after the first rejection
    assert runner.stopped  # the other running one was stopped
    assert json.loads((tmp_path / "sweep.json").read_text())["error"] == res.abort_error


def test_ctrl_c_keeps_finished_runs(tmp_path: Path) -> None:
    runner = FakeRunner(ok_outcome, interrupt_after=3)
    res = run_sweep(
        meta([0.0, 0.1, 0.3], [0.0, 0.05], 1), runner, tmp_path, margin_source=MARGIN, poll_s=0
    )
    assert res.interrupted and not res.complete
    assert len(res.records) == 3
    assert runner.stopped and not runner.live  # every running run was stopped
    assert len(runner.started) < 6
    rows = read_csv(tmp_path / "sweep.csv")
    assert len(rows) == 3
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["interrupted"] is True and doc["complete"] is False
    assert doc["runs_finished"] == 3 and doc["runs_expected"] == 6


# ---------------------------------------------------------------- heatmaps


def test_margin_position() -> None:
    delays = [0.0, 0.02, 0.05, 0.1]
    assert margin_position(delays, 0.035) == (pytest.approx(1.5), 0)
    assert margin_position(delays, 0.05) == (pytest.approx(2.0), 0)
    assert margin_position(delays, 0.41) == (4.0, 1)
    assert margin_position([0.02, 0.05], 0.01) == (-1.0, -1)
    assert margin_position([0.05], 0.05) == (0.0, 0)


def margin_lines(fig: Any) -> list[Line2D]:
    return [a for a in fig.findobj(Line2D) if a.get_gid() == MARGIN_GID]


def margin_texts(fig: Any) -> list[Text]:
    return [a for a in fig.findobj(Text) if a.get_gid() == MARGIN_GID]


def heatmap_spec(n_delay: int, n_loss: int, **kw: Any) -> HeatmapSpec:
    values = np.arange(n_delay * n_loss, dtype=float).reshape(n_delay, n_loss) + 1.0
    return HeatmapSpec("t", "c", values, lambda v, i, j: "x", **kw)


@pytest.mark.parametrize(
    ("delays", "margin_s", "row"),
    [
        ([0.0, 0.02, 0.05], 0.035, 1.5),  # halfway between the 20 and 50 ms rows
        ([0.0, 0.01, 0.02, 0.05, 0.1, 0.2], 0.04, 2 + 2 / 3),  # 2/3 of the way from 20 ms to 50 ms
        ([0.0, 0.02, 0.05], 0.02, 1.0),  # on a swept value: on its row
        ([0.0, 0.1], 0.01, 0.1),
    ],
)
def test_heatmap_margin_line_lies_at_the_interpolated_delay(
    delays: list[float], margin_s: float, row: float
) -> None:
    fig = plot_heatmap(heatmap_spec(len(delays), 2), [0.0, 0.3], delays, margin_s=margin_s)
    (line,) = margin_lines(fig)
    assert list(line.get_ydata()) == pytest.approx([row, row])
    ax = fig.axes[0]
    # Rows are where their ticks say: row k is delays[k], so reading the line against the
    # ticks gives the margin back.
    ticks = [float(t.get_text()) for t in ax.get_yticklabels()]
    assert ticks == pytest.approx([d * 1e3 for d in delays])
    assert list(ax.get_yticks()) == list(range(len(delays)))
    assert float(np.interp(row, range(len(delays)), ticks)) == pytest.approx(margin_s * 1e3)
    assert ax.get_ylim() == pytest.approx((-0.5, len(delays) - 0.5))
    assert "predicted delay margin" in str(line.get_label())
    assert f"{margin_s * 1e3:g} ms" in [t.get_text().strip() for t in ax.texts]


@pytest.mark.parametrize(
    ("delays", "margin_s", "words"),
    [
        ([0.0, 0.02], 0.41, ("410 ms", "41 periods", "above the largest swept delay (20 ms)")),
        ([0.02, 0.05], 0.01, ("10 ms", "1 period)", "below the smallest swept delay (20 ms)")),
    ],
)
def test_heatmap_margin_beyond_the_grid_is_an_annotation_not_a_line(
    delays: list[float], margin_s: float, words: tuple[str, ...]
) -> None:
    periods = round(margin_s / T_S)
    fig = plot_heatmap(
        heatmap_spec(2, 2), [0.0, 0.3], delays, margin_s=margin_s, margin_periods=periods
    )
    # No line anywhere on a scale it does not belong to, and no pretend row for it.
    assert margin_lines(fig) == []
    ax = fig.axes[0]
    assert ax.get_ylim() == pytest.approx((-0.5, 1.5))
    assert [float(t.get_text()) for t in ax.get_yticklabels()] == pytest.approx(
        [d * 1e3 for d in delays]
    )
    (msg,) = margin_texts(fig)
    for w in words:
        assert w in msg.get_text()
    # The arrow leaves the grid on the side where the margin lies.
    (arrow,) = [t for t in ax.texts if isinstance(t, Annotation) and t.arrow_patch is not None]
    assert (arrow.xy[1] > 1.0) == (margin_s > delays[-1])
    assert (arrow.xy[1] < 0.0) == (margin_s < delays[0])


def test_heatmap_axes_and_colourbar_have_units() -> None:
    fig = plot_heatmap(heatmap_spec(2, 2, unit="m"), [0.0, 0.3], [0.0, 0.02], margin_s=None)
    ax, cax = fig.axes
    assert "[%]" in ax.get_xlabel() and "[ms]" in ax.get_ylabel()
    assert "not to scale" in ax.get_ylabel()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "30"]
    assert cax.get_ylabel() == "c [m]"
    assert margin_lines(fig) == [] and margin_texts(fig) == []
    # A label that already names its unit keeps it; no unit given keeps the label as is.
    assert colorbar_label(HeatmapSpec("t", "time [s]", np.zeros((1, 1)), str, unit="s")) == (
        "time [s]"
    )
    assert colorbar_label(HeatmapSpec("t", "c", np.zeros((1, 1)), str)) == "c"
    with pytest.raises(ValueError, match="expected"):
        plot_heatmap(heatmap_spec(2, 2), [0.0], [0.0, 0.02, 0.05], margin_s=None)


@pytest.mark.slow
def test_write_heatmaps_valid_pngs_with_partial_grid(tmp_path: Path) -> None:
    m = meta([0.0, 0.1, 0.5], [0.0, 0.05], 2)
    specs = expand_grid(m.losses, m.delays_s, m.seeds)[:-3]  # as if interrupted
    recs = [record_from_outcome(s, ok_outcome(s)) for s in specs]
    cells = aggregate(recs, m.losses, m.delays_s)
    paths = write_heatmaps(tmp_path, m, cells, Margin(41, T_S))
    assert [p.name for p in paths] == list(HEATMAP_FILES)
    for p in paths:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert float(np.ptp(img[..., :3])) > 0.5  # not a blank image
    assert not list(tmp_path.glob("*.tmp.png"))


# ---------------------------------------------------------------- the policy axis

POLICIES3 = ["hold", "predict", "aligned"]
MARGINS3: dict[str, int | None] = {"hold": 41, "predict": 36, "aligned": 26}


def test_parse_policies() -> None:
    assert parse_policies("hold,predict,aligned") == POLICIES3
    assert parse_policies(" aligned , hold") == ["aligned", "hold"]  # the order given
    for bad in ["", "hold,", "hold,hold", "HOLD", "latest"]:
        with pytest.raises(ValueError):
            parse_policies(bad)


def test_policy_axis_multiplies_the_grid() -> None:
    specs = expand_grid([0.0, 0.3], [0.0, 0.05], [0, 1], POLICIES3)
    assert len(specs) == 3 * 2 * 2 * 2
    assert [s.index for s in specs] == list(range(24))
    assert {(s.policy, s.loss, s.delay_s, s.seed) for s in specs} == {
        (p, x, d, k) for p in POLICIES3 for x in [0.0, 0.3] for d in [0.0, 0.05] for k in [0, 1]
    }
    assert len({s.tag for s in specs}) == 24
    assert all(s.tag.startswith(f"{s.policy}_loss") for s in specs)
    # Policy outermost: each policy's runs are one block, its cells in the usual order.
    assert [s.policy for s in specs] == [p for p in POLICIES3 for _ in range(8)]
    assert len({s.cell for s in specs}) == 12
    for s in specs:
        assert POLICIES3[s.policy_index] == s.policy
    # Without the axis nothing changes: no policy, the old tags.
    plain = expand_grid([0.0], [0.05], [3])
    assert plain[0].policy is None and plain[0].tag == "loss0_delay50ms_seed3"
    m = meta([0.0, 0.3], [0.0, 0.05], 2)
    assert m.policy_axis == ["hold"] and m.run_count() == 8
    m.policies = POLICIES3
    assert m.policy_axis == POLICIES3 and m.run_count() == 24 == len(m.specs())


def policy_outcome(spec: RunSpec) -> RunOutcome:
    """Like ``ok_outcome``, but each policy stops elsewhere: aligned exactly, predict worst."""
    s = fake_summary(spec)
    s["stop_error"] = {"hold": 1e-2, "predict": 2e-2, "aligned": 1e-9}[spec.policy or "hold"]
    return RunOutcome(0 if s["converged"] else 1, s, Path("/nowhere") / spec.tag, wall_s=1.0)


@dataclass
class ArgvRunner(FakeRunner):
    """A fake runner that also builds each run's real `up` command line."""

    argv: dict[int, list[str]] = field(default_factory=dict)

    def start(self, spec: RunSpec) -> FakeHandle:
        up = UpRunner(str(LEADERLESS), Path("/nowhere"))
        self.argv[spec.index] = up.command(spec, Path("/nowhere") / spec.tag)
        return super().start(spec)


def test_fake_sweep_over_policies(tmp_path: Path) -> None:
    m = meta([0.0, 0.5], [0.0, 0.05], seeds=2, jobs=3)
    m.policies = POLICIES3
    runner = ArgvRunner(policy_outcome)
    margin = FixedMargin(Margin(41, T_S, by_policy=MARGINS3))
    res = run_sweep(m, runner, tmp_path, margin_source=margin, poll_s=0)
    assert res.complete and len(runner.started) == 24
    for spec in runner.started:  # every run's argv carries its own policy, once
        argv = runner.argv[spec.index]
        assert argv.count("--staleness") == 1
        assert argv[argv.index("--staleness") + 1] == spec.policy

    rows = read_csv(tmp_path / "sweep.csv")
    assert tuple(rows[0]) == CSV_COLUMNS and CSV_COLUMNS[0] == "staleness"
    assert [r["staleness"] for r in rows] == [p for p in POLICIES3 for _ in range(8)]
    assert {r["staleness"]: float(r["stop_error"]) for r in rows} == {
        "hold": 1e-2,
        "predict": 2e-2,
        "aligned": 1e-9,
    }
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["policies"] == POLICIES3 and doc["staleness"] == "hold"
    assert doc["runs_expected"] == doc["runs_finished"] == 24
    assert doc["delay_margin_periods"] == 41  # hold-last, as design names it
    assert doc["delay_margins"] == MARGINS3
    assert doc["delay_margins_s"]["aligned"] == pytest.approx(0.26)
    assert [c["staleness"] for c in doc["cells"]] == [p for p in POLICIES3 for _ in range(4)]
    for c in doc["cells"]:
        assert c["runs"] == 2
        want = {"hold": 1e-2, "predict": 2e-2, "aligned": 1e-9}[c["staleness"]]
        assert c["stop_error_abs_mean"] == pytest.approx(want)
    assert [(c.staleness, c.loss, c.delay_s) for c in res.cells] == [
        (p, x, d) for p in POLICIES3 for x in [0.0, 0.5] for d in [0.0, 0.05]
    ]


def test_sweep_without_the_axis_passes_no_policy(tmp_path: Path) -> None:
    m = meta([0.0], [0.05], seeds=1)
    m.staleness = "predict"  # the scenario's own policy, recorded but not passed
    runner = ArgvRunner(ok_outcome)
    run_sweep(m, runner, tmp_path, margin_source=MARGIN, poll_s=0)
    assert "--staleness" not in runner.argv[0]
    assert read_csv(tmp_path / "sweep.csv")[0]["staleness"] == "predict"
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["policies"] is None and doc["cells"][0]["staleness"] == "predict"


def test_margin_for_policy() -> None:
    m = Margin(41, T_S, by_policy=MARGINS3)
    assert m.for_policy("aligned").periods == 26
    assert m.for_policy("aligned").seconds == pytest.approx(0.26)
    assert m.for_policy("hold").periods == 41
    old = Margin(41, T_S)  # a design without delay_margins: only hold is known
    assert old.for_policy("hold").periods == 41
    assert old.for_policy("aligned").periods is None
    assert "aligned" in str(old.for_policy("aligned").error)


@pytest.mark.slow
def test_per_policy_heatmaps_draw_each_policys_margin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rallypoint.report import heatmaps

    drawn: list[tuple[float | None, Any]] = []
    real = heatmaps.plot_heatmap

    def spy(*args: Any, **kw: Any) -> Any:
        fig = real(*args, **kw)
        drawn.append((kw.get("margin_s"), fig))
        return fig

    monkeypatch.setattr(heatmaps, "plot_heatmap", spy)
    delays = [0.0, 0.2, 0.5]  # every policy's margin (260, 360, 410 ms) inside the grid
    m = meta([0.0, 0.3], delays, 1)
    m.policies = POLICIES3
    recs = [record_from_outcome(s, policy_outcome(s)) for s in m.specs()]
    cells = aggregate(recs, m.losses, m.delays_s, POLICIES3)
    paths = write_heatmaps(tmp_path, m, cells, Margin(41, T_S, by_policy=MARGINS3))
    assert [p.name for p in paths] == [n for p in POLICIES3 for n in heatmap_files(p)]
    assert heatmap_files("aligned") == (
        "heatmap_converged_aligned.png",
        "heatmap_settling_aligned.png",
        "heatmap_stop_error_aligned.png",
    )
    for p in paths:
        assert p.read_bytes()[:8] == PNG_SIGNATURE
    assert not any((tmp_path / n).exists() for n in HEATMAP_FILES)  # no unnamed set
    assert len(drawn) == 9
    for k, policy in enumerate(POLICIES3):
        periods = MARGINS3[policy]
        assert periods is not None
        want = periods * T_S
        for margin_s, fig in drawn[3 * k : 3 * k + 3]:
            assert margin_s == pytest.approx(want)
            (line,) = margin_lines(fig)
            row = float(np.interp(want, delays, range(len(delays))))
            assert np.asarray(line.get_ydata(), dtype=float).tolist() == pytest.approx([row, row])
            assert f"({policy})" in str(line.get_label())
            assert f"{periods} periods" in str(line.get_label())


def test_heatmaps_without_the_axis_keep_their_names_and_use_the_scenarios_margin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rallypoint.report import heatmaps

    seen: list[float | None] = []
    real = heatmaps.plot_heatmap

    def spy(*args: Any, **kw: Any) -> Any:
        seen.append(kw.get("margin_s"))
        return real(*args, **kw)

    monkeypatch.setattr(heatmaps, "plot_heatmap", spy)
    m = meta([0.0], [0.0, 0.5], 1)
    m.staleness = "aligned"
    recs = [record_from_outcome(s, ok_outcome(s), default_policy="aligned") for s in m.specs()]
    cells = aggregate(recs, m.losses, m.delays_s, m.policy_axis)
    paths = write_heatmaps(tmp_path, m, cells, Margin(41, T_S, by_policy=MARGINS3))
    assert [p.name for p in paths] == list(HEATMAP_FILES)
    assert seen == pytest.approx([0.26] * 3)


# ---------------------------------------------------------------- real fleets (slow)


def _sweep_cmd(out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "rallypoint.cli.main",
        "sweep",
        str(LEADERLESS),
        "--out",
        str(out),
    ]


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parents[int(d.name)] = int(stat[stat.rfind(")") + 2 :].split()[1])
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - out
        out |= frontier
    return out


def _alive(pids: set[int]) -> set[int]:
    from rallypoint.fleet.procs import alive_pids

    return alive_pids(pids)


def _summary_pids(out: Path) -> set[int]:
    pids: set[int] = set()
    for path in out.glob("runs/*/*/summary.json"):
        pids |= {int(p) for p in json.loads(path.read_text()).get("pids", {}).values()}
    return pids


def test_cli_registers_sweep() -> None:
    from rallypoint.cli import main as main_mod
    from rallypoint.cli import sweep_cmd

    assert sweep_cmd in main_mod.COMMANDS


@pytest.mark.slow
def test_real_sweep_2x2(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    cmd = [
        *_sweep_cmd(out),
        "--loss",
        "0,0.3",
        "--delay",
        "0,50ms",
        "--duration",
        "8",
        "--jobs",
        "2",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=280, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = read_csv(out / "sweep.csv")
    assert len(rows) == 4
    assert {(float(r["loss"]), float(r["delay_s"])) for r in rows} == {
        (0.0, 0.0),
        (0.0, 0.05),
        (0.3, 0.0),
        (0.3, 0.05),
    }
    for r in rows:
        assert r["status"] != "failed", r
        p, measured = float(r["loss"]), float(r["measured_loss"])
        if p == 0:
            assert measured == 0.0, r
        else:
            n = int(r["sent"])
            assert n > 1000, r
            assert abs(measured - p) <= 5 * math.sqrt(p * (1 - p) / n), r
        # Lockstep delays are whole periods: the configured one, to within a period.
        assert abs(float(r["mean_delay_s"]) - float(r["delay_s"])) <= T_S + 1e-9, r
        # Issue 24: the 30 % cells are predicted; a lockstep run ends exactly where the
        # model's run of its seed does, and is judged against the cell's 90 % interval.
        if p == 0:
            assert r["predicted_stop_p05"] == r["stop_in_interval"] == "", r
        else:
            reached, same = float(r["reached_agreement"]), float(r["model_stop_same_seed"])
            assert abs(reached - same) <= 1e-9, r
            lo, hi = float(r["predicted_stop_p05"]), float(r["predicted_stop_p95"])
            assert lo < float(r["predicted_stop_mean"]) < hi, r
            assert r["stop_in_interval"] == ("true" if lo <= reached <= hi else "false"), r
        # 8 s is shorter than settling (22 s; longer under 50 ms): said so, not "not converged"
        assert r["status"] == "not settled in time", r
        assert "settling under this delay" in r["status_reason"], r
    for name in ("sweep.json", STOP_FIGURE, *HEATMAP_FILES):
        assert (out / name).is_file(), name
    for name in (STOP_FIGURE, *HEATMAP_FILES):
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["complete"] is True and len(doc["cells"]) == 4
    assert doc["calibration"]["runs"] == 2 and doc["stop_prediction"]["cells_predicted"] == 2
    assert "stop calibration:" in proc.stdout
    assert isinstance(doc["delay_margin_periods"], int)
    assert doc["delay_margin_s"] == pytest.approx(doc["delay_margin_periods"] * T_S)
    fleets = {json.loads(p.read_text())["fleet"] for p in out.glob("runs/*/*/summary.json")}
    assert len(fleets) == 4  # one fleet name per run
    assert not _alive(_summary_pids(out))


@pytest.mark.slow
def test_real_sweep_ctrl_c(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    cmd = [
        *_sweep_cmd(out),
        "--loss",
        "0,0.1,0.2",
        "--delay",
        "0",
        "--duration",
        "8",
        "--jobs",
        "1",
        "--quiet",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path
    )
    seen: set[int] = set()
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            seen |= _children(proc.pid)
            if (out / "sweep.csv").exists() and len(read_csv(out / "sweep.csv")) >= 1:
                break
            time.sleep(0.1)
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        for _ in range(10):  # the next run's processes, as they appear
            seen |= _children(proc.pid)
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pipe in (proc.stdout, proc.stderr):  # closed already after communicate()
            if pipe is not None:
                pipe.close()
    assert proc.returncode == 1, err[-2000:]
    rows = read_csv(out / "sweep.csv")
    assert 1 <= len(rows) < 3
    assert rows[0]["loss"] == "0.0" and rows[0]["status"] != "failed"
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["interrupted"] is True and doc["runs_finished"] == len(rows)
    seen |= _summary_pids(out)
    assert seen, "saw no child processes"
    assert not _alive(seen), f"left behind: {_alive(seen)}"
    assert os.getpid() not in seen
