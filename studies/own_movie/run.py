"""Your own movie, round trip (issue 21, item 6a and 6c): a planar tissue simulated with known
parameters and perimeter pulses, drawn as label images at several pixel sizes with and without
boundary noise, imported, fitted; the recovered parameters, the import's vertex error and the
detected pulses against the truth; and the medial-versus-perimeter verdict per cell from the
images.

    python studies/own_movie/run.py [--quick]

Truth: ``synthetic_tracks(TRUTH, space="plane", n_cells=100, seed=2, t_final=6.0, n_pulses=10,
shear=0.03)`` with ``TRUTH = PAPER_PARAMETERS`` at ``l0 = 10 um`` (K_A l0^2 6.25, K_P 4.82 /h,
nu_A 3.20 /h, m_A 0.05 /h; nu_P = m_P = J = 0): a Voronoi patch of 100 cells (mean edge
about 6 um, 66 inner cells), the patch's outline sheared (x stretched by 3 %/h, y compressed)
and 10 perimeter pulses (C1 0.4 /h, dT 1.6 h, fraction 1/2) on inner cells, frames every
0.2 h over 0..6 h. The generating run makes no T1 (the prescribed outline refuses the swaps
that shearing would need: see the README).

Images: every frame rasterised (:func:`vertexpulse.tracking.raster.rasterise`) at ``PX_PER_EDGE``
= 5, 10, 20 pixels per mean edge, without and with boundary noise
(:func:`~vertexpulse.tracking.raster.boundary_noise`, 1 px standard deviation, correlation 3 px,
a fresh field per frame).

Import: ``segment_movie(labels, match="labels")`` and ``tracks_from_segmentation(movie,
pixel_size, frame_interval=0.2)`` (the CLI's ``tracks import`` without the file reading).

Fit: ``FitProblem(imported, START, global_names=("K_A_l0sq", "K_P", "nu_A"), t_final=6.0)``,
``fit(max_nfev=40)`` from the truth times (1.3, 0.7, 1.3), with the true pulse table (cell ids
mapped to the imported ones) and again with the detector's (``detect_pulses`` on the imported
perimeters). The same fit on the simulated tracks themselves is the baseline (the model
recovering itself).

End to end (c): the 10-px movie with 1 px noise written as one TIFF stack, the true pulse table
as a text file, and the README's two commands run on them exactly as typed
(:func:`end_to_end`): ``tracks import``, then ``fit --global K_A_l0sq,K_P,nu_A --compare``,
which fits the globals and then every pulsing cell with perimeter and with medial activity (its
amplitude) and names the better one by AIC; the truth is perimeter for every cell.

Writes ``results.json``, ``tables.md``, ``recovery.png`` and ``verdict.png`` next to this script (``--quick``: one
pixel size, no noise, no verdict, into ``--out``, default ``studies/own_movie/output/quick``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vertexpulse.io import artefacts, atomic_path  # noqa: E402
from vertexpulse.paper import (  # noqa: E402
    PAPER_PARAMETERS,
    PLANE_REPLAY_OPTIONS,
    FitProblem,
    fit,
    synthetic_tracks,
    write_pulse_table,
)
from vertexpulse.solve import T1Options  # noqa: E402
from vertexpulse.tracking.pulses import compare_tables, detect_pulses  # noqa: E402
from vertexpulse.tracking.raster import boundary_noise, rasterise  # noqa: E402
from vertexpulse.tracking.segmentation import segment_movie  # noqa: E402
from vertexpulse.tracking.movie import tracks_from_segmentation  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = artefacts.project_root(HERE) or HERE.parents[1]
TRUTH = dataclasses.replace(PAPER_PARAMETERS, l0=10.0)
NAMES = ("K_A_l0sq", "K_P", "nu_A")
START_FACTORS = (1.3, 0.7, 1.3)
PX_PER_EDGE = (5, 10, 20)
NOISE_PX = (0.0, 1.0)
T_FINAL = 6.0
FRAME_DT = 0.2
MAX_NFEV = 40
TRACKS = dict(space="plane", n_cells=100, seed=2, t_final=T_FINAL, n_pulses=10, shear=0.03,
              frame_dt=FRAME_DT)
MARGIN = 3.0   # um of background around the patch


def truth_tracks():
    """The simulated tracks (module docstring)."""
    return synthetic_tracks(TRUTH, **TRACKS)


def mean_edge(tracked) -> float:
    x = tracked.positions[0]
    return float(np.mean([np.linalg.norm(x[c] - x[np.roll(c, -1)], axis=1).mean()
                          for c in tracked.cells]))


def draw(tracked, pixel: float, noise_px: float, seed: int = 0) -> np.ndarray:
    """Label frames (F, H, W) of ``tracked`` at ``pixel`` um per pixel."""
    lo = np.nanmin(tracked.positions, axis=(0, 1)) - MARGIN
    hi = np.nanmax(tracked.positions, axis=(0, 1)) + MARGIN
    shape = (int(np.ceil((hi[1] - lo[1]) / pixel)), int(np.ceil((hi[0] - lo[0]) / pixel)))
    frames = []
    for f in range(tracked.n_frames):
        lab = rasterise(tracked.positions[f], tracked.cells, shape, pixel_size=pixel,
                        origin=(float(lo[0]), float(lo[1])))
        if noise_px:
            lab = boundary_noise(lab, amplitude=noise_px, correlation=3.0, seed=seed + f)
        frames.append(lab)
    return np.stack(frames), lo


def vertex_errors(truth, movie, lo, pixel) -> dict:
    """Imported junctions against the truth's, matched by their cell triple, in pixels."""
    key_truth = {}
    for v in range(truth.n_vertices):
        owners = tuple(sorted(c for c, cyc in enumerate(truth.cells) if v in cyc))
        if len(owners) == 3:
            key_truth[owners] = v
    cell_of = np.asarray(movie.cell_labels) - 1          # imported id -> truth cell
    errs, found, missing = [], 0, 0
    for v, tri in enumerate(movie.vertex_cells):
        if (tri < 0).any():
            continue
        key = tuple(sorted(int(cell_of[c]) for c in tri))
        tv = key_truth.get(key)
        if tv is None:
            continue
        found += 1
        d = movie.positions[:, v] - (truth.positions[:, tv] - lo) / pixel
        ok = np.isfinite(d).all(axis=1)
        missing += int((~ok).sum())
        errs.append(np.linalg.norm(d[ok], axis=1))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"junctions_truth": len(key_truth), "junctions_matched": found,
            "frames_missing": missing, "median_px": float(np.median(e)),
            "p95_px": float(np.percentile(e, 95)), "max_px": float(e.max())}


