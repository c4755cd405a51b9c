"""What the model says about each cell of a sweep, to set beside what its runs did (issue 24).

Every prediction is made from the cell's own scenario, the one ``rallypoint up`` resolves
for the cell's runs: the config with the overrides :class:`~rallypoint.sweep.run.UpRunner`
passes (``--loss``, ``--delay``, ``--jitter``, ``--duration``, ``--clock``, ``--staleness``
when swept, ``--seed``), parsed back from the same text.

**The stop point's distribution** (:meth:`SweepModel.predict`, before the first run). Under
a random impairment (loss, jitter, duplication, reordering or an outage; a fixed delay alone
is deterministic, and design gives its stop point exactly) the stop point is a random
variable of the run seed. Its distribution is the Monte Carlo of
:func:`rallypoint.model.stop_distribution.stop_distribution` — lockstep runs reproduced
exactly, the runtime's own seeded fault streams — over ``samples`` run seeds *disjoint from
the sweep's* (``max(seeds) + 1`` on), so that no run is part of its own prediction: mean,
sample standard deviation, numpy's linear 5 % and 95 % points. It is computed once per cell
configuration, not per seed (a fleet whose states or graph follow the run seed gets one per
distinct fleet). The same vectorised pass also runs the cell's own seeds: where a lockstep
run of that seed ends (``model_stop_same_seed``; the run's reached point equals it to ~1e-12
in lockstep, a realtime run only roughly). No distribution for a fleet without a stop point
(leader-follower, the conventional baseline, a user law).

**Settling under the cell's delay** (:meth:`SweepModel.settling`, at the end, only for cells
with a run that did not converge). Design's settling estimate
(:func:`rallypoint.report.design_checks.settling_estimate`: ln(initial spread / tolerance)
time constants of the slowest sampled mode, at least 4.6, plus the settle window) with the
time constant of the *delayed* loop's slowest mode instead
(:func:`rallypoint.model.margins.delayed_radius` at the cell's worst delay in whole periods
— fixed delay plus the jitter's worst case, as design's delay checks count it — under the
cell's policy). A run that did not converge is then "not settled in time" when that estimate
exceeds the duration, "diverged" when the delay is beyond the policy's delay margin (or the
delayed loop's radius is ≥ 1), and "not converged" otherwise (it should have settled).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rallypoint.model.agreement import predicted_agreement_sampled
from rallypoint.model.errors import RallypointError
from rallypoint.model.fault_draws import outages_of
from rallypoint.model.margins import DENSE_AUGMENTED_LIMIT, delay_augmented_matrix, delayed_radius
from rallypoint.model.stop_distribution import StopDistribution, impairment_of, stop_samples
from rallypoint.report.design_checks import settling_estimate, worst_delay_s
from rallypoint.scenario.load import load_scenario
from rallypoint.scenario.resolve import Resolved, resolve
from rallypoint.scenario.schema import NetworkSpec, Scenario
from rallypoint.sweep.grid import RunSpec, SweepMeta, format_delay, parse_delay

__all__ = [
    "DIVERGED",
    "NOT_SETTLED",
    "PREDICTION_SAMPLES",
    "CellKey",
    "Settling",
    "StopPrediction",
    "SweepModel",
    "cell_overrides",
    "random_impairment",
]

#: Monte Carlo samples per cell: the 5 % and 95 % points to about ±0.2 σ of the stop point
#: (a normal one's: √(0.05 · 0.95 / 100) / φ(1.645))
PREDICTION_SAMPLES = 100

#: the statuses of a run that did not converge, when the model can say why
NOT_SETTLED = "not settled in time"
DIVERGED = "diverged"

CellKey = tuple[str, float, float]
"""A cell: (policy, loss, delay in seconds)."""


def random_impairment(network: NetworkSpec) -> bool:
    """Whether ``[network]`` makes the stop point random (the rule of
    ``report/stop_report.py``): loss, jitter, duplication or reordering on the defaults or
    any link, or an outage. A fixed delay alone does not."""
    faulty = any(s.loss or s.jitter or s.duplicate or s.reorder for s in (network, *network.links))
    return faulty or bool(network.outages)


def cell_overrides(meta: SweepMeta, spec: RunSpec) -> dict[str, object]:
    """The scenario overrides of one run, as ``rallypoint up`` gets them from
    :meth:`UpRunner.command <rallypoint.sweep.run.UpRunner.command>` (the same text, parsed
    back the same way)."""
    out: dict[str, object] = {
        "timing.clock": meta.clock,
        "network.loss": float(f"{spec.loss:.12g}"),
        "network.delay": parse_delay(format_delay(spec.delay_s)),
        "network.jitter": parse_delay(format_delay(meta.jitter_s)),
        "seed": spec.seed,
    }
    if meta.duration is not None:
        out["timing.duration"] = float(f"{meta.duration:.12g}")
    if spec.policy is not None:
        out["network.staleness"] = spec.policy
    return out


@dataclass(frozen=True)
class StopPrediction:
    """The predicted stop distribution of a run's cell and the model's stop for its seed."""

    distribution: StopDistribution
    #: where the lockstep run of this seed stops (None if not computed)
    same_seed: float | None = None

    def inside(self, stop: float) -> bool:
        """``stop`` within the 90 % interval [p05, p95] (a NaN is not)."""
        return bool(self.distribution.p05 <= stop <= self.distribution.p95)


@dataclass(frozen=True)
class Settling:
    """How long the cell's fleet takes to settle under its delay (module docstring)."""

    delay_periods: int
    duration: float
    #: the delayed loop's slowest-mode radius (agreement excluded); None: not computed
    radius: float | None
    #: the settling estimate (s); None when unstable or not computed
    settling_s: float | None
    #: why nothing was estimated, if nothing was
    note: str | None = None

    def verdict(self) -> tuple[str, str] | None:
        """``("diverged", why)``, ``("not settled in time", why)``, or None (it should have
        settled: plain "not converged")."""
        if self.radius is not None and self.radius >= 1.0:
            return (
                DIVERGED,
                f"the loop is unstable under this delay: spectral radius {self.radius:.6f} "
                f">= 1 at {self.delay_periods} period{'s' if self.delay_periods != 1 else ''}",
            )
        if self.settling_s is not None and self.settling_s > self.duration:
            return (
                NOT_SETTLED,
                f"settling under this delay ≈ {self.settling_s:.3g} s > duration "
                f"{self.duration:g} s",
            )
        return None


