"""Gradients of a fit: forward differences against forward sensitivities, side by side in one run.

    python benchmarks/bench_gradients.py [--data DIR] [--workers 2]

For one Jacobian of the fit residuals (``vertexpulse.tracking.fit``) at the starting parameters:

- ``fd serial``: ``k`` replays with one parameter stepped each (the residual at ``x`` is known
  from the optimiser's last step), one after the other;
- ``fd dask``: the same ``k`` replays on ``--workers`` local dask workers (what ``fit`` does with
  a client; worker start-up excluded, the tracked tissue shipped with every task);
- ``sensitivity``: one IDA integration of the replay and its ``k`` forward sensitivities through
  the exact Jacobian (``vertexpulse.tracking.sensitivity``);

with the largest relative difference of each Jacobian column from a central-difference reference
(step 1e-4 relative; itself only as good as the replays' smoothness). Scenes: synthetic tracks
(48-cell cap, 3 h) with k = 1, 3, 6 globals, and, when the killifish data are present, k = 4
(K_A l0^2, K_P, nu_A, m_A) at the paper's final set with the passive vertices free, and at our
fitted set (studies/killifish_fit) with every inner vertex free. (At the paper's set with inner
vertices free the replay collapses an edge at 7.13 h; the augmented integration then grinds at
the collapse until IDA's step limit: measured 442 s with a limit of 100 000 steps.) Nothing is
asserted; ratios are of times from this run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vertexpulse.paper import FitProblem, evaluate_residuals
from vertexpulse.paper import PAPER_FIRST_STAGE, PAPER_PARAMETERS, synthetic_tracks
from vertexpulse.paper import sensitivity_jacobian

GLOBALS6 = ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P")


def _steps(x):
    return 1e-3 * np.maximum(np.abs(x), 1e-2)


def measure(prob, client, label):
    x = prob.x0()
    k = len(x)
    h = _steps(x)
    r0 = prob.residuals(x)
    xs = [x + h[j] * np.eye(k)[j] for j in range(k)]
    t = time.perf_counter()
    cols = [prob.residuals(xj) for xj in xs]
    t_serial = time.perf_counter() - t
    J_fd = np.stack([(c - r0) / h[j] for j, c in enumerate(cols)], axis=1)
    t = time.perf_counter()
    futs = client.map(evaluate_residuals, [prob] * k, xs, pure=False)
    client.gather(futs)
    t_dask = time.perf_counter() - t
    t = time.perf_counter()
    _, J_s, info = sensitivity_jacobian(prob, x)
    t_sens = time.perf_counter() - t
    ref = np.empty_like(J_fd)
    for j in range(k):
        hc = 1e-4 * max(abs(x[j]), 1e-2)
        ref[:, j] = (prob.residuals(x + hc * np.eye(k)[j])
                     - prob.residuals(x - hc * np.eye(k)[j])) / (2 * hc)
    scale = np.abs(ref).max(axis=0)
    e_fd = float(np.max(np.abs(J_fd - ref).max(axis=0) / scale))
    e_s = float(np.max(np.abs(J_s - ref).max(axis=0) / scale))
    print(f"{label:34s} k={k}  fd serial {t_serial:6.2f} s  fd dask {t_dask:6.2f} s  "
          f"sensitivity {t_sens:6.2f} s  | sens/fd-serial {t_sens / t_serial:4.2f}  "
          f"sens/fd-dask {t_sens / t_dask:4.2f}  | column error fd {e_fd:.1e}, sens {e_s:.1e}"
          f"  ({info['status']})", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared" / "data" / "killifish")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from vertexpulse.app import open_client

    synth = synthetic_tracks(PAPER_FIRST_STAGE, t_final=3.0, noise=0.005, seed=2)
    with open_client(args.workers) as client:
        client.run(lambda: None)
        for names in (("K_P",), ("K_P", "nu_A", "m_A"), GLOBALS6):
            measure(FitProblem(synth, PAPER_FIRST_STAGE, global_names=names, t_final=3.0),
                    client, "synthetic 48 cells, 3 h")
        if args.data.is_dir():
            from vertexpulse.paper import load_killifish

            from dataclasses import replace

            tracked = load_killifish(args.data)
            names = ("K_A_l0sq", "K_P", "nu_A", "m_A")
            measure(FitProblem(tracked, PAPER_PARAMETERS, global_names=names, free="passive"),
                    client, "killifish, passive, paper's set")
            ours = replace(PAPER_PARAMETERS, K_A_l0sq=8.92, K_P=15.88, nu_A=1.068, m_A=0.0534)
            measure(FitProblem(tracked, ours, global_names=names), client,
                    "killifish, inner, our fitted set")
        else:
            print(f"(no killifish data at {args.data}: synthetic only)")


if __name__ == "__main__":
    main()
