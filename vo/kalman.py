"""Kalman filter and Rauch-Tung-Striebel smoother of the step length from VO and tachometer.

Baselines D (causal filter) and E (offline smoother), the estimators an engineer would pick
before any fuzzy rule: a car's speed is smooth at camera rate, the VO step noise is not.

State per step k (step k runs from image k to image k+1): ``x_k = (d_k, v_k)``, the distance
driven up to image k+1 (m) and the step length (m), with a constant-velocity model

    v_k = v_{k-1} + w_k,   d_k = d_{k-1} + v_k,   w_k ~ N(0, q)

and two measurements:

- the VO step in metres (``v_vo_scaled``) where the VO step is valid: ``z_k = v_k + e``,
  ``e ~ N(0, r_vo * m_k)``, with an optional per-step multiplier ``m_k`` (the fuzzy-adaptive
  filter of :mod:`vo.fusion` sets it);
- the tachometer's cumulative distance at image k+1: ``c_k = d_k + u``, ``u ~ N(0, r_tacho)``
  (a pulse counter's quantisation of p metres has variance p^2 / 12; its constant phase at the
  start is absorbed by the diffuse prior on d).

The filter (:func:`filter_steps`) uses steps 0..k for step k, the smoother (``smooth=True``)
the whole recording. The noise variances are tuned on a training part by :func:`tune_noise`,
which maximises the measurements' likelihood; :func:`measurement_nll` evaluates it in closed
form (a banded least-squares problem) rather than by running the filter step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "KalmanState",
    "StepFilter",
    "StepNoise",
    "filter_steps",
    "MeasurementLikelihood",
    "kalman_step",
    "measurement_nll",
    "tune_noise",
]

_DIFFUSE = 1e6
"""Prior variance of the initial distance and step length (m^2): no prior knowledge."""


@dataclass(frozen=True)
class StepNoise:
    """Noise variances of the step-length model (see the module docstring).

    Attributes:
        q: process noise, the variance of the step-length change per step, m^2.
        r_vo: variance of a VO step in metres, m^2.
        r_tacho: variance of the tachometer's cumulative distance, m^2.
    """

    q: float
    r_vo: float
    r_tacho: float

    def as_dict(self) -> dict[str, float]:
        """The three variances by name (for metrics.json)."""
        return {"q": self.q, "r_vo": self.r_vo, "r_tacho": self.r_tacho}


KalmanState = tuple[float, float, float, float, float]
"""``(d, v, P_dd, P_dv, P_vv)``: the state (m, m) and its covariance (m^2) after a step."""

INITIAL_STATE: KalmanState = (0.0, 0.0, _DIFFUSE, 0.0, _DIFFUSE)
"""The diffuse prior before step 0."""


def kalman_step(
    state: KalmanState,
    k: int,
    z_vo: float,
    has_vo: bool,
    tacho_distance_m: float,
    q: float,
    r_vo: float,
    r_tacho: float,
) -> tuple[KalmanState, KalmanState, float]:
    """One step of the filter: predict, then the tachometer and (if any) the VO update.

    The one implementation of the filter's equations: :func:`filter_steps` loops over it and
    :class:`vo.odometer.Odometer` calls it once per image.

    Args:
        state: the state after step k - 1 (:data:`INITIAL_STATE` before step 0).
        k: the step's index (the first steps only set the diffuse prior: no likelihood).
        z_vo: the VO step in metres; used where ``has_vo``.
        has_vo: whether the VO step is a measurement.
        tacho_distance_m: the tachometer's cumulative distance at the end of the step, m.
        q: process noise, m^2.
        r_vo: this step's VO variance, m^2.
        r_tacho: this step's tachometer variance, m^2.

    Returns:
        The predicted state, the filtered state, and the step's negative log-likelihood.
    """
    d, v, p_dd, p_dv, p_vv = state
    # predict: x = F x, P = F P F' + q G G', F = [[1, 1], [0, 1]], G = (1, 1)
    d = d + v
    p_dd, p_dv, p_vv = p_dd + 2.0 * p_dv + p_vv + q, p_dv + p_vv + q, p_vv + q
    predicted = (d, v, p_dd, p_dv, p_vv)
    nll = 0.0
    # tachometer: H = (1, 0)
    s = p_dd + r_tacho
    g_d, g_v = p_dd / s, p_dv / s
    innov = tacho_distance_m - d
    if k > 0:  # the first reading only sets the (diffuse) distance
        nll += 0.5 * (math.log(s) + innov * innov / s)
    d, v = d + g_d * innov, v + g_v * innov
    p_dd, p_dv, p_vv = p_dd - g_d * p_dd, p_dv - g_d * p_dv, p_vv - g_v * p_dv
    if has_vo:  # VO step: H = (0, 1)
        s = p_vv + r_vo
        g_d, g_v = p_dv / s, p_vv / s
        innov = z_vo - v
        if k > 1:  # the first steps only set the (diffuse) step length
            nll += 0.5 * (math.log(s) + innov * innov / s)
        d, v = d + g_d * innov, v + g_v * innov
        p_dd, p_dv, p_vv = p_dd - g_d * p_dv, p_dv - g_d * p_vv, p_vv - g_v * p_vv
    return predicted, (d, v, p_dd, p_dv, p_vv), nll


class StepFilter:
    """The causal filter, one step at a time (the incremental form of :func:`filter_steps`).

    Example:
        >>> f = StepFilter(StepNoise(q=1e-4, r_vo=1e-2, r_tacho=1e-2))
        >>> round(f.step(1.0, True, 1.0), 3), round(f.step(1.0, True, 2.0), 3)
        (1.0, 1.0)
    """

    def __init__(self, noise: StepNoise) -> None:
        if not (noise.q > 0 and noise.r_vo > 0 and noise.r_tacho > 0):
            raise ValueError(f"noise variances must be > 0, got {noise}")
        self.noise = noise
        self.state: KalmanState = INITIAL_STATE
        self.k = 0

    def step(
        self,
        z_vo: float,
        has_vo: bool,
        tacho_distance_m: float,
        *,
        r_vo_scale: float = 1.0,
        r_tacho_scale: float = 1.0,
    ) -> float:
        """Fuse step k; returns its filtered step length, metres (not clamped)."""
        n = self.noise
        ok = bool(has_vo) and math.isfinite(z_vo)
        _, self.state, _ = kalman_step(
            self.state,
            self.k,
            float(z_vo),
            ok,
            float(tacho_distance_m),
            float(n.q),
            n.r_vo * r_vo_scale,
            n.r_tacho * r_tacho_scale,
        )
        self.k += 1
        return self.state[1]


def _check(
    z_vo: np.ndarray, vo_valid: np.ndarray, tacho_distance_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.asarray(z_vo, dtype=np.float64)
    ok = np.asarray(vo_valid, dtype=bool)
    c = np.asarray(tacho_distance_m, dtype=np.float64)
    if z.ndim != 1 or ok.shape != z.shape or c.shape != z.shape:
        raise ValueError(
            f"z_vo, vo_valid and tacho_distance_m need one shape (K,), got "
            f"{z.shape}, {ok.shape}, {c.shape}"
        )
    if not np.all(np.isfinite(c)):
        raise ValueError("tacho_distance_m must be finite")
    ok = ok & np.isfinite(z)
    return z, ok, c


def _scaled(variance: float, scale: np.ndarray | None, k_steps: int, name: str) -> np.ndarray:
    """(K,) per-step variances: `variance` times the multipliers `scale` (None: all 1)."""
    if scale is None:
        return np.full(k_steps, variance)
    m = np.asarray(scale, dtype=np.float64)
    if m.shape != (k_steps,) or not np.all(np.isfinite(m) & (m > 0)):
        raise ValueError(f"{name} must be (K,) finite and > 0")
    return variance * m


def filter_steps(
    z_vo: np.ndarray,
    vo_valid: np.ndarray,
    tacho_distance_m: np.ndarray,
    noise: StepNoise,
    *,
    smooth: bool = False,
    r_vo_scale: np.ndarray | None = None,
    r_tacho_scale: np.ndarray | None = None,
    return_nll: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The step lengths estimated by the Kalman filter, or by its RTS smoother, metres.

    Args:
        z_vo: (K,) VO step lengths in metres (``Signals.v_vo_scaled``).
        vo_valid: (K,) bool, steps whose VO step is a measurement.
        tacho_distance_m: (K,) the tachometer's cumulative distance at the end of each step
            (``np.cumsum(Signals.v_tacho)``), metres.
        noise: the model's variances.
        smooth: False: the causal filter (step k uses steps 0..k); True: the RTS smoother.
        r_vo_scale: (K,) positive multipliers of ``noise.r_vo`` per step (default all 1).
        r_tacho_scale: (K,) positive multipliers of ``noise.r_tacho`` per step (default all 1).
        return_nll: also return each step's negative log-likelihood of its measurements (the
            innovations' Gaussian terms, the constant left out), for tuning.

    Returns:
        (K,) step lengths, metres (not clamped: a stop can give a slightly negative estimate),
        and with ``return_nll`` the (K,) negative log-likelihoods.

    Raises:
        ValueError: On mismatched shapes, non-finite tachometer readings or non-positive
            variances.
    """
    z, ok, c = _check(z_vo, vo_valid, tacho_distance_m)
    if not (noise.q > 0 and noise.r_vo > 0 and noise.r_tacho > 0):
        raise ValueError(f"noise variances must be > 0, got {noise}")
    k_steps = z.shape[0]
    r_vo = _scaled(noise.r_vo, r_vo_scale, k_steps, "r_vo_scale")
    r_t = _scaled(noise.r_tacho, r_tacho_scale, k_steps, "r_tacho_scale")
    q = float(noise.q)
    zs, cs, oks, rs, rts = z.tolist(), c.tolist(), ok.tolist(), r_vo.tolist(), r_t.tolist()
    nll = [0.0] * k_steps
    # filtered and predicted states (python tuples: the loop is scalar)
    xf: list[KalmanState] = []
    xp: list[KalmanState] = []
    state = INITIAL_STATE
    for k in range(k_steps):
        predicted, state, nll[k] = kalman_step(state, k, zs[k], oks[k], cs[k], q, rs[k], rts[k])
        xf.append(state)
        if smooth:
            xp.append(predicted)
    if not smooth:
        v_out = np.array([x[1] for x in xf])
        return (v_out, np.array(nll)) if return_nll else v_out
    s_d, s_v = xf[-1][:2]
    out = [0.0] * k_steps
    out[-1] = s_v
    for k in range(k_steps - 2, -1, -1):
        a_dd, a_dv, a_vv = xf[k][2:]
        b_dd, b_dv, b_vv = xp[k + 1][2:]
        det = b_dd * b_vv - b_dv * b_dv
        # C = Pf F' Pp^-1, with Pf F' = [[a_dd + a_dv, a_dv], [a_dv + a_vv, a_vv]]
        m11, m12, m21, m22 = a_dd + a_dv, a_dv, a_dv + a_vv, a_vv
        i11, i12, i22 = b_vv / det, -b_dv / det, b_dd / det
        e_d, e_v = s_d - xp[k + 1][0], s_v - xp[k + 1][1]
        f_d, f_v = xf[k][:2]
        s_d = f_d + (m11 * i11 + m12 * i12) * e_d + (m11 * i12 + m12 * i22) * e_v
        s_v = f_v + (m21 * i11 + m22 * i12) * e_d + (m21 * i12 + m22 * i22) * e_v
        out[k] = s_v
    v_out = np.array(out)
    return (v_out, np.array(nll)) if return_nll else v_out


