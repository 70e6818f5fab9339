from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.vo.helpers import write_capture, write_kitti
from vo.datasets import Intrinsics, Sequence, detect_layout, open_sequence
from vo.errors import RecordingError, VoError
from vo.sensors.wheel import pulse_spacing_m

# ----------------------------------------------------------------------------- shared real data

REAL = [
    # (folder, frames, width, height, README path length m)
    ("kitti00_f0-299", 300, 1241, 376, 216.2),
    ("kitti05_f0-299", 300, 1226, 370, 231.3),
    ("kitti_seq2_nielsen", 51, 1241, 376, 51.8),
]


@pytest.mark.parametrize(("name", "n", "w", "h", "length_m"), REAL, ids=[r[0] for r in REAL])
def test_shared_kitti_sequences_load_with_metric_ground_truth(shared_data, name, n, w, h, length_m):
    seq = open_sequence(shared_data / name)
    assert seq.layout == "kitti" and len(seq) == n and seq.has_images
    assert (seq.intrinsics.width, seq.intrinsics.height) == (w, h)
    img = seq.frame(n - 1)
    assert img.shape == (h, w) and img.dtype == np.uint8
    gt = seq.ground_truth
    assert gt is not None and gt.source == "poses" and len(gt) == n
    assert gt.path_length_m == pytest.approx(length_m, abs=0.5)
    np.testing.assert_allclose(gt.xz_m, gt.positions_m[:, [0, 2]])
    np.testing.assert_allclose(gt.positions_m[0], 0.0, atol=1e-6)
    assert np.all(np.diff(seq.times_s) > 0)


def test_nielsen_excerpt_uses_nominal_frame_period(shared_data):
    seq = open_sequence(shared_data / "kitti_seq2_nielsen")
    np.testing.assert_allclose(seq.times_s, 0.1036 * np.arange(51))
    assert seq.intrinsics.fx == pytest.approx(718.856)


def test_comma2k19_wheel_distance_agrees_with_gnss_distance(shared_data):
    seq = open_sequence(shared_data / "comma2k19_ex1")
    assert seq.layout == "comma2k19" and not seq.has_images and len(seq) == 1200
    with pytest.raises(RecordingError, match="no images"):
        seq.frame(0)
    gt, wheel = seq.ground_truth, seq.wheel
    assert gt is not None and wheel is not None
    # compare over the span both cover
    t0, t1 = max(gt.times_s[0], wheel.times_s[0]), min(gt.times_s[-1], wheel.times_s[-1])
    inside = (gt.times_s >= t0) & (gt.times_s <= t1)
    gt_dist = np.linalg.norm(np.diff(gt.positions_m[inside], axis=0), axis=1).sum()
    wheel_dist = np.interp(t1, wheel.times_s, wheel.distance_m) - np.interp(
        t0, wheel.times_s, wheel.distance_m
    )
    assert gt_dist > 900  # ~1 km in one minute: the ECEF -> ENU conversion gives metres
    # stated tolerance: CAN wheel speeds are calibrated to about 1-2 %
    assert abs(wheel_dist - gt_dist) / gt_dist < 0.02
    assert np.abs(gt.positions_m[:, 2]).max() < 50  # ENU up stays small on a road


def test_fingerprint_is_stable_and_changes_with_content(shared_data, tmp_path):
    a = open_sequence(shared_data / "kitti_seq2_nielsen")
    b = open_sequence(shared_data / "kitti_seq2_nielsen")
    assert a.fingerprint() == b.fingerprint()
    assert a.subset(0, 10).fingerprint() != a.fingerprint()
    assert a.fingerprint() != open_sequence(shared_data / "kitti00_f0-299").fingerprint()


def test_subset_keeps_metadata_and_slices_ground_truth(shared_data):
    seq = open_sequence(shared_data / "kitti00_f0-299")
    sub = seq.subset(10, 20)
    assert len(sub) == 10 and sub.image_paths == seq.image_paths[10:20]
    np.testing.assert_array_equal(sub.ground_truth.times_s, seq.times_s[10:20])
    np.testing.assert_array_equal(sub.ground_truth.positions_m, seq.ground_truth.positions_m[10:20])
    np.testing.assert_array_equal(sub.frame(0), seq.frame(10))
    assert sub.intrinsics == seq.intrinsics
    with pytest.raises(ValueError, match="subset"):
        seq.subset(5, 5)


