"""Plasticity extremes (paper Sec. IV C, Figs. 8-9): every target, and a wider p-j range.

    python studies/plasticity/extremes.py [--report-only] [--max-points N]

Two of the plasticity study's claims were not reproduced from the 25-target means of the
8 x 8 sweep: "negative <Q> for medial activity with plasticity" and the "important overshooting
of the anisotropy" of Fig. 8 right. This script

1. reads every target run of the sweep (``studies/nonlinear/maps.nc`` keeps per-target
   ``Q_final``, ``Q_max``, ``t_Q_max``), and counts the individual runs with ``Q(t_final) < 0``
   and the largest overshoot;
2. reruns the three plasticity cases (none, nu_A = 1, nu_P = 1) and both activities on a coarse
   grid that reaches beyond the sweep's range (p from 0.01 to 3, j from 0.01 to 0.7), on the
   same 494-cell irregular tissue, the same 25 targets and the same solver, through
   ``vertexpulse.paper.target_responses`` (one process). Every point is kept in
   ``output/extremes/`` (ignored by git; rerun to resume);
3. writes ``extremes.md`` (every number) and ``extremes.png`` (maps).

Overshoot (our definition; the paper only says "an important overshooting of the anisotropy is
seen Fig. 8-right", Fig. 8 being one cell under medial activity): how far Q_c(t) went beyond
the value it ends at, in the direction it ends, over t_relax <= t <= t_final:
``overshoot = |Q_peak| - |Q(t_final)|`` with ``Q_peak = Q_max`` where ``Q(t_final) >= 0`` and
``Q_min`` where ``Q(t_final) < 0``; relative overshoot = ``overshoot / |Q_peak|``. A series that
grows monotonically to its end value has overshoot 0. A series that rises and then changes sign
(``Q_max > 0 > Q(t_final)``) is a *sign reversal*, kept apart as ``rise = Q_max - Q(t_final)``.
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from vertexpulse.io import artefacts
from vertexpulse import SolverOptions
from vertexpulse.io import atomic_path, write_dataset
from vertexpulse.paper import ResponseSetup, choose_targets, pj_sweep_config, target_responses
from vertexpulse.plot import plot_pj_map
from vertexpulse.tissue import voronoi_tissue


HERE = Path(__file__).resolve().parent
NONLINEAR = HERE.parent / "nonlinear"
OUT = HERE / "output" / "extremes"

#: The wide coarse grid (beyond the sweep's p in [0.05, 1.5], j in [0, 0.35] on every side but
#: j = 0, which is degenerate).
WIDE_P = [0.01, 0.02, 0.05, 0.2, 0.5, 1.0, 2.0, 3.0]
WIDE_J = [0.01, 0.05, 0.15, 0.35, 0.5, 0.7]
#: The sweep's range (the paper's own range is unknown: its map figures are missing).
SWEEP_P = (0.05, 1.5)
SWEEP_J = (0.0, 0.35)
CASES = ("none", "nu_A", "nu_P")
CASE_LABEL = {"none": "no plasticity", "nu_A": "ν_A = 1", "nu_P": "ν_P = 1"}
CASE_COLOR = {"none": "C0", "nu_A": "C2", "nu_P": "C1"}   # as in plot.py


def target_extremes(ds: xr.Dataset) -> xr.Dataset:
    """Per-target end values, extrema and overshoots of response series.

    Parameters
    ----------
    ds : xarray.Dataset
        ``R``, ``Q`` with dims ``(..., target, time)`` (time from ``t_relax``) and
        ``status(..., target)``, e.g. :func:`vertexpulse.paper.target_responses`.

    Returns
    -------
    xarray.Dataset
        Dims ``(..., target)``: ``R_final``, ``R_max``, ``Q_final``, ``Q_max``, ``t_Q_max``,
        ``Q_min``, ``t_Q_min`` (times after ``t_relax``), ``ok`` (ran to the end), ``failed``
        (status not ``"success"``); values NaN where not ``ok``. See :func:`overshoots`.
    """
    t = ds.time.values - ds.time.values[0]
    ok = (ds.status == "success") & np.isfinite(ds.Q.isel(time=-1))
    R, Q = ds.R.where(ok), ds.Q.where(ok)
    out = xr.Dataset(coords={k: v for k, v in ds.coords.items() if "time" not in v.dims})
    out["R_final"] = R.isel(time=-1, drop=True)
    out["R_max"] = R.max("time")
    out["Q_final"] = Q.isel(time=-1, drop=True)
    out["Q_max"] = Q.max("time")
    out["Q_min"] = Q.min("time")
    for name, fn in (("t_Q_max", "argmax"), ("t_Q_min", "argmin")):
        idx = getattr(Q.fillna(0.0), fn)("time").values
        out[name] = (out["Q_max"].dims, np.where(ok.values, t[idx], np.nan))
    out["ok"] = ok
    out["failed"] = ds.status != "success"
    return out


def overshoots(ex: xr.Dataset) -> xr.Dataset:
    """Add the overshoot observables (module docstring) to per-target extrema.

    Parameters
    ----------
    ex : xarray.Dataset
        ``Q_final``, ``Q_max``, ``t_Q_max`` and optionally ``Q_min``, ``t_Q_min``, dims
        ``(..., target)``. Without ``Q_min`` the overshoot is NaN where ``Q_final < 0``.

    Returns
    -------
    xarray.Dataset
        ``ex`` with ``Q_peak``, ``t_Q_peak``, ``overshoot``, ``rel_overshoot`` (NaN where
        ``|Q_peak| < 0.01``) and ``rise`` = ``Q_max - Q_final``, same dims.
    """
    ex = ex.copy()
    up = ex.Q_final >= 0
    q_min = ex.Q_min if "Q_min" in ex else xr.full_like(ex.Q_max, np.nan)
    t_min = ex.t_Q_min if "t_Q_min" in ex else xr.full_like(ex.Q_max, np.nan)
    ex["Q_peak"] = xr.where(up, ex.Q_max, q_min).where(np.isfinite(ex.Q_final))
    ex["t_Q_peak"] = xr.where(up, ex.t_Q_max, t_min).where(np.isfinite(ex.Q_final))
    ex["overshoot"] = abs(ex.Q_peak) - abs(ex.Q_final)
    ex["rel_overshoot"] = (ex.overshoot / abs(ex.Q_peak)).where(abs(ex.Q_peak) >= 0.01)
    ex["rise"] = ex.Q_max - ex.Q_final
    return ex


def run_point(tissue, targets, spec, p, j, cases=CASES):
    """All targets, both activities and ``cases`` at one (p, j): :func:`target_extremes`."""
    setup = ResponseSetup(
        t_relax=spec["t_relax"], t_final=spec["t_final"], output_dt=spec["output_dt"],
        alpha=spec["alpha"], activities=tuple(spec["activities"]), cases=tuple(cases),
        options=SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                              rtol=spec["rtol"], atol=spec["atol"]))
    ds = target_responses(tissue, spec["K_A"], p * spec["K_A"], j * spec["K_A"], targets, setup)
    ex = target_extremes(ds)
    ex["degenerate"] = ds.degenerate
    ex["message"] = ds.message
    return ex.expand_dims(p=[p], j=[j])


def series_runs(tissue, spec, examples, cases=CASES):
    """Q_c(t) of single cells under medial activity, for the figure's time panels.

    Parameters
    ----------
    tissue : Tissue
    spec : dict
        The sweep's task spec (``pj_sweep_config``).
    examples : list of (label, p, j, cell)

    Returns
    -------
    xarray.Dataset
        ``Q(example, case, time)``, ``R(...)``, ``status(example, case)``; coordinates
        ``label``, ``p``, ``j``, ``cell`` along ``example``.
    """
    setup = ResponseSetup(
        t_relax=spec["t_relax"], t_final=spec["t_final"], output_dt=spec["output_dt"],
        alpha=spec["alpha"], activities=("medial",), cases=tuple(cases),
        options=SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                              rtol=spec["rtol"], atol=spec["atol"]))
    out = []
    for k, (_label, p, j, cell) in enumerate(examples):
        ds = target_responses(tissue, spec["K_A"], p * spec["K_A"], j * spec["K_A"], [cell],
                              setup).isel(activity=0, target=0, drop=True)
        out.append(ds[["R", "Q", "status"]].drop_vars("target_cell", errors="ignore")
                   .expand_dims(example=[k]))
    res = xr.concat(out, dim="example")
    return res.assign_coords(label=("example", [e[0] for e in examples]),
                             p=("example", [float(e[1]) for e in examples]),
                             j=("example", [float(e[2]) for e in examples]),
                             cell=("example", [int(e[3]) for e in examples]))


def choose_examples(sweep, wide, central):
    """The figure's four single-cell examples (label, p, j, cell): the wide grid's largest
    medial overshoot, the sweep's largest medial overshoot (plastic cases), the study's
    evolution point (1, 0.05) with its followed (central) cell, and the lowest medial Q(10)
    at the wide-grid point with the lowest <Q(10)> (nu_A)."""
    ex = []
    for name, ds, cases in (("wide grid: largest", wide, ["nu_A", "nu_P"]),
                            ("sweep: largest", sweep, ["nu_A", "nu_P"])):
        ov = ds.overshoot.sel(activity="medial", case=cases)
        _, w = _where(ov, "argmax")
        ex.append((f"{name} medial overshoot ({CASE_LABEL[w['case']]})", w["p"], w["j"],
                   int(ds.target_cell.values[w["target"]])))
    ex.append(("the study's Fig. 8-right point, its central cell", 1.0, 0.05, int(central)))
    s = wide.sel(case="nu_A", activity="medial")
    _, w = _where(s.Q_final.mean("target"), "argmin")
    _, wt = _where(s.Q_final.sel(w), "argmin")
    ex.append(("lowest ⟨Q(10)⟩ (ν_A): its lowest target", w["p"], w["j"],
               int(wide.target_cell.values[wt["target"]])))
    return ex


def plot_series(ser, k, ax=None):
    """Q_c(t) of example ``k`` of :func:`series_runs` for every case; returns the lines."""
    if ax is None:
        ax = Figure().subplots()
    e = ser.isel(example=k)
    t = ser.time.values
    lines = [ax.plot(t, e.Q.sel(case=c).values, color=CASE_COLOR[str(c)],
                     label=CASE_LABEL[str(c)])[0] for c in ser.case.values]
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("t")
    ax.set_ylabel("Q_c(t)")
    ax.set_title(f"{str(e.label.values)}\np = {float(e.p):g}, j = {float(e.j):g}, cell "
                 f"{int(e.cell)}, medial", fontsize=8)
    ax.legend(fontsize=7)
    return lines


def point_path(p, j):
    return OUT / f"point_p{p:g}_j{j:g}.nc"


def sweep_extremes(maps: xr.Dataset) -> xr.Dataset:
    """The same observables as :func:`target_extremes` (without ``Q_min``) from the sweep's
    per-target maps (``studies/nonlinear/maps.nc``, irregular tissue)."""
    m = maps.sel(tissue="voronoi", drop=True)
    live = m.degenerate.astype(str) == ""
    ok = live & np.isfinite(m.Q_final)
    out = xr.Dataset({k: m[k].where(ok) for k in ("R_final", "R_max", "Q_final", "Q_max",
                                                  "t_Q_max")})
    out["ok"] = ok
    # a failed target run has no Q(10) in maps.nc (its n_failed counts it)
    out["failed"] = live & ~np.isfinite(m.Q_final)
    return overshoots(out)


def _sweep_failures(sweep: xr.Dataset) -> str:
    """The sweep's failed target runs, in words (left out of every number of section 1)."""
    f = sweep.failed
    n = int(f.sum())
    if not n:
        return "0 failed"
    where = []
    for idx in np.argwhere(f.values):
        c = dict(zip(f.dims, idx))
        where.append(", ".join(f"{d} {f[d].values[i]}" for d, i in c.items()
                               if d in ("p", "j", "case", "activity", "target")))
    return f"{n} failed (left out: {'; '.join(where)})"


