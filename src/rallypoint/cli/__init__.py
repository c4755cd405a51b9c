"""rallypoint.cli."""
