"""Tests of the synthetic drive generator (vo.synth) and its renderer (vo.synth.render)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pynmea2
import pytest
from scipy.spatial.transform import Rotation

from vo.sensors.wheel import pulse_spacing_m
from vo.synth import PRESETS, DriveConfig, SynthError, gauss_markov, generate, generate_drive, main
from vo.synth import scene as _scene
from vo.synth.drive import _postprocess
from vo.synth.render import QuadScene, SceneError, SimpleIntrinsics, noise_texture, render_frame

TINY = dict(width=168, height=94, fx=87.5, fy=87.5, cx=84.0, cy=47.0, facade_textures=4)
CAM = SimpleIntrinsics(100.0, 100.0, 100.0, 100.0, 200, 200)


def _flat(level: int, size: int = 32) -> np.ndarray:
    return np.full((size, size), level, np.uint8)


def _files(folder):
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A 45-frame full-size drive with oncoming cars and cyclists."""
    config = DriveConfig(frames=45, seed=11, moving_cars_per_km=20.0, cyclists_per_km=10.0)
    return generate(config, tmp_path_factory.mktemp("synth") / "drive", progress=False), config


def _gt(folder):
    rows = np.loadtxt(folder / "groundtruth.txt")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, 3] = rows[:, 1:4]
    T[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    return rows[:, 0], T


# --------------------------------------------------------------------------------------------
# renderer


@pytest.mark.parametrize("near_first", [True, False])
def test_render_near_quad_hides_far_quad_in_any_order(near_first):
    scene = QuadScene()
    far, near = scene.add_texture(_flat(200)), scene.add_texture(_flat(50))
    quads = [
        ((-1, -1, 5), (1, -1, 5), (-1, 1, 5), near),
        ((-5, -5, 10), (5, -5, 10), (-5, 5, 10), far),
    ]
    for q in quads if near_first else quads[::-1]:
        scene.add_quad(*q)
    img, depth = render_frame(scene, np.eye(4), CAM, background=0, return_depth=True)
    # the near quad spans |u - 100| < 20 px, the far one |u - 100| < 50 px
    assert img[100, 100] == 50 and depth[100, 100] == pytest.approx(5.0, rel=1e-5)
    assert img[100, 130] == 200 and depth[100, 130] == pytest.approx(10.0, rel=1e-5)
    assert img[100, 160] == 0 and np.isinf(depth[100, 160])


def test_render_intersecting_quads_use_per_pixel_depth():
    # two planes crossing at z = 6: each must win on its own near side
    scene = QuadScene()
    a, b = scene.add_texture(_flat(60)), scene.add_texture(_flat(190))
    scene.add_quad((-3, -1, 4), (3, -1, 8), (-3, 1, 4), a)  # z grows with x
    scene.add_quad((-3, -1, 8), (3, -1, 4), (-3, 1, 8), b)  # z falls with x
    img = render_frame(scene, np.eye(4), CAM, background=0)
    assert img[100, 80] == 60 and img[100, 120] == 190


def test_render_texel_lands_where_the_pinhole_projects_it():
    tex = np.zeros((40, 40), np.uint8)
    tex[10:14, 24:28] = 255  # a bright 4x4 block, centre at texel coordinate (26, 12)
    scene = QuadScene()
    t = scene.add_texture(tex)
    # a tilted plane: texel (s, t) -> world p0 + s*eu + t*ev, 5 cm texels
    p0, eu, ev = (
        np.array([-1.0, -0.8, 6.0]),
        np.array([0.05, 0.0, 0.02]),
        np.array([0.0, 0.05, 0.0]),
    )
    scene.add_quad(p0, p0 + 40 * eu, p0 + 40 * ev, t)
    img = render_frame(scene, np.eye(4), CAM, background=0)
    ys, xs = np.nonzero(img > 128)
    X = p0 + 26 * eu + 12 * ev
    assert xs.mean() == pytest.approx(100 * X[0] / X[2] + 100, abs=0.5)
    assert ys.mean() == pytest.approx(100 * X[1] / X[2] + 100, abs=0.5)


def test_render_clips_a_ground_plane_that_passes_behind_the_camera():
    scene = QuadScene()
    t = scene.add_texture(_flat(90))
    # a road 1.3 m below the camera from 20 m behind to 60 m ahead (camera frame: y down)
    scene.add_quad((-10, 1.3, 60), (10, 1.3, 60), (-10, 1.3, -20), t)
    img, depth = render_frame(scene, np.eye(4), CAM, background=255, return_depth=True)
    assert np.all(img[110:, 60:140] == 90) and np.all(img[:95] == 255)
    v = 150  # depth on the ground at row v: z = fy * 1.3 / (v - cy)
    assert depth[v, 100] == pytest.approx(100 * 1.3 / (v - 100), rel=1e-4)


def test_render_alpha_texture_is_transparent_where_alpha_is_low():
    scene = QuadScene()
    back = scene.add_texture(_flat(200))
    rgba = np.zeros((32, 32, 2), np.uint8)
    rgba[:, :16] = (40, 255)  # left half opaque, right half transparent
    front = scene.add_texture(rgba)
    scene.add_quad((-5, -5, 10), (5, -5, 10), (-5, 5, 10), back)
    scene.add_quad((-1, -1, 5), (1, -1, 5), (-1, 1, 5), front)
    img = render_frame(scene, np.eye(4), CAM)
    assert img[100, 90] == 40 and img[100, 110] == 200


def test_render_partly_hidden_quad_shows_the_pixels_it_shows_alone():
    # the z-test keeps exactly the far quad's pixels outside the near one, unshifted
    scene = QuadScene()
    far = scene.add_texture(noise_texture(64, 64, seed=5))
    scene.add_quad((-3, -2, 9), (3, -2, 11), (-3, 2, 9), far)  # tilted: a perspective warp
    alone = render_frame(scene, np.eye(4), CAM, background=0)
    near = scene.add_texture(_flat(255))
    scene.add_quad((-2, -2, 4), (0.5, -2, 4), (-2, 2, 4), near)  # covers the far quad's left
    both = render_frame(scene, np.eye(4), CAM, background=0)
    shown = both != 255
    assert 0.2 < shown[alone > 0].mean() < 0.8  # the far quad is partly hidden
    np.testing.assert_array_equal(both[shown], alone[shown])


def test_postprocess_is_gain_plus_noise_rounded():
    img = noise_texture(40, 30, seed=2)
    config = DriveConfig(frames=2, noise_std=2.0)
    got = _postprocess(img, 5, config, 1.03)
    noise = np.random.default_rng([config.seed, 16, 5]).standard_normal(img.shape, np.float32)
    want = np.clip(img.astype(np.float32) * 1.03 + noise * 2.0 + 0.5, 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(got, want)


def test_render_object_groups_follow_their_pose_and_are_skipped_without_one():
    scene = QuadScene()
    t = scene.add_texture(_flat(120))
    # y-down frame: the box's "right" face (local -z side) faces the camera
    scene.add_box((0, 0, 0), (1.0, 1.0, 1.0), {"right": t}, group=3, up=(0, -1, 0))
    empty = render_frame(scene, np.eye(4), CAM, background=0)
    assert not empty.any()
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.5, 6.0)  # box bottom 0.5 m below the axis, 6 m ahead
    img = render_frame(scene, np.eye(4), CAM, object_poses={3: T}, background=0)
    assert img[100, 100] == 120
    T[0, 3] = 3.0  # moved right by 3 m: the face (5.5 m away) centres at u = 100 + 300 / 5.5
    img = render_frame(scene, np.eye(4), CAM, object_poses={3: T}, background=0)
    assert img[100, 100] == 0 and img[100, 154] == 120


def test_render_visible_cells_skip_other_cells():
    scene = QuadScene()
    t = scene.add_texture(_flat(80))
    scene.add_quad((-1, -1, 5), (1, -1, 5), (-1, 1, 5), t, cell=4)
    assert render_frame(scene, np.eye(4), CAM, visible_cells=[4], background=0)[100, 100] == 80
    assert render_frame(scene, np.eye(4), CAM, visible_cells=[1, 2], background=0)[100, 100] == 0


def test_render_rejects_bad_inputs():
    scene = QuadScene()
    with pytest.raises(SceneError, match="dtype"):
        scene.add_texture(np.zeros((4, 4), np.float32))
    t = scene.add_texture(noise_texture(16, 16, seed=0))
    with pytest.raises(SceneError, match="texture"):
        scene.add_quad((0, 0, 1), (1, 0, 1), (0, 1, 1), t + 5)
    with pytest.raises(SceneError, match="degenerate"):
        scene.add_quad((0, 0, 1), (1, 0, 1), (2, 0, 1), t)
    with pytest.raises(SceneError, match="T_world_cam"):
        render_frame(scene, np.eye(3), CAM)


# --------------------------------------------------------------------------------------------
# route and speed


def test_route_turns_are_quarter_arcs_and_speed_profile_has_stops():
    layout = _scene.StreetLayout()
    rng = np.random.default_rng(3)
    route = _scene.make_route(2000.0, layout, rng, turn_prob=0.6)
    step = np.linalg.norm(np.diff(route.xy_m, axis=0), axis=1)
    assert step.max() < 0.11  # continuous, densely sampled
    turns = np.diff(route.heading_rad[:: int(20 / 0.1)])  # heading change per ~20 m
    assert np.any(np.abs(turns) > 1.2)  # there are turns
    total = route.heading_rad[-1] - route.heading_rad[0]
    assert total / (math.pi / 2) == pytest.approx(round(total / (math.pi / 2)), abs=1e-6)
    settings = _scene.SpeedSettings()
    t, s = _scene.speed_profile(route, 240.0, settings, rng)
    v = np.diff(s) / np.diff(t)
    assert s[-1] / 240.0 == pytest.approx(4.4, rel=0.07)
    assert np.all(v >= 0) and v.max() < 12.0
    assert 0.02 < np.mean(v < 0.01) < 0.4  # stopped for part of the time
    a = np.diff(v) / np.diff(t)[1:]
    assert a.max() <= settings.max_accel_mps2 + 1e-6 and a.min() >= -settings.max_decel_mps2 - 1e-6


def test_street_visibility_cells_never_change_the_image():
    # the potentially-visible set is a pure speed-up: frames with and without it are identical
    layout = _scene.StreetLayout()
    rng = np.random.default_rng(5)
    route = _scene.make_route(1500.0, layout, rng, turn_prob=0.6)
    t, s = _scene.speed_profile(route, 150.0, _scene.SpeedSettings(), rng)
    times = np.linspace(0.0, 150.0, 14)
    T, s_img = _scene.camera_poses(route, times, t, s, height_m=1.3, vibration_deg=0.3, rng=rng)
    street = _scene.build_street_scene(route, layout, seed=2, upto_s_m=s_img[-1] + 250.0)
    cam = SimpleIntrinsics(350.0, 350.0, 336.0, 188.0, 672, 376)
    n_cells = []
    for pose in T:
        cells = street.visible_cells(pose[:2, 3], 250.0)
        full = render_frame(street.scene, pose, cam, z_far=250.0)
        culled = render_frame(street.scene, pose, cam, z_far=250.0, visible_cells=cells)
        assert np.array_equal(full, culled)
        n_cells.append(len(cells))
    assert max(n_cells) < len(street.cells)  # it does cull


def test_movers_drive_the_opposite_lane_and_the_curb_at_their_speed():
    layout = _scene.StreetLayout()
    rng = np.random.default_rng(4)
    route = _scene.make_route(800.0, layout, rng)
    t, s = _scene.speed_profile(route, 60.0, _scene.SpeedSettings(), rng)
    movers = _scene.plan_movers(route, t, s, cars_per_km=40.0, cyclists_per_km=40.0, rng=rng)
    kinds = {m.kind for m in movers}
    assert kinds == {"car", "cyclist"}
    for m in movers[:6]:
        poses = _scene.mover_poses(route, movers, m.t_ref_s, m.s_ref_m, radius_m=1.0)
        T0 = poses[m.group]
        xy, heading = route.at(np.array([m.s_ref_m]))
        left = np.array([-math.sin(heading[0]), math.cos(heading[0])])
        assert (T0[:2, 3] - xy[0]) @ left == pytest.approx(m.lateral_m, abs=1e-6)
        fwd = T0[:2, 0]  # the object's x axis: its heading
        along = np.array([math.cos(heading[0]), math.sin(heading[0])])
        assert fwd @ along == pytest.approx(1.0 if m.speed_mps > 0 else -1.0, abs=1e-6)
        later = _scene.mover_poses(route, movers, m.t_ref_s + 1.0, m.s_ref_m, radius_m=50.0)
        if m.group in later:
            step = np.linalg.norm(later[m.group][:2, 3] - T0[:2, 3])
            assert step == pytest.approx(abs(m.speed_mps), rel=0.05)
    far = _scene.mover_poses(route, movers, 0.0, -1e4, radius_m=10.0)
    assert far == {}


def test_wheel_slip_makes_the_tachometer_count_more(tmp_path):
    base = DriveConfig(frames=30, seed=2, **TINY)
    d0 = generate(base, tmp_path / "a", progress=False)
    d1 = generate(dataclasses.replace(base, slip=0.05), tmp_path / "b", progress=False)
    n0 = len(np.loadtxt(d0 / "tacho_pulses.txt"))
    n1 = len(np.loadtxt(d1 / "tacho_pulses.txt"))
    assert n1 == pytest.approx(1.05 * n0, abs=1.5)


# --------------------------------------------------------------------------------------------
# the generated drive


def test_same_seed_gives_identical_files_and_another_seed_differs(tmp_path):
    cfg = DriveConfig(frames=40, seed=5, **TINY)
    a = generate(cfg, tmp_path / "a", progress=False)
    b = generate(cfg, tmp_path / "b", progress=False, workers=2)  # two forked renderers
    c = generate(dataclasses.replace(cfg, seed=6), tmp_path / "c", progress=False)
    fa, fb, fc = _files(a), _files(b), _files(c)
    assert len(fa) == 40 + 8 and fa == fb
    differ = [k for k in fa if fa[k] != fc.get(k)]
    assert "images/000039.png" in differ and "groundtruth.txt" in differ and "gps.nmea" in differ


def test_drive_folder_has_the_capture_layout(drive):
    folder, config = drive
    images = sorted((folder / "images").glob("*.png"))
    assert len(images) == config.frames
    times = np.loadtxt(folder / "times.txt")
    assert times.shape == (config.frames,) and np.allclose(np.diff(times), 1 / 15)
    # seconds since the UTC midnight of start_utc (17:20:00)
    assert times[0] == pytest.approx(17 * 3600 + 20 * 60)
    assert len(np.loadtxt(folder / "distances.txt")) == config.frames
    assert not list(folder.parent.glob(".drive.tmp-*"))


def test_images_are_textured_and_orb_finds_features(drive):
    folder, config = drive
    orb = cv2.ORB_create(nfeatures=1000)
    for i in range(0, config.frames, 11):
        img = cv2.imread(str(folder / "images" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (376, 672) and img.dtype == np.uint8
        assert img.std() > 30
        assert len(orb.detect(img)) >= 500


def test_consecutive_frames_give_the_true_relative_rotation(drive):
    folder, config = drive
    _, T = _gt(folder)
    K = np.array([[config.fx, 0, config.cx], [0, config.fy, config.cy], [0, 0, 1]])
    orb = cv2.ORB_create(nfeatures=2000)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    for i in (18, 38):
        j = i + 3
        im1, im2 = (cv2.imread(str(folder / "images" / f"{k:06d}.png"), 0) for k in (i, j))
        k1, d1 = orb.detectAndCompute(im1, None)
        k2, d2 = orb.detectAndCompute(im2, None)
        m = matcher.match(d1, d2)
        p1 = np.float64([k1[x.queryIdx].pt for x in m])
        p2 = np.float64([k2[x.trainIdx].pt for x in m])
        E, inl = cv2.findEssentialMat(p1, p2, K, cv2.USAC_MAGSAC, 0.999, 1.0)
        n_in, R, _, _ = cv2.recoverPose(E, p1, p2, K, mask=inl)
        assert n_in >= 150
        R_gt = (np.linalg.inv(T[j]) @ T[i])[:3, :3]  # x_j = R x_i
        err = np.degrees(np.linalg.norm(Rotation.from_matrix(R @ R_gt.T).as_rotvec()))
        assert err < 0.5


def test_tachometer_distance_is_quantised_within_one_pulse_of_the_truth(drive):
    folder, config = drive
    dist = np.loadtxt(folder / "distances.txt")
    pulses = np.loadtxt(folder / "tacho_pulses.txt")
    p = pulse_spacing_m(config.magnets, config.tyre_diameter_m)
    assert p == pytest.approx(math.pi * 0.632 / 8)
    _, T = _gt(folder)
    true = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(T[:, :2, 3], axis=0), axis=1))])
    assert np.allclose(dist / p, np.round(dist / p), atol=1e-6)
    assert np.all(np.diff(dist) >= 0)
    assert np.all(dist <= true + 1e-3) and np.all(true - dist < p + 1e-3)
    times = np.loadtxt(folder / "times.txt")
    assert np.allclose(np.searchsorted(pulses, times, side="right") * p, dist, atol=1e-5)


