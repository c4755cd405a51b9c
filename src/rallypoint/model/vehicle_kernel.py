"""The per-vehicle kernel in plain floats: one vehicle's law without numpy.

A vehicle's observer and control law are a handful of multiply-adds on at most 2 + nz
numbers, and numpy's per-call overhead on 2×2…5×5 arrays is larger than that arithmetic
(and importing numpy costs a vehicle process ~15 MB). :class:`VehicleKernel` holds the
*same* sampled matrices as :class:`rallypoint.model.sampled.SampledLaw` — Φ, Γ_u, Γ_ε and
the sampled K_cd, built by :meth:`SampledLaw.build` from the one design and copied here as
nested tuples (:meth:`VehicleKernel.of_law`, or from a brief's lists with
:meth:`VehicleKernel.build`) — and does the same operations in the same order on tuples of
floats. The vectorised fleet kernel (``SampledLaw`` on (N, 2+nz) arrays with
:class:`rallypoint.model.fleet.FleetMatrices`) that the reference simulator runs and this
kernel are therefore one law; tests/test_vehicle_kernel.py checks they agree to 1e-12 on
random gains, states and inputs, and the lockstep fleet equals the reference to 1e-9.

This module imports nothing beyond the standard library: a vehicle process loads it, never
numpy or scipy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:  # the numpy side, for building a kernel from a law in tests and tools
    from rallypoint.model.sampled import SampledLaw

__all__ = ["CONTROLLERS", "Est", "VehicleKernel", "relative_sums"]

#: the controller names (the values of :class:`rallypoint.model.design.Controller`)
CONTROLLERS = ("leaderless", "leader_follower", "conventional")

Est = tuple[float, ...]
"""An observer state (x̂, v̂, ẑ_1 … ẑ_nz) as a tuple of floats."""

Row = tuple[float, ...]


def relative_sums(
    controller: str,
    g1: float,
    g2: float,
    x_hat: float,
    v_hat: float,
    neighbours: Sequence[tuple[float, float, float]],
    b: float,
    x0: float = 0.0,
) -> tuple[float, float, float]:
    """One vehicle's relative sums from its neighbours' (a_ij, x̂_j, v̂_j).

    Returns ``(sx, sv, ŷ_r)`` with sx = Σa(x̂_i − x̂_j) [+ b(x̂_i − x_0)], sv = Σa(v̂_i − v̂_j)
    [+ b v̂_i] (leader terms for leader-follower only, docs/algorithm.md §4) and
    ŷ_r = Σa(ŷ_i − ŷ_j) + b(ŷ_i − y_0) (§3 (5); y_0 = g1 x_0 for leader-follower, 0 for
    leaderless; b = 0 for the conventional baseline, §5). A neighbour absent from
    ``neighbours`` (never heard from, or dropped from the fleet) contributes nothing. This
    is the one scalar implementation: :func:`rallypoint.model.sampled.relative_terms` calls it.
    """
    y_hat = g1 * x_hat + g2 * v_hat
    sx = sv = sy = 0.0
    for w, xj, vj in neighbours:
        sx += w * (x_hat - xj)
        sv += w * (v_hat - vj)
        sy += w * (y_hat - (g1 * xj + g2 * vj))
    if controller == "leader_follower":
        sx += b * (x_hat - x0)
        sv += b * v_hat
        sy += b * (y_hat - g1 * x0)
    elif controller == "leaderless":
        sy += b * y_hat
    return sx, sv, sy


def _unrolled(k: VehicleKernel) -> tuple[Callable[..., Est], Callable[..., float]]:
    """The observer step and the control written out term by term for k's numbers.

    The per-vehicle step is a few multiply-adds, and Python's loops over zip cost more than
    them (9 µs of a 16 µs step at n = 3, measured). Unrolled, with the numbers as default
    arguments (fast locals), the same operations run in the same order — each row's sum
    left to right from its first product, then + Γ_u u + Γ_ε ε; ẑ's products summed from
    the first — so the results are bit for bit the looped ones (tests/test_vehicle_kernel.py).
    """
    n, nz = len(k.Phi), len(k.K_cd)
    consts: dict[str, float] = {}

    def c(name: str, value: float) -> str:
        consts[name] = value
        return name

    e = ", ".join(f"e{j}" for j in range(n))
    rows = []
    for i, (row, gu, ge) in enumerate(zip(k.Phi, k.Gamma_u, k.Gamma_eps, strict=True)):
        terms = " + ".join(f"{c(f'P{i}_{j}', p)} * e{j}" for j, p in enumerate(row))
        rows.append(f"{terms} + {c(f'G{i}', gu)} * u + {c(f'H{i}', ge)} * eps")
    dz = " + ".join(f"z{j} * {c(f'K{j}', kz)}" for j, kz in enumerate(k.K_cd)) or "0.0"
    zs = "".join(f"z{j}, " for j in range(nz))
    src = (
        f"def observer_step(est, u, eps, {', '.join(f'{a}={a}' for a in consts)}):\n"
        f"    {e}, = est\n"
        f"    return ({', '.join(rows)},)\n"
        "def control(v_hat, z_hat, sx, sv, A=A, X=X, V=V, "
        f"{', '.join(f'{a}={a}' for a in consts if a.startswith('K'))}):\n"
        + (f"    {zs}= z_hat\n" if nz else "")
        + f"    dz = {dz}\n"
        "    return -A * v_hat + X * sx + V * sv + dz\n"
    )
    scope: dict[str, Any] = {**consts, "A": k.alpha_v, "X": k.k_cx, "V": k.k_cv}
    # The text holds names only; every number is bound as a value (a default), never parsed.
    exec(compile(src, f"<VehicleKernel n={n}>", "exec"), scope)
    return scope["observer_step"], scope["control"]


def _row(values: Sequence[float], n: int, what: str) -> Row:
    out = tuple(float(x) for x in values)
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise ValueError(f"{what}: expected {n} finite floats, got {len(out)}")
    return out


@dataclass(frozen=True)
class VehicleKernel:
    """Vehicle i's sampled controller and observer (docs/algorithm.md §3 (4)–(5), §4, §6).

    ``Phi`` = e^{A_o T_s} (rows), ``Gamma_u`` = ∫e^{A_o s}ds·B_u, ``Gamma_eps`` =
    ∫e^{A_o s}ds·K_o, ``K_cd`` the sampled disturbance cancellation (§6 step 3); all exactly
    :class:`~rallypoint.model.sampled.SampledLaw`'s numbers.
    """

    controller: str
    g1: float
    g2: float
    alpha_v: float
    k_cx: float
    k_cv: float
    K_cd: Row
    Phi: tuple[Row, ...]
    Gamma_u: Row
    Gamma_eps: Row
    sample_period: float

    _fast: ClassVar[tuple[Callable[..., Est], Callable[..., float]]]  # per instance, below

    def __post_init__(self) -> None:
        # The observer step and the control unrolled for these numbers (_unrolled): an
        # attribute, not a field, so the kernel's fields stay its numbers (asdict, ==).
        object.__setattr__(self, "_fast", _unrolled(self))

    @staticmethod
    def build(
        *,
        controller: str,
        g1: float,
        g2: float,
        alpha_v: float,
        k_cx: float,
        k_cv: float,
        K_cd: Sequence[float],
        Phi: Sequence[Sequence[float]],
        Gamma_u: Sequence[float],
        Gamma_eps: Sequence[float],
        sample_period: float,
    ) -> VehicleKernel:
        """A kernel from plain numbers (a brief's lists); ValueError if they do not fit."""
        if controller not in CONTROLLERS:
            raise ValueError(f"controller: expected one of {CONTROLLERS}, got {controller!r}")
        n = len(Phi)
        if n < 2:
            raise ValueError(f"Phi: expected at least 2 rows, got {n}")
        scalars = (g1, g2, alpha_v, k_cx, k_cv, sample_period)
        if not all(math.isfinite(float(x)) for x in scalars) or not sample_period > 0:
            raise ValueError("gains and sample_period must be finite (sample_period > 0)")
        return VehicleKernel(
            controller=controller,
            g1=float(g1),
            g2=float(g2),
            alpha_v=float(alpha_v),
            k_cx=float(k_cx),
            k_cv=float(k_cv),
            K_cd=_row(K_cd, n - 2, "K_cd"),
            Phi=tuple(_row(r, n, f"Phi[{i}]") for i, r in enumerate(Phi)),
            Gamma_u=_row(Gamma_u, n, "Gamma_u"),
            Gamma_eps=_row(Gamma_eps, n, "Gamma_eps"),
            sample_period=float(sample_period),
        )

    @staticmethod
    def of_law(law: SampledLaw) -> VehicleKernel:
        """The kernel of a sampled law: its very matrices, as tuples of floats."""
        d = law.design
        return VehicleKernel.build(
            controller=d.controller.value,
            g1=d.g1,
            g2=d.g2,
            alpha_v=d.alpha_v,
            k_cx=d.k_cx,
            k_cv=d.k_cv,
            K_cd=law.K_cd.tolist(),
            Phi=law.Phi.tolist(),
            Gamma_u=law.Gamma_u.tolist(),
            Gamma_eps=law.Gamma_eps.tolist(),
            sample_period=law.sample_period,
        )

    @property
    def n_obs(self) -> int:
        """Observer state size (x̂, v̂, ẑ)."""
        return len(self.Phi)

    @property
    def leader_follower(self) -> bool:
        """Whether x_0 (the leader's reference) enters the sums (docs/algorithm.md §4)."""
        return self.controller == "leader_follower"

    def relative_terms(
        self,
        x_hat: float,
        v_hat: float,
        neighbours: Sequence[tuple[float, float, float]],
        b: float,
        x0: float = 0.0,
    ) -> tuple[float, float, float]:
        """(sx, sv, ŷ_r) from the neighbours' (a_ij, x̂_j, v̂_j); see :func:`relative_sums`."""
        return relative_sums(self.controller, self.g1, self.g2, x_hat, v_hat, neighbours, b, x0)

    def control(self, v_hat: float, z_hat: Sequence[float], sx: float, sv: float) -> float:
        """u = −α_v v̂ + k_cx·sx + k_cv·sv + K_cd ẑ (docs/algorithm.md §3 (4), §4, §6 step 2)."""
        return self._fast[1](v_hat, z_hat, sx, sv)

    def observer_step(self, est: Sequence[float], u: float, eps: float) -> Est:
        """ê[k+1] = Φ ê[k] + Γ_u u[k] + Γ_ε ε[k] (docs/algorithm.md §6 step 3)."""
        return self._fast[0](est, u, eps)

    def predict(self, est: Sequence[float], u: float, steps: int) -> Est:
        """The "predict" staleness policy (docs/algorithm.md §6): a neighbour's estimate
        stamped ``steps`` periods ago carried forward through the vehicle model with its
        last published control held and its innovation unknown (taken as zero):
        ê ← Φ ê + Γ_u u, ``steps`` times."""
        e: Sequence[float] = est
        for _ in range(steps):
            e = self.observer_step(e, u, 0.0)
        return tuple(e)
