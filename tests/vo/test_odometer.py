"""The odometer's causal pieces, its input checks, and `python -m vo.stream` on a tiny recording.

The replay against the pipeline and the tracking loss run on a generated drive in
tests/experiments/test_odometer_replay.py.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.vo.helpers import write_capture
from vo.kalman import StepFilter, StepNoise, filter_steps
from vo.odometer import DiffDriveModel, Odometer, OdometerError, OutOfOrderError, TachometerModel
from vo.sensors.wheel import pulse_timed_distance, simulate_tachometer
from vo.signals import StepThreshold, TrailingScale, causal_min_steps, tacho_scaled_vo

K = np.array([[350.0, 0.0, 336.0], [0.0, 350.0, 188.0], [0.0, 0.0, 1.0]])
BLANK = np.zeros((376, 672), np.uint8)


def test_step_filter_is_the_batch_filter_step_by_step():
    rng = np.random.default_rng(0)
    n = 200
    z = 0.3 + 0.02 * rng.standard_normal(n)
    ok = rng.random(n) > 0.1
    c = np.cumsum(0.3 + 0.01 * rng.standard_normal(n))
    scale = np.exp(rng.standard_normal(n))
    noise = StepNoise(q=1e-4, r_vo=4e-4, r_tacho=1e-3)
    batch = filter_steps(z, ok, c, noise, r_vo_scale=scale)
    f = StepFilter(noise)
    online = [
        f.step(zk, okk, ck, r_vo_scale=sk) for zk, okk, ck, sk in zip(z, ok, c, scale, strict=True)
    ]
    np.testing.assert_array_equal(online, batch)


def test_trailing_scale_uses_only_the_past_and_matches_the_window_ratio():
    rng = np.random.default_rng(1)
    vo = rng.uniform(0.5, 1.5, 60)
    wheel = 2.0 * vo + 0.1 * rng.standard_normal(60)
    ok = rng.random(60) > 0.2
    out = tacho_scaled_vo(vo, wheel, 7, is_valid=ok, align="trailing")
    for k in range(60):
        lo = max(0, k - 6)
        sel = ok[lo : k + 1]
        ratio = wheel[lo : k + 1][sel].sum() / vo[lo : k + 1][sel].sum()
        assert out[k] == pytest.approx(vo[k] * ratio, rel=1e-12)
    # the future does not move the past: a different tail leaves the head as it was
    tail = tacho_scaled_vo(vo, np.r_[wheel[:40], 5 * wheel[40:]], 7, is_valid=ok, align="trailing")
    np.testing.assert_array_equal(tail[:40], out[:40])
    # one implementation: the class, step by step, is what the batch function returns
    s = TrailingScale(7)
    np.testing.assert_array_equal(
        [s.step(a, b, c) for a, b, c in zip(vo, wheel, ok, strict=True)], out
    )


def test_causal_heading_threshold_is_the_running_median_fraction():
    v = np.array([1.0, 3.0, 2.0, 10.0, 0.0])
    ok = np.array([True, True, True, False, True])
    expected = [0.5 * np.median(v[: k + 1][ok[: k + 1]]) for k in range(5)]
    np.testing.assert_allclose(causal_min_steps(v, ok, 0.5), expected)
    th = StepThreshold(0.5, capacity=2)
    assert [th.step(x, True) for x in (1.0, 3.0, 5.0)] == [0.5, 1.0, 2.0]  # keeps the last 2


def test_causal_pulse_timing_ignores_later_pulses_and_is_exact_at_constant_speed():
    times = np.linspace(0.0, 10.0, 151)
    pulses = simulate_tachometer(times, 8.0 * times)  # 8 m/s
    q = times[20:140]
    causal, interval = pulse_timed_distance(q, pulses, causal=True)
    timed, _ = pulse_timed_distance(q, pulses)
    np.testing.assert_allclose(causal, timed, atol=1e-9)
    # pulses after a query change nothing at it
    cut = np.searchsorted(pulses, 5.0)
    early = q[q < 5.0]
    d_cut, i_cut = pulse_timed_distance(early, pulses[:cut], causal=True)
    np.testing.assert_array_equal(d_cut, causal[: early.size])
    np.testing.assert_array_equal(i_cut, interval[: early.size])


def test_images_out_of_time_order_are_refused_by_name():
    odo = Odometer(K, TachometerModel())
    odo.add_pulses([0.01])
    odo.add_image(1.0, BLANK)
    with pytest.raises(OutOfOrderError, match="image: time 1.0 s does not follow"):
        odo.add_image(1.0, BLANK)
    with pytest.raises(OutOfOrderError, match="image"):
        odo.add_image(0.5, BLANK)
    with pytest.raises(OutOfOrderError, match="tachometer pulses"):
        odo.add_pulses([0.005])
    odo.close()


def test_bad_wheel_readings_are_refused_by_name():
    odo = Odometer(K, TachometerModel(reads="distance"))
    odo.add_distance(0.0, 1.0)
    with pytest.raises(OdometerError, match="does not decrease"):
        odo.add_distance(0.1, 0.5)
    with pytest.raises(OdometerError, match="not a TachometerModel reading pulses"):
        odo.add_pulses([0.2])
    with pytest.raises(OdometerError, match="encoders"):
        odo.add_encoders(0.2, 1, 1)
    fresh = Odometer(K, TachometerModel(reads="distance"))
    with pytest.raises(OdometerError, match="no wheel distance reading"):
        fresh.add_image(0.0, BLANK)
    with pytest.raises(OdometerError, match="scale_window_steps"):
        Odometer(K, TachometerModel(), scale_window_steps=0)


def test_without_vo_the_pose_moves_on_the_wheel_and_turns_with_the_encoders():
    # a robot on a circle: 1 m/s, 0.2 rad/s, encoders at the image times; the images are blank
    model = DiffDriveModel(ticks_per_rev=1000, wheel_radius_m=0.05, track_m=0.4)
    odo = Odometer(K, model)
    dt, n = 0.1, 50
    steps = []
    for i in range(n):
        t = i * dt
        left = (1.0 - 0.2 * 0.2) * t / model.tick_m
        right = (1.0 + 0.2 * 0.2) * t / model.tick_m
        odo.add_encoders(t, left, right)
        steps.append(odo.add_image(t, BLANK))
    assert all(s.is_wheel_only and s.vo_status == "blank" for s in steps[1:])
    assert steps[-1].distance_m == pytest.approx(1.0 * (n - 1) * dt)
    assert steps[-1].heading_rad == pytest.approx(0.2 * (n - 1) * dt)
    # a gyro turns the wheel-only pose the same way
    gyro = Odometer(K, TachometerModel(reads="distance"))
    for i in range(n):
        gyro.add_distance(i * dt, i * dt)
        gyro.add_gyro(i * dt, 0.2)
        last = gyro.add_image(i * dt, BLANK)
    assert last.heading_rad == pytest.approx(0.2 * (n - 1) * dt)


def test_stream_command_writes_the_route_and_steps_as_it_goes(tmp_path, capsys):
    from vo.stream import main

    written = write_capture(tmp_path / "rec", n=12)
    out = tmp_path / "out"
    assert main([str(tmp_path / "rec"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "latency per frame (odometer time per image): p50" in printed
    assert "dropped (late): 0" in printed
    assert "route final error" in printed
    rows = list(csv.DictReader((out / "steps.csv").open()))
    assert len(rows) == 12 and rows[-1]["vo_valid"] == "0"  # 32x24 noise: VO never starts
    # on the wheel alone the fused distance is the tachometer's counted distance
    counted = written["distance_m"][-1] - written["distance_m"][0]
    assert float(rows[-1]["distance"]) == pytest.approx(counted, abs=1e-6)
    assert len((out / "route.tum").read_text().splitlines()) == 12
    assert rows[-1]["provisional"] == "0"
    # at the recording's pace, with keyframes mapped before the answer
    args = [str(tmp_path / "rec"), "--out", str(tmp_path / "rt"), "--realtime", "--mapping"]
    assert main([*args, "inline"]) == 0
    assert "latency per frame (arrival -> fused output): p50" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([*args, "later"])


def test_a_provisional_keyframe_step_is_revised_to_the_inline_one(shared_data):
    from vo.datasets import open_sequence
    from vo.reconstruct.opencv import MAPPINGS
    from vo.stream import feed, odometer_for

    seq = open_sequence(shared_data / "kitti00_f0-299").subset(0, 30)
    seq = seq.with_simulated_wheel(rng=np.random.default_rng(0))
    steps = {}
    for mapping in MAPPINGS:
        odo = odometer_for(seq, mapping=mapping)
        steps[mapping] = [s for s, _, _ in feed(seq, odo)]
        odo.close()
    inline, deferred = steps["inline"], steps["deferred"]
    provisional = [s.index for s in deferred if s.is_provisional]
    assert len(provisional) >= 3 and not any(s.is_provisional for s in inline)
    for a, b in zip(inline, deferred, strict=True):
        same = (a.x_m, a.z_m, a.v_fused_m, a.omega_rad, a.distance_m, a.is_vo_valid) == (
            b.x_m,
            b.z_m,
            b.v_fused_m,
            b.omega_rad,
            b.distance_m,
            b.is_vo_valid,
        )
        # a keyframe is answered at its PnP pose: near the refined one, but not it
        assert same != b.is_provisional
        if b.is_provisional:
            assert b.is_vo_valid and abs(b.x_m - a.x_m) + abs(b.z_m - a.z_m) < 0.5
        if b.index - 1 in provisional:
            assert b.is_revised
    # the end of a recording: finish() answers the last image again, from its refined pose
    k = provisional[-1]
    odo = odometer_for(seq)
    *_, (s, _, _) = feed(seq.subset(0, k + 1), odo)
    assert s.index == k and s.is_provisional
    last = odo.finish()
    odo.close()
    assert last is not None and last.index == k and last.is_revised and not last.is_provisional
    assert (last.x_m, last.z_m, last.distance_m) == (
        inline[k].x_m,
        inline[k].z_m,
        inline[k].distance_m,
    )
    fresh = odometer_for(seq)
    assert fresh.finish() is None  # nothing pending
    fresh.close()


def test_realtime_latency_runs_from_arrival_and_late_frames_are_dropped(tmp_path, monkeypatch):
    import vo.stream
    from vo.datasets import open_sequence

    write_capture(tmp_path / "rec", n=5, dt_s=0.1)
    seq = open_sequence(tmp_path / "rec")
    now = [100.0]
    took = iter([0.05, 0.25, 0.001, 0.05, 0.05])  # the odometer's time per image, s

    class Stub:
        def add_pulses(self, *_):
            pass

        add_distance = add_gps = add_pulses

        def add_image(self, t, img):
            now[0] += next(took)
            return img is None

    monkeypatch.setattr(vo.stream.time, "sleep", lambda s: now.__setitem__(0, now[0] + s))
    got = list(vo.stream.feed(seq, Stub(), realtime=True, frames=lambda i: i, clock=lambda: now[0]))
    latency = [round(x, 6) for _, x, _ in got]
    # frame 1 overruns its period; frame 2 is then 0.15 s late (> 0.1 s) and dropped unprocessed;
    # frame 3 waits 0.051 s for the odometer and frame 4 0.001 s, which count in their latency
    assert [late for _, _, late in got] == [False, False, True, False, False]
    assert [dropped for dropped, _, _ in got] == [False, False, True, False, False]
    assert latency == [0.05, 0.25, 0.151, 0.101, 0.051]
