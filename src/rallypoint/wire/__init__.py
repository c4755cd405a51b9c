"""rallypoint.wire."""
