"""Hard-disk fluids and periodic Voronoi tessellations: the irregular tissue.

The irregular tissue of the model note (section "Tissues") is the periodic Voronoi tessellation of
the centres of an equilibrated hard-disk fluid at area fraction ``phi = 0.71``:

1. :func:`hard_disk_centres` places ``N`` disks at random in the periodic box, grows their common
   diameter by Monte Carlo until the target ``sigma = sqrt(4 phi Lx Ly / (N pi))`` is reached
   (never creating an overlap), then equilibrates at fixed ``phi``;
2. :func:`periodic_voronoi_polygons` builds the Voronoi tessellation of the centres and their
   3 x 3 periodic images and returns the central regions as counter-clockwise polygons;
3. :func:`vertexpulse.tissue.builders.voronoi_tissue` merges the wrapped duplicate corners into
vertices
   (:func:`~vertexpulse.tissue.builders.from_polygons`) and validates the tissue.

Everything random is drawn from one explicit ``numpy.random.Generator``, so a seed reproduces the
tissue exactly.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial import Voronoi, cKDTree

__all__ = ["disk_diameter", "hard_disk_centres", "periodic_voronoi_polygons",
           "min_pair_distance", "monte_carlo_move_seconds"]

#: Area fraction of the close-packed triangular lattice of disks, ``pi / (2 sqrt 3)``.
PHI_CLOSE_PACKED = np.pi / (2.0 * np.sqrt(3.0))

#: Acceptance window of the adaptive step size.
_ACCEPT_LO, _ACCEPT_HI = 0.40, 0.50
_STEP_FACTOR = 1.1
#: Growth sweeps after which an unreached test diameter is lowered halfway to the current one.
_GROWTH_STALL = 3
#: Directed push passes after every growth sweep.
_PUSH_PASSES = 4
#: Range of the soft repulsion that steers the pushes, in units of the test diameter.
_PUSH_RANGE = 1.2
#: Weight of the soft neighbours in the push direction.
_PUSH_SOFT = 0.3


def _as_box(box) -> np.ndarray:
    b = np.asarray(box, dtype=float)
    if b.shape != (2,) or not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise ValueError(f"box must be two positive finite lengths (Lx, Ly), got {box!r}")
    return b


def disk_diameter(n: int, box, phi: float = 0.71) -> float:
    """Diameter of ``n`` equal disks covering the area fraction ``phi`` of the box.

    Parameters
    ----------
    n : int
        Number of disks.
    box : (float, float)
        Periodic box ``(Lx, Ly)``.
    phi : float
        Area fraction ``n pi sigma^2 / (4 Lx Ly)``.

    Returns
    -------
    float
        ``sigma = sqrt(4 phi Lx Ly / (n pi))``; about 1.5325 for the paper's boxes (48 cells in
        ``6 sqrt(3) x 12``, 494 cells in ``19 sqrt(3) x 39``, model note "Tissues").
    """
    b = _as_box(box)
    return float(np.sqrt(4.0 * phi * b[0] * b[1] / (n * np.pi)))


def _wrap(x: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Wrap positions of shape (..., 2) into ``[0, L)`` (never returning exactly ``L``)."""
    w = np.mod(x, box)
    w[w >= box] = 0.0           # np.mod(-tiny, L) rounds to L
    return w


def min_pair_distance(points, box) -> float:
    """Smallest minimum-image distance between two of the points.

    Parameters
    ----------
    points : array_like of shape (n, 2)
        Positions (any image).
    box : (float, float)
        Periodic box ``(Lx, Ly)``.

    Returns
    -------
    float
        ``min_{i<j} |r_ij|`` with ``r_ij`` the minimum image; ``inf`` for fewer than two points.
    """
    b = _as_box(box)
    p = _wrap(np.asarray(points, dtype=float), b)
    if len(p) < 2:
        return float("inf")
    dist, idx = cKDTree(p, boxsize=b).query(p, k=2)
    # recompute the nearest-neighbour distances with the same minimum-image arithmetic as the
    # Monte Carlo acceptance test, so that "no overlap" means the same thing everywhere
    d = p[idx[:, 1]] - p
    d -= b * np.round(d / b)
    return float(np.sqrt(np.min(np.einsum("ij,ij->i", d, d))))


