"""The N−1 check: does the fleet survive the loss of any one vehicle with the gains it has?

docs/algorithm-notes.md, "Losing a vehicle (N−1)". When vehicle j's computer dies its
neighbours drop it: the graph loses vertex j and its edges, B loses b_j. With
L' and B' the Laplacian and absolute set of that reduced graph G − j, and H' = L' + B'
(docs/algorithm.md §1), the remaining fleet is checked in two steps:

1. structure, what ``design`` itself demands of a graph (§3–§5): leaderless, L' connected
   (λ2' > 0) and H' ≻ 0 (its observer runs on H); conventional, L' connected; leader-follower,
   H' ≻ 0 only (every component of G − j keeps a vehicle with b_i = 1, §4);
2. the *existing* K_c, K_o — designed for G, not redesigned — against every mode of the
   reduced graph, continuous (``design.certify_modes``: the 2×2 consensus loop per λ_i' or
   μ_i', the observer A_o + μ_i' K_o C_o per μ_i') and sampled at the scenario's T_s
   (``margins.sampled_stability``). Both are the full design's own mode tests.

Vertex deletion cannot raise the top of a spectrum: L' = L_{−j} − diag(a_·j) ⪯ L_{−j}, the
principal submatrix, so λ_k' ≤ λ_k(L_{−j}) ≤ λ_{k+1}(L) (Cauchy interlacing), and likewise
μ_k' ≤ μ_{k+1}(H). It can lower the bottom below λ2 or μ1. The consensus loop is stable for
every λ' in (0, λN] — continuous and sampled — so only the observer can lose certification
(the argument is in the notes).

For a leaderless fleet the row also gives where the survivors would stop if the loss
happened at t = 0: Lemma 1 (continuous) and its sampled counterpart (§3, §6) for G − j with
the survivors' own initial states and disturbances — exact in the same sense as for G.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.agreement import predicted_agreement, predicted_agreement_sampled
from rallypoint.model.design import STABILITY_EPS, Controller, Design, certify_modes
from rallypoint.model.margins import sampled_stability
from rallypoint.model.reference import InitialState, simulate_sampled
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = [
    "N_MINUS_1_AUTO_LIMIT",
    "VehicleLoss",
    "Verdict",
    "n_minus_1",
    "stop_after_losses",
    "vehicle_loss",
    "without_vehicle",
    "without_vehicles",
]

IntArray = NDArray[np.int64]

#: Above this many vehicles ``design`` computes the N−1 table only on request.
N_MINUS_1_AUTO_LIMIT = 100


class Verdict(StrEnum):
    """One word per lost vehicle."""

    OK = "ok"  # the structure holds and the existing gains certify every mode
    DISCONNECTS = "disconnects"  # G − j fails design's graph check: no gains can help
    UNCERTIFIED = "uncertified"  # the graph is fine, the existing gains are not


@dataclass(frozen=True)
class VehicleLoss:
    """The remaining fleet after vehicle ``vehicle`` (1-based) is lost.

    ``lambda2`` = λ2(L'), ``mu1`` = μ1(H') (None for the conventional baseline, which has no
    H). ``cut_off`` lists the survivors (1-based, original ids) the structure check fails
    for: off the largest component (leaderless, conventional), in a component without
    b_i = 1 (leader-follower; leaderless when H' is singular). The mode-test fields are
    None when the structure fails — no gains stabilise a fleet split apart — and the stop
    points None unless leaderless and certified in that time domain.
    """

    vehicle: int
    connected: bool
    h_positive: bool | None
    lambda2: float
    mu1: float | None
    cut_off: tuple[int, ...]
    controller_max_real: float | None
    observer_max_real: float | None
    controller_radius: float | None
    observer_radius: float | None
    certified_continuous: bool | None
    certified_sampled: bool | None
    stop_continuous: float | None
    stop_sampled: float | None

    @property
    def verdict(self) -> Verdict:
        """``disconnects`` before ``uncertified``: the first is about the graph, not gains."""
        if self.certified_continuous is None:
            return Verdict.DISCONNECTS
        if self.certified_continuous and self.certified_sampled:
            return Verdict.OK
        return Verdict.UNCERTIFIED

    @property
    def refusal(self) -> str | None:
        """Why the survivors cannot go on without this vehicle (None: verdict ``ok``)."""
        if self.verdict is Verdict.OK:
            return None
        if self.verdict is Verdict.DISCONNECTS:
            cut = f" (cuts off {', '.join(map(str, self.cut_off))})" if self.cut_off else ""
            return f"N−1 verdict {self.verdict}: the survivors are split{cut}"
        return f"N−1 verdict {self.verdict}: the gains no longer certify the survivors"


def without_vehicle(topology: Topology, j: int) -> tuple[Topology, IntArray]:
    """G − j (``j`` 0-based) renumbered 0..N−2, and the original 0-based ids it keeps."""
    return without_vehicles(topology, (j,))


def without_vehicles(topology: Topology, gone: Iterable[int]) -> tuple[Topology, IntArray]:
    """G minus the (0-based) ``gone`` vehicles, renumbered, and the original ids it keeps."""
    out = set(gone)
    keep = np.array([k for k in range(topology.n) if k not in out], dtype=np.int64)
    new_id = {int(k): i for i, k in enumerate(keep)}
    edges = tuple(
        (new_id[a], new_id[b], w) for a, b, w in topology.edges if a not in out and b not in out
    )
    b_vec = tuple(topology.b[int(k)] for k in keep)
    return Topology(n=len(keep), edges=edges, b=b_vec), keep


def stop_after_losses(
    law: SampledLaw, topology: Topology, initial: InitialState, losses: Mapping[int, int]
) -> float | None:
    """Where a leaderless fleet stops when it goes on without the vehicles of ``losses``
    (0-based id → the step K from which it is dropped; docs/runtime.md "Vehicle loss").

    The sampled loop is a linear map of the whole state (plants and observers), so the stop
    point is a linear functional of the state at any step: run the reference
    (:func:`~rallypoint.model.reference.simulate_sampled`, with the same losses) to the last
    K, then apply the sampled Lemma 1 (docs/algorithm.md §3, §6) to the survivors' graph
    G − lost from the survivors' state there. Exact in lockstep, where the run equals that
    reference; the designed prediction in realtime. None unless leaderless, and when the
    survivors are split (no common point) or uncertified.
    """
    if law.design.controller is not Controller.LEADERLESS or not losses:
        return None
    last = max(losses.values())
    sim = simulate_sampled(
        law, topology, initial, last * law.sample_period, record_every=max(1, last), losses=losses
    )
    reduced, keep = without_vehicles(topology, losses)
    if len(reduced.components()) != 1:
        return None
    nz = initial.z.shape[1]
    plant, est = sim.final_plant[keep], sim.final_observer[keep]
    state = InitialState(x=plant[:, 0], v=plant[:, 1], z=plant[:, 2 : 2 + nz], observer=est)
    return predicted_agreement_sampled(law, reduced, state)


def _structure(
    ctrl: Controller, reduced: Topology, keep: IntArray
) -> tuple[bool, bool, bool | None, tuple[int, ...]]:
    """(passes, connected, H' ≻ 0 or None, cut-off survivors): design()'s graph checks
    (docs/algorithm.md §1), reported instead of raised."""
    comps = reduced.components()
    connected = len(comps) == 1
    unanchored = [c for c in comps if not any(reduced.b[k] > 0 for k in c)]
    h_pos = None if ctrl is Controller.CONVENTIONAL else not unanchored
    cut: set[int] = set()
    if ctrl is not Controller.LEADER_FOLLOWER and not connected:
        largest = max(comps, key=len)
        cut |= {k for c in comps if c is not largest for k in c}
    if ctrl is not Controller.CONVENTIONAL:
        cut |= {k for c in unanchored for k in c}
    passes = h_pos is not False and (connected or ctrl is Controller.LEADER_FOLLOWER)
    return passes, connected, h_pos, tuple(sorted(int(keep[k]) + 1 for k in cut))


def _initial_without(initial: InitialState, keep: IntArray) -> InitialState:
    return InitialState(
        x=initial.x[keep], v=initial.v[keep], z=initial.z[keep], observer=initial.observer[keep]
    )


def vehicle_loss(
    design: Design,
    topology: Topology,
    law: SampledLaw,
    j: int,
    initial: InitialState | None = None,
) -> VehicleLoss:
    """The N−1 row for losing vehicle ``j`` (0-based) under the existing gains.

    ``law`` fixes T_s for the sampled check and, with ``initial``, the sampled stop point
    (a SampledLaw does not depend on the graph, so the fleet's own law serves G − j).
    """
    if topology.n < 3:
        raise ValueError("the N−1 check needs N >= 3: a lone survivor has no graph")
    ctrl = design.controller
    reduced, keep = without_vehicle(topology, j)
    structure_ok, connected, h_pos, cut = _structure(ctrl, reduced, keep)
    spec = reduced.spectra(need_h=ctrl is not Controller.CONVENTIONAL)
    # The structure check is exact (components); the eigen-solver's ±1e-16 for a singular
    # L' or H' is noise around the zero it implies.
    lam2 = spec.lambda2 if connected else 0.0
    mu1 = None if ctrl is Controller.CONVENTIONAL else (spec.mu1 if h_pos else 0.0)
    if not structure_ok:
        return VehicleLoss(
            j + 1, connected, h_pos, lam2, mu1, cut, None, None, None, None, None, None, None, None
        )
    cert = certify_modes(ctrl, spec, design.alpha_v, design.K_c, design.A_o, design.C_o, design.K_o)
    cont = cert.controller_max_real < STABILITY_EPS and cert.observer_max_real < STABILITY_EPS
    # The same gains with G − j's spectra: exactly what sampled_stability reads of a Design.
    stab = sampled_stability(
        replace(design, spectra=spec, certification=cert), law.sample_period, law
    )
    stop_c = stop_s = None
    if initial is not None and ctrl is Controller.LEADERLESS:
        sub = _initial_without(initial, keep)
        stop_c = predicted_agreement(design, reduced, sub) if cont else None
        stop_s = predicted_agreement_sampled(law, reduced, sub) if stab.stable else None
    return VehicleLoss(
        vehicle=j + 1,
        connected=connected,
        h_positive=h_pos,
        lambda2=lam2,
        mu1=mu1,
        cut_off=cut,
        controller_max_real=cert.controller_max_real,
        observer_max_real=cert.observer_max_real,
        controller_radius=stab.controller_radius,
        observer_radius=stab.observer_radius,
        certified_continuous=cont,
        certified_sampled=stab.stable,
        stop_continuous=stop_c,
        stop_sampled=stop_s,
    )


def n_minus_1(
    design: Design, topology: Topology, law: SampledLaw, initial: InitialState | None = None
) -> list[VehicleLoss]:
    """One :class:`VehicleLoss` per vehicle, in id order (N spectra and mode tests of size
    N − 1: dense O(N³) each below topology.DENSE_LIMIT)."""
    return [vehicle_loss(design, topology, law, j, initial) for j in range(topology.n)]
