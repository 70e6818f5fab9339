"""Monocular reconstruction of a Sequence: one table of backends, one result type, an on-disk cache.

`python -m vo.reconstruct DIR --backend opencv --out traj.txt` writes the valid poses in TUM format.

The module stays light at import (numpy only): OpenCV and pycolmap load with the backend that runs,
evo and scipy only when a TUM file is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import logging
import os
import sys
from collections.abc import Mapping
from collections.abc import Sequence as Sequence_
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vo.artifacts import (
    atomic_path,
    code_digest,
    remove_stale_temporaries,
    stage_key,
    stage_lock,
)
from vo.errors import VoError
from vo.reconstruct.types import Backend, VoTrajectory

FOCAL_DRAW_STEP = 1e-9
"""Relative focal-length change per VO draw (`vo.draw` of a pipeline run, bench_vo's repeats):
far below any calibration's accuracy, it gives another draw of the chaotic reconstruction."""

if TYPE_CHECKING:
    from vo.datasets import Sequence

logger = logging.getLogger(__name__)

#: Bump when the cache file layout changes (backend code changes are keyed by its source hash).
CACHE_VERSION = 1
#: Option fields that do not change a reconstruction and so are left out of the cache key.
NOT_IN_CACHE_KEY = frozenset({"show_progress", "verbose", "prefetch"})
#: Environment variable naming the cache folder.
CACHE_ENV = "ANFIS_VO_CACHE"


# name -> (module, run function, options dataclass). Imported on use, so OpenCV and pycolmap
# load only for the backend that runs.
BACKENDS: dict[str, tuple[str, str, str]] = {
    "opencv": ("vo.reconstruct.opencv", "run_opencv", "OpenCVOptions"),
    "colmap": ("vo.reconstruct.colmap", "run_colmap", "ColmapOptions"),
}


def _backend(name: str) -> tuple[Backend, type, Any]:
    if name not in BACKENDS:
        raise ValueError(f"backend: unknown {name!r}; choose one of {sorted(BACKENDS)}")
    module_name, run_name, options_name = BACKENDS[name]
    module = importlib.import_module(module_name)
    return getattr(module, run_name), getattr(module, options_name), module


def backend_options(
    backend: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    show_progress: bool | None = None,
    source: str = "options",
) -> Any:
    """The options dataclass of `backend` with the fields in `overrides` set.

    A value given as text (command line) for a bool, int or float field is parsed as that type
    ("true"/"false", "1"/"0" for bools).

    Args:
        backend: key of BACKENDS.
        overrides: field name -> value.
        show_progress: sets the backend's progress-bar field when it has one (None: leave it).
        source: where the overrides came from, for the error messages (``vo.options``).

    Returns:
        The backend's options dataclass (validated by its own checks).

    Raises:
        ValueError: naming `source` and the field, for an unknown field or an unparsable value.
    """
    _, options_type, _ = _backend(backend)
    defaults = options_type()
    fields = {f.name for f in dataclasses.fields(defaults)}
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"{source}: unknown field(s) {unknown} of {options_type.__name__}; "
            f"known {sorted(fields)}"
        )
    for name, value in overrides.items():
        current = getattr(defaults, name)
        if not isinstance(value, str) or isinstance(current, str):
            continue
        text = value.strip().lower()
        if isinstance(current, bool):
            if text not in ("true", "false", "1", "0"):
                raise ValueError(f"{source}.{name}: expected true or false, got {value!r}")
            overrides[name] = text in ("true", "1")
        elif isinstance(current, (int, float)):
            try:
                overrides[name] = type(current)(text)
            except ValueError:
                kind = type(current).__name__
                raise ValueError(f"{source}.{name}: expected {kind}, got {value!r}") from None
    if show_progress is not None and "show_progress" in fields:
        overrides["show_progress"] = show_progress
    return dataclasses.replace(defaults, **overrides)