#: The compiled moves (:mod:`vertexpulse.tissue._disk_kernels`), looked up once per process: a
#: list holding the module, or None where numba is missing or fails or ``VERTEXPULSE_KERNELS=numpy``
#: (the variable of :data:`vertexpulse.physics.energy.KERNELS_ENV`) chose the numpy path.
_KERNELS: list = []


def _compiled():
    """The compiled move kernels module, or None (the numpy path: the same centres)."""
    if not _KERNELS:
        mod = None
        if os.environ.get("VERTEXPULSE_KERNELS", "").strip().lower() != "numpy":
            try:
                from vertexpulse.tissue import _disk_kernels as mod
                _warm_up(mod)           # compiles (or loads the disk cache) here, not mid-run
            except Exception:           # noqa: BLE001 - numba missing or broken: numpy path
                mod = None
        _KERNELS.append(mod)
    return _KERNELS[0]


#: Seconds one Monte Carlo move at fixed ``phi`` takes, by path: the numpy moves (494 cells x 1000
#: sweeps in 3.2 s on the earlier rounds' machine) and the compiled ones (0.6 us a move on 5 000
#: disks on this round's slower machine, against 4.9 us for numpy; ``benchmarks/bench_voronoi.py``).
MOVE_SECONDS = {"numpy": 6.5e-6, "numba": 0.6e-6}


def monte_carlo_move_seconds() -> float:
    """Seconds a Monte Carlo move takes on the path a build in this process will take
    (:data:`MOVE_SECONDS`): the compiled moves where numba is installed and
    ``VERTEXPULSE_KERNELS`` is not ``numpy``. A cheap check (numba is not imported), for the
    estimates said before a long build; the build itself falls back to numpy if numba fails."""
    import importlib.util
    if os.environ.get("VERTEXPULSE_KERNELS", "").strip().lower() == "numpy" or \
            importlib.util.find_spec("numba") is None:
        return MOVE_SECONDS["numpy"]
    return MOVE_SECONDS["numba"]


def _warm_up(mod) -> None:
    """One move of one disk in a 2 x 2 grid through the compiled kernels."""
    grid = _Grid(np.array([4.0, 4.0]), 2.0)
    pos = np.array([[0.5, 0.5]])
    cell = grid.cell_of(pos)
    table, _ = mod.members(cell, grid.n_cells)
    mod.try_moves(pos, cell, table, np.array([0]), np.array([[0.1, 0.1]]), 1.0, True, grid.box,
                  grid.width, grid.dims, grid.neighbours)


