"""rallypoint.dashboard: the live Rerun dashboard and the recordings it writes.

``layout`` (entity paths, colours, the default blueprint), ``logger`` (batched
``send_columns``), ``sinks`` (save / spawn / serve / connect), ``node`` (the dashboard
process over Zenoh), ``from_trajectory`` (a reference run to a ``.rrd`` with the same
layout), ``screenshot`` (headless Chromium pictures of the web viewer). Nothing is imported
here, so ``rallypoint up`` can check a sink without loading rerun. docs/dashboard.md.
"""

__all__: list[str] = []
