"""Compiled checkerboard moves of the hard-disk Monte Carlo (:mod:`vertexpulse.tissue.voronoi`).

The same arithmetic as the numpy path (:func:`~vertexpulse.tissue.voronoi._try_moves` and
:meth:`~vertexpulse.tissue.voronoi._Grid.members`), one disk at a time instead of arrays of a
few disks: the centres are equal bit for bit (``tests/test_voronoi.py``; the shipped centres of
``tests/test_bounds.py`` are regenerated through it). The random numbers stay in numpy, drawn
by the caller in the same order. With a few disks per pass (a tissue of tens of cells: 4-16
grid cells per sub-lattice) the numpy path is ~30 array calls of a few elements, ~300 us a
pass; this runs in a few microseconds.

Importing this module imports numba (and compiles, or loads from numba's disk cache, on the
first call).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _wrap1(x, length):
    """``numpy.mod(x, length)`` (C's fmod, then the sign of ``length``, as numpy does), then
    ``length`` itself mapped to 0, as :func:`~vertexpulse.tissue.voronoi._wrap`."""
    w = np.fmod(x, length)
    if w != 0.0:
        if (length < 0.0) != (w < 0.0):
            w += length
    else:
        w = np.copysign(0.0, length)
    if w >= length:
        w = 0.0
    return w


@njit(cache=True)
def members(cell, n_cells):
    """Padded member table (n_cells, max_occupancy) filled with -1, members in increasing
    index (as the stable argsort of the numpy path), and counts (n_cells,)."""
    counts = np.zeros(n_cells, dtype=np.int64)
    for i in range(cell.shape[0]):
        counts[cell[i]] += 1
    occ = 1
    for c in range(n_cells):
        if counts[c] > occ:
            occ = counts[c]
    table = np.full((n_cells, occ), -1, dtype=np.int64)
    fill = np.zeros(n_cells, dtype=np.int64)
    for i in range(cell.shape[0]):
        c = cell[i]
        table[c, fill[c]] = i
        fill[c] += 1
    return table, counts


@njit(cache=True)
def try_moves(pos, cell, table, pick, disp, sigma, monotone, box, width, dims, neighbours):
    """:func:`~vertexpulse.tissue.voronoi._try_moves`: every move is tested against the
    positions before any of them (the numpy path's arrays), then the accepted ones are applied;
    returns their number."""
    m = pick.shape[0]
    new = np.empty((m, 2))
    new_cell = np.empty(m, dtype=np.int64)
    ok = np.zeros(m, dtype=np.bool_)
    s2 = sigma * sigma
    occ = table.shape[1]
    for a in range(m):
        p = pick[a]
        for k in range(2):
            new[a, k] = _wrap1(pos[p, k] + disp[a, k], box[k])
        i = min(np.int64(new[a, 0] / width[0]), dims[0] - 1)
        j = min(np.int64(new[a, 1] / width[1]), dims[1] - 1)
        c = i * dims[1] + j
        new_cell[a] = c
        good = True
        for q in range(neighbours.shape[1]):
            g = neighbours[c, q]
            for r in range(occ):
                o = table[g, r]
                if o < 0 or o == p:
                    continue
                dx = pos[o, 0] - new[a, 0]
                dx -= box[0] * np.rint(dx / box[0])
                dy = pos[o, 1] - new[a, 1]
                dy -= box[1] * np.rint(dy / box[1])
                d2 = dx * dx + dy * dy
                if d2 >= s2:
                    continue
                if monotone:
                    ex = pos[o, 0] - pos[p, 0]
                    ex -= box[0] * np.rint(ex / box[0])
                    ey = pos[o, 1] - pos[p, 1]
                    ey -= box[1] * np.rint(ey / box[1])
                    if d2 >= ex * ex + ey * ey:
                        continue
                good = False
                break
            if not good:
                break
        ok[a] = good
    n_ok = 0
    for a in range(m):
        if ok[a]:
            p = pick[a]
            pos[p, 0] = new[a, 0]
            pos[p, 1] = new[a, 1]
            cell[p] = new_cell[a]
            n_ok += 1
    return n_ok
