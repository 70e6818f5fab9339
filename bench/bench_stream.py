"""`python -m bench.bench_stream`: the odometer's latency per frame and its memory on a long drive.

Latency: the generated drive of bench_vo (300 frames at 672x376, seed 7, written to a temporary
folder) and the KITTI excerpts of the shared data (1241x376, tachometer simulated from the
ground truth) are replayed through `vo.Odometer` (`vo.stream.replay`), with a fuzzy Kalman
fusion fitted on the generated drive's causal signals (first 70 % of its steps; the KITTI
excerpts are a transfer), for each keyframe mapping (`--mapping`: deferred, the odometer's
default, and inline, mapping before the answer), in two ways:

- ``fast``: as fast as it goes; the latency is the odometer's wall-clock time per image (which
  includes waiting for the previous keyframe's mapping: nothing pauses between frames), with the
  process CPU time per image beside it (other users' load does not count there);
- ``realtime``: at the recording's own pace (``--realtime`` of `vo.stream`); the latency is
  arrival -> fused output (any wait for the previous frame and its mapping included), and the
  frames dropped for being late are counted (the definitions are `vo.stream`'s).

- ``cpu-model``: what realtime would give with a core per thread, from thread CPU times: one
  inline replay measures each frame's CPU time (`time.thread_time`) of reading the image, of
  the odometer without the keyframe mapping, and of the mapping; `_schedule` then replays the
  recording's arrival times through both mappings (a drop costs nothing and changes no later
  frame). Thread CPU time moves far less with other users' load than wall-clock time does.

The 15 Hz targets: p99 <= 33 ms at 672x376, <= 66 ms at 1241x376, no drops in realtime. Each
line also gives the route's final error. The machine is shared: the load average is printed
beside the timings.

Memory: a 1,000- and a 10,000-frame drive are fed, each in its own process, and the peak of
the Python heap (tracemalloc: numpy arrays included, OpenCV's own buffers not) and the peak RSS
are printed, with their ratio (target 10,000 / 1,000 <= 1.3). With `--drive` of a long
generated drive (e.g. `vo.synth.generate(DriveConfig(frames=10000))`, about 3 minutes on 2
cores) each run feeds its first frames; a drive shorter than a run (the default: the 300-frame
drive) is driven forward and back again (ping-pong: frame times keep increasing, the car
reverses at each end, the tachometer is simulated along the ping-pong path).
`--memory-frames` sets the lengths.

    python -m bench.bench_stream                  # both
    python -m bench.bench_stream --skip-memory     # latency only
    python -m bench.bench_stream --skip-memory --mapping deferred --pace realtime
    python -m bench.bench_stream --memory-frames 1000 3000
    python -m bench.bench_stream --skip-latency --drive DRIVE_10000   # a real long drive
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
KITTI = ["kitti00_f0-299", "kitti05_f0-299"]


def _load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def _generated(folder: Path) -> Path:
    from vo.synth import DriveConfig, generate

    return generate(DriveConfig(frames=300, seed=7), folder / "synthetic_drive_300", progress=False)


def _fusion(seq):  # noqa: ANN001, ANN202
    """A fuzzy Kalman fitted on the first 70 % of the drive's causal signals."""
    from vo.fusion import FuzzyKalman
    from vo.reconstruct.opencv import OpenCVOptions, run_opencv
    from vo.signals import causal_min_steps, compute_signals, vo_steps

    traj = run_opencv(seq, OpenCVOptions(show_progress=False))
    v_vo = vo_steps(traj.positions_xz)[0]
    pair = traj.is_valid[1:] & traj.is_valid[:-1]
    period = float(np.median(np.diff(seq.times_s)))
    signals = compute_signals(
        traj.positions_xz,
        seq.times_s,
        wheel=seq.wheel,
        vo_is_valid=traj.is_valid,
        min_step=causal_min_steps(v_vo, pair, 0.05),
        scale_window_steps=max(1, int(round(10.0 / period))),
        scale_window_align="trailing",
        vo_inliers=traj.n_inliers,
    )
    model, _ = FuzzyKalman.fit(signals, int(0.7 * len(signals)), smooth=False)
    return model