def _fleet_key(scn: Scenario) -> str:
    """What makes two runs of a cell the same fleet (the seed may draw states or a graph)."""
    return repr((scn.n, scn.graph, scn.disturbance, scn.initial))


class SweepModel:
    """The predictions of every cell of ``meta``'s grid for the scenario at ``config``.

    :meth:`predict` computes the stop distributions (the sweep calls it before the first
    run); :meth:`stop` looks one up for a run; :meth:`settling` estimates settling under a
    cell's delay on demand (cached). Nothing here raises for a cell the model cannot
    predict: that cell has no prediction, and :attr:`errors` says why.
    """

    def __init__(self, config: str, meta: SweepMeta, *, samples: int = PREDICTION_SAMPLES) -> None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise ValueError(f"samples: expected an int >= 0, got {samples!r}")
        self.config = config
        self.meta = meta
        self.samples = samples
        #: the first Monte Carlo run seed: past every seed of the sweep
        self.first_seed = max(meta.seeds, default=-1) + 1
        #: wall seconds spent predicting (stop distributions and settling estimates)
        self.seconds = 0.0
        self.errors: dict[CellKey, str] = {}
        self._scn: dict[tuple[CellKey, int], Scenario] = {}
        self._res: dict[tuple[CellKey, str], Resolved] = {}
        self._stops: dict[tuple[CellKey, int], StopPrediction] = {}
        self._dists: dict[CellKey, StopDistribution] = {}
        self._settling: dict[CellKey, Settling | None] = {}
        self._predicted = False

    # --- the cells ------------------------------------------------------------------------

    def key(self, spec: RunSpec) -> CellKey:
        """The cell of a run: its policy (the scenario's when not swept), loss and delay."""
        return (spec.policy or self.meta.staleness, spec.loss, spec.delay_s)

    def _cells(self) -> dict[CellKey, list[RunSpec]]:
        cells: dict[CellKey, list[RunSpec]] = {}
        for spec in self.meta.specs():
            cells.setdefault(self.key(spec), []).append(spec)
        return cells

    def scenario(self, spec: RunSpec) -> Scenario:
        """The scenario ``up`` loads for ``spec`` (cached; loading is milliseconds)."""
        at = (self.key(spec), spec.seed)
        if at not in self._scn:
            self._scn[at] = load_scenario(self.config, cell_overrides(self.meta, spec))
        return self._scn[at]

    def resolved(self, spec: RunSpec) -> Resolved:
        """The scenario ``up`` runs for ``spec``, resolved once per cell and fleet (what the
        predictions read of it does not depend on the seed otherwise)."""
        scn = self.scenario(spec)
        at = (self.key(spec), _fleet_key(scn))
        if at not in self._res:
            self._res[at] = resolve(scn)
        return self._res[at]

    # --- the stop distribution --------------------------------------------------------------

    def predict(self, on_cell: Callable[[int, int], None] | None = None) -> int:
        """Every random cell's stop distribution (once; later calls return at once); returns
        how many cells got one. ``on_cell(done, total)`` is called after each cell."""
        if self._predicted:
            return len(self._dists)
        self._predicted = True
        if self.samples == 0:
            return 0
        t0 = time.perf_counter()
        try:
            cells = self._cells()
            for done, (key, specs) in enumerate(cells.items(), start=1):
                try:
                    self._predict_cell(key, specs)
                except (RallypointError, ValueError, FloatingPointError) as exc:
                    self.errors[key] = str(exc).splitlines()[0] if str(exc) else repr(exc)
                if on_cell is not None:
                    on_cell(done, len(cells))
        finally:
            self.seconds += time.perf_counter() - t0
        return len(self._dists)

    def _predict_cell(self, key: CellKey, specs: list[RunSpec]) -> None:
        if not random_impairment(self.scenario(specs[0]).network):
            return  # deterministic: design's (delayed) stop point is exact
        groups: dict[str, list[RunSpec]] = {}
        for spec in specs:
            groups.setdefault(_fleet_key(self.scenario(spec)), []).append(spec)
        for members in groups.values():
            res = self.resolved(members[0])
            if not res.has_stop_point:
                return  # no stop point to predict
            dist, same = self._distribution(res, key[0], [s.seed for s in members])
            self._dists.setdefault(key, dist)
            for spec, x in zip(members, same, strict=True):
                self._stops[(key, spec.seed)] = StopPrediction(dist, x)

    def _distribution(
        self, res: Resolved, policy: str, run_seeds: list[int]
    ) -> tuple[StopDistribution, list[float]]:
        """The Monte Carlo (``stop_distribution``'s statistics over seeds first_seed …) and
        the runs' own seeds, in one vectorised pass."""
        law, ts = res.law, res.law.sample_period
        duration = res.scenario.timing.duration
        imp = impairment_of(res.scenario.network, res.topology, ts)
        mc = list(range(self.first_seed, self.first_seed + self.samples))
        with np.errstate(over="ignore", invalid="ignore"):
            stops = stop_samples(
                law, res.topology, res.initial, imp, duration, policy=policy, seeds=mc + run_seeds
            )
        sample = stops[: self.samples]
        predicted = predicted_agreement_sampled(law, res.topology, res.initial)
        assert predicted is not None  # leaderless
        active = (k for k, p in imp.links.items() if p.faulty or outages_of(p))
        kinds = sorted({k[0] for k in active})
        steps = round(duration / ts)
        dist = StopDistribution(
            policy=policy,
            mean=float(sample.mean()),
            std=float(sample.std(ddof=1)) if self.samples > 1 else 0.0,
            p05=float(np.percentile(sample, 5)),
            p95=float(np.percentile(sample, 95)),
            samples=self.samples,
            method=(
                f"Monte Carlo of {self.samples} lockstep runs (run seeds {mc[0]}..{mc[-1]}, "
                f"none of the sweep's; the runtime's seeded fault streams on the impaired "
                f"{'/'.join(kinds)} links; {steps} steps at T_s = {ts:g} s)"
            ),
            predicted=float(predicted),
            first_seed=mc[0],
            stops=tuple(float(x) for x in sample),
        )
        return dist, [float(x) for x in stops[self.samples :]]

    def stop(self, spec: RunSpec) -> StopPrediction | None:
        """The prediction a run is judged against (None: its cell has none)."""
        return self._stops.get((self.key(spec), spec.seed))

    def distribution(self, key: CellKey) -> StopDistribution | None:
        """A cell's stop distribution (of its first fleet), or None."""
        return self._dists.get(key)

    def distributions(self) -> dict[CellKey, StopDistribution]:
        """Every cell's stop distribution, in grid order."""
        return dict(self._dists)

    # --- settling under the delay -------------------------------------------------------------

    def delay_periods(self, spec: RunSpec) -> int:
        """The cell's worst delay in whole periods (design's delay checks' count)."""
        res = self.resolved(spec)
        worst = worst_delay_s(res)
        return math.ceil(worst / res.law.sample_period - 1e-9) if worst > 0 else 0

    def settling(self, spec: RunSpec) -> Settling | None:
        """Settling under the cell's delay (module docstring), or None where design has no
        settling estimate (a user law, the conventional baseline). Cached per cell."""
        key = self.key(spec)
        if key not in self._settling:
            t0 = time.perf_counter()
            try:
                self._settling[key] = self._settle(spec)
            except (RallypointError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                self.errors.setdefault(key, str(exc).splitlines()[0] if str(exc) else repr(exc))
                self._settling[key] = None
            finally:
                self.seconds += time.perf_counter() - t0
        return self._settling[key]

    def _settle(self, spec: RunSpec) -> Settling | None:
        res = self.resolved(spec)
        base = settling_estimate(res)
        if base is None:
            return None
        duration = res.scenario.timing.duration
        periods = self.delay_periods(spec)
        if periods == 0:
            return Settling(0, duration, base["slowest_radius"], base["settling_s"])
        ts = res.law.sample_period
        policy = self.key(spec)[0]
        size = delay_augmented_matrix(res.design, res.topology, ts, periods, policy).shape[0]
        if size > DENSE_AUGMENTED_LIMIT:
            return Settling(
                periods,
                duration,
                None,
                None,
                note=f"not estimated: the delayed loop has {size} > {DENSE_AUGMENTED_LIMIT} states",
            )
        radius = delayed_radius(res.design, res.topology, ts, periods, policy)
        if not 0.0 < radius < 1.0:
            return Settling(periods, duration, radius, None)
        tau = ts / -math.log(radius)
        settling = base["time_constants"] * tau + res.scenario.criteria.settle_window
        return Settling(periods, duration, radius, settling)
