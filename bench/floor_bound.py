"""The floor with the least work a Python fleet must do: bench/floor_bench.py's ``--work bound``.

The floor (``--work none``) moves rallypoint's messages between bare zenoh-python
processes and computes nothing. This module's roles move the same messages as real fast
records (docs/wire.md) and do, per message and per step, only what no correct fleet can
leave out:

- a **vehicle** decodes each input once (``wire.fast``), checks its stamp against the step
  it is at (runtime/trust.py's slack; with no clock of its own, the newer of its next step
  and the newest sensor stamp, the physics' clock) and its values against the run's bound,
  keeps the step's inputs in a dict, and when they are complete runs the plain-float kernel
  (:class:`VehicleKernel`: relative sums, control, observer step; docs/algorithm.md §3–§6)
  and packs its control and estimate;
- the **physics** decodes each control, checks its vehicle id against the key, its stamp
  and its value, and per step advances every vehicle's (x, v, z) exactly with the held
  control (Φ, Γ_u; docs/algorithm.md §6) and packs each vehicle's relative output.

Left out, against rallypoint: mailboxes, link counters, age of information, loop timing,
hold-last and staleness policies, health reports, the truth message and its recorder.
So the bound is a lower bound on a Python fleet's cost with these wire checks, not a
design: what rallypoint costs beyond it is its bookkeeping; what the bound costs beyond
the floor, no Python fleet with these checks avoids.
"""

from __future__ import annotations

import functools
import threading
from typing import Any

import zenoh

from rallypoint.model.vehicle_kernel import VehicleKernel
from rallypoint.runtime.trust import STAMP_AHEAD
from rallypoint.wire.fast import (
    control_fields,
    estimate_fields,
    pack_control,
    pack_estimate,
    pack_sensor,
    sensor_fields,
)

BOUND = 1e6
TS = 0.01


@functools.cache  # one design for every run of a benchmark (the parent resolves it once)
def kernel_spec() -> dict[str, Any]:
    """paper-leaderless's sampled kernel as plain numbers, for the children (parent side)."""
    from dataclasses import asdict
    from pathlib import Path

    from rallypoint.scenario.load import load_scenario
    from rallypoint.scenario.resolve import resolve

    scenario = Path(__file__).resolve().parents[1] / "configs" / "paper-leaderless.toml"
    law = resolve(load_scenario(scenario, {})).law  # sampled at its T_s = 10 ms
    assert law.sample_period == TS
    return asdict(VehicleKernel.of_law(law))


def absolute(vid: int) -> float:
    """b_i: vehicles 1 and 2 measure their absolute position, as in paper-leaderless."""
    return 1.0 if vid in (1, 2) else 0.0


