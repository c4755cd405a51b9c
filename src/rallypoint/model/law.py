"""The law interface: what a per-vehicle distributed control law is to rallypoint.

A *law* is the part of a vehicle a control engineer writes. Each sample period k it reads
what vehicle i may know (docs/algorithm.md §1, §6) and returns what the vehicle does:

- **inputs** (:class:`Inputs`): the relative output reading ζ_i[k] = Σ_j a_ij (y_i − y_j)
  + b_i (y_i − y_0) with y = g1 x + g2 v (§3 (5); y_0 = g1 x_0 with a leader, 0 without),
  the newest *share* of each neighbour j (stamped at most k, with its age in periods) and,
  for a vehicle with b_i > 0 in a fleet with a leader, the leader's reference x_0[k];
- **state**: whatever the law keeps between steps (an observer estimate, an integrator);
  the runtime never looks inside it;
- **outputs**: the control u_i[k] the physics applies over [kT_s, (k+1)T_s) (zero-order
  hold), the share stamped k + 1 that the neighbours read at step k + 1, and the new state.

A share is a tuple of floats whose names the law declares (:attr:`Law.shares`); it is all a
neighbour ever learns of vehicle i. The paper's stationary law shares its observer estimate
(x̂, v̂, u, ẑ); a PD consensus would share (x̂, v̂) or its own reading.

A law is a class. rallypoint makes one instance per fleet from the scenario's ``[law]``
table (``Law(params)``; a ValueError, TypeError or KeyError there is "a parameter the law
rejects", reported before anything is spawned), then calls, for every vehicle i:

``initial(vehicle) -> (share_0, state_0)``
    the share stamped 0 (published before the first step) and the starting state;
``step(vehicle, state, inputs) -> (u, share, state)``
    step k, once per period, in order k = 0, 1, …, steps − 1.

and optionally

``coast(vehicle, state, u, k) -> (share, state)``
    period k, which the vehicle had to skip (realtime, an overloaded host): the physics
    kept applying ``u``; without it the state and the share stay as they were;
``counters(state) -> Mapping[str, int]``
    the law's own counts, reported in the vehicle's health;
``design(fleet) -> Mapping[str, Any]``
    facts to print in ``rallypoint design`` (gains, certificates), from the fleet;
``predict(fleet) -> float | None``
    where the fleet comes to rest; a law without it gets "no prediction";
``lag: int``
    ask, for every neighbour, also for its share stamped at most k − lag (:attr:`Heard.lagged`).

Everything a law sees is a plain Python float, int or tuple: on a vehicle's hot path numpy's
per-call cost is larger than the arithmetic (docs/runtime.md, "Hot path"). The same calls,
in the same order, are made by the one-process reference (:mod:`rallypoint.model.law_reference`)
and by every vehicle process, so a lockstep run over Zenoh equals the reference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol, runtime_checkable

from rallypoint.model.errors import RallypointError

__all__ = [
    "FleetFacts",
    "Heard",
    "Inputs",
    "Law",
    "LawError",
    "Share",
    "Vehicle",
    "check_step",
    "law_counters",
    "law_lag",
]

Share = tuple[float, ...]
"""What a vehicle publishes for its neighbours each step: floats, named by :attr:`Law.shares`."""


class LawError(ValueError, RallypointError):
    """A law broke its contract at run time (raised, or returned something not finite).

    ``vehicle``, ``law`` and ``step`` say where; the message is one line.
    """

    def __init__(self, vehicle: int, law: str, step: int, what: str) -> None:
        self.vehicle, self.law, self.step, self.what = vehicle, law, step, what
        super().__init__(f"vehicle {vehicle}: law {law} failed at step {step}: {what}")


@dataclass(frozen=True, slots=True)
class Vehicle:
    """What vehicle i knows of itself and of the fleet before the run (its brief).

    ``neighbours`` are (j, a_ij) with 1-based ids; ``b`` is b_i (it measures its absolute
    output); ``leader`` whether it hears the leader's reference each step; ``estimate0`` the
    scenario's initial estimate for it (x̂, v̂, ẑ_1 … ẑ_nz), which a law may use or ignore;
    ``nz`` the disturbance model's order (docs/algorithm.md §2).
    """

    id: int
    neighbours: tuple[tuple[int, float], ...]
    b: float
    sample_period: float
    g1: float
    g2: float
    leader: bool = False
    nz: int = 1
    estimate0: tuple[float, ...] = ()


class Heard(NamedTuple):
    """Neighbour j's newest share at step k: ``share`` stamped ``k − age`` (age ≥ 0).

    With :attr:`Law.lag` = L > 0 and k ≥ L, ``lagged`` is j's share stamped at most k − L
    (its newest if none is held that old) and ``lagged_stamp`` its stamp; otherwise None, −1.
    A neighbour never heard from, or gone from the fleet, is not in :attr:`Inputs.heard`.
    """

    j: int
    a: float
    share: Share
    age: int
    lagged: Share | None = None
    lagged_stamp: int = -1


class Inputs(NamedTuple):
    """Everything vehicle i may use at step k (docs/algorithm.md §6 step 1).

    ``reading`` is ζ_i at the newest sensor stamp ≤ k (``reading_age`` periods old), None
    before the first reading; ``reference`` the leader's x_0 (newest ≤ k), None without a
    leader or before the first one.
    """

    k: int
    reading: float | None
    reading_age: int
    heard: Sequence[Heard]
    reference: float | None


@dataclass(frozen=True)
class FleetFacts:
    """The whole fleet as a scenario gives it, for a law's ``design`` and ``predict``.

    Plain numbers (0-based rows, one per vehicle): ``edges`` (i, j, a_ij) 1-based; ``x``,
    ``v`` the true initial positions and speeds; ``z`` the disturbance exosystems' initial
    states (rows of nz); ``S_d``, ``C_d`` the exosystem (d = C_d z, ż = S_d z,
    docs/algorithm.md §2); ``rally_point`` the leader's final reference (None leaderless).
    """

    n: int
    edges: tuple[tuple[int, int, float], ...]
    absolute: tuple[int, ...]
    g1: float
    g2: float
    sample_period: float
    duration: float
    x: tuple[float, ...]
    v: tuple[float, ...]
    z: tuple[tuple[float, ...], ...]
    S_d: tuple[tuple[float, ...], ...]
    C_d: tuple[float, ...]
    rally_point: float | None = None
    params: Mapping[str, Any] = field(default_factory=dict)


@runtime_checkable
class Law(Protocol):
    """A per-vehicle law (module docstring). ``shares`` names the floats of a share."""

    shares: tuple[str, ...]

    def initial(self, vehicle: Vehicle) -> tuple[Share, Any]:
        """The share stamped 0 and the starting state."""
        ...

    def step(self, vehicle: Vehicle, state: Any, inputs: Inputs) -> tuple[float, Share, Any]:
        """Step k: (u[k], the share stamped k + 1, the new state)."""
        ...


def law_lag(law: object) -> int:
    """A law's :attr:`lag` (0 when it does not ask for lagged shares)."""
    lag = getattr(law, "lag", 0)
    return int(lag) if isinstance(lag, int) and lag > 0 else 0


def law_counters(law: object, state: Any) -> Mapping[str, int]:
    """A law's own counters for the vehicle's health ({} without ``counters``)."""
    hook = getattr(law, "counters", None)
    if hook is None:
        return {}
    out = hook(state)
    return {str(k): int(v) for k, v in dict(out).items()}


def check_step(u: object, share: object, width: int) -> str | None:
    """Why a step's (u, share) breaks the contract, or None when it keeps it: u a finite
    float, the share ``width`` finite floats."""
    if not isinstance(u, float | int) or isinstance(u, bool) or not math.isfinite(u):
        return f"returned u = {u!r}, expected a finite float"
    if not isinstance(share, tuple) or len(share) != width:
        got = len(share) if isinstance(share, tuple) else type(share).__name__
        return f"returned a share of {got}, expected a tuple of {width} floats"
    for x in share:
        if not isinstance(x, float | int) or not math.isfinite(x):
            return f"returned a share holding {x!r}, expected finite floats"
    return None
