"""rallypoint.scenario."""
