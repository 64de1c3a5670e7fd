"""Force evaluation of vertexpulse against tyssue's, on the same periodic tissue, in the same run.

Run as ``python benchmarks/bench_tyssue.py`` from an environment that has both ``vertexpulse``
and ``tyssue`` (1.1.0 was used; it is an optional extra, not a dependency: without it the script
says so and exits 0). ``--help`` for options; ``--protocol`` adds the whole 494-cell protocol of
``bench_protocol.py`` (a) (tyssue stepped by explicit Euler at dt = 0.01, ~30 s, against our
default solver, both checked against the tight reference; :func:`protocol_comparison`).

Tissues: the irregular ``voronoi_tissue(494, seed=1)`` and the noisy-regular
``regular_tissue(19, 26, seed=1)`` (494 cells, 988 vertices each), periodic. Energy

    E = K_A/2 sum_c (A_c - A0_c)^2 + K_P/2 sum_c (P_c - P0_c)^2 + J sum_edges l

with ``K_A = 1``, ``K_P = 0.5``, ``J = 0.1``, ``A0 = 0.9 A_init``, ``P0 = 1.1 P_init`` (every term
non-zero), as in ``bench_core.py``.

The tyssue sheet is built from our corners: one half-edge per corner (``srce`` = the corner's
vertex, ``trgt`` = the next corner's vertex, ``face`` = its cell), vertices wrapped into the box
``settings["boundaries"] = {"x": [0, Lx], "y": [0, Ly]}``. tyssue does not store image shifts: its
periodic ``update_dcoords`` takes every edge vector as the minimum image, and unwraps the cells
that touch a boundary by moving their vertices below the box centre up by one period. That equals
our shifted corners as long as every edge is shorter than half the box and every cell is narrower
than half the box; the script checks edge vectors, areas and perimeters against ours (to 1e-10)
before anything else.

tyssue conventions used (checked in its source, ``tyssue/dynamics/effectors.py``):
``FaceAreaElasticity`` is ``0.5 * area_elasticity * (area - prefered_area)**2`` per face,
``PerimeterElasticity`` is ``0.5 * perimeter_elasticity * (perimeter - prefered_perimeter)**2``,
and ``LineTension`` is ``line_tension * length / 2`` *per half-edge* (it already halves), so
``line_tension = J`` counts each (two half-edge) edge once. ``nrj_norm_factor`` is 1.

Stale lengths: tyssue 1.1.0's ``PlanarGeometry.update_all`` calls ``update_ucoords``
(``d / length``)
*before* ``update_length``, so after the vertices move the unit vectors, and with them the perimeter
and line-tension forces, use the previous step's lengths. The correct evaluation timed here runs
the same ``PlanarGeometry`` steps with ``update_length`` moved before ``update_ucoords`` (the same
work as one ``update_all``), then ``model.compute_gradient``. The stock single ``update_all`` (fast
but stale) and ``update_all`` twice (correct, the workaround without reordering) are timed too.
Neither code is given anything the other lacks: ours takes positions as an argument; tyssue's
positions are already in its ``vert_df`` (setting them is not timed).

Each time is the best of several repeats (``time.perf_counter``), each repeat running enough calls
to last at least ``--min-time`` seconds. Timings are reported, not asserted (the machine may be
shared and noisy); a failed agreement check exits with status 1.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
import warnings

import numpy as np

K_A, K_P, J = 1.0, 0.5, 0.1
GEOM_TOL = 1e-10          # areas, perimeters, edge vectors (absolute)
FORCE_TOL = 1e-8          # energy and gradient (relative)
TARGET_RATIO = 100.0      # ours at least this many times faster at 494 cells
PROTOCOL_TARGET = 2000.0  # the whole protocol (issue 22, item 3)


def best_time(fn, min_time: float, repeats: int) -> float:
    """Best seconds per call of ``fn()`` over ``repeats`` runs of >= ``min_time`` seconds each."""
    fn()                                          # warm up (caches, first allocations)
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-9)
    n = max(1, math.ceil(min_time / one))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


# --------------------------------------------------------------------------- tissues, our side
def make_tissues():
    from vertexpulse.tissue import builders

    return {"voronoi_tissue(494, seed=1)": builders.voronoi_tissue(494, seed=1),
            "regular_tissue(19, 26, seed=1)": builders.regular_tissue(19, 26, seed=1)}


def our_side(tissue):
    """Energy, references and positions for one tissue."""
    from vertexpulse import VertexEnergy
    from vertexpulse.space import polygon_geometry

    en = VertexEnergy(tissue, K_A, K_P, J)
    g0 = polygon_geometry(tissue.corner_positions(), tissue.topology)
    A0 = 0.9 * g0.area
    P0 = 1.1 * g0.perimeter
    return en, np.array(tissue.vertices), A0, P0


# --------------------------------------------------------------------------- tyssue side
def wrap_into_box(r, box):
    """Positions wrapped into ``(0, L]``, the interval tyssue's periodic update keeps them in
    (it shifts ``x > L`` down and ``x <= 0`` up by one period)."""
    return box - np.mod(box - r, box)


def build_sheet(tissue, A0, P0):
    """A tyssue periodic planar ``Sheet`` and ``Model`` with our tissue's geometry and energy."""
    import pandas as pd
    from tyssue import Sheet, config
    from tyssue.dynamics import effectors, model_factory

    topo = tissue.topology
    box = np.asarray(tissue.box, dtype=float)
    r = wrap_into_box(np.asarray(tissue.vertices, dtype=float), box)
    V, C, K = topo.n_vertices, topo.n_cells, topo.n_corners
    vert = pd.DataFrame({"x": r[:, 0], "y": r[:, 1], "is_active": np.ones(V, dtype=int)})
    face = pd.DataFrame({"x": np.zeros(C), "y": np.zeros(C),
                         "num_sides": topo.cell_sizes.astype(int),
                         "area": np.zeros(C), "perimeter": np.zeros(C),
                         "is_alive": np.ones(C, dtype=int),
                         "area_elasticity": np.full(C, K_A), "prefered_area": A0,
                         "perimeter_elasticity": np.full(C, K_P), "prefered_perimeter": P0})
    edge = pd.DataFrame({"srce": topo.corner_vertex.astype(int),
                         "trgt": topo.corner_vertex[topo.corner_next].astype(int),
                         "face": topo.corner_cell.astype(int),
                         "line_tension": np.full(K, J),      # tyssue halves per half-edge
                         "is_active": np.ones(K, dtype=int)})
    specs = config.geometry.planar_sheet()
    specs["settings"]["boundaries"] = {"x": [0.0, float(box[0])], "y": [0.0, float(box[1])]}
    sheet = Sheet("vertexpulse", {"vert": vert, "edge": edge, "face": face}, specs,
                  coords=["x", "y"])
    model = model_factory([effectors.FaceAreaElasticity, effectors.PerimeterElasticity,
                           effectors.LineTension])
    sheet.update_specs(model.specs, reset=False)     # adds missing columns, keeps ours
    sheet.settings["nrj_norm_factor"] = 1.0
    return sheet, model


