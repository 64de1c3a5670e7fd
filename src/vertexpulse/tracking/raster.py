"""A vertex tissue drawn as the images a microscope and a segmentation pipeline give: a label
image, the same with segmentation-like errors on the cell boundaries, and the one-pixel boundary
skeleton that Tissue Analyzer draws.

What each library buys us: :func:`skimage.draw.polygon` fills the pixels whose centres lie inside
a polygon (scan-line, exact for any vertex count); :func:`scipy.ndimage.gaussian_filter` turns
white noise into a smooth random displacement field and :func:`scipy.ndimage.map_coordinates`
(``order=0``) resamples the labels along it without inventing labels;
:func:`skimage.segmentation.find_boundaries` and :func:`skimage.morphology.skeletonize` give
boundaries one pixel wide that still close every cell.

Pixel convention
----------------
Pixel ``(r, c)`` of a ``(H, W)`` image covers ``x`` in ``[ox + c s, ox + (c + 1) s)`` and ``y``
in ``[oy + r s, oy + (r + 1) s)``, with ``s`` the pixel size and ``(ox, oy)`` the origin: rows
go along y, columns along x, and the pixel's centre is at ``(ox + (c + 1/2) s, oy + (r + 1/2)
s)``. A pixel belongs to the cell whose polygon contains its centre.

Errors
------
Tissue data of the wrong shape or with non-finite coordinates raise
:class:`~vertexpulse.errors.TissueError`; a bad number (pixel size, amplitude, correlation)
raises :class:`~vertexpulse.errors.ParameterError`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage.draw import polygon as draw_polygon
from skimage.morphology import skeletonize
from skimage.segmentation import find_boundaries

from vertexpulse.errors import TissueError, check_integer, check_number

__all__ = ["rasterise", "displacement_field", "boundary_noise", "skeleton_image"]


def _check_labels(labels) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise TissueError(f"labels must be a 2-D image (H, W), got shape {labels.shape}")
    if labels.dtype.kind not in "iub":
        raise TissueError(f"labels must be integers, got dtype {labels.dtype}")
    return labels


def rasterise(positions, cells, shape, *, pixel_size=1.0, origin=(0.0, 0.0)) -> np.ndarray:
    """Draw the cells as a label image: each pixel gets ``cell index + 1`` of the polygon that
    contains its centre, 0 outside every cell.

    Parameters
    ----------
    positions : array_like, shape (V, 2)
        Vertex positions (x, y), physical units.
    cells : sequence of C vertex cycles
        Each a sequence of at least 3 vertex ids. Where polygons overlap, the later cell wins.
    shape : tuple of int, (H, W)
        Image size in pixels.
    pixel_size : float, optional
        Side ``s`` of a pixel, physical units (> 0).
    origin : tuple of float, (ox, oy), optional
        Physical position of the corner of pixel (0, 0) (see the module docstring).

    Returns
    -------
    ndarray of int32, shape (H, W)
        Labels 1..C, 0 for background.

    Raises
    ------
    TissueError
        Positions not (V, 2) or not finite, a cell with fewer than 3 or out-of-range vertices.
    ParameterError
        ``shape`` not two positive integers, ``pixel_size`` not > 0, ``origin`` not two finite
        numbers.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise TissueError(f"positions must have shape (V, 2), got {positions.shape}")
    if len(shape) != 2:
        raise TissueError(f"shape must be (H, W), got {shape!r}")
    for k, n in enumerate(shape):
        check_integer(f"shape[{k}]", n, "positive")
    check_number("pixel_size", pixel_size, "positive")
    if len(origin) != 2:
        raise TissueError(f"origin must be (ox, oy), got {origin!r}")
    for k, o in enumerate(origin):
        check_number(f"origin[{k}]", o)
    height, width = int(shape[0]), int(shape[1])
    out = np.zeros((height, width), dtype=np.int32)
    s = float(pixel_size)
    for c, cycle in enumerate(cells):
        cycle = np.asarray(cycle)
        if cycle.ndim != 1 or cycle.size < 3 or cycle.dtype.kind not in "iu":
            raise TissueError(f"cell {c} must be a cycle of at least 3 integer vertex ids, got "
                              f"{cycle.tolist()!r}")
        if cycle.min() < 0 or cycle.max() >= len(positions):
            raise TissueError(f"cell {c} names a vertex outside 0..{len(positions) - 1}: "
                              f"{cycle.tolist()}")
        xy = positions[cycle]
        if not np.all(np.isfinite(xy)):
            raise TissueError(f"cell {c} has a vertex with a non-finite position")
        # skimage fills pixels whose integer (r, c) lies inside; our centres are at +1/2
        rows = (xy[:, 1] - origin[1]) / s - 0.5
        cols = (xy[:, 0] - origin[0]) / s - 0.5
        rr, cc = draw_polygon(rows, cols, shape=(height, width))
        out[rr, cc] = c + 1
    return out


