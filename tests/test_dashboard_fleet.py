"""The dashboard in real runs: `rallypoint up` as a subprocess, every process a real OS
process over real Zenoh on loopback, the recording read back with ``RrdReader``, and the
web viewer rendered by a real (headless) browser."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rallypoint.dashboard import layout
from rallypoint.dashboard.layout import LayoutFacts, entity_paths
from rallypoint.dashboard.readback import Recording
from rallypoint.dashboard.screenshot import find_browser, screenshot
from rallypoint.runtime.ports import free_tcp_port, wait_for_listener
from tests.fleet_run import (
    assert_no_children_left,
    interrupt,
    pid_alive,
    up,
    wait_for_file,
)
from tests.live_up import LiveUp, start_up

pytestmark = pytest.mark.slow


def _facts(summary: dict[str, object], n: int, leader: bool) -> LayoutFacts:
    return LayoutFacts(
        n=n,
        sample_period=float(summary["sample_period"]),  # type: ignore[arg-type]
        edges=(),
        has_leader=leader,
        predicted_stop=None if leader else 0.0,
    )


@pytest.mark.parametrize(
    ("name", "duration", "leader"),
    [("paper-leaderless", 6.0, False), ("paper-leader-follower", 12.0, True)],
)
def test_lockstep_recording_holds_the_layout_and_the_truth_sample_for_sample(
    tmp_path: Path, name: str, duration: float, leader: bool
) -> None:
    run = up(tmp_path, name, "--clock", "lockstep", "--duration", str(duration))
    s = run.summary
    assert s["died"] == [], run.stderr
    dash = s["dashboard"]
    assert dash["error"] is None and dash["sink"] == "save"
    samples = dash["samples"]
    assert samples["logged"] == samples["received"] > 0
    assert samples["downsampled"] == samples["dropped"] == samples["late"] == 0
    assert samples["rejected"] == samples["unknown"] == 0
    assert s["exit_codes"]["dashboard"] == 0
    assert_no_children_left(s)

    rec = Recording(run.run_dir / "recording.rrd")  # opening the store needs the footer
    assert rec.recording_id == s["run_id"]
    n = int(s["vehicles"])
    missing = set(entity_paths(_facts(s, n, leader))) - rec.entity_paths()
    assert not missing, f"entity paths missing from the recording: {sorted(missing)}"

    truth = run.truth()
    for entity, key in [
        (layout.POS_TRUE, "x"),
        (layout.VEL_TRUE, "v"),
        (layout.DIST_TRUE, "d"),
    ]:
        steps, values = rec.scalars(entity)
        np.testing.assert_array_equal(steps, truth["k"])
        np.testing.assert_array_equal(values, truth[key])  # bit for bit, every step
    steps, x_hat = rec.scalars(layout.POS_EST)
    np.testing.assert_array_equal(steps, np.arange(s["steps_expected"] + 1))
    assert not np.isnan(x_hat).any()  # every vehicle's estimate of every step
    steps, u = rec.scalars(layout.CONTROL)
    assert steps.size == s["steps_expected"] and not np.isnan(u).any()
    if leader:
        steps, x0 = rec.scalars(layout.RALLY)
        assert steps.size == s["steps_expected"] + 1 and len(set(x0[:, 0])) >= 1
    for i in range(1, n + 1):
        states = [st for _, st in rec.states(layout.process_path("vehicle", i))]
        assert states[0] == layout.ALIVE and layout.LOST not in states

    views = rec.blueprint_views()
    names = {v["name"].split(":")[0].split(" (")[0] for v in views}
    assert {"Road", "Position x", "Velocity v", "Processes", "Link loss"} <= names
    assert {v["origin"] for v in views} >= {layout.ROAD, layout.PROCESSES}


def test_link_loss_panel_agrees_with_summary_and_the_injected_rate(tmp_path: Path) -> None:
    """Issue 15.6: the panel's per-link loss is summary.json's, and both are the injected
    rate. Jitter and duplicates on top, so late and repeated stamps are exercised too."""
    p = 0.2
    run = up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "5",
        "--loss",
        str(p),
        "--jitter",
        "15ms",
        "--duplicate",
        "0.1",
    )
    s = run.summary
    assert s["died"] == [], run.stderr
    n = int(s["vehicles"])
    facts = LayoutFacts(
        n=n, sample_period=s["sample_period"], edges=((1, 2), (1, 3), (2, 4), (3, 4), (4, 5))
    )
    steps, loss = Recording(run.run_dir / "recording.rrd").scalars(layout.LINK_LOSS)
    assert steps.size >= 8  # lockstep vehicles report every 0.5 simulated s: a curve
    injected = s["network"]["links"]
    late = 0
    for m, (src, dst) in enumerate(facts.links):
        name = f"{src}->{dst}"
        link, imp = s["links"][name], injected[name]
        needed = link["received"] + link["lost"]
        assert needed == s["steps_expected"]  # every stamp a step used, counted once
        assert loss[-1, m] == link["loss"] == link["lost"] / needed  # the panel = summary
        # The receiver sees what was injected, save the jittered copies of the last stamps
        # that would have arrived after the run's end.
        assert 0 <= link["lost"] - imp["dropped"] <= 2, (name, link, imp)
        sigma = (p * (1 - p) / needed) ** 0.5
        assert abs(link["loss"] - p) < 4 * sigma, (name, link["loss"])
        late += link["late"]
    assert late > 0  # jittered stamps came after their step: late, not lost
    total = s["network"]["totals"]
    assert abs(total["measured_loss"] - p) < 4 * (p * (1 - p) / total["sent"]) ** 0.5


def test_realtime_ring_20_at_50_hz_logs_every_sample_it_receives(tmp_path: Path) -> None:
    run = up(tmp_path, "ring-20", "--duration", "20", timeout=300)
    s = run.summary
    assert s["clock"] == "realtime" and s["vehicles"] == 20 and s["sample_period"] == 0.02
    if s["died"] or (s["deadline_miss_rate"] or 0.0) > 0.2:
        # The claim is about the dashboard next to a fleet that runs in real time; a host
        # so busy that the fleet itself misses a fifth of its deadlines starves everyone.
        pytest.skip(
            f"host overloaded: the fleet missed {s['deadline_miss_rate']:.0%} of its "
            f"deadlines ({s['died']}); dashboard: {s['dashboard']['samples']}"
        )
    samples = s["dashboard"]["samples"]
    assert samples["received"] > 20 * 2 * 1000  # estimates and controls of 1000 steps
    assert samples["logged"] == samples["received"], samples
    assert samples["downsampled"] == samples["dropped"] == samples["late"] == 0
    assert s["dashboard"]["downsample_max"] == 1  # never fell behind
    rec = Recording(run.run_dir / "recording.rrd")
    steps, x = rec.scalars(layout.POS_TRUE)
    truth = run.truth()
    np.testing.assert_array_equal(steps, truth["k"])
    np.testing.assert_array_equal(x, truth["x"])
    assert_no_children_left(s)


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(p) for p in text]
    return out


def _child_running(launcher: int, needle: str) -> int:
    for pid in _children(launcher):
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        if needle in cmd:
            return pid
    raise AssertionError(f"no child of {launcher} runs {needle}")


def _wait_for_text(path: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.1)
    raise TimeoutError(f"{text!r} did not appear in {path} within {timeout} s")


def _wait_until(check: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        time.sleep(0.2)
    raise TimeoutError(f"{what}: not within {timeout} s")


def _partial(path: Path) -> Recording | None:
    """A recording another process is still writing, as far as it is readable (None while
    it is not: a chunk may be half written)."""
    with contextlib.suppress(Exception):
        if path.exists():
            return Recording(path, complete=False)
    return None


def _recorded_steps(path: Path) -> int:
    """How many true positions a recording still being written already holds."""
    rec = _partial(path)
    return 0 if rec is None else int(rec.scalars(layout.POS_TRUE)[0].size)


def _finish(live: LiveUp, timeout: float = 120.0) -> None:
    try:
        live.communicate(timeout=timeout)
    finally:
        if live.proc.poll() is None:
            live.proc.kill()
            live.proc.wait()


def test_a_vehicle_that_dies_is_marked_lost(tmp_path: Path) -> None:
    live = start_up(tmp_path, "paper-leaderless", "--duration", "60")
    proc, runs = live.proc, live.runs
    try:
        log = wait_for_file(runs, "*/logs/dashboard.log", timeout=60)
        _wait_for_text(log, "run started", timeout=90)
        rrd = log.parent.parent / "recording.rrd"

        def under_way_with_vehicle_3() -> bool:
            # The dashboard has drawn vehicle 3 alive and 2 s of the run: a loss from here
            # on is one it saw happen, not a vehicle it never met.
            rec = _partial(rrd)
            if rec is None:
                return False
            v3 = [st for _, st in rec.states(layout.process_path("vehicle", 3))]
            return layout.ALIVE in v3 and rec.scalars(layout.POS_TRUE)[0].size >= 200

        _wait_until(under_way_with_vehicle_3, 90, "vehicle 3 alive and 200 steps recorded")
        victim = _child_running(proc.pid, "vehicle-3.json")
        os.kill(victim, signal.SIGKILL)  # our grandchild, by pid
        _finish(live)
    finally:
        if proc.poll() is None:
            interrupt(proc)
            _finish(live)
    run_dir = log.parent.parent
    rec = Recording(run_dir / "recording.rrd")
    states = [st for _, st in rec.states(layout.process_path("vehicle", 3))]
    assert states[-1] == layout.LOST
    # Vehicle 1 was alive when vehicle 3 was lost (at the end everyone leaves: not a loss
    # of interest here, and its timing against the dashboard's own stop is a race).
    t_lost = next(t for t, st in rec.states(layout.process_path("vehicle", 3)) if st == layout.LOST)
    v1 = rec.states(layout.process_path("vehicle", 1))
    assert v1 and all(st != layout.LOST for t, st in v1 if t < t_lost)
    assert any("3 LOST" in labels for _, labels in rec.labels(layout.ROAD_VEHICLES))
    assert any("vehicle 3 LOST" in t for t in rec.texts(layout.EVENTS))
    assert not pid_alive(victim)


def test_ctrl_c_leaves_a_complete_recording(tmp_path: Path) -> None:
    live = start_up(tmp_path, "paper-leaderless", "--duration", "60")
    proc, runs = live.proc, live.runs
    try:
        log = wait_for_file(runs, "*/logs/dashboard.log", timeout=60)
        _wait_for_text(log, "run started", timeout=90)
        rrd = log.parent.parent / "recording.rrd"
        _wait_until(lambda: _recorded_steps(rrd) >= 300, 90, "300 steps recorded")
        interrupt(proc)
        _finish(live)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    run_dir = log.parent.parent
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["interrupted"] is True
    samples = s["dashboard"]["samples"]
    assert samples["logged"] == samples["received"] > 0
    rec = Recording(run_dir / "recording.rrd")  # complete: footer written at close
    steps, _ = rec.scalars(layout.POS_TRUE)
    assert steps.size == len(np.load(run_dir / "truth.npz")["k"])
    assert any("stop requested" in t for t in rec.texts(layout.EVENTS))
    assert_no_children_left(s)


def _rerun_binary() -> Path | None:
    try:
        import rerun_cli
    except ImportError:
        return None
    exe = Path(rerun_cli.__file__).parent / "rerun"
    return exe if exe.exists() else None


def _wait_for_steps(path: Path, steps: int, timeout: float) -> None:
    """Poll a recording another process is still writing until it holds ``steps`` true
    positions (or the time is up: the assertions then say what is missing)."""
    with contextlib.suppress(TimeoutError):
        _wait_until(lambda: _recorded_steps(path) >= steps, timeout, f"{steps} steps in {path}")


def test_connect_streams_the_run_to_a_viewer_elsewhere(tmp_path: Path) -> None:
    exe = _rerun_binary()
    if exe is None:
        pytest.skip("the rerun viewer binary (rerun-cli) is not installed")
    port = free_tcp_port()
    received = tmp_path / "received.rrd"
    # `rerun --save`: listens for SDK clients and streams what arrives to a file
    argv = [str(exe), "--save", str(received), "--bind", "127.0.0.1", "--port", str(port)]
    log = (tmp_path / "receiver.log").open("wb")
    receiver = subprocess.Popen(
        argv, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "RERUN_ANALYTICS": "0"}
    )
    try:
        wait_for_listener(port, timeout=30.0)  # the run's sink connects once, at start
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        run = up(
            tmp_path,
            "paper-leaderless",
            "--clock",
            "lockstep",
            "--duration",
            "3",
            "--rerun",
            "connect",
            url,
        )
        # The receiver writes what it got asynchronously: give it until the whole run is on
        # disk before stopping it (a suite run once stopped it one chunk short).
        _wait_for_steps(received, len(run.truth()["k"]), timeout=15.0)
    finally:
        receiver.send_signal(signal.SIGINT)
        try:
            receiver.wait(20)
        except subprocess.TimeoutExpired:
            receiver.kill()
            receiver.wait()
        log.close()
    dash = run.summary["dashboard"]
    assert dash["error"] is None and dash["sink"] == "connect" and dash["grpc_url"] == url
    truth = run.truth()
    for path, complete in ((received, False), (run.run_dir / "recording.rrd", True)):
        rec = Recording(path, complete=complete)  # what the viewer got, and the tee
        assert rec.recording_id == run.summary["run_id"]
        steps, x = rec.scalars(layout.POS_TRUE)
        np.testing.assert_array_equal(steps, truth["k"])
        np.testing.assert_array_equal(x, truth["x"])


VEHICLE_RGB = np.array([c[:3] for c in layout.vehicle_colors(5)], dtype=np.int32)
ROAD_BACKGROUND = np.array([18, 20, 24])  # layout's road view background


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.int32)


def _picture_facts(png: bytes) -> dict[str, float]:
    """What a screenshot shows: spread of values, colours, the road view, vehicle colours."""
    img = _pixels(png)
    flat = img.reshape(-1, 3)
    road = img[60:330, 20:1100]  # top left: the road view
    return {
        "height": img.shape[0],
        "width": img.shape[1],
        "std": float(img.std()),
        "colours": len(np.unique(flat, axis=0)),
        "road_background": float(np.all(np.abs(road - ROAD_BACKGROUND) <= 2, axis=-1).mean()),
        "vehicle_colours_drawn": sum(
            int((np.abs(flat - rgb).sum(axis=1) < 40).sum()) > 150 for rgb in VEHICLE_RGB
        ),
    }


def _shows_the_dashboard(f: dict[str, float]) -> bool:
    return (
        f["std"] > 15
        and f["colours"] > 1500
        and f["road_background"] > 0.3
        and f["vehicle_colours_drawn"] >= 4
    )


def _http_status(url: str) -> int:
    import urllib.request

    with urllib.request.urlopen(url, timeout=10) as reply:
        return int(reply.status)


def test_serve_keeps_serving_after_the_run_until_ctrl_c(tmp_path: Path) -> None:
    """Issue 15.6: a viewer that comes (or catches up) after the run still sees all of it;
    `up` then stops on SIGINT, the dashboard with it, and fills in summary.json."""
    web, grpc = free_tcp_port(), free_tcp_port()
    live = start_up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "4",
        "--rerun",
        "serve",
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
        "--serve-after",
        "300",
    )
    proc, runs = live.proc, live.runs
    try:
        summary_path = wait_for_file(runs, "*/summary.json", timeout=120)
        s = json.loads(summary_path.read_text())  # written at the run's end, before serving
        assert s["dashboard"]["serving"] is True, s["dashboard"]
        dash_pid = int(s["dashboard"]["pid"])
        assert proc.poll() is None and pid_alive(dash_pid)
        log = summary_path.parent / "logs" / "dashboard.log"
        _wait_for_text(log, "still serving the recording until stopped", timeout=30)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        assert _http_status(url) == 200  # the web viewer, after the run
        browser = find_browser()
        if browser is not None:  # a viewer that connects only now gets the whole run
            shot = tmp_path / "after.png"
            screenshot(
                url,
                shot,
                wait_s=10.0,
                browser=browser,
                log=tmp_path / "chromium.log",
                until=lambda png: _shows_the_dashboard(_picture_facts(png)),
                timeout_s=150.0,
            )
            assert _shows_the_dashboard(_picture_facts(shot.read_bytes())), shot
        assert proc.poll() is None and pid_alive(dash_pid)  # still serving
        interrupt(proc)
        _, err = live.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            interrupt(proc)
            _finish(live)
    assert "run over; still serving the recording at http://127.0.0.1:" in err, err
    assert "Ctrl-C" in err
    assert not pid_alive(dash_pid)
    s = json.loads(summary_path.read_text())
    assert s["interrupted"] is False  # the Ctrl-C ended the serving, not the run
    samples = s["dashboard"]["samples"]
    assert samples["logged"] == samples["received"] > 0
    assert s["exit_codes"]["dashboard"] is not None
    rec = Recording(summary_path.parent / "recording.rrd")  # complete: footer written
    steps, _ = rec.scalars(layout.POS_TRUE)
    assert steps.size == s["steps_expected"] + 1
    assert any("still serving" in t for t in rec.texts(layout.EVENTS))
    assert_no_children_left(s)
    with pytest.raises(OSError):
        _http_status(url)  # the server went with the dashboard


def test_a_serving_dashboard_whose_up_is_killed_does_not_serve_on(tmp_path: Path) -> None:
    web, grpc = free_tcp_port(), free_tcp_port()
    live = start_up(
        tmp_path,
        "paper-leaderless",
        "--clock",
        "lockstep",
        "--duration",
        "2",
        "--rerun",
        "serve",
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
        "--serve-after",
        "inf",
    )
    proc, runs = live.proc, live.runs
    try:
        summary_path = wait_for_file(runs, "*/summary.json", timeout=120)
        dash_pid = int(json.loads(summary_path.read_text())["dashboard"]["pid"])
        _wait_for_text(summary_path.parent / "logs" / "dashboard.log", "still serving", timeout=30)
        proc.kill()  # our child, by pid: no chance to stop the dashboard
        proc.wait(10)
        deadline = time.monotonic() + 30
        while pid_alive(dash_pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not pid_alive(dash_pid), "the dashboard served on as an orphan"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    Recording(summary_path.parent / "recording.rrd")  # it closed the recording on its way


def test_serve_renders_the_layout_with_data_in_a_headless_browser(tmp_path: Path) -> None:
    browser = find_browser()
    if browser is None:
        pytest.skip("no headless Chromium (.ci/run installs chromium-headless-shell)")
    web, grpc = free_tcp_port(), free_tcp_port()
    live = start_up(
        tmp_path,
        "paper-leaderless",
        "--duration",
        "120",
        "--rerun",
        "serve",
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
    )
    proc, runs = live.proc, live.runs
    shot = tmp_path / "dashboard.png"
    try:
        log = wait_for_file(runs, "*/logs/dashboard.log", timeout=120)
        _wait_for_text(log, "web viewer at", timeout=120)
        url = next(
            line.split("web viewer at ", 1)[1].strip()
            for line in log.read_text().splitlines()
            if "web viewer at" in line
        )
        assert f":{web}/" in url and f"%3A{grpc}%2F" in url
        _wait_for_text(log, "run started", timeout=120)
        # Some simulated seconds of data, read back from the recording the sink tees into.
        rrd = log.parent.parent / "recording.rrd"
        _wait_until(lambda: _recorded_steps(rrd) >= 500, 120, "500 steps recorded")
        screenshot(
            url,
            shot,
            wait_s=15.0,
            browser=browser,
            log=tmp_path / "chromium.log",
            until=lambda png: _shows_the_dashboard(_picture_facts(png)),
            timeout_s=150.0,
        )
        interrupt(proc)
        _finish(live)
    finally:
        if proc.poll() is None:
            interrupt(proc)
            _finish(live)
    facts = _picture_facts(shot.read_bytes())
    assert (facts["height"], facts["width"]) == (1000, 1600), shot
    assert facts["std"] > 15, f"{shot} is (nearly) uniform: {facts}"
    assert facts["colours"] > 1500, f"{shot}: too few distinct colours: {facts}"
    assert facts["road_background"] > 0.3, f"{shot}: no road view top left: {facts}"
    assert facts["vehicle_colours_drawn"] >= 4, f"{shot}: vehicle series missing: {facts}"