def test_gps_nmea_has_valid_checksums_and_plausible_error(drive):
    folder, config = drive
    lines = (folder / "gps.nmea").read_bytes().split(b"\r\n")
    assert lines[-1] == b""
    msgs = [pynmea2.parse(line.decode(), check=True) for line in lines[:-1]]
    gga = [m for m in msgs if m.sentence_type == "GGA"]
    assert len(gga) == len(msgs) // 2 == math.floor(config.duration_s) + 1
    assert all(m.timestamp.microsecond == 0 for m in gga)  # fixes on whole seconds at 1 Hz
    from vo.sensors.gps import GeodeticOrigin, geodetic_to_enu

    origin = GeodeticOrigin(20.5472, -100.6842, 1750.0)
    enu = geodetic_to_enu([m.latitude for m in gga], [m.longitude for m in gga],
                          [m.altitude for m in gga], origin)  # fmt: skip
    t_gt, T = _gt(folder)
    fix_t = t_gt[0] + np.arange(len(gga))
    ref = np.stack([np.interp(fix_t, t_gt, T[:, k, 3]) for k in (0, 1)], axis=1)
    err = np.linalg.norm(enu[:, :2] - ref, axis=1)
    assert 0.05 < err.max() < 6 * config.gps_sigma_m


def test_gps_rmc_speed_and_course_are_the_true_motion_within_the_doppler_noise(drive):
    folder, config = drive
    from vo.sensors.gps import read_nmea

    fixes = read_nmea(folder / "gps.nmea")
    assert fixes.has_speed
    t_gt, T = _gt(folder)
    xy = T[:, :2, 3]
    vel = np.gradient(xy, t_gt, axis=0)  # central differences of the exact 15 Hz track
    true_vel = np.stack([np.interp(fixes.times_s, t_gt, vel[:, k]) for k in (0, 1)], axis=1)
    true_speed = np.linalg.norm(true_vel, axis=1)
    # 4 sigma of the Doppler noise plus the finite-difference error of an accelerating car
    assert np.abs(fixes.speed_mps - true_speed).max() < 4 * config.gps_speed_sigma_mps + 0.05
    lines = (folder / "gps.nmea").read_text().splitlines()
    course = np.array([float(ln.split(",")[8]) for ln in lines if ln.startswith("$GPRMC")])
    moving = true_speed > 1.0
    true_course = np.degrees(np.arctan2(true_vel[:, 0], true_vel[:, 1])) % 360.0
    diff = (course - true_course + 180.0) % 360.0 - 180.0
    assert moving.any() and np.abs(diff[moving]).max() < 10.0


