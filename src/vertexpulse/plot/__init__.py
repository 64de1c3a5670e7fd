"""Figures of runs and studies (matplotlib; functions take ``ax=None`` and return the artist)."""

from vertexpulse.plot.figures import (
    cell_polygons,
    cell_color_values,
    plot_tissue,
    plot_response,
    plot_pj_map,
    save_run_figure,
    save_animation,
    plot_tracked_cell,
    plot_sphere_tissue,
    save_replay_figure,
    COLOR_QUANTITIES,
)

__all__ = [
    "cell_polygons",
    "cell_color_values",
    "plot_tissue",
    "plot_response",
    "plot_pj_map",
    "save_run_figure",
    "save_animation",
    "plot_tracked_cell",
    "plot_sphere_tissue",
    "save_replay_figure",
    "COLOR_QUANTITIES",
]
