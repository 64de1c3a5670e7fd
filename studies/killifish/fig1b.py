"""Fig. 1B analogue: measured area, perimeter and anisotropy Q = b/a of the pulsing cells.

Paper (arXiv 2106.00824) Fig. 1B: A(t), Q(t) and P(t) of one experimental cell through its apical
constriction, Q = b/a of the fitted ellipse. Here every pulsing cell of ``pulsoPer.txt`` (or the
ones given) over frames 1..56 (0-11 h) of the tracks, its pulse window [t0, t0 + δT] shaded.

Q is measured as the model measures it on the sphere: each cell's corners put on its tangent
plane through the vertex centroid (``Sphere.planar_corners``, i.e.
``vertexpulse.space.tangent_plane_corners``) and the ellipse with the polygon's second moments of
area fitted there (``vertexpulse.physics.anisotropy``, method "area"). A and P are the data's own
(``TrackedTissue.areas``/``perimeters``), normalised to frame 1.

    python studies/killifish/fig1b.py                  # all 15 cells: fig1b.png, fig1b.md
    python studies/killifish/fig1b.py --cells 22       # one cell
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vertexpulse import Topology
from vertexpulse.paper import load_killifish
from vertexpulse.physics import anisotropy
from vertexpulse.space import Sphere

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1].parent / "shared" / "data" / "killifish"
N_FRAMES = 56  # frames 1..56: 0 .. 11 h


def pulse_windows(tracked):
    """``{cell: (t0, t1)}`` of the switched-on perimeter pulses (``pulsoPer.txt``)."""
    rows = tracked.pulses["perimeter"]
    return {int(r["cell"]): (float(r["t0"]), float(r["t0"] + r["duration"]))
            for r in rows if r["on"]}


def measured_shapes(tracked, cells, n_frames=N_FRAMES):
    """Measured Q = b/a, A/A(0) and P/P(0) of ``cells``.

    Parameters
    ----------
    tracked : TrackedTissue
    cells : sequence of int
        Tracked (0-based) cell ids.
    n_frames : int
        Frames 1..n_frames.

    Returns
    -------
    times : ndarray, shape (F,)
    Q, A, P : ndarray, shape (F, len(cells))
        Anisotropy ``b/a`` on each cell's tangent plane; area and perimeter over their frame-1
        values.
    """
    cells = list(cells)
    topo = Topology.from_cells(tracked.positions.shape[1], [tracked.cells[c] for c in cells])
    space = Sphere(tracked.radius)
    pos = tracked.positions[:n_frames]
    Q = np.stack([anisotropy(p[topo.corner_vertex], topo, "area", space) for p in pos])
    A = tracked.areas[:n_frames, cells] / tracked.areas[0, cells]
    P = tracked.perimeters[:n_frames, cells] / tracked.perimeters[0, cells]
    return tracked.times[:n_frames], Q, A, P


def pulse_statistics(times, Q, A, P, windows, cells):
    """Per cell: Q in and out of its pulse window, and the pulse's extremes.

    Returns
    -------
    list of dict
        ``cell, t0, t1, Q_t0`` (Q at the frame nearest t0), ``Q_min_in, Q_max_in, Q_mean_in``
        (frames with t0 <= t <= t1), ``Q_mean_out, Q_std_out`` (the other frames of 0-11 h),
        ``dQ = Q_mean_in - Q_mean_out``, ``A_min_in, P_min_in`` (normalised), ``Q_at_Amin`` (Q
        at the frame of the pulse's smallest area) and ``dQ_Amin = Q_at_Amin - Q_t0``.
    """
    rows = []
    for j, c in enumerate(cells):
        t0, t1 = windows[c]
        inside = (times >= t0 - 1e-9) & (times <= t1 + 1e-9)
        q = Q[:, j]
        k_min = np.flatnonzero(inside)[np.argmin(A[inside, j])]
        q_t0 = float(q[np.argmin(abs(times - t0))])
        rows.append(dict(
            cell=c, t0=t0, t1=t1, Q_t0=q_t0, Q_at_Amin=float(q[k_min]),
            dQ_Amin=float(q[k_min]) - q_t0,
            Q_min_in=float(q[inside].min()), Q_max_in=float(q[inside].max()),
            Q_mean_in=float(q[inside].mean()), Q_mean_out=float(q[~inside].mean()),
            Q_std_out=float(q[~inside].std()),
            dQ=float(q[inside].mean() - q[~inside].mean()),
            A_min_in=float(A[inside, j].min()), P_min_in=float(P[inside, j].min())))
    return rows


def table(rows):
    """Markdown lines of :func:`pulse_statistics`."""
    out = ["| cell | pulse [h] | Q(t0) | Q in pulse: min / mean / max | Q outside: mean ± sd "
           "| ΔQ = in − out | min A/A0 in pulse | min P/P0 in pulse | Q at min A − Q(t0) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['cell']} | {r['t0']:.1f}–{r['t1']:.1f} | {r['Q_t0']:.3f} | "
                   f"{r['Q_min_in']:.3f} / {r['Q_mean_in']:.3f} / {r['Q_max_in']:.3f} | "
                   f"{r['Q_mean_out']:.3f} ± {r['Q_std_out']:.3f} | {r['dQ']:+.3f} | "
                   f"{r['A_min_in']:.3f} | {r['P_min_in']:.3f} | {r['dQ_Amin']:+.3f} |")
    return out


def plot(times, Q, A, P, windows, cells, path, prov=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(cells)
    ncol = min(n, 5)
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False,
                             sharex=True, layout="constrained")
    for j, c in enumerate(cells):
        ax = axes.flat[j]
        ax.axvspan(*windows[c], color="0.88", lw=0)
        ax.plot(times, A[:, j], color="tab:red", label="A/A(0)")
        ax.plot(times, P[:, j], color="tab:blue", label="P/P(0)")
        ax.plot(times, Q[:, j], color="k", label="Q = b/a")
        ax.set_title(f"cell {c}", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [h]", fontsize=8)
    axes.flat[0].legend(fontsize=6, loc="lower left")
    fig.suptitle("Fig. 1B analogue: measured pulsing cells (grey: pulse window of pulsoPer.txt)",
                 fontsize=10)
    fig.savefig(path, dpi=110, metadata=artefacts.png_metadata(prov) if prov else None)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--cells", type=int, nargs="*", help="default: the 15 pulsing cells")
    ap.add_argument("--out", default=str(HERE), help="folder of fig1b.png / fig1b.md")
    args = ap.parse_args(argv)
    tracked = load_killifish(args.data)
    windows = pulse_windows(tracked)
    cells = args.cells or sorted(windows)
    times, Q, A, P = measured_shapes(tracked, cells)
    rows = pulse_statistics(times, Q, A, P, windows, cells)
    out = Path(args.out)
    suffix = "" if args.cells is None else "_" + "_".join(map(str, cells))
    prov = artefacts.provenance(t1="not applicable: measured shapes, no simulation",
                                solver="none", data=str(args.data))
    plot(times, Q, A, P, windows, cells, out / f"fig1b{suffix}.png", prov)
    lines = ["# Fig. 1B analogue: measured Q = b/a, A, P of the pulsing cells "
             "(written by fig1b.py)", "",
             "Frames 1..56 (0–11 h); Q on each cell's tangent plane (area-moment ellipse); "
             "'in pulse' = frames with t0 ≤ t ≤ t0 + δT of `pulsoPer.txt`.", ""] + table(rows)
    for key, what in (("dQ", "ΔQ = in − out"), ("dQ_Amin", "Q at min A − Q(t0)")):
        dq = np.array([r[key] for r in rows])
        lines += ["", f"{what} over the {len(rows)} cells: mean {dq.mean():+.4f}, median "
                  f"{np.median(dq):+.4f}, {int((dq < 0).sum())} negative, "
                  f"{int((dq > 0).sum())} positive."]
    (out / f"fig1b{suffix}.md").write_text(artefacts.with_footer("\n".join(lines), prov))
    print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
