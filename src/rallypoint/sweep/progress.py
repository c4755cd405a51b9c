"""The progress bar of `rallypoint sweep`: one line over the cells of the grid."""

from __future__ import annotations

import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """A one-line bar over cells on ``stream``: ``[#####.....] 7/16 cells, 2 running, 0:42``.

    On a terminal the line is redrawn in place (``\\r``); otherwise a line is written only
    when a run finishes, so logs stay short.
    """

    def __init__(self, stream: TextIO | None, cells: int, runs: int, width: int = 30) -> None:
        self.stream = stream
        self.cells = cells
        self.runs = runs
        self.width = width
        self.t0 = time.monotonic()
        self._last = ""
        self._last_done = -1
        isatty = getattr(stream, "isatty", None)
        self.tty = bool(isatty()) if callable(isatty) else False

    def line(self, cells_done: int, runs_done: int, running: int) -> str:
        """The bar's text (no line ending)."""
        filled = round(self.width * cells_done / self.cells) if self.cells else self.width
        bar = "#" * filled + "." * (self.width - filled)
        secs = int(time.monotonic() - self.t0)
        text = f"[{bar}] {cells_done}/{self.cells} cells"
        if self.runs != self.cells:
            text += f", {runs_done}/{self.runs} runs"
        return f"{text}, {running} running, {secs // 60}:{secs % 60:02d}"

    def update(self, cells_done: int, runs_done: int, running: int) -> None:
        """Redraw (terminal) or append a line if a run finished since the last one."""
        if self.stream is None:
            return
        text = self.line(cells_done, runs_done, running)
        if self.tty:
            if text != self._last:
                self.stream.write("\r" + text.ljust(len(self._last)))
                self.stream.flush()
        elif runs_done != self._last_done:
            self.stream.write(text + "\n")
            self.stream.flush()
        self._last = text
        self._last_done = runs_done

    def close(self) -> None:
        """End the bar's line (terminal)."""
        if self.stream is not None and self.tty and self._last:
            self.stream.write("\n")
            self.stream.flush()
