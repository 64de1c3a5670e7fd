"""The paper's own scheme as the simulator of the fit (issue 14, item 6): is the paper's set an
optimum of explicit Euler dt = 0.01 h, and how well do the tracks determine each global?

    python studies/killifish_fit/scheme.py [--data DIR] [--out DIR] [--stages ...]

Stages (all by default, in this order; each cached as JSON in ``--out``, default
``studies/killifish_fit/output/scheme/``, git-ignored, so a rerun resumes):

  fit        the 4-parameter global fit [K_A l0^2, K_P, nu_A, m_A] (inner vertices free,
             nu_P = m_P = J = 0) with Euler dt = 0.01 h as the simulator, from the paper's set:
             with the paper's pulses, and with the emulation of the authors' published code
             (``pulse_handling="authors-code"``, from their m_A = 0.051)
  profile    profile of E1 + E2 in each of the four globals (the other three refitted) about
             the Euler optimum with the paper's pulses, and the 95 % profile intervals next to
             the Jacobian ones
  accurate   the default simulator (IDA, rtol 1e-6, T1 transitions) at the profile points: the
             accurate model's E1 + E2 along the Euler profile's path (an upper bound of its own
             profile)

Writes ``tables_scheme.md`` and ``profiles_scheme.png`` next to this script. The scores are
those of ``studies/killifish_fit/run.py``: E1 + E2 = |r|^2 of ``FitProblem.residuals`` over
frames 1..55 and the 39 inner cells.

Profile interval: the values whose profile cost is below ``c_min (1 + F / (n - k))``, with
``F = chi2_1(0.95) = 3.84``, ``n = 4290`` residuals and ``k = 4`` (the likelihood-ratio interval
of Gaussian residuals of one unknown variance), interpolated between profile points linearly in
``sqrt(cost - c_min)`` (:func:`profile_interval`).
It assumes independent residuals as the Jacobian interval does; tracked areas are correlated in
time, so both are optimistic (README).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from vertexpulse import SolverOptions
from vertexpulse.io import atomic_path
from vertexpulse.paper import (
    AUTHORS_CODE_PARAMETERS,
    PAPER_PARAMETERS,
    FitProblem,
    FitResult,
    fit,
    load_killifish,
    profile,
)

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parents[1].parent / "shared" / "data" / "killifish"
GLOBALS4 = ("K_A_l0sq", "K_P", "nu_A", "m_A")
LABELS = {"K_A_l0sq": "K_A l0² [1/h]", "K_P": "K_P [1/h]", "nu_A": "ν_A [1/h]",
          "m_A": "m_A [1/h]"}
EULER = SolverOptions(method="euler", dt=0.01)
#: Profile points, as factors of the Euler optimum.
FACTORS = (0.3, 0.5, 0.7, 0.85, 1.0, 1.2, 1.5, 2.0, 3.0)
STAGES = ("fit", "profile", "accurate")


def problem(tracked, handling="paper", options=EULER):
    """The 4-global fit problem of the stage ``fit`` (``handling``: pulse handling)."""
    base = AUTHORS_CODE_PARAMETERS if handling == "authors-code" else PAPER_PARAMETERS
    return FitProblem(tracked, base, global_names=GLOBALS4, options=options,
                      pulse_handling=handling)


def cost(prob, x):
    r = prob.residuals(x)
    return float(r @ r)


def profile_interval(values, costs, c_min, n, k, level=0.95):
    """The profile-likelihood interval: where the profile ``costs`` (shape (m,), at increasing
    ``values``) crosses ``c_min (1 + chi2_1(level) / (n - k))``.

    Between two profile points the crossing is interpolated linearly in ``sqrt(cost - c_min)``,
    which is linear in the parameter for a quadratic profile (linear interpolation of the cost
    itself would put the crossing too close to the optimum, the more so the coarser the scan).

    Returns
    -------
    (low, high, threshold) : floats; ``low``/``high`` are ``-inf``/``inf`` where the profile
    does not cross inside the scan.
    """
    thr = c_min * (1 + chi2.ppf(level, 1) / (n - k))
    v, c = np.asarray(values, float), np.asarray(costs, float)
    root = np.sqrt(np.clip(c - c_min, 0.0, None))
    rt = np.sqrt(thr - c_min)
    i0 = int(np.argmin(c))
    low, high = -np.inf, np.inf
    for i in range(i0, 0, -1):
        if c[i - 1] > thr >= c[i]:
            low = v[i - 1] + (rt - root[i - 1]) * (v[i] - v[i - 1]) / (root[i] - root[i - 1])
            break
    for i in range(i0, len(c) - 1):
        if c[i + 1] > thr >= c[i]:
            high = v[i] + (rt - root[i]) * (v[i + 1] - v[i]) / (root[i + 1] - root[i])
            break
    return low, high, thr


def cached(path, compute):
    """The JSON at ``path``, or ``compute()`` written there (atomically: a killed run leaves no
    half-written cache) and returned."""
    path = Path(path)
    if path.is_file():
        return json.loads(path.read_text())
    out = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(out, indent=1))
    return out


def stage_fit(tracked, out):
    res = {}
    for handling in ("paper", "authors-code"):
        prob = problem(tracked, handling)

        def run(prob=prob, handling=handling):
            t0 = time.perf_counter()
            r = fit(prob, cache=out / f"fit_{handling}.npz", max_nfev=50)
            d = r.to_dict()
            d["se"] = np.sqrt(np.clip(np.diag(r.covariance()), 0, None)).tolist()
            d["wall_s"] = time.perf_counter() - t0
            d["cost_start"] = r.cost0
            return d
        res[handling] = cached(out / f"fit_{handling}.json", run)
        d = res[handling]
        print(f"[fit {handling}] E1+E2 {d['cost0']:.6f} at the start -> {d['cost']:.6f}; "
              f"x = {np.round(d['x'], 4).tolist()} ({d['n_evaluations']} replays, "
              f"{d['wall_s']:.0f} s)", flush=True)
    return res


def _result_for(tracked, d):
    """The cached Euler fit (JSON) as a FitResult for :func:`profile`: its optimum and
    problem, the residuals replayed once; the Jacobian is not kept (zeros: unused)."""
    prob = problem(tracked, "paper")
    x = np.array(d["x"])
    return FitResult(list(d["names"]), x, np.array(d["x0"]), d["cost"], d["cost0"],
                     prob.residuals(x), np.zeros((d["n"], d["k"])), 0, d["success"],
                     d["message"], prob)


def stage_profile(tracked, fits, out):
    d = fits["paper"]
    result = _result_for(tracked, d)
    prof = {}
    for i, name in enumerate(GLOBALS4):
        def run(i=i, name=name):
            t0 = time.perf_counter()
            values = [f * d["x"][i] for f in FACTORS if f != 1.0]
            c, x = profile(result, i, values, return_x=True)
            costs, xs = c.tolist(), x.tolist()
            print(f"  [profile {name}] " + ", ".join(f"{v:.4g}: {e:.6f}"
                                                    for v, e in zip(values, costs)), flush=True)
            values.insert(FACTORS.index(1.0), d["x"][i])
            costs.insert(FACTORS.index(1.0), d["cost"])
            xs.insert(FACTORS.index(1.0), list(d["x"]))
            return {"values": values, "costs": costs, "x": xs,
                    "wall_s": time.perf_counter() - t0}
        prof[name] = cached(out / f"profile_{name}.json", run)
    return prof


def stage_accurate(tracked, prof, out):
    prob = FitProblem(tracked, PAPER_PARAMETERS, global_names=GLOBALS4)
    acc = {}
    for name in GLOBALS4:
        def run(name=name):
            t0 = time.perf_counter()
            costs = [cost(prob, np.array(x)) for x in prof[name]["x"]]
            return {"costs": costs, "wall_s": time.perf_counter() - t0}
        acc[name] = cached(out / f"accurate_{name}.json", run)
        print(f"[accurate {name}] {np.round(acc[name]['costs'], 6).tolist()}", flush=True)
    acc["paper_set"] = cached(out / "accurate_paper_set.json",
                              lambda: {"cost": cost(prob, prob.x0())})
    return acc


def plot_profiles(prof, fits, acc=None, axes=None):
    """Profiles of E1 + E2 (Euler dt = 0.01, and the accurate model along their path) in each
    global, the 95 % threshold and the paper's value; returns the axes (4,)."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter
    if axes is None:
        _, axes = plt.subplots(1, 4, figsize=(15, 3.6), squeeze=False)
        axes = axes[0]
    d = fits["paper"]
    for ax, name in zip(axes, GLOBALS4):
        p = prof[name]
        ax.plot(p["values"], p["costs"], "o-", color="tab:blue", ms=4,
                label="Euler dt 0.01 (profile)")
        if acc is not None and name in acc:
            ax.plot(p["values"], acc[name]["costs"], "s--", color="tab:red", ms=3,
                    label="IDA + T1s on the same path")
        _, _, thr = profile_interval(p["values"], p["costs"], d["cost"], d["n"], d["k"])
        ax.axhline(thr, color="0.5", lw=0.8, ls=":", label="95 % threshold")
        ax.axvline(getattr(PAPER_PARAMETERS, name), color="k", lw=0.8, ls="--",
                   label="paper's value")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        top = 1.12 * d["cost"]
        off = [v for v, c in zip(p["values"], p["costs"]) if c > top]
        if off:   # Euler beyond its stability limit: E1 + E2 of 0.03-0.27, drawn at the top
            ax.plot(off, [top] * len(off), "^", color="tab:blue", ms=6, clip_on=False)
            ax.annotate("Euler unstable (off scale)", (off[0], top), fontsize=7,
                        xytext=(-4, -12), textcoords="offset points", ha="right")
        ax.set_ylim(0.98 * d["cost"], top)
        ax.set_xlabel(LABELS[name])
    axes[0].set_ylabel("E1 + E2")
    axes[2].legend(fontsize=7, loc="upper center")
    return axes


