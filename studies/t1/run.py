"""T1 study, first piece: a planar scene with T1 transitions (``studies/examples/t1.toml``).

    python studies/t1/run.py [--quick] [--out DIR]

Measures, on the 48-cell noisy regular periodic tissue with perimeter activity on two triples of
cells (three T1s by t = 1.3):

(a) the T1 times against ``rtol`` (CVODE BDF and Adams, rtol = atol = 1e-4 ... 1e-8, reference
    CVODE BDF rtol 1e-10) and against ``dt`` (Euler, the peers' scheme, which detects a T1 at
    the end of a step: dt = 0.02 ... 0.0025, and two smaller steps 0.00125, 0.000625 to see the
    order), with the fitted order (least-squares log-log slope of |t - t_ref| against rtol or dt)
    of every T1, the first one included. T1s are matched to the reference's by their four cells.
(b) the sensitivity of the outcome (number of T1s, first T1 time, final mean anisotropy, final
    areas against the default l_T1 = 0.01, l_new = 1.5 l_T1) to ``l_T1`` in {0.005, 0.01, 0.02,
    0.04} and ``l_new / l_T1`` in {1.25, 1.5, 2, 3}, with CVODE BDF rtol 1e-8 and with Euler
    dt = 0.01 (Kursawe et al.'s effect, now separated from the step);
(c) the wall time of the scene's default solver (CVODE Adams rtol 1e-6), CVODE BDF rtol 1e-8
    and Euler dt = 0.005 with T1s on and with ``t1.enabled = false``, both up to just before the
    first T1 (the cost of watching the events), interleaved, best of 3 (each sample the mean
    solver wall time of 10 integrations).

Writes ``results.nc`` and ``tables.md`` next to this file (or in ``--out``; ``--quick``: two
values of each sweep, ``results_quick.nc``, ``tables_quick.md``, a few seconds); the figures are
``plot.py``'s. The whole study takes about 20 s on one core. A full run into this folder also
rewrites the README's generated tables (blocks ``rtol``, ``dt``, ``sensitivity``, ``cost``);
``--tables-only`` rewrites them and ``tables.md`` from the ``results.nc`` there, running nothing.

T1 transitions: the subject of the study, so on (the scene's ``[t1]`` table, the package
defaults l_T1 = 0.01, l_new = 0.015 x the mean initial edge), varied in (b), off in (c)'s
comparison runs.
"""

from __future__ import annotations

import argparse
import math
import re
import time
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from vertexpulse import io
from vertexpulse.app import build, load_scene, run_built, set_keys

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
SCENE = HERE.parent / "examples" / "t1.toml"

RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
RTOL_REF = 1e-10
METHODS = ("cvode-bdf", "cvode-adams")
DTS = (0.02, 0.01, 0.005, 0.0025, 0.00125, 0.000625)
#: The steps the order in dt is fitted on when they all finish (the brief's four are the first).
L_T1 = (0.005, 0.01, 0.02, 0.04)
RATIOS = (1.25, 1.5, 2.0, 3.0)


def cvode_keys(method, rtol):
    """Scene keys of CVODE ``method`` at rtol = atol = ``rtol``."""
    return {"solver.method": method, "solver.rtol": rtol, "solver.atol": rtol}


SENS_SOLVERS = {"cvode-bdf 1e-8": cvode_keys("cvode-bdf", 1e-8),
                "euler 0.01": {"solver.method": "euler", "solver.dt": 0.01}}
COST_SOLVERS = {"cvode-adams 1e-6": {}, "cvode-bdf 1e-8": cvode_keys("cvode-bdf", 1e-8),
                "euler 0.005": {"solver.method": "euler",
                                                        "solver.dt": 0.005}}
REPEATS = 3
#: Integrations per timed sample (one takes 0.02-0.08 s: too short to time alone).
BATCH = 10


def run(scene, keys):
    """Integrate ``scene`` with dotted ``keys`` set; return (trajectory, dataset)."""
    built = build(set_keys(scene, keys))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_built(built)


def t1_times(traj, ref_cells):
    """Times of the reference's T1s (matched by their four cells; NaN where absent)."""
    by_cells = {}
    for ev in traj.t1_events:
        by_cells.setdefault(frozenset(ev.cells), ev.time)
    return np.array([by_cells.get(c, math.nan) for c in ref_cells])


def order(x, err):
    """Least-squares slope of log|err| against log x over the finite, nonzero errors."""
    x, err = np.asarray(x, float), np.abs(np.asarray(err, float))
    ok = np.isfinite(err) & (err > 0)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(x[ok]), np.log(err[ok]), 1)[0])


