"""Monocular VO backends side by side: accuracy, scale consistency and speed per sequence.

`python -m bench.bench_vo [--backends opencv colmap] [--sequences NAME ...] [--frames N]`
prints one table. Per sequence and backend (each run through `vo.reconstruct(cache=False)`):

- valid: frames tracked / registered;
- ATE %: evo APE (translation) RMSE after Sim(3) alignment on the valid frames, in % of the
  reference path length (the issue's target: <= 1 % opencv, <= 0.5 % colmap);
- scale CV: robust coefficient of variation of the per-step scale, per 100 m
  (`vo.metrics.scale_consistency`);
- fps wall and fps CPU: frames per second in wall time and in CPU time of this process (the
  machine is shared, so wall time counts other people's load; CPU time does not, but includes
  every thread of this process), and s/frame (wall);
- the load average before and after the runs, so timings from a shared machine can be judged.

Sequences: the three real KITTI excerpts of the shared data and a synthetic drive written by
`vo.synth` (300 frames, seed 7) into a temporary folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from vo import open_sequence, reconstruct
from vo.metrics import ate, scale_consistency
from vo.reconstruct import BACKENDS, _backend

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
REAL = ["kitti00_f0-299", "kitti05_f0-299", "kitti_seq2_nielsen"]
SYNTH = "synthetic_drive_300"


def _row(name: str, seq, backend: str) -> list[str]:
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        _, options_type, _ = _backend(backend)
        options = options_type()
        if "show_progress" in {f.name for f in dataclasses.fields(options)}:
            options = dataclasses.replace(options, show_progress=False)
        traj = reconstruct(seq, backend, options, cache=False)
    except (ImportError, NotImplementedError) as err:  # backend not available here
        return [name, backend, f"n/a ({type(err).__name__})", "", "", "", "", "", ""]
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    valid = traj.is_valid
    gt = seq.exact_ground_truth if seq.exact_ground_truth is not None else seq.ground_truth
    ref = gt.positions_m
    if valid.sum() >= 3:
        err = ate(seq.times_s[valid], traj.positions_m[valid], ref[valid], align="sim3")
        cv = scale_consistency(traj.positions_m[valid], ref[valid])
        ate_pct, path, cv_txt = f"{err.rmse_pct:.2f}", f"{err.path_length_m:.1f}", f"{cv:.3f}"
    else:
        ate_pct, path, cv_txt = "n/a", "", "n/a"
    n = len(seq)
    return [
        name,
        backend,
        f"{int(valid.sum())}/{n}",
        ate_pct,
        path,
        cv_txt,
        f"{n / wall:.1f}",
        f"{n / cpu:.1f}",
        f"{wall / n:.3f}",
    ]


def _print_table(rows: list[list[str]]) -> None:
    header = ["sequence", "backend", "valid", "ATE %", "path m", "scale CV", "fps wall"]
    header += ["fps CPU", "s/frame"]
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, ["-" * w for w in widths], *rows]:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)), flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_vo")
    parser.add_argument("--backends", nargs="+", default=sorted(BACKENDS), choices=sorted(BACKENDS))
    parser.add_argument("--sequences", nargs="+", default=[*REAL, SYNTH])
    parser.add_argument("--frames", type=int, default=None, help="first N frames of each")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    rows = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.sequences:
            if name == SYNTH:
                from vo.synth import DriveConfig, generate

                folder = generate(DriveConfig(frames=300, seed=7), Path(tmp) / name, progress=False)
                seq = open_sequence(folder)
            else:
                if not (SHARED / name).is_dir():
                    print(f"skipping {name}: not found under {SHARED}")
                    continue
                seq = open_sequence(SHARED / name)
            if args.frames is not None and args.frames < len(seq):
                seq = seq.subset(0, args.frames)
            for backend in args.backends:
                rows.append(_row(name, seq, backend))
    _print_table(rows)
    load_after = os.getloadavg()
    print(
        "\nload average (1, 5, 15 min) before: "
        + ", ".join(f"{x:.2f}" for x in load_before)
        + "; after: "
        + ", ".join(f"{x:.2f}" for x in load_after)
        + f" ({os.cpu_count()} CPUs; wall fps counts other processes, CPU fps does not)"
    )
    finite = [float(r[3]) for r in rows if r[3] not in ("", "n/a")]
    if finite:
        print(f"\nmedian ATE over runs: {np.median(finite):.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
