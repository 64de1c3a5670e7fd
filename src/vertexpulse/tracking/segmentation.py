"""A segmented movie (label images or boundary skeletons) turned into a tracked vertex-model tissue.

Arrays in, arrays out: the images are read elsewhere (:mod:`vertexpulse.io`); this module never
touches a file and never prints. Bad input raises :class:`~vertexpulse.errors.TissueError` whose
message names the frame (``"frame 3: ..."``) and, where there is one, the label; the caller
prefixes the file name.

The steps and the rule each one uses
------------------------------------
1. **Boundary skeletons to labels** (:func:`labels_from_skeleton`, for Tissue Analyzer / EpySeg
   output: one-pixel-wide cell boundaries, white on black or black on white).

   * *Polarity*: with ``boundary="auto"`` the boundary class is the minority class: nonzero
     pixels are the boundary when they are fewer than the zero pixels over the whole stack (a
     tie counts as white boundaries); ``"white"`` / ``"black"`` force it.
   * *Cells* are the 4-connected regions of non-boundary pixels
     (``skimage.measure.label(..., connectivity=1)``), each frame labelled on its own (labels
     are **not** tracked across frames: :func:`match_labels` does that by overlap).
   * *Outside rule*: a region that touches at least 3 of the 4 image sides is the region outside
     the tissue and becomes background 0. (A tissue that fills the image has no such region; an
     outside that touches only 2 sides, e.g. one image corner, is taken for a cell.)
   * Regions smaller than ``min_area`` pixels (default 4) are boundary noise and are dropped.
   * Every cell grows into the boundary pixels (``skimage.segmentation.expand_labels``, distance
     2) so that neighbouring cells touch (a pixel as far from two cells goes to either, as
     ``expand_labels`` decides). The outside grows the same 2 px as a temporary label, so that the
     cells do not grow out of the tissue, and takes the boundary pixels as near to it as to a
     cell (ties go to the outside: the tissue's outer boundary line is not part of the border
     cells); then it is set back to 0. Pixels still unclaimed (a gap wider than 4 px) go to the
     nearest region.

2. **Persistent labels** (:func:`match_labels`).

   * ``"labels"``: the segmentation already tracked the cells; label ids are kept.
   * ``"overlap"``: frame k+1's labels are renamed to frame k's (already renamed) ones by maximum
     pixel overlap, one to one (``scipy.optimize.linear_sum_assignment`` maximising the total
     overlap, solved on each connected group of overlapping cells). A pair of the assignment is
     accepted only when its overlap is **more than half of the smaller cell's area**:
     ``overlap > 0.5 * min(area_k, area_k+1)`` (not an IoU: a cell of frame k+1 that lies mostly
     inside a larger cell of frame k is that cell). A cell of frame k+1 left without an accepted
     partner gets a new id, one more than the largest id used so far.
   * ``"auto"``: ``"labels"`` if, for every pair of consecutive frames, at least 90 % of the cells
     of frame k+1 overlap most (among the cells of frame k, background not counted) with the
     cell of frame k that has the same label; else ``"overlap"``.

3. **Cleaning** (:func:`segment_movie`). Only cells present with at least ``min_area`` pixels in
   *every* frame are kept; the others become background in all frames and are listed in
   :attr:`SegmentedMovie.dropped` (``"absent from frames [4, 5]"``; runs of 3 or more frames
   are written ``[0-11]``; ``" (fewer than 4 pixels)"`` is added when the cell has some pixels
   there). Every frame is then padded with one pixel of background, so the image edge is
   background.

4. **Vertices** are junctions on the pixel lattice. Pixel (r, c) covers ``x in [c, c+1)``,
   ``y in [r, r+1)`` (x = column, y = row, pixel units); the lattice points are the pixel corners.
   At each lattice point the 2 x 2 pixels around it are looked at, background counting as one
   region (cell id -1):

   * 3 distinct regions: a three-fold junction of that triple;
   * 4 distinct regions (top-left a, top-right b, bottom-left c, bottom-right d): a four-fold
     junction, split into two three-fold vertices joined by a short edge. Split rule: if the
     previous frame has a vertex whose triple is one of the split "a-d neighbours" (a, b, d),
     (a, c, d), that split is reused; else if it has one of the split "b-c neighbours"
     (a, b, c), (b, c, d), that one; else a and d (top-left and bottom-right) become neighbours.
     Placement: the two vertices lie 0.25 px from the corner, on the diagonal towards the
     centres of the two pixels that do *not* become neighbours (a-d split: (a, b, d) towards b,
     (a, c, d) towards c; b-c split: (a, b, c) towards a, (b, c, d) towards d), so they are 0.5
     px apart and every cell outline stays simple. :attr:`SegmentedMovie.fourfold` counts them.
   * Cluster rule: lattice junction points with the same triple that are connected through
     steps of at most 2 px are one vertex, placed at the mean of the cluster's points (sub-pixel).
   * Repeated-triple rule: if a triple still forms two or more separate clusters in one frame
     (two cells sharing two boundary pieces with the same third cell), only one is kept: the one
     nearest the vertex's last known position in earlier frames, else the one whose first point
     comes first in raster (row, then column) order. Two vertices never share an id in a frame.

5. **Vertex identity** is the triple of cell ids: the same triple in two frames is the same
   vertex. Ids are given in order of first appearance: frame 0's vertices in sorted-triple order,
   then each frame's new triples in sorted order.

6. **Cell cycles.** A cell's vertices at a frame are those whose triple holds the cell. They are
   ordered along the cell's outline: the longest contour of the cell mask at level 0.5
   (``skimage.measure.find_contours``) is traced, every vertex is projected onto it, and the
   vertices are sorted by the arc length of their projection; the cycle is oriented with positive
   shoelace area in (x, y). A cell with fewer than 3 vertices in some frame (e.g. a cell at an
   image corner touching only the background and one neighbour) is dropped (background in all
   frames, listed in ``dropped`` as ``"fewer than 3 vertices in frame 2"``) and the junctions are
   recomputed, until no cell is dropped.

7. **T1s in the data.** The neighbour pairs of a frame are the pairs of cells of its vertex
   triples. Between frames k-1 and k, a lost pair (a, b) and a gained pair (c, d) form one row
   of :attr:`SegmentedMovie.t1` when the vertices (a, b, c) and (a, b, d) vanished and (a, c, d)
   and (b, c, d) appeared; rows with background among a, b, c, d are not recorded.

8. **Border cells**: a cell is a border cell when one of its vertices has background (-1) in
   its triple in some frame (after the padding, that is also every cell touching the image edge).

Cell ids are 0..C-1 in increasing label order; positions are returned in the unpadded image's
pixel coordinates. Pixel areas are pixel counts; pixel perimeters are
``skimage.measure.regionprops(...).perimeter_crofton`` (Crofton formula, 4 directions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, find_objects
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from skimage.measure import find_contours, label as sk_label, regionprops
from skimage.segmentation import expand_labels

from vertexpulse.errors import TissueError
from vertexpulse.tracking.tissue import DATA_T1_DTYPE

__all__ = ["labels_from_skeleton", "match_labels", "SegmentedMovie", "segment_movie",
           "T1_DTYPE"]

#: One row of ``SegmentedMovie.t1`` (the tracked tissue's data T1 table).
T1_DTYPE = DATA_T1_DTYPE

#: distance from the corner of each of the two vertices a four-fold junction is split into
FOURFOLD_OFFSET = 0.25
#: lattice junction points of one triple closer than this (px) belong to one vertex
CLUSTER_DISTANCE = 2.0
#: fraction of a frame's cells that must keep their label for ``rule="auto"`` to say "labels"
AUTO_FRACTION = 0.9
#: label ids below this are counted and looked up through a table (``np.bincount``, 32 MiB at
#: most) instead of sorting every pixel; larger ids (a few movies number cells by hash) sort
LOOKUP_LABELS = 1 << 22
#: distance (px) the cells grow into the boundary pixels of a skeleton
SKELETON_EXPAND = 2

_INT32_MAX = np.iinfo(np.int32).max


# --------------------------------------------------------------------------------------------
# skeletons
# --------------------------------------------------------------------------------------------

def labels_from_skeleton(images, *, boundary="auto", min_area=4):
    """Label images from one-pixel-wide boundary skeletons, each frame labelled on its own.

    Parameters
    ----------
    images : array_like, shape (F, H, W)
        Boundary skeletons (any dtype): boundaries are either the nonzero pixels (white on black)
        or the zero pixels (black on white).
    boundary : {"auto", "white", "black"}
        Which class is the boundary; ``"auto"`` takes the class with fewer pixels over the whole
        stack (nonzero on a tie).
    min_area : int
        Regions of fewer pixels are dropped as boundary noise (default 4).

    Returns
    -------
    labels : ndarray of int32, shape (F, H, W)
        Cells 1..n in each frame (not tracked across frames), 0 = outside the tissue: the
        regions touching at least 3 of the 4 image sides. Cells are grown by 2 px into the
        boundary pixels so that neighbours touch.

    Raises
    ------
    TissueError
        ``images`` is not 3-D, ``boundary`` or ``min_area`` is invalid.
    """
    images = np.asarray(images)
    if images.ndim != 3:
        raise TissueError(f"skeleton images must be a 3-D array (frames, rows, columns), "
                          f"got shape {images.shape}")
    if boundary not in ("auto", "white", "black"):
        raise TissueError(f"boundary must be 'auto', 'white' or 'black', got {boundary!r}")
    min_area = _check_min_area(min_area)
    white = images != 0
    if boundary == "auto":
        n_white = int(np.count_nonzero(white))
        boundary = "white" if n_white <= white.size - n_white else "black"
    is_boundary = white if boundary == "white" else ~white
    out = np.zeros(images.shape, dtype=np.int32)
    for f in range(images.shape[0]):
        out[f] = _skeleton_frame(~is_boundary[f], min_area)
    return out


def _skeleton_frame(inside, min_area):
    """Labels (H, W) of one frame from its non-boundary mask (H, W)."""
    lab = sk_label(inside, connectivity=1).astype(np.int64)
    n = int(lab.max())
    if n == 0:
        return np.zeros(lab.shape, dtype=np.int32)
    ids = np.arange(n + 1)
    sides = np.zeros(n + 1, dtype=np.int64)
    for edge in (lab[0, :], lab[-1, :], lab[:, 0], lab[:, -1]):
        touched = np.zeros(n + 1, dtype=bool)
        touched[edge] = True
        sides += touched
    outside = (sides >= 3) & (ids > 0)
    area = np.bincount(lab.ravel(), minlength=n + 1)
    small = (area < min_area) & ~outside
    # new numbering: cells 1..m, the dropped regions and the outside 0
    keep = (ids > 0) & ~outside & ~small
    new = np.zeros(n + 1, dtype=np.int64)
    m = int(np.count_nonzero(keep))
    new[keep] = np.arange(1, m + 1)
    cells = new[lab]
    grown = expand_labels(cells, distance=SKELETON_EXPAND)
    out_mask = outside[lab]
    if out_mask.any():
        # the outside grows too (as a temporary label), and wins ties with the cells
        d_out = distance_transform_edt(~out_mask)
        d_cell = distance_transform_edt(cells == 0) if m else np.full(cells.shape, np.inf)
        out_mask |= (cells == 0) & (d_out <= SKELETON_EXPAND) & (d_out <= d_cell)
        grown[out_mask] = m + 1
    if np.any(grown == 0) and grown.max() > 0:
        grown = expand_labels(grown, distance=float(sum(grown.shape)))
    grown[grown == m + 1] = 0
    return grown.astype(np.int32)


# --------------------------------------------------------------------------------------------
# matching
# --------------------------------------------------------------------------------------------

def _overlaps(prev, cur):
    """Overlaps of the cells of two label frames (H, W).

    Returns the sorted cell labels of ``prev`` (P,) and ``cur`` (Q,), the overlapping pairs as
    index arrays into them (n,) with their pixel counts (n,), and the cell areas (P,), (Q,).
    """
    pu, pa = np.unique(prev[prev > 0], return_counts=True)
    cu, ca = np.unique(cur[cur > 0], return_counts=True)
    both = (prev > 0) & (cur > 0)
    code = np.searchsorted(pu, prev[both]) * max(len(cu), 1) + np.searchsorted(cu, cur[both])
    code, count = np.unique(code, return_counts=True)
    q = max(len(cu), 1)
    return pu, cu, code // q, code % q, count, pa, ca


def _keeps_labels(prev, cur):
    """True when at least 90 % of the cells of ``cur`` overlap most with the same label in
    ``prev``."""
    pu, cu, pi, ci, count, _, _ = _overlaps(prev, cur)
    if len(cu) == 0:
        return True
    order = np.lexsort((-count, ci))          # per cur cell, its largest overlap first
    first = order[np.r_[True, ci[order][1:] != ci[order][:-1]]] if len(order) else order
    same = np.count_nonzero(pu[pi[first]] == cu[ci[first]])
    return same >= AUTO_FRACTION * len(cu)


def _assign(pu, cu, pi, ci, count, pa, ca):
    """Accepted one-to-one matches (index arrays into ``pu``, ``cu``) of maximum total overlap.

    ``linear_sum_assignment`` is solved on each connected component of the overlap graph (a
    cell of ``prev`` and one of ``cur`` joined when they overlap).
    """
    n_p, n_c = len(pu), len(cu)
    if len(count) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    graph = coo_matrix((np.ones(len(pi)), (pi, n_p + ci)), shape=(n_p + n_c, n_p + n_c))
    _, comp = connected_components(graph, directed=False)
    pair_comp = comp[pi]
    order = np.argsort(pair_comp, kind="stable")
    bounds = np.flatnonzero(np.r_[True, pair_comp[order][1:] != pair_comp[order][:-1], True])
    rows, cols, overlap = [], [], []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        sel = order[lo:hi]
        if hi - lo == 1:
            r, c, n = pi[sel], ci[sel], count[sel]
        else:
            ru, rinv = np.unique(pi[sel], return_inverse=True)
            cuu, cinv = np.unique(ci[sel], return_inverse=True)
            block = np.zeros((len(ru), len(cuu)), dtype=np.int64)
            block[rinv, cinv] = count[sel]
            r, c = linear_sum_assignment(block, maximize=True)
            n = block[r, c]
            r, c = ru[r], cuu[c]
        rows.append(r)
        cols.append(c)
        overlap.append(n)
    rows, cols, overlap = np.concatenate(rows), np.concatenate(cols), np.concatenate(overlap)
    ok = overlap > 0.5 * np.minimum(pa[rows], ca[cols])
    return rows[ok], cols[ok]


def match_labels(labels, *, rule="auto"):
    """Make label ids persistent over the frames of a label movie.

    Parameters
    ----------
    labels : array_like of int, shape (F, H, W)
        Label images, 0 = background.
    rule : {"auto", "labels", "overlap"}
        ``"labels"`` keeps the ids (the segmentation tracked them); ``"overlap"`` renames frame
        k+1's cells to frame k's by maximum one-to-one pixel overlap, accepting a pair only when
        the overlap is more than half of the smaller cell's area (unmatched cells get new ids,
        never used before); ``"auto"`` picks ``"labels"`` when, in every pair of consecutive
        frames, at least 90 % of the cells of frame k+1 overlap most with the same label in
        frame k, else ``"overlap"``.

    Returns
    -------
    matched : ndarray of int64, shape (F, H, W)
        The renamed labels (frame 0's ids are kept).
    rule : str
        The rule used, ``"labels"`` or ``"overlap"``.

    Raises
    ------
    TissueError
        ``labels`` is not 3-D or ``rule`` is not one of the three.
    """
    labels = np.asarray(labels)
    if labels.ndim != 3:
        raise TissueError(f"labels must be a 3-D array (frames, rows, columns), "
                          f"got shape {labels.shape}")
    if rule not in ("auto", "labels", "overlap"):
        raise TissueError(f"rule must be 'auto', 'labels' or 'overlap', got {rule!r}")
    labels = labels.astype(np.int64, copy=False)
    if rule == "auto":
        rule = "labels"
        for k in range(labels.shape[0] - 1):
            if not _keeps_labels(labels[k], labels[k + 1]):
                rule = "overlap"
                break
    if rule == "labels":
        return labels.copy(), "labels"
    out = np.zeros_like(labels)
    out[0] = labels[0]
    next_id = int(labels[0].max()) + 1 if labels[0].size else 1
    for k in range(labels.shape[0] - 1):
        pu, cu, pi, ci, count, pa, ca = _overlaps(out[k], labels[k + 1])
        rows, cols = _assign(pu, cu, pi, ci, count, pa, ca)
        rename = np.zeros(len(cu), dtype=np.int64)
        matched = np.zeros(len(cu), dtype=bool)
        rename[cols] = pu[rows]
        matched[cols] = True
        n_new = int(np.count_nonzero(~matched))
        rename[~matched] = np.arange(next_id, next_id + n_new)
        next_id += n_new
        cur = labels[k + 1]
        frame = np.zeros_like(cur)
        inside = cur > 0
        frame[inside] = rename[np.searchsorted(cu, cur[inside])]
        out[k + 1] = frame
    return out, "overlap"


# --------------------------------------------------------------------------------------------
# the movie
# --------------------------------------------------------------------------------------------

@dataclass(eq=False)
class SegmentedMovie:
    """A segmented movie as a vertex-model tissue per frame, cell and vertex ids persistent.

    Attributes
    ----------
    labels : ndarray of int32, shape (F, H, W)
        Persistent labels after matching and cleaning, 0 = background.
    cell_labels : ndarray of int64, shape (C,)
        The label value of cell id k (ids 0..C-1 in increasing label order).
    vertex_cells : ndarray of int64, shape (V, 3)
        The sorted cell ids each vertex joins; -1 = background.
    positions : ndarray of float, shape (F, V, 2)
        Vertex positions (x = column, y = row, pixel units of the unpadded image); NaN where the
        vertex does not exist in that frame.
    frame_cells : list of F lists of C int64 arrays
        Each cell's vertex cycle at each frame, positive shoelace area in (x, y).
    border : ndarray of bool, shape (C,)
        The cell has a vertex with background in some frame (touches background or the edge).
    pixel_area : ndarray of float, shape (F, C)
        Pixel counts.
    pixel_perimeter : ndarray of float, shape (F, C)
        ``regionprops`` ``perimeter_crofton``, pixels.
    t1 : structured ndarray, shape (T,), dtype :data:`T1_DTYPE`
        One row per T1 seen in the data between ``frame - 1`` and ``frame``.
    dropped : dict
        Label -> why the cell was made background. The label is the one after matching (the
        input label when ids were kept, ``matching == "labels"``).
    matching : str
        The matching rule used, ``"labels"`` or ``"overlap"``.
    fourfold : int
        Four-fold junctions split into two vertices, all frames together.
    """

    labels: np.ndarray
    cell_labels: np.ndarray
    vertex_cells: np.ndarray
    positions: np.ndarray
    frame_cells: list
    border: np.ndarray
    pixel_area: np.ndarray
    pixel_perimeter: np.ndarray
    t1: np.ndarray
    dropped: dict
    matching: str
    fourfold: int


def _check_min_area(min_area):
    if isinstance(min_area, (bool, np.bool_)) or not isinstance(min_area, (int, np.integer)) \
            or min_area < 1:
        raise TissueError(f"min_area must be an integer >= 1, got {min_area!r}")
    return int(min_area)


def _validated_stack(labels):
    """The (F, H, W) int64 stack of ``labels`` (a 3-D array or a list of 2-D arrays)."""
    if isinstance(labels, (list, tuple)):
        frames = [np.asarray(x) for x in labels]
        if not frames:
            raise TissueError("labels: no frame")
        for k, x in enumerate(frames):
            if x.ndim != 2:
                raise TissueError(f"frame {k}: a label frame must be 2-D, got shape {x.shape}")
        for k, x in enumerate(frames):
            if x.shape != frames[0].shape:
                raise TissueError(f"frame {k}: shape {x.shape} differs from frame 0's "
                                  f"{frames[0].shape}")
        dtypes = [x.dtype for x in frames]
    else:
        arr = np.asarray(labels)
        if arr.ndim != 3:
            raise TissueError(f"labels must be a 3-D array (frames, rows, columns), "
                              f"got shape {arr.shape}")
        if arr.shape[0] == 0:
            raise TissueError("labels: no frame")
        frames = list(arr)
        dtypes = [arr.dtype] * len(frames)
    for k, dt in enumerate(dtypes):
        if dt == np.bool_ or not np.issubdtype(dt, np.integer):
            raise TissueError(f"frame {k}: labels must be integers, got {dt}")
    for k, x in enumerate(frames):
        if x.size == 0:
            raise TissueError(f"frame {k}: no cell (the frame is empty, shape {x.shape})")
        lo, hi = int(x.min()), int(x.max())
        if lo < 0:
            raise TissueError(f"frame {k}: negative label {lo} (0 = background, cells > 0)")
        if hi > _INT32_MAX:
            raise TissueError(f"frame {k}: label {hi} exceeds the int32 range the tracks "
                              f"file stores labels in ({_INT32_MAX}); renumber the labels "
                              "consistently over the movie (e.g. with numpy.unique(..., "
                              "return_inverse=True) over all frames)")
        cells = x[x > 0]                  # (no sort of every pixel: one frame is 36 M of them)
        if len(cells) == 0:
            raise TissueError(f"frame {k}: no cell (every pixel is background 0)")
        if (cells == cells[0]).all():
            raise TissueError(f"frame {k}: only one cell (label {int(cells[0])}); a tissue "
                              f"needs at least two")
    return np.stack([x.astype(np.int64) for x in frames])


def _frame_list(frames):
    """``[0-11, 18, 19]``: the sorted frames, runs of 3 or more written first-last."""
    frames = [int(f) for f in frames]
    parts, i = [], 0
    while i < len(frames):
        j = i
        while j + 1 < len(frames) and frames[j + 1] == frames[j] + 1:
            j += 1
        if j - i >= 2:
            parts.append(f"{frames[i]}-{frames[j]}")
        else:
            parts.extend(str(f) for f in frames[i:j + 1])
        i = j + 1
    return "[" + ", ".join(parts) + "]"


def _keys(triples, base):
    """Integer keys (n,) of sorted triples (n, 3) of ids >= -1; their order is the triples'."""
    t = np.asarray(triples, dtype=np.int64) + 1
    return (t[:, 0] * base + t[:, 1]) * base + t[:, 2]


def _unkey(keys, base):
    keys = np.asarray(keys, dtype=np.int64)
    t2 = keys % base
    t1 = (keys // base) % base
    t0 = keys // (base * base)
    return np.column_stack([t0, t1, t2]) - 1


def _junctions(region, base, prev_keys, last_pos):
    """The vertices of one padded region image.

    Parameters
    ----------
    region : ndarray of int64, shape (Hp, Wp)
        Cell ids, -1 = background (padded: the outer ring is background).
    base : int
        Key base (number of cells + 1).
    prev_keys : ndarray of int64, shape (P,)
        Triple keys of the previous frame's vertices (empty at frame 0).
    last_pos : dict
        Key -> last known (x, y) position, for the repeated-triple rule.

    Returns
    -------
    keys : ndarray of int64, shape (n,), sorted
    pos : ndarray of float, shape (n, 2), unpadded (x, y)
    n_fourfold : int
    """
    a = region[:-1, :-1]
    b = region[:-1, 1:]
    c = region[1:, :-1]
    d = region[1:, 1:]
    width = a.shape[1]
    # only the windows on a boundary (two or more values) can be junctions: sorting those
    # alone, not every window, is what makes a 6000 x 6000 frame affordable (same windows,
    # same row-major order as sorting all of them)
    ic, jc = np.nonzero((a != b) | (a != c) | (a != d))
    quad = np.stack([a[ic, jc], b[ic, jc], c[ic, jc], d[ic, jc]], axis=-1)
    srt = np.sort(quad, axis=-1)
    distinct = 1 + np.count_nonzero(np.diff(srt, axis=-1), axis=-1)

    # three-fold points: the window (i, j) is the lattice point x = j, y = i (unpadded)
    sel3 = distinct == 3
    i3, j3 = ic[sel3], jc[sel3]
    s = srt[sel3]
    first = np.ones((len(s), 1), dtype=bool)
    tri3 = s[np.concatenate([first, s[:, 1:] != s[:, :-1]], axis=1)].reshape(-1, 3)
    pos3 = np.column_stack([j3, i3]).astype(float)
    rank3 = i3.astype(np.int64) * width + j3

    # four-fold points, split into two vertices
    sel4 = distinct == 4
    i4, j4 = ic[sel4], jc[sel4]
    q = quad[sel4]
    qa, qb, qc, qd = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    abd = np.sort(np.column_stack([qa, qb, qd]), axis=1)
    acd = np.sort(np.column_stack([qa, qc, qd]), axis=1)
    abc = np.sort(np.column_stack([qa, qb, qc]), axis=1)
    bcd = np.sort(np.column_stack([qb, qc, qd]), axis=1)
    had_ad = np.isin(_keys(abd, base), prev_keys) | np.isin(_keys(acd, base), prev_keys)
    had_bc = np.isin(_keys(abc, base), prev_keys) | np.isin(_keys(bcd, base), prev_keys)
    use_bc = ~had_ad & had_bc
    corner = np.column_stack([j4, i4]).astype(float)
    h = FOURFOLD_OFFSET / np.sqrt(2.0)
    # a-d split: (a, b, d) towards b (x+, y-), (a, c, d) towards c (x-, y+)
    # b-c split: (a, b, c) towards a (x-, y-), (b, c, d) towards d (x+, y+)
    tri_1 = np.where(use_bc[:, None], abc, abd)
    tri_2 = np.where(use_bc[:, None], bcd, acd)
    off_1 = np.where(use_bc[:, None], [-h, -h], [h, -h])
    off_2 = np.where(use_bc[:, None], [h, h], [-h, h])
    rank4 = i4.astype(np.int64) * width + j4

    tri = np.concatenate([tri3, tri_1, tri_2]).reshape(-1, 3)
    pos = np.concatenate([pos3, corner + off_1, corner + off_2]).reshape(-1, 2)
    rank = np.concatenate([rank3, rank4, rank4])
    if len(tri) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2)), 0
    key = _keys(tri, base)

    # cluster rule: same triple, connected through steps of at most CLUSTER_DISTANCE
    n = len(key)
    pairs = cKDTree(pos).query_pairs(CLUSTER_DISTANCE + 1e-9, output_type="ndarray")
    if len(pairs):
        pairs = pairs[key[pairs[:, 0]] == key[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs)
                       else (np.zeros(0), (np.zeros(0, int), np.zeros(0, int))), shape=(n, n))
    n_clusters, member = connected_components(graph, directed=False)
    size = np.bincount(member, minlength=n_clusters)
    mean = np.column_stack([np.bincount(member, pos[:, 0], n_clusters),
                            np.bincount(member, pos[:, 1], n_clusters)]) / size[:, None]
    ckey = np.zeros(n_clusters, dtype=np.int64)
    ckey[member] = key
    crank = np.full(n_clusters, np.iinfo(np.int64).max)
    np.minimum.at(crank, member, rank)

    # repeated-triple rule: one cluster per triple
    order = np.lexsort((crank, ckey))
    ckey, mean, crank = ckey[order], mean[order], crank[order]
    starts = np.flatnonzero(np.r_[True, ckey[1:] != ckey[:-1]])
    ends = np.r_[starts[1:], len(ckey)]
    chosen = starts.copy()
    for g in np.flatnonzero(ends - starts > 1):
        lo, hi = starts[g], ends[g]
        last = last_pos.get(int(ckey[lo]))
        if last is not None:
            chosen[g] = lo + int(np.argmin(np.hypot(*(mean[lo:hi] - last).T)))
    n_fourfold = len(i4)
    return ckey[chosen], mean[chosen], n_fourfold


