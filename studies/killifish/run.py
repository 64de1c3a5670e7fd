"""Replays of the tracked killifish EVL (paper Sec. V): E1/E2 of every setting, the edge collapse
of the default replay, an Euler dt ladder, and medial against perimeter activity cell by cell.

    python studies/killifish/run.py [--data DIR] [--out DIR]    # ~2 min: figures, tables.md
    python studies/killifish/run.py --quick                     # (a) only, < 10 s: *_quick.*
    python studies/killifish/run.py --quick --out DIR           # the same, everything in DIR

The data are read from ``--data`` (default ``../shared/data/killifish`` next to the repository)
and never copied here. The replay netCDF files carry the measured areas and perimeters, so they
go to ``--out`` (default ``studies/killifish/output/``, git-ignored); the figures and
``tables.md`` (simulated results and E1/E2 only) are written next to this script.

Runs (paper's final parameters unless said; IDA/dense rtol = atol = 1e-6, ``REPLAY_OPTIONS``):
(a) default: every non-border vertex free (``free="inner"``);
(b) the paper's scheme: explicit Euler dt = 0.01 h, inner;
(c) ``free="passive"`` (pulsing cells' vertices follow the data too);
(d) the paper's first-stage parameters (``PAPER_FIRST_STAGE``), inner and passive;
(e) every pulsing cell alone (``only_cell``), perimeter and medial activity, E1/E2 restricted to
    that cell;
(f) Euler dt = 0.02, 0.01, 0.005, 0.002, 0.001 on inner, and IDA / CVODE BDF references: the
    length of the edge between tracked vertices 21 and 0 (cell 7) at every step, E1/E2.

T1 transitions: on, at the package defaults (``T1Options()``: l_T1 = 0.01, l_new = 0.015 x the
mean initial edge of the modelled cells), in every run (the replay's default); the tables say
which runs made T1s. ``--quick`` writes ``results_quick.json`` (the row of (a): scores, counters,
status; no measured values), ``tables_quick.md`` and ``replay_inner_quick.png``, into ``--out``
when it is given, else next to this script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vertexpulse import io
from vertexpulse.solve import integrate
from vertexpulse.plot import save_replay_figure
from vertexpulse.paper import (
    PAPER_FIRST_STAGE,
    PAPER_PARAMETERS,
    REPLAY_OPTIONS,
    build_replay,
    replay,
)
from vertexpulse.solve import SolverOptions, T1Options
from vertexpulse.paper import goodness_of_fit, load_killifish

from vertexpulse.io import artefacts

#: The T1 settings of every replay (the replay's default).
T1 = T1Options()
#: The provenance of this run's artefacts (set in main).
PROV: dict = {}

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "killifish"
EDGE = (21, 0)                  # tracked vertex ids of the edge that collapses (cell 7)


def euler(dt):
    return SolverOptions(method="euler", dt=dt)


def cvode_bdf(rtol):
    # CVODE on the sphere model: GMRES with difference-quotient products (no assembled Jacobian)
    return SolverOptions(method="cvode-bdf", linear_solver="gmres", jtimes="dq", rtol=rtol,
                         atol=rtol)


def stop_time(traj):
    """Where a failed run stopped (from the message), else the last output."""
    import re
    m = re.search(r"t = ([0-9.eE+-]+)", traj.message or "")
    return float(m.group(1)) if (traj.status != "success" and m) else float(traj.times[-1])


def run_one(tracked, name, out_dir, *, params=PAPER_PARAMETERS, free="inner", only_cell=None,
            options=REPLAY_OPTIONS, t_final=11.0, write=True):
    t0 = time.perf_counter()
    rep = build_replay(tracked, params, t_final=t_final, free=free, only_cell=only_cell)
    traj, ds = replay(rep, options, t1=T1)
    wall = time.perf_counter() - t0
    if write:
        io.write_dataset(artefacts.stamp(ds, PROV), out_dir / f"{name}.nc")
    row = {"name": name, "free": free if only_cell is None else f"cell {only_cell}",
           "n_free": len(rep.free), "solver": options.label if options.method != "euler"
           else f"euler dt={options.dt:g}", "rtol": options.rtol, "wall": wall,
           "steps": traj.counters["steps"], "status": traj.status, "t_stop": stop_time(traj),
           "E1": ds.attrs["E1"], "E2": ds.attrs["E2"], "frames": ds.attrs["E_frames"],
           "drift": traj.max_drift, "message": traj.message}
    print(f"  {name:28s} {row['solver']:18s} {wall:6.2f} s  {row['steps']:5d} steps  "
          f"{row['status']:7s} t={row['t_stop']:.4g} h  E1={row['E1']:.4g} E2={row['E2']:.4g} "
          f"({row['frames']})", flush=True)
    return row, rep, traj, ds


def edge_series(rep, options, t_final=11.0, dt_out=0.002):
    """Length of the edge EDGE at every output (every Euler step; every dt_out for adaptive)."""
    step = options.dt if options.method == "euler" else dt_out
    frames = rep.frame_times
    outs = np.unique(np.round(np.concatenate([frames, np.arange(0.0, t_final + step / 2, step)]),
                              9))
    t0 = time.perf_counter()
    traj = integrate(rep.model, options, outs, t_start=0.0)
    wall = time.perf_counter() - t0
    loc = {int(v): i for i, v in enumerate(rep.vertices)}
    a, b = loc[EDGE[0]], loc[EDGE[1]]
    length = np.linalg.norm(traj.positions[:, a] - traj.positions[:, b], axis=1)
    return np.asarray(traj.times), length, traj, wall


def per_cell_fit(ds, tracked, cell, frames):
    return goodness_of_fit(np.asarray(ds["area"].values), np.asarray(ds["perimeter"].values),
                           tracked, frames, cells=[cell])


def frames_of(ds):
    a, b = (int(x) for x in ds.attrs["E_frames"].split(".."))
    return list(range(a, b + 1))


# ------------------------------------------------------------------------------------- tables
def fmt_row(r):
    stop = "11 h" if r["status"] == "success" else f"**stopped {r['t_stop']:.3f} h**"
    return (f"| {r['name']} | {r['free']} ({r['n_free']}) | {r['solver']} | {r['E1']:.4g} | "
            f"{r['E2']:.4g} | {r['frames']} | {stop} | {r['steps']} | {r['wall']:.2f} | "
            f"{r['drift']:.2g} |")


HEAD = ("| run | free (vertices) | solver | E1 | E2 | frames scored | reached | steps | "
        "wall [s] | drift [R] |\n|---|---|---|---|---|---|---|---|---|---|")


def write_tables(path, rows, ladder=None, cells=None, total=None):
    lines = ["# Killifish replays: tables (written by `studies/killifish/run.py`)", "",
             "E1, E2: the paper's goodness of fit (39 inner cells, frames scored as listed; a run "
             "that stopped early is scored on the frames it reached). Drift: the largest "
             "| |r| - R | / R over accepted steps, before any projection (Euler and CVODE "
             "project; IDA does not).", "", "## Global replays", "", HEAD]
    lines += [fmt_row(r) for r in rows]
    if ladder:
        lines += ["", "## Edge 21-0 of cell 7 (inner, final parameters)", "",
                  "Length of the edge at every Euler step (every 0.002 h for IDA/CVODE); "
                  "min over 0..11 h or until the run stopped.", "",
                  "| solver | min edge [um] | at t [h] | edge at 7.0 h [um] | reached | E1 | E2 | "
                  "frames | wall [s] |", "|---|---|---|---|---|---|---|---|---|"]
        for r in ladder:
            stop = "11 h" if r["status"] == "success" else f"stopped {r['t_stop']:.3f} h"
            lines.append(f"| {r['solver']} | {r['min_edge']:.3g} | {r['t_min']:.3f} | "
                         f"{r['edge_7']:.3g} | {stop} | {r['E1']:.4g} | {r['E2']:.4g} | "
                         f"{r['frames']} | {r['wall']:.2f} |")
    if cells:
        lines += ["", "## Pulsing cells one at a time (`only_cell`), IDA, final parameters", "",
                  "Per-cell E1/E2: `goodness_of_fit(..., cells=[c])` over the frames the run "
                  "reached; `E1+E2 (common)`: over the frames both activities reached.", "",
                  "| cell | free | perimeter: E1 | E2 | frames | medial: E1 | E2 | frames | "
                  "E1+E2 perimeter (common) | E1+E2 medial (common) | lower | wall P / M [s] |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for c in cells:
            p, m = c["perimeter"], c["medial"]
            lines.append(f"| {c['cell']} | {c['n_free']} | {p['E1']:.3g} | {p['E2']:.3g} | "
                         f"{p['frames']} | {m['E1']:.3g} | {m['E2']:.3g} | {m['frames']} | "
                         f"{c['sum_p']:.3g} | {c['sum_m']:.3g} | {c['lower']} | "
                         f"{p['wall']:.2f} / {m['wall']:.2f} |")
        n_p = sum(c["lower"] == "perimeter" for c in cells)
        lines += ["", f"Lower per-cell E1+E2: perimeter in {n_p} of {len(cells)} cells, medial "
                  f"in {len(cells) - n_p}."]
    if total is not None:
        lines += ["", f"Total wall time of this run: {total:.1f} s."]
    path.write_text(artefacts.with_footer("\n".join(lines), PROV))
    print(f"wrote {path}")


# ------------------------------------------------------------------------------------ figures
def edge_figure(path, series):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for label, (t, length, style) in series.items():
        for ax in axes:
            ax.plot(t, length, style, lw=1.2, label=label)
    axes[0].set_xlim(0, 11)
    axes[1].set_xlim(6.0, 8.5)
    axes[1].set_yscale("log")
    axes[1].set_ylim(1e-5, 20)
    for ax in axes:
        ax.set_xlabel("t [h]")
        ax.set_ylabel("edge 21-0 (cell 7) [um]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].set_title("near the collapse (log)", fontsize=9)
    fig.suptitle("inner replay, final parameters: length of the edge between vertices 21 and 0",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(PROV))
    plt.close(fig)
    print(f"wrote {path}")


def cells_figure(path, cells):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 3.6))
    x = np.arange(len(cells))
    ax.bar(x - 0.2, [c["sum_p"] for c in cells], 0.4, label="perimeter activity", color="tab:blue")
    ax.bar(x + 0.2, [c["sum_m"] for c in cells], 0.4, label="medial activity", color="tab:red")
    ax.set_xticks(x, [str(c["cell"]) + ("*" if c["short"] else "") for c in cells])
    ax.set_yscale("log")
    ax.set_xlabel("pulsing cell (only its vertices free; * = run stopped early, common frames)")
    ax.set_ylabel("per-cell E1 + E2")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=130, metadata=artefacts.png_metadata(PROV))
    plt.close(fig)
    print(f"wrote {path}")


# --------------------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help="killifish data directory (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder of the replay netCDF files (git-ignored; default "
                         f"{HERE / 'output'}); with --quick, of every output")
    ap.add_argument("--quick", action="store_true", help="run (a) only; *_quick.* outputs")
    args = ap.parse_args(argv)
    if not (args.data / "pos_time_sindrift_esfera.txt").is_file():
        sys.exit(f"studies/killifish/run.py: no killifish data at {args.data} (give --data DIR, "
                 "the directory of /work/shared/data/killifish/README.md); nothing run")
    dest = args.out if (args.quick and args.out is not None) else HERE
    args.out = args.out or HERE / "output"
    args.out.mkdir(parents=True, exist_ok=True)
    PROV.update(artefacts.provenance(t1=T1, solver="per run (column solver); default "
                                     f"{REPLAY_OPTIONS.label} rtol {REPLAY_OPTIONS.rtol:g}",
                                     data=str(args.data), parameters="PAPER_PARAMETERS unless "
                                     "the run's name says first_stage (PAPER_FIRST_STAGE)"))
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    tracked = load_killifish(args.data)
    print(f"loaded {args.data} in {time.perf_counter() - t0:.2f} s")
    sfx = "_quick" if args.quick else ""

    print("(a) default replay" if args.quick else "(a)-(d) global replays")
    rows = []
    row, rep_a, _, ds = run_one(tracked, f"inner{sfx}", args.out)
    rows.append(row)
    save_replay_figure(ds, dest / f"replay_inner{sfx}.png")
    artefacts.stamp_png(dest / f"replay_inner{sfx}.png", PROV)
    if args.quick:
        write_tables(dest / "tables_quick.md", rows, total=time.perf_counter() - t_all)
        res = artefacts.with_provenance({"rows": rows}, PROV)
        (dest / "results_quick.json").write_text(json.dumps(res, indent=1, default=float))
        print(f"wrote {dest / 'results_quick.json'}")
        return
    for name, kw, fig in (
            ("euler_dt0.01", dict(options=euler(0.01)), "replay_euler.png"),
            ("passive", dict(free="passive"), "replay_passive.png"),
            ("first_stage_inner", dict(params=PAPER_FIRST_STAGE), "replay_first_stage_inner.png"),
            ("first_stage_passive", dict(params=PAPER_FIRST_STAGE, free="passive"),
             "replay_first_stage_passive.png"),
            ("cvode_bdf_1e-6_inner", dict(options=cvode_bdf(1e-6)), None),
            ("cvode_bdf_1e-9_inner", dict(options=cvode_bdf(1e-9)), None)):
        row, _, _, ds = run_one(tracked, name, args.out, **kw)
        rows.append(row)
        if fig:
            save_replay_figure(ds, HERE / fig)
            artefacts.stamp_png(HERE / fig, PROV)

    print("(f) edge 21-0 of cell 7: Euler dt ladder and references (inner)")
    ladder, series = [], {}
    styles = {0.02: "-", 0.01: "-", 0.005: "-", 0.002: "-", 0.001: "-"}
    refs = [("IDA rtol 1e-6", REPLAY_OPTIONS, "k--"),
            ("CVODE BDF rtol 1e-9", cvode_bdf(1e-9), "m:"),
            ("CVODE BDF rtol 1e-6", cvode_bdf(1e-6), "c-.")]
    for label, opt, style in ([(f"Euler dt={dt:g}", euler(dt), styles[dt]) for dt in styles]
                              + refs):
        r, _, _, _ = run_one(tracked, f"ladder {label}", args.out, options=opt, write=False)
        t, length, traj, wall_e = edge_series(rep_a, opt)
        k = int(np.argmin(length))
        r.update(min_edge=float(length[k]), t_min=float(t[k]),
                 edge_7=float(np.interp(7.0, t, length)) if t[-1] >= 7.0 else np.nan,
                 solver=label)
        ladder.append(r)
        series[label] = (t, length, style)
        print(f"      min edge {r['min_edge']:.3g} um at t = {r['t_min']:.3f} h "
              f"(dense run {wall_e:.2f} s, {traj.status})")
    edge_figure(HERE / "edge_collapse.png", series)

    print("(e) pulsing cells one at a time, perimeter and medial activity")
    pulse_cells = sorted({int(r["cell"]) for r in tracked.pulses["perimeter"] if r["on"]})
    cells = []
    for c in pulse_cells:
        entry = {"cell": c}
        dss = {}
        for act in ("perimeter", "medial"):
            params = replace(PAPER_PARAMETERS, activity=act)
            r, rep, _, ds = run_one(tracked, f"cell{c}_{act}", args.out, params=params,
                                    only_cell=c)
            fr = frames_of(ds)
            e1, e2 = per_cell_fit(ds, tracked, c, fr)
            r.update(E1=e1, E2=e2)
            entry[act], dss[act] = r, ds
            entry["n_free"] = r["n_free"]
        common = sorted(set(frames_of(dss["perimeter"])) & set(frames_of(dss["medial"])))
        entry["sum_p"] = sum(per_cell_fit(dss["perimeter"], tracked, c, common))
        entry["sum_m"] = sum(per_cell_fit(dss["medial"], tracked, c, common))
        entry["short"] = len(common) < 55
        entry["lower"] = "perimeter" if entry["sum_p"] <= entry["sum_m"] else "medial"
        cells.append(entry)
    cells_figure(HERE / "only_cell_activity.png", cells)
    write_tables(HERE / "tables.md", rows, ladder, cells, total=time.perf_counter() - t_all)
    print(f"total {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
