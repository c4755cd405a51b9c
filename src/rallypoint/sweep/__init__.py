"""rallypoint.sweep: a grid of real fleets over loss × delay, and what it makes of them.

:mod:`~rallypoint.sweep.grid` (the axes and runs), :mod:`~rallypoint.sweep.run` (the runner
protocol and ``rallypoint up`` in a subprocess), :mod:`~rallypoint.sweep.loop` (running
the grid a few at a time), :mod:`~rallypoint.sweep.results`,
:mod:`~rallypoint.sweep.margin`, :mod:`~rallypoint.sweep.prediction` (what the model says
about each cell: the stop point's distribution, settling under the delay),
:mod:`~rallypoint.sweep.outputs`, :mod:`~rallypoint.sweep.stop_figure` and
:mod:`~rallypoint.sweep.progress`. The command line is ``rallypoint.cli.sweep_cmd``.
"""

__all__: list[str] = []