def mapped_table(truth_table, movie):
    """The true pulse table in the imported cell ids."""
    new_id = {int(c) - 1: k for k, c in enumerate(movie.cell_labels)}
    out = truth_table.copy()
    out["cell"] = [new_id[int(c)] for c in truth_table["cell"]]
    return out


def fit_globals(tracked, table) -> dict:
    tracked = dataclasses.replace(tracked, pulses={"perimeter": table})
    start = dataclasses.replace(TRUTH, **{n: getattr(TRUTH, n) * f
                                          for n, f in zip(NAMES, START_FACTORS)})
    prob = FitProblem(tracked, start, global_names=NAMES, t_final=T_FINAL,
                      options=PLANE_REPLAY_OPTIONS)
    t0 = time.perf_counter()
    res = fit(prob, max_nfev=MAX_NFEV)
    truth = np.array([getattr(TRUTH, n) for n in NAMES])
    ci = res.confidence_intervals(0.95)
    return {"x": res.x.tolist(), "rel_error": ((res.x - truth) / truth).tolist(),
            "ci": ci.tolist(), "cost": res.cost, "cost_start": res.cost0,
            "n_evaluations": res.n_evaluations, "success": bool(res.success),
            "wall_s": time.perf_counter() - t0}


def one_case(truth, px_per_edge: int, noise_px: float) -> dict:
    pixel = mean_edge(truth) / px_per_edge
    labels, lo = draw(truth, pixel, noise_px)
    t0 = time.perf_counter()
    movie = segment_movie(labels, match="labels")
    t_import = time.perf_counter() - t0
    imported = tracks_from_segmentation(movie, pixel_size=pixel, frame_interval=FRAME_DT)
    table = mapped_table(truth.pulses["perimeter"], movie)
    found, assumed = detect_pulses(imported.times, imported.perimeters,
                                   cells=imported.inner_cells)
    cmp = compare_tables(found, table)
    rec = {"px_per_edge": px_per_edge, "pixel_um": pixel, "noise_px": noise_px,
           "image_shape": list(labels.shape[1:]), "import_s_per_frame": t_import / len(labels),
           "cells": imported.n_cells, "inner_cells": len(imported.inner_cells),
           "dropped": {str(k): v for k, v in movie.dropped.items()},
           "data_t1": len(imported.data_t1), "fourfold": int(movie.fourfold),
           "vertices": vertex_errors(truth, movie, lo, pixel),
           "pulses_detected": len(found),
           "pulses_compared": {k: v for k, v in cmp.items()
                               if isinstance(v, (int, float, str, list))},
           "fit_true_table": fit_globals(imported, table)}
    if len(found):
        rec["fit_detected_table"] = fit_globals(imported, found)
    return rec


