"""Where the fleet stops under the impairment a scenario configures, per staleness policy,
and which policy to pick (issue 24; docs/algorithm-notes.md, "The stop point under loss").

Under random faults (loss, jitter, duplication, reordering, outages) the stop point is a
random variable: :func:`rallypoint.model.stop_distribution.stop_distribution` gives its mean,
standard deviation and 5–95 % interval from lockstep runs reproduced exactly. Here that is
done for hold, predict and aligned on the scenario's ``[network]``, and the policies are
ranked by the expected squared stop error — bias² + variance, measured from the undelayed
stop point (docs/algorithm.md §6) — among those whose delay margin covers the configured
delay. Only the paper's leaderless law has a stop point to be wrong about; the others get
None.
"""

from __future__ import annotations

import math
from typing import Any

from rallypoint.model.design import Controller
from rallypoint.model.stop_distribution import StopDistribution, impairment_of, stop_distribution
from rallypoint.scenario.resolve import Resolved

__all__ = [
    "DEFAULT_SAMPLES",
    "POLICIES",
    "distribution_line",
    "policy_ranking",
    "stop_distributions",
]

POLICIES = ("hold", "predict", "aligned")
#: Monte Carlo samples of the default prediction (seconds for the §7 example, docs/benchmarks.md)
DEFAULT_SAMPLES = 200


def _random(res: Resolved) -> bool:
    """Whether the scenario's impairment makes the stop point random (a fixed delay alone
    does not: design's delayed stop points give it exactly)."""
    net = res.scenario.network
    faulty = any(s.loss or s.jitter or s.duplicate or s.reorder for s in (net, *net.links))
    return faulty or bool(net.outages)


def stop_distributions(
    res: Resolved, *, samples: int = DEFAULT_SAMPLES, policies: tuple[str, ...] = POLICIES
) -> dict[str, StopDistribution] | None:
    """Each policy's stop distribution under the scenario's ``[network]``; None when there is
    nothing random to predict (no random impairment) or no stop point (not the paper's
    leaderless law)."""
    if res.user_law is not None or res.design.controller is not Controller.LEADERLESS:
        return None
    if not _random(res):
        return None
    imp = impairment_of(res.scenario.network, res.topology, res.law.sample_period)
    duration = res.scenario.timing.duration
    seed = res.scenario.seed
    return {
        p: stop_distribution(
            res.law, res.topology, res.initial, imp, duration, policy=p, samples=samples, seed=seed
        )
        for p in policies
    }


def policy_ranking(
    dists: dict[str, StopDistribution], margins: dict[str, int | None] | None, delay: int
) -> list[dict[str, Any]]:
    """The policies best first: expected squared stop error (bias² + std²), a policy whose
    delay margin is below the configured delay last (it is unstable there)."""
    rows = []
    for p, d in dists.items():
        margin = (margins or {}).get(p)
        stable = margin is None or delay <= margin
        mse = d.mean_error**2 + d.std**2
        rows.append(
            {
                "policy": p,
                "mean_error": d.mean_error,
                "std": d.std,
                "rms_error": math.sqrt(mse),
                "margin_periods": margin,
                "stable_at_configured_delay": stable,
            }
        )
    rows.sort(key=lambda r: (not r["stable_at_configured_delay"], r["rms_error"]))
    return rows


def distribution_line(loss_text: str, d: StopDistribution) -> str:
    """``stop under 30 % loss, aligned: <mean> ± <std> (1σ), 90 % in [<p05>, <p95>]``."""
    return (
        f"stop under {loss_text}, {d.policy}: {d.mean:.4f} ± {d.std:.4f} (1σ), "
        f"90 % in [{d.p05:.4f}, {d.p95:.4f}] ({d.samples} runs)"
    )
