"""Edges of vertexpulse.io the round-trip tests do not reach: a zero box length in a UGRID file,
a file whose ``cell_shifts`` declares its zero padding as ``_FillValue``, and a lock file that
vanishes while it is being locked.

Every file here is written with ``netCDF4`` directly (not with the package's writer), and every
expected value is the array put into the file or the rule written in the docstrings of
:mod:`vertexpulse.io.formats` / :mod:`vertexpulse.io.locks`.
"""

from __future__ import annotations

import errno

import netCDF4
import numpy as np
import pytest

from vertexpulse import io
from vertexpulse.errors import OutputError, TissueError
from vertexpulse.io import lock_path, output_lock
from vertexpulse.io import locks
from vertexpulse.tissue import builders

SQRT3 = np.sqrt(3.0)


def write_periodic_ugrid(path, vertices, cells, shifts, box, *, shift_fill=None):
    """A periodic UGRID mesh written with netCDF4: ``cells`` (list of cycles), ``shifts`` (list
    of (k, 2) integer arrays) padded with 0 to the longest cycle, ``box_size = box``;
    ``shift_fill`` (when given) is declared as the ``_FillValue`` of ``cell_shifts``."""
    kmax = max(len(c) for c in cells)
    cv = np.full((len(cells), kmax), -1, dtype=np.int32)
    sh = np.zeros((len(cells), kmax, 2), dtype=np.int32)
    for i, (c, s) in enumerate(zip(cells, shifts)):
        cv[i, :len(c)] = c
        sh[i, :len(c)] = s
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        nc.createDimension("vertex", len(vertices))
        nc.createDimension("cell", len(cells))
        nc.createDimension("max_cell_vertices", kmax)
        nc.createDimension("spatial", 2)
        mesh = nc.createVariable("mesh", "i4")
        mesh.setncatts({"cf_role": "mesh_topology", "topology_dimension": np.int32(2),
                        "node_coordinates": "node_x node_y",
                        "face_node_connectivity": "cell_vertices",
                        "face_dimension": "cell", "node_dimension": "vertex"})
        v = np.asarray(vertices, dtype=float)
        nc.createVariable("node_x", "f8", ("vertex",))[:] = v[:, 0]
        nc.createVariable("node_y", "f8", ("vertex",))[:] = v[:, 1]
        var = nc.createVariable("cell_vertices", "i4", ("cell", "max_cell_vertices"),
                                fill_value=np.int32(-1))
        var.setncatts({"cf_role": "face_node_connectivity", "start_index": np.int32(0)})
        var.set_auto_mask(False)
        var[:] = cv
        kw = {} if shift_fill is None else {"fill_value": np.int32(shift_fill)}
        var = nc.createVariable("cell_shifts", "i4", ("cell", "max_cell_vertices", "spatial"),
                                **kw)
        var.set_auto_mask(False)
        var[:] = sh
        nc.createVariable("box_size", "f8", ("spatial",))[:] = np.asarray(box, dtype=float)


@pytest.fixture(scope="module")
def lattice():
    """Vertices, cycles, corner shifts and box of the 3 x 4 regular lattice (noise 0): the
    arrays a hand-made file is written from and compared with."""
    t = builders.regular_tissue(3, 4, noise=0.0, seed=0)
    return (t.vertices.copy(), [c.tolist() for c in t.topology.cells()],
            [s.copy() for s in t.topology.cell_shifts()], np.asarray(t.box, dtype=float))


# -- box_size ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("box", [[0.0, 6.0], [3 * SQRT3, 0.0]], ids=["Lx=0", "Ly=0"])
def test_zero_box_length_is_refused_by_name(tmp_path, lattice, box):
    """``box_size`` must be two *positive* lengths (formats.tissue_from_dataset): a zero one is
    refused with that message, naming the file and the variable, not passed on to the space."""
    verts, cells, shifts, _ = lattice
    path = tmp_path / "zero_box.nc"
    write_periodic_ugrid(path, verts, cells, shifts, box)
    with pytest.raises(TissueError, match=r"zero_box\.nc: 'box_size' must be two positive "
                                          r"finite lengths"):
        io.read_tissue_netcdf(path)


def test_hand_made_periodic_file_reads_as_written(tmp_path, lattice):
    """The reference for the next test: the same file without a declared fill reads back the
    arrays written (vertices bit for bit, cycles, shifts, box 3 sqrt(3) x 6)."""
    verts, cells, shifts, box = lattice
    np.testing.assert_allclose(box, [3 * SQRT3, 6.0], rtol=1e-15)
    path = tmp_path / "plain.nc"
    write_periodic_ugrid(path, verts, cells, shifts, box)
    t = io.read_tissue_netcdf(path)
    np.testing.assert_array_equal(t.vertices, verts)
    assert [c.tolist() for c in t.topology.cells()] == cells
    assert [s.tolist() for s in t.topology.cell_shifts()] == [s.tolist() for s in shifts]
    np.testing.assert_array_equal(np.asarray(t.box, dtype=float), box)


def test_cell_shifts_declaring_zero_as_fill_value_keep_their_zero_shifts(tmp_path, lattice):
    """A hand-made file that declares the documented zero padding of ``cell_shifts`` as its
    ``_FillValue`` (a natural thing for a UGRID writer to do) still reads every zero shift as
    the shift 0: the reader takes the file undecoded (``mask_and_scale=False``, see
    :func:`~vertexpulse.io.mesh_dataset`), where a CF-decoding reader would turn every real
    zero shift into a missing value."""
    verts, cells, shifts, box = lattice
    assert any((s == 0).any() for s in shifts) and any((s != 0).any() for s in shifts)
    path = tmp_path / "fill0.nc"
    write_periodic_ugrid(path, verts, cells, shifts, box, shift_fill=0)
    with netCDF4.Dataset(path) as nc:                 # the file does declare it
        assert nc["cell_shifts"].getncattr("_FillValue") == 0
    t = io.read_tissue_netcdf(path)
    assert [s.tolist() for s in t.topology.cell_shifts()] == [s.tolist() for s in shifts]
    assert [c.tolist() for c in t.topology.cells()] == cells
    np.testing.assert_array_equal(t.vertices, verts)


# -- locks --------------------------------------------------------------------------------------------
class _VanishingLock:
    """Stands in for filelock.FileLock: the lock file disappears (another process removed it,
    or its folder went away) and the lock call fails with an OSError, not a timeout."""

    def __init__(self, path, timeout=0, on_acquired=None):
        self.path = path

    def acquire(self):
        import os
        os.unlink(self.path)
        raise FileNotFoundError(errno.ENOENT, "No such file or directory", str(self.path))


def test_lock_file_vanishing_during_the_lock_gives_one_output_error(tmp_path, monkeypatch):
    """output_lock's contract (locks module): a lock that cannot be taken raises OutputError
    "cannot lock ..." and leaves nothing behind that the probe made, even when the lock file
    has already gone (removing an absent file is not a second error)."""
    monkeypatch.setattr(locks, "FileLock", _VanishingLock)
    out = tmp_path / "run.nc"
    with pytest.raises(OutputError, match=r"-o .*run\.nc: cannot lock .*\.run\.nc\.lock"):
        with output_lock(out):
            raise AssertionError("the lock was not taken")
    assert not lock_path(out).exists()
    assert list(tmp_path.iterdir()) == []
