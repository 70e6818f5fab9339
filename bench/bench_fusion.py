"""`python -m bench.bench_fusion`: the cost of the fuzzy-Kalman fit and of its likelihood.

The fit (`vo.fusion.FuzzyKalman.fit`: a Nelder-Mead tuning of the base variances, then one
L-BFGS-B fit of the rules' constants per ridge, with finite-difference gradients) evaluates the
measurements' likelihood some two thousand times. On a generated car drive of the default
length (2000 frames at 15 Hz, 70 % training steps, VO noise, quantised wheel steps, random pose
inliers), the table gives, in CPU time of this process:

- one likelihood evaluation over the fit's 1174 fitting steps: the closed form
  (`vo.kalman.MeasurementLikelihood`, one banded Cholesky solve) and the filter's step-by-step
  sum (`vo.kalman.filter_steps(..., return_nll=True)`), and their ratio;
- the whole fit (its second call: the first imports torch), with the wall time and the
  machine's 1-minute load beside it.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from vo.fusion import FuzzyKalman
from vo.kalman import MeasurementLikelihood, StepNoise, filter_steps
from vo.signals import Signals, compute_signals

FRAMES = 2000
FPS = 15.0
TRAIN_STEPS = 1399
"""The pipeline's training part of the 1999 steps (`fusion.train_fraction` 0.7)."""


def _signals(seed: int = 0) -> Signals:
    """Signals of a generated car drive: speed changes, a stop, turns; noisy VO at scale 1/2."""
    rng = np.random.default_rng(seed)
    n = FRAMES
    speed = np.clip(4.4 + np.cumsum(rng.normal(0, 0.1, n - 1)), 1.0, 8.0)
    speed[n // 3 : n // 3 + n // 15] = 0.0
    heading = np.cumsum(rng.normal(0, 0.02, n - 1))
    steps = speed / FPS
    xz = np.vstack(
        [[0.0, 0.0], np.cumsum(steps[:, None] * np.c_[np.cos(heading), np.sin(heading)], 0)]
    )
    vo = xz / 2.0 + rng.normal(0, 0.003, xz.shape)
    counted = np.diff(np.floor(np.concatenate([[0.0], np.cumsum(steps)]) / 0.248) * 0.248)
    return compute_signals(
        vo,
        np.arange(n) / FPS,
        v_tacho_m=counted,
        scale_window_steps=31,
        vo_inliers=rng.integers(50, 400, n),
    )


def _cpu_us(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(3):
        c0 = time.process_time()
        for _ in range(repeats):
            fn()
        best = min(best, (time.process_time() - c0) / repeats)
    return 1e6 * best


def main() -> int:
    sig = _signals()
    FuzzyKalman.fit(sig, TRAIN_STEPS, smooth=True)  # not timed: the first call's imports
    c0, w0 = time.process_time(), time.perf_counter()
    _, report = FuzzyKalman.fit(sig, TRAIN_STEPS, smooth=True)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    k = report["n_fit"]
    z, ok = np.asarray(sig.v_vo_scaled)[:k], sig.valid_mask[:k]
    c = np.cumsum(sig.v_tacho)[:k]
    rng = np.random.default_rng(1)
    r_vo = 1e-4 * np.exp(rng.normal(0, 1, k))
    r_t = 5e-3 * np.exp(rng.normal(0, 1, k))
    closed = MeasurementLikelihood(z, ok, c)
    noise = StepNoise(1e-4, 1.0, 1.0)
    fast = _cpu_us(lambda: closed(1e-4, r_vo, r_t), 200)
    slow = _cpu_us(
        lambda: filter_steps(z, ok, c, noise, r_vo_scale=r_vo, r_tacho_scale=r_t, return_nll=True),
        20,
    )
    print(f"{'likelihood, ' + str(k) + ' steps':<34} {'CPU us':>10}")
    print(f"{'closed form (banded Cholesky)':<34} {fast:>10.0f}")
    print(f"{'filter, step by step':<34} {slow:>10.0f}")
    print(f"{'ratio closed / step by step':<34} {fast / slow:>10.3f}")
    print(
        f"\nFuzzyKalman.fit, {TRAIN_STEPS} training steps, ridges (0.3, 3, 30): "
        f"{cpu:.2f} s CPU, {wall:.2f} s wall (load {os.getloadavg()[0]:.1f}, "
        f"{os.cpu_count()} cores); ridge kept {report['ridge']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