def test_gauss_markov_error_has_the_stated_std_and_correlation_time():
    e = gauss_markov(40_000, 1.0, 2.5, 45.0, np.random.default_rng(0))
    assert e.std() == pytest.approx(2.5, rel=0.1)
    lag = 45
    rho = np.corrcoef(e[:-lag], e[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)


def test_ground_truth_poses_are_rigid_and_camera_is_forward_level(drive):
    folder, config = drive
    _, T = _gt(folder)
    R = T[:, :3, :3]
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-8)
    assert np.allclose(T[:, 2, 3], config.camera_height_m, atol=0.02)
    # camera y axis points down (ENU z up) within the vibration
    assert np.all(R[:, 2, 1] < -math.cos(math.radians(2 * config.vibration_deg + 0.1)))


def test_drive_loads_through_open_sequence(drive):
    from vo import open_sequence

    folder, config = drive
    seq = open_sequence(folder)
    assert seq.layout == "capture" and len(seq) == config.frames
    assert seq.intrinsics.fx == config.fx and seq.intrinsics.width == config.width
    assert seq.frame(0).shape == (config.height, config.width)
    assert seq.wheel is not None and seq.wheel.magnets == config.magnets
    exact = seq.exact_ground_truth
    _, T = _gt(folder)
    assert np.allclose(exact.xz_m, T[:, :2, 3], atol=1e-6)
    gps = seq.ground_truth
    assert np.max(np.linalg.norm(gps.xz_m - exact.xz_m, axis=1)) < 6 * config.gps_sigma_m