def _latency(seq, fusion, label: str, mapping: str, pace: str) -> None:  # noqa: ANN001
    """Replay `seq` once (`pace`: fast or realtime) with `mapping`; print one line."""
    from vo.stream import odometer_for, replay

    odo = odometer_for(seq, fusion=fusion, mapping=mapping)
    cpu: list[float] = []
    last = [time.process_time()]

    def tick(_step) -> None:  # noqa: ANN001
        now = time.process_time()
        cpu.append(now - last[0])
        last[0] = now

    before = _load()
    try:
        report = replay(seq, odo, on_step=tick, realtime=pace == "realtime")
    finally:
        odo.close()
    w, h = seq.intrinsics.width, seq.intrinsics.height
    err = "n/a" if report.final_error_pct is None else f"{report.final_error_pct:.2f} %"
    hz = 1.0 / float(np.median(np.diff(seq.times_s)))
    what = f"realtime {hz:4.1f} Hz" if pace == "realtime" else "fast"
    print(
        f"{label:<20} {w}x{h} {report.frames:>4} frames  {mapping:<8} {what:<16}"
        f"  p50 {report.latency_p50_ms:6.1f} ms  p99 {report.latency_p99_ms:6.1f} ms"
        f"  dropped {report.dropped:>3}  cpu p50 {1e3 * np.median(cpu):5.1f} ms"
        f"  p99 {1e3 * np.percentile(cpu, 99):5.1f} ms  wheel-only {report.wheel_only:>3}"
        f"  final error {err}  ({before} -> {_load()})",
        flush=True,
    )


def _schedule(
    arrival_s: np.ndarray,
    period_s: float,
    read_s: np.ndarray,
    track_s: np.ndarray,
    map_s: np.ndarray,
    *,
    deferred: bool,
) -> tuple[np.ndarray, int]:
    """Realtime latencies (arrival -> output, s) and drops of frames with these CPU times.

    Frame i arrives at ``arrival_s[i]``; the caller takes it when it has finished the previous
    one, drops it when that is more than `period_s` late (`vo.stream.feed`), else reads it
    (``read_s``) and hands it to the odometer, which tracks and fuses it (``track_s``) and maps
    it if it is a keyframe (``map_s`` > 0): before answering (inline), or after, on a second
    core, joined before the next frame is tracked (deferred). All arrays (N,), seconds.
    """
    latency = np.zeros(arrival_s.size)
    done = worker = -np.inf  # when the caller and the mapping worker are free
    drops = 0
    for i, arrival in enumerate(arrival_s):
        start = max(arrival, done)
        if start - arrival > period_s:  # dropped: only the join of the pending mapping
            drops += 1
            done = max(start, worker)
        elif deferred:
            done = max(start + read_s[i], worker) + track_s[i]
            worker = done + map_s[i] if map_s[i] > 0 else -np.inf
        else:
            done = start + read_s[i] + track_s[i] + map_s[i]
        latency[i] = done - arrival
    return latency, drops


def _cpu_model(seq, fusion, label: str) -> None:  # noqa: ANN001
    """Thread CPU times of one inline replay -> modelled realtime latency of both mappings."""
    from unittest import mock

    import vo.reconstruct.opencv as opencv
    from vo.stream import _GPS, _WHEEL, _events, odometer_for

    map_s: dict[int, float] = {}
    run = opencv._map_keyframe

    def timed(fe, job, *, retire):  # noqa: ANN001, ANN202
        c0 = time.thread_time()
        pose = run(fe, job, retire=retire)
        map_s[job.frame] = time.thread_time() - c0
        return pose

    n = len(seq)
    read_s, total_s = np.zeros(n), np.zeros(n)
    before = _load()
    odo = odometer_for(seq, fusion=fusion, mapping="inline")
    try:
        with mock.patch.object(opencv, "_map_keyframe", timed):
            for t, kind, payload in _events(seq):
                if kind == _WHEEL:
                    what, value = payload
                    odo.add_pulses(value) if what == "pulse" else odo.add_distance(t, value)
                elif kind == _GPS:
                    odo.add_gps(t, payload)
                else:
                    c0 = time.thread_time()
                    img = seq.frame(payload)
                    c1 = time.thread_time()
                    odo.add_image(t, img)
                    read_s[payload], total_s[payload] = c1 - c0, time.thread_time() - c1
    finally:
        odo.close()
    mapped = np.zeros(n)
    mapped[list(map_s)] = list(map_s.values())
    track_s = total_s - mapped
    times = np.asarray(seq.times_s, np.float64)
    period = float(np.median(np.diff(times)))
    kf = mapped > 0
    w, h = seq.intrinsics.width, seq.intrinsics.height
    print(
        f"{label:<20} {w}x{h} {n:>4} frames  cpu per frame: read p50 {1e3 * np.median(read_s):.1f}"
        f" ms, track+fuse p50 {1e3 * np.median(track_s):.1f} p99"
        f" {1e3 * np.percentile(track_s, 99):.1f} ms, mapping ({int(kf.sum())} keyframes) p50"
        f" {1e3 * np.median(mapped[kf]):.1f} p99 {1e3 * np.percentile(mapped[kf], 99):.1f} ms"
        f"  ({before} -> {_load()})",
        flush=True,
    )
    for mapping in ("deferred", "inline"):
        ms, drops = _schedule(
            times - times[0], period, read_s, track_s, mapped, deferred=mapping == "deferred"
        )
        ms = 1e3 * ms
        print(
            f"{label:<20} {w}x{h} {n:>4} frames  {mapping:<8} {'cpu-model':<16}"
            f"  p50 {np.median(ms):6.1f} ms  p99 {np.percentile(ms, 99):6.1f} ms"
            f"  dropped {drops:>3}",
            flush=True,
        )


