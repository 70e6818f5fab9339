"""Synthetic urban drives written in the capture format (``python -m vo.synth``).

A car drives a route of straights and 90-degree turns through a grid of town blocks (textured
road with lane markings and zebra crossings, raised sidewalks, facades with windows, shops and
signs, parked cars, street lights, trees, and optionally oncoming cars and cyclists), with
speed changes and stops. A forward camera renders real images of the scene (textured planar
quads warped by OpenCV with an exact z-buffer; see `vo.synth.render`); a Hall tachometer (8
magnets, 2014 Jetta tyre, `vo.sensors.wheel`) counts pulses; a GPS receiver logs NMEA fixes with
time-correlated error (`vo.sensors.gps`). Everything is deterministic from the seed.

The folder written (see the capture format in the project's contracts)::

    DIR/images/000000.png ...      8-bit gray PNG, one per frame
    DIR/times.txt                  capture time, seconds since the UTC midnight of the drive date
    DIR/distances.txt              tachometer distance counted at each image (quantised), metres
    DIR/tacho_pulses.txt           one time per Hall pulse, seconds (same clock)
    DIR/tacho.yaml                 {magnets, tyre_diameter_m}
    DIR/gps.nmea                   $GPGGA + $GPRMC pairs with checksums, CRLF line ends
    DIR/camera.yaml                fx, fy, cx, cy, width, height, distortion, gps_origin
    DIR/groundtruth.txt            exact camera-to-world poses, TUM ``t tx ty tz qx qy qz qw``,
                                   local ENU metres at gps_origin (for tests and metrics only)
    DIR/synth.yaml                 generator version, every setting and the seed, and a summary

Camera (ZED-like, VGA mode): 672 x 376 px, fx = fy = 350 px, cx = 336 px, cy = 188 px, no
distortion, 1.3 m above the road, looking along the lane, 15 Hz, with a small pitch/roll
vibration (0.3 deg). Average speed 4.4 m/s as in the paper's town-centre drives.

Presets (``--preset``): ``small`` (600 frames, ~176 m, the default) and ``paper_scale``
(13,900 frames at 15 Hz = 926.7 s; mean speed set so the drive is ~4.07 km, the paper's size).

The folder is written to a temporary sibling and renamed when complete, so an interrupted run
never leaves a folder that looks complete. Rerunning with the same settings into a complete
folder does nothing (a cache); different settings raise `SynthError` unless ``overwrite``.

Example:
    >>> from vo.synth import DriveConfig, generate
    >>> out = generate(DriveConfig(frames=30, seed=3), "/tmp/drive_doc", overwrite=True,
    ...                progress=False)
    >>> sorted(p.name for p in out.iterdir())[:4]
    ['camera.yaml', 'distances.txt', 'gps.nmea', 'groundtruth.txt']
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import logging
import math
import multiprocessing
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from vo.artifacts import atomic_folder, code_digest, remove_stale_temporaries, stage_lock
from vo.datasets.base import Intrinsics
from vo.datasets.capture import CaptureWriter
from vo.errors import VoError
from vo.synth import scene as _scene
from vo.synth.render import SimpleIntrinsics, render_frame

__all__ = [
    "PRESETS",
    "DriveConfig",
    "SynthError",
    "generate",
    "generate_drive",
    "generator_code",
    "main",
]

logger = logging.getLogger(__name__)


def generator_code() -> str:
    """Digest of the generator's code: this module and the project modules it imports.

    A drive made by other code is made again, with no version number to remember to bump.
    """
    return code_digest("vo.synth.drive")


PAPER_FRAMES = 13_900
PAPER_LENGTH_M = 4070.0


class SynthError(VoError, ValueError):
    """A generator setting or output folder that cannot be used; the message names it."""


@dataclass(frozen=True)
class DriveConfig:
    """Every setting of a generated drive (all written to synth.yaml).

    Attributes:
        frames: number of images.
        seed: seed of everything random.
        fps: frame rate, Hz.
        width: image width, px.
        height: image height, px.
        fx: focal length, px.
        fy: focal length, px.
        cx: principal point, px.
        cy: principal point, px.
        camera_height_m: camera height above the road, m.
        vibration_deg: amplitude of the pitch/roll vibration, degrees (0: none).
        mean_speed_mps: mean speed over the drive, m/s (stops included).
        stop_prob: probability of stopping (traffic light) at each intersection.
        turn_prob: probability of turning at each intersection.
        block_m: pitch of the street grid, m.
        moving_cars_per_km: oncoming cars per km of drive (0: none).
        cyclists_per_km: cyclists per km of drive (0: none).
        parked_car_prob: probability of a parked car per parking slot.
        tree_prob: probability of a tree by each street light.
        facade_textures: number of distinct facade textures (buildings pick one and a crop).
        magnets: tachometer magnets on the front rim.
        tyre_diameter_m: tyre diameter, m (2014 Jetta: 0.632).
        slip: mean fractional wheel slip (0.01: the wheel rolls 1 % more than the car moves).
        slip_std: per-step random slip standard deviation.
        gps_rate_hz: GPS fix rate, Hz.
        gps_sigma_m: horizontal GPS error std per axis, m (first-order Gauss-Markov).
        gps_sigma_up_m: vertical GPS error std, m.
        gps_tau_s: correlation time of the GPS error, s.
        gps_speed_sigma_mps: error std per horizontal axis of the receiver's (Doppler) velocity,
            m/s, white; the RMC speed over ground is the norm of the noisy velocity (u-blox M8
            class receivers state 0.05 m/s).
        origin_latitude_deg: geodetic origin of the local ENU frame, degrees north.
        origin_longitude_deg: degrees east (the paper's town: -100.6842).
        origin_altitude_m: ellipsoidal height, m.
        start_utc: UTC date and time of the first image, ISO 8601.
        noise_std: image noise std, gray levels.
        exposure_drift: amplitude of the slow exposure (gain) change, fraction.
        z_far_m: render distance, m.
        image_format: "png" (lossless) or "jpg".
    """

    frames: int = 600
    seed: int = 7
    fps: float = 15.0
    width: int = 672
    height: int = 376
    fx: float = 350.0
    fy: float = 350.0
    cx: float = 336.0
    cy: float = 188.0
    camera_height_m: float = 1.3
    vibration_deg: float = 0.3
    mean_speed_mps: float = 4.4
    stop_prob: float = 0.3
    turn_prob: float = 0.45
    block_m: float = 80.0
    moving_cars_per_km: float = 4.0
    cyclists_per_km: float = 2.0
    parked_car_prob: float = 0.45
    tree_prob: float = 0.5
    facade_textures: int = 48
    magnets: int = 8
    tyre_diameter_m: float = 0.632
    slip: float = 0.0
    slip_std: float = 0.0
    gps_rate_hz: float = 1.0
    gps_sigma_m: float = 2.5
    gps_sigma_up_m: float = 4.0
    gps_tau_s: float = 45.0
    gps_speed_sigma_mps: float = 0.05
    origin_latitude_deg: float = 20.5472
    origin_longitude_deg: float = -100.6842
    origin_altitude_m: float = 1750.0
    start_utc: str = "2019-03-15T17:20:00"
    noise_std: float = 1.5
    exposure_drift: float = 0.04
    z_far_m: float = 250.0
    image_format: Literal["png", "jpg"] = "png"

    def __post_init__(self) -> None:
        positive = (
            "frames",
            "fps",
            "width",
            "height",
            "fx",
            "fy",
            "camera_height_m",
            "mean_speed_mps",
            "block_m",
            "magnets",
            "tyre_diameter_m",
            "gps_rate_hz",
            "gps_tau_s",
            "z_far_m",
            "facade_textures",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise SynthError(f"DriveConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.frames < 2:
            raise SynthError(f"DriveConfig.frames must be >= 2, got {self.frames}")
        for name in ("stop_prob", "turn_prob", "parked_car_prob", "tree_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise SynthError(
                    f"DriveConfig.{name} must lie in [0, 1], got {getattr(self, name)}"
                )
        nonneg = (
            "vibration_deg",
            "moving_cars_per_km",
            "cyclists_per_km",
            "slip_std",
            "gps_sigma_m",
            "gps_sigma_up_m",
            "gps_speed_sigma_mps",
            "noise_std",
            "exposure_drift",
        )
        for name in nonneg:
            if getattr(self, name) < 0:
                raise SynthError(f"DriveConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.block_m < 40.0:
            raise SynthError(f"DriveConfig.block_m must be >= 40 m, got {self.block_m}")
        if self.image_format not in ("png", "jpg"):
            raise SynthError(
                f"DriveConfig.image_format must be 'png' or 'jpg', got {self.image_format!r}"
            )
        try:
            self.start_datetime  # noqa: B018
        except ValueError as exc:
            raise SynthError(
                f"DriveConfig.start_utc must be ISO 8601, got {self.start_utc!r}"
            ) from exc

    @property
    def start_datetime(self) -> _dt.datetime:
        """The UTC date and time of the first image."""
        return _dt.datetime.fromisoformat(self.start_utc)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last image, s."""
        return (self.frames - 1) / self.fps

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain YAML-safe values."""
        return dataclasses.asdict(self)


PRESETS: dict[str, DriveConfig] = {
    "small": DriveConfig(),
    # 13,900 frames at 15 Hz = 926.6 s; 4.07 km / 926.6 s = 4.392 m/s mean speed.
    "paper_scale": DriveConfig(
        frames=PAPER_FRAMES, mean_speed_mps=PAPER_LENGTH_M / ((PAPER_FRAMES - 1) / 15.0)
    ),
}


# ---------------------------------------------------------------------------------------------
# helpers


def _seconds_of_day(t: _dt.datetime) -> float:
    midnight = t.replace(hour=0, minute=0, second=0, microsecond=0)
    return (t - midnight).total_seconds()


def gauss_markov(n: int, dt_s: float, sigma: float, tau_s: float, rng: np.random.Generator):
    """A stationary first-order Gauss–Markov sequence (n,): ``e_k+1 = phi e_k + w_k``.

    ``phi = exp(-dt / tau)``, ``w ~ N(0, sigma^2 (1 - phi^2))``, ``e_0 ~ N(0, sigma^2)``, so every
    sample has standard deviation ``sigma`` and the autocorrelation at lag ``k dt`` is ``phi^k``.
    """
    phi = math.exp(-dt_s / tau_s)
    w = rng.standard_normal(n) * sigma * math.sqrt(1.0 - phi * phi)
    e = np.empty(n)
    e_prev = rng.standard_normal() * sigma
    for k in range(n):
        e_prev = e_prev if k == 0 else phi * e_prev + w[k]
        e[k] = e_prev
    return e


def _read_settings(folder: Path) -> dict[str, Any] | None:
    meta = folder / "synth.yaml"
    if not meta.is_file():
        return None
    try:
        data = yaml.safe_load(meta.read_text())
    except (OSError, yaml.YAMLError):
        return None
    return data if isinstance(data, dict) else None


def _postprocess(img: np.ndarray, i: int, config: DriveConfig, gain: float) -> np.ndarray:
    """Frame ``i`` with its exposure gain and sensor noise: ``round(img * gain + noise)``, uint8.

    In float32 and in place (the same values as the out-of-place expression).
    """
    if config.noise_std <= 0 and gain == 1.0:
        return img
    rng = np.random.default_rng([config.seed, 16, i])
    out = np.multiply(img, np.float32(gain), dtype=np.float32)
    if config.noise_std > 0:
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        noise *= np.float32(config.noise_std)
        out += noise
    out += np.float32(0.5)
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# the generator


def generate(
    config: DriveConfig,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Generate a drive into ``out_dir`` (capture format plus exact ground truth).

    The folder appears whole or not at all. A second process asking for the same drive
    meanwhile waits for the first and finds it (`vo.artifacts.stage_lock`).

    Args:
        config: the settings.
        out_dir: folder to create; its parent must exist or be creatable.
        overwrite: replace an existing folder made with other settings.
        progress: show a tqdm bar over the frames.
        workers: processes rendering frames (spawned, each receives the scene once; 1 renders
            in this process). The files do not depend on it.

    Returns:
        The folder.

    Raises:
        SynthError: if ``out_dir`` exists and is not a complete drive with the same settings
            (and ``overwrite`` is False).
    """
    from vo.sensors.gps import GeodeticOrigin, enu_to_geodetic, nmea_sentences
    from vo.sensors.wheel import counted_distance, simulate_tachometer

    if int(workers) < 1:
        raise SynthError(f"workers must be >= 1, got {workers}")
    out = Path(out_dir)
    settings = config.to_dict()
    with stage_lock(out):  # another process generating this drive: wait, then find it
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # an empty folder is taken as absent
        code = generator_code()
        if out.exists():
            meta = _read_settings(out)
            if (
                meta is not None
                and meta.get("generator_code") == code
                and meta.get("settings") == settings
            ):
                logger.info("%s already holds this drive; nothing to do", out)
                return out
            if not overwrite:
                if meta is None:
                    what = "something else than a generated drive"
                elif meta.get("generator_code") != code:
                    what = f"a drive made by other generator code ({meta.get('generator_code')})"
                else:
                    what = "a drive with other settings"
                raise SynthError(f"out_dir {out} exists and holds {what}; pass overwrite=True")
        remove_stale_temporaries(out.parent)
        with atomic_folder(out) as tmp:
            summary = _generate_into(
                tmp,
                config,
                progress=progress,
                workers=int(workers),
                gps=(GeodeticOrigin, enu_to_geodetic, nmea_sentences),
                wheel=(simulate_tachometer, counted_distance),
            )
            meta = {"generator_code": code, "settings": settings, "summary": summary}
            CaptureWriter(tmp).metadata(meta)
    logger.info("wrote %d frames to %s", config.frames, out)
    return out


def generate_drive(
    out_dir: str | Path,
    *,
    frames: int = 600,
    seed: int = 7,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
    **settings: Any,
) -> Path:
    """`generate` with settings as keywords: ``generate_drive("d", frames=600, seed=7)``.

    Raises:
        SynthError: on an unknown setting (named) or one `generate` refuses.
    """
    names = {f.name for f in fields(DriveConfig)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise SynthError(f"unknown DriveConfig settings: {', '.join(unknown)}")
    config = DriveConfig(frames=frames, seed=seed, **settings)
    return generate(config, out_dir, overwrite=overwrite, progress=progress, workers=workers)


@dataclass(frozen=True)
class _FrameJob:
    """Everything needed to render and write frames (pickled once to each worker process)."""

    folder: Path
    config: DriveConfig
    street: _scene.StreetScene
    route: _scene.Route
    movers: list
    T_world_cam: np.ndarray
    s_img: np.ndarray
    t_rel: np.ndarray
    gain_phase: tuple[float, float]

    def render(self, i: int) -> np.ndarray:
        """Frame ``i`` as rendered: uint8 (height, width), before exposure and noise."""
        c = self.config
        intr = SimpleIntrinsics(c.fx, c.fy, c.cx, c.cy, c.width, c.height)
        tt = float(self.t_rel[i])
        poses = _scene.mover_poses(self.route, self.movers, tt, float(self.s_img[i]))
        cells = self.street.visible_cells(self.T_world_cam[i, :2, 3], c.z_far_m)
        return render_frame(
            self.street.scene,
            self.T_world_cam[i],
            intr,
            object_poses=poses,
            visible_cells=cells,
            z_far=c.z_far_m,
        )

    def exposed(self, i: int, img: np.ndarray) -> np.ndarray:
        """Frame ``i`` as the camera gives it: the render with its exposure gain and noise."""
        c, tt = self.config, float(self.t_rel[i])
        gain = 1.0 + c.exposure_drift * (
            0.7 * math.sin(2 * math.pi * tt / 23.0 + self.gain_phase[0])
            + 0.3 * math.sin(2 * math.pi * tt / 7.0 + self.gain_phase[1])
        )
        return _postprocess(img, i, c, gain)

    def write_frames(self, start: int, stop: int) -> int:
        """Render frames [start, stop) and write them; returns how many."""
        writer = CaptureWriter(self.folder)
        for i in range(start, stop):
            img = self.exposed(i, self.render(i))
            writer.image(i, img, image_format=self.config.image_format)
        return stop - start


_JOB: _FrameJob | None = None  # a worker process's job


def _worker_init(job: _FrameJob) -> None:
    global _JOB
    cv2.setNumThreads(1)
    _JOB = job


def _worker_frames(bounds: tuple[int, int]) -> int:
    if _JOB is None:  # set by _worker_init
        raise RuntimeError("vo.synth worker started without a job")
    return _JOB.write_frames(*bounds)


def _render_frames(job: _FrameJob, *, workers: int, progress: bool) -> None:
    """Render every frame, here or in ``workers`` spawned processes.

    Spawned, not forked: a fork of a process whose OpenCV / torch thread pools have started
    can deadlock in the child.
    """
    n = job.config.frames
    chunk = 32
    bounds = [(a, min(a + chunk, n)) for a in range(0, n, chunk)]
    with tqdm(total=n, desc="vo.synth", unit="frame", disable=not progress, leave=False) as bar:
        if workers <= 1 or len(bounds) < 2:
            for a, b in bounds:
                bar.update(job.write_frames(a, b))
            return
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(bounds)), initializer=_worker_init, initargs=(job,)) as pool:
            for done in pool.imap_unordered(_worker_frames, bounds):
                bar.update(done)