class MeasurementLikelihood:
    """The measurements' negative log-likelihood of K fixed steps, as a function of the variances.

    The same quantity as the sum of :func:`filter_steps`'s per-step terms (``return_nll``),
    including its leaving out of the terms the diffuse prior makes meaningless (the first
    tachometer reading, the first two VO steps), but in closed form: one banded Cholesky
    solve instead of a Python loop over the steps. A likelihood fit calls it thousands of
    times, so everything that does not depend on the variances is laid out once here.

    The unknowns are the distances ``u = (d_-2, d_-1, d_0 .. d_K-1)`` (the step length is
    ``v_k = d_k - d_k-1``), so each term of the model is a row of a weighted least-squares
    problem in at most three neighbouring unknowns: the diffuse prior on ``d_-1`` and
    ``v_-1``, the process steps ``w_k = d_k - 2 d_k-1 + d_k-2`` (variance q), the tachometer
    ``c_k - d_k`` and the valid VO steps ``z_k - (d_k - d_k-1)``. The normal matrix ``A`` is
    pentadiagonal, and the Gaussian marginal likelihood of the measurements (the filter's
    prediction-error decomposition, without ``log 2 pi`` per measurement) is

        2 nll = min_u J(u) + log|R| + log|A| + 2 log(diffuse) + K log q,

    with J the weighted sum of squared residuals and R the measurement variances. The
    unknowns are solved for relative to ``(0, 0, c)`` and J is summed from the residuals, so no
    large cumulative distance cancels: against the filter run in exact arithmetic it agrees to
    about 1e-10 (relative) for q in [1e-8, 1e-2], r_vo in [1e-9, 0.1] and r_tacho in
    [1e-7, 1] m^2, where the float filter's covariance update loses up to 1e-6 after the diffuse
    start. Far outside (one variance some 1e14 times another), forming the normal matrix
    rounds the smaller terms away and either form may be off. The terms the filter leaves out
    are the likelihoods of steps 0 and 0..1, less that of 0..1 without its last VO step: three
    tiny problems solved in the same banded system as independent blocks.

    Example:
        >>> z, ok, c = np.full(50, 0.5), np.ones(50, bool), 0.5 * np.arange(1, 51)
        >>> nll = MeasurementLikelihood(z, ok, c)(1e-4, 1e-2, 1e-2)
        >>> bool(np.isclose(nll, filter_steps(z, ok, c, StepNoise(1e-4, 1e-2, 1e-2),
        ...                                   return_nll=True)[1].sum()))
        True
    """

    def __init__(self, z_vo: np.ndarray, vo_valid: np.ndarray, tacho_distance_m: np.ndarray):
        z, ok, c = _check(z_vo, vo_valid, tacho_distance_m)
        self.k_steps = k = z.shape[0]
        self._z, self._ok, self._c = z, ok, c
        # blocks: all K steps (+), step 0 (-), steps 0..1 (-), steps 0..1 without VO 1 (+)
        blocks = [(np.arange(k), ok, 1.0)]
        if k >= 1:
            blocks.append((np.arange(1), ok[:1], -1.0))
        if k >= 2:
            no_vo = ok[:2].copy()
            no_vo[1] = False
            blocks += [(np.arange(2), ok[:2], -1.0), (np.arange(2), no_vo, 1.0)]
        src, ok_cat, d_idx, sign_step, sign_unknown, prior = [], [], [], [], [], []
        offset = 0
        for steps, block_ok, sign in blocks:
            src.append(steps)
            ok_cat.append(block_ok)
            d_idx.append(offset + 2 + np.arange(steps.size))
            sign_step.append(np.full(steps.size, sign))
            sign_unknown.append(np.full(steps.size + 2, sign))
            prior.append((offset, sign))
            offset += steps.size + 2
        n = offset
        self._src = np.concatenate(src)
        self._ok_cat = np.concatenate(ok_cat)
        self._d = dk = np.concatenate(d_idx)
        self._sign_step = np.concatenate(sign_step)
        self._sign_unknown = np.concatenate(sign_unknown)
        self._n_log_q = float(self._sign_step.sum())  # sum of the blocks' K, signed
        centre = np.zeros(n)
        centre[dk] = c[self._src]
        self._e_w = -(centre[dk] - 2.0 * centre[dk - 1] + centre[dk - 2])
        self._e_v = np.where(self._ok_cat, z[self._src] - (centre[dk] - centre[dk - 1]), 0.0)
        # the process rows' pattern in the band and the right-hand side, per unit of 1 / q
        self._proc = np.zeros((3, n))
        self._rhs_w = np.zeros(n)
        for shift, coef in ((2, 1.0), (1, -2.0), (0, 1.0)):
            np.add.at(self._proc[0], dk - shift, coef * coef)
            np.add.at(self._rhs_w, dk - shift, coef * self._e_w)
        np.add.at(self._proc[1], dk - 2, -2.0)
        np.add.at(self._proc[1], dk - 1, -2.0)
        np.add.at(self._proc[2], dk - 2, 1.0)
        # the diffuse prior's rows d_-1 and v_-1 = d_-1 - d_-2 of each block
        self._first = np.array([offset for offset, _ in prior])
        self._sign_block = np.array([sign for _, sign in prior])
        p = 1.0 / _DIFFUSE
        self._prior_band = np.zeros((3, n))
        self._prior_band[0, self._first] += p
        self._prior_band[0, self._first + 1] += 2.0 * p
        self._prior_band[1, self._first] -= p

    def __call__(self, q: float, r_vo: float | np.ndarray, r_tacho: float | np.ndarray) -> float:
        """The negative log-likelihood for process noise q and per-step variances, m^2.

        Args:
            q: process noise, m^2 (> 0).
            r_vo: VO variance, scalar or (K,) per step (> 0 where the VO step is valid).
            r_tacho: tachometer variance, scalar or (K,) per step (> 0).

        Returns:
            The sum over the K steps (0 for K = 0), as :func:`filter_steps` sums it; where the
            normal matrix is not positive definite in floating point, the filter's own sum.
        """
        from scipy.linalg.lapack import dpbtrf, dpbtrs

        if self.k_steps == 0:
            return 0.0
        k = self.k_steps
        r_v = np.broadcast_to(np.asarray(r_vo, dtype=np.float64), (k,))[self._src]
        r_t = np.broadcast_to(np.asarray(r_tacho, dtype=np.float64), (k,))[self._src]
        ok, dk = self._ok_cat, self._d
        iq, p = 1.0 / q, 1.0 / _DIFFUSE
        r_v = np.where(ok, r_v, 1.0)
        w_v = np.where(ok, 1.0 / r_v, 0.0)
        w_t = 1.0 / r_t
        band = iq * self._proc + self._prior_band
        band[0, dk] += w_t + w_v
        band[0, dk - 1] += w_v
        band[1, dk - 1] -= w_v
        rhs = iq * self._rhs_w
        wz = w_v * self._e_v
        rhs[dk] += wz
        rhs[dk - 1] -= wz
        chol, info = dpbtrf(band, lower=1)
        if info != 0:
            return self._filter_sum(q, r_vo, r_tacho)
        u = dpbtrs(chol, rhs[:, None], lower=1)[0][:, 0]
        r_w = self._e_w - (u[dk] - 2.0 * u[dk - 1] + u[dk - 2])
        r_o = self._e_v - (u[dk] - u[dk - 1])
        u_t = u[dk]
        per_step = iq * r_w * r_w + w_v * r_o * r_o + w_t * u_t * u_t + np.log(r_t) + np.log(r_v)
        total = self._sign_step @ per_step + self._sign_unknown @ (2.0 * np.log(chol[0]))
        u_1, u_2 = u[self._first + 1], u[self._first]  # d_-1, d_-2 of each block
        total += p * (self._sign_block @ (u_1 * u_1 + (u_1 - u_2) ** 2))
        nll = 0.5 * (total + self._n_log_q * math.log(q))
        return float(nll) if math.isfinite(nll) else self._filter_sum(q, r_vo, r_tacho)

    def _filter_sum(self, q: float, r_vo: float | np.ndarray, r_tacho: float | np.ndarray) -> float:
        k = self.k_steps
        r_v = np.broadcast_to(np.asarray(r_vo, dtype=np.float64), (k,))
        r_t = np.broadcast_to(np.asarray(r_tacho, dtype=np.float64), (k,))
        _, nll = filter_steps(
            self._z,
            self._ok,
            self._c,
            StepNoise(float(q), 1.0, 1.0),
            r_vo_scale=np.where(self._ok, r_v, 1.0),
            r_tacho_scale=np.array(r_t),
            return_nll=True,
        )
        return float(nll.sum())


