"""LockstepLink: readiness by stamp, faults drawn in stamp order, duplicates admitted once."""

from __future__ import annotations

import random

from rallypoint.runtime.impairment import FaultInjector, LinkParams
from rallypoint.runtime.lockstep_link import LockstepLink

TS = 0.01


def _drain(link: LockstepLink[str], steps: int) -> list[tuple[int, int, str]]:
    out = []
    for k in range(steps):
        out += [(k, stamp, value) for stamp, value, _ in link.release(k)]
    return out


def test_a_stamp_that_overtakes_does_not_make_the_step_ready() -> None:
    link: LockstepLink[str] = LockstepLink(TS)
    link.arrive(0, "a", 0)
    link.arrive(2, "c", 0)
    assert link.complete(0) and not link.complete(1) and not link.complete(2)
    link.arrive(1, "b", 0)
    assert link.complete(2)
    assert _drain(link, 3) == [(0, 0, "a"), (1, 1, "b"), (2, 2, "c")]


def test_duplicates_are_admitted_once_and_counted() -> None:
    link: LockstepLink[str] = LockstepLink(TS)
    assert link.arrive(0, "a", 0)
    assert not link.arrive(0, "a", 0)
    link.arrive(2, "c", 0)
    assert not link.arrive(2, "c", 0)  # early and duplicated
    assert link.duplicates == 2


def test_faults_depend_on_the_seed_not_on_the_arrival_order() -> None:
    prm = LinkParams(loss=0.3, delay=0.02, jitter=0.015, duplicate=0.1)

    def run(order: list[int]) -> list[tuple[int, int, str]]:
        link: LockstepLink[str] = LockstepLink(TS, FaultInjector(prm, 7, TS))
        for k in order:
            link.arrive(k, f"v{k}", 0)
        return _drain(link, 300)

    in_order = list(range(200))
    shuffled = in_order[:]
    random.Random(1).shuffle(shuffled)
    a, b = run(in_order), run(shuffled)
    assert a == b
    stamps = {stamp for _, stamp, _ in a}
    assert 100 < len(stamps) < 180  # ~30 % lost
    # 20 ms ± 15 ms of uniform jitter: one period late at the least, four at the most
    assert {avail - stamp for avail, stamp, _ in a} <= {1, 2, 3, 4}
