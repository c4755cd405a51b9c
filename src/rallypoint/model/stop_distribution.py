"""Where the fleet stops under random network faults: the stop point's distribution (issue 24).

Without faults the sampled fleet stops at the discrete Lemma 1's point
(:func:`~rallypoint.model.agreement.predicted_agreement_sampled`, docs/algorithm.md §6);
under a fixed delay at the point :class:`~rallypoint.model.delayed.DelayedFleet` reaches.
Under random loss, jitter, reordering or outages the stop point is a random variable, a
function of the run seed. :func:`stop_distribution` gives its mean, standard deviation and
5–95 % interval for a staleness policy; :func:`stop_samples` the stop of given run seeds.

**Method: a Monte Carlo of lockstep runs.** Sample m is the lockstep run with run seed
``seed + m``, reproduced exactly rather than imitated:

- *the same faults* (:mod:`rallypoint.model.fault_draws`). Every impaired link — the
  receivers' estimate links j → i, and the sensor and control links when the scenario
  impairs them (:func:`impairment_of`: the launcher's ``fleet/network_plan.py`` rules) —
  draws from the stream :class:`rallypoint.runtime.impairment.FaultInjector` draws from,
  ``random.Random(link_seed(run seed, stream, src, dst))``, in its order, once per stamp
  0 … steps − 1 (lockstep, ``runtime/lockstep_link.py``); a delay becomes whole periods.
- *the same use of what arrived* (:mod:`rallypoint.model.faulty_fleet`): the newest stamp
  per link, a neighbour never heard from left out, no reading yet → open loop, the physics
  holding the newest control, and ``hold`` / ``predict`` / ``aligned`` as
  ``model/stationary_law.py`` (the law the vehicles run) applies them, with the aligned L and
  own history of the briefs.
- *vectorised*: seeds × vehicles × links are numpy arrays, one Python loop runs over the
  steps. tests/test_stop_distribution.py holds samples against the real nodes run in one
  process (``fleet/in_process.py``) with the same seed, to 1e-9 (they agree to ~1e-14).

The stop point is the fleet's mean position at the end of the run, t = ``duration``
(``reached_agreement`` of :func:`rallypoint.model.metrics.assess`, what ``up`` measures); the
stop *error* is that minus the undelayed discrete Lemma 1 point
(:attr:`StopDistribution.predicted`). Without any impairment the run is deterministic: one
sample, zero spread, the sampled reference at ``duration`` (the Lemma 1 point once the fleet
has settled: 1.6e-11 apart for the §7 example at 80 s). A realtime run adds the real
network's latency and timing (and its aligned L is one period longer): it matches only in
distribution, roughly.

Exactness caveats: normal and exponential jitter go through numpy's log, sin and cos, which
may differ from Python's math in the last bit, moving a delay across a period boundary with
probability ~1e-16 per message; float sums are taken in another order than a vehicle's
(~1e-15 relative).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.agreement import predicted_agreement_sampled
from rallypoint.model.delayed import check_policy
from rallypoint.model.design import Controller
from rallypoint.model.fault_draws import outages_of
from rallypoint.model.fault_streams import STREAMS, LinkParams
from rallypoint.model.faulty_fleet import FaultyFleet
from rallypoint.model.link_faults import LinkFaults
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = [
    "Impairment",
    "LinkKey",
    "NetworkLike",
    "StopDistribution",
    "impairment_of",
    "stop_distribution",
    "stop_samples",
]

FloatArray = NDArray[np.float64]

LinkKey = tuple[str, int, int]
"""A directed link, 1-based ids, 0 the physics: ``("estimate", j, i)`` (j's estimates as i
receives them), ``("sensor", 0, i)``, ``("control", i, 0)`` — the runtime's seeding triple."""

JITTER_DISTRIBUTIONS = ("uniform", "normal", "exponential")
#: jitter as a bound, for the aligned lag (the launcher's ``fleet/network_plan.py`` values)
JITTER_SPAN = {"uniform": 1.0, "normal": 4.0, "exponential": 9.0}
#: own history beyond the lag, and its cap (``model/stationary_law.py``)
MARGIN_PERIODS = 32
MAX_HISTORY = 4096