def test_frames_iterates_lazily(shared_data):
    seq = open_sequence(shared_data / "kitti_seq2_nielsen")
    it = seq.frames(3, 5)
    assert [f.shape for f in it] == [(376, 1241)] * 2


# ----------------------------------------------------------------------------- capture format


def test_capture_round_trip(tmp_path):
    truth = write_capture(tmp_path / "drive", n=8)
    seq = open_sequence(tmp_path / "drive")
    assert seq.layout == "capture" and len(seq) == 8
    np.testing.assert_allclose(seq.times_s, truth["times_s"], atol=1e-6)
    assert seq.intrinsics.K[0, 0] == 350.0 and seq.intrinsics.width == 32
    assert seq.frame(0).shape == (24, 32)
    np.testing.assert_array_equal(seq.wheel.distance_m, truth["distance_m"])
    assert seq.wheel.magnets == 8 and seq.wheel.pulse_spacing_m == pulse_spacing_m(8, 0.632)
    # GPS (exact here) interpolated to image times, ENU at the camera.yaml origin
    gt = seq.ground_truth
    assert gt.source == "gps" and seq.gps_fixes is not None and seq.gps_fixes.n_skipped == 0
    np.testing.assert_allclose(gt.xz_m, truth["enu_m"][:, :2], atol=0.01)
    exact = seq.exact_ground_truth
    assert exact.source == "exact"
    np.testing.assert_allclose(exact.positions_m, truth["enu_m"], atol=1e-9)
    np.testing.assert_allclose(exact.T_world_cam[0, :3, 2], [0, 1, 0], atol=1e-9)  # looks north


