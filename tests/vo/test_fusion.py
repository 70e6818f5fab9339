from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.vo.helpers import polyline_from_steps
from vo.fusion import (
    AnfisBounds,
    FusionError,
    FusionMethod,
    FuzzyKalman,
    anfis_steps,
    fuse,
    mapping_scales,
    scale_compensation,
)
from vo.route import recover_route
from vo.sensors.wheel import counted_distance, pulse_spacing_m, simulate_tachometer
from vo.signals import compute_signals, vo_steps


def _drive(n=600, seed=0, dt=1 / 15):
    """Ground truth (N, 2) metres of a car with speed changes, a stop and turns."""
    rng = np.random.default_rng(seed)
    speed = np.clip(4.4 + np.cumsum(rng.normal(0, 0.1, n - 1)), 1.0, 8.0)
    speed[n // 3 : n // 3 + n // 15] = 0.0  # a stop
    k = np.arange(n - 1)
    heading = np.cumsum(rng.normal(0, 0.02, n - 1)) + math.pi / 2 * np.clip(
        (k - 2 * n / 3) / 30, 0, 1
    )
    return polyline_from_steps(speed * dt, heading), np.arange(n) * dt


def _vo_of(gt_xz, scale, angle=0.7, noise=0.0, seed=1):
    """VO positions: the GT rotated, scaled by 1/scale, shifted, plus noise (VO units)."""
    rng = np.random.default_rng(seed)
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    return (gt_xz - gt_xz[0]) @ R.T / scale + [3.0, -1.0] + rng.normal(0, noise, gt_xz.shape)


def test_methods_are_a_closed_enum():
    assert {m.value for m in FusionMethod} == {
        "tacho_vo_rotation",
        "scale_window",
        "tacho_scaled_vo",
        "kalman_filter",
        "kalman_smoother",
        "anfis",
        "fuzzy_kalman",
    }
    sig = compute_signals(np.zeros((3, 2)), np.arange(3.0), v_tacho_m=np.ones(2))
    with pytest.raises(FusionError, match="method must be one of"):
        fuse(sig, "kalman")


def test_baseline_a_is_the_tachometer_translation():
    gt, t = _drive(100)
    v_tacho = np.round(np.linalg.norm(np.diff(gt, axis=0), axis=1) / 0.25) * 0.25
    sig = compute_signals(_vo_of(gt, 5.0), t, v_tacho_m=v_tacho)
    np.testing.assert_array_equal(fuse(sig, FusionMethod.TACHO_VO_ROTATION), v_tacho)
    np.testing.assert_array_equal(fuse(sig, "tacho_vo_rotation"), v_tacho)


def test_baseline_b_recovers_a_known_scale_exactly_from_exact_wheel_distance():
    gt, t = _drive()
    v_gt, _ = vo_steps(gt)
    sig = compute_signals(_vo_of(gt, 7.3), t, v_tacho_m=v_gt)
    v = fuse(sig, "scale_window", interval=15, moving_factor=10)
    np.testing.assert_allclose(v, v_gt, rtol=1e-9, atol=1e-12)


def test_baseline_b_with_quantised_tachometer_is_within_the_pulse_resolution():
    gt, t = _drive()
    v_gt, _ = vo_steps(gt)
    d = np.concatenate([[0.0], np.cumsum(v_gt)])
    counted = counted_distance(t, simulate_tachometer(t, d))
    sig = compute_signals(_vo_of(gt, 7.3), t, v_tacho_m=np.diff(counted))
    interval = 30
    v = fuse(sig, "scale_window", interval=interval, moving_factor=10)
    # per window, the scale error is at most one pulse over the interval's distance
    ws = mapping_scales(
        np.stack([np.cumsum(np.r_[0, sig.v_vo]), np.zeros(len(t))], 1),
        counted,
        interval=interval,
        variant="norm",
    )
    p = pulse_spacing_m(8, 0.632)
    for a, s, ok in zip(ws.starts, ws.scales[:, 0], ws.is_measured, strict=True):
        if ok:
            dist = d[min(a + interval, len(t) - 1)] - d[a]
            assert abs(s - 7.3) <= 7.3 * p / dist + 1e-9
    # and the fused route length is close to the truth
    assert v.sum() == pytest.approx(v_gt.sum(), rel=0.02)


def test_baseline_b_follows_a_drifting_scale_per_window():
    gt, t = _drive(300)
    v_gt, omega = vo_steps(gt)
    # VO scale changes at steps 150 and 250; the window at 100 starts in the stop (steps
    # 100-119), so it carries the scale of the window before it
    scale = np.repeat([2.0, 3.0, 5.0], [150, 100, 49])
    sig = compute_signals(recover_route(v_gt / scale, omega), t, v_tacho_m=v_gt)
    v = fuse(sig, "scale_window", interval=10, moving_factor=5)
    np.testing.assert_allclose(v, v_gt, rtol=1e-9, atol=1e-12)


def test_stationary_intervals_carry_the_previous_scale():
    cam = np.stack([np.arange(60.0), np.zeros(60)], axis=1)
    cam[20:40] = cam[20]  # no camera motion in window 2 (samples 20..)
    wheel = 2.0 * cam
    ws = mapping_scales(cam, wheel, interval=5, moving_factor=2)
    np.testing.assert_array_equal(ws.is_measured, [True, True, False, False, True, True])
    np.testing.assert_allclose(ws.scales[:, 0], 2.0)
    with pytest.raises(FusionError, match="no scale interval"):
        mapping_scales(np.zeros((10, 2)), np.zeros((10, 2)), interval=2)


def test_axes_variant_recovers_per_axis_scales_and_handles_a_near_zero_component():
    rng = np.random.default_rng(3)
    cam = np.cumsum(rng.normal(0, 1, (100, 2)), axis=0)
    wheel = cam * [2.0, -3.0] + [10.0, 5.0]
    ws = mapping_scales(cam, wheel, interval=4, moving_factor=5, variant="axes", near_zero=0.0)
    np.testing.assert_allclose(ws.scales, np.tile([2.0, -3.0], (len(ws.starts), 1)), rtol=1e-9)
    fused = scale_compensation(cam, wheel, interval=4, moving_factor=5, near_zero=0.0)
    np.testing.assert_allclose(fused, wheel, atol=1e-9)
    # moving along x only: m_y = dw_y / dc_y is 0/0; the norm scale stands in for it
    line = np.stack([np.arange(50.0), np.zeros(50)], axis=1)
    ws = mapping_scales(line, 4.0 * line, interval=5, variant="axes")
    np.testing.assert_allclose(ws.scales, 4.0)


def test_scale_compensation_starts_at_the_wheel_estimate_and_maps_the_camera_route():
    gt, _ = _drive(300)
    cam = _vo_of(gt, 4.0, angle=0.0)
    fused = scale_compensation(cam, gt, interval=10, moving_factor=10, variant="norm")
    np.testing.assert_allclose(fused, gt, atol=1e-8)
    # a 1-D wheel distance gives the norm variant in the camera's axes
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt, axis=0), axis=1))])
    along = scale_compensation(cam, d, interval=10, moving_factor=10, variant="norm")
    np.testing.assert_allclose(along - along[0], gt - gt[0], atol=1e-8)
    with pytest.raises(FusionError, match="'axes' needs 2-D wheel positions"):
        scale_compensation(cam, d, interval=10)
    with pytest.raises(FusionError, match="interval must be a positive integer"):
        scale_compensation(cam, gt, interval=0)
    with pytest.raises(FusionError, match="wheel must have shape"):
        scale_compensation(cam, gt[:-1], interval=3)