def measurement_nll(
    z_vo: np.ndarray,
    vo_valid: np.ndarray,
    tacho_distance_m: np.ndarray,
    noise: StepNoise,
    *,
    r_vo_scale: np.ndarray | None = None,
    r_tacho_scale: np.ndarray | None = None,
) -> float:
    """``filter_steps(..., return_nll=True)``'s per-step terms summed, in closed form.

    One evaluation of :class:`MeasurementLikelihood` (build that once to evaluate many
    variances on the same steps). The sum over steps ``a..b-1``, filtered from step 0, is
    ``measurement_nll`` of the first b steps minus that of the first a.

    Raises:
        ValueError: As :func:`filter_steps`.
    """
    if not (noise.q > 0 and noise.r_vo > 0 and noise.r_tacho > 0):
        raise ValueError(f"noise variances must be > 0, got {noise}")
    like = MeasurementLikelihood(z_vo, vo_valid, tacho_distance_m)
    k = like.k_steps
    r_vo = _scaled(noise.r_vo, r_vo_scale, k, "r_vo_scale")
    r_t = _scaled(noise.r_tacho, r_tacho_scale, k, "r_tacho_scale")
    return like(float(noise.q), r_vo, r_t)


def tune_noise(
    z_vo: np.ndarray,
    vo_valid: np.ndarray,
    tacho_distance_m: np.ndarray,
    *,
    min_r_tacho: float = 0.0,
) -> StepNoise:
    """Maximum-likelihood noise variances of the model on the given steps.

    A coarse log grid picks a start, Nelder-Mead refines (q, r_vo, r_tacho) in log space; the
    objective is the measurements' negative log-likelihood under the filter (its innovations).
    No ground truth is used: a per-step reference such as GPS is itself noisier than the
    estimate, and its time-correlated error pulls an error-minimising tuning toward too smooth
    an estimate. Pass the training part only.

    Args:
        z_vo: (K,) VO steps in metres.
        vo_valid: (K,) bool.
        tacho_distance_m: (K,) cumulative tachometer distance, metres.
        min_r_tacho: lower bound of r_tacho, m^2 (pulse-timed distances are near exact at
            speed, and an unbounded likelihood would trust them absolutely).

    Returns:
        The tuned variances.
    """
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    z, ok, c = _check(z_vo, vo_valid, tacho_distance_m)
    scale = max(float(np.median(z[ok])) if np.any(ok) else 1.0, 1e-3)
    likelihood = MeasurementLikelihood(z, ok, c)

    def nll(log_params: np.ndarray) -> float:
        q, r_vo, r_t = np.exp(np.clip(log_params, -40.0, 20.0))
        return likelihood(float(q), float(r_vo), max(float(r_t), min_r_tacho, 1e-300))

    grid = [
        (math.log(scale**2 * fq), math.log(scale**2 * fr), math.log(ft))
        for fq in (1e-5, 1e-4, 1e-3, 1e-2)
        for fr in (1e-4, 1e-3, 1e-2)
        for ft in (1e-6, 1e-4, 1e-2)
    ]
    # one BLAS thread: the optimiser's vectors are tiny and the banded solves sequential, so
    # more threads only add their synchronisation (ten times the work on a busy machine)
    with threadpool_limits(1, user_api="blas"):
        start = min(grid, key=lambda p: nll(np.array(p)))
        res = minimize(
            nll, np.array(start), method="Nelder-Mead", options={"xatol": 0.02, "maxfev": 300}
        )
    q, r_vo, r_t = np.exp(np.clip(res.x, -40.0, 20.0))
    return StepNoise(float(q), float(r_vo), max(float(r_t), min_r_tacho))
