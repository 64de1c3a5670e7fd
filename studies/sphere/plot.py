"""Charts and tables of the sphere drift-control study.

    python studies/sphere/plot.py [results.nc] [--out DIR]

Reads the netCDF written by ``run.py`` (default ``results.nc`` next to this file) and writes,
next to it (or into ``--out``), with the suffix ``_quick`` when the file is a quick run:

* ``sphere_work_precision.png``: max position error against wall time and against RHS evaluations;
* ``sphere_drift_cost.png``: largest drift before projection, and drift of the output positions,
  against wall time;
* ``sphere_time.png``: pre-projection step drift, output drift and position error against time
  for one representative setting per method;
* ``sphere_gamma.png``: IDA "stabilise" against the Baumgarte rate gamma;
* ``tables.md``: every number behind the charts.

Every ``plot_*`` function draws on ``ax`` (a new figure with one axes when None) and returns the
list of artists it made (``artists[0].axes.figure`` is the figure).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from vertexpulse.io import atomic_path, read_dataset

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
FLOOR = 1e-17          # zero drift (exact projection) is drawn at this floor
LABELS = {"ida-stabilise": "IDA, Baumgarte", "ida-project": "IDA, project at restarts",
          "cvode-bdf": "CVODE BDF, project", "cvode-adams": "CVODE Adams, project",
          "euler": "Euler, project every step"}
COLORS = {"ida-stabilise": "C0", "ida-project": "C1", "cvode-bdf": "C2", "cvode-adams": "C3",
          "euler": "C4"}


def _axes(ax):
    if ax is None:
        fig = Figure(figsize=(5.5, 4), layout="constrained")
        ax = fig.add_subplot()
    return ax


def _ladder(ds, method):
    """Indices of the method's settings from loose to tight (large to small rtol or dt)."""
    sv = ds.setting_value.sel({"method": method}).values
    idx = np.flatnonzero(np.isfinite(sv))
    return idx[np.argsort(-sv[idx])]


def _label(ds, method):
    lab = LABELS.get(method, method)
    if method == "ida-stabilise":
        lab += f" (γ = {ds.attrs['ladder_gamma']:g})"
    return lab


def plot_cost(ds, y="err", x="wall", ax=None):
    """``y`` (a per-run variable) against cost ``x`` ("wall", "rhs_evals", "steps"), one line per
    method from loose to tight; failed runs as crosses at the top of the axes."""
    ax = _axes(ax)
    artists = []
    for m in ds.method.values:
        idx = _ladder(ds, m)
        sub = ds.sel({"method": m}).isel(setting=idx)
        ok = sub.status.values == "success"
        xv, yv = sub[x].values, np.maximum(sub[y].values, FLOOR)
        artists += ax.loglog(xv[ok], yv[ok], "o-", ms=4, color=COLORS.get(m), label=_label(ds, m))
        if (~ok).any():
            artists.append(ax.scatter(xv[~ok], np.full((~ok).sum(), 1.0), marker="x",
                                      color=COLORS.get(m), transform=ax.get_xaxis_transform()))
    ax.set_xlabel({"wall": "wall time [s]", "rhs_evals": "RHS / residual evaluations",
                   "steps": "accepted steps"}[x])
    ax.set_ylabel({"err": "max |r − r_ref| over outputs",
                   "max_drift": "max drift before projection",
                   "drift_out": "max drift of output positions"}[y])
    ax.grid(True, which="major", alpha=0.3)
    return artists


def representative(ds, method, rtol=1e-6, dt=0.01):
    """The setting index closest (in log) to ``rtol`` (or Euler ``dt``)."""
    sv = ds.setting_value.sel({"method": method}).values
    target = dt if method == "euler" else rtol
    ok = np.isfinite(sv)
    d = np.where(ok, np.abs(np.log(np.where(ok, sv, 1.0)) - np.log(target)), np.inf)
    return int(np.argmin(d))