def test_invalid_vo_steps_take_the_tachometer():
    gt, t = _drive(200)
    v_gt, _ = vo_steps(gt)
    vo = _vo_of(gt, 3.0)
    valid = np.ones(200, dtype=bool)
    valid[50:60] = False
    vo[50:60] += 100.0  # bridged garbage
    sig = compute_signals(vo, t, v_tacho_m=v_gt * 1.01, vo_is_valid=valid)
    v = fuse(sig, "scale_window", interval=10, moving_factor=3)
    bad = ~sig.valid_mask
    np.testing.assert_allclose(v[bad], sig.v_tacho[bad])
    np.testing.assert_allclose(v[~bad], 1.01 * v_gt[~bad], rtol=1e-9)
    kept = fuse(sig, "scale_window", interval=10, moving_factor=3, invalid_steps="keep")
    assert not np.allclose(kept[bad], sig.v_tacho[bad])


def test_anfis_method_evaluates_the_model_on_omega_vo_v_tacho_rows():
    torch = pytest.importorskip("torch")
    from anfis_torch import ANFIS

    gt, t = _drive(120)
    v_gt, _ = vo_steps(gt)
    sig = compute_signals(_vo_of(gt, 2.0), t, v_tacho_m=v_gt + 0.1)
    one_mf = [("gaussmf", (1.0, 0.0))]
    # one rule, linear consequent: v_F = 0.5 omega + 2 v_vo - 1 v_tacho + 0.25
    model = ANFIS([one_mf] * 3, consequents=[[0.5, 2.0, -1.0, 0.25]], dtype=torch.float64)
    unbounded = AnfisBounds(clamp_inputs=False, max_speed_mps=None, min_firing=0.0)
    v = fuse(sig, "anfis", model=model, bounds=unbounded)
    np.testing.assert_allclose(
        v, 0.5 * sig.omega_vo + 2.0 * sig.v_vo - sig.v_tacho + 0.25, rtol=1e-12
    )
    model32 = ANFIS([one_mf] * 3, consequents=[[0.0, 0.0, 1.0, 0.0]], dtype=torch.float32)
    np.testing.assert_allclose(
        fuse(sig, "anfis", model=model32, bounds=unbounded), sig.v_tacho, rtol=1e-6
    )
    with pytest.raises(FusionError, match="needs a trained model"):
        fuse(sig, "anfis")
    with pytest.raises(FusionError, match="model has 2 inputs"):
        fuse(sig, "anfis", model=ANFIS([one_mf] * 2))


