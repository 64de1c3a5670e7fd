"""Profile likelihoods of the four globals with the accurate simulator (IDA rtol 1e-6, T1
transitions on) (issue 14, item 6: "profile likelihoods for all four globals, the K_A-K_P
direction is flat, so that the intervals are honest").

    # round 1, about stage `refit` of run.py (one process per core)
    python studies/killifish_fit/profiles_t1.py --params K_A_l0sq nu_A
    python studies/killifish_fit/profiles_t1.py --params K_P m_A
    # the 4-global fit from the lowest point round 1 found
    python studies/killifish_fit/profiles_t1.py --refit-best
    # round 2, about that fit
    python studies/killifish_fit/profiles_t1.py --about best --params K_A_l0sq nu_A
    python studies/killifish_fit/profiles_t1.py --about best --params K_P m_A
    python studies/killifish_fit/profiles_t1.py --report        # tables and figure only

(``VERTEXPULSE_KERNELS=numba`` halves the time.) Each profile point holds one global at a
multiple of the centre and refits the other three (``vertexpulse.paper.profile``, bounded least
squares from the centre, ``--max-nfev`` function evaluations, default 8, plus their
finite-difference Jacobians). Round 1's centre is stage ``refit`` of ``run.py`` (from our
earlier fit, E1 + E2 = 0.020445, with the T1; its values are in ``fig10.py`` of
``studies/killifish``, copied below); it found lower points without a T1, and round 2 profiles
about the fit from the lowest of them. Profiles and fits are cached as JSON in ``--out``
(default ``output/profiles_t1/``, git-ignored). ``--report`` writes ``tables_profiles_t1.md``
and ``profiles_t1.png`` from the cache. The profile jumps where the T1 sets in, so the 95 %
interval is read off the evaluated points (:func:`envelope_interval`: the likelihood-ratio
threshold ``c_min (1 + 3.84 / (n - k))``), next to the Jacobian intervals at the fits.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from scheme import GLOBALS4, LABELS, cached

from vertexpulse.io import artefacts
from vertexpulse.paper import (PAPER_PARAMETERS, FitProblem, FitResult, fit, load_killifish,
                               profile)

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parents[1].parent / "shared" / "data" / "killifish"
#: The refit with T1s from our earlier fit (stage ``refit``, ``tables_t1.md``): E1 + E2 0.020445.
OPTIMUM = {"K_A_l0sq": 22.71007159122549, "K_P": 22.828994333665545,
           "nu_A": 1.8991725707703992, "m_A": 0.04399351659171909}
#: Profile points as factors of the optimum: wide along the flat K_A-K_P direction.
FACTORS = {"K_A_l0sq": (0.25, 0.5, 0.75, 1.33, 2.0, 3.0),
           "K_P": (0.25, 0.5, 0.75, 1.33, 2.0, 3.0),
           "nu_A": (0.6, 0.8, 0.9, 1.1, 1.25, 1.5),
           "m_A": (0.6, 0.8, 0.9, 1.1, 1.25, 1.5)}


#: Second round, about the lower optimum the first round found (``--about best``): close
#: factors, the Jacobian intervals there being 6-14 % wide.
FACTORS_BEST = (0.8, 0.9, 0.95, 1.05, 1.1, 1.25)


def optimum_result(tracked, x=None):
    """The refit's optimum (or the globals ``x``) as a :class:`FitResult` (residuals replayed
    once, Jacobian by forward differences with the fit's step, so that the Jacobian interval is
    the fit's)."""
    base = replace(PAPER_PARAMETERS, **(OPTIMUM if x is None else dict(zip(GLOBALS4, x))))
    prob = FitProblem(tracked, base, global_names=GLOBALS4)
    x = prob.x0()
    r0 = prob.residuals(x)
    J = np.empty((len(r0), len(x)))
    for j in range(len(x)):
        xj = x.copy()
        xj[j] += 1e-3 * max(abs(x[j]), 1e-2)
        J[:, j] = (prob.residuals(xj) - r0) / (xj[j] - x[j])
    return FitResult(list(GLOBALS4), x, x, float(r0 @ r0), float(r0 @ r0), r0, J, len(x) + 1,
                     True, "stage refit of run.py", prob)


