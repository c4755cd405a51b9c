"""The one error type a scenario file raises when it cannot be loaded."""

from __future__ import annotations

from rallypoint.model.errors import RallypointError

__all__ = ["ConfigError"]


class ConfigError(RallypointError):
    """A scenario file (or override) is unreadable, malformed or out of range.

    ``file`` is the scenario path as given (or ``<dict>``), ``key`` the dotted path of the
    offending value (list items as ``[i]``, e.g. ``graph.edges[3]``; ``<file>`` and
    ``<toml>`` for read and syntax errors), ``expected`` what would have been accepted and
    ``got`` (optional) what was found. ``str(err)`` is a single line::

        configs/foo.toml: initial.x: expected 5 numbers (one per vehicle), got 4
    """

    def __init__(self, file: str, key: str, expected: str, got: str | None = None) -> None:
        self.file = file
        self.key = key
        self.expected = expected
        self.got = got
        super().__init__(self.message)

    @property
    def message(self) -> str:
        """The one-line description, ``<file>: <key>: expected <expected>[, got <got>]``."""
        text = f"{self.file}: {self.key}: expected {self.expected}"
        if self.got is not None:
            text += f", got {self.got}"
        # One line even if a value or tomllib message contained a newline.
        return " ".join(text.split())

    def __str__(self) -> str:
        return self.message

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str, str | None]]:
        # Keep the fields when the error crosses a process boundary (pickling).
        return (ConfigError, (self.file, self.key, self.expected, self.got))