def test_capture_writer_png_reads_back_the_exact_pixels(tmp_path):
    from vo.datasets.capture import CaptureWriter

    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, size=(37, 53), dtype=np.uint8)
    bgr = rng.integers(0, 256, size=(37, 53, 3), dtype=np.uint8)
    writer = CaptureWriter(tmp_path)
    writer.image(0, gray)
    writer.image(1, bgr)
    back_gray = cv2.imread(str(writer.image_path(0)), cv2.IMREAD_UNCHANGED)
    back_bgr = cv2.imread(str(writer.image_path(1)), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(back_gray, gray)
    np.testing.assert_array_equal(back_bgr, bgr)


def test_capture_reads_gps_csv_and_colour_images(tmp_path):
    truth = write_capture(tmp_path / "d", n=5, gps="csv", colour=True)
    seq = open_sequence(tmp_path / "d")
    assert seq.metadata["gps_file"] == "gps.csv"
    np.testing.assert_allclose(
        seq.ground_truth.xz_m, truth["enu_m"][:, :2], atol=1e-5
    )  # 1 us times
    img = seq.frame(2)
    assert img.ndim == 2 and img.dtype == np.uint8


def test_simulated_wheel_matches_quantised_ground_truth_distance(tmp_path):
    truth = write_capture(tmp_path / "d", n=10)
    seq = open_sequence(tmp_path / "d").with_simulated_wheel()
    p = pulse_spacing_m(8, 0.632)
    np.testing.assert_allclose(seq.wheel.distance_m, np.floor(truth["true_distance_m"] / p) * p)


def test_detect_layout_and_errors(tmp_path):
    write_kitti(tmp_path / "07")
    assert detect_layout(tmp_path / "07") == "kitti"
    with pytest.raises(RecordingError, match="unknown recording layout"):
        detect_layout(tmp_path)
    with pytest.raises(RecordingError, match="not found"):
        open_sequence(tmp_path / "nope")
    assert issubclass(RecordingError, VoError)


def test_official_kitti_layout_reads_prefixed_calib_and_poses_folder(tmp_path):
    z = write_kitti(tmp_path / "07", n=4)
    seq = open_sequence(tmp_path / "07")
    assert seq.intrinsics == Intrinsics(700.0, 700.0, 10.0, 5.0, 20, 10)
    np.testing.assert_allclose(seq.ground_truth.xz_m[:, 1], z)
    np.testing.assert_allclose(seq.times_s, 0.1 * np.arange(4))


def _capture(tmp_path, **kw):
    root = tmp_path / "d"
    write_capture(root, **kw)
    return root


def test_unequal_counts_of_images_times_distances(tmp_path):
    root = _capture(tmp_path)
    (root / "times.txt").write_text("".join(f"{36000 + i}\n" for i in range(5)))
    with pytest.raises(RecordingError, match=r"times\.txt: 5 times but 6 images"):
        open_sequence(root)
    root = _capture(tmp_path / "b")
    (root / "distances.txt").write_text("0\n1\n")
    with pytest.raises(RecordingError, match=r"distances\.txt: 2 distances but 6 images"):
        open_sequence(root)


def test_times_going_backwards_names_the_line(tmp_path):
    root = _capture(tmp_path)
    (root / "times.txt").write_text("1.0\n2.0\n3.0\n2.5\n4.0\n5.0\n")
    with pytest.raises(
        RecordingError, match=r"times\.txt:4: image times goes backwards \(2\.5 after 3\.0\)"
    ):
        open_sequence(root)
    (root / "times.txt").write_text("1.0\n2.0\nfoo\n2.5\n4.0\n5.0\n")
    with pytest.raises(RecordingError, match=r"times\.txt:3: not a number"):
        open_sequence(root)


def test_decreasing_distance_names_the_line(tmp_path):
    root = _capture(tmp_path)
    (root / "distances.txt").write_text("0\n0.2\n0.5\n0.4\n0.6\n0.7\n")
    with pytest.raises(RecordingError, match=r"distances\.txt:4: cumulative distance goes back"):
        open_sequence(root)


def test_nmea_bad_checksums_are_counted_and_all_bad_is_fatal(tmp_path):
    root = _capture(tmp_path)
    lines = (root / "gps.nmea").read_text().splitlines()
    lines[0] = lines[0][:-2] + "00"
    (root / "gps.nmea").write_text("\n".join(lines))
    seq = open_sequence(root)
    assert seq.gps_fixes.n_skipped == 1
    (root / "gps.nmea").write_text("\n".join(s[:-2] + "00" for s in lines))
    with pytest.raises(RecordingError, match=r"gps\.nmea: no valid GPS fix"):
        open_sequence(root)


def test_missing_or_unreadable_image_names_the_path(tmp_path):
    root = _capture(tmp_path)
    seq = open_sequence(root)
    (root / "images" / "000003.png").unlink()
    with pytest.raises(RecordingError, match=r"000003\.png: missing image \(frame 3"):
        seq.frame(3)
    (root / "images" / "000004.png").write_bytes(b"not a png")
    with pytest.raises(RecordingError, match=r"000004\.png: unreadable image"):
        seq.frame(4)


def test_gps_not_overlapping_images_in_time(tmp_path):
    root = _capture(tmp_path, t0_s=50000.0)
    (root / "times.txt").write_text("".join(f"{60000 + i}\n" for i in range(6)))
    with pytest.raises(RecordingError, match="does not overlap the images in time"):
        open_sequence(root)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("fx: 350.0", "fx: abc"), r"camera\.yaml:1: field 'fx' must be a number"),
        (("fy: 350.0\n", ""), r"camera\.yaml: missing field 'fy'"),
        (("width: 32", "width: 0"), r"camera\.yaml:5: field 'width' must be a positive integer"),
        (("width: 32", "width: 32.5"), r"field 'width' must be a positive integer"),
        (
            ("distortion:\n", "distortion:\n- 0.1\n- 0.1\n"),
            r"camera\.yaml:7: field .distortion. must hold",
        ),
        (("fx: 350.0", "fx: -3.0"), r"fx must be a positive number"),
        (("fx: 350.0", "fx: [350"), r"camera\.yaml:\d+: invalid YAML"),
        (("latitude: 20.5472", "latitude: 99.0"), r"gps_origin"),
    ],
    ids=[
        "non-number",
        "missing",
        "zero-width",
        "float-width",
        "distortion",
        "negative-fx",
        "yaml",
        "origin",
    ],  # fmt: skip
)
def test_malformed_camera_yaml_fields(tmp_path, edit, match):
    root = _capture(tmp_path)
    text = (root / "camera.yaml").read_text()
    assert edit[0] in text
    (root / "camera.yaml").write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(RecordingError, match=match):
        open_sequence(root)


def test_image_size_mismatch_with_camera_yaml_is_reported(tmp_path):
    root = _capture(tmp_path)
    text = (root / "camera.yaml").read_text().replace("height: 24", "height: 30")
    (root / "camera.yaml").write_text(text)
    with pytest.raises(RecordingError, match="intrinsics state 32x30"):
        open_sequence(root).frame(0)