@dataclass(frozen=True)
class Impairment:
    """What the receivers of a run inject: the impaired links and the aligned policy's L and
    own-history length (as a lockstep run's briefs carry them).

    ``links`` maps a :data:`LinkKey` to its faults (a :class:`LinkParams` carries outages, a
    plain :class:`LinkFaults` none); a link not in it is clean. ``aligned_history`` 0 means
    the vehicles' default (32 periods).
    """

    links: Mapping[LinkKey, LinkFaults] = field(default_factory=dict)
    aligned_lag: int = 0
    aligned_history: int = 0

    @property
    def faulty(self) -> bool:
        """Whether any link injects anything."""
        return any(_active(p) for p in self.links.values())


@dataclass(frozen=True)
class StopDistribution:
    """The stop point (mean position at t = duration) over ``samples`` lockstep runs."""

    policy: str
    mean: float
    std: float
    p05: float
    p95: float
    samples: int
    method: str
    #: the undelayed discrete Lemma 1 point the stop error is measured from
    predicted: float
    #: run seed of the first sample (sample m has seed first_seed + m)
    first_seed: int = 0
    #: every sample's stop point, in seed order
    stops: tuple[float, ...] = ()

    @property
    def mean_error(self) -> float:
        """Mean stop error: mean − the undelayed prediction."""
        return self.mean - self.predicted

    def as_dict(self) -> dict[str, object]:
        """Plain numbers (JSON), without the per-seed samples."""
        return {
            "policy": self.policy,
            "mean": self.mean,
            "std": self.std,
            "p05": self.p05,
            "p95": self.p95,
            "mean_error": self.mean_error,
            "predicted": self.predicted,
            "samples": self.samples,
            "first_seed": self.first_seed,
            "method": self.method,
        }


# ----------------------------------------------------------------------- scenario side


class _OutageLike(Protocol):
    @property
    def start(self) -> float: ...
    @property
    def end(self) -> float: ...
    @property
    def vehicle(self) -> int | None: ...
    @property
    def link(self) -> tuple[int, int] | None: ...


class _FaultsLike(Protocol):
    @property
    def delay(self) -> float: ...
    @property
    def jitter(self) -> float: ...
    @property
    def jitter_distribution(self) -> str: ...
    @property
    def reorder(self) -> float: ...


class NetworkLike(_FaultsLike, Protocol):
    """What :func:`impairment_of` reads of a scenario's ``[network]``
    (``rallypoint.scenario.schema.NetworkSpec``; the model does not import the scenario)."""

    @property
    def impair_sensor(self) -> bool: ...
    @property
    def impair_control(self) -> bool: ...
    @property
    def links(self) -> Sequence[_FaultsLike]: ...
    @property
    def outages(self) -> Sequence[_OutageLike]: ...

    def impairment(self, src: int, dst: int) -> LinkFaults: ...


def impairment_of(network: NetworkLike, topology: Topology, sample_period: float) -> Impairment:
    """The links a lockstep run of this ``[network]`` impairs, and its aligned L and history.

    The launcher's rules (``fleet/network_plan.py``, checked equal in the tests): each
    vehicle's estimate link from each neighbour (its override or the defaults, plus the
    outages of that link and of either end vehicle), its sensor link with
    ``impair_sensor``, its control link at the physics with ``impair_control``; only links
    that inject something. L is the configured worst-case delay in whole periods (jitter
    counted as its bound, reordering as one period), the history L + 1 + 32 — whatever the
    scenario's own staleness policy, so that every policy can be asked about.
    """
    links: dict[LinkKey, LinkFaults] = {}
    for i in range(topology.n):
        vid = i + 1
        for j0 in sorted(topology.neighbours(i)):
            j = j0 + 1
            outages = tuple(
                (float(o.start), float(o.end))
                for o in network.outages
                if (o.vehicle is not None and o.vehicle in (j, vid))
                or (o.link is not None and tuple(o.link) == (j, vid))
            )
            p = LinkParams(**network.impairment(j, vid).faults(), outages=outages)
            if p.active:
                links[("estimate", j, vid)] = p
        if network.impair_sensor:
            p = LinkParams(**network.impairment(0, vid).faults())
            if p.active:
                links[("sensor", 0, vid)] = p
    if network.impair_control:
        for i in range(topology.n):
            p = LinkParams(**network.impairment(i + 1, 0).faults())
            if p.active:
                links[("control", i + 1, 0)] = p
    worst = 0.0
    for imp in [network, *network.links]:
        span = JITTER_SPAN.get(imp.jitter_distribution, 4.0) * imp.jitter
        worst = max(worst, imp.delay + span + (sample_period if imp.reorder else 0.0))
    lag = math.ceil(worst / sample_period - 1e-9)
    return Impairment(
        links=links,
        aligned_lag=min(lag, MAX_HISTORY - 1 - MARGIN_PERIODS),
        aligned_history=min(MAX_HISTORY, lag + 1 + MARGIN_PERIODS),
    )


