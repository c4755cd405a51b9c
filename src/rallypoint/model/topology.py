"""Communication graph: Laplacian L, reduced-order Laplacian H = L + B, spectra, checks.

docs/algorithm.md §1. Vehicle ids are 1-based at the edges of the API (configs, messages)
and 0-based inside the matrices.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from rallypoint.model.errors import RallypointError

__all__ = [
    "DENSE_LIMIT",
    "Spectra",
    "Topology",
    "TopologyError",
    "complete_edges",
    "grid_edges",
    "path_edges",
    "random_geometric_edges",
    "ring_edges",
    "star_edges",
]

FloatArray = NDArray[np.float64]

#: Above this many vehicles spectra come from sparse eigsh (extremes only).
DENSE_LIMIT = 1500


class TopologyError(ValueError, RallypointError):
    """A graph that cannot support the controller (disconnected, H not positive definite)."""


@dataclass(frozen=True)
class Spectra:
    """Eigenvalues of L and H (docs/algorithm.md §1).

    ``lam`` and ``mu`` hold the full ascending spectra when they were computed densely,
    or only the extremes ``(λ1, λ2, λN)`` / ``(μ1, μN)`` for large sparse graphs.
    """

    lam: FloatArray
    mu: FloatArray
    lambda2: float
    lambdaN: float
    mu1: float
    muN: float
    full: bool


@dataclass(frozen=True)
class Topology:
    """An undirected weighted graph of N vehicles plus the absolute-measurement set b.

    ``edges`` are 0-based ``(i, j, w)`` with i != j, w > 0; ``b`` is a 0/1 vector of length N.
    """

    n: int
    edges: tuple[tuple[int, int, float], ...]
    b: tuple[float, ...]
    _cache: dict[str, object] = field(default_factory=dict, compare=False, repr=False)

    @staticmethod
    def from_edges(
        n: int,
        edges: Iterable[Sequence[float]],
        absolute: Iterable[int] = (),
        *,
        one_based: bool = True,
    ) -> Topology:
        """Build from ``(i, j)`` or ``(i, j, w)`` tuples and the ids with b_i = 1."""
        off = 1 if one_based else 0
        out: list[tuple[int, int, float]] = []
        for e in edges:
            i, j = int(e[0]) - off, int(e[1]) - off
            w = float(e[2]) if len(e) > 2 else 1.0
            if not (0 <= i < n and 0 <= j < n) or i == j or not w > 0:
                raise TopologyError(f"edge {tuple(e)}: expected two distinct ids in range, w > 0")
            out.append((i, j, w))
        b = [0.0] * n
        for a in absolute:
            k = int(a) - off
            if not 0 <= k < n:
                raise TopologyError(f"absolute id {a}: expected an id in range")
            b[k] = 1.0
        return Topology(n=n, edges=tuple(out), b=tuple(b))

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """Symmetric sparse adjacency A = [a_ij]."""
        if not self.edges:
            return sp.csr_matrix((self.n, self.n))
        i, j, w = (np.array(c) for c in zip(*self.edges, strict=True))
        a = sp.coo_matrix((w, (i, j)), shape=(self.n, self.n))
        return sp.csr_matrix(a + a.T)

    @cached_property
    def laplacian(self) -> sp.csr_matrix:
        """L = diag(A·1) − A (sparse)."""
        a = self.adjacency
        deg = np.asarray(a.sum(axis=1)).ravel()
        return sp.csr_matrix(sp.diags(deg) - a)

    @cached_property
    def b_vec(self) -> FloatArray:
        """The absolute-measurement indicator b as a float vector."""
        return np.asarray(self.b, dtype=np.float64)

    @cached_property
    def reduced_laplacian(self) -> sp.csr_matrix:
        """H = L + diag(b) (sparse)."""
        return sp.csr_matrix(self.laplacian + sp.diags(self.b_vec))

    def without_edges_of(self, gone: Iterable[int]) -> Topology:
        """The same N vehicles with every edge of the (0-based) ``gone`` ones removed: what
        the survivors sense and sum once those are lost (docs/runtime.md "Vehicle loss").
        The survivors' rows of L and H are then those of G − gone; a lost vehicle keeps only
        its own b entry, which no survivor reads."""
        out = set(gone)
        if not out:
            return self
        kept = tuple(e for e in self.edges if e[0] not in out and e[1] not in out)
        return Topology(n=self.n, edges=kept, b=self.b)

    def neighbours(self, i: int) -> dict[int, float]:
        """0-based neighbour ids of vehicle i (0-based) with their weights a_ij."""
        row = self.adjacency.getrow(i)
        return {int(j): float(w) for j, w in zip(row.indices, row.data, strict=True)}

    def components(self) -> list[list[int]]:
        """Connected components as lists of 0-based ids."""
        ncomp, labels = csgraph.connected_components(self.adjacency, directed=False)
        return [list(np.flatnonzero(labels == c)) for c in range(ncomp)]

    def check_connected(self) -> None:
        """Raise TopologyError unless the graph is connected (λ2 > 0)."""
        comps = self.components()
        if len(comps) > 1:
            small = min(comps, key=len)
            ids = ", ".join(str(k + 1) for k in small[:10])
            raise TopologyError(
                f"graph is not connected: {len(comps)} components; e.g. vehicles {{{ids}}} "
                "are cut off from the rest"
            )

    def check_absolute(self, what: str = "vehicle with an absolute measurement (b_i = 1)") -> None:
        """Raise TopologyError unless every component holds a vehicle with b_i = 1 (H ≻ 0).

        ``what`` names such a vehicle in the message (leader-follower: one that hears the
        leader).
        """
        for comp in self.components():
            if not any(self.b[k] > 0 for k in comp):
                ids = ", ".join(str(k + 1) for k in comp[:10])
                more = "…" if len(comp) > 10 else ""
                raise TopologyError(
                    f"H = L + B is not positive definite: the component {{{ids}{more}}} has no "
                    f"{what}"
                )

    def spectra(self, *, need_h: bool = True) -> Spectra:
        """λ(L) and μ(H), dense for N ≤ DENSE_LIMIT, sparse extremes otherwise."""
        key = f"spectra-{need_h}"
        cached = self._cache.get(key)
        if isinstance(cached, Spectra):
            return cached
        if self.n <= DENSE_LIMIT:
            lam = np.linalg.eigvalsh(self.laplacian.toarray())
            # L's zero eigenvalues (one per component: a leader-follower graph may have
            # several) come out as ±1e-16 noise; report them as the zeros they are.
            lam[np.abs(lam) < 1e-9 * max(1.0, lam[-1])] = 0.0
            mu = np.linalg.eigvalsh(self.reduced_laplacian.toarray()) if need_h else lam
            out = Spectra(lam, mu, float(lam[1]), float(lam[-1]), float(mu[0]), float(mu[-1]), True)
        else:
            l2, ln = _sparse_extremes(self.laplacian, singular=True)
            m1, mn = _sparse_extremes(self.reduced_laplacian) if need_h else (l2, ln)
            out = Spectra(np.array([0.0, l2, ln]), np.array([m1, mn]), l2, ln, m1, mn, False)
        self._cache[key] = out
        return out


def _sparse_extremes(m: sp.csr_matrix, *, singular: bool = False) -> tuple[float, float]:
    """(smallest positive, largest) eigenvalue of a sparse symmetric PSD matrix.

    Both ends come from plain Lanczos runs (three vectors of memory, no restarts: ARPACK's
    re-orthogonalisation against 20 basis vectors costs more than the matrix–vector
    products at N ~ 1e5), each stopped by a bound on its eigenvalue error, about 1e-10
    relative at the small end (it fixes the gains) and 1e-9 at the large end.

    Small end: Lanczos on the inverse, so the wanted eigenvalue is the well-separated
    largest one. (Shift-invert about a σ < 0 would bury λ2 ≈ 1e-9 of a long ring under
    |σ| and resolve it to a few digits.) For L the inverse acts on 1⊥ (L's known null
    space) through one factorisation of L with a vertex grounded; for H,
    which is positive definite, through a factorisation of H itself. ``0.0`` when the
    matrix is more singular than that (a disconnected graph; H with a component lacking
    b_i = 1), as the dense path reports.

    Large end: Lanczos on m first, which converges quickly when the top of the spectrum is
    separated (localised modes, irregular degrees). When the Ritz value instead creeps up
    to the Gershgorin bound G ≥ λ_max (a band edge: rings, grids), shift-invert just
    above G spreads out the edge, and the error bound of the transformed problem is
    (σ − λ) times that of the inverse, so a loose residual gives a tight eigenvalue.
    """
    import math
    from collections.abc import Callable
    from typing import Any

    import scipy.linalg as sla

    n = m.shape[0]
    start = np.random.default_rng(0).standard_normal(n)  # fixed: repeatable spectra

    def lanczos_top(
        apply: Callable[[FloatArray], FloatArray],
        v0: FloatArray,
        done: Callable[[float, float], bool],
        max_steps: int,
        give_up: Callable[[int, float], bool] = lambda j, theta: False,
    ) -> tuple[float, bool]:
        # Without re-orthogonalisation the Krylov basis loses orthogonality only once the
        # top Ritz value has converged; it then spawns copies of it, never a larger value.
        alphas: list[float] = []
        betas: list[float] = []

        # einsum, not BLAS: OpenBLAS threads dot products this long, and on a busy machine
        # each one can then wait a scheduler tick for its second thread.
        def dot(a: FloatArray, b: FloatArray) -> float:
            return float(np.einsum("i,i->", a, b))

        v_prev, v = np.zeros(n), v0 / math.sqrt(dot(v0, v0))
        beta, theta, scale = 0.0, -math.inf, 0.0
        for j in range(1, min(max_steps, n) + 1):
            w = apply(v)
            if beta:
                w -= beta * v_prev
            alpha = dot(v, w)
            w -= alpha * v
            scale = max(scale, abs(alpha) + beta)
            beta = math.sqrt(dot(w, w))
            alphas.append(alpha)
            betas.append(beta)
            # β ≈ 0: the Krylov space is invariant and its Ritz values are exact.
            exhausted = beta <= 1e-13 * scale
            # Every step early on (shift-invert steps cost a solve each), then sparser.
            if exhausted or j <= 10 or j % (j // 10) == 0:
                vals, vecs = sla.eigh_tridiagonal(
                    np.array(alphas), np.array(betas[:-1]), select="i", select_range=(j - 1, j - 1)
                )
                theta = float(vals[0])
                # |β_j y_j| is the residual of the Ritz pair: an eigenvalue lies that close.
                if exhausted or done(theta, beta * abs(float(vecs[-1, 0]))):
                    return theta, True
                if give_up(j, theta):
                    break
            v_prev, v = v, w / beta
        return theta, False

    def factor(a: sp.spmatrix) -> Any:
        # Every matrix factorised here is symmetric positive definite: no pivoting needed,
        # and a symmetric ordering gives about half the fill of the default COLAMD.
        return spla.splu(
            sp.csc_matrix(a),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    bound = float(abs(m).sum(axis=1).max())
    top_tol = 1e-9
    theta, converged = lanczos_top(
        lambda x: np.asarray(m @ x),
        start,
        lambda t, r: r <= top_tol * abs(t),
        3000,
        lambda j, t: j >= 50 and bound - t <= 1e-2 * bound,
    )
    if converged or bound - theta <= top_tol * bound:
        largest = theta
    else:
        # σ a little above G keeps σI − m positive definite even when λ_max = G (an even
        # ring); the Ritz value ν of (σI − m)⁻¹ gives λ = σ − 1/ν with error ≈ r/ν².
        sigma = bound * (1.0 + 1e-7)
        shifted = factor(sigma * sp.identity(n, format="csc") - m)
        nu, _ = lanczos_top(
            shifted.solve, start, lambda t, r: r <= top_tol * t * t * (sigma - 1.0 / t), 1000
        )
        largest = max(theta, sigma - 1.0 / nu)

    small_tol = 1e-10
    if singular:
        if csgraph.connected_components(m, directed=False)[0] > 1:
            return 0.0, largest
        grounded = factor(m[1:, 1:])

        def pseudo_inverse(b: FloatArray) -> FloatArray:
            # L⁺b: solve with vertex 0 grounded, then move the answer back onto 1⊥.
            x = np.zeros(n)
            x[1:] = grounded.solve(b[1:] - b.mean())
            return np.asarray(x - x.mean())

        nu, _ = lanczos_top(
            pseudo_inverse, start - start.mean(), lambda t, r: r <= small_tol * t, 1000
        )
    else:
        try:
            lu = factor(m)
        except RuntimeError:  # exactly singular
            return 0.0, largest
        nu, _ = lanczos_top(lu.solve, start, lambda t, r: r <= small_tol * t, 1000)
    return 1.0 / nu, largest


# --- generators (0-based edge lists) -------------------------------------------------


def path_edges(n: int) -> list[tuple[int, int]]:
    """1–2–…–n."""
    return [(i, i + 1) for i in range(n - 1)]


def ring_edges(n: int) -> list[tuple[int, int]]:
    """A cycle of n vehicles (n ≥ 3)."""
    return [*path_edges(n), (n - 1, 0)] if n >= 3 else path_edges(n)


def star_edges(n: int) -> list[tuple[int, int]]:
    """Vehicle 1 at the hub."""
    return [(0, i) for i in range(1, n)]


def complete_edges(n: int) -> list[tuple[int, int]]:
    """Every pair."""
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def grid_edges(rows: int, cols: int) -> list[tuple[int, int]]:
    """4-neighbour grid, row-major ids."""
    out = []
    for r in range(rows):
        for c in range(cols):
            k = r * cols + c
            if c + 1 < cols:
                out.append((k, k + 1))
            if r + 1 < rows:
                out.append((k, k + cols))
    return out


def random_geometric_edges(n: int, radius: float, seed: int) -> list[tuple[int, int]]:
    """Nodes uniform in the unit square (``default_rng(seed)``), linked within ``radius``.

    A k-d tree keeps this O(n log n); the graph may come out disconnected, which the
    design reports.
    """
    from scipy.spatial import cKDTree

    points = np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, 2))
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return [(int(i), int(j)) for i, j in pairs]