def outcome(traj, ds):
    """n_t1, first T1 time, final mean anisotropy, final areas (C,), status."""
    first = traj.t1_events[0].time if traj.t1_events else math.nan
    ok = traj.success
    aniso = float(ds.cell_anisotropy.isel(time=-1).mean()) if ok else math.nan
    areas = ds.cell_area.isel(time=-1).values if ok else np.full(ds.sizes["cell"], math.nan)
    return len(traj.t1_events), first, aniso, areas, traj.message


def convergence(scene, rtols=RTOLS, dts=DTS):
    """(a): T1 times against rtol and dt."""
    ref_traj, _ = run(scene, cvode_keys("cvode-bdf", RTOL_REF))
    ref_cells = [frozenset(ev.cells) for ev in ref_traj.t1_events]
    t_ref = np.array([ev.time for ev in ref_traj.t1_events])
    print(f"reference (cvode-bdf rtol {RTOL_REF:g}): T1s at {t_ref}")
    ds = xr.Dataset(coords={"t1_ref": np.arange(len(t_ref)), "solver_method": list(METHODS),
                            "rtol": list(rtols), "dt": list(dts)})
    ds["t_ref"] = ("t1_ref", t_ref)
    ds["t1_ref_cells"] = (("t1_ref", "four"),
                          np.array([ev.cells for ev in ref_traj.t1_events], dtype=int))
    ds["t1_ref_vertices"] = (("t1_ref", "two"),
                             np.array([ev.vertices for ev in ref_traj.t1_events], dtype=int))
    tr = np.full((len(METHODS), len(rtols), len(t_ref)), math.nan)
    ntr = np.zeros((len(METHODS), len(rtols)), dtype=int)
    for i, m in enumerate(METHODS):
        for j, r in enumerate(rtols):
            traj, _ = run(scene, cvode_keys(m, r))
            tr[i, j], ntr[i, j] = t1_times(traj, ref_cells), len(traj.t1_events)
            print(f"  {m} rtol {r:g}: n_t1 = {ntr[i, j]}, error {tr[i, j] - t_ref}")
    ds["t1_time_rtol"] = (("solver_method", "rtol", "t1_ref"), tr)
    ds["n_t1_rtol"] = (("solver_method", "rtol"), ntr)
    te = np.full((len(dts), len(t_ref)), math.nan)
    nte = np.zeros(len(dts), dtype=int)
    status = []
    for k, dt in enumerate(dts):
        traj, _ = run(scene, {"solver.method": "euler", "solver.dt": dt})
        te[k], nte[k] = t1_times(traj, ref_cells), len(traj.t1_events)
        status.append(traj.message)
        print(f"  euler dt {dt:g}: n_t1 = {nte[k]}, error {te[k] - t_ref} ({traj.message})")
    ds["t1_time_dt"] = (("dt", "t1_ref"), te)
    ds["n_t1_dt"] = ("dt", nte)
    ds["status_dt"] = ("dt", np.array(status, dtype=object).astype(str))
    ds["order_rtol"] = (("solver_method", "t1_ref"), np.array(
        [[order(rtols, tr[i, :, n] - t_ref[n]) for n in range(len(t_ref))]
         for i in range(len(METHODS))]))
    ds["order_dt"] = ("t1_ref", np.array([order(dts, te[:, n] - t_ref[n])
                                          for n in range(len(t_ref))]))
    ds["order_dt_brief"] = ("t1_ref", np.array([order(dts[:4], te[:4, n] - t_ref[n])
                                                for n in range(len(t_ref))]))
    ds["order_dt_brief"].attrs["doc"] = "fitted on dt = 0.02 ... 0.0025 only"
    return ds


