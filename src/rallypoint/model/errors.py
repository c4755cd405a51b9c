"""The one exception base of the package: every error rallypoint raises on purpose is a
:class:`RallypointError`.

It lives in the bottom layer so every layer may derive from it. Each error type keeps its
own built-in base too (``ValueError``, ``RuntimeError``, ``LookupError``), so callers
that catch those keep working; ``except RallypointError`` catches any of them.
"""

from __future__ import annotations

__all__ = ["RallypointError"]


class RallypointError(Exception):
    """Base of every exception type defined in rallypoint."""
