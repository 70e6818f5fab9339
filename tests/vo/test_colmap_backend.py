"""Tests of the pycolmap backend: options, the joining geometry, and end-to-end KITTI runs."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vo.errors import ReconstructionError
from vo.reconstruct.colmap import (
    ColmapOptions,
    _calibrated_rotations,
    _chunks,
    _focal_change,
    _join_pieces,
    _map_all,
    _map_chunks,
    _order_image_ids,
    _pairs,
    _Piece,
    _piece_at_calibrated_focal,
    _pieces_from_models,
    _sim3_from_poses,
    run_colmap,
)
from vo.reconstruct.types import bridge_invalid_poses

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
        ("map_workers", 0),
        ("map_workers", -2),
        ("map_workers", 2.0),
        ("refine_intrinsics", "yes"),
        ("vocab_tree_path", 3),
        ("max_focal_change", 0.0),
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


def _matched_workdir(pycolmap: object, seq, work: Path, o: ColmapOptions) -> tuple[list, list]:
    """`work` with images, features and matches of `seq` (the backend's own stages 1-3)."""
    from vo.reconstruct import colmap

    (work / "images").mkdir()
    names = colmap._link_images(seq, work / "images")
    with colmap._quiet_colmap(pycolmap):
        colmap._extract(pycolmap, work / "database.db", work / "images", names, seq, o)
        _order_image_ids(pycolmap, work / "database.db", names)
        _, usable = colmap._match(pycolmap, work / "database.db", work, names, o)
    return names, usable


def test_chunks_mapped_concurrently_give_the_sequential_poses(nielsen, tmp_path: Path) -> None:
    """Two chunks of 32 real frames mapped at once: the sequential models, in chunk order.

    The same frames, tracks and focal lengths; the poses within 1e-6 (bit-equal in every run
    so far on these frames; concurrent mapping of kitti05's chunks moved them by up to 7e-6).
    """
    import pycolmap

    from vo.reconstruct import colmap

    seq = nielsen.subset(0, 32)
    o = ColmapOptions(chunk_size=18, chunk_overlap=6, **FAST)
    names, usable = _matched_workdir(pycolmap, seq, tmp_path, o)
    focal0 = (float(seq.intrinsics.fx), float(seq.intrinsics.fy))
    runs = {}
    with colmap._quiet_colmap(pycolmap):
        for workers in (1, 2):
            o_w = dataclasses.replace(o, map_workers=workers)
            runs[workers] = _map_chunks(pycolmap, tmp_path, names, usable, focal0, "s", o_w)
    assert (tmp_path / "database.1.db").is_file()  # the second worker mapped on its own copy
    assert [p.label for p in runs[1]] == [p.label for p in runs[2]]
    assert {p.label.split(" model")[0] for p in runs[1]} == {"chunk 0 [0, 18)", "chunk 1 [12, 32)"}
    for seq_piece, par_piece in zip(runs[1], runs[2], strict=True):
        assert len(seq_piece) >= 15 and seq_piece.T_world_cam.keys() == par_piece.T_world_cam.keys()
        for i, T in seq_piece.T_world_cam.items():
            np.testing.assert_allclose(par_piece.T_world_cam[i], T, rtol=0, atol=1e-6)
        assert seq_piece.n_tracked == par_piece.n_tracked
        np.testing.assert_allclose(par_piece.focal, seq_piece.focal, rtol=1e-6)


def test_map_all_returns_results_in_job_order() -> None:
    import pycolmap

    def map_one(c: int, names: list[str], cancel: object) -> dict:
        time.sleep(0.2 if c == 0 else 0.0)  # chunk 0 finishes last
        return {"chunk": c, "names": names}

    jobs = [(c, [f"{c}.png"]) for c in range(3)]
    out = _map_all(pycolmap, map_one, jobs, workers=2)
    assert out == [{"chunk": c, "names": [f"{c}.png"]} for c in range(3)]


def test_map_all_raises_the_failure_and_cancels_the_other_chunks() -> None:
    """A chunk that fails surfaces with its own exception; the running chunks are cancelled."""
    import pycolmap

    started, cancelled = [], []

    def map_one(c: int, names: list[str], cancel: object) -> dict:
        started.append(c)
        if c == 1:
            raise ReconstructionError("chunk 1 failed")
        deadline = time.monotonic() + 20.0
        while not cancel.is_cancelled:  # as pycolmap's mapper polls its token
            if time.monotonic() > deadline:
                return {}
            time.sleep(0.01)
        cancelled.append(c)
        raise InterruptedError("Operation cancelled")  # what a cancelled pycolmap mapping raises

    t0 = time.perf_counter()
    with pytest.raises(ReconstructionError, match="chunk 1 failed"):
        _map_all(pycolmap, map_one, [(c, []) for c in range(4)], workers=2)
    assert time.perf_counter() - t0 < 10.0  # not the 20 s an uncancelled chunk would wait
    assert 0 in cancelled and 3 not in started
    assert sorted(cancelled) == sorted(set(started) - {1})


@pytest.mark.slow
def test_kitti_seq2_end_to_end_ate_below_bound(nielsen) -> None:
    from vo.metrics import ate, scale_consistency

    traj = run_colmap(nielsen, ColmapOptions(**FAST))
    assert len(traj) == len(nielsen) and traj.backend == "colmap"
    assert traj.is_valid.all()
    v = traj.is_valid
    np.testing.assert_allclose(traj.T_world_cam[0], np.eye(4), atol=1e-9)
    err = ate(traj.times_s[v], traj.positions_vo[v], nielsen.ground_truth.positions_m[v])
    # well within the 1 % target; a broken backend (wrong focal handling, bad join) gives > 1 %
    assert err.rmse_pct < 0.5
    assert scale_consistency(traj.positions_vo[v], nielsen.ground_truth.positions_m[v]) < 0.03
    assert (traj.n_tracked[v] > 50).all() and (traj.n_inliers[v][1:] > 50).all()
    # forward driving: the camera moves along +z of the first camera
    assert traj.positions_vo[-1, 2] > 0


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
    z = traj.positions_vo[:, 2]
    assert np.all(np.diff(z[k - 1 : k + 7]) > 0)
    v = traj.is_valid
    err = ate(traj.times_s[v], traj.positions_vo[v], seq.ground_truth.positions_m[v])
    # the gap must not break the model: within the target, far below a broken join's > 1 %
    assert err.rmse_pct < 0.5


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
    assert (traj.n_tracked > 100).all()
    np.testing.assert_allclose(traj.T_world_cam[0], np.eye(4), atol=1e-9)
    ref = seq.exact_ground_truth.positions_m
    err = ate(seq.times_s, traj.positions_vo, ref, align="sim3")
    # a short generated drive: well within the target, far below a broken backend's > 1 %
    assert err.rmse_pct < 0.5
    assert scale_consistency(traj.positions_vo, ref) < 0.05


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
    err = ate(traj.times_s, traj.positions_vo, seq.ground_truth.positions_m, align="sim3")
    # the bounds separate the feature under test from its absence: without calibrated_rotations
    # the refined focal widens the turn by ~2.5 deg and the ATE is ~0.5 % (docs/decisions.md)
    assert err.rmse_pct < 0.35
    turn = Rotation.from_matrix(traj.T_world_cam[90, :3, :3].T @ traj.T_world_cam[170, :3, :3])
    assert abs(np.rad2deg(turn.magnitude()) - 93.17) < 1.5