def test_tum_layout_associates_ground_truth(tmp_path):
    import cv2

    root = tmp_path / "rgbd_dataset_freiburg1_xyz"
    (root / "rgb").mkdir(parents=True)
    lines = ["# color images", "# timestamp filename"]
    for i in range(4):
        cv2.imwrite(str(root / "rgb" / f"{i}.png"), np.full((8, 10, 3), 40 * i, np.uint8))
        lines.append(f"{100.0 + 0.5 * i:.6f} rgb/{i}.png")
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    gt = [f"{100.25 + 0.1 * k:.4f} {0.1 * k} 0 0 0 0 0 1" for k in range(20)]
    (root / "groundtruth.txt").write_text("# ground truth\n" + "\n".join(gt) + "\n")
    seq = open_sequence(root)
    assert seq.layout == "tum" and len(seq) == 4
    assert seq.intrinsics.fx == pytest.approx(517.3)
    # image 0 (t=100.0) precedes the ground truth: the others are interpolated exactly
    np.testing.assert_allclose(seq.ground_truth.times_s, [100.5, 101.0, 101.5])
    np.testing.assert_allclose(seq.ground_truth.xz_m[:, 0], [0.25, 0.75, 1.25], atol=1e-9)
    assert seq.frame(3).shape == (8, 10)


def test_sequence_is_the_public_type(shared_data):
    from vo import Sequence as Exported
    from vo import open_sequence as exported_open

    assert Exported is Sequence
    assert isinstance(exported_open(shared_data / "kitti_seq2_nielsen"), Sequence)


def test_missing_image_folder_is_reported(tmp_path):
    root = _capture(tmp_path)
    shutil.rmtree(root / "images")
    (root / "images").mkdir()
    with pytest.raises(RecordingError, match="no images"):
        open_sequence(root)


def test_gps_gap_is_logged(tmp_path, caplog):
    import logging

    root = _capture(tmp_path, n=40, dt_s=0.25)  # 10 s of images, 1 Hz GPS
    lines = (root / "gps.nmea").read_text().splitlines()
    (root / "gps.nmea").write_text("\n".join(lines[:4] + lines[16:]))  # drop 6 fixes
    with caplog.at_level(logging.WARNING, logger="vo.datasets"):
        seq = open_sequence(root)
    assert "GPS gap of 7.0 s" in caplog.text
    assert len(seq.ground_truth) == 40


def test_images_sort_by_name_with_numbers_compared_as_numbers(tmp_path):
    from vo.datasets.base import list_images

    for name in ("10.png", "2.png", "1.png", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_images(tmp_path)] == ["1.png", "2.png", "10.png"]


