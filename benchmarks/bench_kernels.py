"""Benchmark of the compiled kernels: forces per vertex, numpy against numba, side by side.

Run as ``python benchmarks/bench_kernels.py`` (``--help`` for options). Tissues: the noisy regular
periodic tissues of ``bench_core.py`` (``regular_tissue(19, 26)``, ``(50, 100)``, ``(200, 250)``:
494, 5 000 and 50 000 cells) and two spherical caps (``spherical_cap_tissue``: one of the
killifish's size, about 68 cells, and one of about 50 000 vertices); ``K_A = 1``, ``K_P = 0.5``,
``J = 0.1``, ``A0``/``P0`` the initial areas/perimeters times 0.9/1.1 (every force term non-zero).

For each tissue it times ``VertexEnergy.evaluate`` (energy, gradient and geometry: the forces)
and ``VertexModel.rhs`` (a protocol with ``nu_A = 1``, so ``A0`` is a state) with
``kernels="numpy"`` and ``kernels="numba"``, on the plane the exact Jacobian-vector product
(``VertexModel.jtimes`` against the compiled ``planar_hessian_vector``, coefficients set up
once), and ``VertexEnergy.hessian_values`` (the Jacobian's values), repeat by repeat in turn (so
that both see the same load), and keeps the best of ``--repeats``; each repeat runs enough calls
to last ``--min-time`` seconds (of wall time, or with ``--clock cpu`` of the process's CPU
time). Then it measures the first ``evaluate`` of a fresh process with ``kernels="numba"``
(import of numba, compilation or cache load, one call) with an empty on-disk cache (cold) and
again with the cache the cold process wrote (warm), in a temporary ``NUMBA_CACHE_DIR``. It prints
markdown tables. Nothing is asserted: the machine may be shared
and noisy.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from vertexpulse import Protocol, VertexEnergy, VertexModel
from vertexpulse.tissue import regular_tissue, spherical_cap_tissue

PLANE = {494: (19, 26), 5000: (50, 100), 50000: (200, 250)}
#: cap sizes: ``spherical_cap_tissue(n, cap_angle)`` arguments (~68 cells; ~50 000 vertices)
SPHERE = {"killifish": (82, 1.2), "50k": (25600, 1.2)}
#: "default": what ``VertexEnergy(tissue)`` runs with nothing set (the compiled kernels where numba
#: runs; ``VERTEXPULSE_KERNELS`` is cleared for this process)
KERNELS = ("numpy", "numba", "default")
TARGET_NS = 30.0

_FIRST_CALL = """
import time
t0 = time.perf_counter()
from vertexpulse import VertexEnergy
from vertexpulse.tissue import regular_tissue
t = regular_tissue(19, 26, seed=1)
t1 = time.perf_counter()
en = VertexEnergy(t, 1.0, 0.5, 0.1, kernels={kernels!r})
en.evaluate(t.vertices, 1.0, 3.7)
print(time.perf_counter() - t1, t1 - t0)
"""


def tissue_for(space: str, size) -> object:
    if space == "plane":
        return regular_tissue(*PLANE[size], seed=1)
    n, angle = SPHERE[size]
    return spherical_cap_tissue(n, cap_angle=angle, seed=1)


def callables(tissue, kernels: str) -> dict:
    """The timed callables ``{"forces": fn, "rhs": fn}`` for one tissue and one kernel."""
    energy = VertexEnergy(tissue, K_A=1.0, K_P=0.5, J=0.1,
                          kernels=None if kernels == "default" else kernels)
    if kernels != "default":
        assert energy.kernels == kernels, energy.kernels_note
    kernels = energy.kernels
    g = tissue.space.geometry(tissue.corner_positions(), tissue.topology)
    A0, P0 = 0.9 * g.area, 1.1 * g.perimeter
    r = np.array(tissue.vertices)
    model = VertexModel(tissue, energy, Protocol(t_final=1.0, nu_A=1.0), A0_init=A0, P0_init=P0)
    y = model.initial_state()
    seg = model.switches(0.0, 0.0)
    out = np.empty(model.layout.size)
    fns = {"forces": lambda: energy.evaluate(r, A0, P0),
           "rhs": lambda: model.rhs(0.0, y, seg, out)}
    if tissue.space.dim == 2:
        fns["jvp"] = jvp(tissue, energy, model, y, seg, kernels)
    state = energy.evaluate(r, A0, P0)
    values = np.empty(len(energy.hessian_positions()[0]))
    fns["hess"] = lambda: energy.hessian_values(state, out=values)
    return fns


def jvp(tissue, energy, model, y, seg, kernels: str):
    """The exact Jacobian-vector product at ``y``: ``VertexModel.jtimes`` (numpy) or the
    compiled :func:`~vertexpulse.physics.kernels.planar_hessian_vector` (its ``H v``, what a
    compiled ``jtimes`` would call), with the state's coefficients computed once."""
    w = np.random.default_rng(0).standard_normal(model.layout.size)
    out = np.empty(model.layout.size)
    if kernels == "numpy":
        coef = model.jtimes_setup(0.0, y, seg)
        return lambda: model.jtimes(coef, w, out)
    from vertexpulse.physics import kernels as compiled_kernels

    hv = compiled_kernels.compiled("planar_hessian_vector")
    lay, topo = model.layout, tissue.topology
    A0, P0 = model.references(y, seg)
    st = energy.evaluate(model.positions(0.0, y), A0, P0)
    g = st.geometry
    V, C = tissue.n_vertices, tissue.n_cells
    v = np.ascontiguousarray(w[lay.positions].reshape(V, 2))
    args = (v, np.ascontiguousarray(topo.corner_vertex, dtype=np.intp),
            np.ascontiguousarray(topo.cell_offsets, dtype=np.intp), energy.K_A, energy.K_P,
            energy.line_tension, st.area_residual, st.perimeter_residual, g.unit, g.length,
            g.grad_area, g.grad_perimeter, np.ascontiguousarray(w[lay.A0]), np.zeros(C),
            np.empty((V, 2)), np.empty(C), np.empty(C))
    return lambda: hv(*args)


