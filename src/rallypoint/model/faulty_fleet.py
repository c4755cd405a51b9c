"""The sampled leaderless fleet under the runtime's link faults, for many run seeds at once.

What a lockstep fleet runs (docs/algorithm.md §6; ``model/stationary_law.py``, the law the
vehicles run, and ``runtime/physics_node.py``), with each impaired link's stamps
usable from the step :mod:`rallypoint.model.fault_draws` says. At step k:

- every receiver holds, per input link, the newest stamp usable by then: a neighbour never
  heard from is left out of the sums and the innovation alike; no sensor reading yet runs
  the observer open loop (ε = 0); the physics applies the newest control, zero before the
  first;
- ``hold`` uses a neighbour's newest estimate as it is; ``predict`` carries a stale one
  (stamp s < k) forward k − s periods through the vehicle model with the control its share
  carries (``VehicleKernel.predict``: ê ← Φ ê + Γ_u u), in the sums and the innovation;
  ``aligned`` keeps the ``hold`` innovation and, from step L on, pairs in the consensus terms
  the neighbour's newest stamp s ≤ k − L (its newest if it has none that old) with the
  vehicle's own estimate stamped s — its current one if s is no longer in its history of
  ``history`` stamps (before step L the consensus terms are zero).

Arrays are component-major with the seeds last — (components, vehicles, seeds) and
(components, links, seeds) — so every numpy loop runs over the seeds; one Python loop runs
over the steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rallypoint.model.fault_draws import FaultTable, Streams, fault_table, may_be_late
from rallypoint.model.link_faults import LinkFaults
from rallypoint.model.reference import InitialState
from rallypoint.model.sampled import SampledLaw
from rallypoint.model.topology import Topology

__all__ = ["FaultyFleet"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Int16Array = NDArray[np.int16]

#: what the fault tables of one batch of seeds may take (bytes)
BATCH_BYTES = 192 * 2**20
#: fleets up to this size sense through a dense H (cheaper than sparse at this size)
DENSE_SENSE = 64

Link = tuple[int, tuple[str, int, int], LinkFaults]


class _Held:
    """What receivers hold per input link and seed: channels of the newest usable stamp's
    values and, last, that stamp (−1: nothing yet) — (channels + 1, links, seeds)."""

    def __init__(self, channels: int, shape: tuple[int, int]) -> None:
        self.value = np.zeros((channels + 1, *shape))
        self.value[-1] = -1.0
        self.took = np.zeros(shape)  # 1.0 where the last step took a stamp
        self._keep = np.empty(shape)
        self._buf = np.empty_like(self.value)

    @property
    def stamp(self) -> FloatArray:
        """(links, seeds): the stamp held, −1 if none (floats: exact for any step count)."""
        return np.asarray(self.value[-1], dtype=np.float64)

    def fresh(self, take: BoolArray, now: FloatArray, *, stamps: bool = True) -> None:
        """No link late: where stamp k arrived (``take``) it replaces what is held; ``now``
        holds its values and, last, k (``stamps`` False: the stamps are not kept up to date
        any more). A selection by 0/1 weights (v·0 + n·1 is n exactly), several times
        cheaper than a masked copy."""
        np.copyto(self.took, take)
        np.subtract(1.0, self.took, out=self._keep)
        c = self.value.shape[0] if stamps else self.value.shape[0] - 1
        val, buf = self.value[:c], self._buf[:c]
        np.multiply(val, self._keep, out=val)
        np.multiply(now[:c], self.took, out=buf)
        np.add(val, buf, out=val)

    def update(
        self, k: int, ages: Int16Array, ring: FloatArray, src: IntArray, sidx: IntArray
    ) -> BoolArray:
        """Stamps usable from step k (``ages`` ≥ 0) replace older ones, their values from the
        senders' ring of published values (channels, depth, senders, seeds: stamp s at
        s mod depth). Returns where a stamp was taken."""
        fresh = k - ages.astype(np.int64)
        take = (ages >= 0) & (fresh > self.stamp)
        if take.any():
            np.copyto(self.value[:-1], ring[:, fresh % ring.shape[1], src, sidx], where=take)
            np.copyto(self.value[-1], fresh, where=take)
        return np.asarray(take)


@dataclass(frozen=True)
class FaultyFleet:
    """A leaderless fleet, its impaired links and a staleness policy, over ``steps`` steps.

    ``estimate``, ``sensor``, ``control``: the impaired links of each kind as (column,
    seeding triple, faults); an estimate column is a directed link of :attr:`src` →
    :attr:`dst` (receiver), a sensor or control column a vehicle (0-based).
    """

    law: SampledLaw
    topology: Topology
    initial: InitialState
    policy: str
    steps: int
    lag: int
    history: int
    src: IntArray
    dst: IntArray
    w: FloatArray
    nb: IntArray  # (N, max degree): the links into each vehicle, padded with E
    estimate: tuple[Link, ...]
    sensor: tuple[Link, ...]
    control: tuple[Link, ...]

    @staticmethod
    def build(
        law: SampledLaw,
        topology: Topology,
        initial: InitialState,
        links: Sequence[tuple[tuple[str, int, int], LinkFaults]],
        *,
        policy: str,
        steps: int,
        lag: int = 0,
        history: int = 32,
    ) -> FaultyFleet:
        """``links``: the impaired links, keyed as the runtime seeds them — (estimate, j, i),
        (sensor, 0, i), (control, i, 0), 1-based; ``lag``, ``history``: the aligned policy's
        L and own-history length (ignored by the other policies)."""
        src, dst, w = [], [], []
        for i in range(topology.n):
            for j, a in sorted(topology.neighbours(i).items()):
                src.append(j)
                dst.append(i)
                w.append(a)
        e_n = len(src)
        into: list[list[int]] = [[] for _ in range(topology.n)]
        for e, i in enumerate(dst):
            into[i].append(e)
        nb = np.full((topology.n, max(1, max(len(r) for r in into))), e_n, dtype=np.int64)
        for i, row in enumerate(into):
            nb[i, : len(row)] = row
        col = {(src[e] + 1, dst[e] + 1): e for e in range(e_n)}
        kinds: dict[str, list[Link]] = {"estimate": [], "sensor": [], "control": []}
        for key, p in sorted(links, key=lambda kp: kp[0]):
            kind, a, b = key
            c = col[(a, b)] if kind == "estimate" else (b - 1 if kind == "sensor" else a - 1)
            kinds[kind].append((c, key, p))
        aligned = policy == "aligned"
        return FaultyFleet(
            law=law,
            topology=topology,
            initial=initial,
            policy=policy,
            steps=steps,
            lag=lag if aligned else 0,
            history=max(1, history),
            src=np.array(src, dtype=np.int64),
            dst=np.array(dst, dtype=np.int64),
            w=np.array(w, dtype=np.float64),
            nb=nb,
            estimate=tuple(kinds["estimate"]),
            sensor=tuple(kinds["sensor"]),
            control=tuple(kinds["control"]),
        )

    def batch(self) -> int:
        """Seeds per batch: one batch's fault tables within :data:`BATCH_BYTES` — a bit per
        link, step and seed when no message can be late, else int16 delays and releases."""
        per_seed = 0.0
        kinds = ((self.estimate, len(self.src), self.lag), (self.sensor, self.topology.n, 0))
        for links, width, lag in (*kinds, (self.control, self.topology.n, 0)):
            if not links and not lag:
                continue
            late = bool(lag) or any(may_be_late(p) for _, _, p in links)
            per_seed += self.steps * width * ((6 if lag else 4) if late else 0.125)
        return max(1, int(BATCH_BYTES // max(1.0, per_seed)))

    def stops(self, run_seeds: Sequence[int], streams: Streams | None = None) -> FloatArray:
        """The stop point — mean position after :attr:`steps` steps — of the lockstep run
        with each run seed."""
        streams = streams or Streams()
        seeds = [int(s) for s in run_seeds]
        out = np.empty(len(seeds))
        per = self.batch()
        for b0 in range(0, len(seeds), per):
            out[b0 : b0 + per] = self._run(seeds[b0 : b0 + per], streams)
        return out

    def _tables(
        self, seeds: Sequence[int], streams: Streams
    ) -> tuple[FaultTable | None, FaultTable | None, FaultTable | None]:
        ts, steps, lag = self.law.sample_period, self.steps, self.lag
        n, e_n = self.topology.n, len(self.src)
        est = (
            fault_table(self.estimate, e_n, seeds, steps, ts, streams, lag or None)
            if self.estimate or lag
            else None
        )
        sen = fault_table(self.sensor, n, seeds, steps, ts, streams) if self.sensor else None
        ctl = fault_table(self.control, n, seeds, steps, ts, streams) if self.control else None
        return est, sen, ctl

    def _run(self, seeds: Sequence[int], streams: Streams) -> FloatArray:
        """One batch. Arrays are component-major with the seeds last — (components,
        vehicles, seeds), (components, links, seeds) — so every numpy loop runs over seeds,
        and the large temporaries are allocated once."""
        est_f, sen_f, ctl_f = self._tables(seeds, streams)
        law, topo, steps, lag, hist = self.law, self.topology, self.steps, self.lag, self.history
        s_n, n, e_n = len(seeds), topo.n, len(self.src)
        d = law.design
        g1, g2, k_cx, k_cv = d.g1, d.g2, d.k_cx, d.k_cv
        n_obs = law.Phi.shape[0]
        src, dst = self.src, self.dst
        src_c, dst_c, sidx = src[:, None], dst[:, None], np.arange(s_n)[None, :]
        vid_c = np.arange(n)[:, None]
        predict, aligned = self.policy == "predict", self.policy == "aligned"
        width = n_obs + 1 if predict else 2  # a share: (x̂, v̂) [+ ẑ…, the u it carries]
        c_u = np.concatenate([[0.0, -d.alpha_v], law.K_cd])  # u = c_u·ê + k_cx sx + k_cv sv
        m_obs = np.column_stack([law.Phi, law.Gamma_u, law.Gamma_eps])  # [ê; u; ε] → ê[k+1]
        m_plant = np.column_stack([law.Phi, law.Gamma_u])  # [(x, v, z); u] → (x, v, z)[k+1]
        sense = topo.reduced_laplacian
        sense_d = np.asarray(sense.toarray()) if n <= DENSE_SENSE else None
        b_g1, b_g2 = (topo.b_vec * g1)[:, None], (topo.b_vec * g2)[:, None]
        w_c = self.w[:, None]
        deg = np.zeros(n)
        np.add.at(deg, dst, self.w)
        deg_c = deg[:, None]
        # Per-link terms — channels: heard weight, a·x̂_j, a·v̂_j, aligned x, aligned v —
        # with a zero row for padding, summed into each receiving vehicle.
        terms = np.zeros((5, e_n + 1, s_n))
        if e_n * n <= DENSE_SENSE**2:
            into = np.zeros((n, e_n + 1))
            into[dst, np.arange(e_n)] = 1.0

            def sum_in(c0: int, c1: int) -> FloatArray:
                return np.asarray(into @ terms[c0:c1], dtype=np.float64)
        else:
            nb = self.nb

            def sum_in(c0: int, c1: int) -> FloatArray:
                return np.asarray(terms[c0:c1, nb].sum(axis=2), dtype=np.float64)

        cols = n * s_n
        plant = np.array(np.broadcast_to(self.initial.plant.T[:, :, None], (n_obs, n, s_n)))
        obs0 = np.asarray(self.initial.observer, dtype=np.float64).T
        est = np.array(np.broadcast_to(obs0[:, :, None], (n_obs, n, s_n)))
        u = np.zeros((n, s_n))
        stack_e = np.empty((n_obs + 2, n, s_n))  # [ê; u; ε], one matrix product per step
        stack_p = np.empty((n_obs + 1, n, s_n))

        late = est_f is not None and est_f.rel is not None
        fresh_own = aligned and est_f is not None and not late
        held = lagged = ring = now_e = None
        if est_f is not None:
            # channels: the share, then (aligned, no link late) own (x̂, v̂) at that stamp
            held = _Held(width + (2 if fresh_own else 0), (e_n, s_n))
            now_e = np.empty_like(held.value)
            if late:
                ring = np.zeros((width, est_f.depth, n, s_n))
            if est_f.lagged is not None:
                lagged = _Held(width, (e_n, s_n))
        own = np.zeros((2, hist, n, s_n)) if aligned and late else None
        everyone = held is None  # every neighbour heard from at least once
        held_y = _Held(1, (n, s_n)) if sen_f is not None else None
        ring_y = np.zeros((1, sen_f.depth, n, s_n)) if sen_f is not None else None
        held_c = _Held(1, (n, s_n)) if ctl_f is not None else None
        ring_c = np.zeros((1, ctl_f.depth, n, s_n)) if ctl_f is not None else None
        now_v = np.empty((2, n, s_n))
        pred = m_pred = None
        if predict:
            # A stale share carried one more period per step, ê ← Φ ê + Γ_u u: the very
            # iteration VehicleKernel.predict repeats from the share at every step.
            pred = np.zeros((n_obs, e_n, s_n))
            stack_q = np.empty((n_obs + 1, e_n, s_n))
            m_pred = np.column_stack([law.Phi, law.Gamma_u])
            # Φ^a, Σ_{m<a} Φ^m Γ_u: a share that arrives a periods late, carried at once
            pw, gw = np.empty((steps + 1, n_obs, n_obs)), np.empty((steps + 1, n_obs))
            pa, ga = np.eye(n_obs), np.zeros(n_obs)
            for a in range(steps + 1):
                pw[a], gw[a] = pa, ga
                pa, ga = law.Phi @ pa, law.Phi @ ga + law.Gamma_u

        for k in range(steps):
            mine = est[:2]  # (x̂, v̂) of every vehicle, stamp k
            if own is not None:
                own[:, k % hist] = mine
            # --- step 1: the neighbours' estimates in use (docs/algorithm.md §6)
            stamp: FloatArray | None = None
            if held is None or est_f is None or now_e is None:
                nv = mine[:, src]
            else:
                if pred is not None and m_pred is not None:  # carried one period on
                    stack_q[:n_obs], stack_q[n_obs] = pred, held.value[n_obs]
                    pred = (m_pred @ stack_q.reshape(n_obs + 1, -1)).reshape(pred.shape)
                if ring is None:
                    np.take(
                        est if predict else mine,
                        src,
                        axis=1,
                        out=now_e[: n_obs if predict else 2],
                        mode="clip",
                    )
                    if predict:
                        np.take(u, src, axis=0, out=now_e[n_obs], mode="clip")
                    if fresh_own:
                        np.take(mine, dst, axis=1, out=now_e[2:4], mode="clip")
                    now_e[-1] = k
                    # once every link was heard, only aligned still reads the stamps
                    held.fresh(est_f.arrived(k), now_e, stamps=aligned or not everyone)
                    if pred is not None:  # news: the share itself
                        pred *= 1.0 - held.took
                        pred += now_e[:n_obs] * held.took
                else:
                    assert est_f.rel is not None
                    ring[:2, k % est_f.depth] = mine
                    if predict:
                        ring[2:n_obs, k % est_f.depth] = est[2:]
                        ring[n_obs, k % est_f.depth] = u
                    took = held.update(k, est_f.rel[k], ring, src_c, sidx)
                    if lagged is not None and est_f.lagged is not None:
                        lagged.update(k, est_f.lagged[k], ring, src_c, sidx)
                    if pred is not None:
                        ei, si = np.nonzero(took)
                        if ei.size:  # news, maybe late: carried from its stamp at once
                            old = k - held.stamp[ei, si].astype(np.int64)
                            sh = held.value[:, ei, si]
                            pred[:, ei, si] = (
                                np.einsum("bij,jb->ib", pw[old], sh[:n_obs]) + gw[old].T * sh[n_obs]
                            )
                stamp = held.stamp
                nv = held.value[:2] if pred is None else pred[:2]
                if not everyone:
                    everyone = bool(stamp.min() >= 0)
            # --- step 2: relative sums, innovation, control (a link never heard: left out)
            if everyone:
                wh = w_c
                np.multiply(w_c, nv, out=terms[1:3, :e_n])
                sxv = deg_c * mine - sum_in(1, 3)
            else:
                assert stamp is not None
                wh = (stamp >= 0) * w_c
                terms[0, :e_n] = wh
                np.multiply(wh, nv, out=terms[1:3, :e_n])
                sums = sum_in(0, 3)
                sxv = sums[0] * mine - sums[1:3]
            sy = g1 * sxv[0] + g2 * sxv[1] + (b_g1 * mine[0] + b_g2 * mine[1])
            if aligned:
                if k < lag:
                    sxv = np.zeros_like(sxv)
                else:
                    if held is None:  # no link impaired: the pairs are the current estimates
                        pair, ox = nv, mine[:, dst]
                    elif ring is None:  # no link late: own value at the held stamp
                        assert stamp is not None
                        pair, ox = nv, held.value[2:4]
                        if stamp.min() <= k - hist:  # out of the history: the current one
                            ox = np.where(stamp > k - hist, ox, mine[:, dst])
                    else:
                        assert stamp is not None and own is not None
                        ps, pair = stamp, nv
                        if lagged is not None:
                            has = lagged.stamp >= 0
                            ps = np.where(has, lagged.stamp, ps)
                            pair = np.where(has, lagged.value[:2], pair)
                        at = ps.astype(np.int64) % hist
                        ox = np.where(ps > k - hist, own[:, at, dst_c, sidx], mine[:, dst])
                    np.multiply(wh, ox - pair, out=terms[3:5, :e_n])
                    sxv = sum_in(3, 5)
            u = (c_u @ est.reshape(n_obs, cols)).reshape(n, s_n) + (k_cx * sxv[0] + k_cv * sxv[1])
            # --- the physics' reading of step k (and what of it the vehicle has)
            y = g1 * plant[0] + g2 * plant[1]
            yr = sense_d @ y if sense_d is not None else np.asarray(sense @ y)
            if held_y is None or ring_y is None or sen_f is None:
                eps = sy - yr
            else:
                if sen_f.rel is None:
                    now_v[0], now_v[1] = yr, k
                    held_y.fresh(sen_f.arrived(k), now_v)
                else:
                    ring_y[0, k % sen_f.depth] = yr
                    held_y.update(k, sen_f.rel[k], ring_y, vid_c, sidx)
                eps = np.where(held_y.stamp >= 0, sy - held_y.value[0], 0.0)
            # --- step 3: observer; the physics applies the newest control it has
            if held_c is None or ring_c is None or ctl_f is None:
                u_app = u
            else:
                if ctl_f.rel is None:
                    now_v[0], now_v[1] = u, k
                    held_c.fresh(ctl_f.arrived(k), now_v)
                else:
                    ring_c[0, k % ctl_f.depth] = u
                    held_c.update(k, ctl_f.rel[k], ring_c, vid_c, sidx)
                u_app = held_c.value[0]  # zero until the first control arrives
            stack_e[:n_obs], stack_e[n_obs], stack_e[n_obs + 1] = est, u, eps
            est = (m_obs @ stack_e.reshape(n_obs + 2, cols)).reshape(n_obs, n, s_n)
            stack_p[:n_obs], stack_p[n_obs] = plant, u_app
            plant = (m_plant @ stack_p.reshape(n_obs + 1, cols)).reshape(n_obs, n, s_n)
        return np.asarray(plant[0].mean(axis=0), dtype=np.float64)
