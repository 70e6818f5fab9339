"""GPS fixes: NMEA 0183 and CSV logs, geodetic <-> local ENU, interpolation to image times.

The local metric frame of the project is ENU (x east, y north, z up, metres) at a geodetic
origin; its ground plane (east, north) plays the paper's XZ plane.

Clock convention (shared with the capture format and the generator): an NMEA sentence carries
the UTC time of day ``hhmmss.ss``; the capture clock of ``times.txt`` counts seconds since the UTC
midnight of the recording date, so a fix at ``hh:mm:ss.ss`` has the capture time
``3600 hh + 60 mm + ss.ss``. A recording that runs past midnight keeps counting (86400 s is added
after the wrap, detected from the $GPRMC date where present, else from a time-of-day jump back of
more than 12 h).

Example:
    >>> origin = GeodeticOrigin(20.5472, -100.6842, 1750.0)
    >>> enu = geodetic_to_enu(20.5473, -100.6842, 1750.0, origin)
    >>> round(float(enu[1]), 1)
    11.1
"""

from __future__ import annotations

import csv
import datetime as _dt
import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymap3d
import pynmea2

from vo.errors import RecordingError

__all__ = [
    "GeodeticOrigin",
    "GpsFixes",
    "ecef_to_enu",
    "enu_to_geodetic",
    "fixes_to_enu",
    "geodetic_to_enu",
    "interpolate_to_times",
    "nmea_sentences",
    "read_gps",
    "read_gps_csv",
    "read_nmea",
]

logger = logging.getLogger(__name__)

SECONDS_PER_DAY = 86400.0

KNOTS_TO_MPS = 1852.0 / 3600.0
"""One knot (NMEA speed over ground unit) in m/s."""


@dataclass(frozen=True)
class GeodeticOrigin:
    """The geodetic origin of a local ENU frame (WGS84).

    Attributes:
        latitude_deg: Latitude in degrees, north positive.
        longitude_deg: Longitude in degrees, east positive.
        altitude_m: Ellipsoidal height in metres.
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float = 0.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.latitude_deg <= 90.0 or not math.isfinite(self.latitude_deg):
            raise ValueError(f"latitude_deg must lie in [-90, 90], got {self.latitude_deg}")
        if not -180.0 <= self.longitude_deg <= 180.0 or not math.isfinite(self.longitude_deg):
            raise ValueError(f"longitude_deg must lie in [-180, 180], got {self.longitude_deg}")
        if not math.isfinite(self.altitude_m):
            raise ValueError(f"altitude_m must be finite, got {self.altitude_m}")


@dataclass(frozen=True)
class GpsFixes:
    """Valid GPS fixes of one log, in time order.

    Attributes:
        times_s: (M,) capture-clock seconds (since the UTC midnight of the recording date),
            strictly increasing.
        latitude_deg: (M,) degrees.
        longitude_deg: (M,) degrees.
        altitude_m: (M,) metres (0 where the log carries none).
        source: The file the fixes were read from, if any.
        n_skipped: Lines skipped as invalid (bad checksum, unparsable, no fix).
        speed_mps: (M,) speed over ground, m/s ($GPRMC field 7, the receiver's Doppler speed;
            CSV column ``speed``), NaN where a fix carries none; None if no fix carries one.
    """

    times_s: np.ndarray
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray
    altitude_m: np.ndarray
    source: Path | None = None
    n_skipped: int = 0
    speed_mps: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def has_altitude(self) -> bool:
        """Whether any fix carries a non-zero altitude."""
        return bool(np.any(self.altitude_m != 0.0))

    @property
    def has_speed(self) -> bool:
        """Whether every fix carries a speed over ground."""
        return self.speed_mps is not None and bool(np.all(np.isfinite(self.speed_mps)))


# ---------------------------------------------------------------------------------------------
# geodesy


def geodetic_to_enu(
    latitude_deg: np.ndarray | float,
    longitude_deg: np.ndarray | float,
    altitude_m: np.ndarray | float,
    origin: GeodeticOrigin,
) -> np.ndarray:
    """Convert WGS84 geodetic coordinates to local ENU metres at ``origin`` (pymap3d).

    Args:
        latitude_deg: (...) degrees.
        longitude_deg: (...) degrees.
        altitude_m: (...) ellipsoidal height, metres.
        origin: The ENU origin.

    Returns:
        (..., 3) array of (east, north, up) in metres.
    """
    e, n, u = pymap3d.geodetic2enu(
        np.asarray(latitude_deg, dtype=np.float64),
        np.asarray(longitude_deg, dtype=np.float64),
        np.asarray(altitude_m, dtype=np.float64),
        origin.latitude_deg,
        origin.longitude_deg,
        origin.altitude_m,
    )
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(np.float64)


def enu_to_geodetic(
    east_m: np.ndarray | float,
    north_m: np.ndarray | float,
    up_m: np.ndarray | float,
    origin: GeodeticOrigin,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convert local ENU metres at ``origin`` to WGS84 geodetic coordinates (pymap3d).

    Args:
        east_m: (...) metres.
        north_m: (...) metres.
        up_m: (...) metres.
        origin: The ENU origin.

    Returns:
        (latitude_deg, longitude_deg, altitude_m), each (...).
    """
    lat, lon, alt = pymap3d.enu2geodetic(
        np.asarray(east_m, dtype=np.float64),
        np.asarray(north_m, dtype=np.float64),
        np.asarray(up_m, dtype=np.float64),
        origin.latitude_deg,
        origin.longitude_deg,
        origin.altitude_m,
    )
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def ecef_to_enu(
    ecef_m: np.ndarray, origin: GeodeticOrigin | None = None
) -> tuple[np.ndarray, GeodeticOrigin]:
    """Convert ECEF positions to local ENU metres (pymap3d).

    Args:
        ecef_m: (M, 3) ECEF x, y, z in metres.
        origin: The ENU origin; defaults to the geodetic position of the first row.

    Returns:
        ((M, 3) ENU metres, the origin used).

    Raises:
        ValueError: If ``ecef_m`` is not (M, 3) with M >= 1.
    """
    ecef = np.asarray(ecef_m, dtype=np.float64)
    if ecef.ndim != 2 or ecef.shape[1] != 3 or ecef.shape[0] == 0:
        raise ValueError(f"ecef_m must have shape (M, 3), got {ecef.shape}")
    if origin is None:
        lat, lon, alt = pymap3d.ecef2geodetic(*ecef[0])
        origin = GeodeticOrigin(float(lat), float(lon), float(alt))
    e, n, u = pymap3d.ecef2enu(
        ecef[:, 0],
        ecef[:, 1],
        ecef[:, 2],
        origin.latitude_deg,
        origin.longitude_deg,
        origin.altitude_m,
    )
    return np.stack([e, n, u], axis=-1), origin


