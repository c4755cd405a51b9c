"""rallypoint.report."""
