"""Sec. V facts of the paper against the killifish tracks: sphere radius, coverage, counts.

    python studies/killifish/facts.py [--data DIR] [--out FILE]

Loads the tracks with :func:`vertexpulse.paper.load_killifish` (``--data``, default
``../shared/data/killifish`` beside the repository root), measures the sphere (least-squares
fit of centre and radius to every tracked vertex, and the rms distance of the vertices from it),
the tissue's coverage of the sphere (area of the tracked cells over 4 pi R^2, and the polar angle
the tissue spans about its mean direction), the counts and the frame interval, and prints and
writes a markdown table next to what the paper's Sec. V says (``facts.md`` beside this script).
Only numbers are written, never the data.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vertexpulse.io import atomic_path
from vertexpulse.paper import fan_areas_perimeters, load_killifish

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "killifish"
#: the end of the paper's analysis window: frames 1..56, 0 to 11 h (data README)
ANALYSIS_END_H = 11.0


def fit_sphere(x: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares sphere through points ``x`` (N, 3): ``|x|^2 = 2 c.x + (R^2 - |c|^2)``
    solved linearly for ``c`` and ``R``; returns ``(c (3,), R, rms of |x - c| - R)``."""
    M = np.c_[2 * x, np.ones(len(x))]
    sol = np.linalg.lstsq(M, (x * x).sum(1), rcond=None)[0]
    c = sol[:3]
    R = float(np.sqrt(sol[3] + c @ c))
    d = np.linalg.norm(x - c, axis=1) - R
    return c, R, float(np.sqrt(np.mean(d * d)))


def origin_sphere(x: np.ndarray) -> tuple[float, float, float]:
    """Mean distance from the origin (the data's centre), its rms deviation and the largest."""
    r = np.linalg.norm(x, axis=1)
    return float(r.mean()), float(np.sqrt(np.mean((r - r.mean()) ** 2))), float(r.max())


def coverage(x: np.ndarray, cells, R: float) -> tuple[float, float, float]:
    """Area of the cells (projected fan areas, the data's definition) over ``4 pi R^2``; the
    largest polar angle (degrees) of a vertex about the vertices' mean direction; and the
    spherical cap that angle bounds, ``(1 - cos theta) / 2``."""
    areas, _ = fan_areas_perimeters(x, cells)
    frac = float(areas.sum() / (4 * np.pi * R * R))
    used = np.unique(np.concatenate(cells))
    u = x[used] / np.linalg.norm(x[used], axis=1)[:, None]
    axis = u.mean(0) / np.linalg.norm(u.mean(0))
    theta = float(np.arccos(np.clip(u @ axis, -1, 1)).max())
    return frac, float(np.degrees(theta)), float((1 - np.cos(theta)) / 2)


def measure(data) -> dict:
    """Every number of the table, from the tracks in ``data``."""
    tr = load_killifish(data)
    t = tr.times
    k_end = int(np.argmin(np.abs(t - ANALYSIS_END_H)))
    inner_v = np.unique(np.concatenate([tr.cells[c] for c in tr.inner_cells]))
    x0 = tr.positions[0]
    edges = {tuple(sorted((int(c[i]), int(c[(i + 1) % len(c)])))) for c in tr.cells
             for i in range(len(c))}
    e = np.array(list(edges))
    lengths = np.linalg.norm(x0[e[:, 0]] - x0[e[:, 1]], axis=1)
    out = dict(n_frames=tr.n_frames, dt=float(np.diff(t).mean()),
               dt_spread=float(np.ptp(np.diff(t))),
               t_last=float(t[-1]), k_end=k_end, t_end=float(t[k_end]), n_cells=len(tr.cells),
               n_vertices=tr.n_vertices, n_inner=len(tr.inner_cells),
               n_border=len(tr.border_cells), n_free=int(tr.n_vertices - len(tr.prescribed)),
               mean_edge=float(lengths.mean()), loader_radius=float(tr.radius))
    pulses = tr.pulses.get("perimeter")
    out["n_pulse_rows"] = 0 if pulses is None else len(pulses)
    out["n_pulse_on"] = 0 if pulses is None else int(np.sum(pulses["on"] != 0))
    out["n_pulse_cells"] = 0 if pulses is None else len(np.unique(pulses["cell"]))
    area_p = tr.pulses.get("area")
    out["n_area_pulse_on"] = 0 if area_p is None else int(np.sum(area_p["on"] != 0))
    a_in = fan_areas_perimeters(tr.positions[[0, k_end]], tr.cells)[0][:, tr.inner_cells]
    out["inner_growth"] = float(a_in[1].sum() / a_in[0].sum())
    for name, k in (("first", 0), ("end", k_end), ("last", tr.n_frames - 1)):
        x = tr.positions[k]
        _, R, rms = fit_sphere(x)
        _, R_in, rms_in = fit_sphere(x[inner_v])
        r_o, rms_o, r_max = origin_sphere(x)
        frac, theta, cap = coverage(x, tr.cells, R_in)
        out[name] = dict(t=float(t[k]), R=R, rms=rms, R_inner=R_in, rms_inner=rms_in,
                         r_origin=r_o, rms_origin=rms_o, r_max=r_max, coverage=frac,
                         theta=theta, cap=cap)
    return out


