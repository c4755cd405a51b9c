"""rallypoint.runtime."""