def displacement_field(shape, *, amplitude=1.0, correlation=3.0, seed=None) -> np.ndarray:
    """A smooth Gaussian random displacement field, the one :func:`boundary_noise` applies.

    Each component is white noise smoothed by a Gaussian of standard deviation
    ``correlation`` pixels (:func:`scipy.ndimage.gaussian_filter`, reflecting edges), then
    shifted to mean 0 and scaled to standard deviation ``amplitude`` pixels over the image.

    Parameters
    ----------
    shape : tuple of int, (H, W)
        Image size.
    amplitude : float, optional
        Standard deviation of each component, pixels (>= 0).
    correlation : float, optional
        Correlation length (the smoothing Gaussian's standard deviation), pixels (>= 0; 0
        gives uncorrelated noise).
    seed : int or numpy.random.Generator or None, optional
        Random seed; the same seed gives the same field.

    Returns
    -------
    ndarray of float, shape (2, H, W)
        Row and column displacements, pixels.

    Raises
    ------
    ParameterError
        A negative amplitude or correlation, a shape that is not two positive integers.
    """
    check_number("amplitude", amplitude, "nonnegative")
    check_number("correlation", correlation, "nonnegative")
    for k, n in enumerate(shape):
        check_integer(f"shape[{k}]", n, "positive")
    rng = np.random.default_rng(seed)
    field = rng.standard_normal((2, int(shape[0]), int(shape[1])))
    if correlation > 0:
        field = np.stack([ndimage.gaussian_filter(f, sigma=float(correlation), mode="reflect")
                          for f in field])
    for f in field:
        f -= f.mean()
        std = f.std()
        f *= (amplitude / std) if std > 0 else 0.0
    return field


def boundary_noise(labels, *, amplitude=1.0, correlation=3.0, seed=None) -> np.ndarray:
    """Perturb the cell boundaries of a label image like a segmentation error would.

    The image is resampled with nearest-neighbour lookup (:func:`scipy.ndimage.map_coordinates`,
    ``order=0``, edges repeated) at ``(r, c) + d(r, c)``, ``d`` the field of
    :func:`displacement_field`. Boundaries move by about ``amplitude`` pixels, bending over
    ``correlation`` pixels; no new label appears. With ``amplitude`` well above
    ``correlation`` cells fray into islands.

    Parameters
    ----------
    labels : array_like of int, shape (H, W)
        Label image.
    amplitude : float, optional
        Standard deviation of each displacement component, pixels (>= 0); 0 returns a copy.
    correlation : float, optional
        Correlation length of the displacement, pixels (>= 0).
    seed : int or numpy.random.Generator or None, optional
        Random seed; the same seed gives the same image.

    Returns
    -------
    ndarray, shape (H, W)
        The perturbed labels, same dtype as ``labels``.

    Raises
    ------
    TissueError
        ``labels`` not a 2-D integer image.
    ParameterError
        A negative amplitude or correlation.
    """
    labels = _check_labels(labels)
    check_number("amplitude", amplitude, "nonnegative")
    check_number("correlation", correlation, "nonnegative")
    if amplitude == 0 or labels.size == 0:
        return labels.copy()
    field = displacement_field(labels.shape, amplitude=amplitude, correlation=correlation,
                               seed=seed)
    grid = np.indices(labels.shape, dtype=float)
    source = labels.astype(np.int64) if labels.dtype.kind == "b" else labels
    out = ndimage.map_coordinates(source, grid + field, order=0, mode="nearest")
    return out.astype(labels.dtype, copy=False)


def skeleton_image(labels, *, white=True) -> np.ndarray:
    """The one-pixel boundaries between different labels (cell and cell, cell and background),
    as Tissue Analyzer draws them.

    :func:`skimage.segmentation.find_boundaries` (``mode="inner"``: the pixels of each region
    that touch another label) marks a band one pixel wide along the background and two pixels
    wide between cells; :func:`skimage.morphology.skeletonize` thins it to one pixel, keeping
    every cell enclosed (lines are 8-connected, so the cells between them are 4-connected
    regions). Lines are not drawn along the image edge.

    Parameters
    ----------
    labels : array_like of int, shape (H, W)
        Label image (0 = background).
    white : bool, optional
        True: lines 255 on 0; False: lines 0 on 255.

    Returns
    -------
    ndarray of uint8, shape (H, W)

    Raises
    ------
    TissueError
        ``labels`` not a 2-D integer image.
    """
    labels = _check_labels(labels)
    band = find_boundaries(labels, connectivity=1, mode="inner")
    lines = skeletonize(band)
    out = np.where(lines, 255, 0).astype(np.uint8)
    return out if white else 255 - out