def sensitivity(scene, l_t1s=L_T1, ratios=RATIOS):
    """(b): outcome against l_T1 and l_new / l_T1, for a tight CVODE and Euler dt = 0.01."""
    names = list(SENS_SOLVERS)
    shape = (len(names), len(l_t1s), len(ratios))
    n_t1 = np.zeros(shape, dtype=int)
    first, aniso = np.full(shape, math.nan), np.full(shape, math.nan)
    areas = np.full(shape + (build(scene).tissue.n_cells,), math.nan)
    status = np.empty(shape, dtype=object)
    for s, name in enumerate(names):
        for i, lt in enumerate(l_t1s):
            for j, ratio in enumerate(ratios):
                keys = dict(SENS_SOLVERS[name], **{"t1.threshold": lt,
                                                   "t1.new_length": lt * ratio})
                traj, ds = run(scene, keys)
                n_t1[s, i, j], first[s, i, j], aniso[s, i, j], a, status[s, i, j] = outcome(
                    traj, ds)
                areas[s, i, j] = a
                print(f"  {name} l_T1 {lt:g} l_new/l_T1 {ratio:g}: n_t1 {n_t1[s, i, j]}, "
                      f"first {first[s, i, j]:.6f}, mean anisotropy {aniso[s, i, j]:.6f} "
                      f"({traj.message})")
    i0, j0 = l_t1s.index(0.01), ratios.index(1.5)
    base = areas[:, i0, j0][:, None, None, :]
    cv = areas[0, i0, j0][None, None, None, :]
    ds = xr.Dataset(coords={"solver": names, "l_T1": list(l_t1s), "l_new_ratio": list(ratios)})
    ds["n_t1_sens"] = (("solver", "l_T1", "l_new_ratio"), n_t1)
    ds["first_t1_time"] = (("solver", "l_T1", "l_new_ratio"), first)
    ds["final_mean_anisotropy"] = (("solver", "l_T1", "l_new_ratio"), aniso)
    ds["final_area"] = (("solver", "l_T1", "l_new_ratio", "cell"), areas)
    ds["final_area_change"] = (("solver", "l_T1", "l_new_ratio"),
                               np.nanmax(np.abs(areas - base), axis=-1))
    ds["final_area_change"].attrs["doc"] = ("max over cells of |A - A(l_T1 = 0.01, l_new = "
                                            "1.5 l_T1)| at t_final, same solver")
    ds["final_area_vs_cvode"] = (("solver", "l_T1", "l_new_ratio"),
                                 np.nanmax(np.abs(areas - cv), axis=-1))
    ds["final_area_vs_cvode"].attrs["doc"] = ("max over cells of |A - A(cvode, l_T1 = 0.01, "
                                              "l_new = 1.5 l_T1)| at t_final")
    ds["status_sens"] = (("solver", "l_T1", "l_new_ratio"), status.astype(str))
    return ds


def cost(scene, t_first):
    """(c): wall time with and without T1 events up to just before the first T1."""
    t_end = math.floor((t_first - 0.01) * 100) / 100
    names = list(COST_SOLVERS)
    cases = ("t1 on", "t1 off")
    wall = np.full((len(names), 2, REPEATS), math.nan)
    steps = np.zeros((len(names), 2), dtype=int)
    rhs = np.zeros((len(names), 2), dtype=int)
    built = {(s, c): build(set_keys(scene, dict(COST_SOLVERS[name], **{
        "t1.enabled": on, "protocol.t_final": t_end})))
        for s, name in enumerate(names) for c, on in enumerate((True, False))}
    for r in range(REPEATS):
        for (s, c), b in built.items():
            total = 0.0
            for _ in range(BATCH):
                traj, ds = run_built(b)
                assert traj.success and not traj.t1_events, traj.message
                total += traj.wall_time
            wall[s, c, r] = total / BATCH
            steps[s, c], rhs[s, c] = ds.attrs["n_steps"], ds.attrs["n_rhs_evals"]
    ds = xr.Dataset(coords={"cost_solver": names, "case": list(cases)})
    ds["wall_best"] = (("cost_solver", "case"), wall.min(axis=-1))
    ds["wall_all"] = (("cost_solver", "case", "repeat"), wall)
    ds["n_steps"] = (("cost_solver", "case"), steps)
    ds["n_rhs_evals"] = (("cost_solver", "case"), rhs)
    ds.attrs["cost_t_final"] = t_end
    for s, name in enumerate(names):
        print(f"  {name} to t = {t_end}: T1s on {wall[s, 0].min():.4f} s, off "
              f"{wall[s, 1].min():.4f} s (best of {REPEATS})")
    return ds


def fmt(x, spec=".3e"):
    return "—" if not np.isfinite(x) else format(x, spec)