def fixes_to_enu(
    fixes: GpsFixes, origin: GeodeticOrigin | None = None
) -> tuple[np.ndarray, GeodeticOrigin]:
    """Convert fixes to local ENU metres.

    Args:
        fixes: The fixes.
        origin: The ENU origin; defaults to the first fix.

    Returns:
        ((M, 3) ENU metres, the origin used).
    """
    if origin is None:
        origin = GeodeticOrigin(
            float(fixes.latitude_deg[0]),
            float(fixes.longitude_deg[0]),
            float(fixes.altitude_m[0]),
        )
    enu = geodetic_to_enu(fixes.latitude_deg, fixes.longitude_deg, fixes.altitude_m, origin)
    return enu, origin


# ---------------------------------------------------------------------------------------------
# NMEA


def _seconds_of_day(t: _dt.time) -> float:
    return t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond * 1e-6


def _first_message(exc: BaseException) -> str:
    """The text of a pynmea2 error: its first argument, unwrapped from the (text, fields) tuple."""
    arg: object = exc.args[0] if exc.args else exc
    while isinstance(arg, tuple) and arg:
        arg = arg[0]
    return str(arg)


def read_nmea(path: str | Path) -> GpsFixes:
    """Read the valid fixes of an NMEA 0183 log ($GPGGA and $GPRMC, any talker id).

    Every sentence must carry a checksum that matches (parsed by pynmea2 in strict mode).
    Lines with a bad or missing checksum, unparsable lines and sentences without a fix
    (GGA quality 0, RMC status V) are skipped and counted; a warning names the first ones.
    A GGA and an RMC at the same time of day form one fix (GGA gives the altitude, RMC the
    speed over ground).

    Args:
        path: The ``.nmea`` file.

    Returns:
        The fixes, times in capture-clock seconds (see the module docstring).

    Raises:
        RecordingError: If the file cannot be read, holds no valid fix, or its fix times go
            backwards (the message names the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read GPS log: {exc}") from exc

    # pass 1: valid fix sentences as (line, tod_s, lat, lon, alt | None, date | None,
    # speed m/s | None)
    records: list[tuple[int, float, float, float, float | None, _dt.date | None, float | None]] = []
    skipped: list[tuple[int, str]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError as exc:
            skipped.append((lineno, f"bad checksum ({_first_message(exc)})"))
            continue
        except (pynmea2.ParseError, ValueError, TypeError) as exc:
            skipped.append((lineno, f"unparsable ({_first_message(exc)})"))
            continue
        kind = getattr(msg, "sentence_type", "")
        if kind not in ("GGA", "RMC"):
            continue  # other sentences ($GPGSV, $GPVTG, ...) are fine but carry no fix we use
        try:
            tod_obj = msg.timestamp
            lat = msg.latitude
            lon = msg.longitude
            if kind == "GGA":
                is_valid = int(msg.gps_qual or 0) > 0
                alt = float(msg.altitude) if msg.altitude not in (None, "") else None
                date, speed = None, None
            else:
                is_valid = msg.status == "A"
                alt = None
                date = getattr(msg, "datestamp", None)
                speed = (
                    float(msg.spd_over_grnd) * KNOTS_TO_MPS
                    if msg.spd_over_grnd not in (None, "")
                    else None
                )
                if speed is not None and not (math.isfinite(speed) and speed >= 0.0):
                    raise ValueError(f"speed over ground {msg.spd_over_grnd!r} knots")
        except (ValueError, TypeError, AttributeError) as exc:
            skipped.append((lineno, f"bad field ({exc})"))
            continue
        if not is_valid or tod_obj is None or not msg.lat or not msg.lon:
            skipped.append((lineno, "no fix"))
            continue
        records.append((lineno, _seconds_of_day(tod_obj), lat, lon, alt, date, speed))

    # pass 2: capture times. A sentence without a date (GGA) takes the date of an RMC of the
    # same time of day next to it; otherwise a jump back of the time of day by more than 12 h
    # is a midnight wrap.
    dates: list[_dt.date | None] = [r[5] for r in records]
    for i, r in enumerate(records):
        if dates[i] is None:
            for j in (i + 1, i - 1, i + 2, i - 2):
                if 0 <= j < len(records) and records[j][5] is not None and records[j][1] == r[1]:
                    dates[i] = records[j][5]
                    break
    first_date = next((d for d in dates if d is not None), None)
    fixes: dict[float, list] = {}  # capture time -> [lat, lon, alt, has_alt, speed]
    order: list[float] = []
    day_offset = 0.0
    last_t: float | None = None
    for (lineno, tod, lat, lon, alt, _, speed), date in zip(records, dates, strict=True):
        if date is not None and first_date is not None:
            day_offset = (date - first_date).days * SECONDS_PER_DAY
        elif last_t is not None and tod + day_offset < last_t - SECONDS_PER_DAY / 2:
            day_offset += SECONDS_PER_DAY
        t = tod + day_offset
        last_t = t
        entry = fixes.get(t)
        if entry is None:
            if order and t < order[-1]:
                raise RecordingError(
                    f"{path}:{lineno}: GPS time {t:.3f} s goes backwards "
                    f"(previous fix at {order[-1]:.3f} s)"
                )
            fixes[t] = [
                lat,
                lon,
                alt if alt is not None else 0.0,
                alt is not None,
                math.nan if speed is None else speed,
            ]
            order.append(t)
        else:
            if alt is not None and not entry[3]:
                entry[2] = alt
                entry[3] = True
            if speed is not None and math.isnan(entry[4]):
                entry[4] = speed

    if skipped:
        shown = "; ".join(f"line {n}: {why}" for n, why in skipped[:5])
        logger.warning(
            "%s: skipped %d invalid NMEA line(s) (%s%s)",
            path,
            len(skipped),
            shown,
            ", ..." if len(skipped) > 5 else "",
        )
    if not order:
        raise RecordingError(
            f"{path}: no valid GPS fix ({len(skipped)} line(s) skipped"
            + (f"; first: line {skipped[0][0]}: {skipped[0][1]}" if skipped else "")
            + ")"
        )
    times = np.asarray(order, dtype=np.float64)
    vals = np.asarray([fixes[t][:3] for t in order], dtype=np.float64)
    speed_mps = np.asarray([fixes[t][4] for t in order], dtype=np.float64)
    return GpsFixes(
        times_s=times,
        latitude_deg=vals[:, 0],
        longitude_deg=vals[:, 1],
        altitude_m=vals[:, 2],
        source=path,
        n_skipped=len(skipped),
        speed_mps=None if np.all(np.isnan(speed_mps)) else speed_mps,
    )


def _nmea_latlon(value_deg: float, positive: str, negative: str, deg_width: int) -> tuple[str, str]:
    hemi = positive if value_deg >= 0 else negative
    v = abs(value_deg)
    deg = int(v)
    minutes = (v - deg) * 60.0
    if round(minutes, 6) >= 60.0:
        deg += 1
        minutes = 0.0
    return f"{deg:0{deg_width}d}{minutes:09.6f}", hemi


def nmea_sentences(
    times_s: Iterable[float],
    latitude_deg: Iterable[float],
    longitude_deg: Iterable[float],
    altitude_m: Iterable[float],
    *,
    speed_mps: Iterable[float] | None = None,
    course_deg: Iterable[float] | None = None,
    date: _dt.date = _dt.date(2014, 6, 1),
    num_sats: int = 8,
    hdop: float = 1.0,
    talker: str = "GP",
) -> list[str]:
    """Format fixes as NMEA 0183 $GPGGA + $GPRMC sentence pairs with checksums (pynmea2).

    Args:
        times_s: (M,) capture-clock seconds since the UTC midnight of ``date``.
        latitude_deg: (M,) degrees.
        longitude_deg: (M,) degrees.
        altitude_m: (M,) metres.
        speed_mps: (M,) speed over ground, m/s, written to RMC in knots; None leaves the
            field empty (unknown).
        course_deg: (M,) course over ground, degrees clockwise from true north; None leaves
            the field empty.
        date: The recording date (UTC); times past 86400 s roll into the next days.
        num_sats: Satellites in use written to GGA.
        hdop: Horizontal dilution of precision written to GGA.
        talker: Talker id ("GP" for GPS).

    Returns:
        2 M sentences (GGA then RMC per fix), without line endings.
    """
    times = np.atleast_1d(np.asarray(list(times_s), dtype=np.float64))
    n = times.shape[0]
    speeds = [""] * n if speed_mps is None else [f"{v / KNOTS_TO_MPS:.3f}" for v in speed_mps]
    courses = [""] * n if course_deg is None else [f"{c % 360.0:.1f}" for c in course_deg]
    if len(speeds) != n or len(courses) != n:
        raise ValueError(f"speed_mps and course_deg must have {n} values, like times_s")
    out: list[str] = []
    for t, lat, lon, alt, sog, cog in zip(
        times, latitude_deg, longitude_deg, altitude_m, speeds, courses, strict=True
    ):
        # NMEA keeps centiseconds: round once, then split (59.996 s -> the next minute)
        day, cs = divmod(int(round(float(t) * 100.0)), 8640000)
        hh, cs = divmod(cs, 360000)
        mm, cs = divmod(cs, 6000)
        hms = f"{hh:02d}{mm:02d}{cs // 100:02d}.{cs % 100:02d}"
        d = date + _dt.timedelta(days=int(day))
        la, la_h = _nmea_latlon(float(lat), "N", "S", 2)
        lo, lo_h = _nmea_latlon(float(lon), "E", "W", 3)
        gga = pynmea2.GGA(
            talker,
            "GGA",
            (hms, la, la_h, lo, lo_h, "1", f"{num_sats:02d}", f"{hdop:.1f}")
            + (f"{float(alt):.2f}", "M", "0.0", "M", "", ""),
        )
        rmc = pynmea2.RMC(
            talker,
            "RMC",
            (hms, "A", la, la_h, lo, lo_h, sog, cog, d.strftime("%d%m%y"), "", ""),
        )
        out.append(str(gga))
        out.append(str(rmc))
    return out


# ---------------------------------------------------------------------------------------------
# CSV


def read_gps_csv(path: str | Path) -> GpsFixes:
    """Read ``gps.csv``: header ``time,latitude,longitude[,altitude][,speed]``, one fix per row.

    Args:
        path: The CSV file; time in capture-clock seconds, angles in degrees, altitude in
            metres, speed over ground in m/s.

    Returns:
        The fixes.

    Raises:
        RecordingError: On a missing column, a non-numeric field, times that do not increase,
            or no rows (the message names the file, line and field).
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read GPS log: {exc}") from exc
    if not rows:
        raise RecordingError(f"{path}:1: empty GPS CSV (expected header time,latitude,longitude)")
    header = [h.strip().lower() for h in rows[0]]
    needed = ["time", "latitude", "longitude"]
    for name in needed:
        if name not in header:
            raise RecordingError(f"{path}:1: header lacks column '{name}' (got {rows[0]})")
    cols = needed + [c for c in ("altitude", "speed") if c in header]
    idx = [header.index(c) for c in cols]
    data: list[list[float]] = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not f.strip() for f in row):
            continue
        vals = []
        for c, i in zip(cols, idx, strict=True):
            try:
                v = float(row[i])
            except (IndexError, ValueError):
                field = row[i] if i < len(row) else "<missing>"
                raise RecordingError(
                    f"{path}:{lineno}: field '{c}' is not a number: {field!r}"
                ) from None
            if not math.isfinite(v):
                raise RecordingError(f"{path}:{lineno}: field '{c}' is not finite: {v}")
            if c == "speed" and v < 0:
                raise RecordingError(f"{path}:{lineno}: field 'speed' is negative: {v}")
            vals.append(v)
        if data and vals[0] <= data[-1][0]:
            raise RecordingError(
                f"{path}:{lineno}: GPS time {vals[0]} does not increase (previous {data[-1][0]})"
            )
        data.append(vals)
    if not data:
        raise RecordingError(f"{path}: no GPS fix rows")
    arr = np.asarray(data, dtype=np.float64)
    alt = arr[:, cols.index("altitude")] if "altitude" in cols else np.zeros(arr.shape[0])
    speed = arr[:, cols.index("speed")] if "speed" in cols else None
    return GpsFixes(arr[:, 0], arr[:, 1], arr[:, 2], alt, source=path, n_skipped=0, speed_mps=speed)


