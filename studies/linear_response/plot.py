"""Maps and numbers of the linear response study.

    python studies/linear_response/plot.py [linear_response.nc] [--out DIR]

Writes, in DIR (default: next to the dataset), with a ``_quick`` suffix for a --quick dataset:

- ``maps_<tissue>.png``: mean and standard deviation over the target cells of R and Q, medial
  (top) and perimeter (bottom) activity, over p-j. Hatched: degenerate equilibrium (j = 0);
  crosses: negative curvature at the relaxed state; black: relaxation failed; dots: the linear
  step inverts a cell; grey plus: the alpha step is beyond the linear regime (R or Q at r + dr
  far from its first-order value). White line: <Q> = 0. Dashed box: the window of the nonlinear
  study.
- ``maps_<tissue>_first_order.png``: the same from the first-order R_linear, Q_linear.
- ``ratio.png``: <R_perimeter>/<R_medial>, the fractions of cells with Q_medial > 0 and
  Q_perimeter < 0, and the residual force of the relaxed state, for both tissues.
- ``check.png``: the small-alpha check, |nonlinear - linear| / |linear| against alpha.
- ``claims.md``: the paper's claims of Sec. IV.A against the numbers of the maps.

    python studies/linear_response/plot.py linear_response.nc --about-equilibrium EQ.nc

also writes ``about_equilibrium.png`` and ``about_equilibrium.md``: the first-order maps about the
paper's state at t = 1 against those about the relaxed equilibrium (``run.py --about
equilibrium``), the protocol's systematic error, where both exist.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import LogNorm, TwoSlopeNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.scale import SymmetricalLogTransform

from vertexpulse.io import atomic_path

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
FLAGS = {"degenerate": 1, "negative_curvature": 2, "relaxation_failed": 4, "inverted_cell": 8,
         "beyond_linear": 16}
#: Flags where the model breaks: such points are left out of the numbers (never of the maps).
BREAKS = (FLAGS["degenerate"] | FLAGS["negative_curvature"] | FLAGS["relaxation_failed"]
          | FLAGS["inverted_cell"])
J_LINTHRESH = 0.01
_JT = SymmetricalLogTransform(10, J_LINTHRESH, 0.5)


# ------------------------------------------------------------------------------------ helpers
def _edges_log(x):
    lx = np.log(x)
    mid = 0.5 * (lx[1:] + lx[:-1])
    return np.exp(np.concatenate([[lx[0] - (mid[0] - lx[0])], mid,
                                  [lx[-1] + (lx[-1] - mid[-1])]]))


def _edges_j(j):
    t = _JT.transform(np.asarray(j, float))
    mid = 0.5 * (t[1:] + t[:-1])
    lo = t[0] - (mid[0] - t[0]) if len(t) > 1 else t[0] - 0.5
    hi = t[-1] + (t[-1] - mid[-1]) if len(t) > 1 else t[-1] + 0.5
    return _JT.inverted().transform(np.concatenate([[lo], mid, [hi]]))


def _setup_axes(ax, ds):
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=J_LINTHRESH, linscale=0.5)
    ax.set_xlabel("p")
    ax.set_ylabel("j")
    ax.set_yticks([0, 0.01, 0.03, 0.1, 0.3, 1.0][:1 + int(np.searchsorted(
        [0, 0.01, 0.03, 0.1, 0.3, 1.0], float(ds.j.max())))])
    ax.set_yticklabels([f"{v:g}" for v in ax.get_yticks()])


def _window(ds):
    import tomllib

    cfg = tomllib.loads(ds.attrs["config"])
    return cfg["grid"].get("nonlinear_window")


def _overlay(ax, ds, flag, pe, je):
    """Marks of the points where the model breaks (flag: (p, j) int array)."""
    for ip in range(flag.shape[0]):
        for ij in range(flag.shape[1]):
            f = int(flag[ip, ij])
            x0, x1, y0, y1 = pe[ip], pe[ip + 1], je[ij], je[ij + 1]
            if f & FLAGS["relaxation_failed"]:
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="k"))
            if f & FLAGS["degenerate"]:
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, hatch="////",
                                       edgecolor="0.3", lw=0))
            xc, yc = np.sqrt(x0 * x1), _JT.inverted().transform(
                [[0.5 * (_JT.transform([[y0]])[0, 0] + _JT.transform([[y1]])[0, 0])]])[0, 0]
            if f & FLAGS["negative_curvature"]:
                ax.plot(xc, yc, "x", color="k", ms=6, mew=1.5)
            if f & FLAGS["inverted_cell"]:
                ax.plot(xc, yc, "o", color="k", ms=2.5)
            if f & FLAGS["beyond_linear"] and not f & FLAGS["degenerate"]:
                ax.plot(xc, yc, "+", color="0.45", ms=4, mew=0.8)
    win = _window(ds)
    if win:
        (pa, pb), (ja, jb) = win["p"], win["j"]
        ax.add_patch(Rectangle((pa, ja), pb - pa, jb - ja, fill=False, ls="--", lw=1.2,
                               edgecolor="k"))


def _zero_contour(ax, ds, z):
    if z.shape[0] > 1 and z.shape[1] > 1 and np.nanmin(z) < 0 < np.nanmax(z):
        P, Jg = np.meshgrid(ds.p.values, ds.j.values, indexing="ij")
        ax.contour(P, Jg, z, levels=[0.0], colors="w", linewidths=1.5)


# ------------------------------------------------------------------------------------ figures
def maps_figure(ds, tissue, source="maps"):
    """Maps of mean and std of R and Q; ``source="linear"`` uses the first-order values."""
    sub = ds.sel(tissue=tissue)
    if source == "linear":
        sub = sub.copy()
        for key in ("R", "Q"):
            m, sd = _stats(sub[f"{key}_linear"].values)
            sub[f"mean_{key}"] = (("activity", "p", "j"), m)
            sub[f"std_{key}"] = (("activity", "p", "j"), sd)
    pe, je = _edges_log(ds.p.values), _edges_j(ds.j.values)
    flag = sub.point_flag.values
    ok = flag & (FLAGS["degenerate"] | FLAGS["relaxation_failed"]) == 0
    fig = Figure(figsize=(17, 7.5), layout="constrained")
    axes = fig.subplots(2, 4)
    cols = [("mean_R", r"$\langle R\rangle$"), ("std_R", r"std $R$"),
            ("mean_Q", r"$\langle Q\rangle$"), ("std_Q", r"std $Q$")]
    for c, (key, label) in enumerate(cols):
        both = sub[key].values                                    # (activity, p, j)
        vals = both[:, ok] if ok.any() else both.reshape(2, -1)
        finite = vals[np.isfinite(vals)]
        if key == "mean_Q":
            lim = np.nanpercentile(np.abs(finite), 98) if finite.size else 1.0
            norm = TwoSlopeNorm(0.0, -lim, lim)
            cmap = "RdBu_r"
        else:
            pos = finite[finite > 0]
            lo, hi = (np.nanpercentile(pos, 1), np.nanpercentile(pos, 99)) if pos.size else \
                (1e-3, 1)
            norm = LogNorm(lo, max(hi, 1.0001 * lo))
            cmap = "viridis"
        for a, act in enumerate(ds.activity.values):
            ax = axes[a, c]
            z = both[a]
            zp = np.where(np.isfinite(z), z, np.nan)
            if key != "mean_Q":
                zp = np.where(zp > 0, zp, np.nan)
            mesh = ax.pcolormesh(pe, je, zp.T, norm=norm, cmap=cmap, shading="flat")
            if key == "mean_Q":
                _zero_contour(ax, ds, np.where(ok, z, np.nan))
            _setup_axes(ax, ds)
            _overlay(ax, ds, flag, pe, je)
            ax.set_title(f"{act}: {label}", fontsize=10)
            if a == 1:
                fig.colorbar(mesh, ax=axes[:, c], shrink=0.8)
    alpha = _config(ds)["linear"]["alpha"]
    what = "R, Q at r_relax + dr" if source == "maps" else "first-order R, Q"
    fig.suptitle(f"{tissue} tissue (48 cells), {what}, alpha = {alpha:g}, every cell as "
                 "target; hatched: degenerate (j = 0), x: negative curvature, +: beyond linear, "
                 "dashed box: nonlinear-study window", fontsize=11)
    return fig


def ratio_figure(ds):
    names = list(ds.tissue.values)
    fig = Figure(figsize=(17, 4.2 * len(names)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(names), 4))
    pe, je = _edges_log(ds.p.values), _edges_j(ds.j.values)
    P, Jg = np.meshgrid(ds.p.values, ds.j.values, indexing="ij")
    for it, name in enumerate(names):
        sub = ds.sel(tissue=name)
        flag = sub.point_flag.values
        ratio = (sub.mean_R.sel(activity="perimeter") / sub.mean_R.sel(activity="medial")).values
        frac_a = (sub.Q.sel(activity="medial") > 0).mean("cell").values
        frac_p = (sub.Q.sel(activity="perimeter") < 0).mean("cell").values
        panels = [
            (ratio, r"$\langle R_P\rangle / \langle R_A\rangle$",
             LogNorm(0.02, 20), "PuOr_r", [1.0, 2.5, 5.0]),
            (frac_a, "fraction of cells with Q > 0 (medial)", None, "magma", [0.5]),
            (frac_p, "fraction of cells with Q < 0 (perimeter)", None, "magma", [0.5]),
            (sub.force_residual.values, r"max $|\partial E/\partial r|$ at t = 1",
             LogNorm(1e-4, 1), "cividis", None),
        ]
        for c, (z, label, norm, cmap, levels) in enumerate(panels):
            ax = axes[it, c]
            zp = np.where(np.isfinite(z) & (z > 0 if isinstance(norm, LogNorm) else True), z,
                          np.nan)
            kw = {"norm": norm} if norm is not None else {"vmin": 0.0, "vmax": 1.0}
            mesh = ax.pcolormesh(pe, je, zp.T, cmap=cmap, shading="flat", **kw)
            if levels and z.shape[0] > 1 and z.shape[1] > 1:
                good = (flag & (FLAGS["degenerate"] | FLAGS["relaxation_failed"])) == 0
                cs = ax.contour(P, Jg, np.where(good, z, np.nan), levels=levels, colors="k",
                                linewidths=1.0)
                ax.clabel(cs, fmt="%g", fontsize=8)
            _setup_axes(ax, ds)
            _overlay(ax, ds, flag, pe, je)
            ax.set_title(f"{name}: {label}", fontsize=10)
            fig.colorbar(mesh, ax=ax, shrink=0.85)
    return fig


def check_figure(ds):
    """Colour: check point; line style: activity; marker: target."""
    from matplotlib.lines import Line2D

    probe = "probe_Q_nonlinear" in ds
    fig = Figure(figsize=(19 if probe else 13, 5), layout="constrained")
    axes = fig.subplots(1, 3 if probe else 2)
    alphas = ds.check_alpha.values
    styles = {"medial": "-", "perimeter": "--"}
    markers = "osd^v"
    for ax, key, label in ((axes[0], "rel_diff_R", "R"), (axes[1], "rel_diff_Q", "Q")):
        for ip in ds.check_point.values:
            for ia, act in enumerate(ds.activity.values):
                for it in ds.check_target.values:
                    y = ds[key].values[ip, ia, it]
                    if np.isfinite(y).any():
                        ax.loglog(alphas, y, color=f"C{ip}", ls=styles[str(act)],
                                  marker=markers[it % len(markers)], ms=4)
        y0 = np.nanmedian(ds[key].values[..., 0])
        if np.isfinite(y0):
            ax.loglog(alphas, y0 * alphas / alphas[0], "k:", lw=2)
        ax.set_xlabel(r"$\alpha$")
        ax.set_ylabel(f"|{label}_nonlinear - {label}_linear| / |{label}_linear|")
        ax.set_title(f"small-alpha check of {label}: nonlinear (activity run - control run at "
                     "t_final) against first order", fontsize=9)
    handles = [Line2D([], [], color=f"C{ip}", lw=2,
                      label=f"{ds.check_tissue.values[ip]} p = {ds.check_p.values[ip]:g}, "
                            f"j = {ds.check_j.values[ip]:g}") for ip in ds.check_point.values]
    handles += [Line2D([], [], color="k", ls=ls, label=act) for act, ls in styles.items()]
    handles += [Line2D([], [], color="k", ls="", marker=markers[it % len(markers)],
                       label=f"cell {int(ds.check_cell.values[it])}")
                for it in ds.check_target.values]
    handles.append(Line2D([], [], color="k", ls=":", lw=2, label=r"$\propto \alpha$"))
    axes[0].legend(handles=handles, fontsize=7, loc="upper left")
    if probe:
        ax = axes[2]
        y = ds.probe_Q_nonlinear.values.ravel()
        for ia, act in enumerate(ds.activity.values):
            for key, color, lab in (("probe_Q_map", "C0", "at r_relax + dr (maps)"),
                                    ("probe_Q_first_order", "C1", "first order")):
                ax.plot(ds.probe_Q_nonlinear.values[:, ia].ravel(),
                        ds[key].values[:, ia].ravel(), "o" if act == "medial" else "s",
                        color=color, mfc="none" if act == "medial" else color, ms=5,
                        label=f"{act}, {lab}")
        lim = np.nanmax(np.abs(np.concatenate([y, ds.probe_Q_map.values.ravel(),
                                               ds.probe_Q_first_order.values.ravel()])))
        ax.plot([-lim, lim], [-lim, lim], "k:", lw=1)
        ax.axhline(0, color="0.7", lw=0.8)
        ax.axvline(0, color="0.7", lw=0.8)
        ax.set_xlabel(f"Q, nonlinear run at alpha = {_config(ds)['linear']['alpha']:g} "
                      f"(t_final = {ds.attrs.get('probe_t_final', np.nan):g})")
        ax.set_ylabel("Q, linear response")
        pts = ", ".join(f"{ds.probe_tissue.values[i]} p={ds.probe_p.values[i]:g} "
                        f"j={ds.probe_j.values[i]:g}" for i in ds.probe_point.values)
        ax.set_title(f"beyond-linear probe: {pts}", fontsize=8)
        ax.legend(fontsize=8)
    return fig


# ------------------------------------------------------------------------------------ numbers
def _config(ds):
    import tomllib

    return tomllib.loads(ds.attrs["config"])


def _q(x, qs=(0, 50, 100)):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return [float(np.percentile(x, q)) for q in qs] if x.size else [np.nan] * len(qs)


def _stats(x):
    """Mean and population std over the last axis (cells), NaN left out."""
    with np.errstate(invalid="ignore"):
        return np.nanmean(x, axis=-1), np.nanstd(x, axis=-1)


def tissue_numbers(ds, name, window=None, source="maps", subset="all"):
    """The numbers behind each claim for one tissue.

    ``subset="all"``: the points where the model does not break (``BREAKS``); ``"linear"``:
    only those where the alpha step is also in the linear regime (no flag at all). ``window``
    restricts to the nonlinear-study window. ``source="maps"`` uses R and Q at r + dr (as the
    maps), ``"linear"`` the first-order R_linear and Q_linear."""
    sub = ds.sel(tissue=name)
    good = (sub.point_flag.values & BREAKS) == 0 if subset == "all" else \
        sub.point_flag.values == 0
    if window is not None:
        P, Jg = np.meshgrid(ds.p.values, ds.j.values, indexing="ij")
        (pa, pb), (ja, jb) = window["p"], window["j"]
        good &= (P >= pa * (1 - 1e-9)) & (P <= pb * (1 + 1e-9)) & (Jg >= ja) & (Jg <= jb)
    kR, kQ = ("R", "Q") if source == "maps" else ("R_linear", "Q_linear")
    Rc, Qc = sub[kR].values, sub[kQ].values                   # (activity, p, j, cell)
    mR, sR = _stats(Rc)
    mQ, sQ = _stats(Qc)
    A, Pp = 0, 1
    ratio = mR[Pp] / mR[A]
    out = {"n_points": int(good.sum()), "n_total": int(good.size)}
    out["ratio"] = _q(ratio[good])
    out["ratio_gt1"] = float(np.mean(ratio[good] > 1))
    out["ratio_near5"] = float(np.mean((ratio[good] >= 2.5) & (ratio[good] <= 10)))
    if good.any():
        k = np.nanargmax(np.where(good, ratio, -np.inf))
        ip, ij = np.unravel_index(k, ratio.shape)
        out["ratio_max_at"] = (float(ds.p.values[ip]), float(ds.j.values[ij]))
    QA = Qc[A][good]
    QP = Qc[Pp][good]
    out["QA_pos_points"] = float(np.mean(mQ[A][good] > 0))
    out["QP_neg_points"] = float(np.mean(mQ[Pp][good] < 0))
    out["QA_pos_cells"] = float(np.mean(QA[np.isfinite(QA)] > 0))
    out["QP_neg_cells"] = float(np.mean(QP[np.isfinite(QP)] < 0))
    out["QA_mean"] = _q(mQ[A][good])
    out["QP_mean"] = _q(mQ[Pp][good])
    out["cvR_A"] = _q(sR[A][good] / mR[A][good])
    out["cvR_P"] = _q(sR[Pp][good] / mR[Pp][good])
    out["cvR_A_lt01"] = float(np.mean(sR[A][good] / mR[A][good] < 0.1))
    out["cvR_P_lt01"] = float(np.mean(sR[Pp][good] / mR[Pp][good] < 0.1))
    out["cvR_A_lt03"] = float(np.mean(sR[A][good] / mR[A][good] < 0.3))
    out["cvR_P_lt03"] = float(np.mean(sR[Pp][good] / mR[Pp][good] < 0.3))
    cqa = sQ[A][good] / np.abs(mQ[A][good])
    cqp = sQ[Pp][good] / np.abs(mQ[Pp][good])
    out["cvQ_A"] = _q(cqa)
    out["cvQ_P"] = _q(cqp)
    out["cvQ_A_order"] = float(np.mean((cqa >= 1 / 3) & (cqa <= 3)))
    out["cvQ_P_order"] = float(np.mean((cqp >= 1 / 3) & (cqp <= 3)))
    # the <Q_P> = 0 line: for each p, the j where <Q_P> changes sign (linear interpolation)
    jstar = []
    for ip, p in enumerate(ds.p.values):
        z = np.where(good[ip], mQ[Pp][ip], np.nan)
        js = ds.j.values
        for ij in range(len(js) - 1):
            if np.isfinite(z[ij]) and np.isfinite(z[ij + 1]) and z[ij] > 0 >= z[ij + 1]:
                jstar.append((p, js[ij] + (js[ij + 1] - js[ij]) * z[ij] / (z[ij] - z[ij + 1])))
                break
    if jstar:
        jp = np.array(jstar)
        c = float(np.sum(jp[:, 0] * jp[:, 1]) / np.sum(jp[:, 0] ** 2))
        out["jstar"] = jp
        out["jstar_slope"] = c
        out["jstar_over_p"] = _q(jp[:, 1] / jp[:, 0])
    return out


def degenerate_numbers(ds, name):
    sub = ds.sel(tissue=name)
    deg = sub.degenerate.values.astype(bool)
    if not deg.any():
        return None
    alpha = _config(ds)["linear"]["alpha"]
    C = ds.sizes["cell"]
    ra = sub.R_linear.sel(activity="medial").values[deg]
    rp = sub.R_linear.sel(activity="perimeter").values[deg]
    return {"n": int(deg.sum()), "n_cut": sorted(set(int(x) for x in sub.n_cut.values[deg])),
            "j": sorted(set(float(ds.j.values[ij]) for _, ij in zip(*np.nonzero(deg)))),
            "RA_lin_err": float(np.nanmax(np.abs(ra - alpha * (1 - 1 / C)))),
            "RP_lin_max": float(np.nanmax(np.abs(rp))), "expected": alpha * (1 - 1 / C),
            "n_cut_other": sorted(set(int(x) for x in sub.n_cut.values[~deg] if x >= 0))}


def claims_markdown(ds):
    names = list(ds.tissue.values)
    cfg = _config(ds)
    win = cfg["grid"].get("nonlinear_window")
    variants = [("linear regime, r+dr", "maps", "linear"), ("all, r+dr (maps)", "maps", "all"),
                ("all, first order", "linear", "all")]
    tables = [("whole map", {(n, v[0]): tissue_numbers(ds, n, None, v[1], v[2])
                             for n in names for v in variants})]
    if win:
        tables.append((f"nonlinear-study window p in {win['p']}, j in {win['j']}",
                       {(n, v[0]): tissue_numbers(ds, n, win, v[1], v[2])
                        for n in names for v in variants}))
    f = lambda x: f"{x:.3g}"                                         # noqa: E731
    pct = lambda x: f"{100 * x:.0f} %"                               # noqa: E731
    rng = lambda q: f"{f(q[0])} / {f(q[1])} / {f(q[2])}"             # noqa: E731
    lines = ["# Linear response: numbers behind the claims", "",
             f"Grid: p = {ds.p.values.min():g}..{ds.p.values.max():g} ({ds.sizes['p']} values, "
             f"log), j = {ds.j.values.min():g}..{ds.j.values.max():g} ({ds.sizes['j']} values); "
             f"alpha = {cfg['linear']['alpha']:g}; {ds.sizes['cell']} targets per point. "
             "Columns: *linear regime* = the points with no flag at all; *all* = the points "
             "where the model does not break (the degenerate j = 0 row, negative curvature, "
             "failed relaxation and inverted cells are left out of the numbers, never of the "
             "maps; beyond-linear points are kept); *r+dr* = R, Q evaluated at r_relax + dr "
             "(the maps), *first order* = R_linear, Q_linear. min / median / max over the "
             "points.", ""]
    for label, nums in tables:
        cols = list(nums)
        lines += [f"## {label}", "", "| quantity | " + " | ".join(
            f"{n}: {v}" for n, v in cols) + " |", "|---|" + "---|" * len(cols)]
        rows = [
            ("points used / all", lambda n: f"{n['n_points']} / {n['n_total']}"),
            ("<R_P>/<R_A> min / median / max", lambda n: rng(n["ratio"])),
            ("  at the max (p, j)", lambda n: str(n.get("ratio_max_at", "-"))),
            ("  fraction of points with ratio > 1", lambda n: pct(n["ratio_gt1"])),
            ("  fraction with ratio in [2.5, 10] (~5)", lambda n: pct(n["ratio_near5"])),
            ("<Q_A> min / median / max", lambda n: rng(n["QA_mean"])),
            ("  points with <Q_A> > 0", lambda n: pct(n["QA_pos_points"])),
            ("  (point, cell) pairs with Q_A > 0", lambda n: pct(n["QA_pos_cells"])),
            ("<Q_P> min / median / max", lambda n: rng(n["QP_mean"])),
            ("  points with <Q_P> < 0", lambda n: pct(n["QP_neg_points"])),
            ("  (point, cell) pairs with Q_P < 0", lambda n: pct(n["QP_neg_cells"])),
            ("  <Q_P> = 0 line j*/p min / median / max",
             lambda n: rng(n["jstar_over_p"]) if "jstar_over_p" in n else "-"),
            ("  fit j* = c p, c", lambda n: f(n["jstar_slope"]) if "jstar_slope" in n else "-"),
            ("std R / <R> medial min / median / max", lambda n: rng(n["cvR_A"])),
            ("  fraction < 0.1 / < 0.3", lambda n: f"{pct(n['cvR_A_lt01'])} / "
                                                   f"{pct(n['cvR_A_lt03'])}"),
            ("std R / <R> perimeter min / median / max", lambda n: rng(n["cvR_P"])),
            ("  fraction < 0.1 / < 0.3", lambda n: f"{pct(n['cvR_P_lt01'])} / "
                                                   f"{pct(n['cvR_P_lt03'])}"),
            ("std Q / abs<Q> medial min / median / max", lambda n: rng(n["cvQ_A"])),
            ("  fraction in [1/3, 3]", lambda n: pct(n["cvQ_A_order"])),
            ("std Q / abs<Q> perimeter min / median / max", lambda n: rng(n["cvQ_P"])),
            ("  fraction in [1/3, 3]", lambda n: pct(n["cvQ_P_order"])),
        ]
        for title, fn in rows:
            lines.append(f"| {title} | " + " | ".join(fn(nums[c]) for c in cols) + " |")
        lines.append("")
    if len(names) == 2:
        a, b = names
        ga = (ds.sel(tissue=a).point_flag.values & BREAKS) == 0
        gb = (ds.sel(tissue=b).point_flag.values & BREAKS) == 0
        g = ga & gb
        qa = ds.mean_Q.sel(tissue=a, activity="perimeter").values
        qb = ds.mean_Q.sel(tissue=b, activity="perimeter").values
        qma = ds.mean_Q.sel(tissue=a, activity="medial").values
        qmb = ds.mean_Q.sel(tissue=b, activity="medial").values
        ra = (ds.mean_R.sel(tissue=a, activity="perimeter")
              / ds.mean_R.sel(tissue=a, activity="medial")).values
        rb = (ds.mean_R.sel(tissue=b, activity="perimeter")
              / ds.mean_R.sel(tissue=b, activity="medial")).values
        lines += [f"## {a} against {b}", "",
                  f"- points valid in both: {int(g.sum())}",
                  f"- same sign of <Q_P>: {pct(np.mean(np.sign(qa[g]) == np.sign(qb[g])))}",
                  f"- same sign of <Q_A>: {pct(np.mean(np.sign(qma[g]) == np.sign(qmb[g])))}",
                  f"- ratio <R_P>/<R_A>, {b} / {a}: median "
                  f"{f(np.median(rb[g] / ra[g]))}, min {f(np.min(rb[g] / ra[g]))}, max "
                  f"{f(np.max(rb[g] / ra[g]))}",
                  f"- correlation of log ratio maps: "
                  f"{f(np.corrcoef(np.log(ra[g]), np.log(rb[g]))[0, 1])}", ""]
        neg = {n: int(((ds.sel(tissue=n).point_flag.values & FLAGS['negative_curvature']) > 0)
                      .sum()) for n in names}
        lines.append("- points with negative curvature at t = 1: " + ", ".join(
            f"{n}: {neg[n]}" for n in names))
        inv = {n: int(((ds.sel(tissue=n).point_flag.values & FLAGS['inverted_cell']) > 0)
                      .sum()) for n in names}
        lines.append("- points where the alpha step inverts a cell: " + ", ".join(
            f"{n}: {inv[n]}" for n in names))
        fail = {n: int(((ds.sel(tissue=n).point_flag.values & FLAGS['relaxation_failed']) > 0)
                       .sum()) for n in names}
        lines.append("- points whose relaxation failed: " + ", ".join(
            f"{n}: {fail[n]}" for n in names))
        bl = {n: int((((ds.sel(tissue=n).point_flag.values & FLAGS['beyond_linear']) > 0)
                      & ((ds.sel(tissue=n).point_flag.values & FLAGS['degenerate']) == 0)).sum())
              for n in names}
        lines.append("- non-degenerate points beyond the linear regime (median |X - X_linear| "
                     "/ |X_linear| > threshold for X = R or Q and some activity): " + ", ".join(
                         f"{n}: {bl[n]}" for n in names))
        lines.append("")
    lines += ["## degenerate points (j = 0)", ""]
    for n in names:
        d = degenerate_numbers(ds, n)
        if d is None:
            lines.append(f"- {n}: none")
            continue
        lines.append(f"- {n}: {d['n']} points (j = {d['j']}), singular values cut: "
                     f"{d['n_cut']} (elsewhere: {d['n_cut_other']}); first-order R of the "
                     f"medial activity = alpha (1 - 1/C) = {d['expected']:.6g} within "
                     f"{d['RA_lin_err']:.1e}; of the perimeter activity |R| <= "
                     f"{d['RP_lin_max']:.1e}")
    lines.append("")
    if "rel_diff_R" in ds:
        lines += ["## small-alpha check", "",
                  "| tissue | p | j | activity | cell | rel. diff R at alpha = "
                  + ", ".join(f"{a:g}" for a in ds.check_alpha.values)
                  + " | slope R | slope Q | R_lin/alpha at t = 1 / at equilibrium |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for ip in ds.check_point.values:
            for ia, act in enumerate(ds.activity.values):
                for it in ds.check_target.values:
                    rel = ds.rel_diff_R.values[ip, ia, it]
                    lines.append(
                        f"| {ds.check_tissue.values[ip]} | {ds.check_p.values[ip]:g} | "
                        f"{ds.check_j.values[ip]:g} | {act} | "
                        f"{int(ds.check_cell.values[it])} | "
                        + ", ".join(f"{x:.2g}" for x in rel)
                        + f" | {ds.slope_R.values[ip, ia, it]:.2f} | "
                        f"{ds.slope_Q.values[ip, ia, it]:.2f} | "
                        f"{ds.R_unit_relax.values[ip, ia, it]:.4g} / "
                        f"{ds.R_unit_eq.values[ip, ia, it]:.4g} |")
        lines += ["", "Force max |dE/dr| at t = 1 / at t_final (control): " + "; ".join(
            f"{ds.check_tissue.values[i]} p={ds.check_p.values[i]:g} j={ds.check_j.values[i]:g}"
            f": {ds.check_force_relax.values[i]:.2g} / {ds.check_force_control.values[i]:.2g}"
            for i in ds.check_point.values), ""]
    if "probe_Q_nonlinear" in ds:
        lines += ["## beyond-linear probe (alpha of the maps, nonlinear run against control at "
                  f"t_final = {ds.attrs.get('probe_t_final', np.nan):g})", "",
                  "| tissue | p | j | activity | cell | R nonlinear / at r+dr / first order | "
                  "Q nonlinear / at r+dr / first order | max abs dr |",
                  "|---|---|---|---|---|---|---|---|"]
        for ip in ds.probe_point.values:
            for ia, act in enumerate(ds.activity.values):
                for it in ds.probe_target.values:
                    v = {k: ds[f"probe_{k}"].values[ip, ia, it] for k in (
                        "R_nonlinear", "R_map", "R_first_order", "Q_nonlinear", "Q_map",
                        "Q_first_order", "max_displacement")}
                    lines.append(
                        f"| {ds.probe_tissue.values[ip]} | {ds.probe_p.values[ip]:g} | "
                        f"{ds.probe_j.values[ip]:g} | {act} | "
                        f"{int(ds.probe_cell.values[it])} | {v['R_nonlinear']:.3g} / "
                        f"{v['R_map']:.3g} / {v['R_first_order']:.3g} | "
                        f"{v['Q_nonlinear']:+.3g} / {v['Q_map']:+.3g} / "
                        f"{v['Q_first_order']:+.3g} | {v['max_displacement']:.2g} |")
        qn = ds.probe_Q_nonlinear.values
        for ia, act in enumerate(ds.activity.values):
            x = qn[:, ia]
            fin = np.isfinite(x)
            agree_m = np.mean(np.sign(x[fin]) == np.sign(ds.probe_Q_map.values[:, ia][fin]))
            agree_l = np.mean(np.sign(x[fin]) == np.sign(
                ds.probe_Q_first_order.values[:, ia][fin]))
            lines.append(f"\n{act}: sign of Q of the nonlinear run matches Q at r+dr in "
                         f"{100 * agree_m:.0f} % and the first-order Q in {100 * agree_l:.0f} % "
                         f"of the {int(fin.sum())} runs that finished "
                         f"({int((~fin).sum())} failed)")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------- t = 1 against equilibrium
def _first_order_means(ds):
    """<R_linear>, <Q_linear> over the cells, shape (tissue, activity, p, j) each."""
    return _stats(ds.R_linear.values)[0], _stats(ds.Q_linear.values)[0]


def _both_valid(ds_t1, ds_eq):
    """Points (tissue, p, j) where neither linearisation point breaks (BREAKS)."""
    return ((ds_t1.point_flag.values & BREAKS) == 0) & ((ds_eq.point_flag.values & BREAKS) == 0)


def _about_errors(ds_t1, ds_eq):
    """Relative error of the t = 1 protocol against the equilibrium, first order:
    {name: (tissue, p, j) array}, NaN where either point breaks."""
    rt, qt = _first_order_means(ds_t1)
    re, qe = _first_order_means(ds_eq)
    ok = _both_valid(ds_t1, ds_eq)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = {"<R_A>": rt[:, 0] / re[:, 0] - 1, "<R_P>": rt[:, 1] / re[:, 1] - 1,
               "<R_P>/<R_A>": (rt[:, 1] / rt[:, 0]) / (re[:, 1] / re[:, 0]) - 1,
               "<Q_A>": qt[:, 0] / qe[:, 0] - 1, "<Q_P>": qt[:, 1] / qe[:, 1] - 1}
    return {k: np.where(ok, v, np.nan) for k, v in err.items()}, ok


def about_figure(ds_t1, ds_eq):
    """Per tissue: <R_P>/<R_A> about the equilibrium (first order) and the relative error of
    the t = 1 protocol for the ratio, <R_A>, <R_P>, <Q_A>, <Q_P>. Black: the equilibrium (or the
    t = 1 state) breaks there (failed or not equilibrated, degenerate, negative curvature)."""
    names = list(ds_t1.tissue.values)
    err, ok = _about_errors(ds_t1, ds_eq)
    re, _ = _first_order_means(ds_eq)
    fig = Figure(figsize=(24, 4.0 * len(names)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(names), 6))
    pe, je = _edges_log(ds_t1.p.values), _edges_j(ds_t1.j.values)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio_eq = np.where(ok, re[:, 1] / re[:, 0], np.nan)
    for it, name in enumerate(names):
        panels = [(ratio_eq[it], r"$\langle R_P\rangle/\langle R_A\rangle$ about equilibrium",
                   LogNorm(0.02, 20), "PuOr_r")]
        panels += [(err[k][it], f"t = 1 vs equilibrium: {k} rel. error",
                    TwoSlopeNorm(0.0, -1.0, 1.0), "RdBu_r") for k in err]
        for c, (z, label, norm, cmap) in enumerate(panels):
            ax = axes[it, c]
            ax.set_facecolor("k")
            mesh = ax.pcolormesh(pe, je, np.clip(z, -1, None).T if c else z.T, cmap=cmap,
                                 norm=norm, shading="flat")
            _setup_axes(ax, ds_t1)
            ax.set_title(f"{name}: {label}", fontsize=9)
            fig.colorbar(mesh, ax=ax, shrink=0.85)
    return fig


def about_markdown(ds_t1, ds_eq):
    """The protocol's systematic error as a table (first order, points valid in both)."""
    err, ok = _about_errors(ds_t1, ds_eq)
    rt, qt = _first_order_means(ds_t1)
    re, qe = _first_order_means(ds_eq)
    lines = ["# Linear response about t = 1 (the paper's protocol) against the relaxed "
             "equilibrium", "",
             "First order (R_linear, Q_linear, mean over the 48 targets), alpha = 0.1. "
             "Equilibrium: the same generated tissue relaxed without activity to "
             f"t = {ds_eq_t(ds_eq):g} (`run.py --about equilibrium`), accepted where "
             "max |dE/dr| < 1e-8 there. Relative error = value about t = 1 / value about the "
             "equilibrium - 1; min / median / max of |error| over the points where both states "
             "are usable.", ""]
    for it, name in enumerate(ds_t1.tissue.values):
        f_eq = ds_eq.point_flag.values[it]
        msg = ds_eq.relax_message.values[it]
        n = f_eq.size
        deg = int(((f_eq & FLAGS["degenerate"]) > 0).sum())
        noeq = int(np.char.startswith(msg.astype(str), "no equilibrium").sum())
        failed = int(((f_eq & FLAGS["relaxation_failed"]) > 0).sum()) - noeq
        neg = int(((f_eq & FLAGS["negative_curvature"]) > 0).sum())
        lines += [f"## {name}", "",
                  f"Equilibrium states: {int(ok[it].sum())} of {n} points usable in both; at "
                  f"equilibrium {deg} degenerate (more than the 2 translation modes cut), "
                  f"{noeq} still moving at the end (max |dE/dr| >= 1e-8), {failed} failed (an "
                  f"edge collapses: no T1s), {neg} with negative curvature.", "",
                  "| quantity | abs rel. error min / median / max | points with error > 10 % |",
                  "|---|---|---|"]
        for k, v in err.items():
            a = np.abs(v[it][ok[it]])
            q = _q(a)
            frac = float(np.mean(a > 0.1)) if a.size else np.nan
            lines.append(f"| {k} | {q[0]:.3g} / {q[1]:.3g} / {q[2]:.3g} | {frac:.0%} |")
        with np.errstate(invalid="ignore"):
            same = np.sign(qt[it, 1][ok[it]]) == np.sign(qe[it, 1][ok[it]])
        lines += ["", f"Sign of <Q_P> the same about both states at {float(np.mean(same)):.0%} "
                  "of the usable points.", ""]
    return "\n".join(lines)


