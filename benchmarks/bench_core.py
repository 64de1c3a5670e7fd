"""Benchmark of the hot paths: forces (energy + gradient) and the sparse Jacobian.

Run as ``python benchmarks/bench_core.py`` (``--help`` for options). On the noisy regular periodic
tissues ``regular_tissue(19, 26)`` (494 cells), ``(50, 100)`` (5 000) and ``(200, 250)`` (50 000),
with ``K_A = 1``, ``K_P = 0.5``, ``J = 0.1`` and ``A0``/``P0`` the initial areas/perimeters times
0.9/1.1 (so that every force term is non-zero), it measures

- ``force``: one :meth:`VertexEnergy.evaluate` (energy and gradient);
- ``jac``: one :meth:`VertexEnergy.hessian_values` plus :meth:`CSCAssembler.data`, the core of
  :meth:`VertexModel.jacobian`;
- ``rhs`` and ``jacobian``: the full :meth:`VertexModel.rhs` and :meth:`VertexModel.jacobian` with a
  protocol where ``nu_A = 1`` (so ``A0`` is a state and the Jacobian has its extra blocks).

Each figure is the best of several repeats (``time.perf_counter``), each repeat running enough
calls to last at least ``--min-time`` seconds. Costs are printed per vertex, with the ratio of the
per-vertex cost of each size to that of the smallest, measured in the same run (1.0 = linear in
the number of cells). Timings are not asserted: the machine may be shared and noisy.

``--baseline DIR`` also loads the ``vertexpulse`` package found in ``DIR`` (an older tree, for
example ``git archive HEAD src | tar -x -C /tmp/base`` then ``--baseline /tmp/base/src``) under
another name and measures both, repeat by repeat in turn, so that the speed-up is measured under
the same load.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import math
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

SIZES = {494: (19, 26), 5000: (50, 100), 50000: (200, 250)}
TARGET_FORCE_NS = 150.0      # ns per vertex, forces
TARGET_JAC_US = 1.5          # µs per vertex, Jacobian
METRICS = ("force", "jac", "rhs", "jacobian")


def load_package(name: str = "vertexpulse", path: str | None = None) -> SimpleNamespace:
    """The modules the benchmark uses (the public sub-packages ``tissue``, ``physics``,
    ``space``, ``model``), from the installed package or from ``path/vertexpulse`` (imported as
    ``vp_baseline``; an older flat tree's modules ``builders``, ``energy``, ... are used as
    they are)."""
    if path is not None:
        root = Path(path).resolve() / "vertexpulse"
        spec = importlib.util.spec_from_file_location(
            "vp_baseline", root / "__init__.py", submodule_search_locations=[str(root)])
        mod = importlib.util.module_from_spec(spec)
        sys.modules["vp_baseline"] = mod
        spec.loader.exec_module(mod)
        name = "vp_baseline"
    pkg = importlib.import_module(name)
    # the public sub-packages of the layered package; an older flat tree has one module each
    flat = importlib.util.find_spec(f"{name}.space") is None
    where = {"builders": "tissue", "activity": "physics", "energy": "physics",
             "geometry": "space", "model": "model", "sparse": "physics"}
    mods = {k: importlib.import_module(f"{name}.{k if flat else v}") for k, v in where.items()}
    return SimpleNamespace(name=name, file=pkg.__file__, **mods)


def setup(n_cells: int, pkg: SimpleNamespace | None = None):
    """Tissue, energy, references, assembler, model and state for one size."""
    pkg = pkg or load_package()
    tissue = pkg.builders.regular_tissue(*SIZES[n_cells], seed=1)
    energy = pkg.energy.VertexEnergy(tissue, K_A=1.0, K_P=0.5, J=0.1)
    g0 = pkg.geometry.polygon_geometry(tissue.corner_positions(), tissue.topology)
    A0 = 0.9 * g0.area
    P0 = 1.1 * g0.perimeter
    r = np.array(tissue.vertices)
    rows, cols = energy.hessian_positions()
    n = 2 * tissue.n_vertices
    asm = pkg.sparse.CSCAssembler(rows, cols, (n, n))
    model = pkg.model.VertexModel(tissue, energy, pkg.activity.Protocol(t_final=1.0, nu_A=1.0),
                                  A0_init=A0, P0_init=P0)
    y = model.initial_state()
    return tissue, energy, r, A0, P0, asm, model, y


def kernels(n_cells: int, pkg: SimpleNamespace) -> tuple[int, int, dict]:
    """The four timed callables for one size: (cells, vertices, {metric: fn})."""
    tissue, energy, r, A0, P0, asm, model, y = setup(n_cells, pkg)
    state = energy.evaluate(r, A0, P0)
    data_out = np.empty(asm.nnz)
    jac_out = np.empty(model.assembler.nnz)
    rhs_out = np.empty(model.layout.size)
    seg = model.switches(0.0, 0.0)
    fns = {"force": lambda: energy.evaluate(r, A0, P0),
           "jac": lambda: asm.data(energy.hessian_values(state), data_out),
           "rhs": lambda: model.rhs(0.0, y, seg, rhs_out),
           "jacobian": lambda: model.jacobian(0.0, y, seg, jac_out)}
    return tissue.n_cells, tissue.n_vertices, fns


def calls_for(fn, min_time: float) -> int:
    """Calls of ``fn`` that last at least ``min_time`` seconds (after a warm-up call)."""
    fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-9)
    return max(1, math.ceil(min_time / one))


def run_block(fn, n: int) -> float:
    """Seconds per call over ``n`` calls."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def measure(n_cells: int, variants: dict, min_time: float, repeats: int) -> dict:
    """Best seconds per call per vertex, ``{variant: {metric: s}}``; variants take turns."""
    built = {name: kernels(n_cells, pkg) for name, pkg in variants.items()}
    res = {name: {"cells": c, "vertices": v} for name, (c, v, _) in built.items()}
    for metric in METRICS:
        calls = {name: calls_for(fns[metric], min_time) for name, (_, _, fns) in built.items()}
        best = {name: math.inf for name in built}
        for _ in range(repeats):
            for name, (_, _, fns) in built.items():
                best[name] = min(best[name], run_block(fns[metric], calls[name]))
        for name, (_, v, _) in built.items():
            res[name][metric] = best[name] / v
    return res