class BoundVehicle:
    """A vehicle's inputs per step, checked, and the kernel's step when they are complete."""

    def __init__(self, child: Any, vid: int, nbrs: list[int], steps: int) -> None:
        p = child.prefix
        self.kern = VehicleKernel.build(**child.spec["kernel"])
        self.vid, self.b = vid, absolute(vid)
        self.weights = {j: 1.0 for j in nbrs}
        self.est: tuple[float, ...] = (0.0,) * len(self.kern.Phi)
        self.lock = threading.Lock()
        self.inputs: dict[int, dict[int, Any]] = {}
        self.next_k, self.steps, self.need, self.started = 0, steps, len(nbrs) + 1, False
        self.sensor_k = 0  # the newest sensor stamp taken: the physics' clock, as seen here
        self.rejects = 0
        self.control = child.pub(f"{p}/vehicle/{vid}/control")
        self.estimate = child.pub(f"{p}/vehicle/{vid}/estimate")
        child.sub(f"{p}/vehicle/{vid}/sensor", self.on_sensor)
        for j in nbrs:
            child.sub(f"{p}/vehicle/{j}/estimate", functools.partial(self.on_estimate, j))

    def first_estimate(self) -> bytes:
        """estimate[0]: the observer's initial state."""
        e = self.est
        return pack_estimate(self.vid, 0, 0.0, e[0], e[1], e[2:], 0.0)

    def begin(self) -> None:
        """The start: run whatever is complete already."""
        self.arrive(0, -1, None)

    def on_sensor(self, sample: zenoh.Sample) -> None:
        k, _t, yr = sensor_fields(sample.payload.to_bytes())
        if k > max(self.next_k, self.sensor_k) + STAMP_AHEAD or not -BOUND <= yr <= BOUND:
            self.rejects += 1
            return
        self.sensor_k = max(self.sensor_k, k)
        self.arrive(k, 0, yr)

    def on_estimate(self, j: int, sample: zenoh.Sample) -> None:
        m = estimate_fields(sample.payload.to_bytes(), j)
        if m.k > max(self.next_k, self.sensor_k) + STAMP_AHEAD:
            self.rejects += 1
            return
        for x in (m.x, m.v, m.u, *m.z):
            if not -BOUND <= x <= BOUND:
                self.rejects += 1
                return
        self.arrive(m.k, j, m)

    def arrive(self, k: int, source: int, value: Any) -> None:
        """Keep input ``source`` of step k (``None``: the start); run what is complete."""
        out: list[tuple[bytes, bytes]] = []
        with self.lock:
            if source >= 0:
                self.inputs.setdefault(k, {})[source] = value
            else:
                self.started = True
            while self.started and self.next_k < self.steps:
                got = self.inputs.get(self.next_k)
                if got is None or len(got) != self.need:
                    break
                del self.inputs[self.next_k]
                out.append(self._step(self.next_k, got))
                self.next_k += 1
        for control, estimate in out:
            self.control.put(control)
            self.estimate.put(estimate)

    def _step(self, k: int, got: dict[int, Any]) -> tuple[bytes, bytes]:
        kern, est = self.kern, self.est
        nbrs = [(self.weights[j], m.x, m.v) for j, m in got.items() if j]
        sx, sv, sy = kern.relative_terms(est[0], est[1], nbrs, self.b, 0.0)
        u = kern.control(est[1], est[2:], sx, sv)
        est = self.est = kern.observer_step(est, u, sy - got[0])
        return (
            pack_control(self.vid, k, k * TS, u),
            pack_estimate(self.vid, k + 1, (k + 1) * TS, est[0], est[1], est[2:], u),
        )


class BoundPlant:
    """The physics' side: controls decoded and checked, the plant stepped, sensors packed."""

    def __init__(self, spec: dict[str, Any], nbrs: dict[int, list[int]]) -> None:
        kern = VehicleKernel.build(**spec["kernel"])
        self.phi, self.gamma_u, self.g1 = kern.Phi, kern.Gamma_u, kern.g1
        self.n = spec["n"]
        self.nbrs = [nbrs[i] for i in range(1, self.n + 1)]
        self.state = [[float(i), 0.0] + [0.1] * (len(self.phi) - 2) for i in range(self.n)]
        self.u = [0.0] * self.n
        self.ids = {f"{spec['prefix']}/vehicle/{i}/control": i for i in range(1, self.n + 1)}
        self.at = 0  # the newest sensor step published
        self.rejects = 0

    def control_step(self, sample: zenoh.Sample) -> int:
        """The control's step k (-1: rejected); its u is held from now on."""
        vehicle, k, _t, u = control_fields(sample.payload.to_bytes())
        if (
            vehicle != self.ids.get(str(sample.key_expr), 0)
            or k > self.at + STAMP_AHEAD
            or not -BOUND <= u <= BOUND
        ):
            self.rejects += 1
            return -1
        self.u[vehicle - 1] = u
        return k

    def sensors(self, k: int) -> list[bytes]:
        """sensor[k] for every vehicle, after one exact step of the plant (k > 0)."""
        if k > 0:
            for i, s in enumerate(self.state):
                u = self.u[i]
                self.state[i] = [
                    sum(p * e for p, e in zip(row, s, strict=True)) + gu * u
                    for row, gu in zip(self.phi, self.gamma_u, strict=True)
                ]
        self.at = k
        x = [s[0] for s in self.state]
        t = k * TS
        out = []
        for i in range(self.n):
            xi = x[i]
            rel = absolute(i + 1) * xi
            for j in self.nbrs[i]:
                rel += xi - x[j - 1]
            out.append(pack_sensor(k, t, self.g1 * rel))
        return out
