"""The stop point under random network faults (issue 24): model/stop_distribution.py.

The Monte Carlo claims to *be* a set of lockstep runs, so it is held against them: its fault
draws against the runtime's FaultInjector decision by decision, its samples against the real
nodes run in one process (fleet/in_process.py) with the same run seed, to 1e-9, and against
the per-seed stop errors the real Zenoh fleets of the issue reported. Its link plan is held
against the launcher's (fleet/network_plan.py). Durations are short (a few seconds) except
where the issue's 80 s runs are reproduced.
"""

from __future__ import annotations

import asyncio
import math
import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rallypoint.fleet import network_plan
from rallypoint.fleet.in_process import run_in_process
from rallypoint.model.agreement import predicted_agreement_sampled
from rallypoint.model.fault_draws import Streams, link_delays, link_seeds
from rallypoint.model.fault_streams import link_seed, periods
from rallypoint.model.link_faults import LinkFaults
from rallypoint.model.reference import simulate_sampled
from rallypoint.model.stop_distribution import (
    Impairment,
    impairment_of,
    stop_distribution,
    stop_samples,
)
from rallypoint.runtime.impairment import FaultInjector, LinkParams, params_from_dict
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from tests.fleet_run import config

PAPER = config("paper-leaderless")


def _res(path: str | Path = PAPER, **values: object) -> Resolved:
    return resolve(load_scenario(path, {"timing.clock": "lockstep", **values}))


def _scenario(tmp_path: Path, network: str) -> Path:
    """paper-leaderless with a [network] section of its own."""
    path = tmp_path / "scenario.toml"
    path.write_text(Path(PAPER).read_text() + "\n" + network)
    return path


def _samples(res: Resolved, seeds: list[int], policy: str | None = None) -> np.ndarray:
    net = res.scenario.network
    imp = impairment_of(net, res.topology, res.law.sample_period)
    duration = res.scenario.timing.duration
    pol = policy or net.staleness
    return stop_samples(res.law, res.topology, res.initial, imp, duration, policy=pol, seeds=seeds)


# ----------------------------------------------------------------------- exactness


@pytest.mark.slow
def test_no_impairment_gives_the_exact_point_with_no_spread() -> None:
    res = _res(**{"timing.duration": 80.0})
    exact = predicted_agreement_sampled(res.law, res.topology, res.initial)
    ref = simulate_sampled(res.law, res.topology, res.initial, 80.0, record_every=10_000)
    assert exact is not None
    for policy in ("hold", "predict", "aligned"):
        dist = stop_distribution(
            res.law, res.topology, res.initial, {}, 80.0, policy=policy, samples=50
        )
        assert dist.std == 0.0 and dist.p05 == dist.mean == dist.p95 and dist.samples == 1
        assert dist.method.startswith("exact") and dist.predicted == exact
        assert abs(dist.mean - exact) < 1e-9  # settled by 80 s: 1.6e-11 apart
        assert abs(dist.mean - float(ref.final_plant[:, 0].mean())) < 1e-9


NETWORKS = {
    "loss, hold": "[network]\nloss = 0.3\n",
    "loss, aligned": '[network]\nloss = 0.3\nstaleness = "aligned"\n',
    "loss, predict": '[network]\nloss = 0.3\nstaleness = "predict"\n',
    "everything, aligned": (
        "[network]\nloss = 0.2\nburst_length = 3.0\ndelay = 0.02\njitter = 0.01\n"
        'jitter_distribution = "normal"\nreorder = 0.1\nduplicate = 0.1\n'
        'impair_sensor = true\nimpair_control = true\nstaleness = "aligned"\n'
    ),
    "exponential jitter, predict": (
        '[network]\nloss = 0.1\njitter = 0.015\njitter_distribution = "exponential"\n'
        'reorder = 0.2\nimpair_sensor = true\nstaleness = "predict"\n'
    ),
    "loss and an outage, aligned": (
        '[network]\nloss = 0.2\nstaleness = "aligned"\n'
        "[[network.outage]]\nvehicle = 2\nstart = 0.4\nend = 1.0\n"  # > the 33-stamp history
    ),
    "delay and outages, aligned": (
        '[network]\ndelay = 0.03\njitter = 0.01\nimpair_control = true\nstaleness = "aligned"\n'
        "[[network.link]]\nfrom = 4\nto = 2\nloss = 0.5\nburst_length = 4.0\n"
        "[[network.outage]]\nvehicle = 4\nstart = 0.5\nend = 1.3\n"  # > the 37-stamp history
        "[[network.outage]]\nlink = [1, 3]\nstart = 1.0\nend = 1.5\n"
    ),
}