def read_gps(path: str | Path) -> GpsFixes:
    """Read a GPS log by its suffix: ``.csv`` as :func:`read_gps_csv`, else NMEA."""
    path = Path(path)
    return read_gps_csv(path) if path.suffix.lower() == ".csv" else read_nmea(path)


# ---------------------------------------------------------------------------------------------
# interpolation


def interpolate_to_times(
    query_times_s: np.ndarray,
    sample_times_s: np.ndarray,
    values: np.ndarray,
    *,
    max_extrapolation_s: float = 1.0,
    what: str = "GPS",
    source: str | Path | None = None,
) -> np.ndarray:
    """Linearly interpolate samples (e.g. ENU fixes) to query times (e.g. image times).

    Query times up to ``max_extrapolation_s`` outside the sample span are extrapolated along the
    first or last segment (a 1 Hz GPS log rarely brackets the first and last image exactly).

    Args:
        query_times_s: (N,) seconds.
        sample_times_s: (M,) seconds, strictly increasing, M >= 1 (M = 1 needs all queries at
            that time within the tolerance, and holds the value).
        values: (M,) or (M, D) values at the sample times.
        max_extrapolation_s: How far outside the sample span a query may lie.
        what: Name of the signal for error messages.
        source: The file the samples came from, for error messages.

    Returns:
        (N,) or (N, D) interpolated values.

    Raises:
        RecordingError: If the samples do not overlap the query times (some query lies further
            than ``max_extrapolation_s`` outside the sample span).
    """
    q = np.asarray(query_times_s, dtype=np.float64)
    ts = np.asarray(sample_times_s, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    where = f"{source}: " if source is not None else ""
    if ts.ndim != 1 or ts.shape[0] == 0 or v.shape[0] != ts.shape[0]:
        raise RecordingError(f"{where}{what}: need M >= 1 samples with matching values")
    if q.size == 0:
        return np.zeros((0,) + v.shape[1:])
    lo, hi = ts[0] - max_extrapolation_s, ts[-1] + max_extrapolation_s
    bad = np.flatnonzero((q < lo) | (q > hi))
    if bad.size:
        i = int(bad[0])
        raise RecordingError(
            f"{where}{what} does not overlap the images in time: {what} covers "
            f"[{ts[0]:.3f}, {ts[-1]:.3f}] s, image {i} is at {q[i]:.3f} s "
            f"({bad.size} image(s) outside, tolerance {max_extrapolation_s} s)"
        )
    flat = v.reshape(v.shape[0], -1)
    if ts.shape[0] == 1:
        return np.broadcast_to(v[0], (q.shape[0],) + v.shape[1:]).copy()
    seg = np.clip(np.searchsorted(ts, q, side="right") - 1, 0, ts.shape[0] - 2)
    frac = (q - ts[seg]) / (ts[seg + 1] - ts[seg])
    out = flat[seg] + frac[:, None] * (flat[seg + 1] - flat[seg])
    return out.reshape((q.shape[0],) + v.shape[1:])