def tables(ds) -> str:
    t_ref = ds.t_ref.values
    n = len(t_ref)
    head = " | ".join(f"T1 {k} error" for k in range(n))
    out = ["# T1 study (planar scene `studies/examples/t1.toml`): measured numbers", "",
           "Reference: CVODE BDF rtol = atol = 1e-10.", "",
           "| T1 | t_ref | vertices | cells (lose, lose, gain, gain) |", "|---|---|---|---|"]
    for k in range(n):
        out.append(f"| {k} | {t_ref[k]:.10f} | {tuple(ds.t1_ref_vertices.values[k].tolist())} | "
                   f"{tuple(ds.t1_ref_cells.values[k].tolist())} |")
    out += ["", "## (a) T1 time − reference, against rtol (CVODE, rtol = atol)", "",
            f"| method | rtol | n_t1 | {head} |", "|---|---|---|" + "---|" * n]
    for m in ds.solver_method.values:
        for r in ds.rtol.values:
            e = ds.t1_time_rtol.sel(solver_method=m, rtol=r).values - t_ref
            out.append(f"| {m} | {r:g} | {int(ds.n_t1_rtol.sel(solver_method=m, rtol=r))} | "
                       + " | ".join(fmt(x, "+.2e") for x in e) + " |")
    rt, dts = ds.rtol.values, ds.dt.values
    out += ["", f"Fitted order in rtol (log-log slope of |t − t_ref|, rtol {rt.max():g} … "
            f"{rt.min():g}):", "",
            "| method | " + " | ".join(f"T1 {k}" for k in range(n)) + " |",
            "|---|" + "---|" * n]
    for m in ds.solver_method.values:
        out.append(f"| {m} | " + " | ".join(
            fmt(x, ".2f") for x in ds.order_rtol.sel(solver_method=m).values) + " |")
    out += ["", "## (a) T1 time − reference, against dt (Euler, detected at step ends)", "",
            f"| dt | n_t1 | {head} | status |", "|---|---|" + "---|" * n + "---|"]
    for k, dt in enumerate(ds.dt.values):
        e = ds.t1_time_dt.values[k] - t_ref
        out.append(f"| {dt:g} | {int(ds.n_t1_dt.values[k])} | "
                   + " | ".join(fmt(x, "+.2e") for x in e) + f" | {ds.status_dt.values[k]} |")
    out += ["", "Fitted order in dt (log-log slope of |t − t_ref| over the steps that found "
            "the T1):", "", "| fitted on | " + " | ".join(f"T1 {k}" for k in range(n)) + " |",
            "|---|" + "---|" * n,
            f"| dt = {dts[0]:g} … {dts[:4][-1]:g} | "
            + " | ".join(fmt(x, ".2f") for x in ds.order_dt_brief.values) + " |",
            f"| dt = {dts[0]:g} … {dts[-1]:g} | "
            + " | ".join(fmt(x, ".2f") for x in ds.order_dt.values) + " |"]
    out += ["", "## (b) outcome against l_T1 and l_new (relative to the mean initial edge)", "",
            "Final areas compared with the same solver at the default l_T1 = 0.01, l_new = "
            "1.5 l_T1 (max over cells of |ΔA|); `vs CVODE`: against CVODE BDF 1e-8 at the "
            "default.", "",
            "| solver | l_T1 | l_new/l_T1 | n_t1 | first T1 time | final mean anisotropy | "
            "max |ΔA| | max |ΔA| vs CVODE | status |", "|---|---|---|---|---|---|---|---|---|"]
    for s in ds.solver.values:
        for lt in ds.l_T1.values:
            for ra in ds.l_new_ratio.values:
                p = ds.sel(solver=s, l_T1=lt, l_new_ratio=ra)
                out.append(f"| {s} | {lt:g} | {ra:g} | {int(p.n_t1_sens)} | "
                           f"{fmt(float(p.first_t1_time), '.6f')} | "
                           f"{fmt(float(p.final_mean_anisotropy), '.6f')} | "
                           f"{fmt(float(p.final_area_change), '.2e')} | "
                           f"{fmt(float(p.final_area_vs_cvode), '.2e')} | {p.status_sens.item()} |")
    out += ["", f"## (c) cost of the events: wall time to t = {ds.attrs['cost_t_final']:g} "
            f"(just before the first T1), best of {REPEATS} samples of the mean solver wall time "
            f"of {BATCH} integrations, interleaved", "",
            "| solver | T1s on (s) | T1s off (s) | on / off | steps on/off | RHS on/off |",
            "|---|---|---|---|---|---|"]
    for s, w, st, rh in cost_rows(ds):
        out.append(f"| {s} | {w[0]:.4f} | {w[1]:.4f} | {w[0] / w[1]:.2f} | {st[0]}/{st[1]} | "
                   f"{rh[0]}/{rh[1]} |")
    return "\n".join(out) + "\n"