def parse_option_pairs(pairs: Sequence_[str]) -> dict[str, str]:
    """``NAME=VALUE`` texts (command line) -> {NAME: VALUE}; a malformed one is named."""
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--option {pair!r}: expected NAME=VALUE")
        out[name.strip()] = value
    return out


def default_cache_dir() -> Path:
    """`$ANFIS_VO_CACHE` if set, else `~/.cache/anfis-vo/vo`."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "anfis-vo" / "vo"


def _options_dict(options: Any) -> dict[str, Any]:
    values = dataclasses.asdict(options)
    return {k: values[k] for k in sorted(values) if k not in NOT_IN_CACHE_KEY}


def cache_key(seq: Sequence, backend: str, options: Any, *, code: str = "") -> str:
    """Hex key of a reconstruction: sequence fingerprint, backend, options and backend code.

    Args:
        seq: the sequence (its `fingerprint()` covers layout, images, times and intrinsics).
        backend: key of BACKENDS.
        options: the backend's options dataclass (fields in NOT_IN_CACHE_KEY are ignored).
        code: :func:`vo.artifacts.code_digest` of the backend module, so that an edit to it or to
            any project module it imports misses the cache.

    Returns:
        A 32-character hex digest.
    """
    options_key = {"type": type(options).__qualname__, "fields": _options_dict(options)}
    inputs = {"version": CACHE_VERSION, "sequence": seq.fingerprint(), "backend": backend}
    return stage_key("reconstruction", inputs, options_key, code=code)


def _save_npz(path: Path, traj: VoTrajectory) -> None:
    """Write `traj` to `path` atomically (temporary file in the same folder, then os.replace)."""
    with atomic_path(path, make_parents=True) as tmp, tmp.open("wb") as handle:
        np.savez(
            handle,
            times_s=traj.times_s,
            T_world_cam=traj.T_world_cam,
            is_valid=traj.is_valid,
            n_tracked=traj.n_tracked,
            n_inliers=traj.n_inliers,
            backend=np.array(traj.backend),
        )


def _load_npz(path: Path) -> VoTrajectory:
    with np.load(path, allow_pickle=False) as data:
        return VoTrajectory(
            times_s=data["times_s"],
            T_world_cam=data["T_world_cam"],
            is_valid=data["is_valid"].astype(bool),
            n_tracked=data["n_tracked"],
            n_inliers=data["n_inliers"],
            backend=str(data["backend"]),
        )


def reconstruct(
    seq: Sequence,
    backend: str = "opencv",
    options: Any = None,
    *,
    cache: bool = True,
    cache_dir: str | Path | None = None,
) -> VoTrajectory:
    """Reconstruct the camera trajectory of `seq` with the named backend, cached on disk.

    The cache file is `<cache_dir>/<backend>-<seq.name>-<key>.npz`, the key hashing
    `seq.fingerprint()`, the backend, its options and its code (see `cache_key`); it is
    written atomically, and an unreadable cache file is recomputed. A second process asking
    for the same reconstruction meanwhile waits for the first and reads its file
    (`vo.artifacts.stage_lock`).

    Args:
        seq: the image sequence.
        backend: a key of BACKENDS ("opencv" or "colmap").
        options: the backend's options dataclass; None for its defaults.
        cache: False to neither read nor write the cache.
        cache_dir: cache folder; None for `default_cache_dir()` ($ANFIS_VO_CACHE or
            ~/.cache/anfis-vo/vo).

    Returns:
        The per-frame trajectory, in the reconstruction's arbitrary scale.

    Raises:
        ValueError: for an unknown backend or options of the wrong type.

    Example:
        >>> from vo import open_sequence  # doctest: +SKIP
        >>> from vo.reconstruct import reconstruct  # doctest: +SKIP
        >>> traj = reconstruct(open_sequence("kitti00_f0-299"), backend="opencv")  # doctest: +SKIP
        >>> traj.positions_xz[traj.is_valid]  # doctest: +SKIP
    """
    run, options_type, module = _backend(backend)
    if options is None:
        options = options_type()
    elif not isinstance(options, options_type):
        raise ValueError(
            f"options: backend {backend!r} takes {options_type.__name__}, "
            f"got {type(options).__name__}"
        )
    if not cache:
        return run(seq, options)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    remove_stale_temporaries(folder)
    key = cache_key(seq, backend, options, code=code_digest(module.__name__))
    safe_name = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(seq.name))
    path = folder / f"{backend}-{safe_name}-{key}.npz"
    with stage_lock(path):  # the same reconstruction in another process: wait, then read it
        traj = _read_cache(path, seq, backend)
        if traj is None:
            traj = run(seq, options)
            _save_npz(path, traj)
            logger.info("reconstruction of %s (%s) cached in %s", seq.name, backend, path)
        return traj


def _read_cache(path: Path, seq: Sequence, backend: str) -> VoTrajectory | None:
    """The cached reconstruction at `path`; None when absent, unreadable or of another length."""
    if not path.is_file():
        return None
    try:
        traj = _load_npz(path)
    except (OSError, ValueError, KeyError) as err:
        logger.warning("cache file %s is unreadable (%s); reconstructing again", path, err)
        return None
    if len(traj) != len(seq):
        logger.warning(
            "cache file %s has %d frames, not %d; reconstructing again", path, len(traj), len(seq)
        )
        return None
    logger.info("reconstruction of %s (%s) read from cache %s", seq.name, backend, path)
    return traj


def save_tum(traj: VoTrajectory, path: str | Path) -> int:
    """Write the valid frames of `traj` as a TUM file (`t tx ty tz qx qy qz qw`), atomically.

    Args:
        traj: the trajectory.
        path: output file.

    Returns:
        The number of poses written.

    Raises:
        VoError: when no frame is valid.
    """
    from scipy.spatial.transform import Rotation

    from vo.metrics import write_tum

    valid = np.asarray(traj.is_valid, bool)
    if not valid.any():
        raise VoError(f"save_tum: no valid frame to write to {path}")
    T = traj.T_world_cam[valid]
    quat_xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    write_tum(path, traj.times_s[valid], T[:, :3, 3], np.roll(quat_xyzw, 1, axis=1))
    return int(valid.sum())


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m vo.reconstruct",
        description="Reconstruct a monocular image sequence and write its valid poses (TUM).",
    )
    parser.add_argument(
        "directory", type=Path, help="recording folder (any vo.open_sequence layout)"
    )
    parser.add_argument("--backend", choices=sorted(BACKENDS), default="opencv")
    parser.add_argument("--out", type=Path, required=True, help="TUM file to write")
    parser.add_argument("--layout", default=None, help="force a dataset layout (default: detect)")
    parser.add_argument("--start", type=int, default=0, help="first frame")
    parser.add_argument("--stop", type=int, default=None, help="frame after the last one")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    parser.add_argument("--cache-dir", type=Path, default=None, help="cache folder")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings only, no progress bar")
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a field of the backend's options, e.g. ground_scale=false (repeatable)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command line: reconstruct DIR and write the TUM trajectory of its valid frames.

    Returns:
        0 on success, 1 when the recording cannot be read or reconstructed.
    """
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    from vo.datasets import open_sequence

    try:
        seq = open_sequence(args.directory, layout=args.layout)
        if args.start != 0 or args.stop is not None:
            seq = seq.subset(args.start, args.stop)
        options = backend_options(
            args.backend,
            parse_option_pairs(args.option),
            show_progress=False if args.quiet else None,
            source="--option",
        )
        traj = reconstruct(
            seq, args.backend, options, cache=not args.no_cache, cache_dir=args.cache_dir
        )
        n = save_tum(traj, args.out)
    except (VoError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    logger.info("%d of %d frames valid; wrote %s", n, len(traj), args.out)
    return 0