def _cells_of(keys, base, n_cells):
    """Vertex indices of each cell: list of n_cells int arrays (indices into ``keys``)."""
    tri = _unkey(keys, base)
    cells = tri.ravel()
    verts = np.repeat(np.arange(len(keys)), 3)
    ok = cells >= 0
    cells, verts = cells[ok], verts[ok]
    order = np.argsort(cells, kind="stable")
    cells, verts = cells[order], verts[order]
    bounds = np.searchsorted(cells, np.arange(n_cells + 1))
    return [verts[bounds[k]:bounds[k + 1]] for k in range(n_cells)]


def _shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _order_on_outline(mask_crop, origin, pts):
    """Order (n,) of the points ``pts`` (n, 2) along the outline of one cell.

    ``mask_crop`` (h, w) bool is the cell's mask with at least one background pixel around it;
    ``origin`` is the (row, column) of its first pixel in the padded image.
    """
    contours = find_contours(mask_crop.astype(float), 0.5)
    contour = max(contours, key=len)
    # padded index (r, c) is the centre of unpadded pixel (r-1, c-1): x = c - 0.5, y = r - 0.5
    xy = np.column_stack([contour[:, 1] + origin[1] - 0.5, contour[:, 0] + origin[0] - 0.5])
    seg0, seg1 = xy[:-1], xy[1:]
    vec = seg1 - seg0
    length = np.hypot(vec[:, 0], vec[:, 1])
    start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    rel = pts[:, None, :] - seg0[None, :, :]
    l2 = np.where(length > 0, length ** 2, 1.0)
    t = np.clip(np.einsum("nsk,sk->ns", rel, vec) / l2, 0.0, 1.0)
    foot = seg0[None] + t[..., None] * vec[None]
    dist = np.hypot(*(pts[:, None, :] - foot).transpose(2, 0, 1))
    best = np.argmin(dist, axis=1)
    arc = start[best] + t[np.arange(len(pts)), best] * length[best]
    return np.lexsort((np.arange(len(pts)), arc))


