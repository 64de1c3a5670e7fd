"""The isolated active hexagon with all six vertices free, next to the affine analysis of Sec. III.

    python studies/single_cell/free.py [--quick] [--out DIR] [--jobs N]

For every activity and (p, j) of the grid in ``config.toml`` (``--quick``: its quick grid), the
regular hexagon plus a small random perturbation relaxes under the model's dynamics after the
activity step (:func:`vertexpulse.paper.free_hexagon_shape`), and the affine minimum is found as
in ``run.py`` (:func:`vertexpulse.paper.minimise`). Writes ``free_hexagon.nc``,
``free_hexagon.png`` and ``free_tables.md`` to ``--out`` (default: this folder; ``quick/`` with
``--quick``).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure

import vertexpulse
from vertexpulse import io
from vertexpulse.io import atomic_path
from vertexpulse.paper import (
    FREE_KINDS,
    SingleCell,
    anisotropic_branch,
    free_hexagon_shape,
    free_minimum_family,
    minimise,
    stretch_matrix,
)
from vertexpulse.physics.shape import fit_ellipse
from vertexpulse.tissue.builders import hexagon

from vertexpulse.io import artefacts

#: What the relaxations record as their T1 settings (vertexpulse.paper.free_hexagon_shape runs
#: them with T1Options(enabled=False)).
T1_SETTINGS = {"enabled": False, "why": artefacts.T1_NONE}

HERE = Path(__file__).resolve().parent
AFFINE_KINDS = ("isotropic", "anisotropic", "collapsed")

FIELDS = {
    "Q_free": ("1", "b/a of the relaxed free hexagon (area-moment ellipse)"),
    "kind_free": ("1", "kind of the free shape (flag_meanings)"),
    "e_free": ("1", "e of the free hexagon, e = [E - E(I)] / (K_A A_ref^2 / 2)"),
    "grad_free": ("1", "max |dE/dr| of the free hexagon (units K_A a^3)"),
    "A_free": ("1", "A / A_ref of the free hexagon"),
    "P_free": ("1", "P / P_ref of the free hexagon"),
    "spread_free": ("1", "(max r - min r) / mean r of the vertex radii"),
    "alternation_free": ("1", "|sum (-1)^k r_k| / sum r_k of the vertex radii"),
    "affine_residual_free": ("1", "distance of the free shape from every affine image of r0"),
    "central_asymmetry_free": ("1", "|r_k + r_(k+3) - 2 c| / |r - c| of the free shape"),
    "r_max_free": ("1", "largest vertex radius (units a)"),
    "r_min_free": ("1", "smallest vertex radius (units a)"),
    "Q_affine": ("1", "b/a of the affine minimum found (one member of its family)"),
    "Q_affine_phi0": ("1", "b/a of the affine minimum stretched across the flat sides (phi = 0)"),
    "Q_affine_phi30": ("1", "b/a of the affine minimum stretched towards a vertex (phi = 30 deg)"),
    "e_affine": ("1", "e of the affine minimum (collapse infimum where collapsed)"),
    "kind_affine": ("1", "kind of the affine minimum (flag_meanings)"),
}
INT_FIELDS = ("kind_free", "kind_affine")


def ellipse_Q(vertices: np.ndarray) -> float:
    """b/a of the area-moment ellipse of one hexagon's vertices (6, 2)."""
    topo = hexagon().topology
    return float(fit_ellipse(vertices[topo.corner_vertex], topo).Q[0])


@lru_cache(maxsize=64)
def affine_record(cell: SingleCell) -> dict:
    """The affine minimum's fields (the same for every seed)."""
    m = minimise(cell, scan=False)
    kind_aff = "collapsed" if m.collapsed else ("anisotropic" if m.anisotropic else "isotropic")
    q0 = q30 = m.Q_after if kind_aff == "isotropic" else np.nan
    if kind_aff == "anisotropic":
        fam = anisotropic_branch(cell, [0.0, np.pi / 6])
        q0, q30 = (ellipse_Q(cell.reference_vertices @ stretch_matrix(s1, s2, ph).T)
                   for s1, s2, ph in zip(fam.sigma1, fam.sigma2, fam.phi))
    return dict(Q_affine=m.Q_after if kind_aff != "collapsed" else np.nan,
                Q_affine_phi0=q0, Q_affine_phi30=q30,
                e_affine=m.collapse_energy if m.collapsed else m.energy,
                kind_affine=AFFINE_KINDS.index(kind_aff))


