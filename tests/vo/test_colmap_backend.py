"""Tests of the pycolmap backend: options, the joining geometry, and end-to-end KITTI runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vo._colmap_backend import (
    ColmapOptions,
    _calibrated_rotations,
    _chunks,
    _focal_change,
    _hold_ground_scale,
    _image_heights,
    _join_pieces,
    _order_image_ids,
    _pairs,
    _Piece,
    _piece_at_calibrated_focal,
    _pieces_from_models,
    _sim3_from_poses,
    _smooth_log_heights,
    run_colmap,
)
from vo.errors import ReconstructionError
from vo.reconstruct import bridge_invalid_poses

# ---------------------------------------------------------------------------------------------
# options


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_num_features", 0),
        ("max_num_features", 2.5),
        ("overlap", 0),
        ("first_octave", -2),
        ("max_ratio", 1.5),
        ("init_max_forward_motion", 1.2),
        ("init_min_tri_angle_deg", 0.0),
        ("ba_global_frames_ratio", 1.0),
        ("mapper", "hierarchical"),
        ("chunk_size", -1),
        ("chunk_overlap", 2),
        ("min_shared_frames", 1),
        ("num_threads", 0),
        ("mapper_num_threads", -2),
        ("refine_intrinsics", "yes"),
        ("vocab_tree_path", 3),
        ("max_focal_change", 0.0),
        ("ground_scale", 1),
        ("ground_median_frames", 0),
        ("ground_min_points", 2),
        ("ground_max_tilt_deg", 90.0),
        ("ground_inlier_ratio", -0.1),
    ],
)
def test_options_reject_bad_value_naming_field(field: str, value: object) -> None:
    kwargs = {field: value}
    if field == "chunk_overlap":
        kwargs["chunk_size"] = 100
    with pytest.raises(ValueError, match=field):
        ColmapOptions(**kwargs)


def test_options_loop_detection_needs_vocab_tree() -> None:
    with pytest.raises(ValueError, match="vocab_tree_path"):
        ColmapOptions(loop_detection=True)


def test_options_chunk_size_must_exceed_overlap() -> None:
    with pytest.raises(ValueError, match="chunk_size"):
        ColmapOptions(chunk_size=20, chunk_overlap=20)


def test_options_defaults_are_valid() -> None:
    o = ColmapOptions()
    assert o.mapper == "incremental" and o.refine_intrinsics and not o.loop_detection


# ---------------------------------------------------------------------------------------------
# pure helpers


def _poses_on_a_line(n: int, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world poses driving straight along z with small random yaw (collinear centres)."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_euler("y", rng.normal(0, 0.05, (n, 1))).as_matrix()
    T[:, 2, 3] = np.arange(n, dtype=float)
    return T


def _random_sim3(rng: np.random.Generator, scale: float) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = scale * Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    S[:3, 3] = rng.normal(0, 5.0, 3)
    return S


def _transform(S: np.ndarray, T: np.ndarray) -> np.ndarray:
    s = np.cbrt(np.linalg.det(S[:3, :3]))
    out = T.copy()
    out[:, :3, :3] = (S[:3, :3] / s) @ T[:, :3, :3]
    out[:, :3, 3] = T[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def test_sim3_from_poses_recovers_similarity_with_collinear_centres() -> None:
    rng = np.random.default_rng(0)
    T_b = _poses_on_a_line(5, rng)
    S = _random_sim3(rng, 3.7)
    T_a = _transform(S, T_b)
    np.testing.assert_allclose(_sim3_from_poses(T_a, T_b), S, atol=1e-9)


def test_sim3_from_poses_rejects_coincident_centres() -> None:
    T = np.tile(np.eye(4), (3, 1, 1))
    with pytest.raises(ReconstructionError, match="scale"):
        _sim3_from_poses(T, T)


def test_join_pieces_brings_overlapping_piece_into_base_frame() -> None:
    rng = np.random.default_rng(1)
    truth = _poses_on_a_line(45, rng)
    S = _random_sim3(rng, 0.4)
    moved = _transform(S, truth)
    base = _Piece({i: truth[i] for i in range(0, 20)}, {i: 10 for i in range(20)}, "a")
    other = _Piece({i: moved[i] for i in range(15, 30)}, {i: 20 for i in range(15, 30)}, "b")
    lone = _Piece({i: truth[i] for i in range(40, 45)}, {i: 5 for i in range(40, 45)}, "c")
    joined, dropped = _join_pieces([other, lone, base], min_shared=3)
    assert sorted(joined.T_world_cam) == list(range(30))
    assert [p.label for p in dropped] == ["c"]
    for i in range(30):
        np.testing.assert_allclose(joined.T_world_cam[i], truth[i], atol=1e-9)
    assert joined.n_tracked[25] == 20 and joined.n_tracked[16] == 10  # base keeps shared frames


def test_join_pieces_needs_min_shared_frames() -> None:
    rng = np.random.default_rng(2)
    truth = _poses_on_a_line(20, rng)
    a = _Piece({i: truth[i] for i in range(12)}, dict.fromkeys(range(12), 1), "a")
    b = _Piece({i: truth[i] for i in range(10, 20)}, dict.fromkeys(range(10, 20), 1), "b")
    joined, dropped = _join_pieces([a, b], min_shared=3)
    assert len(joined) == 12 and len(dropped) == 1


def test_chunks_overlap_and_cover_the_sequence() -> None:
    assert _chunks(150, 0, 20) == [(0, 150)]
    assert _chunks(150, 200, 20) == [(0, 150)]
    out = _chunks(500, 200, 20)
    assert out[0] == (0, 200) and out[-1][1] == 500
    for (_, b0), (a1, _) in zip(out[:-1], out[1:], strict=True):
        assert b0 - a1 == 20
    # a short tail is merged into the last chunk
    assert _chunks(390, 200, 20) == [(0, 200), (180, 390)]


def test_pairs_skip_unusable_frames() -> None:
    usable = [0, 1, 2, 6, 7]
    assert _pairs(usable, 2, False) == [(0, 1), (0, 2), (1, 2), (1, 6), (2, 6), (2, 7), (6, 7)]
    assert (0, 7) in _pairs(usable, 3, True)  # 2**2 usable frames ahead


def test_bridge_interpolates_invalid_frames_in_time() -> None:
    times = np.arange(5, dtype=float)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, 2, 3] = [0.0, 99.0, 99.0, 3.0, 4.0]
    T[3, :3, :3] = Rotation.from_euler("y", 0.3).as_matrix()
    valid = np.array([True, False, False, True, False])
    out = bridge_invalid_poses(times, T, valid)
    np.testing.assert_allclose(out[[1, 2], 2, 3], [1.0, 2.0])
    np.testing.assert_allclose(Rotation.from_matrix(out[2, :3, :3]).as_euler("xyz")[1], 0.2)
    np.testing.assert_allclose(out[4], T[3])  # held at the end
    np.testing.assert_array_equal(out[valid], T[valid])


def test_focal_change_is_the_larger_relative_change() -> None:
    assert _focal_change(707.0, 707.0, 707.0, 707.0) == 0.0
    np.testing.assert_allclose(_focal_change(684.5, 668.3, 707.0, 707.0), 1 - 668.3 / 707.0)
    np.testing.assert_allclose(_focal_change(724.9, 120.1, 707.0, 707.0), 1 - 120.1 / 707.0)


def _model(pycolmap: object, focals: tuple[float, float], n: int, first: int) -> object:
    """A reconstruction with one PINHOLE camera and n registered frames named first, first+1, ..."""
    rec = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 700.0, 1226, 370)
    camera.params = [focals[0], focals[1], 613.0, 185.0]
    rec.add_camera_with_trivial_rig(camera)
    for k in range(n):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([0.0, 0.0, -float(k)]))
        image = pycolmap.Image(name=f"{first + k:06d}.png", camera_id=1, image_id=k + 1)
        rec.add_image_with_trivial_frame(image, pose)
    return rec


def test_pieces_from_models_drops_degenerate_focal() -> None:
    import pycolmap

    # focals as measured on kitti05_f0-299 chunk [180, 300): a good model and an 11-frame one
    models = {
        0: _model(pycolmap, (724.9, 120.1), 11, 180),
        1: _model(pycolmap, (690.5, 710.8), 5, 180),
    }
    kept = _pieces_from_models(models, "chunk", (707.0, 707.0), 0.5)
    assert [len(p) for p in kept] == [5]
    np.testing.assert_allclose(kept[0].T_world_cam[183][:3, 3], [0.0, 0.0, 3.0])
    assert len(_pieces_from_models(models, "chunk")) == 2  # no calibration given: all kept


def _database_in_reverse_order(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    """A COLMAP database whose images were written last name first (as threads may finish)."""
    import pycolmap

    rng = np.random.default_rng(3)
    db = pycolmap.Database.open(path)
    camera = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 100.0, 64, 48)
    db.write_camera(camera, use_camera_id=True)
    rig = pycolmap.Rig()
    rig.rig_id = 1
    rig.add_ref_sensor(camera.sensor_id)
    db.write_rig(rig, use_rig_id=True)
    keypoints = {}
    for k, name in enumerate(reversed(names), start=1):
        frame = pycolmap.Frame()
        frame.frame_id, frame.rig_id = k, 1
        frame.add_data_id(pycolmap.data_t(camera.sensor_id, k))
        db.write_frame(frame, use_frame_id=True)
        image = pycolmap.Image(name=name, camera_id=1, frame_id=k, image_id=k)
        db.write_image(image, use_image_id=True)
        keypoints[name] = rng.uniform(0, 40, (5 + k, 6)).astype(np.float32)
        db.write_keypoints(k, keypoints[name])
        descriptors = rng.integers(0, 255, (5 + k, 128), dtype=np.uint8)
        db.write_descriptors(
            k, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, descriptors)
        )
    db.close()
    return keypoints


def test_order_image_ids_renumbers_in_frame_order(tmp_path: Path) -> None:
    import pycolmap

    names = [f"{i:06d}.png" for i in range(4)]
    path = tmp_path / "database.db"
    keypoints = _database_in_reverse_order(path, names)
    _order_image_ids(pycolmap, path, names)
    db = pycolmap.Database.open(path)
    try:
        images = {img.name: img for img in db.read_all_images()}
        assert [images[n].image_id for n in names] == [1, 2, 3, 4]
        assert [images[n].frame_id for n in names] == [1, 2, 3, 4]
        frames = {f.frame_id: f for f in db.read_all_frames()}
        for n in names:
            (data_id,) = frames[images[n].frame_id].data_ids
            assert data_id.id == images[n].image_id
            np.testing.assert_array_equal(db.read_keypoints(images[n].image_id), keypoints[n])
            assert db.num_descriptors_for_image(images[n].image_id) == len(keypoints[n])
    finally:
        db.close()


# ---------------------------------------------------------------------------------------------
# end to end on real KITTI frames

FAST = {"show_progress": False}


@pytest.fixture(scope="module")
def nielsen(shared_data: Path):
    from vo.datasets import open_sequence

    path = shared_data / "kitti_seq2_nielsen"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    return open_sequence(path)


@pytest.mark.slow
def test_kitti_seq2_end_to_end_ate_below_bound(nielsen) -> None:
    from vo.metrics import ate, scale_consistency

    traj = run_colmap(nielsen, ColmapOptions(**FAST))
    assert len(traj) == len(nielsen) and traj.backend == "colmap"
    assert traj.is_valid.all()
    v = traj.is_valid
    np.testing.assert_allclose(traj.T_world_cam[0], np.eye(4), atol=1e-9)
    err = ate(traj.times_s[v], traj.positions_m[v], nielsen.ground_truth.positions_m[v])
    # measured 0.086 % of the 51.8 m path with calibrated_rotations (0.150 % without, upright
    # SIFT; 0.17 % oriented; KITTI 01 highway; 0.61 % with fixed intrinsics)
    assert err.rmse_pct < 0.15
    # measured 0.0053 with upright SIFT (0.012 oriented, bench_vo, idle machine)
    assert scale_consistency(traj.positions_m[v], nielsen.ground_truth.positions_m[v]) < 0.03
    assert (traj.n_tracked[v] > 50).all() and (traj.n_inliers[v][1:] > 50).all()
    # forward driving: the camera moves along +z of the first camera
    assert traj.positions_m[-1, 2] > 0


@pytest.mark.slow
def test_black_frames_are_invalid_and_bridged(nielsen, tmp_path: Path) -> None:
    import cv2

    from vo.metrics import ate

    seq = nielsen.subset(0, 32)
    black = np.zeros((seq.intrinsics.height, seq.intrinsics.width), np.uint8)
    k = 12
    paths = list(seq.image_paths)
    for i in range(k, k + 6):
        paths[i] = tmp_path / f"black_{i:06d}.png"
        cv2.imwrite(str(paths[i]), black)
    seq = dataclasses.replace(seq, image_paths=paths)
    traj = run_colmap(seq, ColmapOptions(**FAST))
    expected = np.ones(len(seq), bool)
    expected[k : k + 6] = False
    np.testing.assert_array_equal(traj.is_valid, expected)
    assert (traj.n_tracked[~expected] == 0).all()
    # one model across the gap: the bridged centres lie between the neighbours' centres
    z = traj.positions_m[:, 2]
    assert np.all(np.diff(z[k - 1 : k + 7]) > 0)
    v = traj.is_valid
    err = ate(traj.times_s[v], traj.positions_m[v], seq.ground_truth.positions_m[v])
    # measured 0.105 % on the valid frames of this 32-frame excerpt with calibrated_rotations
    # (0.163 % without; 0.12 % with oriented SIFT)
    assert err.rmse_pct < 0.2


# ---------------------------------------------------------------------------------------------
# end to end on a generated drive


@pytest.mark.slow
def test_generated_drive_from_rest_end_to_end(tmp_path: Path) -> None:
    """A 60-frame generated drive that starts from rest (little parallax at first), end to end.

    Before the image ids were renumbered in frame order, fresh runs on these frames could split
    the drive into several models (42 of 60 frames valid in one such run); now every run gives
    the same poses.
    """
    from vo.datasets import open_sequence
    from vo.metrics import ate, scale_consistency
    from vo.synth import DriveConfig, generate

    folder = generate(DriveConfig(frames=60, seed=7), tmp_path / "drive", progress=False)
    seq = open_sequence(folder)
    traj = run_colmap(seq, ColmapOptions(**FAST))
    assert traj.is_valid.all()
    assert (traj.n_tracked > 100).all()  # measured >= 268 (upright SIFT; >= 257 oriented)
    np.testing.assert_allclose(traj.T_world_cam[0], np.eye(4), atol=1e-9)
    ref = seq.exact_ground_truth.positions_m
    err = ate(seq.times_s, traj.positions_m, ref, align="sim3")
    # measured with oriented SIFT in 3 fresh processes (generator version 2, seed 7), identical
    # poses each time: 0.042 % of the 10.1 m path, scale CV 0.0085, 38-41 CPU s (about 35 s on 2
    # idle cores); with upright SIFT 0.045 %, CV 0.0108, the same with calibrated_rotations
    # (0.0449 against 0.0448 %)
    assert err.rmse_pct < 0.1
    assert scale_consistency(traj.positions_m, ref) < 0.02


# ---------------------------------------------------------------------------------------------
# ground scale: the camera height above the road held constant


def _road_in_camera(
    rng: np.random.Generator, height: float, n: int = 60, noise: float = 0.0
) -> np.ndarray:
    """Road points (n, 3) ahead of a level camera `height` above it, plus clutter above the road.

    `noise` is the road points' height scatter as a share of `height`.
    """
    road = np.c_[
        rng.uniform(-2, 2, n),
        height * (1.0 + noise * rng.standard_normal(n)),
        rng.uniform(3, 15, n) * height,
    ]
    clutter = np.c_[rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.8, 20), rng.uniform(3, 10, 20)]
    return np.vstack([road, clutter * height])


def test_smooth_log_heights_ignores_outliers_and_gaps() -> None:
    frames = np.arange(100)
    heights = np.full(100, 2.0)
    heights[[10, 11, 50]] = [2.6, 1.5, 9.0]  # wrong road planes
    heights[60:75] = np.nan  # no road seen
    out = _smooth_log_heights(frames, heights, median_frames=31, mean_frames=9)
    np.testing.assert_allclose(out, np.log(2.0), atol=1e-12)
    with pytest.raises(ReconstructionError, match="height"):
        _smooth_log_heights(frames, np.full(100, np.nan), 31, 9)


def test_hold_ground_scale_straightens_a_scale_creep() -> None:
    """A drive whose map scale creeps 0.3 % per frame, with the road seen in that creeping scale."""
    rng = np.random.default_rng(5)
    n = 200
    yaw = np.cumsum(np.r_[0.0, np.full(n - 1, 0.01)])  # a steady left curve
    T_true = np.tile(np.eye(4), (n, 1, 1))
    T_true[:, :3, :3] = Rotation.from_euler("y", -yaw[:, None]).as_matrix()
    steps = np.c_[np.sin(-yaw[:-1]), np.zeros(n - 1), np.cos(yaw[:-1])]  # 1 m along the heading
    T_true[1:, :3, 3] = np.cumsum(steps, axis=0)
    creep = np.exp(0.003 * np.arange(n))  # map units per metre at each frame
    T_est = T_true.copy()
    T_est[1:, :3, 3] = np.cumsum(np.sqrt(creep[:-1] * creep[1:])[:, None] * steps, axis=0)
    o = ColmapOptions()
    heights = np.array(
        [
            _ground_height_of(creep[i] * _road_in_camera(rng, 1.65, noise=0.01), o, i)
            for i in range(n)
        ]
    )
    heights[rng.choice(n, 10, replace=False)] = np.nan  # frames without a road plane
    out, k = _hold_ground_scale(T_est, np.arange(n), heights, median_frames=31, mean_frames=9)
    np.testing.assert_array_equal(out[:, :3, :3], T_est[:, :3, :3])  # rotations untouched
    length = np.linalg.norm(np.diff(out[:, :3, 3], axis=0), axis=1)
    before = np.linalg.norm(np.diff(T_est[:, :3, 3], axis=0), axis=1)
    assert before[-20:].mean() / before[:20].mean() > 1.7  # the creep
    ratio = length / np.median(length)
    # steady to 1 % (measured 0.41 %: the road points scatter 1 %, the ends have short windows)
    assert np.abs(ratio - 1).max() < 0.01
    assert k.shape == (n - 1,)


def _ground_height_of(Xc: np.ndarray, o: ColmapOptions, i: int) -> float:
    from vo._ground import ground_height

    h = ground_height(
        Xc,
        np.random.default_rng(i),
        min_points=o.ground_min_points,
        min_depression_deg=o.ground_min_depression_deg,
        max_tilt_deg=o.ground_max_tilt_deg,
        max_lateral_ratio=o.ground_max_lateral_ratio,
        inlier_ratio=o.ground_inlier_ratio,
    )
    return np.nan if h is None else h


def test_image_heights_reads_the_road_under_each_registered_frame() -> None:
    import pycolmap

    rng = np.random.default_rng(6)
    rec = _model(pycolmap, (700.0, 700.0), 0, 0)
    road = _road_in_camera(rng, 1.65)  # in the first camera = world frame
    for k in range(2):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([0.0, 0.0, -2.0 * k]))
        image = pycolmap.Image(
            name=f"{40 + k:06d}.png",
            keypoints=np.zeros((len(road), 2)),
            camera_id=1,
            image_id=k + 1,
        )
        rec.add_image_with_trivial_frame(image, pose)
    for j, X in enumerate(road):
        track = pycolmap.Track()
        track.add_element(1, j)
        track.add_element(2, j)
        rec.add_point3D(X, track)
    heights = _image_heights(rec, ColmapOptions())
    assert sorted(heights) == [40, 41]  # the second camera 2 units ahead sees the same road
    np.testing.assert_allclose([heights[40], heights[41]], [1.65, 1.65], rtol=1e-9)


def test_join_pieces_carries_heights_in_the_base_units() -> None:
    rng = np.random.default_rng(7)
    truth = _poses_on_a_line(30, rng)
    moved = _transform(_random_sim3(rng, 0.4), truth)  # piece b is mapped at 0.4x the scale
    a = _Piece({i: truth[i] for i in range(20)}, dict.fromkeys(range(20), 1), "a")
    a.heights = dict.fromkeys(range(20), 1.65)
    b = _Piece({i: moved[i] for i in range(15, 30)}, dict.fromkeys(range(15, 30), 1), "b")
    b.heights = dict.fromkeys(range(15, 30), 0.4 * 1.65)
    joined, _ = _join_pieces([a, b], min_shared=3)
    np.testing.assert_allclose([joined.heights[i] for i in range(30)], 1.65, rtol=1e-9)


# ---------------------------------------------------------------------------------------------
# rotations at the calibrated focal


def _turning_drive(yaw_steps: np.ndarray, pitch_steps: np.ndarray) -> np.ndarray:
    """Poses (n, 4, 4) of a camera that steps 1 unit forward (its own z) then turns each frame."""
    n = yaw_steps.size + 1
    T = np.tile(np.eye(4), (n, 1, 1))
    for j in range(n - 1):
        step = Rotation.from_rotvec([pitch_steps[j], yaw_steps[j], 0.0]).as_matrix()
        T[j + 1, :3, :3] = T[j, :3, :3] @ step
        T[j + 1, :3, 3] = T[j, :3, 3] + T[j, :3, :3] @ np.array([0.1, 0.0, 1.0])
    return T


def test_calibrated_rotations_undo_the_turn_of_a_low_focal() -> None:
    """A 94 deg turn that a model with a 3.2 % low fx (and 5 % low fy) maps 1/0.968 too wide."""
    yaw = np.r_[np.zeros(20), np.full(60, np.deg2rad(94.0) / 60), np.zeros(20)]
    pitch = np.deg2rad(0.05) * np.sin(np.arange(100) / 7.0)
    truth = _turning_drive(yaw, pitch)
    rx, ry = 684.5 / 707.0, 672.0 / 707.0
    mapped = _turning_drive(yaw / rx, pitch / ry)
    heading = Rotation.from_matrix(mapped[-1, :3, :3]).magnitude()
    assert np.rad2deg(heading) > 96.5  # the turn comes out too wide
    out = _calibrated_rotations(mapped, rx, ry)
    np.testing.assert_allclose(out, truth, atol=1e-9)
    np.testing.assert_allclose(_calibrated_rotations(truth, 1.0, 1.0), truth, atol=1e-12)


def test_piece_at_calibrated_focal_uses_its_own_refined_focal() -> None:
    yaw = np.full(30, np.deg2rad(1.0))
    truth = _turning_drive(yaw, np.zeros(30))
    mapped = _turning_drive(yaw / 0.95, np.zeros(30))
    piece = _Piece({i + 7: T for i, T in enumerate(mapped)}, dict.fromkeys(range(7, 38), 1), "p")
    piece.focal = (0.95 * 707.0, 707.0)
    out = _piece_at_calibrated_focal(piece, (707.0, 707.0))
    assert out.focal == (707.0, 707.0) and sorted(out.T_world_cam) == list(range(7, 38))
    np.testing.assert_allclose(
        np.stack([out.T_world_cam[i] for i in range(7, 38)]), truth, atol=1e-9
    )
    piece.focal = None  # a piece with no model camera is left as it is
    assert _piece_at_calibrated_focal(piece, (707.0, 707.0)) is piece


@pytest.mark.slow
def test_kitti05_turn_end_to_end(shared_data: Path) -> None:
    """kitti05_f0-299: a 94 deg right turn driven slowly, where the refined focal widened it."""
    from vo.datasets import open_sequence
    from vo.metrics import ate

    path = shared_data / "kitti05_f0-299"
    if not path.is_dir():
        pytest.skip(f"{path} not found")
    seq = open_sequence(path)
    traj = run_colmap(seq, ColmapOptions(**FAST))
    assert traj.is_valid.all()
    err = ate(traj.times_s, traj.positions_m, seq.ground_truth.positions_m, align="sim3")
    # measured 0.192 % of the 231 m path (bench_vo 0.19 %; 0.496 % without calibrated_rotations)
    assert err.rmse_pct < 0.3
    turn = Rotation.from_matrix(traj.T_world_cam[90, :3, :3].T @ traj.T_world_cam[170, :3, :3])
    # measured 92.65 deg (ground truth 93.17 deg; 95.62 deg without calibrated_rotations)
    assert abs(np.rad2deg(turn.magnitude()) - 93.17) < 1.5