def plot_time(ds, var="err_t", settings=None, ax=None):
    """``var`` (a ``*_t`` series) against time, one line per method at ``settings`` (dict method
    -> setting index; default :func:`representative`)."""
    ax = _axes(ax)
    artists = []
    t = ds.time.values
    for m in ds.method.values:
        j = (settings or {}).get(m, representative(ds, m))
        sv = float(ds.setting_value.sel({"method": m}).values[j])
        kind = str(ds.setting_kind.sel({"method": m}).values)
        y = np.maximum(ds[var].sel({"method": m}).isel(setting=j).values, FLOOR)
        if var != "drift_out_t":          # t = 0 is the exact initial state
            t, y = ds.time.values[1:], y[1:]
        artists += ax.semilogy(t, y, "-", lw=1.3, color=COLORS.get(m),
                               label=f"{_label(ds, m)}, {kind} {sv:g}")
    ax.set_xlabel("time")
    ax.set_ylabel({"err_t": "max |r − r_ref|",
                   "drift_out_t": "drift of output positions (projected: round-off)",
                   "drift_step_t": "max step drift before projection"}[var])
    ax.grid(True, which="major", alpha=0.3)
    return artists


def plot_gamma(ds, var="max_drift", ax=None):
    """IDA "stabilise" ``var`` against gamma (gamma = 0 at the left end), one line per tolerance;
    failed runs hollow."""
    ax = _axes(ax)
    artists = []
    g = ds.gamma.values
    xpos = np.arange(len(g))
    failed_labelled = False
    for i, rt in enumerate(ds.gamma_rtol.values):
        sub = ds.isel(gamma_rtol=i)
        y = sub[f"gamma_{var}"].values.astype(float)
        if var not in ("wall", "steps", "rhs_evals"):
            y = np.maximum(y, FLOOR)
        ok = sub.gamma_status.values == "success"
        artists += ax.semilogy(xpos, y, "o-", ms=5, color=f"C{i}", label=f"rtol {rt:g}")
        if (~ok).any():
            artists += ax.semilogy(xpos[~ok], y[~ok], "o", ms=10, mfc="none", color="k",
                                   label=None if failed_labelled else "failed (too much work)")
            failed_labelled = True
    ax.set_xticks(xpos, [f"{v:g}" for v in g])
    ax.set_xlabel("Baumgarte rate γ (0: plain velocity level, never projected)")
    ax.set_ylabel({"max_drift": "max drift (accepted steps)", "err": "max |r − r_ref|",
                   "steps": "accepted steps", "wall": "wall time [s]",
                   "drift_out": "max drift of output positions"}[var])
    ax.grid(True, which="major", alpha=0.3)
    return artists


def plot_gamma_time(ds, var="gamma_drift_out_t", rtol_index=0, ax=None):
    """A gamma-sweep series against time, one line per gamma at one tolerance."""
    ax = _axes(ax)
    artists = []
    t = ds.time.values[1:]
    for j, g in enumerate(ds.gamma.values):
        y = np.maximum(ds[var].isel(gamma_rtol=rtol_index, gamma=j).values[1:], FLOOR)
        artists += ax.semilogy(t, y, "-", lw=1.2, color=f"C{j}", label=f"γ = {g:g}")
    ax.set_xlabel("time")
    ax.set_ylabel({"gamma_drift_out_t": "drift of output positions",
                   "gamma_err_t": "max |r − r_ref|"}[var]
                  + f" (rtol {float(ds.gamma_rtol[rtol_index]):g})")
    ax.grid(True, which="major", alpha=0.3)
    return artists


def _save(fig, path, prov=None):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png",
                    metadata=artefacts.png_metadata(prov) if prov else None)
    return path