@dataclass(frozen=True)
class _Motion:
    """The car's true motion: its route, distance curve and the camera pose of each frame."""

    route: _scene.Route
    curve_t: np.ndarray  # (M,) s since the drive's start
    curve_s: np.ndarray  # (M,) m along the route at curve_t
    t_rel: np.ndarray  # (N,) frame times, s since the drive's start
    T_world_cam: np.ndarray  # (N, 4, 4) camera-to-world, ENU metres
    s_img: np.ndarray  # (N,) m along the route at each frame


def _generate_into(
    folder: Path, config: DriveConfig, *, progress: bool, workers: int, gps, wheel
) -> dict:
    """Write every file of the drive but synth.yaml into ``folder``; returns the summary.

    ``gps`` and ``wheel`` are the sensor functions `generate` imports (see `_write_gps`,
    `_write_tachometer`).
    """
    layout = _scene.StreetLayout(block_m=config.block_m)
    motion = _plan_motion(config, layout)
    t0 = _seconds_of_day(config.start_datetime)
    times = t0 + motion.t_rel
    job = _frame_job(folder, config, layout, motion)
    _render_frames(job, workers=workers, progress=progress)
    writer = CaptureWriter(folder)
    writer.ground_truth(times, motion.T_world_cam)  # exact, camera-to-world, ENU
    writer.times(times)
    n_pulses = _write_tachometer(writer, config, motion, t0, times, wheel)
    err, origin = _write_gps(writer, config, motion, t0, times, gps)
    writer.camera(
        Intrinsics(config.fx, config.fy, config.cx, config.cy, config.width, config.height),
        gps_origin=origin,
    )
    s_img, n_fix = motion.s_img, len(err)
    return {
        "route_length_m": round(float(s_img[-1] - s_img[0]), 3),
        "mean_speed_mps": round(float((s_img[-1] - s_img[0]) / max(config.duration_s, 1e-9)), 4),
        "tacho_pulses": n_pulses,
        "gps_fixes": int(n_fix),
        "gps_error_rms_m": round(float(np.sqrt(np.mean(err[:, :2] ** 2))) if n_fix else 0.0, 3),
        "moving_objects": len(job.movers),
        "quads": len(job.street.scene),
    }


