"""rallypoint: distributed output-feedback stationary consensus of vehicle fleets.

Layers (imports point one way only; pyproject.toml's import-linter contract enforces it):
``model`` (pure maths) <- ``wire`` (keys, codec) <- ``runtime`` (transport, clocks,
mailboxes, impairment, nodes) | ``scenario`` <- ``report`` <- ``dashboard`` <- ``fleet``
(assembling and supervising a fleet) <- ``sweep`` <- ``cli``.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