def test_rerun_is_a_noop_other_settings_refused_unless_overwrite(tmp_path):
    cfg = DriveConfig(frames=3, seed=1, **TINY)
    (tmp_path / "d").mkdir()  # an empty folder is fine
    out = generate(cfg, tmp_path / "d", progress=False)
    stamp = (out / "images" / "000000.png").stat().st_mtime_ns
    generate(cfg, out, progress=False)
    assert (out / "images" / "000000.png").stat().st_mtime_ns == stamp
    other = dataclasses.replace(cfg, seed=2)
    with pytest.raises(SynthError, match="other settings"):
        generate(other, out, progress=False)
    meta = (out / "synth.yaml").read_text()
    (out / "synth.yaml").write_text(meta.replace("generator_code: ", "generator_code: old"))
    with pytest.raises(SynthError, match="other generator code"):
        generate(cfg, out, progress=False)
    generate(other, out, overwrite=True, progress=False)
    assert "seed: 2" in (out / "synth.yaml").read_text()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    with pytest.raises(SynthError, match="something else"):
        generate(cfg, tmp_path / "junk", progress=False)


def test_interrupted_run_leaves_no_folder(tmp_path, monkeypatch):
    import vo.synth.drive as synth

    calls = {"n": 0}
    real = synth.render_frame

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(synth, "render_frame", failing)
    with pytest.raises(KeyboardInterrupt):
        generate(DriveConfig(frames=5, **TINY), tmp_path / "d", progress=False)
    assert [p.name for p in tmp_path.iterdir()] == [".d.lock"]  # the stage lock, released


