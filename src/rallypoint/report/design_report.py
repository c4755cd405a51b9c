"""What `rallypoint design` reports: gains, spectra, certified margins, T_s limits, stop point."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from typing import Any

from rallypoint.model.agreement import observer_free_agreement
from rallypoint.model.delay_system import predicted_stop_point
from rallypoint.model.delayed import POLICIES
from rallypoint.model.design import Controller
from rallypoint.model.margins import (
    delay_margin_periods,
    max_stable_sample_period,
    sampled_stability,
)
from rallypoint.model.vehicle_loss import N_MINUS_1_AUTO_LIMIT, n_minus_1
from rallypoint.report.stop_report import DEFAULT_SAMPLES, policy_ranking, stop_distributions
from rallypoint.runtime.impairment import periods
from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.resolve import Resolved, fleet_facts
from rallypoint.scenario.schema import NetworkSpec

__all__ = [
    "DELAYED_STOP_LIMIT",
    "FULL_SPECTRA_LIMIT",
    "delayed_stop_points",
    "design_report",
    "fixed_delay",
    "law_design",
    "n_minus_1_lines",
    "n_minus_1_rows",
    "plain",
    "render_design",
    "render_user_law",
    "user_law_report",
]

#: Above this many vehicles the JSON carries only the spectra's extremes.
FULL_SPECTRA_LIMIT = 1000


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


#: Above this many augmented states the delay-aware stop points are not computed.
DELAYED_STOP_LIMIT = 200_000


def fixed_delay(network: NetworkSpec, sample_period: float) -> tuple[int, bool]:
    """The ``[network] delay`` in whole periods (as a lockstep run applies it), and whether
    it is *exactly* that on every estimate link: no loss, jitter, duplicates, reordering,
    per-link overrides, outages or impaired sensor/control links (the only case the
    delay-aware stop point is exact for)."""
    d = periods(network.delay, sample_period)
    plain = not (
        network.loss
        or network.jitter
        or network.duplicate
        or network.reorder
        or network.links
        or network.outages
        or network.impair_sensor
        or network.impair_control
    )
    return d, plain


def delayed_stop_points(
    res: Resolved, delay_periods: int, policies: tuple[str, ...] = POLICIES
) -> dict[str, float | None] | None:
    """Where the leaderless fleet stops with every neighbour estimate ``delay_periods`` old,
    per staleness policy (docs/algorithm.md §6); None for other controllers or fleets too
    large for the sparse solve."""
    if res.user_law is not None or res.design.controller is not Controller.LEADERLESS:
        return None
    if res.topology.n * (5 + res.design.nz + 2 * delay_periods) > DELAYED_STOP_LIMIT:
        return None
    return {
        p: _finite(predicted_stop_point(res.law, res.topology, res.initial, delay_periods, p))
        for p in policies
    }


def _stable_only(
    stops: dict[str, float | None] | None, margins: dict[str, int | None] | None, delay: int
) -> dict[str, float | None] | None:
    # Past a policy's delay margin the fleet diverges: its projection is no stop point.
    if stops is None or margins is None:
        return stops
    return {p: x if (m := margins.get(p)) is None or delay <= m else None for p, x in stops.items()}


def _margins(res: Resolved, ts: float) -> dict[str, int | None]:
    # None where not computed: N > 200, the conventional baseline, aligned with a leader.
    return {p: delay_margin_periods(res.design, res.topology, ts, policy=p) for p in POLICIES}


def n_minus_1_rows(res: Resolved) -> list[dict[str, Any]] | None:
    """The N−1 table (docs/algorithm-notes.md, "Losing a vehicle (N−1)"): one row per lost
    vehicle, the existing gains checked on the survivors' graph; None for N < 3 and for a
    user law (the table checks the paper law's gains)."""
    if res.topology.n < 3 or res.user_law is not None:
        return None
    rows = n_minus_1(res.design, res.topology, res.law, res.initial)
    return [{**asdict(r), "cut_off": list(r.cut_off), "verdict": r.verdict.value} for r in rows]


def design_report(
    res: Resolved,
    *,
    with_delay_margin: bool = True,
    with_n_minus_1: bool | None = False,
    stop_samples: int = DEFAULT_SAMPLES,
    stop_policies: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """A JSON-able description of the design (the `rallypoint design --json` document).

    ``with_n_minus_1``: True computes the N−1 table, None only for N ≤ N_MINUS_1_AUTO_LIMIT
    (what `design` does unless asked), False never (`n_minus_1` is then None). A user law:
    :func:`user_law_report` (its reference, parameters and hooks; nothing certified).
    """
    if res.user_law is not None:
        return user_law_report(res)
    d, spec, cert = res.design, res.design.spectra, res.design.certification
    ts = res.law.sample_period
    stab = sampled_stability(d, ts)
    n = res.topology.n
    full = spec.full and n <= FULL_SPECTRA_LIMIT
    margins = _margins(res, ts) if with_delay_margin else None
    delay, plain = fixed_delay(res.scenario.network, ts)
    want_n1 = n <= N_MINUS_1_AUTO_LIMIT if with_n_minus_1 is None else with_n_minus_1
    report: dict[str, Any] = {
        "scenario": res.scenario.name,
        "controller": d.controller.value,
        "vehicles": n,
        "edges": len(res.topology.edges),
        "absolute": [i + 1 for i, b in enumerate(res.topology.b) if b > 0],
        "disturbance": {"shape": d.shape.name, "nz": d.nz},
        "gains": {
            "alpha_v": d.alpha_v,
            "k_cx": d.k_cx,
            "k_cv": d.k_cv,
            "K_cd": [float(a) for a in d.K_cd],
            "K_cd_sampled": [float(a) for a in res.law.K_cd],
            "cancellation": res.law.cancellation.value,
            "k_ox": float(d.K_o[0]),
            "k_ov": float(d.K_o[1]),
            "K_od": [float(a) for a in d.K_o[2:]],
        },
        "spectra": {
            "lambda": [float(a) for a in spec.lam] if full else None,
            "mu": [float(a) for a in spec.mu] if full else None,
            "lambda2": spec.lambda2,
            "lambdaN": spec.lambdaN,
            "mu1": spec.mu1,
            "muN": spec.muN,
            "exhaustive": spec.full,
        },
        "certification": {
            "controller_max_real": cert.controller_max_real,
            "observer_max_real": cert.observer_max_real,
            "controller_factor_range": list(cert.controller_factor_range),
            "observer_factor_range": list(cert.observer_factor_range),
            "lqr_guaranteed_factor_range": [0.5, None],
            "modes_checked": cert.modes_checked,
            "exhaustive": cert.exhaustive,
            "closed_form_vs_care": cert.closed_form_check,
        },
        "sample_period": ts,
        "sampled_spectral_radius": stab.radius,
        "max_stable_sample_period": max_stable_sample_period(d),
        "delay_margin_periods": margins["hold"] if margins else None,
        "delay_margins": margins,
        "staleness": res.scenario.network.staleness,
        "configured_delay_periods": delay,
        "configured_delay_is_fixed": plain,
        "predicted_agreement_delayed": _stable_only(
            delayed_stop_points(res, delay), margins, delay
        ),
        "predicted_agreement": _finite(res.predicted_stop),
        "predicted_agreement_continuous": _finite(res.predicted_stop_continuous),
        "observer_free_agreement": (
            observer_free_agreement(res.initial, d.alpha_v)
            if d.controller is Controller.LEADERLESS
            else None
        ),
        "n_minus_1": n_minus_1_rows(res) if want_n1 else None,
    }
    report.update(_under_faults(res, margins, delay, samples=stop_samples, only=stop_policies))
    return report


def _under_faults(
    res: Resolved,
    margins: dict[str, int | None] | None,
    delay: int,
    *,
    samples: int,
    only: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """The stop point's distribution under the configured random faults, per policy (all
    three, or ``only`` these), and the ranking (report/stop_report.py); nulls when there is
    nothing random to predict."""
    policies = only or ("hold", "predict", "aligned")
    dists = stop_distributions(res, samples=samples, policies=policies) if samples > 0 else None
    if not dists:
        return {"predicted_stop_distribution": None, "stop_distributions": None}
    own = dists[res.scenario.network.staleness]
    ranking = policy_ranking(dists, margins, delay)
    return {
        "predicted_stop_distribution": own.as_dict(),
        "stop_distributions": {p: d.as_dict() for p, d in dists.items()},
        "policy_ranking": ranking,
        "recommended_policy": ranking[0]["policy"],
        "impairment_text": impairment_text(res),
    }


def impairment_text(res: Resolved) -> str:
    """A few words for the configured impairment (``30 % loss, 10 ms jitter``)."""
    net = res.scenario.network
    parts = []
    if net.loss:
        parts.append(f"{net.loss * 100:g} % loss")
    if net.delay:
        parts.append(f"{net.delay * 1e3:g} ms delay")
    if net.jitter:
        parts.append(f"{net.jitter * 1e3:g} ms jitter")
    if net.duplicate:
        parts.append(f"{net.duplicate * 100:g} % duplicates")
    if net.reorder:
        parts.append(f"{net.reorder * 100:g} % reordering")
    if net.links or net.outages:
        parts.append("per-link faults")
    return ", ".join(parts) or "the configured faults"


def plain(value: Any) -> Any:
    """A law hook's output as JSON-able data: mappings, lists, numbers, strings, booleans,
    None; numpy arrays and scalars through ``tolist``, anything else as its ``repr``."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dict) or hasattr(value, "items"):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return plain(tolist())
    return repr(value)


def law_design(res: Resolved) -> dict[str, Any] | None:
    """A user law's ``design(fleet)`` as plain data, None without the hook. A hook that
    raises, or returns no mapping, is a one-line ConfigError on ``controller``."""
    law = res.user_law
    hook = getattr(law, "design", None)
    if law is None or hook is None:
        return None
    src, name = res.scenario.source, type(law).__name__
    what = f"{name}.design(fleet) to return a mapping (docs/laws.md)"
    try:
        out = hook(fleet_facts(res)) if callable(hook) else hook
    except Exception as exc:
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        raise ConfigError(src, "controller", what, text) from None
    if not hasattr(out, "items"):
        raise ConfigError(src, "controller", what, type(out).__name__)
    design: dict[str, Any] = plain(out)
    return design


def user_law_report(res: Resolved) -> dict[str, Any]:
    """The design report of a user law: the law (reference, class, shares, parameters and
    its ``design`` hook's output), the fleet, the spectra of its graph and the law's own
    prediction (``predicted_stop`` None: no prediction). The paper law's margins,
    certification and N−1 table do not apply: their keys are None."""
    law, scn = res.user_law, res.scenario
    assert law is not None
    spec = res.design.spectra
    n = res.topology.n
    full = spec.full and n <= FULL_SPECTRA_LIMIT
    ts = res.law.sample_period
    delay, plain_delay = fixed_delay(scn.network, ts)
    predicted = _finite(res.predicted_stop)
    return {
        "scenario": scn.name,
        "controller": scn.controller,
        "law": {
            "ref": scn.law_ref,
            "class": res.law_name,
            "shares": list(law.shares),
            "params": plain(scn.law_params),
            "design": law_design(res),
            "predict": callable(getattr(law, "predict", None)),
        },
        "leader": res.profile is not None,
        "vehicles": n,
        "edges": len(res.topology.edges),
        "absolute": [i + 1 for i, b in enumerate(res.topology.b) if b > 0],
        "disturbance": {"shape": res.shape.name, "nz": res.shape.nz},
        "gains": None,
        "spectra": {
            "lambda": [float(a) for a in spec.lam] if full else None,
            "mu": [float(a) for a in spec.mu] if full else None,
            "lambda2": spec.lambda2,
            "lambdaN": spec.lambdaN,
            "mu1": spec.mu1,
            "muN": spec.muN,
            "exhaustive": spec.full,
        },
        "certification": None,
        "sample_period": ts,
        "sampled_spectral_radius": None,
        "max_stable_sample_period": None,
        "delay_margin_periods": None,
        "delay_margins": None,
        "staleness": scn.network.staleness,
        "configured_delay_periods": delay,
        "configured_delay_is_fixed": plain_delay,
        "predicted_agreement_delayed": None,
        "predicted_stop": predicted,
        "predicted_agreement": predicted,
        "predicted_agreement_continuous": None,
        "observer_free_agreement": None,
        "n_minus_1": None,
    }


def _value_text(value: Any) -> str:
    """A parameter as the scenario would write it (floats to 6 significant digits)."""
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "none"}[value]
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_value_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_value_text(v)}" for k, v in value.items()) + "}"
    return str(value)


def _labelled(label: str, rows: list[str]) -> list[str]:
    """``rows`` under a 12-column label: the first beside it, the others below it."""
    return [f"  {label if i == 0 else '':<12}{row}" for i, row in enumerate(rows)]


def render_user_law(rep: dict[str, Any]) -> str:
    """The human-readable report of :func:`user_law_report`."""
    law, s = rep["law"], rep["spectra"]
    lines = [
        f"scenario {rep['scenario']}: user law {law['class']}, N = {rep['vehicles']}, "
        f"{rep['edges']} edges, disturbance {rep['disturbance']['shape']}"
        + (", with a leader" if rep["leader"] else ""),
        *_labelled("law", [law["ref"], f"shares ({', '.join(law['shares'])})"]),
    ]
    params = [f"{k} = {_value_text(v)}" for k, v in law["params"].items()]
    lines += _labelled("parameters", params or ["none ([law] is empty)"])
    hook = law["design"]
    if hook is None:
        lines += _labelled("design", ["no design hook: the scenario's [law] gives its gains"])
    else:
        rows = [f"{k} = {_value_text(v)}" for k, v in hook.items()]
        lines += _labelled("design", rows or ["the design hook returned nothing"])
    lines += [
        f"  spectra     lambda2 = {s['lambda2']:.6g}   lambdaN = {s['lambdaN']:.6g}   "
        f"mu1 = {s['mu1']:.6g}   muN = {s['muN']:.6g}"
        + ("" if s["exhaustive"] else "  (sparse extremes)"),
        f"  sampling    T_s = {rep['sample_period'] * 1e3:g} ms; largest stable T_s, delay "
        "margins, certification, N-1: not computed for a user law",
    ]
    pa = rep["predicted_stop"]
    if pa is not None:
        lines.append(f"  stop point  predicted stop: {pa:.6f} (the law's predict)")
    elif law["predict"]:
        lines.append("  stop point  predicted stop: no prediction (the law's predict gave none)")
    else:
        lines.append("  stop point  predicted stop: no prediction (the law has no predict)")
    return "\n".join(lines)


def render_design(rep: dict[str, Any]) -> str:
    """The human-readable table of a design report."""
    if "law" in rep:
        return render_user_law(rep)
    g, s, c = rep["gains"], rep["spectra"], rep["certification"]
    lines = [
        f"scenario {rep['scenario']}: {rep['controller']}, N = {rep['vehicles']}, "
        f"{rep['edges']} edges, disturbance {rep['disturbance']['shape']}",
        f"  gains       k_cx = {g['k_cx']:.6g}   k_cv = {g['k_cv']:.6g}   "
        f"alpha_v = {g['alpha_v']:.6g}",
        f"              k_ox = {g['k_ox']:.6g}   k_ov = {g['k_ov']:.6g}   K_od = "
        + ", ".join(f"{a:.6g}" for a in g["K_od"]),
        f"              K_cd = {g['K_cd']} (sampled, {g['cancellation']}: "
        + ", ".join(f"{a:.6g}" for a in g["K_cd_sampled"])
        + ")",
        f"  spectra     lambda2 = {s['lambda2']:.6g}   lambdaN = {s['lambdaN']:.6g}   "
        f"mu1 = {s['mu1']:.6g}   muN = {s['muN']:.6g}"
        + ("" if s["exhaustive"] else "  (sparse extremes)"),
        f"  certified   max Re: consensus {c['controller_max_real']:.4g}, observer "
        f"{c['observer_max_real']:.4g}; gain factors needed "
        f"[1, {c['controller_factor_range'][1]:.4g}] / [1, {c['observer_factor_range'][1]:.4g}]"
        " within the LQR's [0.5, inf)"
        + ("" if c["exhaustive"] else f" ({c['modes_checked']} probes)"),
        f"  sampling    T_s = {rep['sample_period'] * 1e3:g} ms, spectral radius "
        f"{rep['sampled_spectral_radius']:.6f}, largest stable T_s = "
        f"{rep['max_stable_sample_period'] * 1e3:.3f} ms",
    ]
    dm = rep["delay_margin_periods"]
    if dm is None:
        lines.append("  delay       margin not computed (N > 200 or conventional)")
    else:
        ms = dm * rep["sample_period"] * 1e3
        others = ", ".join(  # a policy the controller cannot run has no margin: left out
            f"{p} {m}"
            for p, m in (rep.get("delay_margins") or {}).items()
            if p != "hold" and m is not None
        )
        lines.append(
            f"  delay       margin {dm} periods ({ms:g} ms) of neighbour-estimate age (hold-last)"
            + (f"; {others}" if others else "")
        )
    pa = rep["predicted_agreement"]
    if rep["controller"] == "leaderless":
        lines.append(
            f"  stop point  {pa:.6f} sampled, {rep['predicted_agreement_continuous']:.6f} "
            f"continuous (Lemma 1); observer-free {rep['observer_free_agreement']:.6f} "
            "(Corollary 1)"
        )
    elif rep["controller"] == "leader_follower":
        lines.append(f"  stop point  the rally point: {pa:.6g} at the end of the run")
    else:
        lines.append("  stop point  none: the conventional baseline drifts (paper §5.2)")
    lines += _delayed_lines(rep)
    lines += _distribution_lines(rep)
    lines += n_minus_1_lines(rep)
    return "\n".join(lines)


def _distribution_lines(rep: dict[str, Any]) -> list[str]:
    """The stop point under the configured random faults, per policy, and the pick."""
    dists = rep.get("stop_distributions")
    if not dists:
        return []
    text = rep.get("impairment_text", "the configured faults")
    lines = []
    for p in ("hold", "predict", "aligned"):
        d = dists.get(p)
        if d is None:
            continue
        lines.append(
            f"  under loss  stop under {text}, {p}: {d['mean']:.4f} ± {d['std']:.4f} (1σ), "
            f"90 % in [{d['p05']:.4f}, {d['p95']:.4f}]; error {d['mean_error']:+.4f} "
            f"({d['samples']} lockstep runs)"
        )
    ranking = rep.get("policy_ranking") or []
    if ranking:
        best = ranking[0]
        order = " < ".join(f"{r['policy']} {r['rms_error']:.4f}" for r in ranking)
        lines.append(
            f"  policy      {best['policy']} recommended: rms stop error (bias² + variance) "
            f"{order}"
            + ("" if best["stable_at_configured_delay"] else " (none is stable at this delay)")
        )
    return lines


def n_minus_1_lines(rep: dict[str, Any]) -> list[str]:
    """The N−1 table: per lost vehicle, the survivors' structure and whether the gains
    above still certify every mode (continuous, and sampled at T_s)."""
    rows = rep.get("n_minus_1")
    if rows is None:
        n = rep["vehicles"]
        why = "N < 3" if n < 3 else f"N > {N_MINUS_1_AUTO_LIMIT}: rallypoint design --n-minus-1"
        return [f"  N-1         not computed ({why})"]

    def yn(x: bool | None) -> str:
        return "-" if x is None else ("yes" if x else "no")

    def num(x: float | None, fmt: str) -> str:
        width = fmt[1:].split(".")[0]  # "<9.4g": a missing value keeps the column's width
        return format("-", "<" + width) if x is None else format(x, fmt)

    leaderless = rep["controller"] == "leaderless"
    lines = [
        f"  N-1         one vehicle lost, these gains kept (sampled at T_s = "
        f"{rep['sample_period'] * 1e3:g} ms):",
        "    lost  connected  H'>0  lambda2'   mu1'       continuous  sampled"
        + ("  stop (sampled)" if leaderless else "")
        + "  verdict",
    ]
    for r in rows:
        cut = f" (cuts off {', '.join(map(str, r['cut_off']))})" if r["cut_off"] else ""
        lines.append(
            f"    {r['vehicle']:>4}  {yn(r['connected']):<9}  {yn(r['h_positive']):<4}  "
            f"{num(r['lambda2'], '<9.4g')}  {num(r['mu1'], '<9.4g')}  "
            f"{yn(r['certified_continuous']):<10}  {yn(r['certified_sampled']):<7}"
            + (f"  {num(r['stop_sampled'], '<14.6f')}" if leaderless else "")
            + f"  {r['verdict']}{cut}"
        )
    return lines


def _delayed_lines(rep: dict[str, Any]) -> list[str]:
    """The stop point under the configured fixed delay, per staleness policy."""
    stops, d = rep.get("predicted_agreement_delayed"), rep.get("configured_delay_periods")
    if not stops or not d:
        return []
    ms = d * rep["sample_period"] * 1e3
    margins = rep.get("delay_margins") or {}

    def one(p: str, x: float | None) -> str:
        if x is not None:
            return f"{p} {x:.6f}"
        m = margins.get(p)
        return f"{p} unstable (margin {m})" if m is not None and d > m else f"{p} n/a"

    shown = ", ".join(one(p, x) for p, x in stops.items())
    exact = (
        "" if rep.get("configured_delay_is_fixed") else " (approximate: not a plain fixed delay)"
    )
    return [
        f"  delayed     stop point with {d} periods ({ms:g} ms) on every link: {shown}"
        f" [staleness = {rep['staleness']}]{exact}"
    ]
