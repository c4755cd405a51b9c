"""The paper's stationary consensus law, and the conventional baseline, as per-vehicle laws.

Vehicle i runs the observer-based law of docs/algorithm.md §3 (4)–(5) (leaderless), §4
(leader-follower) or §5 (the conventional baseline), sampled as §6: at step k, from its
estimate ê_i[k] = (x̂, v̂, ẑ) and its neighbours' estimates,

    u_i[k]   = −α_v v̂_i + k_cx·sx + k_cv·sv + K_cd ẑ_i                       (§3 (4), §6 step 2)
    ê_i[k+1] = Φ ê_i[k] + Γ_u u_i[k] + Γ_ε (ŷ_r,i − ζ_i)[k]                 (§6 step 3)

with sx, sv, ŷ_r the relative sums of :func:`rallypoint.model.vehicle_kernel.relative_sums`.
It shares its estimate and its last control: ``(x, v, u, z1 … z_nz)``, the share stamped
k + 1 holding ê_i[k+1] and u_i[k] (the control the "predict" policy carries a stale estimate
forward with). The arithmetic is :class:`~rallypoint.model.vehicle_kernel.VehicleKernel`'s,
the reference simulator's sampled matrices in plain floats: this law through the one-process
reference agrees with the vectorised kernel to 1e-12.

A stale neighbour (stamp k − a, a > 0) is used by the staleness policy (§6, "Delays"):
``hold`` as it is, ``predict`` carried forward a periods (ê ← Φ ê + Γ_u u), ``aligned``
paired in the consensus terms with this vehicle's *own* estimate of the same stamp (the
neighbour's share stamped at most k − L, :attr:`StationaryLaw.lag` = L; the innovation keeps
the newest). Without a reading yet (no sensor stamp at or before k) the observer runs open
loop (ε = 0).

Aligned, in more detail. Jitter makes the two ends of an edge hold different newest stamps,
so the terms stop cancelling. Both ends therefore read the neighbour's estimate at or before
one common stamp, k − L, with L the configured worst-case delay in periods (network-wide, so
every vehicle uses the same L): under any delay bounded by L both ends use stamp k − L
exactly. Every edge is left out of the consensus terms before step L, at both ends alike (a
rule that does not depend on what arrived); after it, a neighbour with nothing at or before
k − L (its messages lost) is paired at its newest stamp rather than left out, because a term
present at one end only costs the whole relative position, a stamp mismatch only the
relative velocity. For a fixed delay L is the delay itself, the newest stamp. Only a loss
(or a delay beyond L) makes the ends differ.

``params`` (what a brief carries; :func:`params_of` builds them from a sampled law):
``kernel`` — VehicleKernel.build's fields (controller, g1, g2, alpha_v, k_cx, k_cv, K_cd,
Phi, Gamma_u, Gamma_eps, sample_period); ``staleness`` — hold | predict | aligned;
``aligned_lag``, ``aligned_history`` — the aligned policy's L and own-history length.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rallypoint.model.law import Inputs, Share, Vehicle
from rallypoint.model.vehicle_kernel import Est, VehicleKernel

if TYPE_CHECKING:  # the numpy side: only the launcher and tools build params from a law
    from rallypoint.model.reference import InitialState
    from rallypoint.model.sampled import SampledLaw
    from rallypoint.model.topology import Topology

__all__ = [
    "DEFAULT_HISTORY",
    "MARGIN_PERIODS",
    "MAX_HISTORY",
    "POLICIES",
    "ConventionalLaw",
    "OwnHistory",
    "StationaryLaw",
    "StationaryState",
    "params_of",
    "vehicles_of",
]

POLICIES = ("hold", "predict", "aligned")
#: Periods of own history kept beyond the configured delay and jitter: an unimpaired
#: network's own latency, runs of lost messages (hold-last reaches one period further back
#: per loss) and reordering (fleet/network_plan.py sizes each brief's history with it).
MARGIN_PERIODS = 32
#: Upper bound on the history (two floats and a stamp per period).
MAX_HISTORY = 4096
#: own-history length when a brief gives none
DEFAULT_HISTORY = MARGIN_PERIODS


class OwnHistory:
    """The aligned policy's ring of own (x̂, v̂) by stamp: exact values, never interpolated.

    docs/algorithm.md §6: pairing neighbour j's estimate stamped s with one's own estimate
    stamped s makes the consensus terms cancel over the fleet under a fixed delay. A stamp
    no longer held pairs with the current estimate (counted in ``fallbacks``).
    """

    def __init__(self, size: int) -> None:
        self.size = max(1, int(size))
        self._k = [-1] * self.size
        self._x = [0.0] * self.size
        self._v = [0.0] * self.size
        self.fallbacks = 0

    def record(self, k: int, est: Sequence[float]) -> None:
        """The estimate held at the start of step k (k < 0, a warm-up call, is ignored)."""
        if k >= 0:
            i = k % self.size
            self._k[i], self._x[i], self._v[i] = k, float(est[0]), float(est[1])

    def consensus_terms(
        self, neighbours: list[tuple[float, float, float, int]], x_now: float, v_now: float
    ) -> tuple[float, float]:
        """(Σ a_ij (x̂_i[s_j] − x̂_j[s_j]), Σ a_ij (v̂_i[s_j] − v̂_j[s_j])) from the neighbours'
        (a_ij, x̂_j, v̂_j, s_j)."""
        sx = sv = 0.0
        for w, xj, vj, s in neighbours:
            i = s % self.size
            if self._k[i] == s:
                xi, vi = self._x[i], self._v[i]
            else:
                xi, vi = x_now, v_now
                self.fallbacks += 1
            sx += w * (xi - xj)
            sv += w * (vi - vj)
        return sx, sv


@dataclass(slots=True)
class StationaryState:
    """Vehicle i's state: its estimate ê = (x̂, v̂, ẑ), its aligned history and counts."""

    est: Est
    own: OwnHistory | None
    predicted_uses: int = 0