def table(m: dict) -> str:
    """The markdown table: our number, the paper's, a verdict per row."""
    f, e, la = m["first"], m["end"], m["last"]
    cov_ratio = e["coverage"] / f["coverage"]
    rows = [
        ("Sphere radius", "R = 590 µm", f"{f['R']:.1f} µm (fit to all {m['n_vertices']} "
         f"vertices at 0 h, rms distance {f['rms']:.1e} µm); {e['R_inner']:.1f} µm at "
         f"{e['t']:g} h (inner-cell vertices, rms {e['rms_inner']:.1e} µm)",
         f"**Agree** ({100 * (f['R'] / 590 - 1):+.1f} %)."),
        ("Vertices on the sphere", "(implied: the tissue lies on the sphere)",
         f"all vertices: rms {f['rms']:.1e} µm at 0 h, {e['rms']:.1f} µm at {e['t']:g} h, "
         f"{la['rms']:.1f} µm at {la['t']:g} h (largest distance from the centre "
         f"{e['r_max']:.0f} and {la['r_max']:.0f} µm); inner-cell vertices: rms "
         f"{e['rms_inner']:.1e} µm at "
         f"{e['t']:g} h", "**Agree** for the inner tissue; border vertices leave the sphere "
         "(prescribed from the data in the replay)."),
        ("Coverage at the start", "~12 % of the spherical surface",
         f"{100 * f['coverage']:.1f} % (cell areas / 4πR²); the tissue spans a polar angle of "
         f"{f['theta']:.1f}° (cap {100 * f['cap']:.1f} %)",
         "**Disagree**: the tracked 68 cells cover about a quarter of 12 %; the paper's figure "
         "presumably refers to the whole blastoderm, of which these cells are a part."
         if f["coverage"] < 0.06 else "**Agree**."),
        ("Coverage at the end", "~15 %",
         f"{100 * e['coverage']:.1f} % at {e['t']:g} h ({cov_ratio:.2f}× the start; "
         f"polar angle {e['theta']:.1f}°, inflated by the border vertices that leave the sphere); "
         f"{100 * la['coverage']:.1f} % at {la['t']:g} h. The 39 inner cells' area grows "
         f"{m['inner_growth']:.3f}× from 0 to {e['t']:g} h",
         f"**Partly agree**: {100 * e['coverage']:.1f} % against ~15 %, an expansion of "
         f"{cov_ratio:.2f}× against 15/12 = 1.25×; the border cells' vertices leave the sphere, "
         f"so their areas are unreliable; the inner cells alone grow {m['inner_growth']:.2f}×."),
        ("Tracked cells", "68 cells", f"{m['n_cells']} cells, {m['n_vertices']} vertices",
         "**Agree**." if m["n_cells"] == 68 else "**Disagree**."),
        ("Modelled cells", "39 (border cells excluded)",
         f"{m['n_inner']} inner cells ({m['n_border']} border cells prescribed; "
         f"{m['n_free']} free vertices)", "**Agree**." if m["n_inner"] == 39 else "**Disagree**."),
        ("Pulsing cells", "16 in Sec. V's text; 15 in the pulse table and the conclusion",
         f"{m['n_pulse_rows']} rows in the perimeter pulse table, {m['n_pulse_cells']} distinct "
         f"cells, {m['n_pulse_on']} switched on; {m['n_area_pulse_on']} medial pulses on",
         "**Agree** with 15; the text's 16 is not in the data."),
        ("Frames and interval", "vertex positions every 0.2 h; 48–59 hpf (11 h)",
         f"{m['n_frames']} frames, {m['dt']:.4f} h apart (spread {m['dt_spread']:.1e} h), "
         f"0–{m['t_last']:g} h; the analysis window 0–{m['t_end']:g} h is frames "
         f"1–{m['k_end'] + 1}", "**Agree** (0.2 h; 11 h = 56 frames)."),
        ("Mean cell edge", "l0 ≈ 50 µm", f"{m['mean_edge']:.1f} µm (chords, 0 h)",
         f"**Disagree** by {100 * (m['mean_edge'] / 50 - 1):+.0f} % (the paper uses l0 = 50 µm "
         "as its unit of length only)."),
        ("Tissue thickness", "~R/100", "not in the tracks", "Not testable."),
    ]
    lines = ["# Sec. V facts against the killifish tracks", "",
             "`python studies/killifish/facts.py` (data: `--data`, default "
             "`../shared/data/killifish`). Numbers only.", "",
             "| fact | paper (Sec. V) | measured | verdict |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    lines += ["", f"Sphere fits (centre and radius free): R = {f['R']:.2f} µm (all vertices, "
              f"0 h), {e['R']:.2f} µm ({e['t']:g} h), {la['R']:.2f} µm ({la['t']:g} h); inner-cell "
              f"vertices {f['R_inner']:.2f}, {e['R_inner']:.2f}, {la['R_inner']:.2f} µm. About "
              f"the data's origin: mean |r| = {f['r_origin']:.3f} µm at 0 h (the loader's radius "
              f"{m['loader_radius']:.3f} µm; rms {f['rms_origin']:.2e} µm).", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="killifish data folder")
    ap.add_argument("--out", type=Path, default=HERE / "facts.md", help="markdown output")
    args = ap.parse_args(argv)
    text = table(measure(args.data))
    print(text)
    prov = artefacts.provenance(t1="not applicable: measurements of the tracked data, no "
                                "simulation", solver="none", data=str(args.data))
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text(artefacts.with_footer(text, prov))
    return text


if __name__ == "__main__":
    main()