def point_record(cell: SingleCell, fopts: dict, seed) -> dict:
    """Every field of FIELDS at one (activity, p, j) and seed."""
    f = free_hexagon_shape(cell, perturbation=fopts["perturbation"], seed=seed,
                           t_final=fopts["t_final"])
    return dict(affine_record(cell), Q_free=f.Q, kind_free=FREE_KINDS.index(f.kind),
                e_free=f.energy, grad_free=f.gradient_norm, A_free=f.area, P_free=f.perimeter,
                spread_free=f.spread, alternation_free=f.alternation,
                affine_residual_free=f.affine_residual,
                central_asymmetry_free=f.central_asymmetry, r_max_free=f.radii.max(),
                r_min_free=f.radii.min(), vertices=f.vertices)


def _row(args):
    """All j (and seeds) of one (activity, p)."""
    p, js, aA, aP, fopts, seeds = args
    return [[point_record(SingleCell(p, j, aA, aP), fopts, s) for s in seeds] for j in js]


def _variables(records, dims) -> dict:
    arr = np.array(records, dtype=object)
    out = {}
    for k, (units, name) in FIELDS.items():
        vals = np.vectorize(lambda r, k=k: r[k], otypes=[float])(arr)
        if k in INT_FIELDS:
            vals = vals.astype(np.int8)
        out[k] = xr.Variable(dims, vals, attrs=dict(units=units, long_name=name))
    return out