class _Grid:
    """Cell list on a ``nx x ny`` grid of the periodic box, with a 2 x 2 checkerboard.

    Each grid dimension is 1 or even, so that the four sub-lattices ``(i % 2, j % 2) == (a, b)``
    are periodic; two distinct grid cells of the same sub-lattice are separated by at least one
    full grid cell along some direction.
    """

    def __init__(self, box: np.ndarray, min_width: float):
        dims = []
        for length in box:
            k = int(np.floor(length / min_width))
            k = k - k % 2 if k >= 2 else 1
            dims.append(k)
        self.box = box
        self.dims = np.array(dims)
        self.width = box / self.dims
        nx, ny = dims
        self.n_cells = nx * ny
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        # 3 x 3 neighbourhood of every grid cell (duplicates when a dimension has < 3 cells)
        nbr = [((ii + di) % nx) * ny + (jj + dj) % ny for di in (-1, 0, 1) for dj in (-1, 0, 1)]
        self.neighbours = np.stack(nbr, axis=1)                          # (n_cells, 9)
        self.sublattices = [np.flatnonzero((ii % 2 == a) & (jj % 2 == b))
                            for a in range(min(nx, 2)) for b in range(min(ny, 2))]
        self.sublattice_of = np.empty(self.n_cells, dtype=np.int64)
        for k, cells in enumerate(self.sublattices):
            self.sublattice_of[cells] = k

    def cell_of(self, p: np.ndarray) -> np.ndarray:
        """Grid cell of wrapped positions of shape (m, 2), shape (m,)."""
        ij = np.minimum((p / self.width).astype(np.int64), self.dims - 1)
        return ij[:, 0] * self.dims[1] + ij[:, 1]

    def members(self, cell: np.ndarray):
        """Padded member table (n_cells, max_occupancy) filled with -1, and counts (n_cells,)."""
        kern = _compiled()
        if kern is not None:
            return kern.members(cell, self.n_cells)
        counts = np.bincount(cell, minlength=self.n_cells)
        order = np.argsort(cell, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        sc = cell[order]
        rank = np.arange(len(cell)) - starts[sc]
        table = np.full((self.n_cells, max(int(counts.max()), 1)), -1, dtype=np.int64)
        table[sc, rank] = order
        return table, counts


def _try_moves(pos, cell, grid, table, pick, disp, sigma, monotone):
    """Trial-move the disks ``pick`` (shape (m,)) by ``disp`` (shape (m, 2)) at once.

    The disks must lie in distinct grid cells of one sub-lattice and ``|disp|`` must not exceed
    ``(w - sigma_target) / 2`` on either coordinate, so that the moves cannot interact. A move is
    accepted when, for every other disk, the new distance is at least ``sigma`` or (``monotone``)
    at least the old distance. ``pos`` and ``cell`` are updated in place; returns the number
    accepted.
    """
    if len(pick) == 0:                  # an empty sub-lattice (a grid of few cells)
        return 0
    kern = _compiled()
    if kern is not None:
        return int(kern.try_moves(pos, cell, table, pick, disp, float(sigma), bool(monotone),
                                  grid.box, grid.width, grid.dims, grid.neighbours))
    box = grid.box
    old = pos[pick]
    new = _wrap(old + disp, box)
    new_cell = grid.cell_of(new)
    cand = table[grid.neighbours[new_cell]].reshape(len(pick), -1)     # (m, 9 * occupancy)
    valid = (cand >= 0) & (cand != pick[:, None])
    other = pos[cand]
    d = other - new[:, None, :]
    d -= box * np.round(d / box)
    d2 = np.einsum("mkj,mkj->mk", d, d)
    ok_pair = d2 >= sigma * sigma
    if monotone:
        e = other - old[:, None, :]
        e -= box * np.round(e / box)
        ok_pair |= d2 >= np.einsum("mkj,mkj->mk", e, e)
    ok = np.all(ok_pair | ~valid, axis=1)
    moved = pick[ok]
    pos[moved] = new[ok]
    cell[moved] = new_cell[ok]
    return int(ok.sum())


def _sweep(pos, cell, grid, rng, sigma, step, n_trials, monotone):
    """Run checkerboard Monte Carlo until at least ``n_trials`` single-disk trials are done.

    Parameters
    ----------
    pos : ndarray of shape (n, 2)
        Wrapped positions, updated in place.
    cell : ndarray of int, shape (n,)
        Grid cell of every disk, updated in place.
    grid : _Grid
    rng : numpy.random.Generator
    sigma : float
        Hard-core diameter of the test.
    step : float
        Half-width of the uniform trial displacement on each coordinate.
    n_trials : int
        Number of trial moves to attempt (the last checkerboard pass may overshoot).
    monotone : bool
        Growth rule: a pair closer than ``sigma`` may not get closer (instead of being
        forbidden).

    Returns
    -------
    trials, accepted : int
    """
    trials = accepted = 0
    n_sub = len(grid.sublattices)
    while trials < n_trials:
        table, counts = grid.members(cell)
        act = grid.sublattices[int(rng.integers(n_sub))]
        act = act[counts[act] > 0]
        k = np.minimum((rng.random(len(act)) * counts[act]).astype(np.int64), counts[act] - 1)
        pick = table[act, k]
        disp = rng.uniform(-step, step, size=(len(pick), 2))
        accepted += _try_moves(pos, cell, grid, table, pick, disp, sigma, monotone)
        trials += len(pick)
    return trials, accepted


def _close_pairs(pos, box, s):
    """Pairs closer than ``s``: indices (p,), (p,), separation vectors i - j (p, 2), distances."""
    pairs = cKDTree(pos, boxsize=box).query_pairs(s, output_type="ndarray")
    if len(pairs) == 0:
        return None
    i, j = pairs[:, 0], pairs[:, 1]
    r = pos[i] - pos[j]
    r -= box * np.round(r / box)
    d = np.sqrt(np.einsum("pj,pj->p", r, r))
    keep = d < s
    return i[keep], j[keep], r[keep], d[keep]


def _push_passes(pos, cell, grid, rng, s_test, step_max, n_passes):
    """Directed growth moves: push the disks of pairs closer than ``s_test`` apart.

    Parameters
    ----------
    pos : ndarray of shape (n, 2)
        Wrapped positions, updated in place.
    cell : ndarray of int, shape (n,)
        Grid cell of every disk, updated in place.
    grid : _Grid
    rng : numpy.random.Generator
    s_test : float
        Test diameter of the growth (monotone rule, see :func:`_try_moves`).
    step_max : float
        Largest displacement allowed by the grid.
    n_passes : int
        Number of passes.

    Notes
    -----
    A disk of a pair closer than ``s_test`` is *flagged*, with deficit ``D_i = max_j (s_test -
    d_ij)``. Its push direction is the sum of the unit vectors ``u_ij`` (from ``j`` to ``i``)
    over its neighbours closer than ``r_c = 1.2 s_test``, weighted ``1 + deficit / s_test``
    for pairs below ``s_test`` and ``0.3 (r_c - d) / r_c`` for the others (it steers clear of
    neighbours just above ``s_test``). The direction is turned by a random angle ``theta`` in
    ``(-pi/3, pi/3)`` and the length is ``U(1.05, 2) D_i / cos(theta)``, capped at
    ``step_max``. On odd passes the neighbours (within ``r_c``) of flagged disks are pushed as
    well, by the deficit of their flagged neighbour, to make room. One random candidate per grid
    cell of a sub-lattice moves at once under the monotone rule, so no overlap is ever created.
    Each pass recomputes the pairs and visits the sub-lattices in random order.
    """
    box = grid.box
    n = len(pos)
    r_c = _PUSH_RANGE * s_test
    for k_pass in range(n_passes):
        shell = k_pass % 2 == 1
        close = _close_pairs(pos, box, r_c)
        if close is None:
            return
        i, j, r, d = close
        hard = d < s_test
        if not hard.any():
            return
        u = r / np.maximum(d, 1e-300)[:, None]
        # hard pairs steer (weight 1 + deficit / s_test), soft neighbours only nudge
        w = np.where(hard, 1.0 + (s_test - d) / s_test, _PUSH_SOFT * (r_c - d) / r_c)
        f = w[:, None] * u
        force = np.zeros((n, 2))
        np.add.at(force, i, f)
        np.add.at(force, j, -f)
        deficit = np.zeros(n)
        np.maximum.at(deficit, i[hard], s_test - d[hard])
        np.maximum.at(deficit, j[hard], s_test - d[hard])
        # shell: neighbours (within r_c) of flagged disks make room by the flagged deficit
        fi, fj = deficit[i] > 0, deficit[j] > 0
        room = np.zeros(n)
        np.maximum.at(room, j[fi & ~fj], deficit[i[fi & ~fj]])
        np.maximum.at(room, i[fj & ~fi], deficit[j[fj & ~fi]])
        if shell:
            need = np.where(deficit > 0, deficit, room)
        else:
            need = deficit
        flagged = np.flatnonzero(need > 0)
        ang = np.arctan2(force[flagged, 1], force[flagged, 0])
        turn = rng.uniform(-np.pi / 3, np.pi / 3, flagged.size)
        ang += turn
        length = need[flagged] * rng.uniform(1.05, 2.0, flagged.size) / np.cos(turn)
        length = np.minimum(step_max, length + 1e-9 * s_test)
        push = np.zeros((n, 2))
        push[flagged] = length[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        fl_sub = grid.sublattice_of[cell[flagged]]
        for sub in rng.permutation(len(grid.sublattices)):
            fl = flagged[fl_sub == sub]
            if fl.size == 0:
                continue
            fl = fl[rng.permutation(fl.size)]               # one random flagged disk per cell
            _, first = np.unique(cell[fl], return_index=True)
            pick = fl[first]
            table, _ = grid.members(cell)
            _try_moves(pos, cell, grid, table, pick, push[pick], s_test, monotone=True)


def _adapt(step, acceptance, step_max):
    if acceptance > _ACCEPT_HI:
        step = min(step * _STEP_FACTOR, step_max)
    elif acceptance < _ACCEPT_LO:
        step = step / _STEP_FACTOR
    return step


def hard_disk_centres(n: int, box, phi: float = 0.71, rng=None, sweeps: int = 1000,
                      max_step: float | None = None, *, max_growth_sweeps: int = 20000,
                      return_info: bool = False):
    """Centres of an equilibrated fluid of ``n`` hard disks in a periodic box.

    Parameters
    ----------
    n : int
        Number of disks (``n >= 1``).
    box : (float, float)
        Periodic box ``(Lx, Ly)``.
    phi : float
        Area fraction, ``0 < phi < pi / (2 sqrt 3)``; the disk diameter is
        ``sigma = sqrt(4 phi Lx Ly / (n pi))`` (:func:`disk_diameter`).
    rng : numpy.random.Generator, int or None
        Source of all randomness (an int is a seed; None draws a fresh unpredictable seed).
    sweeps : int
        Monte Carlo sweeps at fixed ``phi`` after the growth phase; one sweep is ``n``
        single-disk trial moves.
    max_step : float, optional
        Smallest allowed bound on the trial displacement (half-width on each coordinate);
        default ``0.1 sigma``. It sets the checkerboard grid (cells at least
        ``sigma + 2 max_step`` wide); the actual bound is ``(w - sigma) / 2 >= max_step`` with
        ``w`` the narrowest grid cell.
    max_growth_sweeps : int
        Give up growing the diameter after this many sweeps.
    return_info : bool
        Also return a dict with ``sigma`` (target diameter), ``min_distance`` (smallest pair
        distance of the result), ``growth_sweeps``, ``acceptance`` (over the fixed-``phi``
        sweeps) and ``step`` (final step size).

    Returns
    -------
    centres : ndarray of shape (n, 2)
        Disk centres wrapped into ``[0, Lx) x [0, Ly)``; no two closer than ``sigma``
        (minimum image).
    info : dict
        Only with ``return_info``.

    Raises
    ------
    ValueError
        Bad arguments, a box shorter than ``2 sigma`` (the minimum image would miss contacts),
        or a growth that does not reach ``phi`` within ``max_growth_sweeps`` sweeps.

    Notes
    -----
    Model note, section "Tissues": start from random positions, grow the diameter during Monte
    Carlo until it is reached, equilibrate at fixed ``phi`` for at least 10^3 sweeps.

    *Moves.* A trial move displaces one disk by ``U(-d, d)`` on each coordinate. Moves are
    vectorised with a checkerboard cell list: the box is cut into ``nx x ny`` grid cells of
    width ``w >= sigma + 2 max_step`` with ``nx``, ``ny`` even (or 1); a random one of the four
    sub-lattices ``(i mod 2, j mod 2)`` is chosen and one random disk of every non-empty grid cell
    of it is moved at once. Two disks moved together are separated by a whole grid cell, so after
    their moves they are still ``>= w - 2 d >= sigma`` apart: the simultaneous moves cannot
    interact, and each is accepted or rejected against the (unmoved) disks of the 3 x 3 grid cells
    around its new position. Distances use the minimum image.

    *Growth.* The current diameter ``s`` is at every moment the smallest pair distance (so the
    disks never overlap), and it never decreases. Each growth sweep runs the moves with a *test*
    diameter ``s_t`` (``s <= s_t <= sigma``) and the monotone rule "for every other disk, the new
    distance is at least ``s_t`` or at least the old distance": pairs at or above ``s_t`` stay
    there, pairs below it only separate. The sweep is followed by directed *push passes*
    (:func:`_push_passes`): every disk of a pair below ``s_t`` is pushed away from its partners,
    in alternate passes together with its neighbours, under the same rule. Then
    ``s = min(sigma, smallest pair distance)``. The test diameter starts at ``sigma``; when ``s``
    reaches it, it is set back to ``sigma``; when ``s`` has not reached it after 3 sweeps, it is
    lowered halfway towards ``s``. The growth stops when ``s == sigma``: the achieved diameter
    is exactly the target. Starting from uniform random positions (``s`` tiny), this takes of
    the order of 50 sweeps for 48 disks and 100-300 sweeps for 494 disks at ``phi = 0.71``.

    *Equilibration.* ``sweeps`` sweeps of ordinary hard-disk Metropolis moves at ``sigma``
    (a move is accepted iff it creates no overlap). The step size starts at the largest allowed
    value and after every sweep (growth and equilibration) is multiplied or divided by 1.1 when
    the acceptance leaves the 40-50 % window; it never exceeds ``(w - sigma) / 2``.

    All random numbers come from ``rng`` and the algorithm is deterministic otherwise, so a
    seed reproduces the centres bit for bit. The cost is ``O(n)`` per sweep. The moves run
    compiled where numba imports (:mod:`vertexpulse.tissue._disk_kernels`: the same centres bit
    for bit; ``VERTEXPULSE_KERNELS=numpy`` chooses the numpy path): the 494-disk fluid (growth
    plus 1000 sweeps) takes 2.2 s against 6.2 s, 40 disks 1.3 s against 2.9 s, on a slow 2-core
    machine (``benchmarks/bench_voronoi.py``).
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    n = int(n)
    b = _as_box(box)
    if not 0.0 < phi < PHI_CLOSE_PACKED:
        raise ValueError(f"phi must lie in (0, {PHI_CLOSE_PACKED:.6f}) (close packing), got {phi}")
    if int(sweeps) != sweeps or sweeps < 0:
        raise ValueError(f"sweeps must be a non-negative integer, got {sweeps!r}")
    sigma = disk_diameter(n, b, phi)
    if b.min() < 2.0 * sigma:
        raise ValueError(f"box {tuple(b)} is shorter than two disk diameters (sigma = {sigma:.4g}) "
                         "in some direction; use more disks or a larger box")
    if max_step is None:
        max_step = 0.1 * sigma
    if not (np.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be positive, got {max_step!r}")
    rng = np.random.default_rng(rng)

    grid = _Grid(b, sigma + 2.0 * max_step)
    multi = grid.dims >= 2
    step_max = float(max_step)
    if multi.any():                 # use all the room the grid leaves
        step_max = max(step_max, float(np.min((grid.width[multi] - sigma) / 2.0)))
    else:
        step_max = float(max(step_max, b.min() / 2))
    pos = _wrap(rng.random((n, 2)) * b, b)
    cell = grid.cell_of(pos)
    step = step_max

    # -- growth ---------------------------------------------------------------------------
    s = min(sigma, min_pair_distance(pos, b))
    s_test = sigma
    growth = stalled = 0
    while s < sigma:
        if growth >= max_growth_sweeps:
            raise ValueError(
                f"hard-disk growth reached phi = {phi * (s / sigma) ** 2:.4f} of {phi} after "
                f"{growth} sweeps of {n} disks; lower phi or raise max_growth_sweeps")
        t, a = _sweep(pos, cell, grid, rng, s_test, step, n, monotone=True)
        step = _adapt(step, a / t, step_max)
        _push_passes(pos, cell, grid, rng, s_test, step_max, _PUSH_PASSES)
        growth += 1
        stalled += 1
        s = min(sigma, max(s, min_pair_distance(pos, b)))
        if s >= s_test:                         # reached: aim at the target again
            s_test, stalled = sigma, 0
        elif stalled == _GROWTH_STALL:          # stalled: aim halfway (still above s)
            s_test, stalled = s + 0.5 * (s_test - s), 0

    # -- equilibration at fixed phi -------------------------------------------------------
    tot_t = tot_a = 0
    for _ in range(int(sweeps)):
        t, a = _sweep(pos, cell, grid, rng, sigma, step, n, monotone=False)
        step = _adapt(step, a / t, step_max)
        tot_t += t
        tot_a += a
    pos = _wrap(pos, b)
    if not return_info:
        return pos
    info = {"sigma": sigma, "min_distance": min_pair_distance(pos, b), "growth_sweeps": growth,
            "acceptance": tot_a / tot_t if tot_t else float("nan"), "step": step}
    return pos, info


def periodic_voronoi_polygons(points, box) -> list[np.ndarray]:
    """Periodic Voronoi tessellation of points in a rectangular box.

    Parameters
    ----------
    points : array_like of shape (n, 2)
        Generators (any image; they are wrapped for the construction).
    box : (float, float)
        Periodic box ``(Lx, Ly)``.

    Returns
    -------
    list of ndarray of shape (k_c, 2)
        For every point ``c`` in order, the corners of its Voronoi region, counter-clockwise and
        unwrapped: the region of the copy of the point given, a contiguous convex polygon that
        contains it. Corners of neighbouring regions coincide up to box vectors;
        :func:`~vertexpulse.tissue.builders.from_polygons` merges them into vertices.

    Raises
    ------
    ValueError
        Bad shapes, an unbounded central region, or region areas not summing to ``Lx Ly``
        (relative ``1e-9``), which means the 3 x 3 images were not enough (too few points).

    Notes
    -----
    Model note, section "Tissues": the Voronoi diagram (``scipy.spatial.Voronoi``, Qhull) of the
    wrapped points and their eight images shifted by ``(i Lx, j Ly)``, ``i, j in {-1, 0, 1}``,
    is computed; the regions of the central copies tile the box. Each region's corners are sorted
    by angle about its generator, which lies inside the convex region, so the polygon is
    counter-clockwise; it is then translated by the box vector that takes the wrapped point back
    to the point given.
    """
    b = _as_box(box)
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise ValueError(f"points must have shape (n, 2) with n >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or infinite coordinates")
    n = len(p)
    w = _wrap(p, b)
    shifts = np.array([(0, 0)] + [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)
                                   if (i, j) != (0, 0)], dtype=float)
    images = (w[None, :, :] + shifts[:, None, :] * b).reshape(-1, 2)   # central copies first
    vor = Voronoi(images)
    polys = []
    total = 0.0
    for c in range(n):
        region = vor.regions[vor.point_region[c]]
        if len(region) < 3 or -1 in region:
            raise ValueError(f"Voronoi region of point {c} is unbounded: too few points for "
                             "3 x 3 periodic images")
        q = vor.vertices[region] - w[c]
        q = q[np.argsort(np.arctan2(q[:, 1], q[:, 0]), kind="stable")]
        area = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - q[:, 1] * np.roll(q[:, 0], -1))
        total += area
        polys.append(q + p[c])
    box_area = b[0] * b[1]
    if not abs(total - box_area) <= 1e-9 * box_area:
        raise ValueError(f"periodic Voronoi regions cover {total!r} instead of the box area "
                         f"{box_area!r}: too few points for 3 x 3 periodic images")
    return polys