@pytest.mark.parametrize("name", list(NETWORKS))
def test_a_sample_is_the_lockstep_run_of_its_seed(tmp_path: Path, name: str) -> None:
    # The real nodes (physics, vehicles, mailboxes, injectors, lockstep links) in one
    # process, seed 3: the Monte Carlo's sample for seed 3 is that run's stop, to 1e-9 …
    res = _res(_scenario(tmp_path, NETWORKS[name]), **{"timing.duration": 2.5, "seed": 3})
    run = asyncio.run(run_in_process(res))
    assert set(run.exit_codes.values()) == {0}, run.exit_codes
    got = _samples(res, [3, 4])
    assert abs(got[0] - float(run.x[-1].mean())) < 1e-9
    if "outage" in name:
        # stamps older than the own history were paired with the current estimate: with a
        # history long enough to hold them the run would have stopped elsewhere
        net = res.scenario.network
        imp = impairment_of(net, res.topology, res.law.sample_period)
        longer = stop_samples(
            res.law,
            res.topology,
            res.initial,
            replace(imp, aligned_history=4096),
            2.5,
            policy="aligned",
            seeds=[3],
        )
        assert abs(longer[0] - got[0]) > 1e-9
    # … and not by accident: another seed's run stops elsewhere.
    assert abs(got[1] - float(run.x[-1].mean())) > 1e-6


@pytest.mark.slow
def test_the_issues_zenoh_fleets_are_reproduced_seed_by_seed() -> None:
    # `up --loss 0.3 --seed 1..4` for 80 s, lockstep over Zenoh (issue 24): stop errors
    # aligned −0.080/+0.129/+0.023/+0.047, hold −0.405/−0.271/−0.302/−0.334.
    res = _res(**{"timing.duration": 80.0, "network.loss": 0.3})
    exact = predicted_agreement_sampled(res.law, res.topology, res.initial)
    assert exact is not None
    reported = {
        "aligned": [-0.080, 0.129, 0.023, 0.047],
        "hold": [-0.405, -0.271, -0.302, -0.334],
    }
    for policy, errors in reported.items():
        got = _samples(res, [1, 2, 3, 4], policy) - exact
        np.testing.assert_allclose(got, errors, rtol=0, atol=5e-4 + 1e-9)


@pytest.mark.slow
def test_the_issues_simulated_means_within_sampling_error() -> None:
    # The issue's independent simulation (12 seeds, 80 s): mean stop error / std. Here 60
    # seeds at 40 s (settled to 1e-4 under these losses); a mean must agree within four
    # standard errors of the difference (the issue's 12-seed ones included).
    issue = {
        ("aligned", 0.1): (0.007, 0.035),
        ("aligned", 0.3): (-0.037, 0.114),
        ("hold", 0.1): (-0.089, 0.022),
        ("hold", 0.3): (-0.358, 0.064),
    }
    for loss in (0.1, 0.3):
        res = _res(**{"timing.duration": 40.0, "network.loss": loss})
        imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
        for policy in ("aligned", "hold"):
            dist = stop_distribution(
                res.law, res.topology, res.initial, imp, 40.0, policy=policy, samples=60, seed=100
            )
            mean, std = issue[(policy, loss)]
            se = math.hypot(dist.std / math.sqrt(60), std / math.sqrt(12))
            assert abs(dist.mean_error - mean) < 4 * se, (policy, loss, dist.mean_error, se)
            assert dist.p05 < dist.mean < dist.p95
    # hold pays for the loss with a bias, aligned does not: the two are not the same law
    hold = stop_distribution(
        res.law, res.topology, res.initial, imp, 40.0, policy="hold", samples=20, seed=100
    )
    assert hold.mean_error < -0.2


# ----------------------------------------------------------------------- the fault draws

FAULTS = [
    LinkParams(loss=0.3),
    LinkParams(loss=0.25, burst_length=5.0),
    LinkParams(delay=0.013, jitter=0.01),
    LinkParams(loss=0.1, delay=0.02, jitter=0.01, jitter_distribution="normal"),
    LinkParams(jitter=0.02, jitter_distribution="exponential", reorder=0.3),
    LinkParams(loss=0.2, burst_length=2.0, duplicate=0.2, reorder=0.1),
    LinkParams(loss=0.1, outages=((1.0, 2.5), (4.0, 4.2))),
    LinkParams(outages=((0.0, 0.3),)),
]


@pytest.mark.parametrize("params", FAULTS, ids=lambda p: str(p.faults() | {"o": p.outages}))
def test_delays_are_the_injectors_decisions(params: LinkParams) -> None:
    ts, steps = 0.01, 800
    seeds = [link_seed(r, "estimate", 2, 1) for r in (0, 1, 7)] + [5, 2**33 + 1]
    got = link_delays(params, steps, ts, seeds, Streams())
    for row, seed in zip(got, seeds, strict=True):
        inj = FaultInjector(params, seed, reorder_extra=ts)
        want = []
        for k in range(steps):
            copies = inj.decide(k * ts)
            want.append(periods(copies[0], ts) if copies else -1)
        assert row.tolist() == want