def _share(est: Est, u: float) -> Share:
    return (est[0], est[1], u, *est[2:])


class StationaryLaw:
    """The stationary consensus law (module docstring); leaderless or leader-follower."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        known = {"kernel", "staleness", "aligned_lag", "aligned_history"}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(f"unknown parameters {unknown} (known: {sorted(known)})")
        if "kernel" not in params:
            raise KeyError("kernel")
        self.kernel = VehicleKernel.build(**dict(params["kernel"]))
        self.policy = str(params.get("staleness", "hold"))
        if self.policy not in POLICIES:
            raise ValueError(f"staleness: expected one of {POLICIES}, got {self.policy!r}")
        self.aligned = self.policy == "aligned"
        self.predict_stale = self.policy == "predict"
        lag = int(params.get("aligned_lag", 0))
        #: aligned: the consensus terms use neighbour stamps at most k − lag (0 otherwise)
        self.lag = lag if self.aligned else 0
        self._align_from = lag  # both ends of every edge alike: from step L (§6)
        self._history = int(params.get("aligned_history", 0)) or DEFAULT_HISTORY
        nz = self.kernel.n_obs - 2
        self.shares: tuple[str, ...] = ("x", "v", "u", *(f"z{i + 1}" for i in range(nz)))

    def initial(self, vehicle: Vehicle) -> tuple[Share, StationaryState]:
        """ê_i[0] = the scenario's initial estimate; the share stamped 0 holds u = 0."""
        est = tuple(float(a) for a in vehicle.estimate0)
        if len(est) != self.kernel.n_obs:
            raise ValueError(f"estimate0: expected {self.kernel.n_obs} floats, got {len(est)}")
        own = OwnHistory(self._history) if self.aligned else None
        return _share(est, 0.0), StationaryState(est, own)

    def step(
        self, vehicle: Vehicle, state: StationaryState, inputs: Inputs
    ) -> tuple[float, Share, StationaryState]:
        """u_i[k] and ê_i[k+1] (docs/algorithm.md §3 (4)–(5), §6 steps 2–3)."""
        k, est, kern = inputs.k, state.est, self.kernel
        own = state.own
        if own is not None:
            own.record(k, est)
        nbrs: list[tuple[float, float, float]] = []
        stamped: list[tuple[float, float, float, int]] = []
        pairing = own is not None and k >= self._align_from
        predict_stale = self.predict_stale
        for _j, a, s, age, lagged, lagged_stamp in inputs.heard:  # Heard, unpacked
            if age > 0 and predict_stale:
                state.predicted_uses += 1
                e = kern.predict((s[0], s[1], *s[3:]), s[2], age)
                nbrs.append((a, e[0], e[1]))
            else:
                nbrs.append((a, s[0], s[1]))
            if pairing:
                if lagged is not None:
                    stamped.append((a, lagged[0], lagged[1], lagged_stamp))
                else:
                    stamped.append((a, s[0], s[1], k - age))
        x0 = inputs.reference if inputs.reference is not None else 0.0
        sx, sv, sy = kern.relative_terms(est[0], est[1], nbrs, vehicle.b, x0)
        if own is not None:  # consensus terms only; the innovation keeps sy
            sx, sv = own.consensus_terms(stamped, est[0], est[1])
        u = kern.control(est[1], est[2:], sx, sv)
        eps = sy - inputs.reading if inputs.reading is not None else 0.0
        state.est = kern.observer_step(est, u, eps)
        return u, _share(state.est, u), state

    def coast(
        self, vehicle: Vehicle, state: StationaryState, u: float, k: int = -1
    ) -> tuple[Share, StationaryState]:
        """A skipped period k: the observer carried open loop with the held u (ε = 0)."""
        if state.own is not None:
            state.own.record(k, state.est)
        state.est = self.kernel.observer_step(state.est, u, 0.0)
        return _share(state.est, u), state

    def counters(self, state: StationaryState) -> dict[str, int]:
        """The policies' counts: predicted uses, aligned fallbacks."""
        return {
            "predicted_uses": state.predicted_uses,
            "aligned_fallbacks": state.own.fallbacks if state.own is not None else 0,
        }


