"""The `summary.json` document shared by `simulate` and `up`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from rallypoint.model.metrics import Outcome

__all__ = ["json_safe", "outcome_fields", "write_json"]


def json_safe(x: Any) -> Any:
    """JSON has no NaN/inf: map them to None recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


def outcome_fields(out: Outcome, predicted: float | None) -> dict[str, Any]:
    """The keys every summary carries (issue: final x and v per vehicle, reached/predicted
    agreement, settling time, converged)."""
    return {
        "final_x": list(out.final_x),
        "final_v": list(out.final_v),
        "reached_agreement": out.reached_agreement,
        "predicted_agreement": predicted,
        "stop_error": out.stop_error,
        "final_spread": out.final_spread,
        "final_max_speed": out.final_max_speed,
        "settling_time": out.settling_time,
        "converged": out.converged,
    }


def write_json(path: Path, doc: dict[str, Any]) -> Path:
    """Write ``doc`` as pretty JSON (NaN/inf as null), atomically via a temp file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(json_safe(doc), indent=2) + "\n")
    tmp.replace(path)
    return path
