"""The docs/algorithm.md §7 worked example, built directly on the model (shared by tests)."""

from __future__ import annotations

import numpy as np

from rallypoint.model.design import Design, design
from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.reference import InitialState
from rallypoint.model.topology import Topology

EDGES = [(1, 2), (1, 3), (2, 4), (3, 4), (4, 5)]
X0 = np.array([-10.0, 15.0, 10.0, -30.0, 20.0])
V0 = np.array([20.0, -15.0, 15.0, 20.0, -30.0])
D_CONST = np.array([2.0, 5.0, 3.0, 9.0, 4.0])
SIN_AMPS = np.array([7.0, 5.5, 6.0, 2.0, 4.0])


def topology() -> Topology:
    """N = 5, b = (1, 1, 0, 0, 0)."""
    return Topology.from_edges(5, EDGES, [1, 2])


def leaderless() -> tuple[Topology, Design, InitialState]:
    """Constant disturbances, observers at rest."""
    topo = topology()
    des = design(topo, DisturbanceShape.constant())
    ini = InitialState(X0, V0, D_CONST.reshape(5, 1), np.zeros((5, 3)))
    return topo, des, ini


def leader_follower() -> tuple[Topology, Design, InitialState]:
    """Sinusoidal disturbances ω = 0.5 with the paper's §5.1 amplitudes."""
    topo = topology()
    des = design(topo, DisturbanceShape.sinusoid(0.5), controller="leader_follower")
    z = np.column_stack([np.zeros(5), SIN_AMPS])
    ini = InitialState(X0, V0, z, np.zeros((5, 4)))
    return topo, des, ini