def test_bad_settings_name_the_field(tmp_path):
    with pytest.raises(SynthError, match="frames"):
        DriveConfig(frames=1)
    with pytest.raises(SynthError, match="stop_prob"):
        DriveConfig(stop_prob=1.5)
    with pytest.raises(SynthError, match="start_utc"):
        DriveConfig(start_utc="yesterday")
    with pytest.raises(SynthError, match="colour"):
        generate_drive(tmp_path / "x", frames=3, colour=True)


def test_paper_scale_preset_is_13900_frames_of_about_4070_m():
    cfg = PRESETS["paper_scale"]
    assert cfg.frames == 13_900 and cfg.fps == 15.0
    assert cfg.mean_speed_mps * cfg.duration_s == pytest.approx(4070.0)
    # the driver model reaches that length (route and speed only, as generate() builds them)
    layout = _scene.StreetLayout(block_m=cfg.block_m)
    length = cfg.duration_s * cfg.mean_speed_mps * 2.5 + 300.0
    route = _scene.make_route(length, layout, np.random.default_rng([cfg.seed, 10]))
    speed = _scene.SpeedSettings(mean_speed_mps=cfg.mean_speed_mps, stop_prob=cfg.stop_prob)
    _, s = _scene.speed_profile(route, cfg.duration_s, speed, np.random.default_rng([cfg.seed, 11]))
    assert s[-1] == pytest.approx(4070.0, rel=0.02)