def _plan_motion(config: DriveConfig, layout: _scene.StreetLayout) -> _Motion:
    """The route (rng stream 10), speed profile (11) and vibrating camera poses (12)."""
    seed, duration = config.seed, config.duration_s
    route = _scene.make_route(
        duration * config.mean_speed_mps * 2.5 + 300.0,
        layout,
        np.random.default_rng([seed, 10]),
        turn_prob=config.turn_prob,
    )
    speed = _scene.SpeedSettings(mean_speed_mps=config.mean_speed_mps, stop_prob=config.stop_prob)
    curve_t, curve_s = _scene.speed_profile(
        route, duration + 1.0, speed, np.random.default_rng([seed, 11])
    )
    t_rel = np.arange(config.frames) / config.fps
    T_world_cam, s_img = _scene.camera_poses(
        route,
        t_rel,
        curve_t,
        curve_s,
        height_m=config.camera_height_m,
        vibration_deg=config.vibration_deg,
        rng=np.random.default_rng([seed, 12]),
    )
    return _Motion(route, curve_t, curve_s, t_rel, T_world_cam, s_img)


def _frame_job(
    folder: Path, config: DriveConfig, layout: _scene.StreetLayout, motion: _Motion
) -> _FrameJob:
    """What rendering the frames needs: the street scene and the moving objects along the route.

    Movers draw from rng stream 13, the exposure drift's two phases from stream 17.
    """
    seed, route = config.seed, motion.route
    street = _scene.build_street_scene(
        route,
        layout,
        seed=seed,
        upto_s_m=float(motion.s_img[-1]) + config.z_far_m,
        parked_car_prob=config.parked_car_prob,
        tree_prob=config.tree_prob,
        n_facade_textures=config.facade_textures,
    )
    movers = _scene.plan_movers(
        route,
        motion.curve_t,
        motion.curve_s,
        cars_per_km=config.moving_cars_per_km,
        cyclists_per_km=config.cyclists_per_km,
        rng=np.random.default_rng([seed, 13]),
    )
    _scene.add_mover_geometry(street.scene, street.pools, movers, seed)
    return _FrameJob(
        folder=folder,
        config=config,
        street=street,
        route=route,
        movers=movers,
        T_world_cam=motion.T_world_cam,
        s_img=motion.s_img,
        t_rel=motion.t_rel,
        gain_phase=tuple(np.random.default_rng([seed, 17]).uniform(0, 2 * math.pi, size=2)),
    )


