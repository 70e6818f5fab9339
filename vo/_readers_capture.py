"""Reader of the paper's capture format (what its camera + tachometer + GPS rig writes).

Layout (see docs of :func:`vo.datasets.open_sequence`)::

    DIR/images/000000.png ...   one image per frame, sorted by name (gray or colour)
    DIR/times.txt               one capture time per image, seconds since the UTC midnight of
                                the recording date (so NMEA hhmmss.ss is on the same clock)
    DIR/distances.txt           cumulative tachometer distance at each image, metres (optional)
    DIR/gps.nmea | gps.csv      GPS log (optional; NMEA $GPGGA/$GPRMC with checksums, RMC's
                                speed over ground kept; CSV time,latitude,longitude[,altitude]
                                [,speed m/s])
    DIR/camera.yaml             fx, fy, cx, cy, width, height, distortion [k1, k2, p1, p2, k3],
                                optional gps_origin {latitude, longitude, altitude}
    DIR/tacho_pulses.txt        optional raw pulse times, seconds
    DIR/tacho.yaml              optional {magnets, tyre_diameter_m}
    DIR/groundtruth.txt         generated drives only: TUM poses, camera-to-world, local ENU
    DIR/synth.yaml              generated drives only: generator settings (kept as metadata)
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vo._readers_base import (
    GroundTruth,
    Intrinsics,
    Sequence,
    check_increasing,
    ground_truth_from_poses,
    interpolate_poses,
    list_images,
    logger,
    read_float_rows_with_lines,
    read_times,
    tum_to_poses,
)
from vo.errors import RecordingError
from vo.gps import GeodeticOrigin, fixes_to_enu, interpolate_to_times, read_gps
from vo.wheel import WheelReadings

GPS_FILES = ("gps.nmea", "gps.csv")
GPS_GAP_WARN_S = 5.0
"""A gap between GPS fixes longer than this (s) is logged as a warning."""


def is_capture(root: Path) -> bool:
    """Whether ``root`` looks like a capture-format folder."""
    return (root / "images").is_dir() and (root / "times.txt").is_file()


def _yaml_line(text: str, key: str) -> int | None:
    pat = re.compile(rf"^\s*{re.escape(key)}\s*:")
    for lineno, line in enumerate(text.splitlines(), start=1):
        if pat.match(line):
            return lineno
    return None


def _load_yaml(path: Path) -> tuple[dict[str, Any], str]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise RecordingError(f"{where}: invalid YAML: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RecordingError(f"{path}:1: expected a mapping of fields, got {type(data).__name__}")
    return data, text


def _field(data: dict[str, Any], text: str, path: Path, key: str, *, kind: type = float) -> Any:
    def where() -> str:
        line = _yaml_line(text, key)
        return f"{path}:{line}" if line is not None else str(path)

    if key not in data:
        raise RecordingError(f"{path}: missing field '{key}'")
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RecordingError(f"{where()}: field '{key}' must be a number, got {value!r}")
    if kind is int:
        if float(value) != int(value) or value < 1:
            raise RecordingError(
                f"{where()}: field '{key}' must be a positive integer, got {value}"
            )
        return int(value)
    if not math.isfinite(float(value)):
        raise RecordingError(f"{where()}: field '{key}' must be finite, got {value}")
    return float(value)


def read_camera_yaml(path: Path) -> tuple[Intrinsics, GeodeticOrigin | None]:
    """Read ``camera.yaml`` of the capture format.

    Raises:
        RecordingError: On a missing or malformed field (names the file, line and field).
    """
    data, text = _load_yaml(path)
    fx, fy, cx, cy = (_field(data, text, path, k) for k in ("fx", "fy", "cx", "cy"))
    width = _field(data, text, path, "width", kind=int)
    height = _field(data, text, path, "height", kind=int)
    dist_raw = data.get("distortion", [0.0] * 5)
    line = _yaml_line(text, "distortion")
    where = f"{path}:{line}" if line is not None else str(path)
    if not isinstance(dist_raw, (list, tuple)) or not all(
        isinstance(d, (int, float)) and not isinstance(d, bool) for d in dist_raw
    ):
        raise RecordingError(
            f"{where}: field 'distortion' must be a list of numbers [k1, k2, p1, p2, k3]"
        )
    if len(dist_raw) not in (4, 5):
        raise RecordingError(
            f"{where}: field 'distortion' must hold [k1, k2, p1, p2(, k3)], got {len(dist_raw)}"
        )
    dist = tuple(float(d) for d in dist_raw) + ((0.0,) if len(dist_raw) == 4 else ())
    try:
        intrinsics = Intrinsics(fx, fy, cx, cy, width, height, dist)
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None

    origin = None
    if "gps_origin" in data:
        o = data["gps_origin"]
        line = _yaml_line(text, "gps_origin")
        where = f"{path}:{line}" if line is not None else str(path)
        if not isinstance(o, dict) or "latitude" not in o or "longitude" not in o:
            raise RecordingError(
                f"{where}: field 'gps_origin' must be {{latitude, longitude[, altitude]}}"
            )
        try:
            origin = GeodeticOrigin(
                float(o["latitude"]), float(o["longitude"]), float(o.get("altitude", 0.0))
            )
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{where}: field 'gps_origin': {exc}") from None
    return intrinsics, origin


def _read_tacho_yaml(path: Path) -> tuple[int | None, float | None]:
    data, text = _load_yaml(path)
    magnets = _field(data, text, path, "magnets", kind=int) if "magnets" in data else None
    tyre = _field(data, text, path, "tyre_diameter_m") if "tyre_diameter_m" in data else None
    if tyre is not None and tyre <= 0:
        raise RecordingError(f"{path}: field 'tyre_diameter_m' must be positive, got {tyre}")
    return magnets, tyre


def _read_exact_gt(path: Path, times: np.ndarray) -> GroundTruth:
    rows, lines = read_float_rows_with_lines(
        path, columns=(8,), what="TUM pose (t tx ty tz qx qy qz qw)"
    )
    if rows.shape[0] == 0:
        raise RecordingError(f"{path}: no poses")
    check_increasing(rows[:, 0], lines, path, what="pose time", strict=True)
    t_gt, T = tum_to_poses(rows)
    if t_gt.shape == times.shape and np.allclose(t_gt, times, rtol=0.0, atol=1e-6):
        return ground_truth_from_poses(times, T, plane=(0, 1), source="exact")
    inside, T_q = interpolate_poses(t_gt, T, times)
    if not np.all(inside):
        i = int(np.flatnonzero(~inside)[0])
        raise RecordingError(
            f"{path}: poses cover [{t_gt[0]:.3f}, {t_gt[-1]:.3f}] s but image {i} is at "
            f"{times[i]:.3f} s"
        )
    return ground_truth_from_poses(times, T_q, plane=(0, 1), source="exact")


def read_capture(root: Path, *, gps_max_extrapolation_s: float = 1.0) -> Sequence:
    """Read a capture-format folder (see the module docstring).

    GPS fixes are converted to ENU at ``camera.yaml``'s ``gps_origin`` (else the first fix) and
    interpolated to the image times (linear, extrapolated by at most
    ``gps_max_extrapolation_s`` beyond the first / last fix); that is ``ground_truth``.

    Raises:
        RecordingError: On unequal counts of images, times and distances; times that go
            backwards or distances that decrease (names the line); malformed camera.yaml
            fields; a GPS log without valid fix or that does not overlap the images in time.
    """
    images = list_images(root / "images")
    n = len(images)
    times_path = root / "times.txt"
    times = read_times(times_path)
    if times.shape[0] != n:
        raise RecordingError(
            f"{times_path}: {times.shape[0]} times but {n} images in {root / 'images'}"
        )
    cam_path = root / "camera.yaml"
    if not cam_path.is_file():
        raise RecordingError(f"{cam_path}: camera.yaml not found (fx, fy, cx, cy, width, height)")
    intrinsics, origin = read_camera_yaml(cam_path)

    wheel = None
    dist_path = root / "distances.txt"
    if dist_path.is_file():
        rows, lines = read_float_rows_with_lines(dist_path, columns=(1,), what="distance (m)")
        dist = rows[:, 0]
        if dist.shape[0] != n:
            raise RecordingError(
                f"{dist_path}: {dist.shape[0]} distances but {n} images and {n} times"
            )
        check_increasing(dist, lines, dist_path, what="cumulative distance", strict=False)
        pulses = None
        pulses_path = root / "tacho_pulses.txt"
        if pulses_path.is_file():
            prow, plines = read_float_rows_with_lines(pulses_path, columns=(1,), what="pulse time")
            pulses = prow[:, 0]
            check_increasing(pulses, plines, pulses_path, what="pulse time", strict=False)
        magnets, tyre = (None, None)
        if (root / "tacho.yaml").is_file():
            magnets, tyre = _read_tacho_yaml(root / "tacho.yaml")
        wheel = WheelReadings(
            times_s=times.copy(),
            distance_m=dist,
            pulse_times_s=pulses,
            magnets=magnets,
            tyre_diameter_m=tyre,
        )

    gps_path = next((root / f for f in GPS_FILES if (root / f).is_file()), None)
    fixes = gt = None
    if gps_path is not None:
        fixes = read_gps(gps_path)
        if len(fixes) > 1:
            gaps = np.diff(fixes.times_s)
            if gaps.max() > GPS_GAP_WARN_S:
                i = int(np.argmax(gaps))
                logger.warning(
                    "%s: GPS gap of %.1f s after the fix at %.3f s; ground truth is linearly "
                    "interpolated across it",
                    gps_path,
                    gaps[i],
                    fixes.times_s[i],
                )
        enu, origin = fixes_to_enu(fixes, origin)
        pos = interpolate_to_times(
            times,
            fixes.times_s,
            enu,
            max_extrapolation_s=gps_max_extrapolation_s,
            what="GPS",
            source=gps_path,
        )
        gt = GroundTruth(
            times_s=times.copy(), positions_m=pos, xz_m=pos[:, :2].copy(), source="gps"
        )

    exact = None
    if (root / "groundtruth.txt").is_file():
        exact = _read_exact_gt(root / "groundtruth.txt", times)

    metadata: dict[str, Any] = {"gps_file": None if gps_path is None else gps_path.name}
    if (root / "synth.yaml").is_file():
        metadata["synth"], _ = _load_yaml(root / "synth.yaml")
    return Sequence(
        name=root.name,
        root=root,
        layout="capture",
        times_s=times,
        intrinsics=intrinsics,
        image_paths=images,
        wheel=wheel,
        ground_truth=gt,
        exact_ground_truth=exact,
        gps_fixes=fixes,
        gps_origin=origin,
        metadata=metadata,
    )