def test_a_non_finite_fused_step_is_an_error_naming_the_step():
    torch = pytest.importorskip("torch")

    gt, t = _drive(60)
    v_gt, _ = vo_steps(gt)
    sig = compute_signals(_vo_of(gt, 2.0), t, v_tacho_m=v_gt)

    class NanAtStep7(torch.nn.Module):
        n_inputs = 3

        def forward(self, X):
            out = X[:, 2].clone()
            out[7] = float("nan")
            return out

    with pytest.raises(FusionError, match=r"'anfis' gave a non-finite v_fused at step 7 \(of 59\)"):
        fuse(sig, "anfis", model=NanAtStep7())
    # an invalid VO step takes the tachometer, so a NaN there is replaced, not an error
    sig.is_valid[7] = False
    np.testing.assert_allclose(fuse(sig, "anfis", model=NanAtStep7()), sig.v_tacho)


def test_baseline_c_is_the_tacho_scaled_vo_translation():
    gt, t = _drive(300)
    v_gt = np.linalg.norm(np.diff(gt, axis=0), axis=1)
    sig = compute_signals(_vo_of(gt, scale=7.0), t, v_tacho_m=v_gt, scale_window_steps=31)
    np.testing.assert_allclose(fuse(sig, "tacho_scaled_vo"), sig.v_vo_scaled)
    np.testing.assert_allclose(fuse(sig, "tacho_scaled_vo"), v_gt, rtol=1e-9)
    plain = compute_signals(_vo_of(gt, scale=7.0), t, v_tacho_m=v_gt)
    with pytest.raises(FusionError, match="needs signals.v_vo_scaled"):
        fuse(plain, "tacho_scaled_vo")


def _bounded_case():
    torch = pytest.importorskip("torch")
    from anfis_torch import ANFIS

    gt, t = _drive(200)
    v_gt, _ = vo_steps(gt)
    sig = compute_signals(_vo_of(gt, 2.0), t, v_tacho_m=v_gt, scale_window_steps=31)
    X = torch.as_tensor(sig.columns(("omega_vo", "v_vo_scaled", "v_tacho")))
    model = ANFIS.from_data(X, n_mfs=2, mf_type="gaussmf", order="linear")
    with torch.no_grad():  # wild consequents: the map extrapolates far outside the data
        model.consequents.copy_(
            torch.linspace(-500.0, 500.0, model.consequents.numel()).view_as(model.consequents)
        )
    far = sig.inputs.copy()
    return torch, model, sig, far


def test_anfis_outside_the_training_domain_falls_back_to_baseline_c_or_is_held_to_it():
    torch, model, sig, _ = _bounded_case()
    inputs = ("omega_vo", "v_vo_scaled", "v_tacho")
    far = dataclasses.replace(sig, omega_vo=sig.omega_vo + 50.0)  # 50 rad: no rule fires
    # without the input clamp the rules do not fire (firing < 1e-3): baseline C exactly
    no_clamp = AnfisBounds(clamp_inputs=False, max_speed_mps=60.0, min_firing=1e-3)
    v, flags = anfis_steps(far, model, inputs, no_clamp)
    np.testing.assert_array_equal(v, np.clip(far.v_vo_scaled, 0.0, None))
    assert flags["fallback"].sum() == len(far)
    # with it, every step is evaluated at the domain's edge and then clipped to [0, 60 m/s dt]
    v, flags = anfis_steps(far, model, inputs, AnfisBounds())
    assert flags["inputs_clamped"].sum() == len(far)
    assert np.all(v >= 0.0) and np.all(v <= 60.0 * np.diff(far.times_s) + 1e-12)
    assert flags["output_clipped"].sum() > 0  # the wild consequents were cut


