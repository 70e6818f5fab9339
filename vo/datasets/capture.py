"""Reader of the paper's capture format (what its camera + tachometer + GPS rig writes).

Layout (see docs of :func:`vo.datasets.open_sequence`)::

    DIR/images/000000.png ...   one image per frame, sorted by name (gray or colour)
    DIR/times.txt               one capture time per image, seconds, on the clock camera.yaml
                                declares (see :class:`CaptureClock`); by default seconds since
                                the UTC midnight of the recording date (so NMEA hhmmss.ss is on
                                the same clock), or Unix epoch seconds, detected from values
                                >= 1e9
    DIR/distances.txt           cumulative tachometer distance at each image, metres (optional)
    DIR/gps.nmea | gps.csv      GPS log (optional; NMEA $GPGGA/$GPRMC with checksums, RMC's
                                speed over ground kept; CSV time,latitude,longitude[,altitude]
                                [,speed m/s])
    DIR/camera.yaml             fx, fy, cx, cy, width, height, distortion [k1, k2, p1, p2, k3],
                                optional gps_origin {latitude, longitude, altitude}, optional
                                clock (utc_seconds_of_day | unix | relative) and
                                time_offset_s (relative clock: seconds to add to reach the
                                UTC seconds of day)
    DIR/tacho_pulses.txt        optional raw pulse times, seconds
    DIR/tacho.yaml              optional {magnets, tyre_diameter_m}
    DIR/groundtruth.txt         generated drives only: TUM poses, camera-to-world, local ENU
    DIR/synth.yaml              generated drives only: generator settings (kept as metadata)
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vo.artifacts import write_text_atomic
from vo.datasets.base import (
    GroundTruth,
    Intrinsics,
    Sequence,
    check_increasing,
    ground_truth_from_poses,
    interpolate_poses,
    list_images,
    logger,
    read_float_rows_with_lines,
    read_text_file,
    read_times,
    tum_to_poses,
)
from vo.errors import RecordingError
from vo.sensors.gps import (
    UNIX_EPOCH_MIN_S,
    GeodeticOrigin,
    GpsFixes,
    read_gps,
    unix_to_seconds_of_day,
)
from vo.sensors.wheel import WheelReadings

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
    text = read_text_file(path, what="YAML")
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
    # a principal point off the image is a typo or another camera's calibration
    for key, value, size_key, size in (("cx", cx, "width", width), ("cy", cy, "height", height)):
        if not 0.0 <= value <= size:
            line = _yaml_line(text, key)
            raise RecordingError(
                f"{path}:{line}: field '{key}' = {value:g} lies outside the image "
                f"(the principal point must be in [0, {size_key} = {size}])"
            )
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
                float(o["latitude"]),
                float(o["longitude"]),
                float(o.get("altitude", 0.0)),
                source=f"{where}: field 'gps_origin'",
            )
        except RecordingError:
            raise
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{where}: field 'gps_origin': {exc}") from None
    return intrinsics, origin


class CaptureClock(enum.Enum):
    """The clock ``times.txt`` counts on; ``camera.yaml``'s field ``clock`` declares it.

    The readers put every time on the capture clock, seconds since the UTC midnight of the
    recording date, which NMEA's ``hhmmss.ss`` shares.
    """

    UTC_SECONDS_OF_DAY = "utc_seconds_of_day"
    """Already the capture clock (the default for values below 1e9)."""
    UNIX = "unix"
    """Unix epoch seconds (detected from values >= 1e9): whole days are subtracted."""
    RELATIVE = "relative"
    """Seconds from any start (a capture script's counter): ``time_offset_s`` is added."""


@dataclass(frozen=True)
class ClockSetting:
    """The clock of ``times.txt`` and how it was decided (for messages)."""

    clock: CaptureClock
    offset_s: float
    how: str

    def describe(self) -> str:
        """One phrase: the clock, the offset, and whether it was declared or assumed."""
        offset = (
            f" + time_offset_s {self.offset_s:g}" if self.clock is CaptureClock.RELATIVE else ""
        )
        return f"clock '{self.clock.value}'{offset} ({self.how})"


def read_clock(path: Path, times_s: np.ndarray) -> ClockSetting:
    """The clock of ``times.txt`` from ``camera.yaml`` (fields ``clock``, ``time_offset_s``).

    Without a declaration, times >= 1e9 are Unix epoch seconds and smaller ones seconds since
    the UTC midnight; ``time_offset_s`` alone declares a relative clock.

    Raises:
        RecordingError: On an unknown clock name, a relative clock without an offset, an offset
            with another clock (names the file, line and field).
    """
    data, text = _load_yaml(path)

    def where(key: str) -> str:
        line = _yaml_line(text, key)
        return f"{path}:{line}" if line is not None else str(path)

    offset = _field(data, text, path, "time_offset_s") if "time_offset_s" in data else None
    if "clock" in data:
        names = [c.value for c in CaptureClock]
        try:
            clock = CaptureClock(data["clock"])
        except ValueError:
            raise RecordingError(
                f"{where('clock')}: field 'clock' must be one of {names}, got {data['clock']!r}"
            ) from None
        how = f"declared by {where('clock')}"
    elif offset is not None:
        clock, how = CaptureClock.RELATIVE, f"declared by {where('time_offset_s')}"
    elif times_s.size and float(times_s[0]) >= UNIX_EPOCH_MIN_S:
        clock, how = CaptureClock.UNIX, f"assumed: times >= {UNIX_EPOCH_MIN_S:g}"
    else:
        clock, how = CaptureClock.UTC_SECONDS_OF_DAY, "assumed: no 'clock' field in camera.yaml"
    if clock is CaptureClock.RELATIVE and offset is None:
        raise RecordingError(
            f"{where('clock')}: clock 'relative' needs the field 'time_offset_s' (seconds to add "
            "to reach the UTC seconds of day)"
        )
    if clock is not CaptureClock.RELATIVE and offset is not None:
        raise RecordingError(
            f"{where('time_offset_s')}: field 'time_offset_s' applies to clock 'relative' only, "
            f"not '{clock.value}'"
        )
    return ClockSetting(clock, 0.0 if offset is None else offset, how)


def to_capture_clock(times_s: np.ndarray, setting: ClockSetting, path: Path) -> np.ndarray:
    """``times_s`` of ``path`` on the capture clock (seconds since the UTC midnight).

    Raises:
        RecordingError: If the times do not fit the clock (Unix times below 1e9, seconds of
            day that are negative or look like Unix times).
    """
    t = np.asarray(times_s, dtype=np.float64)
    if t.size == 0:
        return t
    first, last = float(t[0]), float(t[-1])
    if setting.clock is CaptureClock.UNIX:
        if first < UNIX_EPOCH_MIN_S:
            raise RecordingError(
                f"{path}:1: times start at {first} s, below {UNIX_EPOCH_MIN_S:g} for "
                f"{setting.describe()}"
            )
        return unix_to_seconds_of_day(t)
    if setting.clock is CaptureClock.RELATIVE:
        t = t + setting.offset_s
        first, last = float(t[0]), float(t[-1])
    if first < 0.0 or last >= UNIX_EPOCH_MIN_S:
        raise RecordingError(
            f"{path}: times span [{first}, {last}] s, not seconds since a UTC midnight, on "
            f"{setting.describe()}; camera.yaml's field 'clock' (utc_seconds_of_day, unix, "
            "relative with 'time_offset_s') declares another"
        )
    return t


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


def _read_capture_wheel(
    root: Path, times: np.ndarray, clock_shift_s: float
) -> WheelReadings | None:
    """The wheel readings of a capture folder (``distances.txt`` and optional pulses), or None.

    ``times`` are the image times on the capture clock; ``clock_shift_s`` (s) moves the pulse
    times, which count on the clock of ``times.txt``, onto it.

    Raises:
        RecordingError: On a count of distances other than the images', or distances or pulse
            times that decrease (names the line).
    """
    dist_path = root / "distances.txt"
    if not dist_path.is_file():
        return None
    n = times.shape[0]
    rows, lines = read_float_rows_with_lines(dist_path, columns=(1,), what="distance (m)")
    dist = rows[:, 0]
    if dist.shape[0] != n:
        raise RecordingError(f"{dist_path}: {dist.shape[0]} distances but {n} images and {n} times")
    check_increasing(dist, lines, dist_path, what="cumulative distance", strict=False)
    pulses = None
    pulses_path = root / "tacho_pulses.txt"
    if pulses_path.is_file():
        prow, plines = read_float_rows_with_lines(pulses_path, columns=(1,), what="pulse time")
        pulses = prow[:, 0] + clock_shift_s  # the pulses count on the clock of times.txt
        check_increasing(pulses, plines, pulses_path, what="pulse time", strict=False)
    magnets, tyre = (None, None)
    if (root / "tacho.yaml").is_file():
        magnets, tyre = _read_tacho_yaml(root / "tacho.yaml")
    return WheelReadings(
        times_s=times.copy(),
        distance_m=dist,
        pulse_times_s=pulses,
        magnets=magnets,
        tyre_diameter_m=tyre,
    )


def _warn_gps_gap(gps_path: Path, fixes: GpsFixes) -> None:
    """Warn about the longest gap between fixes if it exceeds ``GPS_GAP_WARN_S``."""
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


def read_capture(root: Path, *, gps_max_extrapolation_s: float = 1.0) -> Sequence:
    """Read a capture-format folder (see the module docstring).

    GPS fixes are converted to ENU at ``camera.yaml``'s ``gps_origin`` (else the first fix) and
    interpolated to the image times (linear, extrapolated by at most
    ``gps_max_extrapolation_s`` beyond the first / last fix); that is ``ground_truth``.

    Image times are put on the capture clock that ``camera.yaml`` declares (see
    :func:`read_clock`).

    Raises:
        RecordingError: On unequal counts of images, times and distances; times that go
            backwards or distances that decrease (names the line); malformed camera.yaml
            fields; a GPS log without valid fix or that does not overlap the images in time
            (the message names the clock each was read on and the fields that declare another).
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
    clock = read_clock(cam_path, times)
    raw_first_s = float(times[0]) if times.size else 0.0
    times = to_capture_clock(times, clock, times_path)
    clock_shift_s = float(times[0]) - raw_first_s if times.size else 0.0
    wheel = _read_capture_wheel(root, times, clock_shift_s)

    gps_path = next((root / f for f in GPS_FILES if (root / f).is_file()), None)
    fixes = gt = None
    if gps_path is not None:
        fixes = read_gps(gps_path)
        _warn_gps_gap(gps_path, fixes)
        try:
            gt, origin = GroundTruth.from_gps(
                times,
                fixes,
                origin,
                max_extrapolation_s=gps_max_extrapolation_s,
                source=gps_path,
            )
        except RecordingError as exc:
            raise RecordingError(
                f"{exc}; {times_path.name} was read on {clock.describe()}, {gps_path.name} on "
                f"'{fixes.clock}'; camera.yaml's field 'clock' (utc_seconds_of_day, unix, "
                "relative) and 'time_offset_s' declare another"
            ) from None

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


class CaptureWriter:
    """Writer of the capture format, the counterpart of :func:`read_capture` (one place for both).

    Each method writes one file of the layout in the module docstring, atomically, into
    ``folder`` (e.g. the temporary folder of :func:`vo.artifacts.atomic_folder`). Numbers are
    written with enough digits to read back what was meant: times to the microsecond (a
    camera clock's resolution), wheel distances and pulse times exactly (shortest round-trip
    form), poses to the nanometre.

    Example:
        >>> import tempfile, pathlib
        >>> w = CaptureWriter(pathlib.Path(tempfile.mkdtemp()))
        >>> w.times(np.array([0.0, 0.1]))
        >>> (w.folder / "times.txt").read_text().split()
        ['0.000000', '0.100000']
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        (self.folder / "images").mkdir(parents=True, exist_ok=True)

    def image_path(self, index: int, image_format: str = "png") -> Path:
        """Where frame ``index`` goes: ``images/NNNNNN.png`` (or ``.jpg``)."""
        return self.folder / "images" / f"{index:06d}.{image_format}"

    def image(self, index: int, image: np.ndarray, *, image_format: str = "png") -> None:
        """Write frame ``index`` (8-bit gray or BGR) as PNG (lossless) or JPEG (quality 95).

        PNG is written uncompressed (deflate level 0, no filter): lossless like any PNG. The
        frames written here are the generators' noisy renders, which deflate shrinks by about
        a third at many times the time to write and to read them (docs/decisions.md,
        "generator speed").

        Raises:
            RecordingError: for another format, or when OpenCV cannot write it.
        """
        import cv2

        if image_format == "png":
            params = [
                *(cv2.IMWRITE_PNG_COMPRESSION, 0),
                *(cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE),
            ]
        elif image_format == "jpg":
            params = [cv2.IMWRITE_JPEG_QUALITY, 95]
        else:
            raise RecordingError(f"image_format: expected 'png' or 'jpg', got {image_format!r}")
        path = self.image_path(index, image_format)
        if not cv2.imwrite(str(path), image, params):
            raise RecordingError(f"{path}: could not write the image")

    def times(self, times_s: np.ndarray) -> None:
        """``times.txt``: one capture time per image, seconds."""
        self._column("times.txt", times_s, "{:.6f}")

    def distances(self, distance_m: np.ndarray) -> None:
        """``distances.txt``: the cumulative tachometer distance at each image, metres."""
        self._column("distances.txt", distance_m, "{!r}")

    def tachometer(
        self, pulse_times_s: np.ndarray, *, magnets: int, tyre_diameter_m: float
    ) -> None:
        """``tacho_pulses.txt`` (raw pulse times, seconds) and ``tacho.yaml`` (the wheel)."""
        self._column("tacho_pulses.txt", pulse_times_s, "{!r}")
        wheel = {"magnets": int(magnets), "tyre_diameter_m": float(tyre_diameter_m)}
        self._text("tacho.yaml", yaml.safe_dump(wheel, sort_keys=False))

    def camera(
        self,
        intrinsics: Intrinsics,
        *,
        gps_origin: GeodeticOrigin | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """``camera.yaml``: pinhole, distortion, GPS origin and further fields (``clock``)."""
        data: dict[str, Any] = {
            "fx": float(intrinsics.fx),
            "fy": float(intrinsics.fy),
            "cx": float(intrinsics.cx),
            "cy": float(intrinsics.cy),
            "width": int(intrinsics.width),
            "height": int(intrinsics.height),
            "distortion": [float(d) for d in intrinsics.distortion],
        }
        if gps_origin is not None:
            data["gps_origin"] = {
                "latitude": float(gps_origin.latitude_deg),
                "longitude": float(gps_origin.longitude_deg),
                "altitude": float(gps_origin.altitude_m),
            }
        data.update(extra or {})
        self._text("camera.yaml", yaml.safe_dump(data, sort_keys=False))

    def gps_nmea(self, sentences: list[str]) -> None:
        """``gps.nmea``: the sentences with CRLF line ends."""
        self._text("gps.nmea", "".join(line + "\r\n" for line in sentences))

    def gps_csv(
        self, times_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray
    ) -> None:
        """``gps.csv``: ``time,latitude,longitude,altitude`` rows."""
        rows = zip(
            *(np.asarray(a, float).tolist() for a in (times_s, lat_deg, lon_deg, alt_m)),
            strict=True,
        )
        body = "".join(f"{t!r},{a!r},{b!r},{c!r}\n" for t, a, b, c in rows)
        self._text("gps.csv", "time,latitude,longitude,altitude\n" + body)

    def ground_truth(self, times_s: np.ndarray, T_world_cam: np.ndarray) -> None:
        """``groundtruth.txt``: exact camera-to-world poses (N, 4, 4), TUM rows."""
        from scipy.spatial.transform import Rotation

        T = np.asarray(T_world_cam, dtype=np.float64)
        quat = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # x, y, z, w
        rows = np.column_stack([np.asarray(times_s, np.float64), T[:, :3, 3], quat])
        self._text(
            "groundtruth.txt",
            "".join(f"{r[0]:.6f} " + " ".join(f"{v:.9f}" for v in r[1:]) + "\n" for r in rows),
        )

    def metadata(self, settings: dict[str, Any]) -> None:
        """``synth.yaml``: how a generated recording was made (kept as metadata)."""
        self._text("synth.yaml", yaml.safe_dump(settings, sort_keys=False))

    def _column(self, name: str, values: np.ndarray, fmt: str) -> None:
        column = np.asarray(values, dtype=np.float64).tolist()  # Python floats: repr round-trips
        self._text(name, "".join(fmt.format(v) + "\n" for v in column))

    def _text(self, name: str, text: str) -> None:
        write_text_atomic(self.folder / name, text)
