"""rallypoint.cli."""

__all__: list[str] = []
