"""Tissues: a topology placed in a space, with its checks, builders and generators."""

from vertexpulse.tissue.builders import (
    hexagon,
    flower,
    regular_tissue,
    regular_box,
    from_polygons,
    lattice_shape,
    voronoi_box,
    voronoi_tissue,
    voronoi_patch,
    EMBEDDED_CENTRES,
    embedded_centres_key,
)
from vertexpulse.tissue.cap import spherical_cap_tissue
from vertexpulse.tissue.t1 import (BUILD_MIN_EDGE, T1Swap, edge_lengths, swap_refusal,
                                   swap_short_edges, swappable_edges, t1_swap)
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.tissue.validation import check_tissue, check_simple
from vertexpulse.tissue.voronoi import (
    disk_diameter,
    hard_disk_centres,
    monte_carlo_move_seconds,
    periodic_voronoi_polygons,
    min_pair_distance,
)

__all__ = [
    "hexagon",
    "flower",
    "regular_tissue",
    "regular_box",
    "from_polygons",
    "lattice_shape",
    "voronoi_box",
    "voronoi_tissue",
    "voronoi_patch",
    "EMBEDDED_CENTRES",
    "embedded_centres_key",
    "spherical_cap_tissue",
    "swap_short_edges",
    "edge_lengths",
    "BUILD_MIN_EDGE",
    "Tissue",
    "T1Swap",
    "swap_refusal",
    "swappable_edges",
    "t1_swap",
    "check_tissue",
    "check_simple",
    "disk_diameter",
    "hard_disk_centres",
    "monte_carlo_move_seconds",
    "periodic_voronoi_polygons",
    "min_pair_distance",
]
