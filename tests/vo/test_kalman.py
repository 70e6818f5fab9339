from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from vo.kalman import (
    _DIFFUSE,
    MeasurementLikelihood,
    StepNoise,
    filter_steps,
    measurement_nll,
    tune_noise,
)
from vo.metrics import per_step_mae


def _speed_profile(k=400, seed=0):
    """True step lengths (m) of a car that accelerates, cruises, brakes and stops."""
    rng = np.random.default_rng(seed)
    v = 0.3 + 0.1 * np.sin(np.arange(k) / 40.0) + np.cumsum(rng.normal(0, 0.002, k))
    v[150:180] = 0.0
    return np.clip(v, 0.0, None)


def _measurements(v, seed=1, sigma_vo=0.03, pulse=0.248):
    rng = np.random.default_rng(seed)
    z = v + rng.normal(0, sigma_vo, v.shape)
    d = np.cumsum(v)
    counted = np.floor(d / pulse) * pulse
    valid = np.ones(v.shape, dtype=bool)
    valid[50:60] = False
    return z, valid, counted


def _least_squares_smoother(z, valid, c, noise, scale=None):
    """The smoother as the weighted least-squares problem it solves (an independent oracle).

    Unknowns (d_-1, v_-1, v_0 .. v_K-1) with d_k = d_-1 + sum_{j<=k} v_j; residuals: the
    diffuse prior, the process steps v_k - v_k-1 (sd sqrt q), the tachometer c_k - d_k and the
    valid VO steps z_k - v_k.
    """
    k = z.shape[0]
    r_vo = noise.r_vo * (np.ones(k) if scale is None else scale)
    rows, rhs = [], []

    def add(coef, value, sd):
        rows.append(coef / sd)
        rhs.append(value / sd)

    n = k + 2  # d_-1, v_-1, v_0..v_{K-1}
    for i in (0, 1):
        e = np.zeros(n)
        e[i] = 1.0
        add(e, 0.0, np.sqrt(_DIFFUSE))
    for j in range(k):
        e = np.zeros(n)
        e[2 + j] = 1.0
        e[1 + j if j > 0 else 1] -= 1.0
        add(e, 0.0, np.sqrt(noise.q))
    for j in range(k):
        e = np.zeros(n)
        e[0] = 1.0
        e[2 : 3 + j] = 1.0
        add(e, c[j], np.sqrt(noise.r_tacho))
        if valid[j]:
            e = np.zeros(n)
            e[2 + j] = 1.0
            add(e, z[j], np.sqrt(r_vo[j]))
    sol, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return sol[2:]


@pytest.mark.parametrize("with_scale", [False, True])
def test_smoother_equals_its_least_squares_problem(with_scale):
    v = _speed_profile(k=120)
    z, valid, c = _measurements(v)
    noise = StepNoise(q=1e-4, r_vo=1e-3, r_tacho=0.248**2 / 12)
    scale = np.linspace(0.5, 3.0, v.shape[0]) if with_scale else None
    got = filter_steps(z, valid, c, noise, smooth=True, r_vo_scale=scale)
    want = _least_squares_smoother(z, valid, c, noise, scale)
    np.testing.assert_allclose(got, want, atol=1e-7)


def test_filter_is_causal_and_ends_at_the_smoother():
    v = _speed_profile(k=200)
    z, valid, c = _measurements(v)
    noise = StepNoise(q=1e-4, r_vo=1e-3, r_tacho=0.005)
    full = filter_steps(z, valid, c, noise)
    head = filter_steps(z[:120], valid[:120], c[:120], noise)
    np.testing.assert_allclose(full[:120], head, rtol=0, atol=0)  # the future changes nothing
    smoothed = filter_steps(z, valid, c, noise, smooth=True)
    assert smoothed[-1] == pytest.approx(full[-1], abs=1e-12)


def test_likelihood_tuned_filter_and_smoother_beat_the_raw_vo_step():
    v = _speed_profile(k=600)
    z, valid, c = _measurements(v)
    raw = per_step_mae(z[valid], v[valid]).mae_m
    noise = tune_noise(z, valid, c)  # no ground truth used
    # the white VO noise is found (0.03 m, variance 9e-4) within a factor of 2
    assert 4.5e-4 < noise.r_vo < 1.8e-3
    filt = filter_steps(z, valid, c, noise)
    smooth = filter_steps(z, valid, c, noise, smooth=True)
    # VO noise 0.03 m white, speed smooth: filtering removes most of it, smoothing more
    assert per_step_mae(filt, v).mae_m < 0.6 * raw
    assert per_step_mae(smooth, v).mae_m < per_step_mae(filt, v).mae_m