def _where(da, fn):
    """(value, {dim: coordinate}) of the nan-min/max of ``da``."""
    vals = da.values
    if not np.isfinite(vals).any():
        return np.nan, {}
    i = np.unravel_index(int(getattr(np, f"nan{fn}")(vals)), vals.shape)
    return float(vals[i]), {d: da[d].values[k].item() for d, k in zip(da.dims, i)}


def _loc(where, ex=None):
    s = f"p = {where['p']:g}, j = {where['j']:g}, target {where['target']}"
    if ex is not None and "target_cell" in ex.coords:
        s += f" (cell {int(ex.target_cell.values[where['target']])})"
    return s


def claim_rows(ex: xr.Dataset, activities=("medial", "perimeter"), cases=CASES):
    """Markdown table rows (one per case and activity) of the per-target numbers of
    :func:`overshoots` datasets (dims ``p, j, case, activity, target``)."""
    rows = []
    for case in cases:
        for act in activities:
            s = ex.sel(case=case, activity=act)
            n = int(s.ok.sum())
            neg = int((s.Q_final < 0).sum())
            mean = s.Q_final.mean("target")
            qmin, wmin = _where(s.Q_final, "argmin")
            ov, wov = _where(s.overshoot, "argmax")
            rel, wrel = _where(s.rel_overshoot, "argmax")
            rev = int(((s.Q_max > 0.01) & (s.Q_final < 0)).sum())

            def at(w, name):
                return float(s[name].sel(w)) if w else np.nan

            rows.append(
                f"| {CASE_LABEL[case]} | {act} | {neg}/{n} | "
                f"{int((mean < 0).sum())}/{int(np.isfinite(mean).sum())} | "
                f"{float(mean.min()):+.4f} | {qmin:+.4f} ({_loc(wmin, ex)}) | "
                f"{ov:.4f} ({_loc(wov, ex)}: Q_peak {at(wov, 'Q_peak'):+.4f} at t_relax + "
                f"{at(wov, 't_Q_peak'):.1f}, Q(10) {at(wov, 'Q_final'):+.4f}) | "
                f"{100 * rel:.0f} % ({_loc(wrel, ex)}: Q_peak {at(wrel, 'Q_peak'):+.4f}, "
                f"Q(10) {at(wrel, 'Q_final'):+.4f}) | {rev} |")
    return rows


