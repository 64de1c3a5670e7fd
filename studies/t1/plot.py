"""Figures of the T1 study: T1-time error against rtol and dt, and the first rearrangement.

    python studies/t1/plot.py [--out DIR]

Reads ``results.nc`` (``run.py``) and reruns the scene ``studies/examples/t1.toml`` once with
its default solver (0.3 s) for the picture of the tissue before and after the first T1.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from vertexpulse.app import load_scene, run_scene
from vertexpulse.plot import cell_polygons, plot_tissue

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
SCENE = HERE.parent / "examples" / "t1.toml"
MARKERS = ("o", "s", "^", "v", "D")


def t1_times_figure(ds, path, prov=None):
    t_ref = ds.t_ref.values
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    rt = ds.rtol.values
    for m, ls in zip(ds.solver_method.values, ("-", "--")):
        for n in range(len(t_ref)):
            err = np.abs(ds.t1_time_rtol.sel(solver_method=m).values[:, n] - t_ref[n])
            ax1.loglog(rt, err, ls, marker=MARKERS[n], label=f"{m}, T1 {n}")
    ax1.loglog(rt, rt * 10, "k:", lw=1, label="slope 1")
    ax1.set_xlabel("rtol = atol")
    ax1.set_ylabel("|t_T1 − t_ref|")
    ax1.set_title("located T1 time (CVODE), reference BDF 1e-10")
    ax1.legend(fontsize=7, ncol=2)
    dt = ds.dt.values
    for n in range(len(t_ref)):
        err = np.abs(ds.t1_time_dt.values[:, n] - t_ref[n])
        ax2.loglog(dt, err, "-", marker=MARKERS[n], label=f"Euler, T1 {n}")
    ax2.loglog(dt, dt, "k:", lw=1, label="|error| = dt")
    bad = ds.n_t1_dt.values == 0
    for d in dt[bad]:
        ax2.axvline(d, color="r", lw=0.8, ls="--")
    if bad.any():
        ax2.text(dt[bad][0], ax2.get_ylim()[0] * 2, " unstable", color="r", fontsize=8,
                 rotation=90, va="bottom", ha="right")
    ax2.set_xlabel("dt")
    ax2.set_ylabel("|t_T1 − t_ref|")
    ax2.set_title("Euler T1 time (detected at step ends)")
    ax2.legend(fontsize=7)
    fig.savefig(path, dpi=150, metadata=artefacts.png_metadata(prov) if prov else None)


def rearrangement_figure(run_ds, path, prov=None):
    """Top row: the whole tissue just before and just after the first T1 and at t_final; bottom
    row: a zoom on the one T1 away from the periodic seam (the last, in the middle cluster),
    before and after it and at t_final."""
    times = run_ds.time.values
    t1 = run_ds.t1_time.values

    def around(t):
        return float(times[times < t].max()), float(times[times > t].min())

    zoom = int(len(t1) - 1)
    cells = [int(c) for c in run_ds.t1_cells.values[zoom]]
    zb, za = around(t1[zoom])
    polys = cell_polygons(run_ds, int(np.argmin(np.abs(times - zb))))
    centre = np.mean([polys[c].mean(axis=0) for c in cells], axis=0)
    fig = Figure(figsize=(13, 8.5), layout="constrained")
    axes = fig.subplots(2, 3)
    b0, a0 = around(t1[0])
    rows = ((b0, a0, float(times[-1])), (zb, za, float(times[-1])))
    what = (("before T1 0", "after T1 0", f"final, {len(t1)} T1s"),
            (f"before T1 {zoom}", f"after T1 {zoom}", "final"))
    for row in range(2):
        for col, t in enumerate(rows[row]):
            ax = axes[row, col]
            plot_tissue(run_ds, t, ax=ax, vlim=0.8, colorbar=(col == 2))
            ax.set_title(f"{ax.get_title()}: {what[row][col]}")
            if row == 1:
                ax.set_xlim(centre[0] - 1.8, centre[0] + 1.8)
                ax.set_ylim(centre[1] - 1.8, centre[1] + 1.8)
    fig.suptitle("studies/examples/t1.toml: perimeter activity alpha_P = 0.9 on cells "
                 "20, 21, 26 and 44, 45, 2 from t = 1 (thick outlines); new edges in amber "
                 f"(T1 {zoom}: cells {cells[0]}, {cells[1]} lose, {cells[2]}, {cells[3]} "
                 "gain)", fontsize=10)
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(prov) if prov else None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args(argv)
    ds = xr.open_dataset(args.out / "results.nc")
    t1_times_figure(ds, args.out / "t1_times.png", artefacts.derived(args.out / "results.nc"))
    _, run_ds, built = run_scene(load_scene(SCENE))
    prov = artefacts.provenance(t1=built.t1, solver=built.options, scene=SCENE.read_text())
    rearrangement_figure(run_ds, args.out / "rearrangement.png", prov)
    print(f"wrote {args.out / 't1_times.png'} and {args.out / 'rearrangement.png'}")


if __name__ == "__main__":
    main()
