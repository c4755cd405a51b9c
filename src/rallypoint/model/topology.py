"""Communication graph: Laplacian L, reduced-order Laplacian H = L + B, spectra, checks.

ALGORITHM.md §1. Vehicle ids are 1-based at the edges of the API (configs, messages)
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

FloatArray = NDArray[np.float64]

#: Above this many vehicles spectra come from sparse eigsh (extremes only).
DENSE_LIMIT = 1500


class TopologyError(ValueError):
    """A graph that cannot support the controller (disconnected, H not positive definite)."""


@dataclass(frozen=True)
class Spectra:
    """Eigenvalues of L and H (ALGORITHM.md §1).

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

    def check_absolute(self) -> None:
        """Raise TopologyError unless every component holds a vehicle with b_i = 1 (H ≻ 0)."""
        for comp in self.components():
            if not any(self.b[k] > 0 for k in comp):
                ids = ", ".join(str(k + 1) for k in comp[:10])
                more = "…" if len(comp) > 10 else ""
                raise TopologyError(
                    f"H = L + B is not positive definite: the component {{{ids}{more}}} has no "
                    "vehicle with an absolute measurement (b_i = 1)"
                )

    def spectra(self, *, need_h: bool = True) -> Spectra:
        """λ(L) and μ(H), dense for N ≤ DENSE_LIMIT, sparse extremes otherwise."""
        key = f"spectra-{need_h}"
        cached = self._cache.get(key)
        if isinstance(cached, Spectra):
            return cached
        if self.n <= DENSE_LIMIT:
            lam = np.linalg.eigvalsh(self.laplacian.toarray())
            lam[0] = 0.0 if abs(lam[0]) < 1e-9 * max(1.0, lam[-1]) else lam[0]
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

    Shift-invert about a small negative σ keeps the factorisation non-singular even
    for L, whose null space is the agreement direction.
    """
    largest = float(spla.eigsh(m, k=1, which="LA", return_eigenvectors=False, tol=1e-8)[0])
    sigma = -1e-3 * max(largest, 1.0)
    k = 2 if singular else 1
    vals = np.sort(
        spla.eigsh(m, k=k, sigma=sigma, which="LM", return_eigenvectors=False, tol=1e-10)
    )
    return float(vals[-1]), largest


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