HEADER = ("| case | activity | runs with Q(10) < 0 | points with ⟨Q(10)⟩ < 0 | min ⟨Q(10)⟩ | "
          "min Q(10) (where) | largest overshoot (where) | largest relative overshoot (where) | "
          "sign reversals (Q_max > 0.01, Q(10) < 0) |\n|---|---|---|---|---|---|---|---|---|")


def per_point_counts(ex, case, act):
    s = ex.sel(case=case, activity=act)
    return (s.Q_final < 0).sum("target"), s.ok.sum("target")


def plot_extreme_map(da, ax=None, *, cmap="viridis", center=None, marks=None, outline=True):
    """A p-j map (log p) with the sweep's range outlined.

    Parameters
    ----------
    da : xarray.DataArray
        Dims ``p`` and ``j``.
    ax : matplotlib Axes, optional
    cmap : str
    center : float, optional
        Centre of a diverging colour scale.
    marks : xarray.DataArray of str, optional
        Text on each point.
    outline : bool
        Draw the sweep's range (p 0.05-1.5, j 0-0.35) as a dashed rectangle.

    Returns
    -------
    matplotlib.collections.QuadMesh
    """
    mesh = plot_pj_map(da, ax, cmap=cmap, center=center, marks=marks)
    ax = mesh.axes
    if outline:
        ax.add_patch(Rectangle((SWEEP_P[0], SWEEP_J[0]), SWEEP_P[1] - SWEEP_P[0],
                               SWEEP_J[1] - SWEEP_J[0], fill=False, ls="--", lw=1.5,
                               ec="k"))
    return mesh


