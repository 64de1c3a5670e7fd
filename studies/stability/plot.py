"""Chart and table of the stability study.

    python studies/stability/plot.py [results.nc] [--out DIR]

Writes ``stability.png`` (Euler's measured and predicted limits against p; the bounded wrong
oscillation just above the limit; CVODE's steps against p) and ``tables.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from vertexpulse.io import atomic_path

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent


def figure(ds):
    fig = Figure(figsize=(15, 4.4), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3)
    p = ds.p.values
    ax1.fill_between(p, ds.dt_correct, ds.dt_blowup, color="C3", alpha=0.2,
                     label="finishes, silently wrong")
    ax1.loglog(p, ds.dt_predicted, "k--", label=r"$2/\lambda_{max}$ (initial state)")
    ax1.loglog(p, ds.dt_predicted_relaxed, "k:", label=r"$2/\lambda_{max}$ (relaxed state)")
    ax1.loglog(p, ds.dt_correct, "o-", color="C0", label="largest correct dt (measured)")
    ax1.loglog(p, ds.dt_blowup, "s-", color="C3", label="blow-up dt (measured)")
    ax1.axhline(0.01, color="gray", lw=0.8)
    ax1.text(p[0], 0.0105, "paper's dt = 0.01", fontsize=8, color="gray")
    for ax in (ax1, ax3):
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
    ax1.set_xlabel("p = K_P / (a² K_A)")
    ax1.set_ylabel("Euler step dt")
    ax1.set_title("explicit Euler: stability limit", fontsize=10)
    ax1.legend(fontsize=7)
    if "euler_time" in ds:
        ax2.semilogy(ds.euler_time, ds.euler_max_force, color="C3",
                     label=f"Euler dt = {ds.attrs['example_dt']:.4g}")
        ax2.semilogy(ds.cvode_time, np.maximum(ds.cvode_max_force, 1e-16), color="C0",
                     label="CVODE BDF (rtol 1e-10)")
        ax2.set_xlabel("time")
        ax2.set_ylabel("largest vertex force |dr/dt|")
        ax2.set_title(f"just above the limit (p = {ds.attrs['example_p']:g}): bounded, no NaN, "
                      "wrong", fontsize=10)
        ax2.legend(fontsize=8)
    methods = list(dict.fromkeys(str(m) for m in ds.cvode_method.values))
    for i, m in enumerate(methods):
        sel = np.array([str(x) == m for x in ds.cvode_method.values])
        ok = sel & (ds.cvode_status.values.astype(str) == "success")
        ax3.loglog(ds.cvode_p.values[sel], ds.cvode_steps.values[sel], "o-", color=f"C{i}",
                   label=m, mfc="none")
        ax3.loglog(ds.cvode_p.values[ok], ds.cvode_steps.values[ok], "o", color=f"C{i}")
    ax3.set_xlabel("p")
    ax3.set_ylabel("internal steps to t = 10")
    ax3.set_title("CVODE (filled: success)", fontsize=10)
    ax3.legend(fontsize=7)
    return fig


def tables(ds) -> str:
    out = ["## Explicit Euler", "", "| p | λ_max (initial) | 2/λ_max | 2/λ_max (relaxed) | largest "
           "correct dt | blow-up dt | at 1.02 × correct dt |", "|---|---|---|---|---|---|---|"]
    for i, p in enumerate(ds.p.values):
        out.append(f"| {p:g} | {ds.lambda_max_initial.values[i]:.4g} | "
                   f"{ds.dt_predicted.values[i]:.4g} | {ds.dt_predicted_relaxed.values[i]:.4g} | "
                   f"{ds.dt_correct.values[i]:.4g} | {ds.dt_blowup.values[i]:.4g} | "
                   f"{ds.above_limit_state.values[i]} (error {ds.above_limit_error.values[i]:.2g})"
                   " |")
    out += ["", "## CVODE", "", "| p | method | status | wall [s] | steps | RHS |",
            "|---|---|---|---|---|---|"]
    for i in range(ds.sizes["cvode_run"]):
        out.append(f"| {ds.cvode_p.values[i]:g} | {ds.cvode_method.values[i]} | "
                   f"{ds.cvode_status.values[i]} | {ds.cvode_wall.values[i]:.3f} | "
                   f"{ds.cvode_steps.values[i]} | {ds.cvode_rhs_evals.values[i]} |")
    return "\n".join(out) + "\n"


def readme_table(ds) -> str:
    """The README's table "Measured": Euler's limits against p."""
    out = ["| p | 2/λ_max (initial) | largest correct dt | blow-up dt | silently wrong window "
           "(dt_correct, dt_blowup): its width / dt_correct |", "|---|---|---|---|---|"]
    for i, p in enumerate(ds.p.values):
        ok, blow = float(ds.dt_correct.values[i]), float(ds.dt_blowup.values[i])
        out.append(f"| {p:g} | {ds.dt_predicted.values[i]:.3g} | {ok:.3g} | {blow:.3g} | "
                   f"({ok:.3g}, {blow:.3g}): {100 * (blow / ok - 1):.0f} % |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", type=Path, default=HERE / "results.nc")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or args.results.parent
    with xr.open_dataset(args.results) as ds:
        ds = ds.load()
    prov = artefacts.derived(args.results)
    with atomic_path(out / "stability.png") as tmp:
        figure(ds).savefig(tmp, dpi=110, format="png", metadata=artefacts.png_metadata(prov))
    with atomic_path(out / "tables.md") as tmp:
        Path(tmp).write_text(artefacts.with_footer(tables(ds), prov))
    if out.resolve() == HERE and not int(ds.attrs.get("quick", 0)):
        artefacts.write_block(HERE / "README.md", "measured", readme_table(ds),
                              source=f"studies/stability/plot.py from {args.results.name}")
    print(f"wrote {out / 'stability.png'} and {out / 'tables.md'}")


if __name__ == "__main__":
    main()