def run_profiles(tracked, names, out, max_nfev, about="refit"):
    """Profiles of ``names`` about the stage-``refit`` optimum, or with ``about="best"`` about
    the refit from the lowest first-round point (``refit_best.json``), cached in ``out``
    (``best/`` for the second round)."""
    res = None
    prof = {}
    start = None if about == "refit" else json.loads((out / "refit_best.json").read_text())["x"]
    folder = out if about == "refit" else out / "best"
    folder.mkdir(exist_ok=True)
    for name in names:
        def compute(name=name):
            nonlocal res
            if res is None:
                res = optimum_result(tracked, start)
            i = GLOBALS4.index(name)
            t0 = time.perf_counter()
            factors = FACTORS[name] if about == "refit" else FACTORS_BEST
            values = [f * res.x[i] for f in factors]
            costs, xs = profile(res, i, values, max_nfev=max_nfev, return_x=True)
            return {"values": values, "costs": costs.tolist(), "x": xs.tolist(),
                    "max_nfev": max_nfev, "wall_s": time.perf_counter() - t0}
        prof[name] = cached(folder / f"profile_{name}.json", compute)
        print(f"[profile {name}] " + ", ".join(
            f"{v:.4g}: {c:.6f}" for v, c in zip(prof[name]["values"], prof[name]["costs"])),
            flush=True)
    return prof


def refit_from_best(tracked, out, max_nfev):
    """The 4-global fit (accurate model) started from the lowest profile point found, when that
    is below the refit's optimum: the profiles found a lower branch (``--refit-best``)."""
    prof = {n: json.loads((out / f"profile_{n}.json").read_text()) for n in GLOBALS4
            if (out / f"profile_{n}.json").is_file()}
    best = min(((c, x) for p in prof.values() for c, x in zip(p["costs"], p["x"])),
               key=lambda cx: cx[0])

    def compute():
        base = replace(PAPER_PARAMETERS, **dict(zip(GLOBALS4, best[1])))
        prob = FitProblem(tracked, base, global_names=GLOBALS4)
        t0 = time.perf_counter()
        res = fit(prob, cache=out / "refit_best.npz", max_nfev=max_nfev)
        traj, ds = prob.simulate(res.x)
        d = _optimum_summary(res)
        d.update(x0=res.x0.tolist(), cost0=res.cost0, n_evaluations=res.n_evaluations,
                 message=res.message, wall_s=time.perf_counter() - t0,
                 t1_times=ds["t1_time"].values.tolist(), status=traj.status)
        return d
    d = cached(out / "refit_best.json", compute)
    print(f"[refit from the best profile point] {d['cost0']:.6f} -> {d['cost']:.6f} at "
          f"{np.round(d['x'], 4).tolist()} ({d['n_evaluations']} replays, {d['wall_s']:.0f} s; "
          f"T1s at {d['t1_times']})", flush=True)
    return d


def _points(name, p, fits):
    """Profile points of ``name``, with the fitted optima added (each is a point of every
    profile: a cost reached at its value), sorted by value: (values, costs)."""
    i = GLOBALS4.index(name)
    v = [*p["values"], *(f["x"][i] for f in fits)]
    c = [*p["costs"], *(f["cost"] for f in fits)]
    order = np.argsort(v)
    return np.array(v)[order], np.array(c)[order]