def figures(ds, out, suffix="", prov=None):
    cap = (f"{ds.attrs['n_cells']} cells, R = {ds.attrs['radius']:g}, reference "
           f"{ds.attrs['reference']} at {ds.attrs['reference_rtol']:g}")
    paths = []
    fig = Figure(figsize=(12, 4.4), layout="constrained")
    a, b = fig.subplots(1, 2)
    plot_cost(ds, "err", "wall", ax=a)
    plot_cost(ds, "err", "rhs_evals", ax=b)
    a.legend(fontsize=7)
    fig.suptitle(f"Work–precision on the sphere ({cap})", fontsize=10)
    paths.append(_save(fig, out / f"sphere_work_precision{suffix}.png", prov))

    fig = Figure(figsize=(12, 4.4), layout="constrained")
    a, b = fig.subplots(1, 2)
    plot_cost(ds, "max_drift", "wall", ax=a)
    plot_cost(ds, "drift_out", "wall", ax=b)
    a.set_title("largest | |r| − R | / R of an accepted step, before projection", fontsize=9)
    b.set_title(f"at the outputs (exact projection drawn at {FLOOR:g})", fontsize=9)
    a.legend(fontsize=7)
    fig.suptitle(f"Constraint drift against cost ({cap})", fontsize=10)
    paths.append(_save(fig, out / f"sphere_drift_cost{suffix}.png", prov))

    fig = Figure(figsize=(15, 4.4), layout="constrained")
    axs = fig.subplots(1, 3)
    for ax, var in zip(axs, ("drift_step_t", "drift_out_t", "err_t")):
        plot_time(ds, var, ax=ax)
    axs[0].legend(fontsize=7)
    fig.suptitle(f"Against time, one representative setting per method ({cap})", fontsize=10)
    paths.append(_save(fig, out / f"sphere_time{suffix}.png", prov))

    fig = Figure(figsize=(16, 8), layout="constrained")
    axs = fig.subplots(2, 3).ravel()
    for ax, var in zip(axs, ("max_drift", "drift_out", "err", "steps", "wall")):
        plot_gamma(ds, var, ax=ax)
    plot_gamma_time(ds, "gamma_drift_out_t", ds.sizes["gamma_rtol"] - 1, ax=axs[5])
    axs[0].legend(fontsize=8)
    axs[5].legend(fontsize=7)
    fig.suptitle(f"IDA/sparse with Baumgarte stabilisation against γ ({cap}; "
                 f"max_steps {ds.attrs.get('gamma_max_steps', ds.attrs['max_steps'])})",
                 fontsize=10)
    paths.append(_save(fig, out / f"sphere_gamma{suffix}.png", prov))
    return paths


def _f(v, fmt=".2e"):
    v = float(v)
    return "—" if not np.isfinite(v) else format(v, fmt)