def _memory_run(drive: Path, frames: int) -> dict[str, float]:
    """Feed `frames` frames of `drive` (ping-pong past its end); the peaks (in a fresh process)."""
    import tracemalloc

    from vo.datasets import open_sequence
    from vo.sensors.wheel import simulate_tachometer
    from vo.stream import odometer_for

    seq = open_sequence(drive)
    n = len(seq)
    period = float(np.median(np.diff(seq.times_s)))
    cycle = np.r_[np.arange(n), np.arange(n - 2, 0, -1)]
    index = cycle[np.arange(frames) % cycle.size]
    times = seq.times_s[0] + period * np.arange(frames)
    gt = seq.exact_ground_truth.xz_m
    step = np.linalg.norm(np.diff(gt[index], axis=0), axis=1)
    pulses = simulate_tachometer(times, np.r_[0.0, np.cumsum(step)])
    odo = odometer_for(seq)
    tracemalloc.start()
    started = time.perf_counter()
    p = 0
    lost = 0
    for i in range(frames):
        stop = np.searchsorted(pulses, times[i], side="right")
        if stop > p:
            odo.add_pulses(pulses[p:stop])
            p = stop
        s = odo.add_image(float(times[i]), seq.frame(int(index[i])))
        lost += int(s.vo_status == "lost")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    odo.close()
    return {
        "frames": frames,
        "heap_peak_mb": peak / 2**20,
        "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10,
        "seconds": time.perf_counter() - started,
        "losses": lost,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_stream", description=__doc__)
    parser.add_argument("--skip-latency", action="store_true")
    parser.add_argument("--skip-memory", action="store_true")
    parser.add_argument("--memory-frames", type=int, nargs=2, default=[1000, 10000])
    parser.add_argument(
        "--mapping", nargs="+", choices=["deferred", "inline"], default=["deferred", "inline"]
    )
    parser.add_argument(
        "--pace",
        nargs="+",
        choices=["fast", "realtime", "cpu-model"],
        default=["fast", "realtime", "cpu-model"],
    )
    parser.add_argument("--drive", type=Path, default=None, help="a generated drive (else made)")
    parser.add_argument("--memory-run", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_run is not None:
        print(json.dumps(_memory_run(args.drive, args.memory_run)))
        return 0
    from vo.datasets import open_sequence

    with tempfile.TemporaryDirectory() as tmp:
        drive = args.drive or _generated(Path(tmp))
        if not args.skip_latency:
            seq = open_sequence(drive)
            fusion = _fusion(seq)
            print(f"fusion: fuzzy Kalman fitted on {drive.name}, ridge {fusion.ridge}")
            print(
                "latency: fast = odometer time per image; realtime = arrival -> fused output"
                " (wait for the previous frame's mapping included)"
            )
            sequences = [(drive.name, seq)]
            for name in KITTI:
                if (SHARED / name).exists():
                    kitti = open_sequence(SHARED / name)
                    sequences.append(
                        (name, kitti.with_simulated_wheel(rng=np.random.default_rng(0)))
                    )
            for label, sequence in sequences:
                for pace in args.pace:
                    if pace == "cpu-model":
                        _cpu_model(sequence, fusion, label)
                        continue
                    for mapping in args.mapping:
                        _latency(sequence, fusion, label, mapping, pace)
        if not args.skip_memory:
            runs = []
            drive_frames = len(open_sequence(drive))
            for frames in args.memory_frames:
                out = subprocess.run(
                    [sys.executable, "-m", "bench.bench_stream", "--drive", str(drive)]
                    + ["--memory-run", str(frames)],
                    capture_output=True,
                    text=True,
                    check=True,
                )
                run = json.loads(out.stdout.strip().splitlines()[-1])
                runs.append(run)
                how = "first frames" if frames <= drive_frames else "ping-pong"
                print(
                    f"memory: {run['frames']:>6} frames ({how} of {drive.name}): heap peak "
                    f"{run['heap_peak_mb']:.1f} MB, RSS peak {run['rss_peak_mb']:.0f} MB, "
                    f"{run['seconds']:.0f} s, {run['losses']} tracking losses ({_load()})",
                    flush=True,
                )
            a, b = runs
            print(
                f"memory ratio {b['frames']} / {a['frames']} frames: heap "
                f"{b['heap_peak_mb'] / a['heap_peak_mb']:.2f}x, RSS "
                f"{b['rss_peak_mb'] / a['rss_peak_mb']:.2f}x (target <= 1.3x)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
