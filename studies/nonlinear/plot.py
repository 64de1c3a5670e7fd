"""Maps of the nonlinear study (paper Sec. IV B, Figs. 6-7 A).

    python studies/nonlinear/plot.py [maps.nc] [--out DIR]

For each tissue: rows = medial and perimeter activity, columns = <R>, std R, <tau_R>, <Q>,
std Q, <tau_Q> over the 25 targets at t_final, no plasticity. Degenerate points (j = 0, the
initial tissue is an exact minimum) are hatched; points where target runs failed (an edge
collapsed or a T1 was refused, a cell inverted) show the number of failed runs; on the tau maps,
the number of targets whose exponential fit failed follows a slash. Also writes ``tables.md`` with the
claim-by-claim numbers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from vertexpulse.io import atomic_path
from vertexpulse.plot import plot_pj_map
from vertexpulse.paper import failure_marks

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
COLUMNS = [("mean_R_final", "⟨R⟩"), ("std_R_final", "std R"), ("mean_tau_R", "⟨τ_R⟩"),
           ("mean_Q_final", "⟨Q⟩"), ("std_Q_final", "std Q"), ("mean_tau_Q", "⟨τ_Q⟩")]


def figure(maps, tissue, case="none"):
    m = maps.sel(tissue=tissue, case=case)
    fig = Figure(figsize=(22, 7), layout="constrained")
    axes = fig.subplots(2, len(COLUMNS))
    for row, activity in zip(axes, m.activity.values):
        ma = m.sel(activity=activity)
        degenerate = ma.degenerate.astype(str) != ""
        for ax, (var, label) in zip(row, COLUMNS):
            center = 0.0 if var == "mean_Q_final" else None
            mesh = plot_pj_map(ma[var], ax, cmap="RdBu_r" if center is not None else "viridis",
                          center=center, hatch=degenerate,
                          marks=failure_marks(ma, var[-1] if var.startswith("mean_tau") else None))
            fig.colorbar(mesh, ax=ax, shrink=0.8)
            ax.set_title(f"{activity}: {label}", fontsize=10)
    fig.suptitle(f"{tissue} tissue, α = 0.5, no plasticity, t_final = 10 (hatched: degenerate "
                 "j = 0; numbers: failed runs, on τ maps / failed exponential fits of the 25)",
                 fontsize=11)
    return fig


def tables(maps) -> str:
    lines = []
    for tissue in maps.tissue.values:
        m = maps.sel(tissue=tissue, case="none")
        ok = m.degenerate.astype(str) == ""
        med, per = m.sel(activity="medial"), m.sel(activity="perimeter")
        ratio = (per.mean_R_final / med.mean_R_final).where(ok)
        lines += [f"## {tissue} tissue (no plasticity), over the non-degenerate points", "",
                  "| quantity | min | median | max |", "|---|---|---|---|"]
        rows = {
            "⟨R⟩ perimeter / ⟨R⟩ medial": ratio,
            "⟨Q⟩ medial": med.mean_Q_final.where(ok),
            "⟨Q⟩ perimeter": per.mean_Q_final.where(ok),
            "⟨τ_R⟩ medial": med.mean_tau_R.where(ok),
            "⟨τ_R⟩ perimeter": per.mean_tau_R.where(ok),
            "⟨τ_Q⟩ / ⟨τ_R⟩ medial": (med.mean_tau_Q / med.mean_tau_R).where(ok),
            "⟨τ_Q⟩ / ⟨τ_R⟩ perimeter": (per.mean_tau_Q / per.mean_tau_R).where(ok),
        }
        for name, da in rows.items():
            v = da.values[np.isfinite(da.values)]
            if v.size:
                lines.append(f"| {name} | {v.min():.3g} | {np.median(v):.3g} | {v.max():.3g} |")
        n_pts = int(ok.sum())
        frac = lambda cond: f"{int((cond & ok).sum())}/{n_pts}"  # noqa: E731
        lines += ["", f"- points with ⟨R⟩ perimeter > ⟨R⟩ medial: {frac(ratio > 1)}",
                  f"- points with ⟨Q⟩ medial > 0: {frac(med.mean_Q_final > 0)}; "
                  f"⟨Q⟩ perimeter < 0: {frac(per.mean_Q_final < 0)}",
                  f"- points with ⟨τ_R⟩ perimeter < ⟨τ_R⟩ medial: "
                  f"{frac(per.mean_tau_R < med.mean_tau_R)}",
                  f"- points with ⟨τ_Q⟩ > ⟨τ_R⟩: medial {frac(med.mean_tau_Q > med.mean_tau_R)}, "
                  f"perimeter {frac(per.mean_tau_Q > per.mean_tau_R)}",
                  f"- failed target runs: {int(m.n_failed.sum())} of "
                  f"{int((m.n_failed + m.n_ok).sum())}; failed fits (R, Q): "
                  f"{int(m.fit_failed_R.sum())}, {int(m.fit_failed_Q.sum())}", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("maps", nargs="?", type=Path, default=HERE / "maps.nc")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or HERE
    with xr.open_dataset(args.maps) as ds:
        maps = ds.load()
    prov = artefacts.derived(args.maps)
    for tissue in maps.tissue.values:
        with atomic_path(out / f"nonlinear_{tissue}.png") as tmp:
            figure(maps, str(tissue)).savefig(tmp, dpi=100, format="png",
                                              metadata=artefacts.png_metadata(prov))
    with atomic_path(out / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(maps), prov))
    print(f"wrote {out}/nonlinear_*.png and tables.md")


if __name__ == "__main__":
    main()