def tables(ds) -> str:
    a = ds.attrs
    lines = [f"# Sphere drift-control study{' (quick)' if a['quick'] else ''}", "",
             f"Cap: {a['n_cells']} cells, {a['n_free']} free and {a['n_prescribed']} prescribed "
             f"vertices, R = {a['radius']:g}, mean cell size {a['mean_cell_size']:.3f}, pulses on "
             f"cells {[int(c) for c in np.atleast_1d(a['pulse_cells'])]}; "
             f"{ds.sizes['time']} outputs on "
             f"[0, {float(ds.time[-1]):g}]. Errors are max |r − r_ref| over outputs, vertices "
             "and coordinates (length units); drift is max | |r| − R | / R over the free "
             "vertices.", "",
             "## Reference and cross-checks", "",
             f"Reference: {a['reference']} at rtol = atol = {a['reference_rtol']:g}: "
             f"{a['reference_wall']:.2f} s, {a['reference_steps']} steps, "
             f"{a['reference_rhs_evals']} residual evaluations, max drift "
             f"{a['reference_max_drift']:.1e}.", "",
             "| check | rtol | status | wall [s] | steps | max drift | max |r − r_ref| over "
             "outputs |", "|---|---|---|---|---|---|---|"]
    for c in range(ds.sizes.get("check", 0)):
        lines.append(f"| {ds.check_method.values[c]} | {float(ds.check_rtol[c]):g} | "
                     f"{ds.check_status.values[c]} | {float(ds.check_wall[c]):.2f} | "
                     f"{int(ds.check_steps[c])} | {float(ds.check_max_drift[c]):.1e} | "
                     f"{np.nanmax(ds.check_diff_t.values[c]):.2e} |")
    lines += ["",
             "## Every run of the ladders", "",
             "| method | rtol or dt | status | wall [s] | steps | RHS | Jacobians | max drift "
             "before projection | max drift at outputs | max error |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m in ds.method.values:
        for j in _ladder(ds, m):
            r = ds.sel({"method": m}).isel(setting=j)
            st = str(r.status.values)
            if st != "success":
                st += f" at t = {float(r.t_reached):.3g}"
            lines.append(f"| {_label(ds, m)} | {float(r.setting_value):g} | {st} | "
                         f"{float(r.wall):.3f} | {int(r.steps)} | {int(r.rhs_evals)} | "
                         f"{int(r.jac_evals)} | {_f(r.max_drift, '.1e')} | "
                         f"{_f(r.drift_out, '.1e')} | {_f(r.err)} |")
    lines += ["", "## Cheapest run of each method reaching an error target", "",
              "| error ≤ | " + " | ".join(_label(ds, m) for m in ds.method.values) + " |",
              "|---|" + "---|" * ds.sizes["method"]]
    for target in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7):
        cells = []
        for m in ds.method.values:
            sub = ds.sel({"method": m})
            ok = (sub.status.values == "success") & (sub.err.values <= target)
            if ok.any():
                j = np.flatnonzero(ok)[np.argmin(sub.wall.values[ok])]
                cells.append(f"{float(sub.wall[j]):.3f} s ({float(sub.setting_value[j]):g})")
            else:
                cells.append("—")
        lines.append(f"| {target:g} | " + " | ".join(cells) + " |")
    lines += ["", "## Gamma sweep (IDA/sparse, constraint = \"stabilise\")", "",
              "| rtol | γ | status | wall [s] | steps | RHS | Jacobians | max drift | max drift "
              "at outputs | max error |", "|---|---|---|---|---|---|---|---|---|---|"]
    for i, rt in enumerate(ds.gamma_rtol.values):
        for j, g in enumerate(ds.gamma.values):
            r = ds.isel(gamma_rtol=i, gamma=j)
            st = str(r.gamma_status.values)
            if st != "success":
                st += f" at t = {float(r.gamma_t_reached):.3g} ({r.gamma_message.values})"
            lines.append(f"| {rt:g} | {g:g} | {st} | {float(r.gamma_wall):.3f} | "
                         f"{int(r.gamma_steps)} | {int(r.gamma_rhs_evals)} | "
                         f"{int(r.gamma_jac_evals)} | {_f(r.gamma_max_drift, '.1e')} | "
                         f"{_f(r.gamma_drift_out, '.1e')} | {_f(r.gamma_err)} |")
    lines += ["", f"Total run time of run.py: {a['total_wall']:.0f} s.", ""]
    return "\n".join(lines)


#: The README's "Numbers" rows: (method, rtol or dt).
README_ROWS = (("ida-stabilise", 1e-6), ("ida-project", 1e-6), ("cvode-bdf", 1e-6),
               ("cvode-adams", 1e-6), ("euler", 0.01), ("euler", 5e-4), ("ida-stabilise", 1e-10),
               ("ida-project", 1e-10), ("cvode-bdf", 1e-10), ("cvode-adams", 1e-9))
SHORT = {"ida-stabilise": "IDA Baumgarte", "ida-project": "IDA project", "cvode-bdf": "CVODE BDF",
         "cvode-adams": "CVODE Adams", "euler": "Euler"}


def _g(v, spec=".1e"):
    """1.5e-8 style (no zero-padded exponent); '—' for NaN."""
    v = float(v)
    if not np.isfinite(v):
        return "—"
    mant, exp = format(v, spec).split("e")
    return f"{mant}e{int(exp)}"


def _n(v):
    return f"{int(v):,}".replace(",", " ")


