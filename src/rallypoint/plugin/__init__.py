"""rallypoint.plugin: finding and checking the control law a scenario names."""
