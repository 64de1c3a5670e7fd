"""Charts and tables of the work-precision study.

    python studies/work_precision/plot.py [results.nc] [--out DIR]

Writes ``wp_medial.png`` and ``wp_perimeter.png`` (error against wall time, log-log, one line per
method joining its settings from loose to tight, one row per tissue, columns: final positions,
target's R, target's Q) and ``tables.md``
(counters of every run, the reference cross-check, and the runs whose error exceeds ten times
their tolerance).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from vertexpulse.io import atomic_path

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
ERRORS = {"err_position": "max |r - r_ref| at t = 10", "err_R": "|R - R_ref| of the target",
          "err_Q": "|Q - Q_ref| of the target"}


def chart(ds, activity):
    """One figure for one activity; returns the Figure."""
    sel = ds.where(ds.activity == activity, drop=True)
    tissues = sorted(set(int(c) for c in sel.cells.values), reverse=True)
    fig = Figure(figsize=(13, 3.8 * len(tissues)), layout="constrained")
    axes = fig.subplots(len(tissues), 3, squeeze=False)
    methods = list(dict.fromkeys(str(m).split("(")[0] for m in ds.method.values))
    # one colour per method: the default cycle repeats after 10, tab20 after 20
    palette = [f"C{i}" for i in range(10)] if len(methods) <= 10 else \
        [matplotlib.colormaps["tab20"](i) for i in range(20)]
    colors = dict(zip(methods, palette * (len(methods) // len(palette) + 1)))
    for row, n_cells in zip(axes, tissues):
        cs = sel.where(sel.cells == n_cells, drop=True)
        for col, (err, label) in zip(row, ERRORS.items()):
            for m in methods:
                mask = np.array([str(x).split("(")[0] == m for x in cs.method.values])
                if not mask.any():
                    continue
                wall = cs.wall.values[mask]
                e = cs[err].values[mask]
                order = np.argsort(-cs.setting.values[mask])      # loose to tight
                style = "o--" if m.endswith("/lagged") else "o-"     # lagged products dashed
                col.loglog(wall[order], np.maximum(e[order], 1e-16), style, ms=3,
                           color=colors[m], label=m)
            col.xaxis.set_minor_formatter(NullFormatter())
            col.set_xlabel("wall time [s]")
            col.set_ylabel(label)
            col.set_title(f"{n_cells} cells, {activity} activity", fontsize=10)
            col.grid(True, which="major", alpha=0.3)
        row[0].legend(fontsize=7)
    return fig


def tables(ds) -> str:
    lines = ["## Reference cross-check (CVODE BDF/sparse vs SciPy DOP853, same tolerance)", "",
             "| cells | activity | target | R_ref | Q_ref | max position diff | R diff | Q diff "
             "| CVODE wall [s] | DOP853 wall [s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for i in range(ds.sizes["case"]):
        g = {k[len("reference_"):]: ds[k].values[i] for k in ds.data_vars
             if k.startswith("reference_")}
        lines.append(f"| {g['cells']} | {g['activity']} | {g['target']} | {g['R']:.6f} | "
                     f"{g['Q']:.6f} | {g['dop853_position']:.1e} | {g['dop853_R']:.1e} | "
                     f"{g['dop853_Q']:.1e} | {g['wall']:.2f} | {g['dop853_wall']:.2f} |")
    lines += ["", "## Runs whose position error exceeds 10 x rtol", "",
              "| cells | activity | method | rtol | error | error / rtol |",
              "|---|---|---|---|---|---|"]
    for i in range(ds.sizes["run"]):
        m = str(ds.method.values[i])
        if m.startswith("euler"):
            continue
        s, e = float(ds.setting.values[i]), float(ds.err_position.values[i])
        if e > 10 * s:
            lines.append(f"| {int(ds.cells.values[i])} | {ds.activity.values[i]} | {m} | {s:.0e}"
                         f" | {e:.2e} | {e / s:.0f} |")
    lines += ["", "## Counters of every run", "",
              "| cells | activity | method | rtol or dt | wall [s] | steps | RHS | Jacobians | "
              "prec. setups | prec. solves | pos. error | R error | Q error |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i in range(ds.sizes["run"]):
        v = {k: ds[k].values[i] for k in ds.data_vars if "run" in ds[k].dims}
        lines.append(f"| {int(v['cells'])} | {v['activity']} | {v['method']} | "
                     f"{float(v['setting']):.0e} | {float(v['wall']):.3f} | {int(v['steps'])} | "
                     f"{int(v['rhs_evals'])} | {int(v['jac_evals'])} | {int(v['prec_setups'])} | "
                     f"{int(v['prec_solves'])} | {float(v['err_position']):.1e} | "
                     f"{float(v['err_R']):.1e} | {float(v['err_Q']):.1e} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", type=Path, default=HERE / "results.nc")
    ap.add_argument("--out", type=Path, default=None, help="folder (default: the results')")
    args = ap.parse_args(argv)
    out = args.out or args.results.parent
    with xr.open_dataset(args.results) as ds:
        ds = ds.load()
    prov = artefacts.derived(args.results)
    for activity in ("medial", "perimeter"):
        fig = chart(ds, activity)
        with atomic_path(out / f"wp_{activity}.png") as tmp:
            fig.savefig(tmp, dpi=110, format="png", metadata=artefacts.png_metadata(prov))
        print(f"wrote {out / f'wp_{activity}.png'}")
    with atomic_path(out / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(ds), prov))
    print(f"wrote {out / 'tables.md'}")


if __name__ == "__main__":
    main()
