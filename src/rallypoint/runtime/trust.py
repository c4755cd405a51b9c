"""What a receiver accepts from the wire: nothing on the sender's word.

The codec already guarantees well-formed messages with finite numbers. A peer can still lie
on its own keys (a bug, a compromised process, anyone who reaches an open fleet): these
rules bound what a lie can do.

**Stamps.** An honest sender is never more than one step ahead of a receiver: in lockstep a
vehicle cannot compute step k+1 without our estimate k+1, the physics cannot publish
sensor k+1 without our control k; in realtime everyone runs on one clock (up to the skew
between hosts' clocks). So a stamp more than :data:`STAMP_AHEAD` steps beyond the
receiver's own step (its current step, or the realtime clock's, whichever is further) is
rejected and counted: a stamp of 2^62 can then
neither end a run, nor capture an actuator ("every genuine control looks older"), nor sit in
a mailbox ahead of the genuine ones. Old stamps are let through: a delayed honest message is
old, and an old stamp displaces nothing (the newest is used).

**Values.** A position, speed, control or reading beyond :func:`value_bound` (derived from
the scenario: a hundred times the farthest a vehicle could drift in the run, at least 1e6)
is rejected and counted: one finite 1e308 used to overflow the whole fleet.

What remains possible, and is said in docs/wire.md: an in-window, in-bound forgery on a key
a process may publish on. The mTLS fleet's access control (who may publish what) is the
answer to that, not these rules.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from rallypoint.wire.messages import DecodeError

__all__ = ["STAMP_AHEAD", "check_stamp", "check_values", "value_bound"]

#: how many steps ahead of the receiver an honest stamp can be: one step of protocol lead,
#: plus the wall-clock skew between hosts in realtime (50 ms is 5 steps at T_s = 10 ms)
STAMP_AHEAD = 8


def check_stamp(what: str, k: int, reference: int) -> None:
    """Raise a counted :class:`DecodeError` (reason ``stamp``) for a stamp too far ahead."""
    if k > reference + STAMP_AHEAD:
        raise DecodeError(
            f"{what}.k: expected a stamp <= {reference + STAMP_AHEAD} (the receiver is at "
            f"step {reference}), got {k}",
            "stamp",
        )


def check_values(what: str, values: Iterable[float], bound: float) -> None:
    """Raise a counted :class:`DecodeError` (reason ``bound``) for a value beyond ``bound``."""
    for x in values:
        if not -bound <= x <= bound:
            raise DecodeError(f"{what}: expected values within ±{bound:.3g}, got {x!r}", "bound")


def value_bound(
    positions: Iterable[float],
    speeds: Iterable[float],
    disturbances: Iterable[float],
    duration: float,
) -> float:
    """A bound on every honest value of a run: 100 × the farthest free drift, at least 1e6.

    A vehicle left to its disturbance d from x0, v0 is at most |x0| + |v0|·T + |d|·T²/2 away
    after T seconds; a stable fleet stays far inside that, the drifting conventional baseline
    inside it too. The factor 100 covers sensor sums over neighbours and transients.
    """
    xs = [abs(x) for x in positions] or [0.0]
    vs = [abs(v) for v in speeds] or [0.0]
    ds = [abs(d) for d in disturbances] or [0.0]
    drift = max(xs) + max(vs) * duration + 0.5 * max(ds) * duration**2
    bound = 100.0 * drift
    return bound if math.isfinite(bound) and bound > 1e6 else 1e6