def end_to_end(truth, work: Path) -> tuple[list[str], list[dict], object]:
    """Part (c): what a user types. The 10 px/edge movie with 1 px boundary noise is written as
    one TIFF stack and the true pulse table as a text file, then the two commands of the README
    run on them (through ``vertexpulse.cli.main``, exactly as typed); the verdict is read from
    the fit's dataset.

    Returns
    -------
    commands : list of str
        As a user types them (paths relative to ``work``).
    rows : list of dict
        Per pulsing cell: ``cell``, ``best``, ``aic_perimeter``, ``aic_medial``.
    tracked : TrackedTissue
        The imported tissue (for the figure).
    """
    import tifffile

    pixel = mean_edge(truth) / 10
    labels, _ = draw(truth, pixel, 1.0)
    work.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(work / "movie.tif", labels.astype(np.uint16), photometric="minisblack")
    # the rasterised labels are truth cell + 1, and the import numbers cells in label order
    write_pulse_table(truth.pulses["perimeter"], work / "pulses.txt",
                      comment="the simulation's pulses")
    commands = [
        f"vertexpulse tracks import movie.tif -o tracks.nc --pixel-size {pixel:.6g} "
        f"--frame-interval 12min",
        "vertexpulse fit --data tracks.nc --pulses pulses.txt --param l0=10 "
        "--global K_A_l0sq,K_P,nu_A --compare --workers 1 --out fit_out",
    ]
    import os
    import shlex

    from vertexpulse.cli import main as cli
    from vertexpulse.tracking.format import read_tracks

    here = os.getcwd()
    os.chdir(work)
    try:
        for cmd in commands:
            code = cli(shlex.split(cmd)[1:])
            if code != 0:
                raise RuntimeError(f"{cmd}: exit {code}")
        tracked = read_tracks("tracks.nc")
        labels_kept = np.asarray(tracked.attrs["import_cell_labels"]) - 1
        if not np.array_equal(labels_kept, np.arange(truth.n_cells)):
            raise RuntimeError("the import dropped cells: the pulse table's ids do not hold")
        import xarray as xr

        with xr.open_dataset("fit_out/fit.nc") as ds:
            acts = list(ds["activity"].values)
            rows = [{"cell": int(c), "best": str(b),
                     "aic_perimeter": float(a[acts.index("perimeter")]),
                     "aic_medial": float(a[acts.index("medial")])}
                    for c, b, a in zip(ds["cell"].values, ds["best"].values,
                                       ds["cell_aic"].values)]
            fitted = dict(zip([str(n) for n in ds["param"].values],
                              [float(x) for x in ds["fit"].values]))
    finally:
        os.chdir(here)
    return commands, rows, tracked, fitted


def plot_verdict(imported, rows, path, prov):
    from matplotlib.collections import PolyCollection

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    x = imported.positions[0]
    colours = {"perimeter": "tab:orange", "medial": "tab:blue"}
    best = {r["cell"]: r["best"] for r in rows}
    polys = [x[c] for c in imported.cells]
    face = [colours[best[c]] if c in best else
            ("0.85" if c in set(imported.border_cells.tolist()) else "white")
            for c in range(imported.n_cells)]
    ax.add_collection(PolyCollection(polys, facecolors=face, edgecolors="k", linewidths=0.4))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel("x [um]")
    ax.set_ylabel("y [um] (image rows)")
    ax.set_title("imported from 10 px/edge images with 1 px noise")
    for name, col in colours.items():
        ax.plot([], [], "s", color=col, label=f"{name} activity fits better")
    ax.plot([], [], "s", color="0.85", label="border cell (follows the data)")
    ax.legend(loc="lower left", fontsize=7, bbox_to_anchor=(0, -0.32), ncol=2)
    d = [r["aic_medial"] - r["aic_perimeter"] for r in rows]
    bx.bar(range(len(rows)), d, color=[colours[r["best"]] for r in rows])
    bx.set_xticks(range(len(rows)), [str(r["cell"]) for r in rows], fontsize=7)
    bx.axhline(0, color="k", lw=0.5)
    bx.set_xlabel("pulsing cell (imported id)")
    bx.set_ylabel("AIC(medial) - AIC(perimeter)")
    bx.set_title("> 0: perimeter activity is the better model")
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata=artefacts.png_metadata(prov))
    plt.close(fig)