def update_geometry(sheet):
    """``PlanarGeometry.update_all`` with ``update_length`` before ``update_ucoords``: a correct
    geometry update at the cost of one stock ``update_all``."""
    from tyssue import PlanarGeometry as G

    G.update_dcoords(sheet)
    G.update_length(sheet)
    G.update_ucoords(sheet)
    G.update_centroid(sheet)
    G.update_normals(sheet)
    G.update_areas(sheet)
    G.update_perimeters(sheet)


def tyssue_gradient(sheet, model):
    """``model.compute_gradient`` as a (V, 2) array in vertex order."""
    g = model.compute_gradient(sheet)
    return g.reindex(range(sheet.Nv))[["gx", "gy"]].to_numpy(dtype=float)


def set_positions(sheet, r, box):
    sheet.vert_df[["x", "y"]] = wrap_into_box(r, box)


def rel(a, b):
    """Largest difference relative to the largest magnitude of the reference ``b``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# --------------------------------------------------------------------------- checks
def check(name, tissue, sheet, model, en, r, A0, P0, rng) -> bool:
    """Geometry, energy and gradient agreement at the initial and at a displaced configuration.
    Prints the figures; returns whether every one is within tolerance."""
    from tyssue import PlanarGeometry

    box = np.asarray(tissue.box, dtype=float)
    ok = True
    # a displaced configuration: every vertex moved by up to 5% of a mean edge length
    st0 = en.evaluate(r, A0, P0)
    step = 0.05 * float(np.mean(st0.geometry.length))
    r1 = r + rng.uniform(-step, step, size=r.shape)
    print(f"{name}: {tissue.n_cells} cells, {tissue.n_vertices} vertices, "
          f"{tissue.topology.n_corners} half-edges, box {box[0]:.6g} x {box[1]:.6g}")
    for label, rr in (("initial", r), ("displaced", r1)):
        set_positions(sheet, rr, box)
        update_geometry(sheet)
        st = en.evaluate(rr, A0, P0)
        g = st.geometry
        d_edge = float(np.max(np.abs(sheet.edge_df[["dx", "dy"]].to_numpy() - g.edge)))
        d_len = float(np.max(np.abs(sheet.edge_df["length"].to_numpy() - g.length)))
        d_area = float(np.max(np.abs(sheet.face_df["area"].to_numpy() - g.area)))
        d_per = float(np.max(np.abs(sheet.face_df["perimeter"].to_numpy() - g.perimeter)))
        geom_ok = max(d_edge, d_len, d_area, d_per) < GEOM_TOL
        e_t = float(model.compute_energy(sheet))
        d_e = abs(e_t - st.energy) / abs(st.energy)
        d_g = rel(tyssue_gradient(sheet, model), st.gradient)
        force_ok = d_e < FORCE_TOL and d_g < FORCE_TOL
        print(f"  {label:9s}: max |diff| edge vectors {d_edge:.1e}, lengths {d_len:.1e}, "
              f"areas {d_area:.1e}, perimeters {d_per:.1e} (tol {GEOM_TOL:.0e}) "
              f"{'ok' if geom_ok else 'FAIL'}")
        print(f"  {'':9s}  energy ours {st.energy:.12g} tyssue {e_t:.12g}: rel diff {d_e:.1e}; "
              f"gradient max rel diff {d_g:.1e} (tol {FORCE_TOL:.0e}) "
              f"{'ok' if force_ok else 'FAIL'}")
        ok = ok and geom_ok and force_ok
    # the stale-length trap: geometry at r, then the vertices move to r1 and the stock
    # update_all runs once
    set_positions(sheet, r, box)
    update_geometry(sheet)
    set_positions(sheet, r1, box)
    PlanarGeometry.update_all(sheet)
    d_stale = rel(tyssue_gradient(sheet, model), en.evaluate(r1, A0, P0).gradient)
    PlanarGeometry.update_all(sheet)
    d_twice = rel(tyssue_gradient(sheet, model), en.evaluate(r1, A0, P0).gradient)
    print(f"  stock update_all after a move: once, gradient max rel diff {d_stale:.1e} "
          f"(stale lengths); twice, {d_twice:.1e}")
    ok = ok and d_twice < FORCE_TOL
    set_positions(sheet, r, box)
    update_geometry(sheet)
    return ok


# --------------------------------------------------------------------------- timing
def measure(tissue, sheet, model, en, r, A0, P0, min_time, repeats) -> dict:
    from tyssue import PlanarGeometry

    box = np.asarray(tissue.box, dtype=float)
    set_positions(sheet, r, box)

    def ours():
        en.evaluate(r, A0, P0)

    def tyssue_correct():
        update_geometry(sheet)
        model.compute_gradient(sheet)

    def tyssue_twice():
        PlanarGeometry.update_all(sheet)
        PlanarGeometry.update_all(sheet)
        model.compute_gradient(sheet)

    def tyssue_stock():
        PlanarGeometry.update_all(sheet)
        model.compute_gradient(sheet)

    res = {"cells": tissue.n_cells, "vertices": tissue.n_vertices}
    for key, fn in (("ours", ours), ("tyssue", tyssue_correct), ("twice", tyssue_twice),
                    ("stock", tyssue_stock)):
        res[key] = best_time(fn, min_time, repeats)
    return res


def protocol_comparison(repeats: int) -> float:
    """The protocol of ``bench_protocol.py`` (a), perimeter activity (relax to 5, a step
    alpha_P = 0.5 on the central cell, to 10; ``voronoi_tissue(494, seed=1)``, K_A = 1,
    K_P = 0.5, J = 0.1) integrated by tyssue the way its users step a sheet (explicit Euler at
    the paper's dt = 0.01: set the positions, the correct geometry update, ``compute_gradient``;
    the references of each segment are our model's, so the problem is the same), against our
    default solver (best of ``repeats``) in the same run. Both final states are compared with
    the tight CVODE reference of ``bench_protocol.py`` (minimum image in the box). Returns the
    ratio tyssue / ours."""
    from bench_protocol import default_options, protocol_model, reference

    from vertexpulse import integrate
    from vertexpulse.tissue import voronoi_tissue

    tissue = voronoi_tissue(494, seed=1)
    m = protocol_model(tissue, tissue.central_cell(), "perimeter")
    ref = reference(m).positions[-1]
    box = np.asarray(tissue.box, dtype=float)
    opts = default_options()
    integrate(m, opts, [5.0, 10.0])
    ours = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = integrate(m, opts, [5.0, 10.0])
        ours = min(ours, time.perf_counter() - t0)

    y = m.initial_state()
    segs = [m.segment(a, b, y)[0] for a, b in ((0.0, 5.0), (5.0, 10.0))]
    sheet, model = build_sheet(tissue, segs[0].A0, segs[0].P0)
    r = np.array(tissue.vertices, dtype=float)
    dt = 0.01
    t0 = time.perf_counter()
    for seg in segs:
        sheet.face_df["prefered_area"] = np.asarray(seg.A0)
        sheet.face_df["prefered_perimeter"] = np.asarray(seg.P0)
        for _ in range(500):
            set_positions(sheet, r, box)
            update_geometry(sheet)
            r = r - dt * tyssue_gradient(sheet, model)
    ty = time.perf_counter() - t0

    def err(x):
        d = np.mod(x - ref + 0.5 * box, box) - 0.5 * box
        return float(np.abs(d).max())
    print(f"\nprotocol (bench_protocol.py (a), perimeter), same run: ours {opts.label} "
          f"{ours * 1e3:.1f} ms (best of {repeats}, final position error "
          f"{err(tr.positions[-1]):.2e}); tyssue explicit Euler dt = {dt} {ty:.1f} s (one run, 1000 steps, error "
          f"{err(r):.2e}): {ty / ours:.0f}x")
    return ty / ours


def versions() -> str:
    from importlib.metadata import version

    import pandas
    import scipy

    import vertexpulse

    return (f"python {platform.python_version()}, numpy {np.__version__}, "
            f"scipy {scipy.__version__}, pandas {pandas.__version__}; "
            f"vertexpulse {vertexpulse.__version__} ({vertexpulse.__file__}); "
            f"tyssue {version('tyssue')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats per figure (best is kept)")
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per repeat")
    ap.add_argument("--seed", type=int, default=0, help="seed of the displaced configuration")
    ap.add_argument("--protocol", action="store_true",
                    help="also the whole 494-cell protocol against tyssue's Euler stepping "
                         "(~30 s of tyssue)")
    args = ap.parse_args(argv)

    try:
        import tyssue  # noqa: F401
        from tyssue import PlanarGeometry  # noqa: F401
        from tyssue.dynamics import effectors, model_factory  # noqa: F401
    except ImportError as exc:
        print(f"tyssue is not importable ({exc}); it is an optional benchmark extra. "
              "Install tyssue==1.1.0 (with pandas, scipy, scikit-image, networkx, quantities) "
              "to compare. Nothing to do.")
        return 0

    print(versions())
    # tyssue 1.1.0 on current pandas/numpy emits deprecation chatter; it does not change results
    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    rng = np.random.default_rng(args.seed)
    cases = []
    all_ok = True
    for name, tissue in make_tissues().items():
        en, r, A0, P0 = our_side(tissue)
        sheet, model = build_sheet(tissue, A0, P0)
        all_ok &= check(name, tissue, sheet, model, en, r, A0, P0, rng)
        cases.append((name, tissue, sheet, model, en, r, A0, P0))
    if not all_ok:
        print("\nAGREEMENT CHECK FAILED: tyssue's geometry or forces differ from ours beyond the "
              "tolerances above; no timing is reported.")
        return 1

    print(f"\nbest of {args.repeats} repeats of >= {args.min_time} s per figure; one force "
          "evaluation = geometry + energy gradient at fixed positions")
    print("  ours   : VertexEnergy.evaluate (energy and gradient)")
    print("  tyssue : PlanarGeometry steps with update_length before update_ucoords, then "
          "model.compute_gradient (correct)")
    print("  2x     : PlanarGeometry.update_all twice, then compute_gradient (correct)")
    print("  stock  : PlanarGeometry.update_all once, then compute_gradient (stale after a move)")
    head = (f"{'tissue':32s} {'cells':>6s} {'verts':>6s} {'ours us':>9s} {'tyssue us':>10s} "
            f"{'ratio':>7s} {'2x us':>9s} {'ratio':>7s} {'stock us':>9s} {'ratio':>7s}")
    print(head)
    print("-" * len(head))
    worst = math.inf
    for name, tissue, sheet, model, en, r, A0, P0 in cases:
        m = measure(tissue, sheet, model, en, r, A0, P0, args.min_time, args.repeats)
        ratio = m["tyssue"] / m["ours"]
        worst = min(worst, ratio)
        print(f"{name:32s} {m['cells']:6d} {m['vertices']:6d} {m['ours'] * 1e6:9.1f} "
              f"{m['tyssue'] * 1e6:10.0f} {ratio:7.0f} {m['twice'] * 1e6:9.0f} "
              f"{m['twice'] / m['ours']:7.0f} {m['stock'] * 1e6:9.0f} "
              f"{m['stock'] / m['ours']:7.0f}")
        sys.stdout.flush()
    print(f"\nratio = tyssue time / ours, same tissue, same run. Target >= {TARGET_RATIO:.0f}x "
          f"against the correct tyssue evaluation: "
          f"{'met' if worst >= TARGET_RATIO else 'NOT met'} (lowest {worst:.0f}x)")
    if args.protocol:
        ratio = protocol_comparison(args.repeats)
        print(f"protocol target >= {PROTOCOL_TARGET:.0f}x: "
              f"{'met' if ratio >= PROTOCOL_TARGET else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
