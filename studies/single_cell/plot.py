"""Figures and tables of the single-cell study.

    python studies/single_cell/plot.py [single_cell.nc] [--out DIR]

Writes, next to the dataset (or to ``--out``):

- ``single_cell_maps.png``: maps over (p, j) of the gauge-fixed amplitudes v1..v4, s, R and Q_c
  for medial and perimeter activity, with the closed-form threshold ``j_c`` overlaid;
- ``single_cell_regimes.png``: isotropic / anisotropic / collapsed regions (minimiser and closed
  form), and where perimeter activity contracts more than medial activity (v4 and R);
- ``single_cell_cuts.png``: cuts at fixed j against p, minimiser (markers) over the closed forms
  (lines; the band is the orientation-degenerate family);
- ``single_cell_orientation.png``: the energy against the orientation of the stretch at fixed
  principal stretches and relaxed, the family of degenerate minima, and the shapes;
- ``tables.md``: the tabulated (p, j) points and map-wide summaries.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure

from vertexpulse.io import atomic_path

from vertexpulse.io import artefacts
from vertexpulse.paper import (
    SingleCell,
    anisotropic_branch,
    closed_form_minimum,
    instability_threshold,
    stretch_matrix,
)

HERE = Path(__file__).resolve().parent
KIND_COLOURS = ["#9ecae1", "#fdae6b", "#bdbdbd"]          # isotropic, anisotropic, collapsed


def _alphas(ds, act):
    a = ds.sel(activity=act)
    return float(a.alpha_A), float(a.alpha_P)


def _edges(x, log=False):
    x = np.log(x) if log else np.asarray(x, float)
    mid = 0.5 * (x[1:] + x[:-1])
    e = np.concatenate([[2 * x[0] - mid[0]], mid, [2 * x[-1] - mid[-1]]])
    return np.exp(e) if log else e


def _overlay(ax, ds, act, collapsed):
    p = ds.p.values
    jc = ds.j_c.sel(activity=act).values
    ok = jc >= ds.j.values[0]
    if ok.any():
        ax.plot(p[ok], np.minimum(jc[ok], ds.j.values[-1] * 1.02), "k-", lw=1.4,
                label=r"$j_c = 6p(\gamma-\sqrt{\beta})$")
    if collapsed.any():
        ax.contourf(p, ds.j.values, collapsed.T.astype(float), levels=[0.5, 1.5],
                    colors="none", hatches=["////"])
        ax.contour(p, ds.j.values, collapsed.T.astype(float), levels=[0.5], colors="0.3",
                   linewidths=0.8)
    ax.set_xscale("log")
    ax.set_ylim(ds.j.values[0], ds.j.values[-1])


def maps_figure(ds):
    cols = [("v1", "v1 (gauge-fixed; anisotropic:\none member of a degenerate family)", "RdBu_r",
             True),
            ("v2", "v2 (gauge-fixed; anisotropic:\none member of a degenerate family)", "RdBu_r",
             True),
            ("v3", "v3 (gauge, fixed to 0)", "RdBu_r", True), ("v4", "v4 (contraction)", "viridis",
                                                                False),
            ("s", r"$s=\sqrt{v_1^2+v_2^2}$", "magma", False), ("R", "R (net contraction)",
                                                              "viridis", False),
            ("Q_c", r"$Q_c=(b/a)_{before}-(b/a)_{after}$", "magma", False)]
    acts = list(ds.activity.values)
    fig = Figure(figsize=(3.0 * len(cols), 2.9 * len(acts) + 0.8), layout="constrained")
    axes = fig.subplots(len(acts), len(cols), squeeze=False, sharex=True, sharey=True)
    pe, je = _edges(ds.p.values, log=True), _edges(ds.j.values)
    masked = ds.where(ds.collapsed == 0)          # the collapsed corner is hatched instead
    for c, (name, title, cmap, sym) in enumerate(cols):
        vals = masked[name].values
        vmax = np.nanmax(np.abs(vals)) if np.isfinite(vals).any() else 1.0
        vmax = vmax if vmax > 1e-12 else 1.0
        vmin = -vmax if sym else min(0.0, np.nanmin(vals))
        for r, act in enumerate(acts):
            ax = axes[r, c]
            a = ds.sel(activity=act)
            mesh = ax.pcolormesh(pe, je, masked.sel(activity=act)[name].values.T, cmap=cmap,
                                 vmin=vmin, vmax=vmax, shading="flat")
            _overlay(ax, ds, act, a.collapsed.values == 1)
            if name == "v3":
                ax.text(0.5, 0.5, r"$\equiv 0$" + "\n(rotation is a gauge)",
                        transform=ax.transAxes, ha="center", va="center", fontsize=9)
            if r == 0:
                ax.set_title(title, fontsize=9)
            if c == 0:
                aA, aP = _alphas(ds, act)
                ax.set_ylabel(f"{act} (α_A={aA:g}, α_P={aP:g})\nj = J/(a³K_A)", fontsize=8)
            if r == len(acts) - 1:
                ax.set_xlabel("p = K_P/(a²K_A)", fontsize=8)
            ax.tick_params(labelsize=7)
        fig.colorbar(mesh, ax=axes[:, c], location="bottom", shrink=0.85, aspect=25, pad=0.02)
    axes[0, 0].legend(fontsize=6.5, loc="upper left")
    fig.suptitle("Isolated active hexagon: gauge-fixed minimum of e(v1, v2, v4). Black line: "
                 "closed-form threshold j_c (anisotropic below it); hatched: the cell collapses "
                 "(det F → 0, R = 1). Perimeter activity: j_c = −3p < 0, isotropic everywhere.\n"
                 "The speckle of s, v4 and Q_c in the anisotropic region is the orientation "
                 "degeneracy: each point shows the family member the minimiser reached.",
                 fontsize=9)
    return fig


def regimes_figure(ds):
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    axes = fig.subplots(1, 4)
    pe, je = _edges(ds.p.values, log=True), _edges(ds.j.values)
    cmap = ListedColormap(KIND_COLOURS)
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3)
    for ax, act in zip(axes[:2], ds.activity.values):
        a = ds.sel(activity=act)
        kind = np.where(a.collapsed.values == 1, 2, a.anisotropic.values)
        ax.pcolormesh(pe, je, kind.T, cmap=cmap, norm=norm, shading="flat")
        bad = kind != a.kind_closed.values
        P, J = np.meshgrid(ds.p.values, ds.j.values, indexing="ij")
        if bad.any():
            ax.plot(P[bad], J[bad], "rx", ms=4, label="minimiser ≠ closed form")
        _overlay(ax, ds, act, np.zeros_like(bad))
        ax.contour(ds.p.values, ds.j.values, (a.kind_closed.values == 2).T.astype(float),
                   levels=[0.5], colors="k", linestyles="--", linewidths=1.0)
        ax.set_title(f"{act}: minimiser (colours),\nclosed form (lines): "
                     f"{int(bad.sum())} of {bad.size} points disagree", fontsize=9)
        ax.set_xlabel("p")
        ax.set_ylabel("j")
        for lab, col in zip(("isotropic", "anisotropic", "collapsed"), KIND_COLOURS):
            ax.plot([], [], "s", color=col, label=lab)
        ax.plot([], [], "k--", label="closed-form collapse boundary")
        ax.legend(fontsize=6.5, loc="upper left", framealpha=0.9)
    med, per = ds.sel(activity="medial"), ds.sel(activity="perimeter")
    for ax, name, title in ((axes[2], "v4", "v4(perimeter) − v4(medial)"),
                            (axes[3], "R", "R(perimeter) − R(medial)")):
        d = (per[name] - med[name]).values
        d[(med.collapsed.values == 1) | (per.collapsed.values == 1)] = np.nan   # hatched
        lim = np.nanmax(np.abs(d))
        m = ax.pcolormesh(pe, je, d.T, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="flat")
        ax.contour(ds.p.values, ds.j.values, d.T, levels=[0.0], colors="k", linewidths=1.2)
        _overlay(ax, ds, "medial", med.collapsed.values == 1)
        ax.set_title(title + "\nred: perimeter contracts more; black: 0\n"
                     "(curve: medial j_c; hatched: medial collapses)", fontsize=8.5)
        ax.set_xlabel("p")
        fig.colorbar(m, ax=ax, shrink=0.9)
    return fig


def cuts_figure(ds, j_cuts=(0.0, 0.1, 0.3)):
    fig = Figure(figsize=(15, 3.8 * len(j_cuts)), layout="constrained")
    axes = fig.subplots(len(j_cuts), 4, squeeze=False)
    pf = np.geomspace(ds.p.values[0], ds.p.values[-1], 300)
    for r, jq in enumerate(j_cuts):
        jv = float(ds.j.values[np.argmin(np.abs(ds.j.values - jq))])
        for ci, act in enumerate(ds.activity.values):
            col = f"C{ci}"
            a = ds.sel(activity=act, j=jv)
            aA, aP = _alphas(ds, act)
            cl = {k: np.full((len(pf), 2), np.nan) for k in ("v4", "s", "R", "Q_c")}
            for i, p in enumerate(pf):
                cell = SingleCell(p, jv, aA, aP)
                cf = closed_form_minimum(cell)
                if cf.kind == "isotropic":
                    lam = cf.isotropic.lam
                    for k, val in (("v4", 1 - lam), ("s", 0.0), ("R", 1 - lam ** 2),
                                   ("Q_c", 0.0)):
                        cl[k][i] = val
                elif cf.kind == "anisotropic":
                    fam = anisotropic_branch(cell, [0.0, np.pi / 6])
                    cl["v4"][i] = 1 - 0.5 * (fam.sigma1 + fam.sigma2)
                    cl["s"][i] = 0.5 * (fam.sigma1 - fam.sigma2)
                    cl["R"][i] = aA
                    cl["Q_c"][i] = 1 - fam.sigma2 / fam.sigma1
                else:
                    cl["R"][i] = cl["v4"][i] = 1.0
            for c, k in enumerate(("v4", "s", "R", "Q_c")):
                ax = axes[r, c]
                lo, hi = np.fmin(cl[k][:, 0], cl[k][:, 1]), np.fmax(cl[k][:, 0], cl[k][:, 1])
                ax.plot(pf, lo, "-", color=col, lw=1.2,
                        label=f"{act}: closed form" if c == 0 else None)
                ax.fill_between(pf, lo, hi, color=col, alpha=0.3, lw=0)
                ax.plot(ds.p.values, a[k].values, "o", color=col, ms=3.5, mfc="none",
                        label=f"{act}: minimiser" if c == 0 else None)
                ax.set_xscale("log")
                ax.set_title(f"{k} at j = {jv:g}", fontsize=9)
                ax.set_xlabel("p")
                jc = float(instability_threshold(1.0, aA, aP))
                if jc > 0 and jv > 0:
                    ax.axvline(jv / jc, color=col, ls=":", lw=1)
        axes[r, 0].legend(fontsize=7)
    fig.suptitle("Cuts at fixed j (dotted: p where j = j_c for medial activity). Bands: the "
                 "family of degenerate minima, from the stretch across the flat sides (φ = 0) "
                 "to the stretch towards a vertex (φ = π/6)", fontsize=9)
    return fig


def orientation_figure(ds):
    fig = Figure(figsize=(15, 4.2), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    if "example_fixed_energy" not in ds:
        return fig
    p, j = ds.attrs["example_p"], ds.attrs["example_j"]
    emin = float(ds.attrs["example_closed_energy"])
    deg = np.degrees
    ax1.semilogy(deg(ds.phi_fixed), np.maximum(ds.example_fixed_energy - emin, 1e-18), "-",
                 label="fixed principal stretches (those found)")
    ax1.semilogy(deg(ds.phi_relaxed), np.maximum(np.abs(ds.example_relaxed_energy - emin),
                                                 1e-18), "o-", ms=3,
                 label="relaxed over the stretches at each φ")
    ax1.axhline(1e-10, color="gray", lw=0.8, ls="--")
    ax1.text(1, 1.5e-10, "orientation_tol", fontsize=7, color="gray")
    ax1.set_xlabel("orientation φ of the major stretch [deg] (0: across flats, 30: to a vertex)")
    ax1.set_ylabel(r"$e(\phi) - e_{min}$ (floored at 1e-18)")
    ax1.set_title(f"medial activity, p = {p:g}, j = {j:g}: the minimum's orientation\n"
                  "is exactly degenerate once the stretches relax", fontsize=9)
    ax1.legend(fontsize=7, loc="center right")
    ph = deg(ds.phi_relaxed)
    q = ds.example_relaxed_sigma2 / ds.example_relaxed_sigma1
    ax2.plot(ph, q, "o", ms=4, mfc="none", label="b/a, minimiser at fixed φ")
    ax2.plot(ph, ds.example_closed_sigma2 / ds.example_closed_sigma1, "-",
             label="b/a, closed form (σ1σ2 = β, P = P0 − J/K_P)")
    ax2.set_xlabel("φ [deg]")
    ax2.set_ylabel("b/a of the degenerate minimum")
    ax2b = ax2.twinx()
    ax2b.plot(ph, 1 - 0.5 * (ds.example_relaxed_sigma1 + ds.example_relaxed_sigma2), "C2-",
              label="v4")
    ax2b.set_ylabel("v4 (green)")
    ax2.set_title("the family of degenerate minima: same e and R = α_A,\n"
                  "slightly different shapes", fontsize=9)
    ax2.legend(fontsize=7, loc="upper left")
    # shapes
    r0 = SingleCell(p, j).reference_vertices
    poly = np.vstack([r0, r0[:1]])
    ax3.plot(poly[:, 0], poly[:, 1], "k--", lw=1, label="undeformed")
    cell = SingleCell(p, j, 0.5, 0.0)
    fam = anisotropic_branch(cell, [0.0, np.pi / 12, np.pi / 6])
    for k, (s1, s2, f) in enumerate(zip(fam.sigma1, fam.sigma2, fam.phi)):
        rr = r0 @ stretch_matrix(s1, s2, f).T
        rr = np.vstack([rr, rr[:1]])
        ax3.plot(rr[:, 0], rr[:, 1], "-", color=f"C{k}",
                 label=f"medial, φ = {np.degrees(f):.0f}° (b/a = {s2 / s1:.3f})")
    per = closed_form_minimum(SingleCell(p, j, 0.0, 0.5)).isotropic.lam
    rr = per * poly
    ax3.plot(rr[:, 0], rr[:, 1], "-", color="C3", lw=2, label=f"perimeter (λ = {per:.3f})")
    ax3.set_aspect("equal")
    ax3.legend(fontsize=7, loc="lower left")
    ax3.set_title(f"minima at p = {p:g}, j = {j:g} (medial: three members of the family)",
                  fontsize=9)
    return fig


def _fmt(x, f=".4f"):
    if not np.isfinite(x):
        return "—"
    out = format(x, f)
    return out[1:] if out.startswith("-") and float(out) == 0 else out     # no "-0.0000"


def tables(ds) -> str:
    out = ["## Tabulated points (minimiser; closed form in brackets)", "",
           "| activity | p | j | kind | v4 | s | σ1, σ2 | R [closed] | Q_c | Δe over φ, fixed "
           "stretches | Δe over φ, relaxed | Q family |", "|" + "---|" * 12]
    kinds = ("isotropic", "anisotropic", "collapsed")
    for act in ds.activity.values:
        for p in ds.point_p.values:
            for j in ds.point_j.values:
                a = ds.sel(activity=act, point_p=p, point_j=j)
                g = {k: float(a[f"point_{k}"]) for k in ("v4", "s", "sigma1", "sigma2", "R",
                                                         "R_closed", "Q_c",
                                                         "orientation_variation_fixed",
                                                         "orientation_variation_relaxed",
                                                         "Q_family_min", "Q_family_max")}
                kind = kinds[int(a.point_kind_closed)]
                fam = (f"{g['Q_family_min']:.3f}–{g['Q_family_max']:.3f}"
                       if np.isfinite(g["Q_family_min"]) else "—")
                out.append(f"| {act} | {p:g} | {j:g} | {kind} | {_fmt(g['v4'])} | "
                           f"{_fmt(g['s'], '.3g')} | {_fmt(g['sigma1'])}, {_fmt(g['sigma2'])} | "
                           f"{_fmt(g['R'])} [{_fmt(g['R_closed'])}] | {_fmt(g['Q_c'])} | "
                           f"{_fmt(g['orientation_variation_fixed'], '.2e')} | "
                           f"{_fmt(g['orientation_variation_relaxed'], '.1e')} | {fam} |")
    out += ["", "## Over the map", ""]
    for act in ds.activity.values:
        a = ds.sel(activity=act)
        ok = a.collapsed.values == 0
        an = a.anisotropic.values == 1
        iso = ok & ~an
        agree = np.where(a.collapsed.values == 1, 2, a.anisotropic.values) == a.kind_closed.values
        lam_err = np.nanmax(np.where(iso, np.abs(a.lam - a.lambda_iso).values, np.nan))
        out.append(f"- **{act}**: {int(an.sum())} anisotropic, {int(iso.sum())} isotropic, "
                   f"{int((~ok).sum())} collapsed of {an.size}; minimiser and closed-form kind "
                   f"agree at {int(agree.sum())}/{agree.size}; max s where isotropic "
                   f"{np.nanmax(np.where(iso, a.s.values, np.nan)):.1e}; max |λ − λ_iso| where "
                   f"isotropic {lam_err:.1e}; "
                   f"max |e − e_closed| {np.nanmax(np.abs(a.e - a.e_closed).values):.1e}.")
        if an.any():
            fixed = a.orientation_variation_fixed.values[an]
            out.append(f"  Anisotropic: R = {np.nanmin(a.R.values[an]):.12f} … "
                       f"{np.nanmax(a.R.values[an]):.12f}; s = {np.nanmin(a.s.values[an]):.3g} … "
                       f"{np.nanmax(a.s.values[an]):.3g}; v4 = {np.nanmin(a.v4.values[an]):.3f} … "
                       f"{np.nanmax(a.v4.values[an]):.3f}; Q_c = {np.nanmin(a.Q_c.values[an]):.3f}"
                       f" … {np.nanmax(a.Q_c.values[an]):.3f}; relaxed orientation variation ≤ "
                       f"{np.nanmax(a.orientation_variation_relaxed.values[an]):.1e} "
                       f"(all degenerate: {bool((a.orientation_degenerate.values[an] == 1).all())}"
                       f"); fixed-stretch variation {np.nanmin(fixed):.1e}"
                       f" … {np.nanmax(fixed):.1e}.")
        if iso.any():
            out.append(f"  Isotropic: v4 = {np.nanmin(a.v4.values[iso]):.3f} … "
                       f"{np.nanmax(a.v4.values[iso]):.3f}; R = {np.nanmin(a.R.values[iso]):.3f} … "
                       f"{np.nanmax(a.R.values[iso]):.3f}.")
    med, per = ds.sel(activity="medial"), ds.sel(activity="perimeter")
    both = (med.collapsed.values == 0) & (per.collapsed.values == 0)
    for k in ("v4", "R"):
        d = (per[k] - med[k]).values[both]
        out.append(f"- {k}(perimeter) > {k}(medial) at {int((d > 0).sum())}/{d.size} "
                   f"non-collapsed points; difference {d.min():+.3f} … {d.max():+.3f}.")
    if "gauge_v" in ds:
        out += ["", f"## Gauge: all four modes minimised from random starts "
                f"(p = {ds.attrs['gauge_p']:g}, j = {ds.attrs['gauge_j']:g})", "",
                "| activity | v3 range | spread of e | spread of v4 after gauge fixing | "
                "spread of s after gauge fixing |", "|---|---|---|---|---|"]
        for act in ds.activity.values:
            a = ds.sel(activity=act)
            v, vf = a.gauge_v.values, a.gauge_v_fixed.values
            s = np.hypot(vf[:, 0], vf[:, 1])
            out.append(f"| {act} | {v[:, 2].min():+.4f} … {v[:, 2].max():+.4f} | "
                       f"{np.ptp(a.gauge_e.values):.1e} | {np.ptp(vf[:, 3]):.1e} | "
                       f"{np.ptp(s):.1e} |")
    out.append("")
    out.append(f"Run: {ds.attrs.get('wall_seconds', float('nan')):.1f} s with "
               f"{ds.attrs.get('jobs', '?')} processes (quick = {ds.attrs.get('quick')}).")
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", type=Path, default=HERE / "single_cell.nc")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or args.results.parent
    out.mkdir(parents=True, exist_ok=True)
    with xr.open_dataset(args.results) as ds:
        ds = ds.load()
    written = []
    prov = artefacts.derived(args.results)
    for name, make in (("single_cell_maps.png", maps_figure),
                       ("single_cell_regimes.png", regimes_figure),
                       ("single_cell_cuts.png", cuts_figure),
                       ("single_cell_orientation.png", orientation_figure)):
        with atomic_path(out / name) as tmp:
            make(ds).savefig(tmp, dpi=110, format="png", metadata=artefacts.png_metadata(prov))
        written.append(name)
    with atomic_path(out / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(ds), prov))
    written.append("tables.md")
    print(f"wrote {', '.join(written)} to {out}")


if __name__ == "__main__":
    main()
