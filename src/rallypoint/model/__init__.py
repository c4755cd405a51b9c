"""rallypoint.model."""