def cost_rows(ds):
    """(solver, best wall time, steps, RHS evaluations) of part (c), each as (T1s on, off)."""
    for s in ds.cost_solver.values:
        yield (s, ds.wall_best.sel(cost_solver=s).values, ds.n_steps.sel(cost_solver=s).values,
               ds.n_rhs_evals.sel(cost_solver=s).values)


def sci(x, spec="+.2e"):
    """``x`` as the README writes it: +1.01e-03 -> +1.01e-03 with a typographic minus."""
    return "—" if not np.isfinite(x) else format(x, spec).replace("-", "−", 1) \
        if x < 0 else format(x, spec)


def small(x) -> str:
    """2.3e-4, 0 (the README's style for a nonnegative difference)."""
    if x == 0:
        return "0"
    mant, exp = f"{x:.1e}".split("e")
    return f"{mant}e{int(exp)}"


def readme_blocks(ds) -> dict[str, str]:
    """The README's tables (a) rtol, (a) dt, (b) and (c), from a full ``results.nc``."""
    t_ref = ds.t_ref.values
    n = len(t_ref)
    head = " | ".join(f"T1 {k}" for k in range(n))
    label = {"cvode-bdf": "BDF", "cvode-adams": "Adams"}
    rt = [f"| method | rtol | {head} |", "|---|---|" + "---|" * n]
    for m in ds.solver_method.values:
        for r in ds.rtol.values:
            e = ds.t1_time_rtol.sel(solver_method=m, rtol=r).values - t_ref
            nt = int(ds.n_t1_rtol.sel(solver_method=m, rtol=r))
            rt.append(f"| {label.get(str(m), m)} | {r:.0e} | "
                      .replace("e-0", "e-") + " | ".join(sci(x) for x in e)
                      + ("" if nt == n else f" (n_t1 = {nt})") + " |")
    for m in ds.solver_method.values:
        rt.append(f"| fitted order in rtol, {label.get(str(m), m)} | | " + " | ".join(
            f"{x:.2f}" for x in ds.order_rtol.sel(solver_method=m).values) + " |")
    dts = ds.dt.values
    dt = [f"| dt | n_t1 | {head} |", "|---|---|" + "---|" * n]
    for k, step in enumerate(dts):
        e = ds.t1_time_dt.values[k] - t_ref
        nt = int(ds.n_t1_dt.values[k])
        status = str(ds.status_dt.values[k])
        failed = status != "reached the final time"
        cells = ["—" if failed and not np.isfinite(x) else
                 ("**missed**" if not np.isfinite(x) else sci(x)) for x in e]
        if failed:
            at = re.search(r"at t = ([0-9.]+)", status)
            cells[-1] += f" (stops at t = {at.group(1)})" if at else " (stopped)"
        dt.append(f"| {step:g} | {nt if nt == n else f'**{nt}**'} | " + " | ".join(cells) + " |")
    ran = dts[np.isfinite(ds.t1_time_dt.values).any(axis=1)]      # the steps that found T1s
    brief = ran[ran >= dts[:4].min()]
    dt.append(f"| fitted order, dt {brief.max():g} … {brief.min():g} (the brief's steps that "
              "ran) | | " + " | ".join(f"{x:.2f}" for x in ds.order_dt_brief.values) + " |")
    dt.append(f"| fitted order, dt {ran.max():g} … {ran.min():g} | | "
              + " | ".join(f"{x:.2f}" for x in ds.order_dt.values) + " |")
    sens = ["| solver | l_T1 | n_t1 (l_new/l_T1 = "
            + ", ".join(f"{r:g}" for r in ds.l_new_ratio.values)
            + ") | first T1 time | final mean anisotropy | max \\|ΔA\\| ("
            + f"{ds.l_new_ratio.values[0]:g} … {ds.l_new_ratio.values[-1]:g}) |",
            "|---|---|---|---|---|---|"]
    names = {"cvode-bdf 1e-8": "CVODE BDF 1e-8", "euler 0.01": "Euler dt 0.01"}
    for s_ in ds.solver.values:
        for lt in ds.l_T1.values:
            p = ds.sel(solver=s_, l_T1=lt)
            first = p.first_t1_time.values
            an = p.final_mean_anisotropy.values
            da = p.final_area_change.values
            ft = (f"{np.nanmin(first):.6f}" if np.nanmin(first) == np.nanmax(first)
                  else f"{np.nanmin(first):.6f} … {np.nanmax(first):.6f}")
            sens.append(f"| {names.get(str(s_), s_)} | {lt:g} | "
                        + ", ".join(str(int(x)) for x in p.n_t1_sens.values)
                        + f" | {ft} | {an[0]:.6f} … {an[-1]:.6f} | "
                        + f"{small(np.nanmin(da))} … {small(np.nanmax(da))} |")
    cost = ["| solver | T1s on (s) | T1s off (s) | on / off | steps | RHS evaluations |",
            "|---|---|---|---|---|---|"]
    cnames = {"cvode-adams 1e-6": "CVODE Adams 1e-6 (default)", "cvode-bdf 1e-8": "CVODE BDF 1e-8",
              "euler 0.005": "Euler dt 0.005"}
    for s_, w, st, rh in cost_rows(ds):
        cost.append(f"| {cnames.get(str(s_), s_)} | {w[0]:.4f} | {w[1]:.4f} | {w[0] / w[1]:.2f} "
                    f"| {st[0]} / {st[1]} | {rh[0]} / {rh[1]} |")
    return {"rtol": "\n".join(rt), "dt": "\n".join(dt), "sensitivity": "\n".join(sens),
            "cost": "\n".join(cost)}