# ----------------------------------------------------------------------- checks


def _active(p: LinkFaults) -> bool:
    return p.faulty or bool(getattr(p, "outages", ()))


def _check_faults(name: str, p: LinkFaults) -> None:
    def bad(what: str, expected: str, got: object) -> ValueError:
        return ValueError(f"link {name}: {what}: expected {expected}, got {got!r}")

    finite = (p.loss, p.burst_length, p.delay, p.jitter, p.duplicate, p.reorder)
    if not all(isinstance(x, int | float) and math.isfinite(x) for x in finite):
        raise ValueError(f"link {name}: fault parameters must be finite numbers")
    if not 0.0 <= p.loss < 1.0:
        raise bad("loss", "a probability in [0, 1)", p.loss)
    if p.burst_length < 1.0:
        raise bad("burst_length", "a mean burst of >= 1 message", p.burst_length)
    if p.delay < 0.0:
        raise bad("delay", "seconds >= 0", p.delay)
    if p.jitter < 0.0:
        raise bad("jitter", "seconds >= 0", p.jitter)
    if p.jitter_distribution not in JITTER_DISTRIBUTIONS:
        raise bad(
            "jitter_distribution",
            f"one of {', '.join(JITTER_DISTRIBUTIONS)}",
            p.jitter_distribution,
        )
    for what in ("duplicate", "reorder"):
        x = getattr(p, what)
        if not 0.0 <= x < 1.0:
            raise bad(what, "a probability in [0, 1)", x)
    for a, b in outages_of(p):
        if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
            raise bad("outages", "[start, end) with 0 <= start < end", (a, b))


def _check_links(links: Mapping[LinkKey, LinkFaults], topology: Topology) -> None:
    edges = {(i, j) for i, j, _ in topology.edges} | {(j, i) for i, j, _ in topology.edges}
    n = topology.n
    for key, p in links.items():
        if not (isinstance(key, tuple) and len(key) == 3 and key[0] in STREAMS):
            raise ValueError(
                f"link {key!r}: expected (kind, src, dst), kind one of {', '.join(STREAMS)}"
            )
        kind, src, dst = key
        name = f"{kind} {src}->{dst}"
        ok = {
            "estimate": (src - 1, dst - 1) in edges,
            "sensor": src == 0 and 1 <= dst <= n,
            "control": dst == 0 and 1 <= src <= n,
        }[kind]
        if not ok:
            what = {
                "estimate": "a graph edge j -> i (1-based ids)",
                "sensor": "sensor 0 -> i, i in 1..N",
                "control": "control i -> 0, i in 1..N",
            }[kind]
            raise ValueError(f"link {name}: expected {what}")
        _check_faults(name, p)


def _impairment(network: Impairment | Mapping[LinkKey, LinkFaults], ts: float) -> Impairment:
    """An :class:`Impairment`; a bare mapping gets the lockstep L and history of its links."""
    if isinstance(network, Impairment):
        return network
    worst = 0.0
    for p in network.values():
        span = JITTER_SPAN.get(p.jitter_distribution, 4.0) * p.jitter
        worst = max(worst, p.delay + span + (ts if p.reorder else 0.0))
    lag = math.ceil(worst / ts - 1e-9) if worst > 0 else 0
    return Impairment(
        links=dict(network),
        aligned_lag=min(lag, MAX_HISTORY - 1 - MARGIN_PERIODS),
        aligned_history=min(MAX_HISTORY, lag + 1 + MARGIN_PERIODS),
    )


# ----------------------------------------------------------------------- the API