def envelope_interval(i, every, p, thr):
    """The 95 % profile interval of global ``i`` from evaluated points, without assuming a
    smooth profile (it jumps where the T1 sets in).

    Every evaluated parameter vector ``x`` with cost ``c`` bounds the profile from above at its
    own value ``x[i]``, so the interval contains every ``x[i]`` with ``c <= thr`` (``inner``).
    ``outer`` are the nearest points of the parameter's own profile beyond ``inner`` whose cost
    is above ``thr`` (the interval ends before them if those refits found the profile's
    minimum there; they are upper bounds, so this is not guaranteed).

    Parameters
    ----------
    i : int
    every : list of (float, sequence of 4 floats)
        ``(cost, x)`` of every evaluated point (profiles of all globals, fits).
    p : dict
        This global's profile (``values``, ``costs``).
    thr : float
        ``c_min (1 + chi2_1(0.95) / (n - k))``.

    Returns
    -------
    inner, outer : (float, float)
    """
    vals = [x[i] for c, x in every if c <= thr]
    inner = (min(vals), max(vals))
    own = sorted(zip(p["values"], p["costs"]))
    below = [v for v, c in own if v < inner[0] and c > thr]
    above = [v for v, c in own if v > inner[1] and c > thr]
    return inner, (max(below) if below else -np.inf, min(above) if above else np.inf)


def report(tracked, out):
    opt = cached(out / "optimum.json", lambda: _optimum_summary(optimum_result(tracked)))
    prof = {n: json.loads((out / f"profile_{n}.json").read_text()) for n in GLOBALS4
            if (out / f"profile_{n}.json").is_file()}
    for n in prof:                       # the second round's points join the first's
        f = out / "best" / f"profile_{n}.json"
        if f.is_file():
            q = json.loads(f.read_text())
            prof[n] = {**prof[n], "values": prof[n]["values"] + q["values"],
                       "costs": prof[n]["costs"] + q["costs"], "x": prof[n]["x"] + q["x"],
                       "wall_s": prof[n]["wall_s"] + q["wall_s"], "round2": len(q["values"])}
    best = json.loads((out / "refit_best.json").read_text()) \
        if (out / "refit_best.json").is_file() else None
    fits = [opt] + ([best] if best else [])
    c_min = min(min(f["cost"] for f in fits),
                min((min(p["costs"]) for p in prof.values()), default=np.inf))
    n = opt["n"]
    lines = ["# Profiles with the accurate model (IDA rtol 1e-6, T1s), about the refit "
             "(written by profiles_t1.py)", "",
             "| fit | E1 + E2 | K_A_l0sq | K_P | nu_A | m_A | T1s |",
             "|---|---|---|---|---|---|---|",
             f"| stage `refit` of run.py (start of the profiles) | {opt['cost']:.6f} | "
             + " | ".join(f"{x:.4g} [{lo:.3g}, {hi:.3g}]" for x, (lo, hi) in
                          zip(opt["x"], opt["ci"])) + " | 1 (edge 0–21, 7.20 h) |"]
    if best:
        lines.append(f"| refit from the lowest profile point ({best['n_evaluations']} replays, "
                     f"{best['wall_s']:.0f} s) | {best['cost']:.6f} | "
                     + " | ".join(f"{x:.4g} [{lo:.3g}, {hi:.3g}]" for x, (lo, hi) in
                                  zip(best["x"], best["ci"]))
                     + f" | {len(best['t1_times']) or 'none'} |")
    lines += ["", "(brackets: 95 % Jacobian intervals at that fit)", "",
              f"Lowest E1 + E2 found: c_min = {c_min:.6f}; n = {n} residuals, k = 4; the 95 % "
              f"threshold c_min (1 + 3.84 / (n - k)) = {c_min * (1 + 3.84 / (n - 4)):.6f}. "
              "Profile points refit the other three globals with at most "
              f"{next(iter(prof.values()))['max_nfev'] if prof else '-'} function evaluations "
              "(upper bounds of the profile), the first round from the stage-`refit` optimum, "
              "the second from the refit from the lowest point; the fits' own points are added. "
              "The interval is read off the evaluated points (`envelope_interval`): every value "
              "with a point below the threshold is inside; the profile's own points above it "
              "beyond bound it from outside.", "",
              "| global | 95 % profile interval | paper's value | lowest cost (at) | wall |",
              "|---|---|---|---|---|"]
    thr = c_min * (1 + 3.84 / (n - 4))
    every = [(c, x) for q in prof.values() for c, x in zip(q["costs"], q["x"])] + \
        [(f["cost"], f["x"]) for f in fits]
    for name, p in prof.items():
        i = GLOBALS4.index(name)
        inner, outer = envelope_interval(i, every, p, thr)
        v, c = _points(name, p, fits)
        k = int(np.argmin(c))
        lines.append(f"| {name} | at least [{inner[0]:.4g}, {inner[1]:.4g}], within "
                     f"({outer[0]:.4g}, {outer[1]:.4g}) | {getattr(PAPER_PARAMETERS, name):.4g} "
                     f"| {c[k]:.6f} ({v[k]:.4g}) | {p['wall_s']:.0f} s |")
    lines += ["", "Profile points (value: E1 + E2; the refitted others):", ""]
    for name, p in prof.items():
        pts = [f"{v:.4g}: {c:.6f} ({', '.join(f'{x:.4g}' for x in xx)})"
               for v, c, xx in zip(p["values"], p["costs"], p["x"])]
        lines.append(f"- {name}: " + "; ".join(pts))
    from vertexpulse.solve import T1Options
    prov = artefacts.provenance(t1=T1Options(), solver="the replay default (IDA rtol 1e-6)",
                                cache=str(out))
    (HERE / "tables_profiles_t1.md").write_text(artefacts.with_footer("\n".join(lines), prov))
    print("\n".join(lines))
    if prof:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, len(prof), figsize=(3.8 * len(prof), 3.4), squeeze=False)
        for ax, (name, p) in zip(axes[0], prof.items()):
            plot_profile(p, fits, c_min, n, name, ax=ax)
        axes[0][0].legend(fontsize=7)
        fig.suptitle("Profiles of E1 + E2 with the accurate model (IDA, T1s), others refitted",
                     fontsize=10)
        fig.tight_layout()
        fig.savefig(HERE / "profiles_t1.png", dpi=110, metadata=artefacts.png_metadata(prov))
        plt.close(fig)


