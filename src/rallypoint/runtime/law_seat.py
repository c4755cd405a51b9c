"""A vehicle's law as the runtime runs it: built from the brief, stepped with its contract
checked, coasted through skipped periods, and failed once, in one line.

The vehicle node (:mod:`rallypoint.runtime.vehicle_node`) gathers each step's inputs and
publishes what comes out; everything between — the law object, its state, its last share,
how a share goes on the wire (the estimate layout or a shares record, docs/wire.md), and what
counts as the law breaking the contract (docs/laws.md, "Errors") — is here. No law is named:
the brief's ``law_ref`` is loaded as any user law is.
"""

from __future__ import annotations

import struct
import sys
from typing import Any

from rallypoint.model.law import (
    Inputs,
    Law,
    LawError,
    Share,
    Vehicle,
    check_step,
    law_counters,
    law_lag,
)
from rallypoint.plugin.law_loader import LawRefError, build_law
from rallypoint.runtime.briefs import BriefError, VehicleBrief
from rallypoint.wire.fast import estimate_shares, pack_control, pack_estimate, pack_shares
from rallypoint.wire.messages import DecodeError

__all__ = ["LawSeat"]

#: what packing a step's records raises when the law returned something it cannot send
_UNSENDABLE = (DecodeError, TypeError, struct.error, ValueError, IndexError)


class LawSeat:
    """Vehicle ``spec.id``'s law, its state and its last share (BriefError if the law cannot
    be loaded, built or started)."""

    def __init__(self, spec: VehicleBrief, hears_leader: bool) -> None:
        self.id = spec.id
        self.sample_period = spec.run.sample_period
        #: what the vehicle knows of itself, as its law is given it
        self.vehicle = Vehicle(
            id=spec.id,
            neighbours=tuple((int(j), float(w)) for j, w in spec.neighbours),
            b=float(spec.b),
            sample_period=spec.run.sample_period,
            g1=float(spec.gains.g1),
            g2=float(spec.gains.g2),
            leader=hears_leader,
            nz=len(spec.gains.C_d),
            estimate0=tuple(float(a) for a in spec.observer0),
        )
        try:
            self.law: Law = build_law(spec.law_ref, spec.law_params)
        except LawRefError as exc:
            raise BriefError(f"vehicle {spec.id}: law {spec.law_ref!r}: {exc}") from None
        self.name = type(self.law).__name__
        self.width = len(self.law.shares)
        #: a law sharing (x, v, u, ẑ) publishes estimate records, any other a shares record
        self.estimate_layout = tuple(self.law.shares) == estimate_shares(self.width - 3)
        #: the law asks for each neighbour's share stamped at most k − lag too
        self.lag = law_lag(self.law)
        self._coast = getattr(self.law, "coast", None)
        self.state: Any = None
        try:
            share0, self.state = self.law.initial(self.vehicle)
            why = check_step(0.0, tuple(share0), self.width)
        except Exception as exc:
            why = f"initial raised {type(exc).__name__}: {exc}"
        if why is not None:
            why = why.replace("returned", "initial returned")
            raise BriefError(str(LawError(spec.id, self.name, 0, why)))
        self.share: Share = tuple(share0)
        self.u_last = 0.0
        #: the run-time failure (LawError's line), once, and its step
        self.failure: str | None = None
        self.failed_step = -1

    def payload(self, k: int, share: Share) -> bytes:
        """A share stamped k as a fast record (DecodeError if not finite)."""
        t = k * self.sample_period
        if self.estimate_layout:
            return pack_estimate(self.id, k, t, share[0], share[1], share[3:], share[2])
        return pack_shares(self.id, k, t, share)

    def step(self, inputs: Inputs) -> tuple[bytes, bytes] | None:
        """Step k: the control record and the share stamped k + 1, or None if the law broke
        the contract (then :attr:`failure` says how)."""
        k = inputs.k
        try:
            u, share, self.state = self.law.step(self.vehicle, self.state, inputs)
        except Exception as exc:
            self.fail(k, f"step raised {type(exc).__name__}: {exc}")
            return None
        # The records' own checks (finite floats, struct's types) are the contract's: a
        # step that breaks it fails there, and check_step then says how. No second pass.
        try:
            if type(share) is not tuple or len(share) != self.width or type(u) is bool:
                raise TypeError("share")
            control = pack_control(self.id, k, k * self.sample_period, u)
            estimate = self.payload(k + 1, share)
        except _UNSENDABLE:
            self.fail(k, check_step(u, share, self.width) or "returned values it cannot send")
            return None
        self.u_last, self.share = float(u), share
        return control, estimate

    def coast(self, first: int, until: int) -> bool:
        """Periods first … until − 1 were skipped (the physics held u): the law's ``coast``
        for each, if it has one. False if the law broke the contract."""
        if self._coast is None:
            return True
        for s in range(first, until):
            try:
                share, self.state = self._coast(self.vehicle, self.state, self.u_last, s)
            except Exception as exc:
                self.fail(s, f"coast raised {type(exc).__name__}: {exc}")
                return False
            why = check_step(0.0, share, self.width)
            if why is not None:
                self.fail(s, f"coast {why.removeprefix('returned ')}")
                return False
            self.share = share
        return True

    def warm_up(self, inputs: Inputs) -> None:
        """One step on a throwaway state (its result dropped), before the clock starts, so
        the first real step does not pay for cold code paths."""
        try:
            _share0, scratch = self.law.initial(self.vehicle)
            self.law.step(self.vehicle, scratch, inputs)
        except Exception:  # a law that fails will fail at step 0, and be reported there
            pass

    def fail(self, k: int, what: str) -> None:
        """The law broke its contract at step k: say so once, on stderr, as the line the
        launcher quotes for a failed process (``...: error: ...``)."""
        if self.failure is None:
            self.failure = str(LawError(self.id, self.name, k, what))[:500]
            self.failed_step = k
            print(f"rallypoint vehicle: error: {self.failure}", file=sys.stderr, flush=True)

    def counters(self) -> dict[str, int]:
        """The law's own counters and the failed step (−1: none), for the health."""
        return {**law_counters(self.law, self.state), "law_failed_step": self.failed_step}
