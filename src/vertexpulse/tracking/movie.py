"""A segmented movie made into a tracked tissue: label images or boundary skeletons in, a
:class:`~vertexpulse.tracking.tissue.TrackedTissue` on the plane out.

The walk, in one pass (each step's rules are in the docstring of the function that does it):

1. the frames are read by :func:`vertexpulse.io.images.read_frames` (TIFF stacks, folders or
   globs of TIFF/PNG, ``.npy``, Cellpose ``_seg.npy``);
2. :func:`detect_kind` tells label images from skeletons (``kind="auto"``);
   skeletons become labels by :func:`~vertexpulse.tracking.segmentation.labels_from_skeleton`;
3. :func:`~vertexpulse.tracking.segmentation.segment_movie` matches the labels over time, finds
   the junctions where three cells meet (vertex ids = the three cells they join), the cells'
   cycles per frame and the T1s seen in the data;
4. :func:`tracks_from_segmentation` scales pixels and frames to physical units and builds the
   tracked tissue: the border cells are the cells that touch the background or the image edge,
   their vertices are prescribed; the measured areas and perimeters are the polygon's (the
   vertex model's measure, what E1/E2 compare), the pixels' kept beside them.
"""

from __future__ import annotations

import re
import warnings

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.tracking.tissue import (
    DATA_T1_DTYPE,
    TrackedTissue,
    frame_areas_perimeters,
    validate_tracks,
)

__all__ = ["import_movie", "tracks_from_segmentation", "detect_kind", "parse_interval",
           "KINDS", "UnitsWarning"]

#: What the frames hold.
KINDS = ("auto", "labels", "skeleton")
#: The shortest frame interval :func:`parse_interval` accepts, in hours (one microsecond).
MIN_FRAME_INTERVAL_H = 1e-6 / 3600

#: Hours per unit of a frame interval.
_UNITS_H = {"h": 1.0, "min": 1 / 60, "s": 1 / 3600}


class UnitsWarning(UserWarning):
    """The pixel size or the frame interval was not given: the tracks are in px or frames."""


def _pixel_size(value) -> float:
    """µm per pixel, positive and finite, else a TissueError."""
    scale = float(value)
    if not (np.isfinite(scale) and scale > 0):
        raise TissueError(f"pixel size {value!r} must be positive and finite")
    return scale


def parse_interval(text) -> float:
    """A frame interval in hours from ``"0.1"`` (hours), ``"0.1h"``, ``"5min"``, ``"30s"``.

    Raises
    ------
    TissueError
        Not a positive finite number with a known unit.
    """
    if isinstance(text, (int, float)):
        value, unit = float(text), "h"
    else:
        m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*([a-zA-Z]*)\s*", str(text))
        if not m:
            raise TissueError(f"frame interval {text!r}: expected a number with an optional "
                              "unit (h, min, s), e.g. 5min")
        try:
            value = float(m.group(1))
        except ValueError:
            raise TissueError(f"frame interval {text!r}: {m.group(1)!r} is not a number") \
                from None
        unit = m.group(2).lower() or "h"
    if unit not in _UNITS_H:
        raise TissueError(f"frame interval {text!r}: unknown unit {unit!r} (h, min, s)")
    hours = value * _UNITS_H[unit]
    if not (np.isfinite(hours) and hours > 0):
        raise TissueError(f"frame interval {text!r} must be positive and finite")
    if hours < MIN_FRAME_INTERVAL_H:
        raise TissueError(f"frame interval {text!r} is {hours:.3g} h, below a microsecond: not "
                          "a movie's frame interval (give it with its unit, e.g. 5min or 30s)")
    return hours


def detect_kind(frames) -> str:
    """``"skeleton"`` if the frames hold two values only, one of them 0 (the boundaries and
    the rest: 0/1, 0/255, booleans), else ``"labels"`` (also for frames of a single value, and
    for two values without a 0: two cells' labels).

    Parameters
    ----------
    frames : sequence of ndarray (H, W)
    """
    values = set()
    for frame in frames:
        u = np.unique(frame)
        values.update(u.tolist())
        if len(values) > 2:
            return "labels"
    # one value everywhere is no boundary drawing: read as labels, whose checks name it (one
    # label filling the image, or no cell)
    return "skeleton" if len(values) == 2 and 0 in values else "labels"