def test_cli_prints_a_summary_and_fails_cleanly(tmp_path, capsys):
    from vo.datasets import main

    write_capture(tmp_path / "d", n=5)
    assert main([str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "layout: capture" in out and "frames: 5" in out and "gps_fixes:" in out
    assert main([str(tmp_path)]) == 2
    assert "unknown recording layout" in capsys.readouterr().err


def test_binary_times_txt_is_a_named_recording_error(tmp_path):
    root = _capture(tmp_path)
    (root / "times.txt").write_bytes(b"\xff\xfe1.0\n\x00\x012.0\n")
    with pytest.raises(RecordingError, match=r"times\.txt: image times is not a text file"):
        open_sequence(root)
    (root / "times.txt").write_bytes("1.0\n2.0\n".encode("utf-16"))
    with pytest.raises(RecordingError, match=r"times\.txt: image times is not"):
        open_sequence(root)


def test_principal_point_outside_the_image_is_refused(tmp_path):
    # bound: 0 <= cx <= width, 0 <= cy <= height
    root = _capture(tmp_path, width=32, height=24)
    cam = (root / "camera.yaml").read_text()
    (root / "camera.yaml").write_text(cam.replace("cx: 16.0", "cx: 5000"))
    with pytest.raises(RecordingError, match=r"camera\.yaml:\d+: field 'cx' = 5000 lies outside"):
        open_sequence(root)
    (root / "camera.yaml").write_text(cam.replace("cy: 12.0", "cy: -1"))
    with pytest.raises(RecordingError, match=r"field 'cy' = -1 lies outside the image"):
        open_sequence(root)
    (root / "camera.yaml").write_text(cam.replace("cx: 16.0", "cx: 32"))
    assert open_sequence(root).intrinsics.cx == 32.0  # the edge itself is allowed


def _shift_times(root, fn):
    t = np.loadtxt(root / "times.txt")
    (root / "times.txt").write_text("".join(f"{float(fn(x))!r}\n" for x in t))
    return t


def test_relative_times_load_when_the_offset_is_declared(tmp_path):
    root = _capture(tmp_path)
    t = _shift_times(root, lambda x: x - 36000.0)  # seconds from the start of the recording
    with pytest.raises(RecordingError) as err:
        open_sequence(root)
    msg = str(err.value)
    assert "does not overlap the images in time" in msg
    assert "clock 'utc_seconds_of_day' (assumed" in msg and "'time_offset_s'" in msg
    cam = (root / "camera.yaml").read_text()
    (root / "camera.yaml").write_text(cam + "time_offset_s: 36000.0\n")
    seq = open_sequence(root)
    np.testing.assert_allclose(seq.times_s, t)
    assert seq.ground_truth is not None and seq.wheel is not None
    np.testing.assert_allclose(
        seq.wheel.pulse_times_s[0], np.loadtxt(root / "tacho_pulses.txt")[0] + 36000.0
    )
    (root / "camera.yaml").write_text(cam + "clock: relative\n")
    with pytest.raises(RecordingError, match=r"camera\.yaml:\d+: clock 'relative' needs the field"):
        open_sequence(root)
    (root / "camera.yaml").write_text(cam + "clock: gps\n")
    with pytest.raises(
        RecordingError, match=r"field 'clock' must be one of \['utc_seconds_of_day'"
    ):
        open_sequence(root)
    (root / "camera.yaml").write_text(cam + "clock: unix\ntime_offset_s: 5\n")
    with pytest.raises(RecordingError, match="applies to clock 'relative' only"):
        open_sequence(root)


def test_unix_epoch_times_are_detected(tmp_path):
    # bound: times >= 1e9 are Unix epoch seconds
    import datetime as dt

    root = _capture(tmp_path)
    midnight = dt.datetime(2014, 6, 1, tzinfo=dt.timezone.utc).timestamp()
    t = _shift_times(root, lambda x: x + midnight)
    seq = open_sequence(root)
    np.testing.assert_allclose(seq.times_s, t, atol=1e-6)
    assert seq.ground_truth is not None
    # declared the other way, the same file is refused with the clock named
    cam = (root / "camera.yaml").read_text()
    (root / "camera.yaml").write_text(cam + "clock: utc_seconds_of_day\n")
    with pytest.raises(RecordingError, match=r"not seconds since a UTC midnight, on clock"):
        open_sequence(root)


def test_gps_csv_latitude_200_is_refused(tmp_path):
    root = _capture(tmp_path, gps="csv")
    lines = (root / "gps.csv").read_text().splitlines()
    f = lines[2].split(",")
    f[1] = "200"
    lines[2] = ",".join(f)
    (root / "gps.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"gps\.csv:3: field 'latitude' is 200.0, outside"):
        open_sequence(root)


_CAPTURE_FILES = ("times.txt", "camera.yaml", "gps.csv", "distances.txt", "tacho.yaml")


@pytest.fixture(scope="module")
def capture_seed(tmp_path_factory):
    root = tmp_path_factory.mktemp("seed") / "d"
    write_capture(root, gps="csv")
    return root


@settings(
    max_examples=40,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(rng=st.randoms(use_true_random=False), name=st.sampled_from(_CAPTURE_FILES))
def test_mutated_capture_folder_opens_or_names_its_error(capture_seed, rng, name):
    # bound: 40 folders, one text file mutated in each; an opened recording has finite,
    # increasing times, a principal point on the image and GPS fixes within the valid ranges
    from tests.fuzz import fix_violations, mutate_text

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "d"
        shutil.copytree(capture_seed, root)
        text = (root / name).read_text()
        (root / name).write_bytes(mutate_text(text, rng).encode("latin-1", errors="replace"))
        try:
            seq = open_sequence(root)
        except VoError:
            return
    t = seq.times_s
    assert np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    k = seq.intrinsics
    assert 0 <= k.cx <= k.width and 0 <= k.cy <= k.height
    if seq.gps_fixes is not None:
        assert fix_violations(seq.gps_fixes) == []
        assert np.all(np.isfinite(seq.ground_truth.positions_m))
