"""The spaces a tissue lives in (plane, periodic box, sphere): corner positions, areas,
perimeters, normals and tangent planes, with their exact first and second derivatives; the
interface the one energy is written over is :class:`Space` (:mod:`vertexpulse.space.base`)."""

from vertexpulse.space.base import Space
from vertexpulse.space.plane import Plane, PeriodicBox
from vertexpulse.space.polygon import (
    PolygonGeometry,
    polygon_geometry,
    cell_areas,
    cell_perimeters,
    cell_centroids,
    centroid_jacobian,
    second_moments,
    vertex_centroids,
    edge_vectors,
)
from vertexpulse.space.sphere import (
    Sphere,
    SphereGeometry,
    sphere_geometry,
    area_hessian_blocks,
    fan_vector_areas,
    tangent_frames,
    tangent_plane_corners,
)

__all__ = [
    "Space",
    "Plane",
    "PeriodicBox",
    "PolygonGeometry",
    "polygon_geometry",
    "cell_areas",
    "cell_perimeters",
    "cell_centroids",
    "centroid_jacobian",
    "second_moments",
    "vertex_centroids",
    "edge_vectors",
    "Sphere",
    "SphereGeometry",
    "sphere_geometry",
    "area_hessian_blocks",
    "fan_vector_areas",
    "tangent_frames",
    "tangent_plane_corners",
]
