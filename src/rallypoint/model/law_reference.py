"""The one-process reference for any per-vehicle law (docs/algorithm.md §6).

:func:`simulate_law` runs a :class:`~rallypoint.model.law.Law` for every vehicle of a fleet
in one process, doing exactly what a lockstep fleet without impairment does over Zenoh:

- the physics' arithmetic, unchanged: each step the relative outputs y_r[k] come from
  :meth:`FleetMatrices.sensor_readings` on the true (N, 2 + nz) plant, and the plant advances
  by :meth:`SampledLaw.plant_step` with the (N,) float64 vector of controls held over the
  period (docs/algorithm.md §6, "The physics integrates the plant exactly");
- the vehicles' calls, in the runtime's order: ``law.initial`` once (the share stamped 0),
  then ``law.step`` for k = 0 … steps − 1 with a fresh reading (age 0), every neighbour's share
  stamped k (age 0; §6 "at step k, use the neighbour estimates stamped k") and, with a leader,
  the reference x_0[k]. Every vehicle's step k reads shares computed at step k − 1, so all of
  step k is computed before the shares stamped k + 1 replace them.

This is the law-generic counterpart of :func:`rallypoint.model.reference.simulate_sampled`
(the vectorised paper law); both return a :class:`~rallypoint.model.reference.SimResult`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from rallypoint.model.fleet import FleetMatrices
from rallypoint.model.law import Heard, Inputs, Law, LawError, Share, Vehicle, check_step, law_lag
from rallypoint.model.profile import RallyProfile
from rallypoint.model.reference import FloatArray, InitialState, SimResult
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology
from rallypoint.model.trajectory import Trajectory

__all__ = ["simulate_law"]


def _one_line(exc: BaseException) -> str:
    """``Type: message`` on one line (a law's exception may span several)."""
    text = f"{type(exc).__name__}: {exc}"
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def _checked_share(share: object, width: int) -> Share | str:
    """The share as floats, or why it breaks the contract."""
    why = check_step(0.0, share, width)
    if why is not None:
        return why
    assert isinstance(share, tuple)
    return tuple(float(s) for s in share)


def _check_vehicles(vehicles: Sequence[Vehicle], n: int) -> None:
    if len(vehicles) != n:
        raise ValueError(
            f"vehicles: expected {n} (one per vehicle of the topology), got {len(vehicles)}"
        )
    for i, veh in enumerate(vehicles):
        if veh.id != i + 1:
            raise ValueError(f"vehicles[{i}].id: expected {i + 1}, got {veh.id}")
        for j, _a in veh.neighbours:
            if not 1 <= j <= n or j == veh.id:
                raise ValueError(f"vehicle {veh.id}: neighbour {j} is not another vehicle 1..{n}")


def _columns(names: tuple[str, ...], nz: int) -> tuple[int | None, int | None, list[int] | None]:
    """Where a share holds x̂, v̂ and ẑ_1 … ẑ_nz (None where it does not)."""
    where = {name: c for c, name in enumerate(names)}
    zs = [where.get(f"z{m + 1}") for m in range(nz)]
    z_cols = [c for c in zs if c is not None]
    return where.get("x"), where.get("v"), z_cols if len(z_cols) == nz else None


def simulate_law(
    law: Law,
    vehicles: Sequence[Vehicle],
    plant: SampledLaw,
    topology: Topology,
    initial: InitialState,
    duration: float,
    *,
    profile: RallyProfile | None = None,
    record_every: int = 1,
) -> SimResult:
    """Run ``law`` on every vehicle for ``round(duration / T_s)`` steps (docs/algorithm.md §6).

    ``vehicles[i]`` is vehicle i + 1's brief (its neighbours in the order it hears them);
    ``plant`` the plant model (its T_s, ``plant_step`` and the design the sensor is built
    from); ``initial.plant`` the true (x, v, z) (``initial.observer`` is the law's business,
    through :attr:`Vehicle.estimate0`). With ``law.lag`` = L > 0, from step L on each
    :class:`Heard` also carries the neighbour's share stamped k − L.

    Samples k = 0, m, 2m, … (m = ``record_every``) and k = steps are recorded, as
    :func:`~rallypoint.model.reference.simulate_sampled` does: x, v and d = C_d z true;
    x̂, v̂ the entries named ``x``, ``v`` of each vehicle's share stamped k (NaN if the law
    shares none), d̂ = C_d ẑ from entries ``z1`` … ``z<nz>`` (else NaN); u the control
    of step k, at k = steps the last one applied (the physics holds it). ``final_observer``
    is the (N, len(law.shares)) array of the shares stamped ``steps``.

    A law that raises, or returns a u or share that is not finite floats of the declared
    width (:func:`~rallypoint.model.law.check_step`), stops the run with a
    :class:`~rallypoint.model.law.LawError` naming the vehicle, the law and the step.
    """
    if record_every < 1:
        raise ValueError(f"record_every: expected an int >= 1, got {record_every}")
    n = topology.n
    _check_vehicles(vehicles, n)
    name, width = type(law).__name__, len(law.shares)
    ts = plant.sample_period
    steps = round(duration / ts)
    lag = law_lag(law)
    fleet = FleetMatrices.build(plant.design, topology)
    c_d = plant.design.shape.C_d
    x_col, v_col, z_cols = _columns(tuple(law.shares), c_d.shape[0])

    shares: list[Share] = []
    states: list[Any] = []
    for veh in vehicles:
        try:
            share0, state0 = law.initial(veh)
        except Exception as exc:
            raise LawError(veh.id, name, 0, f"initial: {_one_line(exc)}") from exc
        got = _checked_share(share0, width)
        if isinstance(got, str):
            raise LawError(veh.id, name, 0, f"initial: {got}")
        shares.append(got)
        states.append(state0)
    history: deque[list[Share]] = deque([shares], maxlen=lag + 1)  # stamps k − L … k

    state = initial.plant.astype(np.float64, copy=True)
    rec_idx = [*range(0, steps, record_every), steps]
    n_rec = len(rec_idx)
    out = {key: np.full((n_rec, n), np.nan) for key in ("x", "v", "xh", "vh", "d", "dh", "u")}
    t_rec, x0_rec = np.empty(n_rec), np.empty(n_rec)
    u = np.zeros(n)
    r = 0
    for k in range(steps + 1):
        x0 = profile.value(k * ts) if profile is not None else 0.0
        if rec_idx[r] == k:
            t_rec[r], x0_rec[r] = k * ts, x0
            held = np.array(shares, dtype=np.float64).reshape(n, width)
            out["x"][r], out["v"][r] = state[:, 0], state[:, 1]
            out["d"][r] = state[:, 2:] @ c_d
            if x_col is not None:
                out["xh"][r] = held[:, x_col]
            if v_col is not None:
                out["vh"][r] = held[:, v_col]
            if z_cols is not None:
                out["dh"][r] = held[:, z_cols] @ c_d
            r += 1
        if k == steps:
            out["u"][-1] = u
            break
        yr = fleet.sensor_readings(state[:, 0], state[:, 1], x0)
        old = history[0] if lag and k >= lag else None
        new: list[Share] = []
        u = np.zeros(n)
        for i, veh in enumerate(vehicles):
            heard = tuple(
                Heard(j, a, shares[j - 1], 0, old[j - 1], k - lag)
                if old is not None
                else Heard(j, a, shares[j - 1], 0)
                for j, a in veh.neighbours
            )
            inputs = Inputs(k, float(yr[i]), 0, heard, x0 if veh.leader else None)
            try:
                u_i, share, states[i] = law.step(veh, states[i], inputs)
            except Exception as exc:
                raise LawError(veh.id, name, k, _one_line(exc)) from exc
            why = check_step(u_i, share, width)
            if why is not None:
                raise LawError(veh.id, name, k, why)
            u[i] = float(u_i)
            new.append(tuple(float(s) for s in share))
        if rec_idx[r - 1] == k:
            out["u"][r - 1] = u
        shares = new
        history.append(shares)
        state = plant.plant_step(state, u)
    traj = Trajectory(
        t=t_rec,
        x=out["x"],
        v=out["v"],
        x_hat=out["xh"],
        v_hat=out["vh"],
        d=out["d"],
        d_hat=out["dh"],
        u=out["u"],
        x0=x0_rec if profile is not None else None,
    )
    final: FloatArray = np.array(shares, dtype=np.float64).reshape(n, width)
    return SimResult(traj, state, final, steps)
