"""The final table `rallypoint up` prints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["render_fleet_summary"]


def _f(x: Any, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def render_fleet_summary(s: dict[str, Any], run_dir: Path) -> str:
    """Verdict, stop point, timing and per-vehicle rows."""
    lines = [
        "",
        f"{s['scenario']}: {s['controller']}, N = {s['vehicles']}, {s['clock']}, "
        f"{s['steps_seen']}/{s['steps_expected'] + 1} steps, {s['wall_time_s']:.1f} s wall "
        f"(ready after {s['ready_after_s']:.2f} s)",
    ]
    if s.get("interrupted"):
        lines.append("  INTERRUPTED")
    for d in s.get("died", []):
        lines.append(f"  FAILED: {d}")
    if "reached_agreement" in s:
        lines.append(
            f"  stop point  reached {s['reached_agreement']:.6f}, predicted "
            f"{_f(s.get('predicted_agreement'), '.6f')} (error {_f(s.get('stop_error'), '.2e')}); "
            f"spread {s['final_spread']:.2e}, max|v| {s['final_max_speed']:.2e}, settling "
            f"{_f(s.get('settling_time'), '.2f')} s"
        )
    rate = s.get("deadline_miss_rate")
    lines.append(
        f"  timing      deadline misses {s.get('deadline_misses', 0)}"
        + (f" ({100 * rate:.2f} %)" if rate is not None else "")
        + f", rejects {s.get('rejects_total', 0)}"
    )
    vehicles = s.get("processes", {}).get("vehicles", {})
    if vehicles:
        lines.append("  vehicle  period p50/p99/max ms   work p99 ms  misses  stale  missing")
        for vid, v in vehicles.items():
            lines.append(
                f"  {vid:>7}  {_f(v['period_p50_ms'], '6.2f')} {_f(v['period_p99_ms'], '6.2f')} "
                f"{_f(v['period_max_ms'], '7.2f')}   {_f(v['work_p99_ms'], '9.3f')}  "
                f"{v['deadline_misses']:6d}  {_f(v['steps_with_stale_inputs'], '5d')}  "
                f"{v['steps_with_missing_inputs']:7d}"
            )
    lines.append(f"  converged: {'yes' if s.get('converged') else 'NO'}   ({run_dir}/summary.json)")
    if s.get("verdict_reason"):
        lines.append(f"  verdict    {s['verdict']}: {s['verdict_reason']}")
    return "\n".join(lines)