#: the clocks ``--clock`` chooses from: wall time, or this process's CPU time (which leaves out
#: the time other processes had the core; on a shared machine the steadier of the two)
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
clock = CLOCKS["wall"]


def seconds_per_call(fn, n: int) -> float:
    t0 = clock()
    for _ in range(n):
        fn()
    return (clock() - t0) / n


def measure(tissue, min_time: float, repeats: int) -> dict:
    """Best ns per vertex, ``{(metric, kernels): ns}``; the kernels take turns."""
    fns = {k: callables(tissue, k) for k in KERNELS}
    V = tissue.n_vertices
    res = {}
    for metric in [m for m in ("forces", "rhs", "jvp", "hess") if m in fns["numpy"]]:
        calls = {}
        for k in KERNELS:
            fn = fns[k][metric]
            fn()
            calls[k] = max(1, math.ceil(min_time / max(seconds_per_call(fn, 1), 1e-9)))
        best = dict.fromkeys(KERNELS, math.inf)
        for _ in range(repeats):
            for k in KERNELS:
                best[k] = min(best[k], seconds_per_call(fns[k][metric], calls[k]))
        for k in KERNELS:
            res[metric, k] = best[k] / V * 1e9
    return res


def first_call(kernels: str, cache_dir: str) -> tuple[float, float]:
    """(seconds from building the energy to the end of its first evaluate, seconds of the
    imports and the tissue before it) in a fresh Python process."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL.format(kernels=kernels)], env=env,
                         check=True, capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plane", type=int, nargs="*", default=list(PLANE), choices=list(PLANE),
                    help="planar sizes in cells (default: all)")
    ap.add_argument("--sphere", nargs="*", default=list(SPHERE), choices=list(SPHERE),
                    help="spherical caps (default: all)")
    ap.add_argument("--repeats", type=int, default=9, help="repeats per figure (best is kept)")
    ap.add_argument("--min-time", type=float, default=0.05, help="seconds per repeat")
    ap.add_argument("--clock", choices=list(CLOCKS), default="wall",
                    help="wall time (default) or the process's CPU time")
    ap.add_argument("--no-compile-time", action="store_true",
                    help="skip the fresh-process first-call measurement")
    args = ap.parse_args(argv)
    global clock
    clock = CLOCKS[args.clock]
    os.environ.pop("VERTEXPULSE_KERNELS", None)           # "default": nothing set

    import numba

    print(f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}"
          f"; best of {args.repeats} repeats of >= {args.min_time} s ({args.clock} clock), "
          "numpy and numba in turn")
    print()
    print(f"default: VertexEnergy(tissue) with nothing set runs "
          f"{VertexEnergy(regular_tissue(3, 4, seed=1)).kernels!r}")
    print()
    print("| space | cells | vertices | forces numpy | forces numba | speed-up | forces default | "
          "rhs numpy | rhs numba | speed-up | rhs default | J v numpy | J v numba | "
          "J v / rhs, numba | H values numpy | H values numba |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    worst = 0.0
    for space, sizes in (("plane", args.plane), ("sphere", args.sphere)):
        for size in sizes:
            t = tissue_for(space, size)
            res = measure(t, args.min_time, args.repeats)
            worst = max(worst, res["forces", "numba"]) if space == "plane" else worst
            f0, f1, fd, r0, r1, rd = (res[m, k] for m in ("forces", "rhs") for k in KERNELS)
            jv = (f"{res['jvp', 'numpy']:.0f} ns | {res['jvp', 'numba']:.1f} ns | "
                  f"{res['jvp', 'numba'] / r1:.2f}" if ("jvp", "numba") in res
                  else "- | - | -")
            jv += f" | {res['hess', 'numpy']:.0f} ns | {res['hess', 'numba']:.0f} ns"
            print(f"| {space} | {t.n_cells} | {t.n_vertices} | {f0:.0f} ns | {f1:.1f} ns | "
                  f"{f0 / f1:.1f}x | {fd:.1f} ns | {r0:.0f} ns | {r1:.1f} ns | {r0 / r1:.1f}x | "
                  f"{rd:.1f} ns | {jv} |", flush=True)
    if args.plane:
        print(f"\ntarget: forces <= {TARGET_NS:.0f} ns/vertex on the plane at every size "
              f"(worst numba: {worst:.1f} ns)")
    if not args.no_compile_time:
        print()
        print("| first evaluate in a fresh process (494 cells) | seconds |")
        print("|---|---|")
        with tempfile.TemporaryDirectory() as cache:
            numpy_s, imports = first_call("numpy", cache)
            cold, _ = first_call("numba", cache)
            warm, _ = first_call("numba", cache)
        print(f"| numpy | {numpy_s:.3f} |")
        print(f"| numba, cold cache (import numba, compile, call) | {cold:.2f} |")
        print(f"| numba, warm cache (import numba, load, call) | {warm:.2f} |")
        print(f"| (imports of vertexpulse and the tissue, before either) | {imports:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
