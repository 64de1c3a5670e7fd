"""Relaxation-time fits of many series: one curve_fit each against the batched fit (issue 13).

    python benchmarks/bench_fits.py [--series 4000] [--reference 300]

What :func:`vertexpulse.paper.responses.summarise` does for every target of a p-j sweep (25 600
series per full sweep): fit ``x_inf (1 - exp(-t / tau))`` to R(t) or Q(t) over the 51 output
times of the window. The series here are synthetic and sweep-like: saturating exponentials with
tau log-uniform from 0.05 to 5 (the window is 5) and amplitudes of either sign, log-uniform from
0.005 to 0.5, with relative noise of 1 % (a quarter of them 10 %, where tau is often not
identified), and 2 % linear drifts (tau far beyond the window: rejected). Prints the cost per
series of :func:`vertexpulse.analysis.exponential_fit` (``curve_fit``, on the first
``--reference`` series) and of :func:`vertexpulse.analysis.exponential_fits` (all of them, best
of 3), and how far the two agree on the reference series: accepted/rejected the same, the
largest relative difference of the accepted taus.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vertexpulse.analysis import exponential_fit, exponential_fits


def series(n: int, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Times (51,) over a window of 5 and ``n`` sweep-like series (n, 51)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 5.0, 51)
    tau = np.exp(rng.uniform(np.log(0.05), np.log(5.0), n))
    amp = rng.choice([-1.0, 1.0], n) * np.exp(rng.uniform(np.log(0.005), np.log(0.5), n))
    noise = np.where(rng.random(n) < 0.25, 0.1, 0.01)
    x = amp[:, None] * (1 - np.exp(-t / tau[:, None]))
    x += noise[:, None] * np.abs(amp)[:, None] * rng.standard_normal(x.shape)
    drift = rng.random(n) < 0.02
    x[drift] = (amp[drift, None] * 0.02) * t
    return t, x


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--series", type=int, default=4000)
    ap.add_argument("--reference", type=int, default=300)
    args = ap.parse_args(argv)
    t, x = series(args.series)
    m = min(args.reference, len(x))
    t0 = time.perf_counter()
    one = [exponential_fit(t, row, fit_offset=False) for row in x[:m]]
    per_one = (time.perf_counter() - t0) / m
    exponential_fits(t, x[:10], fit_offset=False)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        many = exponential_fits(t, x, fit_offset=False)
        best = min(best, time.perf_counter() - t0)
    ok = np.array([f["success"] for f in one])
    same = bool(np.array_equal(ok, many["success"][:m]))
    tau = np.array([f["tau"] for f in one])[ok]
    diff = float(np.max(np.abs(many["tau"][:m][ok] - tau) / tau)) if ok.any() else 0.0
    print(f"{len(x)} series of {t.size} points: exponential_fit (curve_fit) {1e3 * per_one:.2f} ms "
          f"a series (first {m}); exponential_fits {1e6 * best / len(x):.0f} us a series "
          f"({best:.2f} s, best of 3), {per_one * len(x) / best:.0f}x; on the first {m}: "
          f"{int(ok.sum())} accepted, the same ones: {same}; tau within {diff:.1e} relative")


if __name__ == "__main__":
    main()
