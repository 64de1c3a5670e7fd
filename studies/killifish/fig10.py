"""Fig. 10 analogue: normalised A(t), P(t) of the 15 pulsing cells, measured and simulated under
perimeter and under medial activity.

Paper (arXiv 2106.00824) Sec. V, Fig. 10 (``fig.3act``): three active cells fitted cell by cell
(only the cell's vertices free, all others following the data), with medial activity (left) and
perimeter activity (right); "the perimeter activity matches the experimental results for both
geometrical quantities, while medial activity is capable of diminishing the area as expected, but
not the perimeter".

What is simulated here, and what was refitted (README, section "Fig. 10 analogue"):

- every pulsing cell alone (``build_replay(..., only_cell=c)``, IDA rtol 1e-6, T1s on), to 11 h;
- globals: the refit with T1s of ``studies/killifish_fit`` (stage ``refit``, from our earlier
  fit: K_A l0² = 22.71, K_P = 22.83, ν_A = 1.899, m_A = 0.04399 /h, ν_P = m_P = 0), the same for
  both activities except ν_A;
- ν_A: one global value per activity, chosen on the grid ``NU_GRID`` plus 1.899 by the summed
  E1 + E2 of the cells, with each cell's C1 held (C1 and ν_A are **not refitted jointly**, and
  the grid's spacing bounds how well ν_A is known);
- C1 of the cell: refitted separately for each activity by stage ``t1cells`` of
  ``studies/killifish_fit/run.py`` (read from ``studies/killifish_fit/output/cells_t1/*.json``
  when present, otherwise the 3-digit values of its ``tables_t1.md``, copied below); the other
  pulsing cells keep the table's C1 and switch to the same activity, as in that stage.

    python studies/killifish/fig10.py            # 15 cells x 2 activities x 6 nu_A: fig10.png, .md
    python studies/killifish/fig10.py --quick    # cells 19 and 28 to 2 h (no files written)
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vertexpulse.paper import (
    ReplayParameters,
    build_replay,
    goodness_of_fit,
    load_killifish,
    replay,
)
from vertexpulse.solve import T1Options

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1].parent / "shared" / "data" / "killifish"
FITS = HERE.parent / "killifish_fit" / "output" / "cells_t1"

#: Globals of ``studies/killifish_fit`` refit ``from_earlier`` (tables_t1.md), both activities.
GLOBALS = ReplayParameters(K_A_l0sq=22.71007159122549, K_P=22.828994333665545,
                           nu_A=1.8991725707703992, m_A=0.04399351659171909)

#: C1 [1/h] per cell fitted by stage ``t1cells`` (tables_t1.md, 3 digits): (perimeter, medial).
C1_TABLE = {12: (0.212, 0.538), 14: (0.0835, 0.158), 17: (0.457, 7.1e-09), 19: (0.472, 0.829),
            22: (0.53, 0.53), 25: (0.523, 1.16), 28: (0.239, 0.477), 29: (0.33, 0.334),
            30: (0.559, 1.06), 31: (0.163, 0.568), 32: (0.491, 0.991), 33: (0.567, 0.578),
            37: (0.736, 1.08), 39: (0.307, 0.32), 44: (0.662, 0.45)}
ACTS = ("perimeter", "medial")
#: ν_A [1/h] grid of the per-activity refit, besides GLOBALS.nu_A.
NU_GRID = (0.0, 0.3, 0.6, 1.2, 3.2)


def fitted_c1(cell, activity, fits_dir=FITS):
    """C1 of ``cell`` for ``activity`` and where it came from ("json" or "table")."""
    f = Path(fits_dir) / f"cell{cell:03d}_{activity}.json"
    if f.is_file():
        return float(json.loads(f.read_text())["x"][0]), "json"
    return C1_TABLE[cell][ACTS.index(activity)], "table"


def simulate_cell(tracked, cell, activity, c1, *, base=GLOBALS, t_final=11.0):
    """Replay pulsing ``cell`` alone with its pulse amplitude set to ``c1``.

    Parameters
    ----------
    tracked : TrackedTissue
    cell : int
    activity : {"perimeter", "medial"}
    c1 : float
        Amplitude C1 [1/h] of the cell's pulse (Eqs. 6-7 of the paper).
    base : ReplayParameters
    t_final : float

    Returns
    -------
    dict
        ``times (F,)``, ``A, P (F,)`` simulated over their frame-1 values (the last simulated
        frame held after a stop, as the fits score it), ``n_reached``, ``status``, ``t_end``,
        ``n_t1`` and ``cost`` = that cell's E1 + E2 (data README normalisation) over frames
        1..F-1 with held frames.
    """
    table = tracked.pulses["perimeter"].copy()
    table["amplitude"][table["cell"] == cell] = c1
    rep = build_replay(tracked, replace(base, activity=activity), t_final=t_final,
                       only_cell=int(cell), pulse_table=table)
    n = int(round(t_final / 0.2)) + 1
    traj, ds = replay(rep, frames=range(1, n))
    a, p = ds["area"].values, ds["perimeter"].values
    reached = a.shape[0]
    if reached < n:  # hold the last frame (FitProblem's scoring of a stopped run)
        a = np.concatenate([a, np.repeat(a[-1:], n - reached, axis=0)])
        p = np.concatenate([p, np.repeat(p[-1:], n - reached, axis=0)])
    e1, e2 = goodness_of_fit(a, p, tracked, frames=range(1, n), cells=[cell])
    return dict(times=tracked.times[:n], A=a[:, cell] / a[0, cell], P=p[:, cell] / p[0, cell],
                n_reached=reached, status=traj.status, t_end=float(traj.times[-1]),
                n_t1=int(ds["t1_time"].size), cost=float(e1 + e2))


def measured(tracked, cell, n):
    """Measured A/A(0), P/P(0) of ``cell`` over frames 1..n."""
    return (tracked.areas[:n, cell] / tracked.areas[0, cell],
            tracked.perimeters[:n, cell] / tracked.perimeters[0, cell])


def run(tracked, cells, *, activities=ACTS, nu_A=None, t_final=11.0, fits_dir=FITS,
        progress=True):
    """Every cell under each of ``activities``, at ``GLOBALS`` with ν_A replaced by
    ``nu_A[activity]`` when given: ``{(cell, activity): simulate_cell(...) + c1, source, nu_A}``."""
    out = {}
    for c in cells:
        for act in activities:
            c1, src = fitted_c1(c, act, fits_dir)
            nu = GLOBALS.nu_A if nu_A is None else nu_A[act]
            t0 = time.perf_counter()
            r = simulate_cell(tracked, c, act, c1, base=replace(GLOBALS, nu_A=nu),
                              t_final=t_final)
            r.update(c1=c1, source=src, nu_A=nu, wall_s=time.perf_counter() - t0)
            out[c, act] = r
            if progress:
                print(f"cell {c} {act:9s} nu_A {nu:.4g} C1 {c1:.4g} ({src}) E1+E2 "
                      f"{r['cost']:.5f} {r['status']} t_end {r['t_end']:.3f} h "
                      f"T1s {r['n_t1']} {r['wall_s']:.1f} s", flush=True)
    return out


def refit_nu(tracked, cells, grid, *, t_final=11.0, fits_dir=FITS, first=None):
    """One global ν_A per activity, refitted on a grid: the value of ``grid`` (plus ``GLOBALS.
    nu_A``) with the lowest E1+E2 summed over ``cells``, each cell at its own stage-``t1cells``
    C1 (held, not refitted with ν_A) and the other globals of ``GLOBALS``.

    Returns
    -------
    best : dict
        ``{activity: ν_A}``.
    scan : dict
        ``{(activity, ν_A): summed E1+E2}``.
    results : dict
        ``{(ν_A, cell, activity): run result}`` (``first``, a :func:`run` result at
        ``GLOBALS``, is reused for the value ``GLOBALS.nu_A``).
    """
    nus = sorted(set(grid) | {GLOBALS.nu_A})
    results = {}
    for nu in nus:
        if nu == GLOBALS.nu_A and first is not None:
            res = first
        else:
            res = run(tracked, cells, nu_A={a: nu for a in ACTS}, t_final=t_final,
                      fits_dir=fits_dir)
        results.update({(nu,) + k: v for k, v in res.items()})
    scan = {(a, nu): sum(results[nu, c, a]["cost"] for c in cells) for a in ACTS for nu in nus}
    best = {a: min(nus, key=lambda nu: scan[a, nu]) for a in ACTS}
    return best, scan, results


def window_extremes(tracked, cell, res, n):
    """Minimum over the pulse window of measured and simulated A/A0, P/P0 of ``cell``."""
    row = tracked.pulses["perimeter"][tracked.pulses["perimeter"]["cell"] == cell][0]
    t = tracked.times[:n]
    w = (t >= row["t0"] - 1e-9) & (t <= row["t0"] + row["duration"] + 1e-9)
    am, pm = measured(tracked, cell, n)
    return {"A_exp": am[w].min(), "P_exp": pm[w].min(),
            **{f"{q}_{act[:3]}": res[cell, act][q][w].min() for act in ACTS for q in "AP"}}


def table(tracked, cells, res, n):
    """Markdown lines: per-cell E1+E2 of both activities and the pulse-window minima."""
    lines = ["| cell | C1 perim. | E1+E2 perim. | C1 medial | E1+E2 medial | medial/perim. "
             "| min A/A0 exp / per / med | min P/P0 exp / per / med |",
             "|---|---|---|---|---|---|---|---|"]

    def stop(r):
        return "" if r["n_reached"] == n else f" (stops {r['t_end']:.2f} h)"
    for c in cells:
        rp, rm = res[c, "perimeter"], res[c, "medial"]
        e = window_extremes(tracked, c, res, n)
        lines.append(
            f"| {c} | {rp['c1']:.3g} | {rp['cost']:.5f}{stop(rp)} | {rm['c1']:.3g} | "
            f"{rm['cost']:.5f}{stop(rm)} | {rm['cost'] / rp['cost']:.2f} | "
            f"{e['A_exp']:.3f} / {e['A_per']:.3f} / {e['A_med']:.3f} | "
            f"{e['P_exp']:.3f} / {e['P_per']:.3f} / {e['P_med']:.3f} |")
    return lines


def plot(tracked, cells, res, n, path, prov=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 5, figsize=(17, 9.5), sharex=True, squeeze=False)
    pulses = tracked.pulses["perimeter"]
    for ax, c in zip(axes.flat, cells):
        row = pulses[pulses["cell"] == c][0]
        ax.axvspan(row["t0"], row["t0"] + row["duration"], color="0.9", lw=0)
        t = tracked.times[:n]
        am, pm = measured(tracked, c, n)
        ax.plot(t, am, "o", ms=2.5, color="tab:orange", label="A exp")
        ax.plot(t, pm, "o", ms=2.5, color="skyblue", label="P exp")
        for act, ls in (("perimeter", "-"), ("medial", "--")):
            r = res[c, act]
            k = r["n_reached"]
            ax.plot(t[:k], r["A"][:k], ls, color="tab:red", lw=1.2, label=f"A sim, {act}")
            ax.plot(t[:k], r["P"][:k], ls, color="tab:blue", lw=1.2, label=f"P sim, {act}")
            if k < n:
                ax.axvline(r["t_end"], ls=ls, color="0.4", lw=0.8)
        ax.set_title(f"cell {c}: E1+E2 per. {res[c, 'perimeter']['cost']:.4f}, "
                     f"med. {res[c, 'medial']['cost']:.4f}", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(cells):]:
        ax.axis("off")
    fig.supxlabel("t [h]", fontsize=9)
    axes.flat[0].legend(fontsize=6, loc="lower left", ncol=2)
    nu = {a: res[cells[0], a].get("nu_A", GLOBALS.nu_A) for a in ACTS}
    fig.suptitle(f"Fig. 10 analogue: normalised A, P; solid: perimeter activity (ν_A = "
                 f"{nu['perimeter']:.3g}), dashed: medial (ν_A = {nu['medial']:.3g}); C1 refitted "
                 "per activity; grey band: pulse; vertical line: run stopped", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata=artefacts.png_metadata(prov) if prov else None)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--fits", default=str(FITS), help="folder of the t1cells JSON fits")
    ap.add_argument("--cells", type=int, nargs="*")
    ap.add_argument("--t-final", type=float, default=11.0)
    ap.add_argument("--quick", action="store_true", help="cells 19, 28 to 2 h; no refit, "
                    "no files")
    ap.add_argument("--nu-grid", type=float, nargs="*", default=NU_GRID,
                    help="ν_A values of the per-activity refit (empty: no refit)")
    ap.add_argument("--out", default=str(HERE))
    args = ap.parse_args(argv)
    tracked = load_killifish(args.data)
    cells = args.cells or ([19, 28] if args.quick else sorted(C1_TABLE))
    t_final = 2.0 if args.quick else args.t_final
    n = int(round(t_final / 0.2)) + 1
    t0 = time.perf_counter()
    res = run(tracked, cells, t_final=t_final, fits_dir=args.fits)
    n_replays = len(res)
    scan_lines = []
    if args.nu_grid and not args.quick:
        best, scan, allres = refit_nu(tracked, cells, args.nu_grid, t_final=t_final,
                                      fits_dir=args.fits, first=res)
        res = {(c, a): allres[best[a], c, a] for c in cells for a in ACTS}
        n_replays = len(allres)
        nus = sorted({nu for _, nu in scan})
        scan_lines = ["| summed E1+E2 over the cells | " + " | ".join(
                          f"ν_A = {nu:.4g}" for nu in nus) + " | refitted ν_A |",
                      "|---|" + "---|" * (len(nus) + 1)]
        scan_lines += [f"| {a} | " + " | ".join(f"{scan[a, nu]:.4f}" for nu in nus)
                       + f" | **{best[a]:.4g}** |" for a in ACTS]
        print("\n".join(scan_lines))
    wall = time.perf_counter() - t0
    lines = table(tracked, cells, res, n)
    cp = sum(res[c, "perimeter"]["cost"] for c in cells)
    cm = sum(res[c, "medial"]["cost"] for c in cells)
    wins = sum(res[c, "perimeter"]["cost"] < res[c, "medial"]["cost"] for c in cells)
    both = [c for c in cells if all(res[c, a]["n_reached"] == n for a in ACTS)]
    wins_both = sum(res[c, "perimeter"]["cost"] < res[c, "medial"]["cost"] for c in both)
    summary = (f"Perimeter lower in {wins} of {len(cells)} cells ({wins_both} of {len(both)} "
               f"where both runs reach {t_final:g} h); summed E1+E2 perimeter {cp:.4f}, medial "
               f"{cm:.4f}; {n_replays} replays in {wall:.0f} s.")
    print("\n".join(lines) + "\n\n" + summary)
    if not args.quick:
        src = sorted({r["source"] for r in res.values()})
        head = ["# Fig. 10 analogue: per-cell E1+E2, perimeter against medial "
                "(written by fig10.py)",
                "", f"Each cell alone (only_cell), IDA rtol 1e-6, T1s on, frames 1..{n - 1} "
                f"(held after a stop); globals K_A l0² {GLOBALS.K_A_l0sq:.4g}, K_P "
                f"{GLOBALS.K_P:.4g}, m_A {GLOBALS.m_A:.4g} /h; C1 refitted per activity "
                f"(stage t1cells at ν_A = {GLOBALS.nu_A:.4g}; source: {', '.join(src)}); "
                + ("one global ν_A refitted per activity on the grid below with the C1s held. "
                   if scan_lines else "ν_A not refitted. ")
                + "Cells drawn and tabulated at ν_A "
                f"(perimeter {res[cells[0], 'perimeter']['nu_A']:.4g}, medial "
                f"{res[cells[0], 'medial']['nu_A']:.4g}). Minima over the pulse window of "
                "`pulsoPer.txt`.", ""]
        prov = artefacts.provenance(
            t1=T1Options(), solver="the replay default (IDA rtol 1e-6), each cell alone "
            "(only_cell)", data=str(args.data), fits=str(args.fits),
            globals=f"{GLOBALS}")
        Path(args.out, "fig10.md").write_text(artefacts.with_footer(
            "\n".join(head + scan_lines + [""] + lines + ["", summary]), prov))
        plot(tracked, cells, res, n, Path(args.out, "fig10.png"), prov)
    return res


if __name__ == "__main__":
    main()