def _write_tachometer(
    writer: CaptureWriter,
    config: DriveConfig,
    motion: _Motion,
    t0: float,
    times: np.ndarray,
    wheel,
) -> int:
    """Write the Hall pulses and the distance counted at each image; returns the pulse count.

    Pulses follow the true distance curve (rng stream 15); ``times`` are the images' s of day.
    ``wheel`` is (`simulate_tachometer`, `counted_distance`) of `vo.sensors.wheel`.
    """
    simulate_tachometer, counted_distance = wheel
    pulses = simulate_tachometer(
        t0 + motion.curve_t,
        motion.curve_s,
        magnets=config.magnets,
        tyre_diameter_m=config.tyre_diameter_m,
        slip=config.slip,
        slip_std=config.slip_std,
        rng=np.random.default_rng([config.seed, 15]),
    )
    pulses = pulses[pulses <= times[-1] + 0.5]
    dist = counted_distance(
        times, pulses, magnets=config.magnets, tyre_diameter_m=config.tyre_diameter_m
    )
    writer.distances(dist)
    writer.tachometer(pulses, magnets=config.magnets, tyre_diameter_m=config.tyre_diameter_m)
    return int(len(pulses))


def _write_gps(
    writer: CaptureWriter,
    config: DriveConfig,
    motion: _Motion,
    t0: float,
    times: np.ndarray,
    gps,
) -> tuple[np.ndarray, Any]:
    """GPS fixes on whole multiples of the fix period over ``times`` (s of day), written as NMEA.

    Position error is Gauss-Markov (rng stream 14), velocity error white (16). Returns the
    (n_fix, 3) ENU error in metres and the geodetic origin. ``gps`` is (`GeodeticOrigin`,
    `enu_to_geodetic`, `nmea_sentences`) of `vo.sensors.gps`.
    """
    GeodeticOrigin, enu_to_geodetic, nmea_sentences = gps
    seed, curve_t, curve_s = config.seed, motion.curve_t, motion.curve_s
    period = 1.0 / config.gps_rate_hz
    k0 = math.ceil(times[0] / period - 1e-9)
    k1 = math.floor(times[-1] / period + 1e-9)
    fix_t = np.arange(k0, k1 + 1) * period
    s_fix = np.interp(fix_t - t0, curve_t, curve_s)
    xy_fix, heading_fix = motion.route.at(s_fix)
    speed_fix = np.interp(fix_t - t0, curve_t, np.gradient(curve_s, curve_t))
    rng_doppler = np.random.default_rng([seed, 16])
    vel = speed_fix[:, None] * np.stack([np.cos(heading_fix), np.sin(heading_fix)], axis=-1)
    vel = vel + rng_doppler.normal(0.0, config.gps_speed_sigma_mps, size=vel.shape)
    rng_gps = np.random.default_rng([seed, 14])
    n_fix = len(fix_t)
    err = (
        np.stack(
            [
                gauss_markov(n_fix, period, config.gps_sigma_m, config.gps_tau_s, rng_gps),
                gauss_markov(n_fix, period, config.gps_sigma_m, config.gps_tau_s, rng_gps),
                gauss_markov(n_fix, period, config.gps_sigma_up_m, config.gps_tau_s, rng_gps),
            ],
            axis=1,
        )
        if n_fix
        else np.zeros((0, 3))
    )
    origin = GeodeticOrigin(
        config.origin_latitude_deg, config.origin_longitude_deg, config.origin_altitude_m
    )
    enu = np.column_stack([xy_fix, np.full(n_fix, config.camera_height_m)]) + err
    lat, lon, alt = enu_to_geodetic(enu[:, 0], enu[:, 1], enu[:, 2], origin)
    lines = nmea_sentences(
        fix_t,
        np.atleast_1d(lat),
        np.atleast_1d(lon),
        np.atleast_1d(alt),
        speed_mps=np.hypot(vel[:, 0], vel[:, 1]),
        course_deg=np.degrees(np.arctan2(vel[:, 0], vel[:, 1])),  # clockwise from north
        date=config.start_datetime.date(),
    )
    writer.gps_nmea(lines)
    return err, origin


# ---------------------------------------------------------------------------------------------
# command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m vo.synth",
        description="Generate a synthetic urban drive in the capture format.",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="small",
        help="base settings (paper_scale: 13,900 frames, ~4.07 km)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a folder with other settings")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    for f in fields(DriveConfig):
        kind = {"int": int, "float": float, "str": str}.get(str(f.type), str)
        p.add_argument(
            f"--{f.name.replace('_', '-')}",
            dest=f.name,
            type=kind,
            default=None,
            help=f"default {f.default!r} (small preset)",
        )
    return p


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m vo.synth --out DIR --frames 600 --seed 7 [...]``."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = {
        f.name: getattr(args, f.name)
        for f in fields(DriveConfig)
        if getattr(args, f.name) is not None
    }
    try:
        config = dataclasses.replace(PRESETS[args.preset], **overrides)
        out = generate(
            config,
            args.out,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            workers=args.workers,
        )
    except SynthError as exc:
        logging.getLogger(__name__).error("%s", exc)
        return 2
    sys.stdout.write(f"{out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
