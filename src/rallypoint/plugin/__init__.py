"""rallypoint.plugin: finding and checking the control law a scenario names."""

__all__: list[str] = []