def test_cli_writes_a_drive(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["--out", str(out), "--frames", "3", "--seed", "4", "--no-progress", "--width", "168",
            "--height", "94", "--fx", "87.5", "--fy", "87.5", "--cx", "84", "--cy", "47",
            "--facade-textures", "4"]  # fmt: skip
    assert main(argv) == 0
    assert len(list((out / "images").iterdir())) == 3
    other = ["--out", str(out), "--frames", "3", "--seed", "5", "--no-progress"]
    assert main(other) == 2  # other settings: refused


def test_two_processes_asking_for_one_drive_generate_it_once(tmp_path):
    # Both say they are ready, wait for a start file, then ask for the same drive. The second
    # must wait for the first and find the drive, not write it again: replacing the folder
    # would pull the frames from under the first process while it reads them.
    import subprocess
    import sys

    code = f"""
import logging, pathlib, sys, time
from vo.synth import DriveConfig, generate
logging.basicConfig(level=logging.INFO, format="%(message)s")
go = pathlib.Path(sys.argv[1])
print("ready", flush=True)
while not go.exists():
    time.sleep(0.005)
generate(DriveConfig(frames=40, **{TINY!r}), sys.argv[2], progress=False)
"""
    go, out = tmp_path / "go", tmp_path / "drive"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(go), str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    assert [p.stdout.readline().strip() for p in procs] == ["ready", "ready"]
    go.touch()
    logs = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], logs
    assert sum("wrote 40 frames" in log for log in logs) == 1, logs
    assert sum("already holds this drive" in log for log in logs) == 1, logs
    assert len(list((out / "images").iterdir())) == 40