def _exact_filter_nll(z, valid, c, q, r_vo, r_tacho) -> float:
    """The filter's likelihood sum with its states in exact rational arithmetic (an oracle:
    the float filter loses digits in its covariance update after the diffuse start)."""
    d, v, p_dd, p_dv, p_vv = (
        Fraction(0),
        Fraction(0),
        Fraction(_DIFFUSE),
        Fraction(0),
        Fraction(_DIFFUSE),
    )
    q, total = Fraction(q), 0.0
    for k in range(len(z)):
        d = d + v
        p_dd, p_dv, p_vv = p_dd + 2 * p_dv + p_vv + q, p_dv + p_vv + q, p_vv + q
        s, innov = p_dd + Fraction(r_tacho[k]), Fraction(c[k]) - d
        if k > 0:
            total += 0.5 * (math.log(s) + float(innov * innov / s))
        g_d, g_v = p_dd / s, p_dv / s
        d, v = d + g_d * innov, v + g_v * innov
        p_dd, p_dv, p_vv = p_dd - g_d * p_dd, p_dv - g_d * p_dv, p_vv - g_v * p_dv
        if valid[k]:
            s, innov = p_vv + Fraction(r_vo[k]), Fraction(z[k]) - v
            if k > 1:
                total += 0.5 * (math.log(s) + float(innov * innov / s))
            g_d, g_v = p_dv / s, p_vv / s
            d, v = d + g_d * innov, v + g_v * innov
            p_dd, p_dv, p_vv = p_dd - g_d * p_dv, p_dv - g_d * p_vv, p_vv - g_v * p_vv
    return total


@pytest.mark.parametrize("r_tacho", [1e-6, 0.248**2 / 12])
def test_closed_form_likelihood_is_the_filters_sum_to_rounding(r_tacho):
    rng = np.random.default_rng(2)
    v = _speed_profile(k=25)
    z, valid, c = _measurements(v)
    valid[[1, 7, 8]] = False
    r_vo = 1e-4 * np.exp(rng.normal(0, 1, 25))
    r_t = r_tacho * np.exp(rng.normal(0, 1, 25))
    exact = _exact_filter_nll(z, valid, c, 1e-5, r_vo, r_t)
    got = MeasurementLikelihood(z, valid, c)(1e-5, r_vo, r_t)
    assert got == pytest.approx(exact, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("k", [0, 1, 2, 3, 300])
def test_closed_form_likelihood_matches_the_filter_on_every_prefix(k):
    v = _speed_profile(k=max(k, 1))[:k]
    z, valid, c = _measurements(v)
    if k > 1:
        valid[1] = False  # the skipped first VO steps include an invalid one
    noise = StepNoise(q=1e-4, r_vo=1e-3, r_tacho=0.005)
    scale = np.linspace(0.5, 3.0, k)
    per_step = filter_steps(z, valid, c, noise, r_vo_scale=scale, return_nll=True)[1]
    got = measurement_nll(z, valid, c, noise, r_vo_scale=scale)
    # abs: the float filter's own rounding after its diffuse start (about 1e-9 here)
    assert got == pytest.approx(per_step.sum(), rel=1e-9, abs=1e-7)
    if k == 300:  # a block of steps is the difference of two prefixes
        head = measurement_nll(z[:200], valid[:200], c[:200], noise, r_vo_scale=scale[:200])
        assert got - head == pytest.approx(per_step[200:].sum(), rel=1e-9)


def test_bad_inputs_are_refused():
    z = np.ones(5)
    with pytest.raises(ValueError, match="one shape"):
        filter_steps(z, np.ones(4, bool), np.ones(5), StepNoise(1, 1, 1))
    with pytest.raises(ValueError, match="> 0"):
        filter_steps(z, np.ones(5, bool), np.ones(5), StepNoise(0, 1, 1))
    with pytest.raises(ValueError, match="r_vo_scale"):
        filter_steps(z, np.ones(5, bool), np.ones(5), StepNoise(1, 1, 1), r_vo_scale=-z)
    with pytest.raises(ValueError, match="> 0"):
        measurement_nll(z, np.ones(5, bool), np.ones(5), StepNoise(1, 0, 1))
