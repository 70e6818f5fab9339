"""Generator speed: frames per second of a 672x376 synthetic drive, against the 60 frames/s target.

`python -m bench.bench_synth [FRAMES]` prints a table:

- "stages": the generator's own frames (the default drive, seed 7) rendered, exposed (gain and
  sensor noise) and written as PNG in this process, each stage in CPU ms per frame of this
  process (so other load on the machine does not count);
- "end to end": `vo.synth.generate` (scene build, render, noise, PNG writing, tachometer, GPS)
  with 1 worker and with one per core, in wall time and in CPU time of the process and its
  workers. Wall time counts the machine's other load, so the 1-minute load average and the
  core count are printed beside it; on a shared machine judge by CPU ms per frame: N idle
  cores render about ``N * 1000 / ms`` frames/s, the figure printed as "idle-core estimate".
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from vo.datasets.capture import CaptureWriter
from vo.synth import DriveConfig, generate
from vo.synth import drive as _drive
from vo.synth import scene as _scene

TARGET_FPS = 60.0


def _stages(config: DriveConfig, folder: Path) -> tuple[dict[str, float], int]:
    """CPU ms per frame of each stage over the drive's frames, and the number of quads."""
    c0 = time.process_time()
    layout = _scene.StreetLayout(block_m=config.block_m)
    job = _drive._frame_job(folder, config, layout, _drive._plan_motion(config, layout))
    ms = {"scene build (CPU s)": time.process_time() - c0}
    writer = CaptureWriter(folder)
    spent = {"render": 0.0, "exposure and noise": 0.0, "PNG encode and write": 0.0}
    for i in range(config.frames):
        c0 = time.process_time()
        img = job.render(i)
        c1 = time.process_time()
        img = job.exposed(i, img)
        c2 = time.process_time()
        writer.image(i, img, image_format=config.image_format)
        c3 = time.process_time()
        spent["render"] += c1 - c0
        spent["exposure and noise"] += c2 - c1
        spent["PNG encode and write"] += c3 - c2
    ms.update({k: 1000.0 * v / config.frames for k, v in spent.items()})
    return ms, len(job.street.scene)


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _end_to_end(config: DriveConfig, workers: int) -> tuple[float, float, float]:
    """Wall s, CPU s (this process and its workers) and the load average at the end."""
    with tempfile.TemporaryDirectory() as tmp:
        w0, c0 = time.perf_counter(), _cpu_s()
        generate(config, Path(tmp) / "drive", progress=False, workers=workers)
        wall, cpu = time.perf_counter() - w0, _cpu_s() - c0
    return wall, cpu, os.getloadavg()[0]


def main(argv: list[str]) -> int:
    frames = int(argv[0]) if argv else 300
    config = DriveConfig(frames=frames, seed=7)
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "images").mkdir()
        stages, quads = _stages(config, Path(tmp))
    per_frame = sum(v for k, v in stages.items() if not k.endswith("(CPU s)"))
    rows = [
        ("frames", f"{frames}"),
        ("image size", f"{config.width}x{config.height}"),
        ("scene quads", f"{quads}"),
        ("cores", f"{cores}"),
    ]
    rows += [
        (f"stage: {k}" if k.endswith("(CPU s)") else f"stage: {k} (CPU ms/frame)", f"{v:.2f}")
        for k, v in stages.items()
    ]
    rows.append(("stages together (CPU ms/frame)", f"{per_frame:.1f}"))
    for workers in sorted({1, cores}):
        wall, cpu, load = _end_to_end(config, workers)
        fps, ms = frames / wall, 1000.0 * cpu / frames
        idle = workers * 1000.0 / ms
        mark = "meets" if idle >= TARGET_FPS else "below"
        rows += [
            (f"end to end, {workers} worker(s) (CPU ms/frame)", f"{ms:.1f}"),
            (f"end to end, {workers} worker(s) (frames/s, wall)", f"{fps:.1f} (load {load:.1f})"),
            (
                f"end to end, {workers} worker(s) (idle-core estimate, frames/s)",
                f"{idle:.1f} ({mark} the {TARGET_FPS:.0f} frames/s target)",
            ),
        ]
    width = max(len(k) for k, _ in rows)
    print(f"{'measure':<{width}} | value")
    print(f"{'-' * width}-|------")
    for k, v in rows:
        print(f"{k:<{width}} | {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
