"""Replay a recording through the odometer: ``python -m vo.stream DIR [--model RUN_DIR]``.

Reads any supported layout (:func:`vo.datasets.open_sequence`), feeds :class:`vo.odometer.Odometer`
the recording's measurements in time order (tachometer pulses or wheel distances and GPS fixes
at their own times, each before an image of the same time), as fast as it can or, with
``--realtime``, at the recording's own pace, and writes as it goes (appended and flushed per
frame, so a crash keeps what was done):

- ``route.tum``: the fused route (TUM: ``t x y z qx qy qz qw``, X and Z on the ground, y = 0);
- ``steps.csv``: per image ``t, x, z, heading, v_fused, omega, v_tacho, v_vo_scaled, distance,
  vo_status, vo_valid, revised, provisional, clipped, late`` (metres, radians).

At the end it prints the per-frame latency (p50 / p99), the frames dropped for being late, and,
where the recording has ground truth, the fused route's error (rigid alignment, the final
position's error as a share of the distance driven).

Latency and drops (`feed`). As fast as it can, a frame's latency is the odometer's time for the
image (`Odometer.add_image`), which includes waiting for the previous keyframe's mapping, as
the frames follow each other with no pause for it to run in. With ``--realtime`` each image
*arrives* at its recording time on the replay clock, and its latency is arrival -> fused
output: any wait for the odometer to finish the previous frame and for the previous keyframe's
mapping (run while the odometer waits for the image) counts. A frame whose time has passed by
more than one frame period when the odometer is free to take it is dropped: it is not
processed, and its step goes on the wheel.

The odometer maps keyframes after its answer by default; ``--mapping inline`` maps before it (no
thread; the revised steps are the same, see `vo.odometer`).

    python -m vo.stream ../shared/data/kitti00_f0-299 --simulate-wheel --out streamed
    python -m vo.stream DRIVE_DIR --model outputs/RUN/ --realtime
"""

from __future__ import annotations

import argparse
import heapq
import logging
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from vo.odometer import Odometer, OdometryStep, TachometerModel

if TYPE_CHECKING:
    from vo.datasets import Sequence

__all__ = ["ReplayReport", "StepWriter", "feed", "main", "odometer_for", "replay"]

logger = logging.getLogger(__name__)

_WHEEL, _GPS, _IMAGE = 0, 1, 2  # at equal times: the wheel and GPS first, then the image


def _events(seq: Sequence) -> Iterator[tuple[float, int, Any]]:
    """The recording's measurements as (time, kind, payload), in time order."""
    streams: list[Iterator[tuple[float, int, Any]]] = []
    w = seq.wheel
    if w is not None:
        if w.pulse_times_s is not None and w.magnets is not None and w.tyre_diameter_m is not None:
            pulses = np.asarray(w.pulse_times_s, dtype=np.float64)
            streams.append((float(t), _WHEEL, ("pulse", float(t))) for t in pulses)
        else:
            streams.append(
                (float(t), _WHEEL, ("distance", float(d)))
                for t, d in zip(w.times_s, w.distance_m, strict=True)
            )
    fixes, origin = seq.gps_fixes, seq.gps_origin
    if fixes is not None and len(fixes):
        from vo.sensors.gps import fixes_to_enu

        enu, _ = fixes_to_enu(fixes, origin)
        streams.append(
            (float(t), _GPS, (float(e[0]), float(e[1])))
            for t, e in zip(fixes.times_s, enu, strict=True)
        )
    streams.append((float(t), _IMAGE, i) for i, t in enumerate(seq.times_s))
    return heapq.merge(*streams, key=lambda e: (e[0], e[1]))