def _signals_with_inliers(n: int, *, vo_noise: float, seed: int):
    """Signals of `_drive(n)` with noisy VO (scale 1/2), exact tachometer steps and random
    pose inliers per frame."""
    gt, t = _drive(n)
    v_gt, _ = vo_steps(gt)
    return compute_signals(
        _vo_of(gt, 2.0, noise=vo_noise),
        t,
        v_tacho_m=v_gt,
        scale_window_steps=31,
        vo_inliers=np.random.default_rng(seed).integers(50, 400, len(t)),
    )


def test_fuzzy_kalman_with_zero_rule_consequents_is_the_plain_filter_exactly():
    torch = pytest.importorskip("torch")
    from anfis_torch import ANFIS
    from vo.kalman import StepNoise, filter_steps

    sig = _signals_with_inliers(300, vo_noise=0.002, seed=3)
    X = torch.as_tensor(np.column_stack([np.log(sig.vo_inliers), np.abs(sig.omega_vo)]))
    rules = ANFIS.from_data(X, n_mfs=3, mf_type="gaussmf", order="constant")
    with torch.no_grad():
        rules.consequents.zero_()  # what an infinite ridge leaves
    noise = StepNoise(q=1e-5, r_vo=1e-4, r_tacho=1e-3)
    for smooth in (False, True):
        fused = FuzzyKalman(noise, smooth, rules, None, math.inf)
        plain = filter_steps(
            sig.v_vo_scaled, sig.valid_mask, np.cumsum(sig.v_tacho), noise, smooth=smooth
        )
        np.testing.assert_array_equal(fuse(sig, "fuzzy_kalman", model=fused), np.maximum(plain, 0))


def test_fuzzy_kalman_fit_keeps_the_checking_block_unseen_and_round_trips(tmp_path):
    torch = pytest.importorskip("torch")
    sig = _signals_with_inliers(900, vo_noise=0.003, seed=4)
    model, report = FuzzyKalman.fit(sig, 600, smooth=True, ridges=(3.0,), gap_steps=15)
    assert report["n_check"] == 90 and report["n_fit"] == 600 - 90 - 15
    assert set(report["check_nll"]) == {"inf", "3.0"}
    path = tmp_path / "fk.pt"
    model.save(path)
    again = FuzzyKalman.load(path)
    np.testing.assert_allclose(again(sig), model(sig), rtol=0, atol=1e-12)
    v = model(sig)
    assert np.all(v >= 0.0)
    torch.save({"format": "other"}, tmp_path / "bad.pt")
    with pytest.raises(FusionError, match="not a fuzzy_kalman model"):
        FuzzyKalman.load(tmp_path / "bad.pt")


class _FilterSum:
    """The measurement likelihood summed step by step by the filter: how the fit evaluated it
    before :class:`vo.kalman.MeasurementLikelihood` (the reference of the closed form)."""

    def __init__(self, z, ok, c):
        self.z, self.ok, self.c = z, ok, c

    def __call__(self, q, r_vo, r_tacho):
        from vo.kalman import StepNoise, filter_steps

        k = self.z.shape[0]
        r_v = np.where(self.ok, np.broadcast_to(r_vo, (k,)), 1.0)
        _, nll = filter_steps(
            self.z,
            self.ok,
            self.c,
            StepNoise(float(q), 1.0, 1.0),
            r_vo_scale=r_v,
            r_tacho_scale=np.array(np.broadcast_to(r_tacho, (k,))),
            return_nll=True,
        )
        return float(nll.sum())


def test_fuzzy_kalman_fit_with_the_closed_form_likelihood_is_the_step_by_step_fit(monkeypatch):
    pytest.importorskip("torch")
    import vo.fusion
    import vo.kalman

    sig = _signals_with_inliers(900, vo_noise=0.003, seed=4)
    fast, fast_report = FuzzyKalman.fit(sig, 600, smooth=True, ridges=(3.0,), gap_steps=15)
    monkeypatch.setattr(vo.fusion, "MeasurementLikelihood", _FilterSum)
    monkeypatch.setattr(vo.kalman, "MeasurementLikelihood", _FilterSum)
    slow, slow_report = FuzzyKalman.fit(sig, 600, smooth=True, ridges=(3.0,), gap_steps=15)
    assert fast.ridge == slow.ridge
    for name, value in slow.noise.as_dict().items():
        assert fast.noise.as_dict()[name] == pytest.approx(value, rel=0.02)
    for ridge, score in slow_report["check_nll"].items():
        assert fast_report["check_nll"][ridge] == pytest.approx(score, rel=1e-4)
    np.testing.assert_allclose(fast(sig), slow(sig), rtol=0, atol=1e-4)