def ds_eq_t(ds_eq):
    import tomllib

    return float(tomllib.loads(ds_eq.attrs["config"])["model"]["t_equilibrium"])


def _save(fig, path, prov=None):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png",
                    metadata=artefacts.png_metadata(prov) if prov else None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?", type=Path, default=HERE / "linear_response.nc")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--about-equilibrium", type=Path, default=None, metavar="EQ.nc",
                    help="also compare with the maps about the equilibrium (run.py --about "
                         "equilibrium): about_equilibrium.png and .md")
    args = ap.parse_args(argv)
    ds = xr.open_dataset(args.dataset, engine="netcdf4").load()
    out = args.out or args.dataset.parent
    out.mkdir(parents=True, exist_ok=True)
    sfx = "_quick" if int(ds.attrs.get("quick", 0)) else ""
    prov = artefacts.derived(args.dataset)
    if args.about_equilibrium is not None:
        eq = xr.open_dataset(args.about_equilibrium, engine="netcdf4").load()
        p_eq = artefacts.derived(args.dataset, args.about_equilibrium)
        _save(about_figure(ds, eq), out / f"about_equilibrium{sfx}.png", p_eq)
        text = about_markdown(ds, eq)
        with atomic_path(out / f"about_equilibrium{sfx}.md") as tmp:
            Path(tmp).write_text(artefacts.with_footer(text, p_eq), encoding="utf-8")
        print(text)
    for name in ds.tissue.values:
        _save(maps_figure(ds, str(name)), out / f"maps_{name}{sfx}.png", prov)
        _save(maps_figure(ds, str(name), "linear"), out / f"maps_{name}_first_order{sfx}.png",
              prov)
    _save(ratio_figure(ds), out / f"ratio{sfx}.png", prov)
    if "rel_diff_R" in ds:
        _save(check_figure(ds), out / f"check{sfx}.png", prov)
    text = claims_markdown(ds)
    with atomic_path(out / f"claims{sfx}.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(text, prov), encoding="utf-8")
    print(text)
    print(f"wrote figures and claims.md in {out}")


if __name__ == "__main__":
    main()
