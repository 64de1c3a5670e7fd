"""vertexpulse.tracking.raster: a vertex tissue drawn as label images, segmentation-like
boundary noise and the Tissue Analyzer boundary skeleton."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from vertexpulse.errors import ParameterError, TissueError
from vertexpulse.tracking.raster import (
    boundary_noise,
    displacement_field,
    rasterise,
    skeleton_image,
)

SQUARE = np.array([[2.0, 2.0], [12.0, 2.0], [12.0, 12.0], [2.0, 12.0]])


def hexagon(centre, radius) -> np.ndarray:
    """A pointy-top regular hexagon, counter-clockwise, (6, 2)."""
    angles = np.pi / 6 + np.arange(6) * np.pi / 3
    return np.asarray(centre) + radius * np.column_stack([np.cos(angles), np.sin(angles)])


def hex_tissue(radius=12.0, n_rows=5, n_cols=5, margin=8.0):
    """Hexagons tiling a patch: positions (6 C, 2) and cells (C cycles); image shape."""
    width, pitch = np.sqrt(3) * radius, 1.5 * radius
    polygons = []
    for i in range(n_rows):
        for j in range(n_cols):
            centre = (margin + width * (j + 0.5 * (i % 2) + 0.5), margin + radius + pitch * i)
            polygons.append(hexagon(centre, radius))
    positions = np.concatenate(polygons)
    cells = [list(range(6 * k, 6 * k + 6)) for k in range(len(polygons))]
    shape = (int(2 * margin + 2 * radius + pitch * (n_rows - 1)) + 1,
             int(2 * margin + width * (n_cols + 0.5)) + 1)
    return positions, cells, shape


# ----------------------------------------------------------------------------------------------
# rasterise
# ----------------------------------------------------------------------------------------------
def test_square_fills_exactly_its_pixels():
    image = rasterise(SQUARE, [[0, 1, 2, 3]], (16, 16))
    assert image.dtype == np.int32 and image.shape == (16, 16)
    expected = np.zeros((16, 16), np.int32)
    expected[2:12, 2:12] = 1  # pixel c covers x in [c, c + 1): x in [2, 12) is c = 2..11
    np.testing.assert_array_equal(image, expected)


def test_square_at_half_pixel_size():
    image = rasterise(SQUARE, [[0, 1, 2, 3]], (30, 30), pixel_size=0.5)
    expected = np.zeros((30, 30), np.int32)
    expected[4:24, 4:24] = 1
    np.testing.assert_array_equal(image, expected)
    assert (image == 1).sum() == 400


def test_rows_are_y_columns_are_x_and_origin_shifts():
    rect = np.array([[2.0, 1.0], [6.0, 1.0], [6.0, 9.0], [2.0, 9.0]])
    image = rasterise(rect, [[0, 1, 2, 3]], (12, 10))
    rows, cols = np.nonzero(image)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (1, 8, 2, 5)
    shifted = rasterise(rect, [[0, 1, 2, 3]], (12, 10), origin=(1.0, -2.0))
    rows, cols = np.nonzero(shifted)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (3, 10, 1, 4)


def test_hexagon_area_within_two_percent():
    radius = 15.3
    hexa = hexagon((25.1, 24.7), radius)
    image = rasterise(hexa, [list(range(6))], (50, 50))
    true_area = 1.5 * np.sqrt(3) * radius**2
    assert abs((image == 1).sum() - true_area) / true_area < 0.02


def test_tissue_labels_and_shared_edges():
    positions, cells, shape = hex_tissue()
    image = rasterise(positions, cells, shape, pixel_size=1.0)
    assert set(np.unique(image)) == set(range(len(cells) + 1))
    area = 1.5 * np.sqrt(3) * 12.0**2
    counts = np.bincount(image.ravel())[1:]
    assert np.all(np.abs(counts - area) / area < 0.03)


def test_rasterise_refuses_bad_input():
    with pytest.raises(TissueError, match=r"positions must have shape \(V, 2\)"):
        rasterise(np.zeros((4, 3)), [[0, 1, 2]], (5, 5))
    with pytest.raises(TissueError, match="cell 0 names a vertex outside"):
        rasterise(SQUARE, [[0, 1, 7]], (5, 5))
    with pytest.raises(TissueError, match="cell 1 must be a cycle of at least 3"):
        rasterise(SQUARE, [[0, 1, 2], [0, 1]], (5, 5))
    bad = SQUARE.copy()
    bad[2, 0] = np.nan
    with pytest.raises(TissueError, match="cell 0 has a vertex with a non-finite position"):
        rasterise(bad, [[0, 1, 2, 3]], (5, 5))
    with pytest.raises(ParameterError, match="pixel_size must be > 0"):
        rasterise(SQUARE, [[0, 1, 2, 3]], (5, 5), pixel_size=0)


# ----------------------------------------------------------------------------------------------
# boundary_noise
# ----------------------------------------------------------------------------------------------
def test_displacement_field_statistics():
    field = displacement_field((200, 200), amplitude=1.5, correlation=3.0, seed=1)
    assert field.shape == (2, 200, 200)
    np.testing.assert_allclose(field.std(axis=(1, 2)), 1.5)
    mean_shift = np.hypot(*field).mean()  # 1.5 * sqrt(pi / 2) for a Gaussian field
    assert 1.5 / 2 < mean_shift < 2 * 1.5
    # smooth: neighbouring pixels move together
    assert np.corrcoef(field[0, :, :-1].ravel(), field[0, :, 1:].ravel())[0, 1] > 0.8


def test_boundary_noise_moves_a_straight_boundary_by_about_amplitude():
    labels = np.ones((400, 64), np.int32)
    labels[:, 32:] = 2
    amplitude = 2.0
    noisy = boundary_noise(labels, amplitude=amplitude, correlation=4.0, seed=3)
    assert noisy.dtype == labels.dtype
    assert set(np.unique(noisy)) == {1, 2}
    shift = (noisy == 1).sum(axis=1) - 32  # where the boundary now crosses each row
    assert amplitude / 2 < np.abs(shift).mean() < 2 * amplitude


def test_boundary_noise_keeps_cell_areas_and_labels():
    positions, cells, shape = hex_tissue(radius=20.0)  # cells of about 1000 pixels
    labels = rasterise(positions, cells, shape)
    noisy = boundary_noise(labels, amplitude=1.0, correlation=3.0, seed=7)
    assert noisy.shape == labels.shape and noisy.dtype == np.int32
    assert set(np.unique(noisy)) <= set(np.unique(labels))
    before = np.bincount(labels.ravel(), minlength=len(cells) + 1)[1:]
    after = np.bincount(noisy.ravel(), minlength=len(cells) + 1)[1:]
    np.testing.assert_array_less(np.abs(after - before) / before, 0.10)
    assert (noisy != labels).mean() > 0.01  # it did move boundaries


def test_boundary_noise_deterministic_and_zero_amplitude():
    positions, cells, shape = hex_tissue(n_rows=3, n_cols=3)
    labels = rasterise(positions, cells, shape)
    a = boundary_noise(labels, amplitude=1.0, seed=11)
    np.testing.assert_array_equal(a, boundary_noise(labels, amplitude=1.0, seed=11))
    assert not np.array_equal(a, boundary_noise(labels, amplitude=1.0, seed=12))
    copy = boundary_noise(labels, amplitude=0.0, seed=11)
    np.testing.assert_array_equal(copy, labels)
    assert copy is not labels and not np.shares_memory(copy, labels)


def test_boundary_noise_refuses_bad_input():
    with pytest.raises(ParameterError, match="amplitude must be >= 0"):
        boundary_noise(np.zeros((4, 4), int), amplitude=-1)
    with pytest.raises(TissueError, match="labels must be integers"):
        boundary_noise(np.zeros((4, 4)), amplitude=1)
    with pytest.raises(TissueError, match=r"labels must be a 2-D image"):
        skeleton_image(np.zeros((2, 4, 4), int))


# ----------------------------------------------------------------------------------------------
# skeleton_image
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_skeleton_is_one_pixel_wide_and_encloses_every_cell(noise):
    positions, cells, shape = hex_tissue(radius=13.0)
    labels = boundary_noise(rasterise(positions, cells, shape), amplitude=noise, seed=5)
    skeleton = skeleton_image(labels)
    assert skeleton.dtype == np.uint8 and set(np.unique(skeleton)) == {0, 255}
    on = skeleton == 255
    # one pixel wide: no 2x2 block fully on
    assert not np.any(on[:-1, :-1] & on[1:, :-1] & on[:-1, 1:] & on[1:, 1:])
    # the regions between the lines (4-connected): one region per cell, holding nearly all its
    # pixels off the lines (thinning moves a few corner pixels of a boundary to the other side)
    regions, n_regions = ndimage.label(~on)
    main = {}
    for k in np.unique(labels):
        inside = regions[(labels == k) & ~on]
        counts = np.bincount(inside, minlength=n_regions + 1)
        main[k] = int(counts.argmax())
        assert counts[main[k]] >= 0.95 * inside.size, f"cell {k} is split between regions"
    assert len(set(main.values())) == len(main) == len(cells) + 1  # cells and background
    sizes = np.bincount(regions.ravel())
    strays = [r for r in range(1, n_regions + 1) if r not in main.values()]
    assert all(sizes[r] <= 3 for r in strays)  # at most specks stranded by the noise
    # the lines sit on the boundaries: every line pixel touches another label within 1 pixel
    grown = ndimage.maximum_filter(labels, size=3) != ndimage.minimum_filter(labels, size=3)
    assert np.all(grown[on])


def test_skeleton_black_on_white():
    positions, cells, shape = hex_tissue(n_rows=2, n_cols=2)
    labels = rasterise(positions, cells, shape)
    np.testing.assert_array_equal(skeleton_image(labels, white=False),
                                  255 - skeleton_image(labels))