def figure(wide: xr.Dataset, series: xr.Dataset | None = None):
    """Maps over the wide grid, one row per (case, activity): the fraction of targets with
    Q(10) < 0, <Q(10)>, and the largest absolute and relative overshoot over the targets.

    Parameters
    ----------
    wide : xarray.Dataset
        :func:`overshoots` of the wide grid, dims ``(p, j, case, activity, target)``.
    series : xarray.Dataset, optional
        :func:`series_runs`: a last row of Q_c(t) panels.

    Returns
    -------
    matplotlib.figure.Figure
    """
    rows = [(c, a) for a in ("medial", "perimeter") for c in ("nu_A", "nu_P", "none")]
    n_rows = len(rows) + (series is not None)
    fig = Figure(figsize=(17, 4 * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, 4)
    if series is not None:
        for k, ax in enumerate(axes[-1][:series.sizes["example"]]):
            plot_series(series, k, ax)
    ov_max = float(wide.overshoot.max())
    for row, (case, act) in zip(axes, rows):
        s = wide.sel(case=case, activity=act)
        neg, n = per_point_counts(wide, case, act)
        frac = neg / n
        panels = [(frac, "fraction of targets with Q(10) < 0", "Reds", None, None, (0, 1)),
                  (s.Q_final.mean("target"), "⟨Q(10)⟩", "RdBu_r", 0.0, None, None),
                  (s.overshoot.max("target"), "largest overshoot |Q_peak| − |Q(10)|",
                   "viridis", None, None, (0, ov_max)),
                  (s.rel_overshoot.max("target"), "largest relative overshoot", "viridis",
                   None, None, (0, 1))]
        for ax, (da, title, cmap, center, mk, clim) in zip(row, panels):
            mesh = plot_extreme_map(da, ax, cmap=cmap, center=center, marks=mk)
            if clim is not None:
                mesh.set_clim(*clim)
            ax.set_xticks(wide.p.values, [f"{x:g}" for x in wide.p.values], fontsize=7)
            ax.minorticks_off()
            fig.colorbar(mesh, ax=ax, shrink=0.85)
            ax.set_title(f"{CASE_LABEL[case]}, {act}: {title}", fontsize=9)
    fig.suptitle("494-cell irregular tissue, α = 0.5, 25 targets per point; dashed: the sweep's "
                 "range (p 0.05–1.5, j 0–0.35); last row: Q_c(t) of single cells (the counts and "
                 "values are in extremes.md)",
                 fontsize=11)
    return fig


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report-only", action="store_true", help="no new points")
    ap.add_argument("--max-points", type=int, default=None, help="compute at most this many")
    args = ap.parse_args(argv)
    nl_cfg = tomllib.loads((NONLINEAR / "config.toml").read_text())
    _, spec, _ = pj_sweep_config(nl_cfg)
    t1, solver = artefacts.load_script(NONLINEAR / "run.py", "nonlinear_run").sweep_settings(
        nl_cfg, False)
    prov = artefacts.provenance(t1=t1, solver=solver, sources={
        "maps.nc": artefacts.read_provenance(NONLINEAR / "maps.nc")},
        points=f"{OUT.relative_to(artefacts.project_root(HERE) or HERE.parents[1])}/ (cached; each point file has its own "
        "provenance_* attributes)")
    tissue = voronoi_tissue(spec["cells"], seed=spec["seed"])
    targets = choose_targets(tissue.n_cells, spec["targets"], spec["target_seed"])
    OUT.mkdir(parents=True, exist_ok=True)
    done = 0
    t_all = time.perf_counter()
    if not args.report_only:
        for p in WIDE_P:
            for j in WIDE_J:
                path = point_path(p, j)
                if path.exists() or (args.max_points is not None and done >= args.max_points):
                    continue
                t0 = time.perf_counter()
                ex = run_point(tissue, targets, spec, p, j)
                write_dataset(artefacts.stamp(ex, prov), path)
                done += 1
                print(f"p = {p:g}, j = {j:g}: {time.perf_counter() - t0:.1f} s, "
                      f"{int((~ex.ok).sum())} runs failed", flush=True)
    print(f"{done} new points in {time.perf_counter() - t_all:.1f} s", flush=True)
    parts = [xr.open_dataset(point_path(p, j)).load() for p in WIDE_P for j in WIDE_J
             if point_path(p, j).exists()]
    if not parts:
        return
    wide = xr.combine_by_coords(parts, combine_attrs="drop_conflicts")
    wide["ok"] = wide.ok.fillna(False).astype(bool)   # points not (yet) run: no runs
    wide["failed"] = (wide.failed if "failed" in wide else ~wide.ok).fillna(False).astype(bool)
    wide = wide.drop_vars(["overshoot", "undershoot"], errors="ignore")  # older point files
    wide["message"] = wide.message.fillna("").astype(str)
    wide = overshoots(wide)
    sweep = sweep_extremes(xr.open_dataset(NONLINEAR / "maps.nc").load())
    md = report(sweep, wide, targets)
    if len(wide.p) > 1 and len(wide.j) > 1:
        spath = OUT / "series.nc"
        examples = choose_examples(sweep, wide, tissue.central_cell())
        ser = xr.open_dataset(spath).load() if spath.exists() else None
        if ser is None or list(ser.label.values) != [e[0] for e in examples] or \
                list(ser.cell.values) != [e[3] for e in examples]:
            ser = series_runs(tissue, spec, examples)
            write_dataset(artefacts.stamp(ser, prov), spath)
        with atomic_path(HERE / "extremes.png") as tmp:
            figure(wide, ser).savefig(tmp, dpi=80, format="png",
                                      metadata=artefacts.png_metadata(prov))
        md += "\n" + series_table(ser)
    with atomic_path(HERE / "extremes.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(md, prov))
    print("wrote extremes.md" + (", extremes.png" if len(wide.p) > 1 else ""))


def series_table(ser) -> str:
    """Markdown lines for the figure's single-cell examples."""
    lines = ["### The figure's single-cell examples (medial activity; last row of "
             "extremes.png)", "", "| example | p | j | cell | case | Q_max (t − t_relax) | "
             "Q(10) | Q_max − Q(10) |", "|---|---|---|---|---|---|---|---|"]
    t = ser.time.values - ser.time.values[0]
    for k in range(ser.sizes["example"]):
        e = ser.isel(example=k)
        for c in ser.case.values:
            q = e.Q.sel(case=c).values
            i = int(np.nanargmax(q))
            lines.append(f"| {str(e.label.values)} | {float(e.p):g} | {float(e.j):g} | "
                         f"{int(e.cell)} | {CASE_LABEL[str(c)]} | {q[i]:+.4f} ({t[i]:.1f}) | "
                         f"{q[-1]:+.4f} | {q[i] - q[-1]:.4f} |")
    return "\n".join(lines) + "\n"


def _grid_table(da, fmt):
    """Markdown p x j table of ``da`` (dims p, j) with ``fmt`` applied to each value."""
    lines = ["| p \\ j | " + " | ".join(f"{x:g}" for x in da.j.values) + " |",
             "|---" * (len(da.j) + 1) + "|"]
    for p in da.p.values:
        lines.append(f"| {p:g} | " + " | ".join(fmt(da.sel(p=p, j=j)) for j in da.j.values)
                     + " |")
    return lines + [""]


def report(sweep, wide, targets) -> str:
    lines = ["# Plasticity extremes: every target, a wider (p, j) range", "",
             "Generated by `python studies/plasticity/extremes.py`. 494-cell irregular tissue, "
             "α = 0.5, the 25 targets of the sweep (cells "
             + ", ".join(str(int(c)) for c in targets) + ", the same at every point). "
             "Q = Q_c(t = 10) = (b/a)_relax − (b/a)(10) of each target run (> 0: more "
             "elongated). Overshoot = |Q_peak| − |Q(10)|, Q_peak the extremum of Q_c(t) over "
             "5 ≤ t ≤ 10 in the direction Q ends (Q_max if Q(10) ≥ 0, Q_min if < 0); relative "
             "overshoot = overshoot / |Q_peak| (only where |Q_peak| ≥ 0.01); a sign reversal is "
             "a run with Q_max > 0.01 that ends with Q(10) < 0.", "",
             "## 1. The study's 8 × 8 sweep, every target (`studies/nonlinear/maps.nc`)", "",
             "maps.nc holds every target (dims p, j, case, activity, target): Q(10), Q_max, "
             "t_Q_max, but not Q_min, so the overshoot of a run that ends with Q(10) < 0 (most "
             "perimeter runs) is not available here (NaN; see the wide grid, which keeps Q_min). "
             "56 non-degenerate points (j = 0 left out) × 25 targets = 1400 runs per case and "
             f"activity; {_sweep_failures(sweep)}.", "", HEADER]
    lines += claim_rows(sweep)
    lines += ["", "Medial activity, sweep: runs with Q(10) < 0 of 25 per point", ""]
    for case in CASES:
        neg = (sweep.Q_final.sel(case=case, activity="medial") < 0).sum("target")
        lines += [f"**{CASE_LABEL[case]}** ({int(neg.sum())} runs)", ""]
        lines += _grid_table(neg.where(sweep.ok.any("target").sel(case=case, activity="medial")),
                             lambda v: "—" if not np.isfinite(v) else f"{int(v)}")
    lines += ["Medial activity, sweep: runs with an overshoot above 0.03 / 0.05 (of 1400), and "
              "at the evolution point (p, j) = (1, 0.05) (the study's 'black square'):", "",
              "| case | runs > 0.03 | runs > 0.05 | runs with relative overshoot > 20 % | "
              "(1, 0.05): largest overshoot (target) | (1, 0.05): largest relative |",
              "|---|---|---|---|---|---|"]
    for case in CASES:
        s = sweep.sel(case=case, activity="medial")
        pt = s.sel(p=1.0, j=0.05)
        k = int(pt.overshoot.argmax("target"))
        kr = int(pt.rel_overshoot.fillna(-1).argmax("target"))
        lines.append(
            f"| {CASE_LABEL[case]} | {int((s.overshoot > 0.03).sum())} | "
            f"{int((s.overshoot > 0.05).sum())} | {int((s.rel_overshoot > 0.2).sum())} | "
            f"{float(pt.overshoot[k]):.4f} (target {k}, cell {int(s.target_cell[k])}; Q_max "
            f"{float(pt.Q_max[k]):.4f} at t_relax + {float(pt.t_Q_max[k]):.1f}, Q(10) "
            f"{float(pt.Q_final[k]):.4f}) | {100 * float(pt.rel_overshoot[kr]):.0f} % (target "
            f"{kr}) |")
    n_pts = int(wide.ok.any(("case", "activity", "target")).sum())
    lines += ["", f"## 2. The wide grid ({len(wide.p)} p × {len(wide.j)} j, {n_pts} points run, "
              "every target rerun)", "",
              f"p ∈ {{{', '.join(f'{x:g}' for x in wide.p.values)}}}, j ∈ "
              f"{{{', '.join(f'{x:g}' for x in wide.j.values)}}} (the sweep: p 0.05–1.5, "
              f"j 0–0.35); three cases × two activities × 25 targets per point; "
              f"{int(wide.failed.sum())} target runs failed (kept as far as they got, left out "
              "of every number below).", "", HEADER]
    lines += claim_rows(wide)
    lines += ["", "### Per point, medial activity: runs with Q(10) < 0 / runs that ended, "
              "⟨Q(10)⟩", ""]
    for case in CASES:
        s = wide.sel(case=case, activity="medial")
        tab = xr.Dataset({"neg": (s.Q_final < 0).sum("target"), "n": s.ok.sum("target"),
                          "mu": s.Q_final.mean("target")})
        lines += [f"**{CASE_LABEL[case]}**", ""]
        lines += _grid_table(tab, lambda v: (f"{int(v.neg)}/{int(v.n)}, {float(v.mu):+.3f}"
                                             if int(v.n) else "not run / all failed"))
    for act in ("medial", "perimeter"):
        lines += [f"### Per point, {act} activity: largest overshoot over the targets "
                  "(relative in brackets)", ""]
        for case in CASES:
            s = wide.sel(case=case, activity=act)
            tab = xr.Dataset({"ov": s.overshoot.max("target"),
                              "rel": s.rel_overshoot.max("target")})
            lines += [f"**{CASE_LABEL[case]}**", ""]
            lines += _grid_table(tab, lambda v: f"{float(v.ov):.3f} ({100 * float(v.rel):.0f} %)")
    fails = sorted({str(f) for f in wide.message.where(wide.failed, "").values.ravel() if str(f)})
    if fails:
        lines += ["### Failed runs: messages", ""] + [f"- {f}" for f in fails[:10]] + [""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