def tracks_from_segmentation(movie, *, pixel_size=None, frame_interval=None, t0=0.0,
                             source="") -> TrackedTissue:
    """The tracked tissue of a :class:`~vertexpulse.tracking.segmentation.SegmentedMovie`.

    Parameters
    ----------
    movie : SegmentedMovie
    pixel_size : float, optional
        µm per pixel; without it the tracks are in pixels (``length_units = "px"``) and a
        :class:`UnitsWarning` says so.
    frame_interval : float, optional
        Hours between frames; without it time counts frames (``time_units = "frame"``), with a
        :class:`UnitsWarning`.
    t0 : float
        Time of the first frame (hours, or frames).
    source : str

    Returns
    -------
    TrackedTissue
        On the plane, x along the image columns and y along the rows (downwards in the
        image), the origin at the top-left corner of the first pixel; cells counter-clockwise
        in (x, y) (clockwise as the image is shown). ``prescribed``: every vertex of a border
        cell; ``areas``/``perimeters``: the polygon's; ``pixel_areas``/``pixel_perimeters``: the
        pixels'; ``data_t1``: the T1s seen; ``attrs``: the import's settings.
    """
    if pixel_size is None:
        warnings.warn("no pixel size given: lengths are in pixels (px); give --pixel-size "
                      "(um per pixel) for physical units", UnitsWarning, stacklevel=2)
        scale, lu = 1.0, "px"
    else:
        scale, lu = _pixel_size(pixel_size), "um"
    if frame_interval is None:
        warnings.warn("no frame interval given: time counts frames; give --frame-interval "
                      "(e.g. 5min) for rates per hour", UnitsWarning, stacklevel=2)
        dt, tu = 1.0, "frame"
    else:
        dt, tu = float(frame_interval), "h"
    n_f = movie.positions.shape[0]
    times = float(t0) + dt * np.arange(n_f)
    positions = np.asarray(movie.positions, dtype=float) * scale
    frame_cells = [[np.asarray(c, dtype=np.int64) for c in fc] for fc in movie.frame_cells]
    border = np.flatnonzero(np.asarray(movie.border, dtype=bool))
    prescribed = (np.unique(np.concatenate([fc[c] for fc in frame_cells for c in border]))
                  if border.size else np.zeros(0, dtype=np.int64))
    areas, perims = frame_areas_perimeters(positions, frame_cells, "plane")
    t1 = np.zeros(len(movie.t1), dtype=DATA_T1_DTYPE)
    for name in DATA_T1_DTYPE.names:
        t1[name] = movie.t1[name]
    attrs = {"import_matching": str(movie.matching),
             "import_pixel_size": float(scale), "import_frame_interval_h":
             float(dt) if tu == "h" else float("nan"),
             "import_fourfold_junctions": int(movie.fourfold),
             "import_dropped_labels": "; ".join(f"{k}: {v}" for k, v in
                                                sorted(movie.dropped.items())),
             "import_cell_labels": np.asarray(movie.cell_labels, dtype=np.int64)}
    return validate_tracks(times, positions, frame_cells[0], prescribed, border_cells=border,
                           areas=areas, perimeters=perims, source=source, space="plane",
                           frame_cells=frame_cells, data_t1=t1, length_units=lu,
                           time_units=tu,
                           pixel_areas=np.asarray(movie.pixel_area, float) * scale ** 2,
                           pixel_perimeters=np.asarray(movie.pixel_perimeter, float) * scale,
                           attrs=attrs)


def import_movie(sources, *, kind="auto", pixel_size=None, frame_interval=None,
                 match="auto", t0=0.0) -> TrackedTissue:
    """Read a segmented movie and make it a tracked tissue (module docstring).

    Parameters
    ----------
    sources : list of str or Path
        What :func:`~vertexpulse.io.images.read_frames` takes: TIFF stacks, image files, folders,
        glob patterns, ``.npy`` / Cellpose ``_seg.npy`` files, in frame order.
    kind : {"auto", "labels", "skeleton"}
    pixel_size : float, optional
        µm per pixel.
    frame_interval : float or str, optional
        Hours, or a string with a unit (:func:`parse_interval`).
    match : {"auto", "labels", "overlap"}
        How label ids are made persistent
        (:func:`~vertexpulse.tracking.segmentation.match_labels`); skeletons are always matched
        by overlap (``"labels"`` is refused for them).
    t0 : float

    Raises
    ------
    TissueError
        Naming the file and frame: unreadable files, frames of different shapes, non-integer
        labels, an empty frame or one with a single cell.
    """
    if kind not in KINDS:
        raise TissueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if frame_interval is not None:
        frame_interval = parse_interval(frame_interval)
    if pixel_size is not None:
        _pixel_size(pixel_size)             # checked before any image is read
    # the image libraries load here, not when the command line starts
    from vertexpulse.io.images import read_frames
    from vertexpulse.tracking.segmentation import labels_from_skeleton, segment_movie

    frames, names = read_frames(sources)
    detected = kind == "auto"
    if detected:
        kind = detect_kind(frames)
    try:
        if kind == "skeleton":
            if match == "labels":
                raise TissueError("match = 'labels' keeps the segmentation's own cell ids, and "
                                  "skeleton frames have none: use 'overlap' or 'auto'")
            for i, frame in enumerate(frames):
                n_values = np.unique(frame).size
                if n_values > 2:
                    raise TissueError(
                        f"{names[i]}: kind = 'skeleton', but the frame holds {n_values} "
                        "different values and a skeleton holds two (boundaries and the rest): "
                        "it looks like a label image; use kind = 'labels' (or 'auto')")
            labels = labels_from_skeleton(np.stack(frames))
            match = "overlap"
        else:
            labels = frames
        movie = segment_movie(labels, match=match)
    except TissueError as err:
        said = (" (read as boundary skeletons: every frame holds the two values 0 and one "
                "other; give kind = 'labels' for label images)"
                if detected and kind == "skeleton" else "")
        raise TissueError(_name_frame(str(err), names) + said) from None
    source = names[0] if len(names) == 1 else f"{names[0]} .. {names[-1]}"
    tracked = tracks_from_segmentation(movie, pixel_size=pixel_size,
                                       frame_interval=frame_interval, t0=t0,
                                       source=f"segmented movie ({kind}): {source}")
    tracked.attrs["import_kind"] = kind
    return tracked


def _name_frame(message: str, names) -> str:
    """Prefix ``"frame K: ..."`` messages with the file the frame came from."""
    m = re.match(r"frame (\d+)", message)
    if m and int(m.group(1)) < len(names):
        return f"{names[int(m.group(1))]}: {message}"
    return message