def readme_blocks(ds) -> dict[str, str]:
    """The README's tables "numbers", "cheapest" and "gamma", from a full ``results.nc``."""
    num = ["| method | rtol / dt | wall [s] | steps | RHS | drift before proj. | drift at outputs "
           "| error |", "|---|---|---|---|---|---|---|---|"]
    for m, x in README_ROWS:
        sub = ds.sel({"method": m})
        j = int(np.argmin(np.abs(np.log(sub.setting_value.values / x))))
        r = sub.isel(setting=j)
        name = SHORT[m] + (f" γ={ds.attrs['ladder_gamma']:g}" if m == "ida-stabilise" else "")
        st = "" if str(r.status.values) == "success" else f" ({r.status.values})"
        num.append(f"| {name} | {'dt ' if m == 'euler' else ''}{_g(x, '.0e')} | "
                   f"{float(r.wall):.2f} | {_n(r.steps)} | {_n(r.rhs_evals)} | "
                   f"{_g(r.max_drift)} | {_g(r.drift_out)} | {_g(r.err, '.2e')}{st} |")
    cheap = ["| error ≤ | " + " | ".join(SHORT[m] for m in ds.method.values) + " |",
             "|---|" + "---|" * ds.sizes["method"]]
    for target in (1e-3, 1e-4, 1e-5, 1e-6):
        cells = []
        for m in ds.method.values:
            sub = ds.sel({"method": m})
            good = sub.status.values == "success"
            ok = good & (sub.err.values <= target)
            pre = "dt " if m == "euler" else ""
            if ok.any():
                j = np.flatnonzero(ok)[np.argmin(sub.wall.values[ok])]
                cells.append(f"{float(sub.wall[j]):.2f} s ({pre}"
                             f"{_g(sub.setting_value[j], '.0e')})")
            elif good.any():
                j = np.flatnonzero(good)[np.nanargmin(sub.err.values[good])]
                cells.append(f"— ({pre}{_g(sub.setting_value[j], '.0e')} gives "
                             f"{_g(sub.err[j])})")
            else:
                cells.append("—")
        cheap.append(f"| {_g(target, '.0e')} | " + " | ".join(cells) + " |")
    gam = ["| rtol | " + " | ".join(("γ = " if j == 0 else "") + f"{g:g}"
                                     for j, g in enumerate(ds.gamma.values)) + " |",
           "|---|" + "---|" * ds.sizes["gamma"]]
    for i, rt in enumerate(ds.gamma_rtol.values):
        r = ds.isel(gamma_rtol=i)
        ok = r.gamma_status.values == "success"
        gam.append(f"| {_g(rt, '.0e')}: drift at outputs | " + " | ".join(
            _g(d) if o else "**failed**" for d, o in zip(r.gamma_drift_out.values, ok)) + " |")
        gam.append(f"| {_g(rt, '.0e')}: steps / error | " + " | ".join(
            f"{_n(st)} / {_g(e, '.2e')}" if o else f"{_n(st)} at t = {float(t):.2g}"
            for st, e, o, t in zip(r.gamma_steps.values, r.gamma_err.values, ok,
                                   r.gamma_t_reached.values)) + " |")
    return {"numbers": "\n".join(num), "cheapest": "\n".join(cheap), "gamma": "\n".join(gam)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", type=Path, default=HERE / "results.nc")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: the "
                    "results' folder)")
    args = ap.parse_args(argv)
    ds = read_dataset(args.results)
    out = args.out or args.results.parent
    out.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if int(ds.attrs.get("quick", 0)) else ""
    prov = artefacts.derived(args.results)
    paths = figures(ds, out, suffix, prov)
    with atomic_path(out / f"tables{suffix}.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(ds), prov))
    paths.append(out / f"tables{suffix}.md")
    if not suffix and out.resolve() == HERE:
        for name, text in readme_blocks(ds).items():
            artefacts.write_block(HERE / "README.md", name, text,
                                  source=f"studies/sphere/plot.py from {args.results.name}")
    for p in paths:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
