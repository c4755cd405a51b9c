"""Seeded random connected fleets for property tests (a random tree plus extra edges)."""

from __future__ import annotations

import numpy as np

from rallypoint.model.disturbance import DisturbanceShape
from rallypoint.model.reference import InitialState
from rallypoint.model.topology import Topology

PRESETS = {
    "constant": DisturbanceShape.constant,
    "ramp": DisturbanceShape.ramp,
    "sinusoid": lambda: DisturbanceShape.sinusoid(0.4),
    "constant_sinusoid": lambda: DisturbanceShape.constant_sinusoid(0.4),
}


def random_topology(n: int, seed: int, extra: float = 0.5, absolute_frac: float = 0.3) -> Topology:
    """Connected by construction: vehicle k > 0 links to a random earlier one."""
    rng = np.random.default_rng(seed)
    edges = {(int(rng.integers(0, k)), k) for k in range(1, n)}
    for _ in range(int(extra * n)):
        i, j = sorted(int(a) for a in rng.choice(n, size=2, replace=False))
        edges.add((i, j))
    n_abs = max(1, round(absolute_frac * n))
    absolute = rng.choice(n, size=n_abs, replace=False)
    return Topology.from_edges(n, sorted(edges), [int(a) for a in absolute], one_based=False)


def random_initial(n: int, shape: DisturbanceShape, seed: int) -> InitialState:
    """Positions ±20, speeds ±5, disturbance states ±3 (ramp rates ±0.1), observers at rest."""
    rng = np.random.default_rng(seed + 1000)
    z = rng.uniform(-3.0, 3.0, size=(n, shape.nz))
    if shape.name == "ramp":
        z[:, 1] *= 0.03
    return InitialState(
        x=rng.uniform(-20, 20, n),
        v=rng.uniform(-5, 5, n),
        z=z,
        observer=np.zeros((n, 2 + shape.nz)),
    )