def tables(fits, prof, acc):
    lines = ["# The paper's scheme (Euler dt = 0.01 h) as the fit's simulator "
             "(written by scheme.py)", ""]
    lines += ["## Global fits with Euler dt = 0.01 h", "",
              "| pulse handling | start | E1+E2 at start | " + " | ".join(GLOBALS4)
              + " | E1+E2 | replays | wall [s] |", "|---|---|---|" + "---|" * len(GLOBALS4)
              + "---|---|---|"]
    for h, d in fits.items():
        start = "paper (m_A 0.051)" if h == "authors-code" else "paper"
        cells = [f"{x:.4g} ± {s:.2g}" for x, s in zip(d["x"], d["se"])]
        lines.append(f"| {h} | {start} | {d['cost0']:.6f} | " + " | ".join(cells)
                     + f" | {d['cost']:.6f} | {d['n_evaluations']} | {d['wall_s']:.0f} |")
    lines += ["", "Distance of the start (the paper's set) from the optimum, in Jacobian "
              "standard errors:", ""]
    for h, d in fits.items():
        z = (np.array(d["x0"]) - np.array(d["x"])) / np.array(d["se"])
        lines.append(f"- {h}: " + ", ".join(f"{n} {v:+.1f}" for n, v in zip(GLOBALS4, z))
                     + f"; E1+E2 {100 * (d['cost0'] / d['cost'] - 1):.2f} % above the optimum")
    if prof:
        d = fits["paper"]
        lines += ["", "## Profiles (Euler dt = 0.01, paper's pulses), 95 % intervals", "",
                  "| global | Euler optimum | profile interval | Jacobian interval | "
                  "paper's value | accurate model along the path: E1+E2 min (at) |",
                  "|---|---|---|---|---|---|"]
        for i, name in enumerate(GLOBALS4):
            p = prof[name]
            lo, hi, _ = profile_interval(p["values"], p["costs"], d["cost"], d["n"], d["k"])
            jlo, jhi = d["x"][i] - 1.96 * d["se"][i], d["x"][i] + 1.96 * d["se"][i]
            acc_s = ""
            if acc and name in acc:
                c = np.array(acc[name]["costs"])
                acc_s = f"{c.min():.6f} ({p['values'][int(np.argmin(c))]:.4g})"
            lines.append(f"| {name} | {d['x'][i]:.4g} | [{lo:.4g}, {hi:.4g}] | "
                         f"[{jlo:.4g}, {jhi:.4g}] | {getattr(PAPER_PARAMETERS, name):.4g} | "
                         f"{acc_s} |")
        lines += ["", "Profile points (value: Euler E1+E2 / accurate E1+E2; the other three "
                  "globals refitted with Euler):", ""]
        for name in GLOBALS4:
            p = prof[name]
            a = acc.get(name, {}).get("costs") if acc else None
            pts = [f"{v:.4g}: {c:.6f}" + (f" / {a[j]:.6f}" if a else "")
                   for j, (v, c) in enumerate(zip(p["values"], p["costs"]))]
            lines.append(f"- {name} ({p['wall_s']:.0f} s): " + "; ".join(pts))
        if acc and "paper_set" in acc:
            lines += ["", f"Accurate model at the paper's set: E1+E2 "
                      f"{acc['paper_set']['cost']:.6f}."]
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--out", default=str(HERE / "output" / "scheme"))
    ap.add_argument("--stages", nargs="*", default=list(STAGES), choices=STAGES)
    args = ap.parse_args(argv)
    tracked = load_killifish(args.data)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fits = stage_fit(tracked, out)
    prof = stage_profile(tracked, fits, out) if {"profile", "accurate"} & set(args.stages) \
        else {}
    acc = stage_accurate(tracked, prof, out) if "accurate" in args.stages else {}
    from vertexpulse.solve import T1Options
    prov = artefacts.provenance(
        t1=T1Options(),
        solver="fits and profiles: Euler dt = 0.01 h (the paper's pulses; one fit with the "
        "authors' pulse handling emulated); "
        "stage accurate: the replay default IDA rtol 1e-6", data=str(args.data),
        stages=args.stages, cache=str(out))
    (HERE / "tables_scheme.md").write_text(artefacts.with_footer(
        "\n".join(tables(fits, prof, acc)), prov))
    if prof:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        axes = plot_profiles(prof, fits, acc or None)
        fig = axes[0].figure
        fig.suptitle("Profiles of E1 + E2 in each global (others refitted with Euler dt = "
                     "0.01 h, paper's pulses)", fontsize=10)
        fig.tight_layout()
        fig.savefig(HERE / "profiles_scheme.png", dpi=110,
                    metadata=artefacts.png_metadata(prov))
        plt.close(fig)
    print("\n".join(tables(fits, prof, acc)))


if __name__ == "__main__":
    main()