def test_streams_are_pythons_random_and_seeds_the_runtimes() -> None:
    for seed in (0, 1, 2**32 - 1, 2**32, 2**64 - 1, link_seed(3, "control", 4, 0)):
        r = random.Random(seed)
        assert Streams().draws(seed, 500).tolist() == [r.random() for _ in range(500)]
    runs = [0, 1, 2, 99, 2**32 - 1, 12345]
    for kind, src, dst in (("estimate", 3, 1), ("sensor", 0, 5), ("control", 2, 0)):
        assert link_seeds(runs, kind, src, dst) == [link_seed(r, kind, src, dst) for r in runs]
    assert link_seeds([2**40], "estimate", 1, 2) == [link_seed(2**40, "estimate", 1, 2)]


def test_the_link_plan_is_the_launchers(tmp_path: Path) -> None:
    res = _res(_scenario(tmp_path, NETWORKS["delay and outages, aligned"] + ""))
    scn = res.scenario
    net = scn.network
    imp = impairment_of(net, res.topology, res.law.sample_period)
    want: dict[tuple[str, int, int], LinkFaults] = {}
    for i in range(res.topology.n):
        nbrs = [j + 1 for j in sorted(res.topology.neighbours(i))]
        for name, prm in network_plan.vehicle_links(scn, i + 1, nbrs).items():
            kind, _, peer = name.partition(":")
            key = ("sensor", 0, i + 1) if kind == "sensor" else ("estimate", int(peer), i + 1)
            want[key] = params_from_dict(prm)
    for name, prm in network_plan.control_links(scn, res.topology.n).items():
        want[("control", int(name.partition(":")[2]), 0)] = params_from_dict(prm)
    assert dict(imp.links) == want and len(want) == 15  # 10 estimate links + 5 controls
    fields = network_plan.aligned_fields(net, res.law.sample_period, "lockstep")
    assert (imp.aligned_lag, imp.aligned_history) == (
        fields["aligned_lag"],
        fields["aligned_history"],
    )


# ----------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("links", "policy", "match"),
    [
        ({("estimate", 2, 1): LinkFaults(loss=1.0)}, "hold", r"loss: expected a probability"),
        ({("estimate", 2, 1): LinkFaults(loss=-0.1)}, "hold", r"loss: expected a probability"),
        ({("estimate", 2, 1): LinkFaults(delay=-0.01)}, "hold", r"delay: expected seconds"),
        ({("estimate", 2, 1): LinkFaults(jitter_distribution="cauchy")}, "hold", "one of"),
        ({("estimate", 2, 1): LinkFaults(burst_length=0.5)}, "hold", "burst_length"),
        ({("estimate", 5, 1): LinkFaults(loss=0.1)}, "hold", r"estimate 5->1: expected a graph"),
        ({("sensor", 1, 1): LinkFaults(loss=0.1)}, "hold", r"sensor 1->1"),
        ({("radio", 1, 2): LinkFaults(loss=0.1)}, "hold", r"kind one of"),
        ({("estimate", 2, 1): LinkFaults(loss=0.1)}, "newest", r"staleness policy"),
    ],
)
def test_bad_input_is_a_one_line_value_error(
    links: dict[tuple[str, int, int], LinkFaults], policy: str, match: str
) -> None:
    res = _res(**{"timing.duration": 1.0})
    with pytest.raises(ValueError, match=match) as err:
        stop_distribution(res.law, res.topology, res.initial, links, 1.0, policy=policy)
    assert "\n" not in str(err.value)


def test_bad_run_parameters_are_one_line_value_errors() -> None:
    res = _res(**{"timing.duration": 1.0})
    imp = Impairment({("estimate", 2, 1): LinkFaults(loss=0.1)})
    args = (res.law, res.topology, res.initial, imp)
    for kw, match in (
        ({"samples": 0}, "samples"),
        ({"seed": -1}, "seed"),
        ({"duration": 0.0}, "duration"),
        ({"duration": math.nan}, "duration"),
    ):
        duration = float(kw.pop("duration", 1.0))
        with pytest.raises(ValueError, match=match) as err:
            stop_distribution(*args, duration, policy="hold", **kw)  # type: ignore[arg-type]
        assert "\n" not in str(err.value)
    lf = _res(config("paper-leader-follower"), **{"timing.duration": 1.0})
    with pytest.raises(ValueError, match="leaderless fleets only"):
        stop_distribution(lf.law, lf.topology, lf.initial, {}, 1.0, policy="hold")