def _checked(
    law: SampledLaw,
    topology: Topology,
    network: Impairment | Mapping[LinkKey, LinkFaults],
    duration: float,
    policy: str,
) -> tuple[Impairment, str, int]:
    if law.design.controller is not Controller.LEADERLESS:
        raise ValueError(
            "stop distribution: leaderless fleets only (leader-follower stops at its rally "
            "point, the conventional baseline never stops)"
        )
    pol = check_policy(policy, law.design.controller)
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: expected seconds > 0, got {duration!r}")
    if not isinstance(network, Impairment | Mapping):
        raise ValueError(
            f"network: expected an Impairment or a mapping of links, got {type(network).__name__}"
        )
    _check_links(network.links if isinstance(network, Impairment) else network, topology)
    imp = _impairment(network, law.sample_period)
    for what, x in (("aligned_lag", imp.aligned_lag), ("aligned_history", imp.aligned_history)):
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise ValueError(f"{what}: expected an int >= 0 periods, got {x!r}")
    steps = round(duration / law.sample_period)
    if steps < 1:
        raise ValueError(f"duration: expected at least one sample period, got {duration!r}")
    return imp, pol, steps


def stop_samples(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    network: Impairment | Mapping[LinkKey, LinkFaults],
    duration: float,
    *,
    policy: str,
    seeds: Iterable[int],
) -> FloatArray:
    """The stop point (mean position at t = ``duration``) of the lockstep run with each run
    seed in ``seeds`` under ``network``'s faults and the staleness ``policy`` (module
    docstring). ValueError, one line, for input that does not describe a run."""
    imp, pol, steps = _checked(law, topology, network, duration, policy)
    run_seeds = [int(s) for s in seeds]
    if any(s < 0 for s in run_seeds):
        raise ValueError(f"seeds: expected ints >= 0, got {min(run_seeds)}")
    fleet = FaultyFleet.build(
        law,
        topology,
        initial,
        [(key, p) for key, p in imp.links.items() if _active(p)],
        policy=pol,
        steps=steps,
        lag=imp.aligned_lag,
        history=imp.aligned_history or MARGIN_PERIODS,
    )
    return fleet.stops(run_seeds)


def stop_distribution(
    law: SampledLaw,
    topology: Topology,
    initial: InitialState,
    network: Impairment | Mapping[LinkKey, LinkFaults],
    duration: float,
    *,
    policy: str,
    samples: int = 200,
    seed: int = 0,
) -> StopDistribution:
    """The stop point's distribution over ``samples`` lockstep runs, run seeds ``seed`` …
    ``seed + samples − 1`` (module docstring: the method). ``network`` is an
    :class:`Impairment` (:func:`impairment_of` builds it from a scenario's ``[network]``) or
    a bare mapping of impaired links (its aligned L and history then follow from their
    delays, as the launcher sizes them). Without any impairment: one deterministic run,
    zero spread. Percentiles are numpy's linear-interpolation ones; std is the sample one
    (ddof = 1)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples: expected an int >= 1, got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
    imp, pol, steps = _checked(law, topology, network, duration, policy)
    predicted = predicted_agreement_sampled(law, topology, initial)
    assert predicted is not None  # leaderless
    ts = law.sample_period
    if not imp.faulty:
        stops = stop_samples(law, topology, initial, imp, duration, policy=pol, seeds=[seed])
        x = float(stops[0])
        return StopDistribution(
            policy=pol,
            mean=x,
            std=0.0,
            p05=x,
            p95=x,
            samples=1,
            method=(
                f"exact: no impairment, one deterministic lockstep run ({steps} steps at "
                f"T_s = {ts:g} s)"
            ),
            predicted=float(predicted),
            first_seed=seed,
            stops=(x,),
        )
    stops = stop_samples(
        law, topology, initial, imp, duration, policy=pol, seeds=range(seed, seed + samples)
    )
    kinds = sorted({k[0] for k, p in imp.links.items() if _active(p)})
    return StopDistribution(
        policy=pol,
        mean=float(stops.mean()),
        std=float(stops.std(ddof=1)) if samples > 1 else 0.0,
        p05=float(np.percentile(stops, 5)),
        p95=float(np.percentile(stops, 95)),
        samples=samples,
        method=(
            f"Monte Carlo of {samples} lockstep runs (run seeds {seed}..{seed + samples - 1}; "
            f"the runtime's seeded fault streams on the impaired {'/'.join(kinds)} links; "
            f"{steps} steps at T_s = {ts:g} s)"
        ),
        predicted=float(predicted),
        first_seed=seed,
        stops=tuple(float(s) for s in stops),
    )
