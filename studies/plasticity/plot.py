"""Maps and time evolutions of the plasticity study (paper Sec. IV C, Figs. 6-9 B, C).

    python studies/plasticity/plot.py [--maps MAPS] [--evolution EVOLUTION] [--out DIR]

``plasticity_maps.png``: for (nu_A, nu_P) = (1, 0) and (0, 1) and both activities, the maps of
<R>, <Q>, <R_max>, <Q_max>, <tau_Rmax>, <tau_Qmax> over the 25 targets, with the <Q> = 0 contour
and its straight-line fit where <Q> changes sign. ``plasticity_evolution.png``: R(t), Q(t) of one
cell at two (p, j) points with no plasticity, nu_A and nu_P, and the cell's outline at t_relax
and t_final. ``tables.md``: the contour fits and the claim-by-claim numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from vertexpulse.io import artefacts
from vertexpulse.io import atomic_path
from vertexpulse.plot import plot_pj_map
from vertexpulse.paper import failure_marks


HERE = Path(__file__).resolve().parent

COLUMNS = [("mean_R_final", "⟨R⟩"), ("mean_Q_final", "⟨Q⟩"), ("mean_R_max", "⟨R_max⟩"),
           ("mean_Q_max", "⟨Q_max⟩"), ("mean_t_R_max", "⟨τ_Rmax⟩"), ("mean_t_Q_max", "⟨τ_Qmax⟩")]
CASE_LABEL = {"none": "no plasticity", "nu_A": "ν_A = 1", "nu_P": "ν_P = 1"}
CASE_COLOR = {"none": "C0", "nu_A": "C2", "nu_P": "C1"}


def zero_contour(q: xr.DataArray):
    """Vertices of the <Q> = 0 contour in (p, j) and the fit j = a + b p, or None."""
    vals = q.transpose("j", "p").values.astype(float)
    if not (np.nanmin(vals) < 0 < np.nanmax(vals)):
        return None
    fig = Figure()
    cs = fig.subplots().contour(q.p.values, q.j.values, vals, levels=[0.0])
    segs = [s for s in cs.allsegs[0] if len(s)]
    if not segs:
        return None
    pts = np.concatenate(segs)
    if len(pts) < 2 or np.ptp(pts[:, 0]) == 0:
        return pts, None
    b, a = np.polyfit(pts[:, 0], pts[:, 1], 1)
    return pts, (a, b)


def maps_figure(maps, tissue="voronoi"):
    m = maps.sel(tissue=tissue)
    rows = [(c, a) for c in ("nu_A", "nu_P") for a in ("medial", "perimeter")]
    fig = Figure(figsize=(22, 13), layout="constrained")
    axes = fig.subplots(len(rows), len(COLUMNS))
    fits = {}
    for row, (case, activity) in zip(axes, rows):
        ma = m.sel(case=case, activity=activity)
        degenerate = ma.degenerate.astype(str) != ""
        for ax, (var, label) in zip(row, COLUMNS):
            center = 0.0 if var in ("mean_Q_final", "mean_Q_max") else None
            mesh = plot_pj_map(ma[var], ax, cmap="RdBu_r" if center is not None else "viridis",
                          center=center, hatch=degenerate, marks=failure_marks(ma))
            fig.colorbar(mesh, ax=ax, shrink=0.8)
            ax.set_title(f"{CASE_LABEL[case]}, {activity}: {label}", fontsize=9)
            if var == "mean_Q_final":
                res = zero_contour(ma[var].where(~degenerate))
                if res is not None:
                    pts, fit = res
                    ax.plot(pts[:, 0], pts[:, 1], ".", color="w", ms=3)
                    if fit is not None:
                        pp = np.geomspace(ma.p.values[0], ma.p.values[-1], 50)
                        ax.plot(pp, fit[0] + fit[1] * pp, "k--", lw=1)
                        ax.set_ylim(ma.j.values[0] - 0.02, ma.j.values[-1] + 0.02)
                    fits[(case, activity)] = fit
    fig.suptitle(f"{tissue} tissue, α = 0.5; white dots: ⟨Q⟩ = 0 contour, dashed: its linear "
                 "fit; hatched: degenerate j = 0", fontsize=11)
    return fig, fits


def _outline(ev, sel, k):
    pos = ev.snapshot_position.isel(sel).isel(snapshot_time=k).values
    cell = int(ev.attrs["cell"])
    verts = ev.cell_vertices.values[cell]
    verts = verts[np.isfinite(verts) & (verts >= 0)].astype(int)
    shifts = ev.cell_shifts.values[cell][: len(verts)]
    box = ev.box_size.values if "box_size" in ev else np.zeros(2)
    poly = pos[verts] + shifts * box
    return np.vstack([poly, poly[:1]])


def evolution_figure(ev):
    points = list(ev.point.values)
    fig = Figure(figsize=(6 * len(points), 11), layout="constrained")
    axes = fig.subplots(3 * 2, len(points), squeeze=False)
    for col, point in enumerate(points):
        for ia, activity in enumerate(ev.activity.values):
            ax_r, ax_q, ax_o = axes[3 * ia:3 * ia + 3, col]
            ref = None
            for case in ev.case.values:
                sel = dict(point=col, case=list(ev.case.values).index(case), activity=ia)
                after = ev.time.values >= ev.attrs["t_relax"]
                t = ev.time.values[after]
                ax_r.plot(t, ev.R.isel(sel).values[after], color=CASE_COLOR[str(case)],
                          label=CASE_LABEL[str(case)])
                ax_q.plot(t, ev.Q.isel(sel).values[after], color=CASE_COLOR[str(case)])
                if ref is None:
                    ref = _outline(ev, sel, 0)
                    ax_o.fill(ref[:, 0], ref[:, 1], color="0.8", label="t_relax")
                fin = _outline(ev, sel, 1)
                ax_o.plot(fin[:, 0], fin[:, 1], color=CASE_COLOR[str(case)])
            ax_r.set_title(f"{point}, {activity} activity", fontsize=10)
            ax_r.set_ylabel("R_c(t)")
            ax_q.set_ylabel("Q_c(t)")
            ax_q.set_xlabel("time")
            ax_o.set_aspect("equal")
            ax_o.set_title("outline: t_relax (grey), t_final (colours)", fontsize=9)
            ax_r.legend(fontsize=7)
    return fig


def tables(maps, fits) -> str:
    m = maps.sel(tissue="voronoi")
    ok = m.degenerate.astype(str) == ""
    lines = ["## ⟨Q⟩ = 0 contours (fit j = a + b p)", "", "| case | activity | a | b |",
             "|---|---|---|---|"]
    for (case, activity), fit in fits.items():
        lines.append(f"| {case} | {activity} | "
                     + (f"{fit[0]:.4f} | {fit[1]:.4f} |" if fit is not None else "— | — |"))
    lines += ["", "## Claims, over the non-degenerate points of the irregular tissue", ""]

    def frac(cond):
        return f"{int((cond & ok).sum())}/{int(ok.sum())}"

    none, nua, nup = (m.sel(case=c) for c in ("none", "nu_A", "nu_P"))
    med, per = "medial", "perimeter"
    lines += [
        f"- medial activity, ν_P = 1 (non-active parameter plastic): ⟨R⟩ above the non-plastic "
        f"⟨R⟩ at {frac(nup.sel(activity=med).mean_R_final > none.sel(activity=med).mean_R_final)}"
        " points",
        f"- perimeter activity, ν_A = 1 (non-active parameter plastic): ⟨R⟩ above non-plastic at "
        f"{frac(nua.sel(activity=per).mean_R_final > none.sel(activity=per).mean_R_final)}",
        f"- medial activity, ν_A = 1 (active parameter plastic): ⟨R_max⟩ below the non-plastic "
        f"⟨R⟩ at {frac(nua.sel(activity=med).mean_R_max < none.sel(activity=med).mean_R_final)};"
        f" median ⟨τ_Rmax⟩ = {float(nua.sel(activity=med).mean_t_R_max.where(ok).median()):.3g}",
        f"- perimeter activity, ν_P = 1 (active parameter plastic): ⟨R_max⟩ below non-plastic at "
        f"{frac(nup.sel(activity=per).mean_R_max < none.sel(activity=per).mean_R_final)}; median "
        f"⟨τ_Rmax⟩ = {float(nup.sel(activity=per).mean_t_R_max.where(ok).median()):.3g}",
        f"- medial activity: ⟨Q⟩ below the non-plastic ⟨Q⟩ with ν_A at "
        f"{frac(nua.sel(activity=med).mean_Q_final < none.sel(activity=med).mean_Q_final)}, with "
        f"ν_P at {frac(nup.sel(activity=med).mean_Q_final < none.sel(activity=med).mean_Q_final)};"
        f" negative ⟨Q⟩ at {frac(nua.sel(activity=med).mean_Q_final < 0)} (ν_A), "
        f"{frac(nup.sel(activity=med).mean_Q_final < 0)} (ν_P)",
        f"- perimeter activity: ⟨Q⟩ above the non-plastic ⟨Q⟩ with ν_A at "
        f"{frac(nua.sel(activity=per).mean_Q_final > none.sel(activity=per).mean_Q_final)}, "
        f"with ν_P at "
        f"{frac(nup.sel(activity=per).mean_Q_final > none.sel(activity=per).mean_Q_final)}",
        f"- perimeter activity: ⟨Q⟩ > 0 with ν_A at {frac(nua.sel(activity=per).mean_Q_final > 0)}"
        f"; ⟨Q⟩ < 0 with ν_P at {frac(nup.sel(activity=per).mean_Q_final < 0)}",
        f"- monotonic contraction when the non-active parameter is plastic (⟨τ_Rmax⟩ within 0.1 "
        f"of t_final - t_relax): medial/ν_P at {frac(nup.sel(activity=med).mean_t_R_max > 4.9)}, "
        f"perimeter/ν_A at {frac(nua.sel(activity=per).mean_t_R_max > 4.9)}",
        f"- failed target runs: ν_A {int(nua.n_failed.sum())}, ν_P {int(nup.n_failed.sum())}", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=Path, default=HERE.parent / "nonlinear" / "maps.nc")
    ap.add_argument("--evolution", type=Path, default=HERE / "evolution.nc")
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args(argv)
    with xr.open_dataset(args.maps) as ds:
        maps = ds.load()
    with xr.open_dataset(args.evolution) as ds:
        ev = ds.load()
    fig, fits = maps_figure(maps)
    p_maps, p_ev = artefacts.derived(args.maps), artefacts.derived(args.evolution)
    with atomic_path(args.out / "plasticity_maps.png") as tmp:
        fig.savefig(tmp, dpi=90, format="png", metadata=artefacts.png_metadata(p_maps))
    with atomic_path(args.out / "plasticity_evolution.png") as tmp:
        evolution_figure(ev).savefig(tmp, dpi=90, format="png",
                                     metadata=artefacts.png_metadata(p_ev))
    with atomic_path(args.out / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(maps, fits), p_maps))
    print(f"wrote {args.out}/plasticity_maps.png, plasticity_evolution.png and tables.md")


if __name__ == "__main__":
    main()
