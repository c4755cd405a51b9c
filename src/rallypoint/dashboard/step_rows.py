"""The dashboard's per-step rows: N vehicles' messages of one step, logged as one row."""

from __future__ import annotations

import numpy as np

__all__ = ["StepRows"]


class StepRows:
    """Per-step rows of all N vehicles, assembled from one message per vehicle.

    A row is released when every expected vehicle has reported, or once its first sample
    is ``max_age_ns`` older than the newest sample handled (receive time, so a backlog does
    not tear rows apart); rows are released in step order, missing vehicles as NaN. A
    sample for a row already released (a vehicle running late) completes a copy of that
    row, which is released again at the same step — in the viewer the later row wins —
    as long as the row is among the last ``keep`` released; older than that it is late.
    """

    def __init__(self, n: int, width: int, max_age_ns: int, keep: int = 4096) -> None:
        self.n = n
        self.width = width
        self.max_age_ns = max_age_ns
        self.keep = keep
        self.expected = np.ones(n, dtype=bool)
        self.floor = -1  # every step <= floor has been released
        self.corrections = 0
        self._rows: dict[int, tuple[np.ndarray, np.ndarray, list[int]]] = {}
        self._released: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._again: dict[int, int] = {}  # released rows completed since: step -> samples

    def put(self, k: int, j: int, values: tuple[float, ...], t_ns: int) -> bool:
        """Record vehicle j's (0-based) values at step k; False if too late or a duplicate."""
        if k <= self.floor:
            old = self._released.get(k)
            if old is None or old[1][j]:
                return False
            old[0][:, j] = values
            old[1][j] = True
            self._again[k] = self._again.get(k, 0) + 1
            return True
        row = self._rows.get(k)
        if row is None:
            row = (np.full((self.width, self.n), np.nan), np.zeros(self.n, dtype=bool), [t_ns, 0])
            self._rows[k] = row
        block, seen, meta = row
        if seen[j]:
            return False
        block[:, j] = values
        seen[j] = True
        meta[1] += 1
        return True

    def release(
        self, newest_ns: int, *, force: bool = False
    ) -> tuple[list[int], list[np.ndarray], int]:
        """Rows ready now: (steps, blocks (width, n), samples in them); corrected rows of
        steps already released come first, then new rows in step order."""
        ks: list[int] = []
        blocks: list[np.ndarray] = []
        samples = 0
        if self._again:
            for k, count in sorted(self._again.items()):
                ks.append(k)
                blocks.append(self._released[k][0].copy())
                samples += count
            self.corrections += len(self._again)
            self._again.clear()
        for k in sorted(self._rows):
            block, seen, meta = self._rows[k]
            complete = bool(np.all(seen | ~self.expected))
            if not (force or complete or newest_ns - meta[0] >= self.max_age_ns):
                break
            del self._rows[k]
            ks.append(k)
            blocks.append(block)
            samples += meta[1]
            self.floor = k
            if not seen.all():  # someone may still report: keep the row to complete it
                self._released[k] = (block.copy(), seen)
        if len(self._released) > self.keep:
            for k in sorted(self._released)[: len(self._released) - self.keep]:
                del self._released[k]
        return ks, blocks, samples

    def __len__(self) -> int:
        return len(self._rows)
