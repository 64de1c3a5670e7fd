"""Own-movie study, part (b) of issue 21: the killifish tracks drawn as label images and
imported back with the movie importer. How faithful is the import?

    python studies/own_movie/killifish_images.py [--data DIR] [--out DIR] [--quick] [--all-frames]

The tracked killifish EVL is read from ``--data`` (default: ``$VERTEXPULSE_KILLIFISH_DATA``, else
``../shared/data/killifish`` next to the repository) and never copied here; the outputs hold
statistics of the comparison only, no measured values.

Method
------
1. *Projection.* Orthographic onto the tangent plane at the patch's mean direction: ``m`` = the
   normalised mean of frame 0's unit vertex directions; ``e1`` = the data's x axis minus its
   ``m`` component, normalised; ``e2 = m x e1``; a vertex at ``p`` goes to
   ``(p . e1, p . e2)`` (the rotation taking ``m`` to +z, then x, y). Seen from outside (+z)
   the cells stay counter-clockwise. Areas shrink by the factor ``cos(angle)`` between the
   surface normal (radial direction) and ``m``; the study reports its range.
   Window: the paper's frames 0..55 (0-11 h) of the 145 in the data.
2. *Rasterising.* :func:`vertexpulse.tracking.raster.rasterise` at 2, 1 and 0.5 um per pixel
   (mean edge ~50 um: 25, 50, 100 px), origin 10 um beyond the bounding box of all the
   window's vertices; labels = cell index + 1. Some border-cell vertices leave the sphere
   (README: radius up to ~740 um; here vertex 1 from frame 4, vertices 2-6 later), and those
   cells' projected polygons fold over the tissue, so the cells are drawn in the order: cells
   with a vertex off the sphere (|r - R| > 1 um) in the window, the other border cells, the
   inner cells (the later wins): every polygon with all its vertices on the sphere is drawn
   exactly. Boundary noise: :func:`~vertexpulse.tracking.raster.boundary_noise` with amplitude
   0 and 1 px, correlation 3 px, seed 2021 + frame.
   Frames used by default (to keep the study near 3 minutes on a shared core): every frame at
   2 and 1 um, every 11th (0, 11, ..., 55) at 0.5 um; ``--all-frames``: all 56 at every size
   (~8 min).
3. *Import.* ``segment_movie(labels, match="labels")`` and
   ``tracks_from_segmentation(movie, pixel_size=s, frame_interval=0.2 x stride)``; imported cell
   ``k`` is original cell ``movie.cell_labels[k] - 1`` (cells in ``movie.dropped`` have none).
4. *Comparison* with the projected tracks, in pixels of each image. A vertex's cell triple is
   the set of cells whose cycles hold it: 108 vertices of three cells (interior junctions), 26
   of two (where two border cells meet the tissue outline: triple (-1, a, b) in the import).
   The imported vertex with the same (mapped) triple is its counterpart. "Clean" at a frame: the
   vertex is on the sphere and none of its cells has a vertex off the sphere at that frame.
   Reported: the position error (median, 95th percentile, max, px) of the clean matches; the
   junctions found with the same triple at every frame used; the imported vertices with no
   original counterpart; cell areas (imported polygon, pixel count) against the projected
   original polygon, relative error median and 95th percentile of |error|, inner and clean
   border cells apart; vertex counts per cell; the T1s the import reports (the tracks have one
   topology, so every one is an artefact) with their cells; the wall time per frame.

Writes ``killifish_images.json`` and ``killifish_images.md`` next to this file (or in ``--out``;
~2.5 min). ``--quick``: 1 um per pixel, frames 0, 11, 22, 33, 44, ``*_quick.*`` in a temporary
folder (or ``--out``), ~10 s.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from vertexpulse.io import artefacts
from vertexpulse.paper import load_killifish
from vertexpulse.tracking.movie import tracks_from_segmentation
from vertexpulse.tracking.raster import boundary_noise, rasterise
from vertexpulse.tracking.segmentation import segment_movie

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DEFAULT_DATA = Path(os.environ.get("VERTEXPULSE_KILLIFISH_DATA")
                    or ROOT.parent / "shared" / "data" / "killifish")

N_FRAMES = 56                      # the paper's window, 0..11 h
FRAME_DT = 0.2                     # h
PIXEL_SIZES = (2.0, 1.0, 0.5)      # um per pixel
STRIDE = {2.0: 1, 1.0: 1, 0.5: 11}
NOISE = (0.0, 1.0)                 # px
CORRELATION = 3.0                  # px
SEED = 2021
MARGIN = 10.0                      # um around the bounding box
ON_SPHERE = 1.0                    # um: |r - R| below this is on the sphere
QUICK = {"sizes": (1.0,), "frames": (0, 11, 22, 33, 44)}


# --------------------------------------------------------------------------------------------
# projection and drawing
# --------------------------------------------------------------------------------------------

def projection_basis(p0):
    """Rows e1, e2, m: ``m`` the mean unit direction of ``p0`` (V, 3)."""
    u = p0 / np.linalg.norm(p0, axis=1)[:, None]
    m = u.mean(axis=0)
    m /= np.linalg.norm(m)
    a = np.array([1.0, 0.0, 0.0])
    if abs(a @ m) > 0.9:
        a = np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ m) * m
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(m, e1), m])


def shoelace(p):
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def stats(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "min": None, "median": None, "p95": None, "max": None}
    return {"n": int(x.size), "min": float(x.min()), "median": float(np.median(x)),
            "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def rel_stats(a, ref):
    rel = np.asarray(a, float) / np.asarray(ref, float) - 1.0
    rel = rel[np.isfinite(rel)]
    if rel.size == 0:
        return {"n": 0, "bias_median": None, "abs_median": None, "abs_p95": None,
                "abs_max": None}
    return {"n": int(rel.size), "bias_median": float(np.median(rel)),
            "abs_median": float(np.median(np.abs(rel))),
            "abs_p95": float(np.percentile(np.abs(rel), 95)), "abs_max": float(np.abs(rel).max())}


# --------------------------------------------------------------------------------------------
# one run: one pixel size, one noise amplitude
# --------------------------------------------------------------------------------------------

def run_one(geo, s, amp, frames):
    xy, cells, order = geo["xy"], geo["cells"], geo["draw_order"]
    lo, hi = geo["lo"], geo["hi"]
    shape = (int(np.ceil((hi[1] - lo[1]) / s)), int(np.ceil((hi[0] - lo[0]) / s)))
    lut = np.zeros(len(cells) + 1, dtype=np.int32)
    lut[1:] = np.asarray(order) + 1              # drawn index -> cell index + 1
    drawn = [cells[c] for c in order]
    t0 = time.perf_counter()
    stack = []
    for f in frames:
        lab = lut[rasterise(xy[f], drawn, shape, pixel_size=s, origin=(lo[0], lo[1]))]
        if amp > 0:
            lab = boundary_noise(lab, amplitude=amp, correlation=CORRELATION, seed=SEED + f)
        stack.append(lab)
    stack = np.stack(stack)
    t_raster = time.perf_counter() - t0
    t0 = time.perf_counter()
    movie = segment_movie(stack, match="labels")
    tracks = tracks_from_segmentation(movie, pixel_size=s,
                                      frame_interval=FRAME_DT * (frames[1] - frames[0])
                                      if len(frames) > 1 else FRAME_DT)
    t_import = time.perf_counter() - t0
    n_pix = np.stack([np.bincount(lab.ravel(), minlength=len(cells) + 1)[1:] for lab in stack])
    del stack

    n_f = len(frames)
    orig_of = np.asarray(movie.cell_labels) - 1                    # imported id -> cell
    vc = np.asarray(movie.vertex_cells)
    tri = np.sort(np.where(vc >= 0, orig_of[np.maximum(vc, 0)], -1), axis=1)
    imp_of = {tuple(t): k for k, t in enumerate(tri.tolist())}
    kept = set(orig_of.tolist())
    off_cell = geo["off_cell"][list(frames)]                      # (n_f, C)
    on_v = geo["on_sphere"][list(frames)]                          # (n_f, V)
    # bad at a frame: a vertex off the sphere there, or dropped by the import (background in
    # every frame); a cell's polygon needs it and its neighbours good (its junctions are theirs)
    dropped_cells = sorted(set(range(len(cells))) - kept)
    bad = off_cell.copy()
    bad[:, dropped_cells] = True
    near_bad = np.stack([bad[:, nb].any(axis=1) for nb in geo["neighbours"]], axis=1)

    out = {"pixel_size_um": s, "noise_px": amp, "frames": list(map(int, frames)),
           "image_shape": list(shape), "px_per_mean_edge": geo["mean_edge"] / s,
           "raster_s_per_frame": t_raster / n_f, "import_s_per_frame": t_import / n_f,
           "matching": movie.matching, "n_cells_imported": int(len(orig_of)),
           "n_vertices_imported": int(len(vc)), "fourfold": int(movie.fourfold),
           "dropped": {str(int(k) - 1): v for k, v in sorted(movie.dropped.items())},
           "dropped_note": "frame numbers in the reasons count this run's frames",
           "dropped_absent_data_frames": {
               str(int(k) - 1): [int(frames[j]) for j in
                                 np.flatnonzero(n_pix[:, int(k) - 1] < 4)]
               for k in sorted(movie.dropped)}}

    # junctions
    for kind, verts in (("interior", geo["interior"]), ("outline", geo["outline"])):
        err_all, err_clean, d_clean = [], [], []
        every, every_clean, n_clean_all, never = 0, 0, 0, 0
        for v in verts:
            key = geo["triple"][v]
            k = imp_of.get(key)
            pos = (np.full((n_f, 2), np.nan) if k is None
                   else np.asarray(movie.positions)[:, k])
            ref = (xy[list(frames), v] - lo) / s
            e = np.linalg.norm(pos - ref, axis=1)
            clean = on_v[:, v] & ~bad[:, [c for c in key if c >= 0]].any(axis=1)
            found = np.isfinite(e)
            err_all.append(e)
            err_clean.append(e[clean])
            d_clean.append((pos - ref)[clean])
            every += bool(found.all())
            never += bool(~found.any())
            if clean.all():
                n_clean_all += 1
                every_clean += bool(found.all())
        out[kind] = {"n": len(verts), "found_every_frame": every, "never_found": never,
                     "clean_every_frame": n_clean_all, "clean_found_every_frame": every_clean,
                     "found_fraction_clean": float(np.mean(np.isfinite(np.concatenate(
                         err_clean)))) if err_clean else None,
                     "error_px_clean": stats(np.concatenate(err_clean)),
                     "error_px_all": stats(np.concatenate(err_all)),
                     "mean_signed_error_px_clean_xy": np.nanmean(np.concatenate(d_clean),
                                                                 axis=0).tolist()}
    unknown = ~geo["known"](tri)
    exists = np.isfinite(np.asarray(movie.positions)[:, :, 0])
    tri_cells = np.maximum(tri, 0)
    away = np.stack([~(near_bad[j][tri_cells] & (tri >= 0)).any(axis=1) for j in range(n_f)])
    out["extra_vertices_per_frame"] = stats((exists & unknown).sum(axis=1))
    out["extra_vertices_away_from_bad_per_frame"] = stats((exists & unknown & away).sum(axis=1))
    out["extra_away_triples"] = sorted({tuple(map(int, tri[v])) for j in range(n_f)
                                        for v in np.flatnonzero(exists[j] & unknown & away[j])})
    out["bad_cells_note"] = ("bad = a vertex off the sphere at that frame, or dropped by the "
                             "import; areas and corners only for cells with no bad neighbour in "
                             "the tracks and no bad cell in their imported vertices (fragments "
                             "of folded polygons)")

    # areas and corners
    A_poly, A_pix, A_ref, A_cell = [], [], [], []
    corners = {"inner": [0, 0, 0], "border": [0, 0, 0]}          # fewer, same, more
    for k, c in enumerate(orig_of.tolist()):
        group = "inner" if c in geo["inner"] else "border"
        for j, f in enumerate(frames):
            around = tri[movie.frame_cells[j][k]]
            if near_bad[j, c] or bad[j, around[around >= 0]].any():
                continue
            A_ref.append((group, geo["area"][f, c]))
            A_cell.append(c)
            A_poly.append(float(tracks.areas[j, k]))
            A_pix.append(float(tracks.pixel_areas[j, k]))
            d = len(movie.frame_cells[j][k]) - len(cells[c])
            corners[group][0 if d < 0 else 1 if d == 0 else 2] += 1
    grp = np.array([g for g, _ in A_ref])
    ref = np.array([a for _, a in A_ref])
    for g in ("inner", "border"):
        sel = grp == g
        out[f"area_{g}"] = {"polygon": rel_stats(np.array(A_poly)[sel], ref[sel]),
                            "pixels": rel_stats(np.array(A_pix)[sel], ref[sel]),
                            "vertex_count_fewer_same_more": corners[g]}
    rel = np.array(A_poly) / ref - 1
    cell_arr = np.array(A_cell)
    worst = sorted(((float(np.abs(rel[cell_arr == c]).max()), int(c))
                    for c in set(cell_arr[grp == "border"].tolist())), reverse=True)[:3]
    out["border_worst_polygon_area"] = [
        {"cell": c, "abs_max": m, "signed_range": [float(rel[cell_arr == c].min()),
                                                   float(rel[cell_arr == c].max())]}
        for m, c in worst]
    out["cells_missing"] = sorted(set(range(len(cells))) - kept)
    imp_border = sorted(int(orig_of[k]) for k in np.flatnonzero(movie.border))
    out["border_import_not_data"] = sorted(set(imp_border) - set(geo["data_border"]))
    out["border_data_not_import"] = sorted(set(geo["data_border"]) - set(imp_border) - (
        set(range(len(cells))) - kept))

    # T1s reported by the import
    t1 = []
    for row in movie.t1:
        t1.append({"frame": int(frames[int(row["frame"])]),
                   "lost": [int(orig_of[i]) if i >= 0 else -1 for i in row["lost"]],
                   "gained": [int(orig_of[i]) if i >= 0 else -1 for i in row["gained"]]})
        j = int(row["frame"])
        four = t1[-1]["lost"] + t1[-1]["gained"]
        t1[-1]["near_bad_cell"] = bool(
            near_bad[j, four].any() or near_bad[max(j - 1, 0), four].any())
    out["t1"] = t1
    out["n_t1"] = len(t1)
    out["n_t1_clean"] = sum(not t["near_bad_cell"] for t in t1)
    return out


# --------------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------------

def geometry(tracked):
    n_data = int(np.asarray(tracked.positions).shape[0])
    P = np.asarray(tracked.positions[:N_FRAMES], float)
    cells = [np.asarray(c, dtype=np.int64) for c in tracked.cells]
    R = float(tracked.radius)
    basis = projection_basis(P[0])
    xy = P @ basis[:2].T
    r = np.linalg.norm(P, axis=2)
    cos = (P @ basis[2]) / r
    on_sphere = np.abs(r - R) < ON_SPHERE
    V, C = P.shape[1], len(cells)
    member = [set() for _ in range(V)]
    for c, cyc in enumerate(cells):
        for v in cyc.tolist():
            member[v].add(c)
    triple = {}
    for v, m in enumerate(member):
        t = sorted(m)
        triple[v] = tuple(t) if len(t) == 3 else tuple([-1] + t) if len(t) == 2 else None
    interior = [v for v in range(V) if len(member[v]) == 3]
    outline = [v for v in range(V) if len(member[v]) == 2]
    known_keys = {triple[v] for v in range(V) if triple[v] is not None}

    def known(tri):
        return np.array([tuple(t) in known_keys for t in tri.tolist()], dtype=bool)

    off_cell = np.stack([[not on_sphere[f, cyc].all() for cyc in cells]
                         for f in range(N_FRAMES)])
    # a cell's area needs its neighbours drawn exactly too (its junctions are theirs)
    neighbours = [sorted({c2 for v in cyc.tolist() for c2 in member[v]}) for cyc in cells]
    inner = set(np.asarray(tracked.inner_cells).tolist())
    border = [c for c in range(C) if c not in inner]
    broken = [c for c in border if off_cell[:, c].any()]
    order = broken + [c for c in border if c not in broken] + sorted(inner)
    area = np.array([[shoelace(xy[f, cyc]) for cyc in cells] for f in range(N_FRAMES)])
    edges = [np.linalg.norm(xy[0, cyc] - xy[0, np.roll(cyc, -1)], axis=1) for cyc in cells]
    lo = xy.reshape(-1, 2).min(axis=0) - MARGIN
    hi = xy.reshape(-1, 2).max(axis=0) + MARGIN
    # projection distortion: orthographic area factor = cos(angle to m)
    sphere_area = np.asarray(tracked.areas[:N_FRAMES], float)
    sphere_area = np.where(sphere_area > 0, sphere_area, 1.0)
    sphere_area[np.asarray(tracked.areas[:N_FRAMES], float) <= 0] = np.nan  # zeros in the files
    inner_l = sorted(inner)
    ok = ~off_cell
    proj = {
        "frames": f"0..{N_FRAMES - 1} of the data's {n_data}",
        "mean_direction": basis[2].tolist(), "e1": basis[0].tolist(), "e2": basis[1].tolist(),
        "radius_um": R,
        "cos_min_frame0_all": float(cos[0].min()),
        "angle_max_frame0_deg": float(np.degrees(np.arccos(cos[0].min()))),
        "cos_min_window_on_sphere": float(cos[on_sphere].min()),
        "cos_min_window_inner": float(cos[:, sorted({v for c in inner_l
                                                     for v in cells[c].tolist()})].min()),
        "patch_extent_frame0_um": (xy[0].max(axis=0) - xy[0].min(axis=0)).tolist(),
        "image_extent_um": (hi - lo).tolist(),
        "projected_over_sphere_area_inner_frame0": stats(area[0, inner_l]
                                                         / sphere_area[0, inner_l]),
        "projected_over_sphere_area_inner_window": stats((area / sphere_area)[:, inner_l]),
        "min_projected_over_sphere_area_all_clean": float(np.nanmin(
            np.where(ok, area / sphere_area, np.nan))),
        "ccw_inner_all_frames": bool((area[:, inner_l] > 0).all()),
        "vertices_off_sphere": sorted(np.flatnonzero((~on_sphere).any(axis=0)).tolist()),
        "first_frame_off_sphere": {str(v): int(np.flatnonzero(~on_sphere[:, v])[0])
                                   for v in np.flatnonzero((~on_sphere).any(axis=0))},
        "cells_with_vertex_off_sphere": broken,
        "cells_folded_negative_area": sorted(np.flatnonzero((area <= 0).any(axis=0)).tolist()),
        "draw_order": "cells with a vertex off the sphere, other border cells, inner cells",
        "n_interior_junctions": len(interior), "n_outline_vertices": len(outline),
    }
    return {"xy": xy, "cells": cells, "draw_order": order, "lo": lo, "hi": hi,
            "on_sphere": on_sphere, "off_cell": off_cell, "neighbours": neighbours,
            "data_border": sorted(set(range(C)) - inner), "triple": triple,
            "interior": interior, "outline": outline, "known": known, "inner": inner,
            "area": area, "mean_edge": float(np.mean(np.concatenate(edges))),
            "projection": proj}


def fmt(x, nd=2, pct=False):
    if x is None:
        return "-"
    return f"{100 * x:.{nd}f}" if pct else f"{x:.{nd}f}"


def tables(R):
    p = R["projection"]
    lines = ["## (b) The killifish tracks as images", "",
             "**Method.** The tracks (frames " + p["frames"] + ") are projected orthographically "
             "onto the tangent plane at frame 0's mean vertex direction (rotate it to +z, keep x, "
             "y), drawn with `rasterise` (labels = cell index + 1), optionally perturbed with "
             "`boundary_noise` (1 px, correlation 3 px), and imported with "
             "`segment_movie(labels, match=\"labels\")` and `tracks_from_segmentation`. Every "
             "imported vertex is matched to the original vertex with the same cell triple "
             "(imported cell k = original `cell_labels[k] - 1`); errors are in pixels of each "
             "image, areas against the projected original polygon.", "",
             f"**Projection.** The patch is larger than \"a few hundred um\": at frame 0 it spans "
             f"{p['patch_extent_frame0_um'][0]:.0f} x {p['patch_extent_frame0_um'][1]:.0f} um and "
             f"reaches {p['angle_max_frame0_deg']:.1f} deg from the mean direction on the "
             f"{p['radius_um']:.0f} um sphere: the orthographic area factor cos(angle) goes down "
             f"to {p['cos_min_frame0_all']:.3f} at frame 0 and {p['cos_min_window_on_sphere']:.3f} "
             f"over the window (inner-cell vertices: {p['cos_min_window_inner']:.3f}). Projected "
             f"over measured (sphere) area of the inner cells: median "
             f"{p['projected_over_sphere_area_inner_window']['median']:.3f}, down to "
             f"{p['projected_over_sphere_area_inner_window']['min']:.3f} (frame 0: median "
             f"{p['projected_over_sphere_area_inner_frame0']['median']:.3f}). The projection is "
             "a fair drawing of the images a microscope looking down the mean direction would "
             "take, not an area-preserving map; the import is judged against the projected "
             "polygons, so the distortion does not enter the errors below.", "",
             f"Border vertices {', '.join(map(str, p['vertices_off_sphere']))} leave the sphere "
             f"in the window (first frames "
             + ", ".join(f"{v}: {f}" for v, f in p["first_frame_off_sphere"].items())
             + f"); the projected polygons of cells "
             f"{', '.join(map(str, p['cells_folded_negative_area']))} fold over the tissue. "
             "Cells are drawn border-with-off-sphere-vertex first, other border cells, inner "
             "cells last, so every polygon whose vertices are all on the sphere is drawn "
             "exactly; \"clean\" below leaves out what they (and the cells the import drops) "
             "spoil, frame by frame.", ""]
    hdr = ("| um/px | px/edge | noise px | frames | import s/frame | interior junctions found "
           "every frame: all (clean) | interior error px median / p95 / max | outline (-1, a, b) "
           "error px median / p95 | inner area, polygon: abs err % median / p95 | inner area, "
           "pixels: % median / p95 | clean border area, polygon: % median / p95 | T1s reported "
           "(away from bad cells) | four-fold | cells dropped |")
    lines += [hdr, "|" + "---|" * (hdr.count("|") - 1)]
    for r in R["runs"]:
        i, o = r["interior"], r["outline"]
        e, eo = i["error_px_clean"], o["error_px_clean"]
        ai, ab = r["area_inner"], r["area_border"]
        lines.append(
            f"| {r['pixel_size_um']:g} | {r['px_per_mean_edge']:.0f} | {r['noise_px']:g} | "
            f"{len(r['frames'])} | {r['import_s_per_frame']:.2f} | {i['found_every_frame']}/"
            f"{i['n']} ({i['clean_found_every_frame']}/{i['clean_every_frame']}) | "
            f"{fmt(e['median'])} / {fmt(e['p95'])} / {fmt(e['max'])} | "
            f"{fmt(eo['median'])} / {fmt(eo['p95'])} | "
            f"{fmt(ai['polygon']['abs_median'], 2, True)} / "
            f"{fmt(ai['polygon']['abs_p95'], 2, True)} | "
            f"{fmt(ai['pixels']['abs_median'], 2, True)} / {fmt(ai['pixels']['abs_p95'], 2, True)}"
            f" | {fmt(ab['polygon']['abs_median'], 1, True)} / "
            f"{fmt(ab['polygon']['abs_p95'], 1, True)} | {r['n_t1']} ({r['n_t1_clean']}) | "
            f"{r['fourfold']} | {', '.join(r['dropped']) or '-'} |")
    lines += ["", "Clean: a junction whose vertex is on the sphere and whose three cells are "
              "neither folded (a vertex off the sphere) at that frame nor dropped by the import; "
              "a cell with no such bad cell among its neighbours in the tracks or in its "
              "imported vertices. \"All (clean)\": of the 108 interior junctions, those found with "
              "the same triple at every frame used (of the junctions clean at every frame). "
              "Errors in pixels of each image; areas against the projected original polygon.",
              "", R["verdict"]]
    return "\n".join(lines) + "\n"


def verdict(R):
    runs = R["runs"]
    plain = [r for r in runs if r["noise_px"] == 0]
    noisy = [r for r in runs if r["noise_px"] > 0]

    def worst(rs, get):
        return max(get(r) or 0 for r in rs)

    def by_size(rs, get, pct=True, nd=2):
        return ", ".join(f"{fmt(get(r), nd, pct)}{' %' if pct else ''} ({r['pixel_size_um']:g} "
                         "um/px)" for r in rs)

    clean_all = all(r["interior"]["clean_found_every_frame"] == r["interior"]["clean_every_frame"]
                    for r in runs)
    t1 = [(r["pixel_size_um"], r["noise_px"], t) for r in runs for t in r["t1"]]
    t1_cells = sorted({c for *_, t in t1 for c in t["lost"] + t["gained"]})
    n_t1_clean = sum(r["n_t1_clean"] for r in runs)
    first, sizes = {}, {}
    for r in runs:
        for c, frames in r["dropped_absent_data_frames"].items():
            c = int(c)
            sizes.setdefault(c, []).append(f"{r['pixel_size_um']:g}")
            if frames:
                first[c] = min(first.get(c, frames[0]), frames[0])
    dropped = {c: (f"absent from data frame {first[c]}" if c in first else
                   "< 3 vertices left once its neighbours were dropped")
               + f", {'/'.join(dict.fromkeys(sizes[c]))} um/px" for c in sizes}
    became_border = sorted({c for r in runs for c in r["border_import_not_data"]})
    bias = worst(plain, lambda r: max(abs(x) for x in
                                      r["interior"]["mean_signed_error_px_clean_xy"]))
    out = ["**Verdict.**"]
    out.append(
        ("Every interior junction whose three cells are drawn cleanly comes back, with the "
         "same triple at every frame, at every pixel size and noise level. " if clean_all else
         "Some clean interior junctions are missed (see the table). ")
        + f"Without noise the position error is the pixel lattice's: median "
        f"{worst(plain, lambda r: r['interior']['error_px_clean']['median']):.2f} px, 95 % "
        f"{worst(plain, lambda r: r['interior']['error_px_clean']['p95']):.2f} px, max "
        f"{worst(plain, lambda r: r['interior']['error_px_clean']['max']):.2f} px at any pixel "
        f"size (junctions are pixel corners, so the error in um shrinks with the pixel), no "
        f"bias (mean signed error under {bias:.2f} px in x and y: the pixel conventions of "
        f"`rasterise` and `segment_movie` agree). With 1 px boundary noise: median "
        f"{worst(noisy, lambda r: r['interior']['error_px_clean']['median']):.2f}, 95 % "
        f"{worst(noisy, lambda r: r['interior']['error_px_clean']['p95']):.2f}, max "
        f"{worst(noisy, lambda r: r['interior']['error_px_clean']['max']):.2f} px."
        if noisy else "")
    out.append(
        f"Inner-cell polygon areas: median |error| "
        f"{by_size(plain, lambda r: r['area_inner']['polygon']['abs_median'])}, "
        f"95 % {by_size(plain, lambda r: r['area_inner']['polygon']['abs_p95'])}; the pixel "
        f"counts are about ten times closer (the polygon joins lattice-rounded junctions, the "
        f"pixels carry the sub-pixel boundary).")
    out.append(
        "The killifish border cells have no corner of their own: every outline vertex is "
        "shared by two border cells, so it is a junction (-1, a, b) with the background and "
        "comes back; clean border cells keep their vertex count and their polygon area "
        "(median |error| "
        f"{by_size(plain, lambda r: r['area_border']['polygon']['abs_median'], nd=1)}"
        "), except at acute outline corners, where the pixels of a thin tip are missing (outline "
        f"error 95 % up to {worst(plain, lambda r: r['outline']['error_px_clean']['p95']):.1f} px;"
        " worst cell " + "; ".join(
            f"{w['cell']}: {100 * w['signed_range'][0]:+.0f} to {100 * w['signed_range'][1]:+.0f}"
            f" % at {r['pixel_size_um']:g} um/px" for r in plain
            for w in r["border_worst_polygon_area"][:1]) + "). A tissue "
        "whose border cells have corners met by one cell only would lose those corners; they "
        "are prescribed in a replay anyway.")
    out.append(
        "\n\n**What does not come back.** (1) The sphere: the orthographic projection shrinks "
        f"areas by cos(angle), down to {R['projection']['cos_min_window_on_sphere']:.2f} over the "
        "window; "
        "the import sees the projected tissue. (2) The border cells whose tracked vertices leave "
        "the sphere fold over the tissue when projected and are drawn under the others; the "
        "import keeps only cells present in every frame, so it drops them from *all* frames: "
        + "; ".join(f"{c} ({w})" for c, w in sorted(dropped.items()))
        + ". Their neighbours "
        + (", ".join(map(str, became_border)) if became_border else "-")
        + " (inner in the data) become border cells of the import and lose the corners they "
        "shared with them. (3) T1s: "
        + (f"{len(t1)} reported over all runs (cells {', '.join(map(str, t1_cells))}), "
           f"{n_t1_clean} away from folded or dropped cells: " if t1 else "none reported: ")
        + "the tracks have one topology, so every T1 is an artefact"
        + (" of the folded polygons' fragments, not of pixelisation: neither pixelisation nor "
           "1 px noise makes a T1 among clean cells." if n_t1_clean == 0 else
           f"; {n_t1_clean} of them among clean cells, from pixelisation or noise."))
    return " ".join(x for x in out if x).replace(" \n\n", "\n\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: next to this script; --quick: a temporary "
                         "folder)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--all-frames", action="store_true")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = (Path(tempfile.gettempdir()) / "vertexpulse_killifish_images" if args.quick
                    else HERE)
    if not args.data.is_dir():
        raise SystemExit(f"killifish data not found at {args.data} (give --data)")
    t_start = time.perf_counter()
    tracked = load_killifish(args.data)
    geo = geometry(tracked)
    runs = []
    sizes = QUICK["sizes"] if args.quick else PIXEL_SIZES
    for s in sizes:
        frames = (QUICK["frames"] if args.quick else
                  tuple(range(0, N_FRAMES, 1 if args.all_frames else STRIDE[s])))
        for amp in NOISE:
            r = run_one(geo, s, amp, frames)
            runs.append(r)
            e = r["interior"]["error_px_clean"]
            print(f"{s:g} um/px noise {amp:g}: {len(frames)} frames, import "
                  f"{r['import_s_per_frame']:.2f} s/frame, interior error median "
                  f"{fmt(e['median'])} p95 {fmt(e['p95'])} max {fmt(e['max'])} px, "
                  f"T1s {r['n_t1']}, dropped {list(r['dropped'])}", flush=True)
    R = {"projection": geo["projection"], "mean_edge_um_frame0": geo["mean_edge"],
         "runs": runs}
    R["verdict"] = verdict(R)
    R["compute_s"] = time.perf_counter() - t_start
    prov = artefacts.provenance(
        t1="none: no simulation; the T1s reported are the importer's data T1s",
        solver="none: no simulation (rasterise + segment_movie + tracks_from_segmentation)",
        data=str(args.data), frames=f"0..{N_FRAMES - 1}",
        pixel_sizes=list(sizes), noise_px=list(NOISE), noise_correlation_px=CORRELATION,
        noise_seed=f"{SEED} + frame", stride="all" if args.all_frames or args.quick
        else {str(k): v for k, v in STRIDE.items()}, margin_um=MARGIN,
        on_sphere_um=ON_SPHERE, quick=bool(args.quick))
    stem = "killifish_images" + ("_quick" if args.quick else "")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(artefacts.with_provenance(R, prov),
                                                      indent=1))
    (args.out / f"{stem}.md").write_text(artefacts.with_footer(tables(R), prov))
    print(f"wrote {stem}.json, {stem}.md in {args.out} ({R['compute_s']:.0f} s)")


if __name__ == "__main__":
    main()