def _all_junctions(regions, base):
    """Vertices of every frame: lists of keys (n_f,) and positions (n_f, 2), and the four-fold
    count."""
    keys, pos = [], []
    prev = np.zeros(0, dtype=np.int64)
    last_pos = {}
    fourfold = 0
    for region in regions:
        k, p, n4 = _junctions(region, base, prev, last_pos)
        keys.append(k)
        pos.append(p)
        fourfold += n4
        last_pos.update(zip(k.tolist(), p))
        prev = k
    return keys, pos, fourfold


def segment_movie(labels, *, match="auto", min_area=4):
    """A tracked vertex-model tissue from a segmented movie.

    Parameters
    ----------
    labels : array_like of int, shape (F, H, W), or list of F arrays of shape (H, W)
        Label images, 0 = background, cells > 0 (F may be 1).
    match : {"auto", "labels", "overlap"}
        How label ids are made persistent (:func:`match_labels`).
    min_area : int
        A cell needs at least this many pixels in every frame to be kept (default 4).

    Returns
    -------
    SegmentedMovie
        Cells (C) and vertices (V) with persistent ids; see the module docstring for the rules.

    Raises
    ------
    TissueError
        Not 3-D, frames of different shapes, not integers, negative labels, a frame with no
        cell or with one cell only (the message names the frame); no cell left after cleaning.
    """
    stack = _validated_stack(labels)
    if match not in ("auto", "labels", "overlap"):
        raise TissueError(f"match must be 'auto', 'labels' or 'overlap', got {match!r}")
    min_area = _check_min_area(min_area)
    matched, rule = match_labels(stack, rule=match)
    n_frames, height, width = matched.shape

    # presence: at least min_area pixels in every frame
    dropped = {}
    top = int(matched.max()) if matched.size else 0
    lut_ok = top < LOOKUP_LABELS          # small label ids: counts and lookups by table
    if lut_ok:
        counts = np.stack([np.bincount(matched[f].ravel(), minlength=top + 1)
                           for f in range(n_frames)])
        all_labels = np.flatnonzero(counts[:, 1:].any(axis=0)) + 1
        area = counts[:, all_labels]
    else:
        all_labels = np.unique(matched[matched > 0])
        area = np.zeros((n_frames, len(all_labels)), dtype=np.int64)
        for f in range(n_frames):
            u, cnt = np.unique(matched[f][matched[f] > 0], return_counts=True)
            area[f, np.searchsorted(all_labels, u)] = cnt
    present = area >= min_area
    for j in np.flatnonzero(~present.all(axis=0)):
        missing = np.flatnonzero(~present[:, j])
        reason = f"absent from frames {_frame_list(missing)}"
        if np.any(area[missing, j] > 0):
            reason += f" (fewer than {min_area} pixels)"
        dropped[int(all_labels[j])] = reason
    kept = all_labels[present.all(axis=0)]

    padded = np.pad(matched, ((0, 0), (1, 1), (1, 1)))
    while True:
        # a cell may have fewer than 3 vertices only because the cells dropped before made
        # its neighbours background: say so
        knock_on = ("" if not dropped else " (with labels " + ", ".join(
            str(int(k)) for k in sorted(dropped)) + " dropped before)")
        if len(kept) == 0:
            raise TissueError("no cell is left: no cell is present in every frame with at "
                              "least 3 vertices (" + "; ".join(
                                  f"label {k}: {v}" for k, v in list(dropped.items())[:5])
                              + ("; ..." if len(dropped) > 5 else "") + ")")
        if lut_ok:                        # label -> kept index (-1: background, dropped)
            lut = np.full(top + 1, -1, dtype=np.int64)
            lut[kept] = np.arange(len(kept))
            regions = lut[padded]
        else:
            regions = np.full(padded.shape, -1, dtype=np.int64)
            inside = padded > 0
            idx = np.searchsorted(kept, padded[inside])
            idx_c = np.minimum(idx, len(kept) - 1)
            hit = kept[idx_c] == padded[inside]
            regions[inside] = np.where(hit, idx_c, -1)
        base = len(kept) + 1
        keys, pos, fourfold = _all_junctions(regions, base)
        counts = np.zeros((n_frames, len(kept)), dtype=np.int64)
        for f in range(n_frames):
            tri = _unkey(keys[f], base).ravel()
            counts[f] = np.bincount(tri[tri >= 0], minlength=len(kept))
        bad = np.flatnonzero((counts < 3).any(axis=0))
        if len(bad) == 0:
            break
        for j in bad:
            f = int(np.flatnonzero(counts[:, j] < 3)[0])
            dropped[int(kept[j])] = f"fewer than 3 vertices in frame {f}{knock_on}"
        kept = np.delete(kept, bad)

    n_cells = len(kept)
    # vertex ids in order of first appearance (sorted keys within a frame)
    ids = {}
    for k in keys:
        for key in k.tolist():
            if key not in ids:
                ids[key] = len(ids)
    all_keys = np.fromiter(ids.keys(), dtype=np.int64, count=len(ids))
    vertex_cells = _unkey(all_keys, base)
    n_vertices = len(all_keys)
    positions = np.full((n_frames, n_vertices, 2), np.nan)
    vids = []
    for f in range(n_frames):
        v = np.fromiter((ids[x] for x in keys[f].tolist()), dtype=np.int64, count=len(keys[f]))
        vids.append(v)
        positions[f, v] = pos[f]

    # cycles
    frame_cells = []
    for f in range(n_frames):
        members = _cells_of(keys[f], base, n_cells)
        slices = _object_slices(regions[f], n_cells)
        cycles = []
        for c in range(n_cells):
            verts = vids[f][members[c]]
            rs, cs = slices[c]
            crop = regions[f][rs.start - 1:rs.stop + 1, cs.start - 1:cs.stop + 1] == c
            order = _order_on_outline(crop, (rs.start - 1, cs.start - 1), positions[f, verts])
            cyc = verts[order]
            if _shoelace(positions[f, cyc]) < 0:
                cyc = cyc[::-1].copy()
            cycles.append(cyc.astype(np.int64))
        frame_cells.append(cycles)

    border = np.zeros(n_cells, dtype=bool)
    bg_vertices = vertex_cells[vertex_cells[:, 0] == -1]
    border[bg_vertices[:, 1:].ravel()] = True

    # pixel measures on the cleaned labels
    cleaned = np.where(regions >= 0, kept[np.maximum(regions, 0)], 0)
    pixel_area = np.zeros((n_frames, n_cells))
    pixel_perimeter = np.zeros((n_frames, n_cells))
    for f in range(n_frames):
        for prop in regionprops((regions[f] + 1).astype(np.int32)):
            pixel_area[f, prop.label - 1] = prop.area
            pixel_perimeter[f, prop.label - 1] = prop.perimeter_crofton

    t1 = _t1_rows(keys, base, ids)
    return SegmentedMovie(
        labels=cleaned[:, 1:-1, 1:-1].astype(np.int32),
        cell_labels=kept.astype(np.int64),
        vertex_cells=vertex_cells,
        positions=positions,
        frame_cells=frame_cells,
        border=border,
        pixel_area=pixel_area,
        pixel_perimeter=pixel_perimeter,
        t1=t1,
        dropped=dropped,
        matching=rule,
        fourfold=int(fourfold),
    )