def write_outputs(ds, out: Path, quick: bool, prov: dict | None) -> tuple[Path, Path]:
    """``results[_quick].nc`` (unless ``prov`` is None: it is there already), ``tables.md`` and,
    for a full run in this folder, the README blocks."""
    suffix = "_quick" if quick else ""
    nc, md = out / f"results{suffix}.nc", out / f"tables{suffix}.md"
    if prov is not None:
        io.write_dataset(artefacts.stamp(ds, prov), nc)
    made = (artefacts.read_provenance(nc) or {}) if prov is None else prov
    md_prov = artefacts.provenance(t1=made.get("t1", T1_SETTINGS),
                                   solver=made.get("solver", SOLVER_SETTINGS),
                                   source={"file": nc.name, "provenance": made})
    md.write_text(artefacts.with_footer(tables(ds), md_prov))
    if not quick and out.resolve() == HERE:
        for name, text in readme_blocks(ds).items():
            artefacts.write_block(HERE / "README.md", name, text,
                                  source=f"studies/t1/run.py from {nc.name}")
    return nc, md


#: What the study records as its T1 and solver settings.
T1_SETTINGS = ("the scene's [t1] (package defaults: enabled, l_T1 0.01, l_new 0.015 x the mean "
               "initial edge) except (b), which varies l_T1 and l_new (coordinates l_T1, "
               "l_new_ratio), and (c)'s 't1 off' runs")
SOLVER_SETTINGS = ("per part: (a) CVODE BDF and Adams, GMRES, rtol = atol over the coordinate "
                   "rtol, Euler over dt, reference CVODE BDF rtol 1e-10; (b) CVODE BDF 1e-8 and "
                   "Euler dt 0.01; (c) the coordinate cost_solver")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--quick", action="store_true", help="two values of each sweep")
    ap.add_argument("--tables-only", action="store_true",
                    help="tables.md and the README blocks from the results.nc in --out")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.tables_only:
        nc = args.out / ("results_quick.nc" if args.quick else "results.nc")
        with xr.open_dataset(nc) as ds:
            nc, md = write_outputs(ds.load(), args.out, args.quick, None)
        print(f"wrote {md} from {nc}")
        return
    scene = load_scene(SCENE)
    t0 = time.perf_counter()
    print("(a) T1 times against rtol and dt")
    conv = (convergence(scene, (1e-5, 1e-7), (0.01, 0.005)) if args.quick
            else convergence(scene))
    print("(b) sensitivity to l_T1 and l_new")
    sens = (sensitivity(scene, (0.01, 0.02), (1.5, 2.0)) if args.quick
            else sensitivity(scene))
    print("(c) cost of the events")
    cst = cost(scene, float(conv.t_ref.values[0]))
    ds = xr.merge([conv, sens, cst], combine_attrs="no_conflicts")
    ds.attrs.update(scene=str(SCENE.relative_to(HERE.parent.parent)), rtol_ref=RTOL_REF,
                    compute_s=time.perf_counter() - t0)
    prov = artefacts.provenance(t1=T1_SETTINGS, solver=SOLVER_SETTINGS,
                                scene=SCENE.read_text())
    nc, md = write_outputs(ds, args.out, args.quick, prov)
    print(f"wrote {nc} and {md} "
          f"({ds.attrs['compute_s']:.0f} s)")


if __name__ == "__main__":
    main()
