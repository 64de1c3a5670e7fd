"""Jacobian products and preconditioners of CVODE/GMRES on the 494-cell protocol, side by side.

    python benchmarks/bench_jtimes.py [--repeats 5]

The protocol of ``bench_protocol.py`` (a) (494-cell irregular tissue, relax to 5, step
alpha = 0.5 on the central cell to 10, both activities) with the default solver (difference-
quotient products), exact products, lagged sparse products (``jtimes = "lagged"``) without a
preconditioner, with block-Jacobi and with ILU, and explicit Euler dt = 0.01. Repeats are
interleaved (every solver once per round, best round kept) so that the load of the machine
hits all of them alike. Errors against the same tight CVODE reference as ``bench_protocol.py``:
final positions (max abs) and the target's R and Q; ``x Euler`` is Euler's wall over the row's.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

from bench_protocol import default_options, protocol_model, reference, response
from vertexpulse import SolverOptions, integrate
from vertexpulse.tissue import voronoi_tissue


def variants() -> list[tuple[str, SolverOptions]]:
    dflt = default_options()
    return [("default", dflt),
            ("exact", dataclasses.replace(dflt, jtimes="exact")),
            ("lagged", dataclasses.replace(dflt, jtimes="lagged")),
            ("lagged+block-jacobi", dataclasses.replace(dflt, jtimes="lagged",
                                                        preconditioner="block-jacobi")),
            ("lagged+ilu", dataclasses.replace(dflt, jtimes="lagged", preconditioner="ilu")),
            ("euler", SolverOptions(method="euler", dt=0.01))]


def run(repeats: int) -> list[dict]:
    tissue = voronoi_tissue(494, seed=1)
    target = tissue.central_cell()
    rows = []
    for activity in ("perimeter", "medial"):
        m = protocol_model(tissue, target, activity)
        outs = [5.0, 10.0]
        ref = reference(m)
        r_ref, q_ref = response(m, ref, target)
        best, last = {}, {}
        for _ in range(repeats):
            for name, opt in variants():
                t0 = time.perf_counter()
                tr = integrate(m, opt, outs)
                best[name] = min(best.get(name, np.inf), time.perf_counter() - t0)
                last[name] = (opt, tr)
        for name, (opt, tr) in last.items():
            r, q = response(m, tr, target)
            c = tr.counters
            rows.append(dict(activity=activity, name=name, label=opt.label, wall=best[name],
                             steps=c["steps"], rhs=c["rhs_evals"], products=c.get("jtimes", 0),
                             jac=c["jac_evals"], pos=np.abs(tr.states[-1] - ref.states[-1]).max(),
                             R=abs(r - r_ref), Q=abs(q - q_ref)))
    return rows


def table(rows: list[dict]) -> str:
    euler = {r["activity"]: r["wall"] for r in rows if r["name"] == "euler"}
    out = ["| activity | solver | wall [s] | x Euler | steps | RHS | J v | J | pos err | R err "
           "| Q err |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['activity']} | {r['label']} | {r['wall']:.3f} | "
                   f"{euler[r['activity']] / r['wall']:.1f} | {r['steps']} | {r['rhs']} | "
                   f"{r['products']} | {r['jac']} | {r['pos']:.1e} | {r['R']:.1e} | "
                   f"{r['Q']:.1e} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    # Euler dt = 0.01 is above its stability limit at t = 0 on this tissue (the edges that
    # make it so lengthen in the first steps; studies/work_precision/README.md)
    warnings.filterwarnings("ignore", message="Euler dt = ", category=RuntimeWarning)
    print(table(run(args.repeats)))


if __name__ == "__main__":
    main()