def _object_slices(region, n_cells):
    """(row slice, column slice) of each cell's bounding box in a padded region image."""
    return find_objects((region + 1).astype(np.int32), max_label=n_cells)


def _pairs(tri):
    """Set of the neighbour pairs of a (n, 3) triple array."""
    out = set()
    for a, b, c in tri.tolist():
        out.update(((a, b), (a, c), (b, c)))
    return out


def _t1_rows(keys, base, ids):
    """Structured (T,) array of the T1s between consecutive frames."""
    rows = []
    for f in range(1, len(keys)):
        t_old = {tuple(t) for t in _unkey(keys[f - 1], base).tolist()}
        t_new = {tuple(t) for t in _unkey(keys[f], base).tolist()}
        vanished, appeared = t_old - t_new, t_new - t_old
        if not vanished or not appeared:
            continue
        p_old, p_new = _pairs(np.array(sorted(t_old))), _pairs(np.array(sorted(t_new)))
        lost, gained = sorted(p_old - p_new), sorted(p_new - p_old)
        for a, b in lost:
            for c, d in gained:
                if len({a, b, c, d}) < 4 or min(a, b, c, d) < 0:
                    continue
                v_lost = [tuple(sorted(x)) for x in ((a, b, c), (a, b, d))]
                v_gained = [tuple(sorted(x)) for x in ((a, c, d), (b, c, d))]
                if all(v in vanished for v in v_lost) and all(v in appeared for v in v_gained):
                    rows.append((f, (a, b), (c, d),
                                 tuple(ids[int(_keys([v], base)[0])] for v in v_lost),
                                 tuple(ids[int(_keys([v], base)[0])] for v in v_gained)))
    return np.array(rows, dtype=T1_DTYPE)