def plot_recovery(results, path, prov):
    """Relative error of each recovered global and the import's vertex error against the pixel
    size, with and without boundary noise."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.6))
    for noise, style in zip(NOISE_PX, ("-o", "--s")):
        cases = [r for r in results["cases"] if r["noise_px"] == noise]
        px = [r["px_per_edge"] for r in cases]
        for k, name in enumerate(NAMES):
            ax.plot(px, [100 * r["fit_true_table"]["rel_error"][k] for r in cases], style,
                    color=f"C{k}", label=f"{name}, noise {noise:g} px")
        bx.plot(px, [r["vertices"]["median_px"] for r in cases], style, color="k",
                label=f"median, noise {noise:g} px")
        bx.plot(px, [r["vertices"]["p95_px"] for r in cases], style, color="0.6",
                label=f"95 %, noise {noise:g} px")
    from matplotlib.ticker import NullFormatter

    ax.axhline(0, color="k", lw=0.5)
    ax.set_yscale("symlog", linthresh=10)     # linear within +-10 %, one run goes to +1460 %
    ax.set_xscale("log")
    ax.set_xticks(PX_PER_EDGE, [str(p) for p in PX_PER_EDGE])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("pixels per mean edge")
    ax.set_ylabel("fitted / true - 1 [%] (symlog)")
    ax.set_title("globals fitted to the imported movie")
    ax.legend(fontsize=6)
    bx.set_xscale("log")
    bx.set_xticks(PX_PER_EDGE, [str(p) for p in PX_PER_EDGE])
    bx.xaxis.set_minor_formatter(NullFormatter())
    bx.set_xlabel("pixels per mean edge")
    bx.set_ylabel("junction position error [px]")
    bx.set_title("import against the drawn junctions")
    bx.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata=artefacts.png_metadata(prov))
    plt.close(fig)


def tables(results) -> str:
    lines = ["| px per edge | noise [px] | vertex error median / p95 / max [px] | data T1s | "
             "K_A l0² | K_P | ν_A | E1+E2 | pulses found / missed / spurious |",
             "|---|---|---|---|---|---|---|---|---|"]
    b = results["baseline"]
    lines.append("| (the simulated tracks) | – | – | – | " + " | ".join(
        f"{x:.4g} ({100 * e:+.2f} %)" for x, e in zip(b["x"], b["rel_error"]))
        + f" | {b['cost']:.3g} | – |")
    for r in results["cases"]:
        v, f, p = r["vertices"], r["fit_true_table"], r["pulses_compared"]
        lines.append(
            f"| {r['px_per_edge']} | {r['noise_px']:g} | {v['median_px']:.2f} / "
            f"{v['p95_px']:.2f} / {v['max_px']:.2f} | {r['data_t1']} | "
            + " | ".join(f"{x:.4g} ({100 * e:+.1f} %)" for x, e in zip(f["x"], f["rel_error"]))
            + f" | {f['cost']:.3g} | {p.get('found', '?')} / {p.get('missed', '?')} / "
            f"{p.get('spurious', '?')} |")
    lines += ["", "With the detector's pulse table instead of the true one:", "",
              "| px per edge | noise [px] | K_A l0² | K_P | ν_A | E1+E2 |", "|---|---|---|---|---|---|"]
    for r in results["cases"]:
        f = r.get("fit_detected_table")
        if f is None:
            continue
        lines.append(f"| {r['px_per_edge']} | {r['noise_px']:g} | " + " | ".join(
            f"{x:.4g} ({100 * e:+.1f} %)" for x, e in zip(f["x"], f["rel_error"]))
            + f" | {f['cost']:.3g} |")
    if results.get("verdict"):
        rows = results["verdict"]
        n_p = sum(r["best"] == "perimeter" for r in rows)
        lines += ["", f"Verdict from the 10 px/edge noisy images: perimeter activity fits "
                  f"better in {n_p} of {len(rows)} pulsing cells (truth: all perimeter).", ""]
    return "\n".join(lines) + "\n"


def summary(results) -> str:
    """The main README's block: one line per image case."""
    lines = ["| px per edge | boundary noise | junction error median / 95 % [px] | K_A l0² | K_P | "
             "ν_A |", "|---|---|---|---|---|---|"]
    for r in results["cases"]:
        v, f = r["vertices"], r["fit_true_table"]
        lines.append(f"| {r['px_per_edge']} | {r['noise_px']:g} px | {v['median_px']:.2f} / "
                     f"{v['p95_px']:.2f} | " + " | ".join(f"{100 * e:+.1f} %"
                                                         for e in f["rel_error"]) + " |")
    b = results["baseline"]
    lines.append("| the simulated tracks themselves | – | – | " + " | ".join(
        f"{100 * e:+.2f} %" for e in b["rel_error"]) + " |")
    if results.get("verdict"):
        rows = results["verdict"]
        n_p = sum(r["best"] == "perimeter" for r in rows)
        lines += ["", f"From the 10 px/edge images with 1 px noise, `vertexpulse fit --compare` "
                  f"names perimeter activity in {n_p} of {len(rows)} pulsing cells (the truth: "
                  "all; `studies/own_movie/README.md`)."]
    if results.get("end_to_end"):
        lines += ["", "End to end, images in and a verdict per cell out: the two commands "
                  "`studies/own_movie/run.py` runs, exactly as typed, on that movie written as "
                  "one TIFF stack:", "", "```bash", *results["end_to_end"]["commands"], "```"]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--report", action="store_true",
                    help="only rewrite tables.md and the README blocks from results.json")
    ap.add_argument("--out", type=Path, default=None,
                    help="with --quick: its output folder (default output/quick here)")
    args = ap.parse_args(argv)
    if args.report:
        results = json.loads((HERE / "results.json").read_text())
        prov = results.pop("provenance")
        with atomic_path(HERE / "tables.md") as tmp:
            Path(tmp).write_text(artefacts.with_footer(tables(results), prov))
        artefacts.write_block(HERE / "README.md", "tables", tables(results),
                              source="run.py from results.json")
        artefacts.write_block(ROOT / "README.md", "own_movie", summary(results),
                              source="studies/own_movie/run.py from results.json")
        plot_recovery(results, HERE / "recovery.png", prov)
        return 0
    out_dir = (args.out or HERE / "output" / "quick") if args.quick else HERE
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    truth = truth_tracks()
    results = {"truth": {n: getattr(TRUTH, n) for n in NAMES}, "names": list(NAMES),
               "tracks": TRACKS, "mean_edge_um": mean_edge(truth),
               "baseline": fit_globals(truth, truth.pulses["perimeter"]), "cases": []}
    grid = [(10, 0.0)] if args.quick else [(p, n) for p in PX_PER_EDGE for n in NOISE_PX]
    for px, noise in grid:
        rec = one_case(truth, px, noise)
        results["cases"].append(rec)
        print(json.dumps({k: rec[k] for k in ("px_per_edge", "noise_px", "vertices")}),
              rec["fit_true_table"]["rel_error"], flush=True)
    if not args.quick:
        commands, rows, tracked_c, fitted = end_to_end(truth, HERE / "output" / "end_to_end")
        results["end_to_end"] = {"commands": commands, "fitted": fitted}
        results["verdict"] = rows
    results["wall_s"] = time.perf_counter() - t_start
    prov = artefacts.provenance(t1=T1Options(), solver=PLANE_REPLAY_OPTIONS,
                                truth=results["truth"], grid=grid, max_nfev=MAX_NFEV)
    with atomic_path(out_dir / "results.json") as tmp:
        Path(tmp).write_text(json.dumps(artefacts.with_provenance(results, prov), indent=1))
    with atomic_path(out_dir / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(results), prov))
    if results.get("verdict"):
        plot_verdict(tracked_c, results["verdict"], out_dir / "verdict.png", prov)
    if not args.quick:
        plot_recovery(results, out_dir / "recovery.png", prov)
        artefacts.write_block(HERE / "README.md", "tables", tables(results),
                              source="run.py from results.json")
        artefacts.write_block(ROOT / "README.md", "own_movie", summary(results),
                              source="studies/own_movie/run.py from results.json")
    print(f"wrote {out_dir} in {results['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
