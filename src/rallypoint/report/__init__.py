"""rallypoint.report: paper-style PNG figures of recorded fleet trajectories."""

from rallypoint.report.figures import (
    plot_compare,
    plot_disturbances,
    plot_states,
    plot_summary_metrics,
    write_run_figures,
)

__all__ = [
    "plot_compare",
    "plot_disturbances",
    "plot_states",
    "plot_summary_metrics",
    "write_run_figures",
]