def compute(quick: bool, jobs: int) -> xr.Dataset:
    """The dataset: the map over (activity, p, j) and the example points over seeds."""
    cfg = tomllib.loads((HERE / "config.toml").read_text())
    text = (HERE / "free.toml").read_text()
    fcfg = tomllib.loads(text)
    grid = dict(cfg["grid"])
    if quick:
        grid.update(n_p=cfg["quick"]["n_p"], n_j=cfg["quick"]["n_j"])
    fopts = fcfg["free"]
    acts = cfg["activity"]
    names = list(acts)
    aA = np.array([acts[a]["alpha_A"] for a in names])
    aP = np.array([acts[a]["alpha_P"] for a in names])
    ps = np.geomspace(grid["p_min"], grid["p_max"], grid["n_p"])
    js = np.linspace(grid["j_min"], grid["j_max"], grid["n_j"])
    ex = fcfg["examples"]
    q = fcfg["quick"] if quick else {}
    seeds = q.get("seeds", ex["seeds"])
    map_seeds = q.get("map_seeds", fopts["map_seeds"])
    tasks = [(p, js, a, b, fopts, map_seeds) for a, b in zip(aA, aP) for p in ps]
    tasks += [(p, [j], aA[0], aP[0], fopts, seeds) for p, j in zip(ex["p"], ex["j"])]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            rows = list(pool.map(_row, tasks, chunksize=max(1, len(tasks) // (4 * jobs))))
    else:
        rows = [_row(t) for t in tasks]
    n_grid = len(names) * len(ps)
    grid_rows = np.array(rows[:n_grid], dtype=object).reshape(len(names), len(ps), len(js),
                                                              len(map_seeds))
    ex_rows = np.array([r[0] for r in rows[n_grid:]], dtype=object).reshape(len(ex["p"]),
                                                                            len(seeds))
    ds = xr.Dataset(_variables(grid_rows.tolist(), ("activity", "p", "j", "map_seed")),
                    coords=dict(
        map_seed=("map_seed", np.array(map_seeds), dict(units="1",
                                                        long_name="seed of the perturbation")),
        activity=("activity", names),
        alpha_A=("activity", aA, dict(units="1", long_name="medial activity")),
        alpha_P=("activity", aP, dict(units="1", long_name="perimeter activity")),
        p=("p", ps, dict(units="1", long_name="p = K_P/(a^2 K_A)")),
        j=("j", js, dict(units="1", long_name="j = J/(a^3 K_A)"))))
    exv = _variables(ex_rows.tolist(), ("example", "seed"))
    for k, v in exv.items():
        ds[f"example_{k}"] = v
    ds["example_vertices"] = xr.Variable(
        ("example", "seed", "vertex", "spatial"),
        np.array([[r["vertices"] for r in row] for row in ex_rows]),
        attrs=dict(units="1", long_name="free hexagon's vertices (units a, mean at the origin)"))
    fams = [free_minimum_family(SingleCell(p, j, aA[0], aP[0]))
            for p, j in zip(ex["p"], ex["j"])]
    for name, vals, ln in (
            ("family_Q_min", [f.Q_min for f in fams],
             "least b/a found over the free minimum set A = A0, P = P0 - J/K_P"),
            ("family_star_r1", [f.star_radii[0] for f in fams],
             "long radius of the three-fold star in the free minimum set (b/a = 1)"),
            ("family_star_r2", [f.star_radii[1] for f in fams],
             "short radius of the three-fold star in the free minimum set")):
        ds[name] = xr.Variable(("example",), np.array(vals, float),
                               attrs=dict(units="1", long_name=ln))
    ds["family_min_vertices"] = xr.Variable(
        ("example", "vertex", "spatial"), np.array([f.min_vertices for f in fams]),
        attrs=dict(units="1", long_name="hexagon of least b/a in the free minimum set"))
    ds = ds.assign_coords(
        example_p=("example", np.array(ex["p"], float), dict(units="1")),
        example_j=("example", np.array(ex["j"], float), dict(units="1")),
        seed=("seed", np.array(seeds), dict(units="1", long_name="seed of the perturbation")))
    for k, kinds in (("kind_free", FREE_KINDS), ("kind_affine", AFFINE_KINDS)):
        for v in (k, f"example_{k}"):
            ds[v].attrs.update(flag_values=np.arange(len(kinds), dtype=np.int8),
                               flag_meanings=" ".join(kinds))
    ds.attrs.update(title="vertexpulse single-cell study: the free hexagon (all six vertices "
                    "free) against the affine analysis of Sec. III", config=text,
                    quick=int(quick), package_version=vertexpulse.__version__, jobs=jobs)
    return ds


def plot(ds: xr.Dataset, path: Path, prov=None) -> None:
    """b/a maps (affine, free), the free kinds (medial), and the example shapes."""
    fig = Figure(figsize=(13, 8), layout="constrained")
    axs = fig.subplots(2, 3)
    med = ds.sel(activity="medial")
    lp = np.log10(ds.p.values)
    for ax, var, title in ((axs[0, 0], "Q_affine", "affine minimum b/a (medial)"),
                           (axs[0, 1], "Q_free", "free hexagon b/a (medial, median over seeds)")):
        val = med[var].isel(map_seed=0) if var == "Q_affine" else med[var].median("map_seed")
        im = ax.pcolormesh(lp, ds.j, val.T, vmin=0, vmax=1, shading="nearest", cmap="viridis")
        ax.plot(lp, 6 * (1 - np.sqrt(0.5)) * ds.p, "w-", lw=1)
        ax.set(title=title, xlabel="log10 p", ylabel="j", ylim=(ds.j[0], ds.j[-1]))
    fig.colorbar(im, ax=axs[0, :2], label="b/a")
    ax = axs[0, 2]
    n = len(FREE_KINDS)
    cmap = ListedColormap(["tab:orange", "tab:green", "tab:brown", "tab:purple", "tab:gray",
                           "tab:cyan"][:n])
    im = ax.pcolormesh(lp, ds.j, med.kind_free.isel(map_seed=0).T, shading="nearest", cmap=cmap,
                       norm=BoundaryNorm(np.arange(n + 1) - 0.5, n))
    ax.plot(lp, 6 * (1 - np.sqrt(0.5)) * ds.p, "k-", lw=1, label="affine j_c")
    ax.set(title=f"free shape (medial, seed {int(ds.map_seed[0])})", xlabel="log10 p", ylabel="j",
           ylim=(ds.j[0], ds.j[-1]))
    ax.legend(loc="upper left", fontsize=8)
    cb = fig.colorbar(im, ax=ax, ticks=range(len(FREE_KINDS)))
    cb.ax.set_yticklabels(FREE_KINDS)
    for k, ax in enumerate(axs[1]):
        p, j = float(ds.example_p[k]), float(ds.example_j[k])
        v = ds.example_vertices.values[k, 0]
        ax.fill(*np.r_[v, v[:1]].T, alpha=0.3, label=f"free, b/a = "
                f"{float(ds.example_Q_free[k, 0]):.3f}")
        cell = SingleCell(p, j, float(ds.alpha_A[0]), float(ds.alpha_P[0]))
        m = minimise(cell, scan=False)
        va = cell.vertices(m.v)
        va = va - va.mean(0)
        ax.plot(*np.r_[va, va[:1]].T, "r-", label=f"affine, b/a = {m.Q_after:.3f}")
        r0 = cell.reference_vertices
        ax.plot(*np.r_[r0, r0[:1]].T, "k:", lw=0.8, label="undeformed")
        vm = ds.family_min_vertices.values[k]
        if np.isfinite(vm).all():
            vm = vm - vm.mean(0)
            ax.plot(*np.r_[vm, vm[:1]].T, "g--", lw=0.8,
                    label=f"least b/a at the same energy: {float(ds.family_Q_min[k]):.3f}")
        ax.set(title=f"medial, p = {p:g}, j = {j:g} (seed {int(ds.seed[0])})", aspect="equal")
        ax.legend(fontsize=8, loc="lower left")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png",
                    metadata=artefacts.png_metadata(prov) if prov else None)


def tables(ds: xr.Dataset) -> str:
    """The markdown summary: counts per kind, b/a ranges, the example points over seeds."""
    lines = ["# Free hexagon against the affine minimum", "",
             f"Grid {ds.sizes['p']} x {ds.sizes['j']} x {ds.sizes['map_seed']} seeds "
             f"(quick = {ds.attrs['quick']}); "
             "`python studies/single_cell/free.py" + (" --quick" if ds.attrs["quick"] else "")
             + "`.", "",
             "| activity | affine kind | points × seeds | free kinds | b/a affine (min–max) | "
             "b/a free (min–max) | max grad free | max (e_free − e_affine) |",
             "|---|---|---|---|---|---|---|---|"]
    for act in ds.activity.values:
        d = ds.sel(activity=act)
        for ka, kname in enumerate(AFFINE_KINDS):
            sel = (d.kind_affine == ka).values                 # (p, j, map_seed)
            n = int(sel.sum())
            if not n:
                continue
            kf = d.kind_free.values[sel]
            counts = ", ".join(f"{FREE_KINDS[i]} {int((kf == i).sum())}"
                               for i in range(len(FREE_KINDS)) if (kf == i).any())
            qa, qf = d.Q_affine.values[sel], d.Q_free.values[sel]
            ok = kf != FREE_KINDS.index("collapsed")
            de = (d.e_free.values[sel] - d.e_affine.values[sel])[ok]

            def rng(x):
                x = x[np.isfinite(x)]
                return f"{x.min():.4f}–{x.max():.4f}" if x.size else "—"

            lines.append(f"| {act} | {kname} | {n} | {counts} | {rng(qa)} | {rng(qf)} | "
                         f"{np.nanmax(d.grad_free.values[sel][ok]) if ok.any() else np.nan:.1e} | "
                         f"{de.max() if de.size else np.nan:.1e} |")
    lines += ["", "## Example points (medial activity), every seed", "",
              "| p | j | seed | kind | b/a free | r_max, r_min | alternation | "
              "affine residual | b/a affine (φ = 0, 30°) | e_free − e_affine |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for k in range(ds.sizes["example"]):
        for s in range(ds.sizes["seed"]):
            g = {v: float(ds[f"example_{v}"][k, s]) for v in FIELDS}
            lines.append(
                f"| {float(ds.example_p[k]):g} | {float(ds.example_j[k]):g} | "
                f"{int(ds.seed[s])} | {FREE_KINDS[int(g['kind_free'])]} | {g['Q_free']:.4f} | "
                f"{g['r_max_free']:.3f}, {g['r_min_free']:.3f} | {g['alternation_free']:.3f} | "
                f"{g['affine_residual_free']:.3f} | {g['Q_affine_phi0']:.3f}, "
                f"{g['Q_affine_phi30']:.3f} | {g['e_free'] - g['e_affine']:.1e} |")
    lines += ["", "## The free minimum set at the example points", "",
              "Every hexagon with A = A0 and P = P0 − J/K_P has the minimum energy (j < j_c). "
              "Its three-fold star (b/a = 1) and the least b/a found (SLSQP):", "",
              "| p | j | star radii r1, r2 | least b/a | b/a of the seeds (min, median, max) | "
              "kinds of the seeds |", "|---|---|---|---|---|---|"]
    for k in range(ds.sizes["example"]):
        qf = ds.example_Q_free.values[k]
        kinds = ds.example_kind_free.values[k]
        counts = ", ".join(f"{FREE_KINDS[i]} {int((kinds == i).sum())}"
                           for i in range(len(FREE_KINDS)) if (kinds == i).any())
        lines.append(f"| {float(ds.example_p[k]):g} | {float(ds.example_j[k]):g} | "
                     f"{float(ds.family_star_r1[k]):.4f}, {float(ds.family_star_r2[k]):.4f} | "
                     f"{float(ds.family_Q_min[k]):.4f} | {np.nanmin(qf):.3f}, "
                     f"{np.nanmedian(qf):.3f}, {np.nanmax(qf):.3f} | {counts} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick grid of config.toml")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: this folder, or quick/ with --quick)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    ds = compute(args.quick, args.jobs)
    ds.attrs["wall_seconds"] = time.perf_counter() - t0
    out = args.out or (HERE / "quick" if args.quick else HERE)
    out.mkdir(parents=True, exist_ok=True)
    prov = artefacts.provenance(t1=T1_SETTINGS, solver="CVODE BDF / dense relaxations of the "
                                "free hexagon (vertexpulse.paper.free_hexagon_shape), then the "
                                "affine minimiser of Sec. III")
    path = io.write_dataset(artefacts.stamp(ds, prov), out / "free_hexagon.nc")
    plot(ds, out / "free_hexagon.png", prov)
    text = tables(ds)
    with atomic_path(out / "free_tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(text, prov))
    print(text)
    print(f"{time.perf_counter() - t0:.1f} s; wrote {path}, free_hexagon.png, free_tables.md")
    return path


if __name__ == "__main__":
    main()
