"""The bins every data sample the dashboard receives ends in (``dashboard.json``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["SampleCounts"]


@dataclass
class SampleCounts:
    """Every data sample the dashboard received ends in exactly one of these bins.

    ``received == logged + downsampled + dropped + rejected + late + unknown``.
    Sensor samples (raw relative outputs, N per step; everything they carry is in the
    truth and the estimates) are not logged by design and counted apart, as ``ignored``.
    """

    received: int = 0
    logged: int = 0
    downsampled: int = 0
    dropped: int = 0
    rejected: int = 0
    late: int = 0
    unknown: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able counters."""
        return {
            "received": self.received,
            "logged": self.logged,
            "downsampled": self.downsampled,
            "dropped": self.dropped,
            "rejected": self.rejected,
            "late": self.late,
            "unknown": self.unknown,
            "by_kind": dict(self.by_kind),
        }
