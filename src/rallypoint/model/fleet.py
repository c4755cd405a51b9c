"""Fleet-wide (vectorised over vehicles) sensor model and relative sums.

These are the matrix forms of :func:`rallypoint.model.sampled.relative_terms` and of the
relative output y_r (docs/algorithm.md §1): the physics process and the reference simulator
use them for all N vehicles at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from rallypoint.model.design import Controller, Gains
from rallypoint.model.topology import Topology

__all__ = ["FleetMatrices"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FleetMatrices:
    """The graph operators the algorithm variant needs (docs/algorithm.md §1, §4, §5).

    ``sense`` maps outputs y to relative outputs: H for leaderless and leader-follower,
    L for the conventional baseline (no absolute measurement). ``consensus`` acts on
    (x̂, v̂) in the controller: L, or H for leader-follower (the b_i leader terms).
    """

    controller: Controller
    g1: float
    g2: float
    b: FloatArray
    sense: sp.csr_matrix
    consensus: sp.csr_matrix

    @staticmethod
    def build(design: Gains, topology: Topology) -> FleetMatrices:
        """Pick L or H per term for this controller."""
        lap, red = topology.laplacian, topology.reduced_laplacian
        ctrl = design.controller
        return FleetMatrices(
            controller=ctrl,
            g1=design.g1,
            g2=design.g2,
            b=topology.b_vec if ctrl is not Controller.CONVENTIONAL else np.zeros(topology.n),
            sense=red if ctrl is not Controller.CONVENTIONAL else lap,
            consensus=red if ctrl is Controller.LEADER_FOLLOWER else lap,
        )

    @property
    def leader_follower(self) -> bool:
        """Whether x_0 enters the sums."""
        return self.controller is Controller.LEADER_FOLLOWER

    def sensor_readings(self, x: FloatArray, v: FloatArray, x0: float = 0.0) -> FloatArray:
        """y_r for every vehicle from the true states (what the physics publishes)."""
        y = self.g1 * x + self.g2 * v
        yr = np.asarray(self.sense @ y, dtype=np.float64)
        if self.leader_follower:
            yr -= self.b * (self.g1 * x0)
        return yr

    def relative_terms(
        self, x_hat: FloatArray, v_hat: FloatArray, x0: float = 0.0
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(sx, sv, ŷ_r) for every vehicle; see :func:`rallypoint.model.sampled.relative_terms`."""
        sx = np.asarray(self.consensus @ x_hat, dtype=np.float64)
        sv = np.asarray(self.consensus @ v_hat, dtype=np.float64)
        y_hat = self.g1 * x_hat + self.g2 * v_hat
        sy = np.asarray(self.sense @ y_hat, dtype=np.float64)
        if self.leader_follower:
            sx -= self.b * x0
            sy -= self.b * (self.g1 * x0)
        return sx, sv, sy