def table(rows: list[dict], title: str) -> str:
    base = rows[0]
    head = (f"{'cells':>7} {'vertices':>9} | {'force':>8} {'ratio':>5} | {'jac':>7} {'ratio':>5} | "
            f"{'rhs':>8} {'ratio':>5} | {'jacobian':>8} {'ratio':>5}")
    units = (f"{'':>7} {'':>9} | {'ns/v':>8} {'':>5} | {'µs/v':>7} {'':>5} | "
             f"{'ns/v':>8} {'':>5} | {'µs/v':>8} {'':>5}")
    lines = [title, head, units, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['cells']:>7} {r['vertices']:>9} | "
            f"{r['force'] * 1e9:8.0f} {r['force'] / base['force']:5.2f} | "
            f"{r['jac'] * 1e6:7.2f} {r['jac'] / base['jac']:5.2f} | "
            f"{r['rhs'] * 1e9:8.0f} {r['rhs'] / base['rhs']:5.2f} | "
            f"{r['jacobian'] * 1e6:8.2f} {r['jacobian'] / base['jacobian']:5.2f}")
    worst_f = max(r["rhs"] for r in rows) * 1e9
    worst_j = max(r["jacobian"] for r in rows) * 1e6
    lines.append(f"targets: forces <= {TARGET_FORCE_NS:.0f} ns/vertex (worst model.rhs "
                 f"{worst_f:.0f}), Jacobian <= {TARGET_JAC_US} µs/vertex (worst model.jacobian "
                 f"{worst_j:.2f})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES),
                    choices=list(SIZES), help="numbers of cells (default: all)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats per figure (best is kept)")
    ap.add_argument("--min-time", type=float, default=0.3, help="seconds per repeat")
    ap.add_argument("--baseline", metavar="DIR",
                    help="also measure the vertexpulse package in DIR, in turn with this one")
    args = ap.parse_args(argv)

    import scipy

    variants = {"current": load_package()}
    if args.baseline:
        variants = {"baseline": load_package(path=args.baseline), **variants}
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")
    for name, pkg in variants.items():
        print(f"  {name}: {pkg.file}")
    print(f"best of {args.repeats} repeats of >= {args.min_time} s; per-vertex costs; "
          "ratio = per-vertex cost / that of the smallest size (1.0 = linear)")
    rows = {name: [] for name in variants}
    for n in args.sizes:
        t0 = time.perf_counter()
        res = measure(n, variants, args.min_time, args.repeats)
        for name in variants:
            rows[name].append(res[name])
        print(f"  measured {n} cells in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    for name in variants:
        print()
        print(table(rows[name], f"[{name}]"))
    if args.baseline:
        print()
        print("speed-up (baseline time / current time, same run):")
        print(f"{'cells':>7} | " + " | ".join(f"{m:>8}" for m in METRICS))
        for b, c in zip(rows["baseline"], rows["current"]):
            print(f"{c['cells']:>7} | " + " | ".join(f"{b[m] / c[m]:8.2f}" for m in METRICS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