def plot_profile(p, fits, c_min, n, name, ax=None):
    """One global's profile (the fits' points added, stars), the 95 % threshold and the
    paper's value; returns the profile's points."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter
    ax = plt.gca() if ax is None else ax
    i = GLOBALS4.index(name)
    v, c = _points(name, p, fits)
    # points only: the profile jumps where the T1 sets in, and a line would bridge the jump
    (line,) = ax.plot(v, c, "o", ms=4, label="profile points")
    ax.plot([f["x"][i] for f in fits], [f["cost"] for f in fits], "*", ms=9, color="tab:red",
            label="fits")
    thr = c_min * (1 + 3.84 / (n - 4))
    ax.axhline(thr, color="0.5", ls=":", lw=0.8, label="95 % threshold")
    ax.axvline(getattr(PAPER_PARAMETERS, name), color="k", ls="--", lw=0.8,
               label="paper's value")
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(LABELS[name])
    ax.set_ylabel("E1 + E2")
    return line


def _optimum_summary(res):
    return {"x": res.x.tolist(), "cost": res.cost, "n": res.n,
            "ci": res.confidence_intervals().tolist()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(DEFAULT_DATA))
    ap.add_argument("--out", default=str(HERE / "output" / "profiles_t1"))
    ap.add_argument("--params", nargs="*", default=list(GLOBALS4), choices=GLOBALS4)
    ap.add_argument("--max-nfev", type=int, default=8)
    ap.add_argument("--report", action="store_true", help="tables and figure from the cache")
    ap.add_argument("--refit-best", action="store_true",
                    help="the 4-global fit from the lowest profile point (after the profiles)")
    ap.add_argument("--about", choices=("refit", "best"), default="refit",
                    help="profile about the stage-refit optimum (first round) or about the "
                         "refit from the lowest point (second round, after --refit-best)")
    args = ap.parse_args(argv)
    tracked = load_killifish(args.data)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.refit_best:
        refit_from_best(tracked, out, max_nfev=20)
    elif not args.report:
        run_profiles(tracked, args.params, out, args.max_nfev, about=args.about)
    report(tracked, out)


if __name__ == "__main__":
    main()
