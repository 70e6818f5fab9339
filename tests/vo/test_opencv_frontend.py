"""vo.reconstruct.opencv: geometry helpers, bundle adjustment, bridging, and end-to-end on KITTI."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import vo.reconstruct.opencv as fe
from vo.reconstruct.opencv import OpenCVOptions, bundle_adjust, run_opencv
from vo.reconstruct.types import bridge_invalid_poses

K = np.array([[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]])


def _scene(rng: np.random.Generator, n_cams: int = 6, n_pts: int = 300):
    """A forward-driving rig (1 m per camera along +z) looking at points 8-40 m ahead."""
    rvecs = rng.normal(0.0, 0.02, (n_cams, 3))
    tvecs = np.c_[rng.normal(0.0, 0.1, (n_cams, 2)), -np.arange(n_cams, dtype=float)]
    X = np.c_[rng.uniform(-10, 10, n_pts), rng.uniform(-3, 3, n_pts), rng.uniform(8, 40, n_pts)]
    cam = np.repeat(np.arange(n_cams), n_pts)
    pt = np.tile(np.arange(n_pts), n_cams)
    keep = rng.random(cam.size) < 0.7
    cam, pt = cam[keep], pt[keep]
    R = fe._rodrigues(rvecs)
    Xc = np.einsum("mij,mj->mi", R[cam], X[pt]) + tvecs[cam]
    uv = Xc[:, :2] / Xc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    return rvecs, tvecs, X, cam, pt, uv


def test_rodrigues_matches_opencv():
    rvecs = np.random.default_rng(1).normal(0, 1.0, (5, 3))
    rvecs[0] = 0.0
    for r, R in zip(rvecs, fe._rodrigues(rvecs), strict=True):
        np.testing.assert_allclose(R, cv2.Rodrigues(r)[0], atol=1e-12)


def test_bundle_adjust_recovers_perturbed_poses_and_points():
    rng = np.random.default_rng(0)
    rvecs, tvecs, X, cam, pt, uv = _scene(rng)
    r0, t0, X0 = rvecs.copy(), tvecs.copy(), X + rng.normal(0, 0.1, X.shape)
    r0[2:] += rng.normal(0, 0.005, (4, 3))
    t0[2:] += rng.normal(0, 0.05, (4, 3))
    r1, t1, X1 = bundle_adjust(
        K, r0, t0, X0, cam, pt, uv, n_fixed=2, huber_px=1.0, max_iterations=10
    )
    np.testing.assert_array_equal(r1[:2], rvecs[:2])  # the gauge-holding cameras do not move
    np.testing.assert_array_equal(t1[:2], tvecs[:2])
    assert np.abs(t1 - tvecs).max() < 0.1 * np.abs(t0 - tvecs).max()
    assert np.abs(r1 - rvecs).max() < 0.1 * np.abs(r0 - rvecs).max()
    assert np.median(np.abs(X1 - X)) < 0.1 * np.median(np.abs(X0 - X))


def test_bundle_adjust_is_robust_to_outlier_observations():
    rng = np.random.default_rng(2)
    rvecs, tvecs, X, cam, pt, uv = _scene(rng)
    uv = uv.copy()
    uv[:30] += 40.0  # gross outliers
    t0 = tvecs.copy()
    t0[2:, 2] += 0.05
    args = (K, rvecs, t0, X, cam, pt, uv)
    _, t_huber, _ = bundle_adjust(*args, n_fixed=2, huber_px=1.0, max_iterations=10)
    _, t_l2, _ = bundle_adjust(*args, n_fixed=2, huber_px=1e6, max_iterations=10)
    assert np.abs(t_huber - tvecs).max() < 0.1 * np.abs(t_l2 - tvecs).max()


def test_triangulate_keeps_good_points_and_rejects_behind_and_low_parallax():
    pose1 = (np.eye(3), np.zeros(3))
    pose2 = (np.eye(3), np.array([-1.0, 0.0, 0.0]))  # camera 2 one metre to the right
    X = np.array([[0.0, 0.0, 10.0], [0.5, 0.2, 500.0], [0.0, 0.0, -10.0]])
    uv1 = fe._project(K, *pose1, X)[0]
    uv2 = fe._project(K, *pose2, X)[0]
    Xt, ok, cos = fe._triangulate(K, pose1, pose2, uv1, uv2, 1.0, 2.0)
    assert ok.tolist() == [True, False, False]
    np.testing.assert_allclose(Xt[0], X[0], atol=1e-6)
    np.testing.assert_allclose(cos[0], np.cos(np.arctan(1.0 / 10.0)), atol=1e-9)


def test_accept_triangulated_takes_wide_rays_and_fills_a_thin_map_widest_first():
    angles = np.array([6.0, 3.5, 4.5, 2.0, 5.5, 4.0])
    cos = np.cos(np.deg2rad(angles))
    ok = np.array([True, True, True, False, True, True])  # the 2 deg point failed triangulation
    # a full map: only the rays at 5 deg or more
    full = fe._accept_triangulated(ok, cos, 500, 5.0, 100)
    assert full.tolist() == [True, False, False, False, True, False]
    # a thin map (97 tracked + 2 wide = 99 < 101): the two widest narrow rays fill it to 101
    thin = fe._accept_triangulated(ok, cos, 97, 5.0, 101)
    assert thin.tolist() == [True, False, True, False, True, True]


def test_orb_descriptors_match_the_same_corner_in_a_shifted_image():
    rng = np.random.default_rng(4)
    img = (rng.random((120, 160)) * 255).astype(np.uint8)
    img = np.ascontiguousarray(np.kron(img, np.ones((2, 2), np.uint8)))  # 240 x 320, blocky
    shifted = np.roll(img, (3, 5), axis=(0, 1))
    xy = np.array([[100.0, 80.0], [200.0, 150.0], [3.0, 3.0]])  # the last one is at the border
    d0, ok0 = fe._orb_describe(cv2.ORB_create(), img, xy)
    d1, ok1 = fe._orb_describe(cv2.ORB_create(), shifted, xy + [5.0, 3.0])
    assert ok0.tolist() == [True, True, False]
    np.testing.assert_array_equal(fe._hamming(d0, d1), [0, 0])
    assert fe._hamming(d0[:1], d1[1:]).item() > 64  # different corners are far apart


def test_map_search_finds_untracked_map_points_again_by_descriptor():
    rng = np.random.default_rng(5)
    img = np.kron((rng.random((120, 200)) * 255).astype(np.uint8), np.ones((3, 3), np.uint8))
    h, w = img.shape
    Kc = np.array([[500.0, 0.0, w / 2], [0.0, 500.0, h / 2], [0.0, 0.0, 1.0]])
    o = OpenCVOptions(map_search=True)
    front = fe._FrontEnd(o, Kc, np.zeros(5), np.arange(3.0))
    xy = cv2.KeyPoint_convert(front.fast.detect(img)).reshape(-1, 2)
    inside = (np.abs(xy[:, 0] - w / 2) < w / 2 - 40) & (np.abs(xy[:, 1] - h / 2) < h / 2 - 40)
    xy = xy[inside][::25][:40].astype(np.float64)
    n = xy.shape[0]
    front.xyz = 10.0 * np.c_[xy, np.ones(n)] @ np.linalg.inv(Kc).T  # depth 10
    front.good = np.ones(n, bool)
    front._add_descriptors(img, xy)
    front.desc[0] = ~front.desc[0]  # point 0 no longer looks like its corner
    eye, zero = np.eye(3), np.zeros(3)
    front.keyframes = [fe._Keyframe(0, eye, zero, np.arange(n), xy.copy())]
    # the camera moves so that every point shifts by (6, 3) px; the image shifts with it
    shifted = np.roll(img, (3, 6), axis=(0, 1))
    t = np.array([6.0, 3.0, 0.0]) * 10.0 / 500.0
    front.keyframes.append(fe._Keyframe(1, eye, t, np.zeros(0, np.int64), np.zeros((0, 2))))
    found = front._search_map(shifted, front.fast.detect(shifted), eye, t, 1)
    assert found >= 0.8 * n
    assert 0 not in front.ids
    np.testing.assert_allclose(front.pts, xy[front.ids] + [6.0, 3.0], atol=1.0)
    np.testing.assert_array_equal(front.keyframes[1].point_ids, front.ids)
    assert front._search_map(shifted, front.fast.detect(shifted), eye, t, 1) == 0  # all tracked


def test_relative_pose_recovers_forward_motion_despite_outliers():
    rng = np.random.default_rng(3)
    n = 1500
    X = np.c_[rng.uniform(-15, 15, n), rng.uniform(-2, 3, n), rng.uniform(5, 60, n)]
    R = fe._rodrigues(np.array([[0.0, 0.03, 0.0]]))[0]  # 1.7 deg of yaw
    t = -R @ np.array([0.05, 0.0, 1.0])  # camera 2 one metre ahead: x_2 = R x_1 + t
    uv1 = fe._project(K, np.eye(3), np.zeros(3), X)[0] + rng.normal(0, 0.3, (n, 2))
    uv2 = fe._project(K, R, t, X)[0] + rng.normal(0, 0.3, (n, 2))
    outlier = rng.random(n) < 0.3
    uv2[outlier] += rng.uniform(-40, 40, (int(outlier.sum()), 2))
    R_est, t_est, inlier = fe._relative_pose(K, uv1, uv2, 1.0, 100)
    angle = np.degrees(np.arccos(np.clip(t_est @ t / np.linalg.norm(t), -1.0, 1.0)))
    assert angle < 1.0
    assert np.degrees(np.linalg.norm(fe._to_rvec(R_est @ R.T))) < 0.1
    assert inlier[outlier].mean() < 0.05
    # measured 0.79: recoverPose also drops points beyond 50 baselines (its distance threshold)
    assert inlier[~outlier].mean() > 0.7
    assert fe._relative_pose(K, uv1[:50], uv2[:50], 1.0, 100) is None  # too few to accept


def test_bridge_interpolates_invalid_frames_and_holds_the_ends():
    times = np.arange(6.0)
    T = np.tile(np.eye(4), (6, 1, 1))
    T[:, 2, 3] = 2.0 * times
    valid = np.array([False, True, False, False, True, False])
    out = bridge_invalid_poses(times, T, valid)
    np.testing.assert_allclose(out[:, 2, 3], [2.0, 2.0, 4.0, 6.0, 8.0, 8.0])
    np.testing.assert_allclose(out[:, :3, :3], np.tile(np.eye(3), (6, 1, 1)), atol=1e-12)


def test_blank_and_duplicate_frames_are_detected():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (64, 80), dtype=np.uint8)
    o = OpenCVOptions()
    assert fe._frame_problem(np.zeros_like(img), None, o) is fe.FrameStatus.BLANK
    assert fe._frame_problem(img.copy(), img, o) is fe.FrameStatus.DUPLICATE
    assert fe._frame_problem(img, None, o) is None


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("max_tracks", 0, "max_tracks"),
        ("ba_fixed", 1, "ba_fixed"),
        ("min_pnp_inliers", 3, "min_pnp_inliers"),
        ("pnp_threshold_px", float("nan"), "pnp_threshold_px"),
        ("min_parallax_deg", -1.0, "min_parallax_deg"),
        ("init_min_parallax_deg", 90.0, "init_min_parallax_deg"),
        ("wide_parallax_deg", 2.0, "wide_parallax_deg"),
        ("ground_window", 0, "ground_window"),
        ("ground_max_tilt_deg", 90.0, "ground_max_tilt_deg"),
        ("ground_max_step", 0.0, "ground_max_step"),
    ],
)
def test_options_reject_invalid_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        OpenCVOptions(**{field: value})


class BlindSequence:
    """The sequence interface the estimator may read; ground truth raises if touched."""

    def __init__(self, base) -> None:
        self._base = base
        self.name = base.name
        self.times_s = base.times_s
        self.intrinsics = base.intrinsics

    def __len__(self) -> int:
        return len(self._base)

    def frame(self, i: int) -> np.ndarray:
        return self._base.frame(i)

    @property
    def ground_truth(self):
        raise AssertionError("the estimator read ground truth")

    @property
    def exact_ground_truth(self):
        raise AssertionError("the estimator read exact ground truth")

    @property
    def wheel(self):
        raise AssertionError("the estimator read the wheel signal")


@pytest.mark.slow
def test_kitti00_excerpt_end_to_end_accuracy_and_scale_consistency(shared_data):
    from vo.datasets import open_sequence
    from vo.metrics import ate, scale_consistency

    base = open_sequence(shared_data / "kitti00_f0-299").subset(0, 100)
    traj = run_opencv(BlindSequence(base), OpenCVOptions(show_progress=False))
    assert traj.backend == "opencv"
    assert traj.T_world_cam.shape == (100, 4, 4)
    assert traj.is_valid.all()
    np.testing.assert_allclose(traj.T_world_cam[0], np.eye(4), atol=1e-9)  # world = first camera
    ref = base.ground_truth.positions_m
    err = ate(base.times_s, traj.positions_vo, ref, align="sim3")
    # One draw of a chaotic process: the bounds are the target (1 % of the path), far above a
    # working front end's spread (bench_vo --repeats measures it) and far below a broken one's
    # (a wrong pose or scale gives > 5 %).
    assert err.rmse_pct < 1.0
    assert scale_consistency(traj.positions_vo, ref) < 0.05
    assert (traj.n_inliers[1:] >= OpenCVOptions().min_pnp_inliers).all()


@pytest.mark.slow
def test_kitti05_excerpt_holds_its_scale_by_the_camera_height(shared_data):
    from vo.datasets import open_sequence
    from vo.metrics import align_positions, ate

    base = open_sequence(shared_data / "kitti05_f0-299")
    traj = run_opencv(BlindSequence(base), OpenCVOptions(show_progress=False))
    assert traj.is_valid.all()
    ref = base.ground_truth.positions_m
    aligned, _ = align_positions(traj.positions_vo, ref, align="sim3")
    ratio = np.linalg.norm(np.diff(aligned, axis=0), axis=1)
    ratio /= np.linalg.norm(np.diff(ref, axis=0), axis=1)
    # Without the camera-height hold this excerpt's scale creeps by ~17 % over the 300 frames
    # (docs/decisions.md): the step-length bound separates the two, the ATE bound is the target.
    assert ate(base.times_s, traj.positions_vo, ref, align="sim3").rmse_pct < 1.0
    assert np.median(ratio[-50:]) / np.median(ratio[:50]) == pytest.approx(1.0, abs=0.08)


@pytest.mark.slow
def test_synthetic_drive_end_to_end_accuracy_and_scale_consistency(tmp_path):
    from vo.datasets import open_sequence
    from vo.metrics import ate, scale_consistency
    from vo.synth import DriveConfig, generate

    folder = generate(DriveConfig(frames=90, seed=7), tmp_path / "drive", progress=False)
    seq = open_sequence(folder)
    traj = run_opencv(BlindSequence(seq), OpenCVOptions(show_progress=False))
    assert traj.is_valid.all()
    ref = seq.exact_ground_truth.positions_m
    err = ate(seq.times_s, traj.positions_vo, ref, align="sim3")
    # a generated drive is easier than KITTI: half the target, still far above a working front
    # end's spread and below a broken one's (> 5 %)
    assert err.rmse_pct < 0.5
    assert scale_consistency(traj.positions_vo, ref) < 0.05


# ----------------------------------------------------------------------------- deferred mapping

MAPPING_FRAMES = 40
"""Frames of the KITTI 00 excerpt for the mapping tests (a dozen keyframes, seconds to run)."""


@pytest.fixture(scope="module")
def kitti_start(shared_data):
    from vo.datasets import open_sequence

    return open_sequence(shared_data / "kitti00_f0-299").subset(0, MAPPING_FRAMES)


def test_deferred_mapping_gives_the_inline_trajectory_bit_for_bit(kitti_start):
    o = OpenCVOptions(show_progress=False)
    inline = run_opencv(kitti_start, o, mapping="inline")
    deferred = run_opencv(kitti_start, o, mapping="deferred")
    assert inline.is_valid.sum() > 0.9 * MAPPING_FRAMES
    np.testing.assert_array_equal(deferred.T_world_cam, inline.T_world_cam)
    np.testing.assert_array_equal(deferred.is_valid, inline.is_valid)
    np.testing.assert_array_equal(deferred.n_inliers, inline.n_inliers)


def _feed(seq, tracker, frames):
    """Process `frames` of seq; returns the results."""
    return [tracker.process(seq.frame(i), float(seq.times_s[i])) for i in frames]


def test_a_keyframe_pose_is_provisional_and_its_refined_pose_comes_next(kitti_start):
    o = OpenCVOptions(show_progress=False)
    seq = kitti_start
    with fe._thread_budget(o):
        inline = fe.OpenCVTracker(seq.intrinsics.K, seq.intrinsics.distortion, o, mapping="inline")
        deferred = fe.OpenCVTracker(seq.intrinsics.K, seq.intrinsics.distortion, o)
        later = fe.OpenCVTracker(seq.intrinsics.K, seq.intrinsics.distortion, o)
        try:
            a = _feed(seq, inline, range(MAPPING_FRAMES))
            b = _feed(seq, deferred, range(MAPPING_FRAMES))
            # not started: the next call maps in the caller's thread, with the same result
            c = [
                later.process(seq.frame(i), float(seq.times_s[i]), start_mapping=False)
                for i in range(MAPPING_FRAMES)
            ]
        finally:
            inline.close()
            deferred.close()
            later.close()
    assert later._worker is None
    for rb, rc in zip(b, c, strict=True):
        assert rb.is_provisional == rc.is_provisional and rb.located.keys() == rc.located.keys()
        for k in rb.located:
            np.testing.assert_array_equal(rb.located[k][1], rc.located[k][1])
    keyframes = [r.index for r in b if r.is_provisional]
    assert len(keyframes) >= 5
    assert not any(r.is_provisional for r in a)
    assert keyframes == [r.index for r in a if r.new_keyframe and r.status.value == "tracked"]
    for k in keyframes[:-1]:
        refined = b[k + 1].located[k]
        # the first answer is the PnP pose, the revision the inline (bundle-adjusted) pose
        assert not np.array_equal(b[k].pose[1], refined[1])
        np.testing.assert_array_equal(refined[0], a[k].pose[0])
        np.testing.assert_array_equal(refined[1], a[k].pose[1])
        # the next frame is tracked from the refined state: its pose is the inline one
        np.testing.assert_array_equal(b[k + 1].pose[1], a[k + 1].pose[1])


def test_a_failure_in_the_mapping_thread_is_raised_in_the_caller(kitti_start, monkeypatch):
    def broken(self, i, *args):
        raise FloatingPointError(f"no keyframe at {i}")

    monkeypatch.setattr(fe._FrontEnd, "_make_keyframe", broken)
    o = OpenCVOptions(show_progress=False)
    seq = kitti_start
    with fe._thread_budget(o):
        tracker = fe.OpenCVTracker(seq.intrinsics.K, seq.intrinsics.distortion, o)
        results = []
        for i in range(MAPPING_FRAMES):
            try:
                results.append(tracker.process(seq.frame(i), float(seq.times_s[i])))
            except fe.MappingError as exc:
                err = exc
                break
        else:
            pytest.fail("the mapping's failure was never raised")
        k = results[-1].index
        assert results[-1].is_provisional and i == k + 1
        assert f"frame {k}:" in str(err) and "FloatingPointError: no keyframe" in str(err)
        assert isinstance(err.__cause__, FloatingPointError)
        with pytest.raises(fe.MappingError, match=f"frame {k}:"):  # the tracker stays stopped
            tracker.skip(float(seq.times_s[i]))
        tracker.close()  # already raised: close only stops the thread
        assert tracker._worker is None


def test_close_raises_a_pending_mapping_failure(kitti_start, monkeypatch):
    def broken(self, i, *args):
        raise FloatingPointError("late")

    monkeypatch.setattr(fe._FrontEnd, "_make_keyframe", broken)
    o = OpenCVOptions(show_progress=False)
    seq = kitti_start
    with fe._thread_budget(o):
        tracker = fe.OpenCVTracker(seq.intrinsics.K, seq.intrinsics.distortion, o)
        i = 0
        while not tracker.process(seq.frame(i), float(seq.times_s[i])).is_provisional:
            i += 1
        with pytest.raises(fe.MappingError, match="FloatingPointError: late"):
            tracker.close()
        assert tracker._worker is None


def test_tracker_rejects_an_unknown_mapping():
    with pytest.raises(ValueError, match="mapping"):
        fe.OpenCVTracker(K, np.zeros(5), OpenCVOptions(), mapping="later")
