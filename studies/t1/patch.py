"""T1 study, the 16-cell patch: the located T1 time of every method against a tight reference
(the table "method | T1 time − reference" of the repository README, T1 section).

    python studies/t1/patch.py [--quick] [--out DIR]

The scene of ``tests/test_t1_events.py``: a 16-cell regular periodic tissue without noise
(``regular_tissue(4, 4, noise=0)``), K_A = K_P = 1, J = 0, step perimeter activity
alpha_P = 0.9 on cells 5 and 6 from t = 0 to t = 1 (outputs every 0.1); their shared junction
closes and swaps once, at t ≈ 0.3965227 (reference: CVODE BDF with the sparse direct solver,
rtol = atol = 1e-11, as the README says). Each method's T1 time minus the reference's: CVODE
BDF (sparse) and Adams (GMRES) at rtol = atol 1e-5, 1e-7, 1e-9, SciPy's DOP853 at 1e-6 and 1e-9, explicit Euler
(guard off, outputs to t = 0.4) at dt 1e-3 ... 1.25e-4. T1s at the package defaults (l_T1 0.01,
l_new 0.015 x the mean initial edge).

Writes ``results_patch.nc`` and ``tables_patch.md`` next to this file (or in ``--out``;
``--quick``: one or two settings per method, ``results_patch_quick.nc``,
``tables_patch_quick.md``); the README block ``patch`` of this folder's README (full run into
this folder only). About 20 s.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse import io
from vertexpulse.model import VertexModel
from vertexpulse.physics import Protocol, VertexEnergy
from vertexpulse.solve import SolverOptions, T1Options, integrate
from vertexpulse.tissue import regular_tissue

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
OUTS = np.linspace(0.0, 1.0, 11)
TARGETS = (5, 6)
RTOL_REF = 1e-11
T1 = T1Options()

#: label -> (method, setting, options) of every run.
RUNS = {
    "CVODE BDF": [("cvode-bdf", r, dict(linear_solver="sparse")) for r in (1e-5, 1e-7, 1e-9)],
    "CVODE Adams": [("cvode-adams", r, {}) for r in (1e-5, 1e-7, 1e-9)],
    "DOP853": [("scipy-dop853", r, {}) for r in (1e-6, 1e-9)],
    "Euler": [("euler", dt, {}) for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4)],
}
QUICK = {"CVODE BDF": [0, 1], "CVODE Adams": [0], "DOP853": [0], "Euler": [1]}


def model():
    t = regular_tissue(4, 4, noise=0.0)
    e = VertexEnergy(t, 1.0, 1.0, 0.0)
    pr = Protocol(t_final=float(OUTS[-1]), t_relax=0.0, target_cells=TARGETS, alpha_P=0.9)
    return VertexModel(t, e, pr)


def options(method, setting, kw):
    if method == "euler":
        return SolverOptions(method="euler", dt=setting, euler_guard=False)
    return SolverOptions(method=method, rtol=setting, atol=setting, **kw)


def first_t1(method, setting, kw):
    """(T1 time or NaN, number of T1s, status, steps) of one run."""
    outs = OUTS[:5] if method == "euler" else OUTS
    tr = integrate(model(), options(method, setting, kw), outs, t1=T1)
    t = tr.t1_events[0].time if tr.t1_events else math.nan
    return t, len(tr.t1_events), tr.status, int(tr.counters["steps"])


def compute(quick: bool) -> xr.Dataset:
    t_ref, n_ref, status_ref, steps_ref = first_t1("cvode-bdf", RTOL_REF,
                                                   dict(linear_solver="sparse"))
    rows = []
    for label, runs in RUNS.items():
        for i, (method, setting, kw) in enumerate(runs):
            if quick and i not in QUICK[label]:
                continue
            t, n, status, steps = first_t1(method, setting, kw)
            rows.append((label, method, setting, t, n, status, steps))
            print(f"  {label:12s} {setting:8.3g}: T1 at {t:.10f} ({t - t_ref:+.2e}), "
                  f"n_t1 {n}, {status}, {steps} steps", flush=True)
    ds = xr.Dataset(
        {"t1_time": (("run",), np.array([r[3] for r in rows]),
                     {"units": "1", "long_name": "located (or step-end) T1 time"}),
         "t1_error": (("run",), np.array([r[3] for r in rows]) - t_ref,
                      {"units": "1", "long_name": "T1 time minus the reference's"}),
         "n_t1": (("run",), np.array([r[4] for r in rows]), {"units": "1"}),
         "status": (("run",), np.array([r[5] for r in rows], dtype=str)),
         "steps": (("run",), np.array([r[6] for r in rows]), {"units": "1"}),
         "label": (("run",), np.array([r[0] for r in rows], dtype=str)),
         "method": (("run",), np.array([r[1] for r in rows], dtype=str)),
         "setting": (("run",), np.array([r[2] for r in rows]),
                     {"units": "1", "long_name": "rtol = atol, or Euler's dt"}),
         "t_ref": ((), t_ref, {"units": "1", "long_name": "reference T1 time (CVODE BDF "
                                                          "sparse, rtol = atol = 1e-11)"}),
         "n_t1_ref": ((), n_ref), "steps_ref": ((), steps_ref)},
        attrs={"title": "vertexpulse T1 study: the 16-cell patch", "rtol_ref": RTOL_REF,
               "quick": int(quick), "reference_status": status_ref})
    return ds


def sci(x, spec="+.1e"):
    """``x`` as the README writes it: 1e-5, −2.1e-4 (a typographic minus for the sign only)."""
    if not np.isfinite(x):
        return "—"
    mant, exp = format(x, spec).split("e")
    return f"{mant.replace('-', '−')}e{int(exp)}"


def setting(x) -> str:
    """A tolerance or step as 1e-5, 2.5e-4."""
    mant, exp = f"{x:e}".split("e")
    return f"{float(mant):g}e{int(exp)}"


def table(ds) -> str:
    """The README's table: one row per method, its settings and errors joined by ' / '."""
    lines = [f"Reference: CVODE BDF (sparse) rtol = atol = {ds.attrs['rtol_ref']:g}, "
             f"t = {float(ds.t_ref):.7f}; {int(ds.n_t1_ref)} T1 in every run unless said.", "",
             "| method | T1 time − reference |", "|---|---|"]
    for label in dict.fromkeys(ds.label.values.tolist()):
        sel = ds.where(ds.label == label, drop=True)
        name = "dt" if label == "Euler" else "rtol"
        settings = " / ".join(setting(s) for s in sel.setting.values)
        errs = " / ".join(sci(e) + ("" if n == 1 else f" ({int(n)} T1s)")
                          for e, n in zip(sel.t1_error.values, sel.n_t1.values))
        note = " (first order: the peers' T1 times depend on the step)" if label == "Euler" \
            else ""
        lines.append(f"| {label} {name} {settings} | {errs}{note} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--quick", action="store_true", help="one or two settings per method")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ds = compute(args.quick)
    ds.attrs["compute_s"] = time.perf_counter() - t0
    prov = artefacts.provenance(t1=T1, solver="per run: the variables method and setting; "
                                "reference CVODE BDF sparse rtol = atol = 1e-11")
    artefacts.stamp(ds, prov)
    sfx = "_quick" if args.quick else ""
    nc, md = args.out / f"results_patch{sfx}.nc", args.out / f"tables_patch{sfx}.md"
    io.write_dataset(ds, nc)
    text = table(ds)
    md.write_text(artefacts.with_footer("# T1 study: the 16-cell patch (`patch.py`)\n\n" + text,
                                        prov))
    if not args.quick and args.out.resolve() == HERE:
        artefacts.write_block(HERE / "README.md", "patch", text,
                              source="studies/t1/patch.py from results_patch.nc")
    print(f"wrote {nc} and {md} ({ds.attrs['compute_s']:.0f} s)")


if __name__ == "__main__":
    main()