def feed(
    seq: Sequence,
    odometer: Odometer,
    *,
    realtime: bool = False,
    frames: Callable[[int], np.ndarray] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> Iterator[tuple[OdometryStep, float, bool]]:
    """Feed `seq` to `odometer` in time order; yield each image's step, latency (s), lateness.

    Args:
        seq: the recording.
        odometer: the odometer (fresh).
        realtime: pace the images at the recording's times; drop a frame that is more than one
            frame period late when the odometer is ready for it (it is fed as None).
        frames: image i (default ``seq.frame``), e.g. to blank some frames.
        clock: seconds (for tests).

    Yields:
        (step, latency s, whether it was dropped as late); the latency is the odometer's time
        for the image, or with `realtime` the time from the image's arrival (its recording
        time on the replay clock) to the step (module docstring).
    """
    frame_of = seq.frame if frames is None else frames
    times = np.asarray(seq.times_s, dtype=np.float64)
    period = float(np.median(np.diff(times))) if times.size > 1 else 0.0
    start = clock()
    for t, kind, payload in _events(seq):
        if kind == _WHEEL:
            what, value = payload
            if what == "pulse":
                odometer.add_pulses(value)
            else:
                odometer.add_distance(t, value)
            continue
        if kind == _GPS:
            odometer.add_gps(t, payload)
            continue
        i = payload
        late = False
        if realtime:
            due = start + (t - times[0])  # the image's arrival
            now = clock()
            if now < due:
                time.sleep(due - now)
            late = clock() - due > period
        img = None if late else frame_of(i)
        c0 = due if realtime else clock()
        step = odometer.add_image(t, img)
        yield step, clock() - c0, late


def odometer_for(
    seq: Sequence,
    model: str | Path | None = None,
    **kwargs: Any,
) -> Odometer:
    """An odometer for `seq`'s camera and tachometer, with a pipeline run's fusion if given.

    Raises:
        vo.errors.RecordingError: if the recording has no wheel readings.
    """
    from vo.errors import RecordingError

    if seq.wheel is None:
        raise RecordingError(f"{seq.root}: no wheel readings; the odometer needs the tachometer")
    w = seq.wheel
    has_pulses = (
        w.pulse_times_s is not None and w.magnets is not None and w.tyre_diameter_m is not None
    )
    wheel = TachometerModel(
        magnets=w.magnets if w.magnets is not None else 8,
        tyre_diameter_m=w.tyre_diameter_m if w.tyre_diameter_m is not None else 0.632,
        reads="pulses" if has_pulses else "distance",
    )
    K = np.asarray(seq.intrinsics.K, dtype=np.float64)
    dist = np.asarray(seq.intrinsics.distortion, dtype=np.float64)
    period = float(np.median(np.diff(seq.times_s)))
    if model is not None:
        return Odometer.from_run(model, K, wheel, frame_period_s=period, distortion=dist, **kwargs)
    kwargs.setdefault("scale_window_steps", max(1, int(round(10.0 / period))))
    return Odometer(K, wheel, distortion=dist, **kwargs)


class StepWriter:
    """Writes the TUM route and the per-step CSV as the steps come (append + flush)."""

    COLUMNS = (
        "t,x,z,heading,v_fused,omega,v_tacho,v_vo_scaled,distance,vo_status,vo_valid,revised,"
        "provisional,clipped,late"
    )

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.tum: TextIO = (out_dir / "route.tum").open("w")
        self.csv: TextIO = (out_dir / "steps.csv").open("w")
        self.csv.write(self.COLUMNS + "\n")

    def write(self, s: OdometryStep, late: bool) -> None:
        """Append one step to both files and flush them."""
        h = 0.5 * s.heading_rad  # rotation about the camera's y axis (down): yaw of the route
        self.tum.write(
            f"{s.time_s:.6f} {s.x_m:.6f} 0 {s.z_m:.6f} 0 {-np.sin(h):.9f} 0 {np.cos(h):.9f}\n"
        )
        self.csv.write(
            f"{s.time_s:.6f},{s.x_m:.6f},{s.z_m:.6f},{s.heading_rad:.9f},{s.v_fused_m:.9f},"
            f"{s.omega_rad:.9f},{s.v_tacho_m:.9f},{s.v_vo_scaled_m:.9f},{s.distance_m:.6f},"
            f"{s.vo_status},{int(s.is_vo_valid)},{int(s.is_revised)},{int(s.is_provisional)},"
            f"{int(s.is_clipped)},{int(late)}\n"
        )
        self.tum.flush()
        self.csv.flush()

    def close(self) -> None:
        """Close both files."""
        self.tum.close()
        self.csv.close()


@dataclass(frozen=True)
class ReplayReport:
    """What a replay measured.

    Attributes:
        frames: images fed.
        latency_p50_ms: median latency per image, ms (`feed`: the odometer's time per image,
            or arrival -> output in realtime).
        latency_p99_ms: 99th percentile, ms.
        dropped: frames dropped for being late (realtime only).
        wheel_only: steps bridged on the wheel.
        distance_m: fused distance, m.
        final_error_pct: the final position's error after a rigid alignment of the route to the
            ground truth, % of the ground truth's distance; None without ground truth.
        route_xz_m: (N, 2) the fused route as it was reported, image by image; the last row
            is the last image's revision where its keyframe mapping ended after the drive
            (`Odometer.finish`; the files keep the first answer).
    """

    frames: int
    latency_p50_ms: float
    latency_p99_ms: float
    dropped: int
    wheel_only: int
    distance_m: float
    final_error_pct: float | None
    route_xz_m: np.ndarray


def replay(
    seq: Sequence,
    odometer: Odometer,
    *,
    out_dir: str | Path | None = None,
    realtime: bool = False,
    frames: Callable[[int], np.ndarray] | None = None,
    on_step: Callable[[OdometryStep], None] | None = None,
) -> ReplayReport:
    """Replay `seq` through `odometer`, write the outputs to `out_dir` (if given), report.

    `on_step` gets each image's step as it is answered (one per image).
    """
    writer = StepWriter(Path(out_dir)) if out_dir is not None else None
    latencies: list[float] = []
    route: list[tuple[float, float]] = []
    dropped = wheel_only = 0
    last: OdometryStep | None = None
    try:
        for step, latency, late in feed(seq, odometer, realtime=realtime, frames=frames):
            latencies.append(latency)
            route.append((step.x_m, step.z_m))
            dropped += int(late)
            wheel_only += int(step.index > 0 and step.is_wheel_only)
            if writer is not None:
                writer.write(step, late)
            if on_step is not None:
                on_step(step)
            last = step
        revised = odometer.finish()
        if revised is not None:
            route[-1] = (revised.x_m, revised.z_m)
            last = revised
    finally:
        if writer is not None:
            writer.close()
    xz = np.array(route)
    ms = 1e3 * np.array(latencies)
    return ReplayReport(
        frames=len(latencies),
        latency_p50_ms=float(np.percentile(ms, 50)) if ms.size else float("nan"),
        latency_p99_ms=float(np.percentile(ms, 99)) if ms.size else float("nan"),
        dropped=dropped,
        wheel_only=wheel_only,
        distance_m=0.0 if last is None else last.distance_m,
        final_error_pct=route_error_pct(seq, xz),
        route_xz_m=xz,
    )


def route_error_pct(seq: Sequence, route_xz_m: np.ndarray) -> float | None:
    """The route's final error after a rigid alignment to the ground truth, % of its distance.

    None without ground truth, or where it does not move.
    """
    from vo.metrics import align_positions, path_length
    from vo.sensors.gps import interpolate_to_times

    gt = seq.exact_ground_truth or seq.ground_truth
    if gt is None or route_xz_m.shape[0] < 2:
        return None
    ref = interpolate_to_times(seq.times_s, gt.times_s, gt.xz_m, what="ground truth")
    length = path_length(ref)
    if length <= 0:
        return None
    aligned, _ = align_positions(route_xz_m, ref, align="se3")
    return float(100.0 * np.linalg.norm(aligned[-1, :2] - ref[-1]) / length)


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    import os

    from vo.reconstruct.opencv import MAPPINGS

    parser = argparse.ArgumentParser(prog="python -m vo.stream", description=__doc__)
    parser.add_argument("recording", type=Path, help="a recording folder (any supported layout)")
    parser.add_argument("--model", type=Path, default=None, help="a pipeline run folder")
    parser.add_argument("--realtime", action="store_true", help="at the recording's pace")
    parser.add_argument("--out", type=Path, default=Path("streamed"), help="output folder")
    parser.add_argument("--layout", default=None, help="force a reader (capture, kitti, ...)")
    parser.add_argument(
        "--mapping",
        choices=MAPPINGS,
        default="deferred",
        help="keyframe mapping after the answer (a worker thread) or before it",
    )
    parser.add_argument(
        "--simulate-wheel",
        action="store_true",
        help="simulate the tachometer from the ground truth where the recording has none",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from vo.datasets import open_sequence

    seq = open_sequence(args.recording, layout=args.layout)
    if seq.wheel is None and args.simulate_wheel:
        seq = seq.with_simulated_wheel(rng=np.random.default_rng(0))
    odometer = odometer_for(seq, args.model, mapping=args.mapping)
    try:
        report = replay(seq, odometer, out_dir=args.out, realtime=args.realtime)
    finally:
        odometer.close()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"frames: {report.frames} ({seq.intrinsics.width}x{seq.intrinsics.height})")
    p50, p99 = report.latency_p50_ms, report.latency_p99_ms
    what = "arrival -> fused output" if args.realtime else "odometer time per image"
    print(f"latency per frame ({what}): p50 {p50:.1f} ms, p99 {p99:.1f} ms")
    print(f"dropped (late): {report.dropped}; steps on the wheel alone: {report.wheel_only}")
    print(f"fused distance: {report.distance_m:.1f} m; load average {load:.1f}")
    if report.final_error_pct is not None:
        print(f"route final error: {report.final_error_pct:.2f} % of the distance (SE(2) aligned)")
    print(f"wrote {args.out / 'route.tum'} and {args.out / 'steps.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
