"""Twin experiment against noise level (issue 14, item 6c): how well the four globals of the
real killifish fit are recovered from synthetic tracks as the measurement noise grows, and the
noise at which each parameter's rms relative error reaches 5 %.

    python studies/twin_noise/run.py [--quick] [--seeds N] [--out DIR]

Truth: the paper's final set ``PAPER_PARAMETERS`` (K_A l0^2 6.25, K_P 4.82, nu_A 3.20 /h,
m_A 0.05 /h, nu_P = m_P = J = 0): the real four-global fit (``studies/killifish_fit``, stage
``global``) frees K_A_l0sq, K_P, nu_A, m_A and holds nu_P = m_P = 0, so this truth holds the
two other globals at exactly the values the real fit holds them at.

Tracks: ``synthetic_tracks(PAPER_PARAMETERS, t_final=3.0, seed=1)`` noise-free (the cap of
the fast twin in ``tests/test_fit.py``: 45 cells, 20 inner and scored, 3 perimeter pulses,
frames every 0.2 h over 0..3 h). Noise realisation ``s`` draws ``z_A, z_P ~ N(0, 1)`` (shape
frames x cells, generator seed ``1000 + s``) once, and the measured areas and perimeters at
area noise ``sigma`` are ``A (1 + sigma z_A)``, ``P (1 + sigma/2 z_P)`` (the killifish data
scatter ~2.4 % in area, ~1.1 % in perimeter). The same draws are scaled to every level
(common random numbers), so the cap, the pulses and the noise pattern are fixed and only the
amplitude changes along a realisation; ``synthetic_tracks``'s own ``noise`` argument would
redraw the cap and the pulses with the seed.

Each fit: ``FitProblem(tracks, start, global_names=NAMES, t_final=3.0)``, ``fit(max_nfev=50)``
from the truth times (1.35, 0.65, 1.35, 0.65). Per-fit results (JSON) and evaluation caches
go to ``--out`` (default ``studies/twin_noise/output/``, git-ignored), so a rerun resumes;
``tables.md``, ``recovery.png`` and ``results.json`` (every fit record, the per-level table and
the 5 % crossings: synthetic tracks only, no killifish data) are written next to this script
(``--quick``: a tiny run into ``--out``/quick, nothing written here).

T1 transitions: on, at the package defaults (``FitProblem`` replays with ``T1Options()``), in
the synthetic tracks and in every fit's replays.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from vertexpulse.io import atomic_path
from vertexpulse.paper import PAPER_PARAMETERS, REPLAY_OPTIONS, FitProblem, fit, \
    synthetic_tracks
from vertexpulse.solve import T1Options

from vertexpulse.io import artefacts

HERE = Path(__file__).resolve().parent
#: The globals of the real four-parameter fit.
NAMES = ("K_A_l0sq", "K_P", "nu_A", "m_A")
#: Truth (module docstring for why the final set).
TRUTH_SET = PAPER_PARAMETERS
#: Start: the truth times these factors.
START_FACTORS = (1.35, 0.65, 1.35, 0.65)
#: Relative area noise levels; the perimeter noise is PERIMETER_RATIO times it.
LEVELS = (0.0, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08)
PERIMETER_RATIO = 0.5
#: The killifish data's relative scatter in area (studies/killifish_fit).
DATA_NOISE = 0.024
TARGET = 0.05
T_FINAL = 3.0
TRACK_SEED = 1
NOISE_SEED0 = 1000
MAX_NFEV = 50
#: Above this area noise, ``--high-seeds`` realisations per level (the scan's time budget).
HIGH_LEVEL = 0.02


def truth_vector(names=NAMES, params=TRUTH_SET) -> np.ndarray:
    """Truth of ``names``, shape (k,)."""
    return np.array([getattr(params, n) for n in names], dtype=float)


def start_parameters(params=TRUTH_SET, names=NAMES, factors=START_FACTORS):
    """``params`` with ``names`` multiplied by ``factors``."""
    return dataclasses.replace(params, **{n: float(getattr(params, n) * f)
                                          for n, f in zip(names, factors)})


def noise_draws(shape, realisation: int) -> tuple[np.ndarray, np.ndarray]:
    """Standard normal draws ``(z_A, z_P)``, each of ``shape`` (frames, cells), of one
    realisation (generator seed ``NOISE_SEED0 + realisation``)."""
    rng = np.random.default_rng(NOISE_SEED0 + int(realisation))
    return rng.standard_normal(shape), rng.standard_normal(shape)


def noisy_tracks(clean, level: float, realisation: int, ratio: float = PERIMETER_RATIO):
    """``clean`` (a noise-free TrackedTissue) with areas ``A (1 + level z_A)`` and perimeters
    ``P (1 + ratio level z_P)``; arrays of shape (frames, cells), other fields shared."""
    za, zp = noise_draws(clean.areas.shape, realisation)
    return dataclasses.replace(clean, areas=clean.areas * (1.0 + level * za),
                               perimeters=clean.perimeters * (1.0 + ratio * level * zp))


def fit_record(tracked, level: float, realisation: int, *, cache=None, t_final=T_FINAL,
               max_nfev=MAX_NFEV) -> dict:
    """Fit ``NAMES`` to ``tracked`` from the perturbed start; a JSON-able dict with the fitted
    vector ``x`` (k,), relative errors ``rel`` (k,), Jacobian standard errors ``se`` (k,,
    relative to the truth), 95 % intervals ``ci`` (k, 2), whether each holds the truth
    ``covered`` (k,), cost, replays, success and wall time. A fit that raises gives
    ``failed = True`` and the message."""
    truth = truth_vector()
    prob = FitProblem(tracked, start_parameters(), global_names=NAMES, t_final=t_final)
    t0 = time.perf_counter()
    rec = {"level": level, "realisation": realisation, "names": list(NAMES),
           "truth": truth.tolist()}
    try:
        res = fit(prob, cache=cache, max_nfev=max_nfev)
    except Exception as exc:  # noqa: BLE001 - a failed fit is a result of the study
        rec.update(failed=True, success=False, message=f"{type(exc).__name__}: {exc}",
                   wall_s=time.perf_counter() - t0)
        return rec
    ci = res.confidence_intervals(0.95)
    se = np.sqrt(np.clip(np.diag(res.covariance()), 0, None))
    lo, hi = prob.bounds_arrays()
    rec.update(failed=False, success=bool(res.success), message=res.message,
               x=res.x.tolist(), x0=res.x0.tolist(), rel=((res.x - truth) / truth).tolist(),
               se=(se / truth).tolist(), ci=ci.tolist(),
               covered=((ci[:, 0] <= truth) & (truth <= ci[:, 1])).tolist(),
               at_bound=bool(np.any(np.isclose(res.x, lo) | np.isclose(res.x, hi))),
               cost=res.cost, cost0=res.cost0, cost_truth=float(prob.residuals(truth) @
                                                                 prob.residuals(truth)),
               n_evaluations=res.n_evaluations, n=res.n,
               wall_s=time.perf_counter() - t0)
    return rec


def summarise(records, levels=LEVELS, names=NAMES) -> dict:
    """Per-level statistics over realisations.

    Returns
    -------
    dict
        ``levels`` (L,), ``names``, and arrays of shape (L, k): ``rms`` and ``max`` of the
        relative error, ``median_se`` (Jacobian standard error relative to the truth),
        ``coverage`` (fraction of 95 % intervals holding the truth), ``rms_z`` (rms of
        error / standard error); of shape (L,): ``n_fits``, ``n_failed``, ``n_converged``,
        ``n_at_bound``, ``n_near_zero`` (a global fitted below 1 % of its truth),
        ``mean_evals``, ``cost_ratio`` (median cost / cost at the truth).
    """
    L, k = len(levels), len(names)
    out = {"levels": np.asarray(levels, float), "names": list(names)}
    for key in ("rms", "max", "median_se", "coverage", "rms_z"):
        out[key] = np.full((L, k), np.nan)
    for key in ("n_fits", "n_failed", "n_converged", "n_at_bound", "n_near_zero", "mean_evals",
                "cost_ratio"):
        out[key] = np.full(L, np.nan)
    for i, lev in enumerate(levels):
        rs = [r for r in records if np.isclose(r["level"], lev)]
        ok = [r for r in rs if not r["failed"]]
        out["n_fits"][i] = len(rs)
        out["n_failed"][i] = len(rs) - len(ok)
        out["n_converged"][i] = sum(r["success"] for r in ok)
        out["n_at_bound"][i] = sum(r["at_bound"] for r in ok)
        out["n_near_zero"][i] = sum(bool(np.any(np.array(r["rel"]) < -0.99)) for r in ok)
        if not ok:
            continue
        rel = np.array([r["rel"] for r in ok])
        se = np.array([r["se"] for r in ok])
        out["rms"][i] = np.sqrt(np.mean(rel ** 2, axis=0))
        out["max"][i] = np.max(np.abs(rel), axis=0)
        out["median_se"][i] = np.median(se, axis=0)
        out["coverage"][i] = np.mean([r["covered"] for r in ok], axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            out["rms_z"][i] = np.sqrt(np.mean((rel / se) ** 2, axis=0))
        out["mean_evals"][i] = np.mean([r["n_evaluations"] for r in ok])
        out["cost_ratio"][i] = np.median([r["cost"] / r["cost_truth"] if r["cost_truth"] > 0
                                          else np.nan for r in ok])
    return out


def crossing(levels, rms, target=TARGET) -> tuple[float, str]:
    """Noise level at which ``rms`` (L,) first reaches ``target``, log-log interpolated between
    the two nonzero levels around it; ``(level, how)`` with ``how`` "interpolated",
    "extrapolated" (already above at the lowest nonzero level: rms taken proportional to the
    noise from there) or "not reached" (NaN)."""
    lv, r = np.asarray(levels, float), np.asarray(rms, float)
    keep = (lv > 0) & np.isfinite(r) & (r > 0)
    lv, r = lv[keep], r[keep]
    if len(lv) == 0:
        return float("nan"), "not reached"
    if r[0] >= target:
        return float(lv[0] * target / r[0]), "extrapolated"
    for j in range(1, len(lv)):
        if r[j] >= target:
            a = (np.log(target) - np.log(r[j - 1])) / (np.log(r[j]) - np.log(r[j - 1]))
            return float(np.exp(np.log(lv[j - 1]) + a * (np.log(lv[j]) - np.log(lv[j - 1])))), \
                "interpolated"
    return float("nan"), "not reached"


def plot_recovery(table, ax=None, data_noise=DATA_NOISE, target=TARGET):
    """rms relative error of each global against the area noise (log-log), the 5 % line and
    the data's noise marked; noise-free level left out (log axis). Returns the list of
    artists (one line per parameter, then the two reference lines)."""
    import matplotlib.pyplot as plt
    if ax is None:
        ax = plt.figure(figsize=(6.0, 4.5)).add_subplot()
    lv = np.asarray(table["levels"])
    keep = lv > 0
    artists = []
    for j, name in enumerate(table["names"]):
        artists += ax.loglog(100 * lv[keep], 100 * np.asarray(table["rms"])[keep, j], "o-",
                             ms=4, label=name)
    artists.append(ax.axhline(100 * target, color="k", ls="--", lw=1, label="5 %"))
    artists.append(ax.axvline(100 * data_noise, color="grey", ls=":", lw=1.5,
                              label=f"killifish scatter ({100 * data_noise:.1f} % area)"))
    from matplotlib.ticker import NullFormatter
    ax.set_xticks(100 * lv[keep], [f"{v:g}" for v in 100 * lv[keep]])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("area noise [%] (perimeter noise half of it)")
    ax.set_ylabel("rms relative error over realisations [%]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return artists


# ---------------------------------------------------------------------- I/O and driver
def _fmt(v, spec=".2f"):
    return "—" if not np.isfinite(v) else format(v, spec)


def tables_markdown(table, records, crossings, meta) -> str:
    """Markdown of every number the README quotes."""
    names = table["names"]
    lines = ["# Twin experiment against noise: tables", "",
             f"Written by `python studies/twin_noise/run.py` ({meta['n_fits']} fits, "
             f"{meta['compute_s']:.0f} s of fitting on one core, truth `PAPER_PARAMETERS`, "
             f"globals {', '.join(names)}, start x {START_FACTORS}, t_final {meta['t_final']} h, "
             f"{meta['n_cells']} cells / {meta['n_inner']} scored, {meta['n_frames']} frames, "
             f"noise realisations per nonzero level: {meta['n_seeds']}).", "",
             "Relative errors are (fit - truth) / truth; standard errors are the Jacobian ones "
             "(`FitResult.covariance`) relative to the truth; coverage is the fraction of 95 % "
             "Jacobian intervals holding the truth; rms z is the rms of error / standard error "
             "(1 for calibrated intervals).", ""]
    for title, key, spec, scale in (("rms relative error [%]", "rms", ".2f", 100),
                                    ("max |relative error| [%]", "max", ".2f", 100),
                                    ("median Jacobian standard error [%]", "median_se", ".2f",
                                     100),
                                    ("coverage of the 95 % intervals", "coverage", ".2f", 1),
                                    ("rms of error / standard error", "rms_z", ".2f", 1)):
        lines += [f"## {title}", "", "| area noise [%] | " + " | ".join(names) + " |",
                  "|---:|" + "---:|" * len(names)]
        for i, lev in enumerate(table["levels"]):
            lines.append(f"| {100 * lev:g} | " + " | ".join(
                _fmt(scale * table[key][i, j], ".2e" if lev == 0 and key in ("rms", "max",
                                                                             "median_se")
                     else spec) for j in range(len(names))) + " |")
        lines.append("")
    lines += ["## fits per level", "",
              "| area noise [%] | fits | failed | converged | at a bound | a global < 1 % of "
              "truth | mean replays | median cost / cost at truth |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for i, lev in enumerate(table["levels"]):
        lines.append(f"| {100 * lev:g} | {table['n_fits'][i]:.0f} | {table['n_failed'][i]:.0f} | "
                     f"{table['n_converged'][i]:.0f} | {table['n_at_bound'][i]:.0f} | "
                     f"{table['n_near_zero'][i]:.0f} | "
                     f"{_fmt(table['mean_evals'][i], '.1f')} | "
                     f"{_fmt(table['cost_ratio'][i], '.4f')} |")
    lines += ["", "## noise at which the rms relative error reaches 5 %", "",
              "| parameter | area noise [%] | how | noise at which the median standard error "
              "reaches 5 % [%] | rms error at 2 % area noise [%] | rms error / noise, mean over "
              "0.25-2 % |", "|---|---:|---|---:|---:|---:|"]
    lv = np.asarray(table["levels"])
    i2 = int(np.argmin(np.abs(lv - 0.02)))
    small = (lv > 0) & (lv <= 0.02)
    for j, name in enumerate(names):
        lev, how = crossings[name]
        slope = np.mean(table["rms"][small, j] / lv[small])
        lev_se, how_se = crossing(lv, table["median_se"][:, j])
        se_txt = _fmt(100 * lev_se) + (" (extrapolated)" if how_se == "extrapolated" else "")
        lines.append(f"| {name} | {_fmt(100 * lev)} | {how} | {se_txt} | "
                     f"{_fmt(100 * table['rms'][i2, j])} "
                     f"| {_fmt(slope)} |")
    lines += ["", "## every fit", "",
              "| area noise [%] | realisation | " + " | ".join(f"err {n} [%]" for n in names)
              + " | " + " | ".join(f"se {n} [%]" for n in names)
              + " | replays | converged | wall [s] |",
              "|---:|---:|" + "---:|" * (2 * len(names) + 3)]
    for r in sorted(records, key=lambda r: (r["level"], r["realisation"])):
        if r["failed"]:
            lines.append(f"| {100 * r['level']:g} | {r['realisation']} | failed: "
                         f"{r['message'][:80]} |")
            continue
        lines.append(f"| {100 * r['level']:g} | {r['realisation']} | "
                     + " | ".join(f"{100 * v:+.3g}" for v in r["rel"]) + " | "
                     + " | ".join(f"{100 * v:.3g}" for v in r["se"])
                     + f" | {r['n_evaluations']} | {'yes' if r['success'] else 'no'} | "
                     f"{r['wall_s']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="two levels (0, 1 %%), one realisation, 0..2 h, into OUT/quick")
    ap.add_argument("--seeds", type=int, default=6, help="noise realisations per level")
    ap.add_argument("--high-seeds", type=int, default=4,
                    help="realisations per level above 2 %% (slower fits, far above 5 %% error)")
    ap.add_argument("--out", type=Path, default=HERE / "output")
    args = ap.parse_args(argv)
    levels, seeds, t_final, out = LEVELS, args.seeds, T_FINAL, args.out
    if args.quick:
        levels, seeds, t_final, out = (0.0, 0.01), 1, 2.0, args.out / "quick"
    out.mkdir(parents=True, exist_ok=True)
    clean = synthetic_tracks(TRUTH_SET, t_final=t_final, seed=TRACK_SEED)
    records = []
    for lev in levels:
        n_real = 1 if lev == 0 else (seeds if lev <= HIGH_LEVEL else min(seeds, args.high_seeds))
        for s in range(n_real):
            path = out / f"fit_{100 * lev:g}pct_s{s}.json"
            if path.exists():
                rec = json.loads(path.read_text())
            else:
                rec = fit_record(noisy_tracks(clean, lev, s), lev, s,
                                 cache=out / f"evals_{100 * lev:g}pct_s{s}.npz", t_final=t_final)
                with atomic_path(path) as tmp:       # a killed run leaves no half-written fit
                    Path(tmp).write_text(json.dumps(rec, indent=1))
            records.append(rec)
            tag = "failed" if rec["failed"] else " ".join(f"{100 * v:+.2f}" for v in rec["rel"])
            print(f"noise {100 * lev:5g} % s{s}: rel err [%] {tag}  ({rec['wall_s']:.1f} s)",
                  flush=True)
    table = summarise(records, levels)
    crossings = {n: crossing(levels, table["rms"][:, j]) for j, n in enumerate(NAMES)}
    meta = {"n_fits": len(records), "compute_s": sum(r["wall_s"] for r in records),
            "t_final": t_final, "n_cells": clean.n_cells, "n_inner": len(clean.inner_cells),
            "n_frames": clean.n_frames,
            "n_seeds": f"{seeds} up to {100 * HIGH_LEVEL:g} % area noise, "
                       f"{min(seeds, args.high_seeds)} above"}
    md = tables_markdown(table, records, crossings, meta)
    dest = out if args.quick else HERE
    prov = artefacts.provenance(t1=T1Options(), solver=REPLAY_OPTIONS,
                                fit=f"least squares, max_nfev {MAX_NFEV}", truth=str(TRUTH_SET),
                                cache=str(out))
    plain = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in table.items()}
    (dest / "results.json").write_text(json.dumps(artefacts.with_provenance(
        {"meta": meta, "table": plain, "crossings": crossings, "records": records}, prov),
        indent=1, default=float))
    (dest / "tables.md").write_text(artefacts.with_footer(md, prov))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    plot_recovery(table, ax=ax)
    ax.set_title("twin experiment: recovery of the 4 globals against noise")
    fig.tight_layout()
    fig.savefig(dest / "recovery.png", dpi=120, metadata=artefacts.png_metadata(prov))
    for n, (lev, how) in crossings.items():
        print(f"5 % reached by {n} at area noise {100 * lev:.2f} % ({how})")
    print(f"{meta['n_fits']} fits, {meta['compute_s']:.0f} s of fitting")


if __name__ == "__main__":
    main()