class ConventionalLaw(StationaryLaw):
    """The paper's conventional baseline (docs/algorithm.md §5): the same observer structure
    with no damping toward rest and no absolute measurement terms; it drifts."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        if self.kernel.controller != "conventional":
            raise ValueError(
                f"kernel.controller: expected 'conventional', got {self.kernel.controller!r}"
            )


def params_of(
    law: SampledLaw, staleness: str = "hold", aligned_lag: int = 0, aligned_history: int = 0
) -> dict[str, Any]:
    """A built-in law's parameters from the sampled law (its very matrices, as lists)."""
    k = VehicleKernel.of_law(law)
    kernel = {
        "controller": k.controller,
        "g1": k.g1,
        "g2": k.g2,
        "alpha_v": k.alpha_v,
        "k_cx": k.k_cx,
        "k_cv": k.k_cv,
        "K_cd": list(k.K_cd),
        "Phi": [list(r) for r in k.Phi],
        "Gamma_u": list(k.Gamma_u),
        "Gamma_eps": list(k.Gamma_eps),
        "sample_period": k.sample_period,
    }
    out: dict[str, Any] = {"kernel": kernel, "staleness": staleness}
    if staleness == "aligned":
        out["aligned_lag"] = int(aligned_lag)
        out["aligned_history"] = int(aligned_history)
    return out


def vehicles_of(
    topology: Topology, plant: SampledLaw, initial: InitialState, *, leader: bool
) -> list[Vehicle]:
    """Every vehicle's :class:`Vehicle` (1-based ids) from a resolved fleet: its neighbours
    and weights, b_i, the sampling, the output map and its initial estimate."""
    uses_b = plant.design.uses_absolute  # the conventional baseline has no b terms (§5)
    out = []
    for i in range(topology.n):
        nbrs = tuple((j + 1, w) for j, w in sorted(topology.neighbours(i).items()))
        b = float(topology.b[i]) if uses_b else 0.0
        out.append(
            Vehicle(
                id=i + 1,
                neighbours=nbrs,
                b=b,
                sample_period=plant.sample_period,
                g1=plant.design.g1,
                g2=plant.design.g2,
                leader=leader and b > 0,
                nz=plant.design.nz,
                estimate0=tuple(float(a) for a in initial.observer[i]),
            )
        )
    return out
