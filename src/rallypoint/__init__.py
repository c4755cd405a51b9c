"""rallypoint: distributed output-feedback stationary consensus of vehicle fleets.

Layers (imports point one way only):
``model`` (pure maths) <- ``wire`` (keys, codec) <- ``runtime`` (sessions, clocks,
mailboxes, impairment) <- ``agents/`` programs and the CLI.
"""

__version__ = "0.1.0"
