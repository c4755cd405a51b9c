"""The launcher's Zenoh plan (fleet/zenoh_plan.py): who listens, who connects, which mode."""

from __future__ import annotations

import pytest

from rallypoint.fleet.launch_options import LaunchOptions
from rallypoint.fleet.zenoh_plan import LOCKSTEP_LEASE_S, MESH_MAX, plan_zenoh, run_lease
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config


def _res(name: str, **overrides: object) -> Resolved:
    return resolve(load_scenario(config(name), dict(overrides)))


@pytest.fixture(autouse=True)
def _no_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RALLYPOINT_CONNECT", raising=False)
    monkeypatch.delenv("RALLYPOINT_MODE", raising=False)


def test_a_small_fleet_is_a_mesh_seeded_by_the_launcher_on_loopback() -> None:
    res = _res("paper-leaderless")
    plan = plan_zenoh(res, LaunchOptions(security="none"), "f")
    assert plan.topology_used == "mesh" and plan.security == "none" and plan.secure is None
    (listen,) = plan.mine.listen
    assert listen.startswith("tcp/127.0.0.1:") and plan.mine.mode == "peer"
    assert plan.seeds == [listen] and plan.child["connect"] == [listen]
    # children listen on an ephemeral port so gossip can link them to each other
    assert plan.child["mode"] == "peer" and plan.child["listen"] == ["tcp/127.0.0.1:0"]
    assert plan.child["lease_s"] == plan.mine.lease_s == run_lease(res.scenario)


def test_a_fleet_over_mesh_max_goes_through_the_launcher_as_router() -> None:
    res = _res("ring-20", **{"graph.n": MESH_MAX + 1})
    plan = plan_zenoh(res, LaunchOptions(security="none"), "f")
    assert plan.topology_used == "router" and plan.mine.mode == "router"
    assert plan.child["mode"] == "client" and plan.child["listen"] == []


def test_a_connect_endpoint_sends_everyone_there_and_fails_fast() -> None:
    res = _res("paper-leaderless", **{"zenoh.connect": ["tcp/10.0.0.9:7447"]})
    plan = plan_zenoh(res, LaunchOptions(security="none"), "f")
    assert plan.topology_used == "external" and plan.seeds == ["tcp/10.0.0.9:7447"]
    assert plan.mine.listen == () and plan.mine.connect == ("tcp/10.0.0.9:7447",)
    assert plan.mine.extra["connect/exit_on_failure"] is True


def test_lockstep_keeps_links_through_a_long_stall() -> None:
    realtime = _res("paper-leaderless").scenario
    lockstep = _res("paper-leaderless", **{"timing.clock": "lockstep"}).scenario
    assert run_lease(realtime) == realtime.zenoh.lease == 1.0
    assert run_lease(lockstep) == LOCKSTEP_LEASE_S
