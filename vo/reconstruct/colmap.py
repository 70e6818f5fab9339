"""The pycolmap reconstruction backend: SIFT, sequential matching and incremental (or global) SfM.

Pipeline (the backend ``"colmap"`` of `vo.reconstruct.BACKENDS`):

1. The frames are linked (or, where a frame has no image file, written) into a temporary image
   folder named by frame index, and one shared camera is built from ``seq.intrinsics`` (PINHOLE,
   or OPENCV / FULL_OPENCV when the intrinsics carry distortion). Bundle adjustment refines only
   the focal lengths (``refine_intrinsics``, on by default: it measurably reduces scale drift on
   forward motion); the principal point and distortion stay fixed.
2. SIFT features (CPU) go into a COLMAP database, whose image ids are then renumbered in frame
   order (the extractor numbers images as its threads finish them, and the mapper breaks ties
   by id: without this, two runs on the same frames could build different models). Frames with
   fewer than ``min_keypoints`` features (black, washed-out or covered frames) are left out of
   matching, so the matching chain jumps over them instead of breaking.
3. Sequential matching: each usable frame is matched to the next ``overlap`` usable frames (plus
   frames 2**k ahead with ``quadratic_overlap``), then geometric verification. Loop detection with
   a vocabulary tree is optional and off by default.
4. Mapping, per chunk of ``chunk_size`` frames overlapping by ``chunk_overlap`` (the matches are
   computed once for the whole sequence; each chunk maps its own frames, up to ``map_workers``
   chunks at once, each in its own thread): COLMAP's incremental mapper with settings for
   forward driving motion (a small initial triangulation angle, a forward-motion limit near 1;
   with ``refine_intrinsics`` the focal lengths move in the global bundle adjustments, COLMAP's
   local ones hold them once the model outgrows the local window), or the global mapper (GLOMAP).
5. Joining: every model (several chunks, or several models from one chunk) becomes a piece with
   camera-to-world poses per registered frame; a model whose refined focal lengths left the
   calibration by more than ``max_focal_change`` is degenerate and dropped first. Each kept
   piece's frame-to-frame rotations are taken from its refined focal lengths back to the
   calibrated ones (``calibrated_rotations``, see `_calibrated_rotations`). Starting from
   the largest piece, pieces that share at least ``min_shared_frames`` frames with the result
   are brought into its frame by a Sim(3) fitted on the shared poses (see `_sim3_from_poses`)
   and added; pieces that never connect are dropped and their frames marked invalid.
6. The world frame is moved to the first registered camera (x right, y down, z forward: the
   ground plane is XZ). Frames that were not registered keep ``is_valid = False``; their poses
   are interpolated in time between the nearest registered frames (linear in position, slerp in
   rotation) or held at the ends of the sequence, the rule the OpenCV front end states.

Per frame, ``n_tracked`` is the number of the frame's features that observe a 3-D point of the
final model, and ``n_inliers`` the number of RANSAC-verified matches (two-view geometry) between
the frame and the previous registered frame.

The backend reads only images, timestamps and intrinsics of the sequence, never ground truth.
"""

from __future__ import annotations

import logging
import os
import queue
import shutil
import sqlite3
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from tqdm.auto import tqdm

from vo.errors import ReconstructionError
from vo.reconstruct.types import VoTrajectory, bridge_invalid_poses

if TYPE_CHECKING:
    from vo.datasets import Sequence

logger = logging.getLogger(__name__)

Mapper = Literal["incremental", "global"]
MAPPERS: tuple[str, ...] = ("incremental", "global")

# image suffixes COLMAP reads directly through FreeImage/OpenImageIO; other frames are re-encoded
_READABLE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}


@dataclass(frozen=True)
class ColmapOptions:
    """Settings of the pycolmap backend (validated on construction).

    The defaults are chosen for forward driving at KITTI resolution on two CPU cores: SIFT at
    the original resolution (the peak threshold, not ``max_num_features``, sets how many: 560-1840
    per frame of the KITTI excerpts, median 810-1240, so a cap above 2000 changes nothing),
    without the upsampled first octave (``first_octave=0``; -1 doubles the image, about 3x
    slower for little gain in accuracy), a short sequential overlap (10, or quadratic overlap,
    cost more and were no more accurate), and an incremental mapper that can initialise on
    forward motion (the global mapper was slower and less accurate).
    Every run on the same frames gives the same poses (see ``num_threads``,
    ``mapper_num_threads``), unless ``map_workers`` maps chunks at once. What was measured is
    in docs/decisions.md.

    Attributes:
        max_num_features: SIFT features kept per image.
        first_octave: SIFT first octave; -1 upsamples the image 2x (more, finer features, slow).
        max_image_size: Images are downscaled so their longer side is at most this (pixels) before
            extraction; keypoints are scaled back. 0 keeps the original size.
        peak_threshold: SIFT detector peak threshold (COLMAP's default is 0.02 / octave levels).
        upright: Upright SIFT: no orientation assignment, every descriptor taken at orientation 0
            (a car-mounted camera hardly rolls, so the orientation is only noise, and COLMAP's
            default gives a keypoint up to 2 orientations, duplicating ambiguous ones).
            Turn it off for a camera that rolls (hand-held, drones).
        min_keypoints: Frames with fewer features are left out of matching and never registered.
        overlap: Each usable frame is matched with the next ``overlap`` usable frames.
        quadratic_overlap: Also match frames 2**k ahead (k < overlap).
        loop_detection: Add vocabulary-tree loop-closure matches (needs ``vocab_tree_path``).
        vocab_tree_path: COLMAP vocabulary tree file for loop detection.
        max_ratio: Lowe ratio test of the SIFT matcher.
        max_error_px: RANSAC threshold of the two-view geometric verification, pixels.
        min_num_inliers: Verified matches needed to keep an image pair.
        mapper: "incremental" (COLMAP) or "global" (GLOMAP).
        init_min_tri_angle_deg: Smallest median triangulation angle of the initial pair, degrees
            (COLMAP's default of 16 never initialises on driving data).
        init_max_forward_motion: Largest forward-motion fraction allowed for the initial pair
            (COLMAP's 0.95 rejects a car driving straight).
        init_min_num_inliers: Verified matches needed for the initial pair.
        abs_pose_min_num_inliers: 2D-3D inliers needed to register a new frame.
        abs_pose_max_error_px: PnP RANSAC threshold, pixels.
        ba_local_num_images: Frames in the local bundle adjustment window.
        ba_global_frames_ratio: Run a global bundle adjustment whenever the model grew by this
            ratio of frames.
        min_tri_angle_deg: Smallest triangulation angle of new and kept 3-D points, degrees.
        refine_intrinsics: Refine the two focal lengths in bundle adjustment and registration,
            starting from ``seq.intrinsics`` (principal point and distortion stay fixed). On by
            default: it cuts the scale drift of forward driving, but forward motion leaves the
            focal nearly unobserved and the refined one settles a few % low, widening turns;
            ``calibrated_rotations`` takes the refined models' turns back to the calibrated
            focal.
        chunk_size: Frames per chunk; 0 maps the whole sequence at once. Chunks bound the cost
            of incremental mapping on long drives (no less accurate on the excerpts).
        chunk_overlap: Frames shared by consecutive chunks (used to join them).
        min_shared_frames: Registered frames two pieces must share to be joined.
        min_model_size: Smallest model COLMAP keeps, frames.
        max_focal_change: Largest relative change of a refined focal length from the calibration
            (``|f / f_calib - 1|``, either focal) for a model to be kept; models beyond it are
            degenerate and dropped before joining. Ignored with fixed intrinsics.
        calibrated_rotations: Take each model's frame-to-frame rotations from its refined focal
            lengths back to the calibration (`_calibrated_rotations`: rotation vectors scaled by
            refined / calibrated fy about x and fx about y; each step kept in the camera frame
            it started from), before joining. It keeps the refined model's scale and corrects
            its turning. Ignored with fixed intrinsics.
        num_threads: Threads for feature extraction and matching (-1: all cores). Their output
            does not depend on thread scheduling: the images are renumbered in frame order after
            extraction and each pair's RANSAC is seeded with ``random_seed``.
        mapper_num_threads: Threads for mapping (-1: all cores). 1 by default because it makes
            the mapping reproducible: with more threads Ceres sums the bundle-adjustment
            residuals in scheduling order and two runs on the same database differed;
            single-threaded, repeated runs gave identical poses at the same mapping time.
        map_workers: Chunks mapped at once, each in its own thread on ``mapper_num_threads``
            threads (-1: one per core; never more than there are chunks). 1 maps them one
            after the other, the default, because only that is reproducible: each chunk
            seeds its thread's COLMAP random generator, maps from its own copy of the
            database and is joined in chunk order, yet chunks mapped at once can move the
            poses slightly from run to run (docs/decisions.md has the sizes and the speed-up).
            Use 2 where speed matters more than bit-equal reruns.
        random_seed: Seed of COLMAP's random number generator.
        show_progress: Show a progress bar over frames.
        keep_workdir: Keep the temporary folder (database, images, models) for inspection.
        workdir: Parent folder of the temporary folder; None for the system default.
    """

    max_num_features: int = 2000
    first_octave: int = 0
    max_image_size: int = 0
    peak_threshold: float = 0.02 / 3
    upright: bool = True
    min_keypoints: int = 100
    overlap: int = 5
    quadratic_overlap: bool = False
    loop_detection: bool = False
    vocab_tree_path: str | None = None
    max_ratio: float = 0.8
    max_error_px: float = 4.0
    min_num_inliers: int = 15
    mapper: Mapper = "incremental"
    init_min_tri_angle_deg: float = 1.0
    init_max_forward_motion: float = 0.999
    init_min_num_inliers: int = 100
    abs_pose_min_num_inliers: int = 30
    abs_pose_max_error_px: float = 12.0
    ba_local_num_images: int = 6
    ba_global_frames_ratio: float = 1.1
    min_tri_angle_deg: float = 1.5
    refine_intrinsics: bool = True
    chunk_size: int = 200
    chunk_overlap: int = 20
    min_shared_frames: int = 3
    min_model_size: int = 10
    max_focal_change: float = 0.5
    calibrated_rotations: bool = True
    num_threads: int = 2
    mapper_num_threads: int = 1
    map_workers: int = 1
    random_seed: int = 0
    show_progress: bool = True
    keep_workdir: bool = False
    workdir: str | None = None

    def __post_init__(self) -> None:
        """Check every field; a bad value raises ValueError naming the field."""
        self._check_types()
        self._check_values()

    def _check_types(self) -> None:
        """Each int, float and bool field holds a value of its type (a bool is no number)."""
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", "float") and (
                isinstance(value, bool)
                or not isinstance(value, (int, float) if f.type == "float" else int)
            ):
                raise ValueError(f"ColmapOptions.{f.name}: expected {f.type}, got {value!r}")
            if f.type == "bool" and not isinstance(value, bool):
                raise ValueError(f"ColmapOptions.{f.name}: expected bool, got {value!r}")

    def _check_values(self) -> None:
        """Each field's range, the chunking's consistency, and the paths' types."""
        positive = (
            "max_num_features",
            "overlap",
            "min_num_inliers",
            "init_min_num_inliers",
            "abs_pose_min_num_inliers",
            "ba_local_num_images",
            "max_ratio",
            "max_error_px",
            "abs_pose_max_error_px",
            "peak_threshold",
            "init_min_tri_angle_deg",
            "min_tri_angle_deg",
            "init_max_forward_motion",
            "max_focal_change",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"ColmapOptions.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("max_image_size", "min_keypoints", "chunk_size", "chunk_overlap"):
            if getattr(self, name) < 0:
                raise ValueError(f"ColmapOptions.{name}: must be >= 0, got {getattr(self, name)!r}")
        if self.first_octave not in (-1, 0, 1, 2):
            raise ValueError(
                f"ColmapOptions.first_octave: must be -1, 0, 1 or 2, got {self.first_octave!r}"
            )
        if not self.max_ratio <= 1.0:
            raise ValueError(f"ColmapOptions.max_ratio: must be in (0, 1], got {self.max_ratio!r}")
        if not self.init_max_forward_motion <= 1.0:
            raise ValueError(
                "ColmapOptions.init_max_forward_motion: must be in (0, 1], "
                f"got {self.init_max_forward_motion!r}"
            )
        if not self.ba_global_frames_ratio > 1.0:
            raise ValueError(
                "ColmapOptions.ba_global_frames_ratio: must be > 1, "
                f"got {self.ba_global_frames_ratio!r}"
            )
        if self.mapper not in MAPPERS:
            raise ValueError(f"ColmapOptions.mapper: must be one of {MAPPERS}, got {self.mapper!r}")
        if self.min_shared_frames < 2:
            raise ValueError(
                f"ColmapOptions.min_shared_frames: must be >= 2, got {self.min_shared_frames!r}"
            )
        if self.min_model_size < 2:
            raise ValueError(
                f"ColmapOptions.min_model_size: must be >= 2, got {self.min_model_size!r}"
            )
        if self.chunk_size and self.chunk_overlap < self.min_shared_frames:
            raise ValueError(
                f"ColmapOptions.chunk_overlap: must be >= min_shared_frames "
                f"({self.min_shared_frames}) to join chunks, got {self.chunk_overlap!r}"
            )
        if self.chunk_size and self.chunk_size <= self.chunk_overlap:
            raise ValueError(
                f"ColmapOptions.chunk_size: must exceed chunk_overlap ({self.chunk_overlap}), "
                f"got {self.chunk_size!r}"
            )
        for name in ("num_threads", "mapper_num_threads", "map_workers"):
            if getattr(self, name) == 0 or getattr(self, name) < -1:
                raise ValueError(
                    f"ColmapOptions.{name}: must be >= 1 or -1, got {getattr(self, name)!r}"
                )
        if self.loop_detection and not self.vocab_tree_path:
            raise ValueError("ColmapOptions.vocab_tree_path: required when loop_detection is True")
        if self.vocab_tree_path is not None and not isinstance(self.vocab_tree_path, str):
            raise ValueError(
                "ColmapOptions.vocab_tree_path: expected a path string, "
                f"got {self.vocab_tree_path!r}"
            )
        if self.workdir is not None and not isinstance(self.workdir, str):
            raise ValueError(f"ColmapOptions.workdir: expected a path string, got {self.workdir!r}")


@dataclass
class _Piece:
    """Camera-to-world poses of the frames one model registered, in that model's frame."""

    T_world_cam: dict[int, np.ndarray]
    n_tracked: dict[int, int]
    label: str
    focal: tuple[float, float] | None = None  # the model's refined (fx, fy), pixels

    def __len__(self) -> int:
        return len(self.T_world_cam)


# ---------------------------------------------------------------------------------------------
# pure geometry


def _sim3_from_poses(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """Similarity S (4, 4) with S @ T_b[i] ~ T_a[i] for camera-to-world poses of shared frames.

    Camera centres of a car are often collinear, which leaves Umeyama's rotation free about the
    line, so the rotation is the chordal mean of the per-frame rotations R_a R_b^T; the scale and
    translation are then the least-squares fit of the centres: c_a ~ s R c_b + t.

    Args:
        T_a: (M, 4, 4) poses of the shared frames in the target frame, M >= 2.
        T_b: (M, 4, 4) the same frames' poses in the source frame.

    Returns:
        (4, 4) matrix [[s R, t], [0, 1]].

    Raises:
        ReconstructionError: If the shared centres do not spread (the scale is undetermined).
    """
    M = np.einsum("mij,mkj->ik", T_a[:, :3, :3], T_b[:, :3, :3])  # sum of R_a R_b^T
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    c_a, c_b = T_a[:, :3, 3], T_b[:, :3, 3]
    da, db = c_a - c_a.mean(0), (c_b - c_b.mean(0)) @ R.T
    denom = float(np.sum(db * db))
    if denom <= 1e-12 * max(1.0, float(np.sum(da * da))):
        raise ReconstructionError(
            "shared frames have coincident camera centres: scale undetermined"
        )
    s = float(np.sum(da * db)) / denom
    S = np.eye(4)
    S[:3, :3] = s * R
    S[:3, 3] = c_a.mean(0) - s * R @ c_b.mean(0)
    return S


def _apply_sim3(S: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a similarity (4, 4) to one camera-to-world pose (4, 4), keeping R orthonormal."""
    s = np.cbrt(np.linalg.det(S[:3, :3]))
    out = np.eye(4)
    out[:3, :3] = (S[:3, :3] / s) @ T[:3, :3]
    out[:3, 3] = S[:3, :3] @ T[:3, 3] + S[:3, 3]
    return out


def _join_pieces(pieces: list[_Piece], min_shared: int) -> tuple[_Piece, list[_Piece]]:
    """Join pieces into the largest one by Sim(3) on shared frames.

    Pieces are tried largest first, repeatedly, until none connects; a frame seen by several
    pieces keeps the pose of the piece joined first.

    Returns:
        The joined piece and the pieces that could not be joined.
    """
    if not pieces:
        raise ReconstructionError("no model to join")
    rest = sorted(pieces, key=len, reverse=True)
    base = rest.pop(0)
    joined = _Piece(dict(base.T_world_cam), dict(base.n_tracked), base.label)
    changed = True
    while changed and rest:
        changed = False
        for piece in list(rest):
            shared = sorted(set(joined.T_world_cam) & set(piece.T_world_cam))
            if len(shared) < min_shared:
                continue
            T_a = np.stack([joined.T_world_cam[i] for i in shared])
            T_b = np.stack([piece.T_world_cam[i] for i in shared])
            try:
                S = _sim3_from_poses(T_a, T_b)
            except ReconstructionError:
                continue
            for i, T in piece.T_world_cam.items():
                if i not in joined.T_world_cam:
                    joined.T_world_cam[i] = _apply_sim3(S, T)
                    joined.n_tracked[i] = piece.n_tracked[i]
            logger.debug(
                "joined %s to %s on %d shared frames", piece.label, base.label, len(shared)
            )
            rest.remove(piece)
            changed = True
    return joined, rest


def _calibrated_rotations(T_world_cam: np.ndarray, ratio_x: float, ratio_y: float) -> np.ndarray:
    """Re-integrate a trajectory with its frame-to-frame rotations taken to the calibrated focal.

    A model whose focal lengths were refined to ``f = ratio * f_calib`` explains an image motion
    ``f_calib * angle`` by a rotation ``1 / ratio`` times the true one (small angles: a point near
    the image centre moves by focal x angle), so its turns come out ``1 / ratio`` too wide. Each
    relative rotation ``R_j^T R_j+1`` (in the camera frame of j) has its rotation vector scaled
    by ``ratio_y`` about x (pitch, seen through fy), ``ratio_x`` about y (yaw, through fx) and 1
    about z (roll); the rotations are chained again from the first, and each step is kept in
    the camera frame it started from (its length and its direction relative to the camera).

    Args:
        T_world_cam: (M, 4, 4) camera-to-world poses, in frame order.
        ratio_x: refined fx over calibrated fx.
        ratio_y: refined fy over calibrated fy.

    Returns:
        (M, 4, 4) the re-integrated poses; the first is unchanged.
    """
    from scipy.spatial.transform import Rotation

    R, c = T_world_cam[:, :3, :3], T_world_cam[:, :3, 3]
    if R.shape[0] < 2:
        return T_world_cam.copy()
    rotvec = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).as_rotvec()
    step_R = Rotation.from_rotvec(rotvec * np.array([ratio_y, ratio_x, 1.0])).as_matrix()
    local = np.einsum("nji,nj->ni", R[:-1], np.diff(c, axis=0))  # steps in the camera frame
    out = T_world_cam.copy()
    for j in range(step_R.shape[0]):
        out[j + 1, :3, :3] = out[j, :3, :3] @ step_R[j]
    out[1:, :3, 3] = c[0] + np.cumsum(np.einsum("nij,nj->ni", out[:-1, :3, :3], local), axis=0)
    return out


def _piece_at_calibrated_focal(piece: _Piece, focal0: tuple[float, float]) -> _Piece:
    """`piece` with its rotations taken from its refined focal to `focal0`.

    See `_calibrated_rotations`; the result's ``focal`` is `focal0`.
    """
    if piece.focal is None:
        return piece
    frames = sorted(piece.T_world_cam)
    ratio_x, ratio_y = piece.focal[0] / focal0[0], piece.focal[1] / focal0[1]
    T = _calibrated_rotations(np.stack([piece.T_world_cam[i] for i in frames]), ratio_x, ratio_y)
    logger.info(
        "colmap: %s: rotations taken to the calibrated focal (refined / calibrated: fx %.4f, "
        "fy %.4f)",
        piece.label,
        ratio_x,
        ratio_y,
    )
    return _Piece(
        {i: T[j] for j, i in enumerate(frames)},
        dict(piece.n_tracked),
        piece.label,
        focal0,
    )


def _chunks(n: int, size: int, overlap: int) -> list[tuple[int, int]]:
    """Frame ranges [start, stop) of overlapping chunks covering 0..n; one range if size is 0.

    A last chunk shorter than half a chunk is merged into the previous one.
    """
    if size == 0 or n <= size:
        return [(0, n)]
    step = size - overlap
    out = []
    start = 0
    while True:
        stop = min(start + size, n)
        out.append((start, stop))
        if stop == n:
            break
        start += step
    if len(out) > 1 and out[-1][1] - out[-1][0] < size // 2:
        out[-2] = (out[-2][0], n)
        out.pop()
    return out


def _pairs(usable: list[int], overlap: int, quadratic: bool) -> list[tuple[int, int]]:
    """Sequential image pairs over the usable frames (indices into the frame list)."""
    pairs = set()
    m = len(usable)
    for a in range(m):
        steps = list(range(1, overlap + 1))
        if quadratic:
            steps += [2**k for k in range(overlap)]
        for d in steps:
            if a + d < m:
                pairs.add((usable[a], usable[a + d]))
    return sorted(pairs)


# ---------------------------------------------------------------------------------------------
# pycolmap stages


@contextmanager
def _quiet_colmap(pycolmap_module: object) -> Iterator[None]:
    """Silence COLMAP's glog INFO output while the backend runs."""
    glog = pycolmap_module.logging  # type: ignore[attr-defined]
    old = glog.minloglevel
    glog.minloglevel = max(old, 1)
    try:
        yield
    finally:
        glog.minloglevel = old


def _camera_spec(seq: Sequence) -> tuple[str, str]:
    """COLMAP camera model name and its parameter string from the sequence's intrinsics."""
    k = seq.intrinsics
    dist = [float(d) for d in getattr(k, "distortion", ())] + [0.0] * 5
    k1, k2, p1, p2, k3 = dist[:5]
    base = [k.fx, k.fy, k.cx, k.cy]
    if k3 != 0.0:
        return "FULL_OPENCV", ",".join(map(repr, base + [k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]))
    if any((k1, k2, p1, p2)):
        return "OPENCV", ",".join(map(repr, base + [k1, k2, p1, p2]))
    return "PINHOLE", ",".join(map(repr, base))


def _link_images(seq: Sequence, image_dir: Path) -> list[str]:
    """Put frame i at image_dir/{i:06d}{suffix}: a symlink to its file, or the frame re-encoded."""
    import cv2

    paths = list(getattr(seq, "image_paths", None) or [])
    names = []
    for i in range(len(seq)):
        src = Path(paths[i]) if i < len(paths) else None
        if src is not None and src.suffix.lower() in _READABLE_SUFFIXES and src.is_file():
            name = f"{i:06d}{src.suffix.lower()}"
            try:
                os.symlink(src.resolve(), image_dir / name)
            except OSError:
                shutil.copyfile(src, image_dir / name)
        else:
            name = f"{i:06d}.png"
            if not cv2.imwrite(str(image_dir / name), seq.frame(i)):
                raise ReconstructionError(f"could not write frame {i} to {image_dir / name}")
        names.append(name)
    return names


def _extract(
    pycolmap: object,
    db_path: Path,
    image_dir: Path,
    names: list[str],
    seq: Sequence,
    o: ColmapOptions,
) -> None:
    model, params = _camera_spec(seq)
    reader = pycolmap.ImageReaderOptions(camera_model=model, camera_params=params)  # type: ignore[attr-defined]
    ext = pycolmap.FeatureExtractionOptions()  # type: ignore[attr-defined]
    ext.num_threads = o.num_threads
    ext.max_image_size = o.max_image_size if o.max_image_size > 0 else -1
    ext.use_gpu = False
    ext.sift.max_num_features = o.max_num_features
    ext.sift.first_octave = o.first_octave
    ext.sift.peak_threshold = o.peak_threshold
    ext.sift.upright = o.upright
    pycolmap.extract_features(  # type: ignore[attr-defined]
        db_path,
        image_dir,
        image_names=names,
        camera_mode=pycolmap.CameraMode.SINGLE,  # type: ignore[attr-defined]
        reader_options=reader,
        extraction_options=ext,
        device=pycolmap.Device.cpu,  # type: ignore[attr-defined]
    )


def _order_image_ids(pycolmap: object, db_path: Path, names: list[str]) -> None:
    """Renumber the database's images (and their frames) 1, 2, ... in frame order.

    COLMAP's extractor numbers an image when its thread finishes it, so with several threads the
    ids come in a different order from run to run (the features themselves do not change). The
    mapper breaks ties by id (initial pair, next image), so the ids must not depend on thread
    scheduling for the reconstruction to be reproducible. The database is rewritten (camera, rig,
    frames, images, keypoints, descriptors; nothing is matched yet) with ids in `names` order.
    """
    db = pycolmap.Database.open(db_path)  # type: ignore[attr-defined]
    try:
        by_name = {img.name: img for img in db.read_all_images()}
        order = [by_name[name] for name in names if name in by_name]
        if [img.image_id for img in order] == list(range(1, len(order) + 1)):
            return
        cameras, rigs = db.read_all_cameras(), db.read_all_rigs()
        frames = {frame.frame_id: frame for frame in db.read_all_frames()}
        data = [
            (
                img,
                frames[img.frame_id],
                db.read_keypoints(img.image_id),
                db.read_descriptors(img.image_id),
            )
            for img in order
        ]
    finally:
        db.close()
    tmp = db_path.with_name(db_path.stem + ".ordered" + db_path.suffix)
    out = pycolmap.Database.open(tmp)  # type: ignore[attr-defined]
    try:
        for camera in cameras:
            out.write_camera(camera, use_camera_id=True)
        for rig in rigs:
            out.write_rig(rig, use_rig_id=True)
        for k, (img, old_frame, keypoints, descriptors) in enumerate(data, start=1):
            frame = pycolmap.Frame()  # type: ignore[attr-defined]
            frame.frame_id = k
            frame.rig_id = old_frame.rig_id
            (data_id,) = old_frame.data_ids
            frame.add_data_id(pycolmap.data_t(data_id.sensor_id, k))  # type: ignore[attr-defined]
            out.write_frame(frame, use_frame_id=True)
            img.image_id, img.frame_id = k, k
            out.write_image(img, use_image_id=True)
            out.write_keypoints(k, keypoints)
            out.write_descriptors(k, descriptors)
    finally:
        out.close()
    os.replace(tmp, db_path)


def _match(
    pycolmap: object, db_path: Path, work: Path, names: list[str], o: ColmapOptions
) -> tuple[dict[str, int], list[int]]:
    """Match sequential pairs of usable frames; returns name -> image id and the usable frames."""
    db = pycolmap.Database.open(db_path)  # type: ignore[attr-defined]
    try:
        ids = {img.name: img.image_id for img in db.read_all_images()}
        n_kp = [db.num_keypoints_for_image(ids[name]) if name in ids else 0 for name in names]
    finally:
        db.close()
    usable = [i for i, k in enumerate(n_kp) if k >= o.min_keypoints]
    skipped = len(names) - len(usable)
    if skipped:
        logger.info(
            "colmap: %d frames with < %d features left out of matching", skipped, o.min_keypoints
        )
    pairs = _pairs(usable, o.overlap, o.quadratic_overlap)
    match_list = work / "pairs.txt"
    match_list.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in pairs))
    matching = pycolmap.FeatureMatchingOptions()  # type: ignore[attr-defined]
    matching.num_threads = o.num_threads
    matching.use_gpu = False
    matching.sift.max_ratio = o.max_ratio
    verify = pycolmap.TwoViewGeometryOptions()  # type: ignore[attr-defined]
    verify.min_num_inliers = o.min_num_inliers
    verify.ransac.max_error = o.max_error_px
    verify.ransac.random_seed = o.random_seed
    if pairs:
        pycolmap.match_image_pairs(  # type: ignore[attr-defined]
            db_path,
            matching_options=matching,
            pairing_options=pycolmap.ImportedPairingOptions(match_list_path=match_list),  # type: ignore[attr-defined]
            verification_options=verify,
            device=pycolmap.Device.cpu,  # type: ignore[attr-defined]
        )
    if o.loop_detection:
        vocab = pycolmap.VocabTreePairingOptions()  # type: ignore[attr-defined]
        vocab.vocab_tree_path = str(o.vocab_tree_path)
        vocab.num_threads = o.num_threads
        pycolmap.match_vocabtree(  # type: ignore[attr-defined]
            db_path,
            matching_options=matching,
            pairing_options=vocab,
            verification_options=verify,
            device=pycolmap.Device.cpu,  # type: ignore[attr-defined]
        )
    return ids, usable


def _incremental_options(pycolmap: object, o: ColmapOptions, names: list[str]) -> object:
    opts = pycolmap.IncrementalPipelineOptions()  # type: ignore[attr-defined]
    opts.image_names = names
    opts.num_threads = o.mapper_num_threads
    opts.random_seed = o.random_seed
    opts.extract_colors = False
    opts.multiple_models = True
    opts.min_model_size = o.min_model_size
    opts.ba_refine_focal_length = o.refine_intrinsics
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.ba_global_frames_ratio = o.ba_global_frames_ratio
    m = opts.mapper
    m.init_min_tri_angle = o.init_min_tri_angle_deg
    m.init_max_forward_motion = o.init_max_forward_motion
    m.init_min_num_inliers = o.init_min_num_inliers
    m.abs_pose_min_num_inliers = o.abs_pose_min_num_inliers
    m.abs_pose_max_error = o.abs_pose_max_error_px
    m.abs_pose_refine_focal_length = o.refine_intrinsics
    m.abs_pose_refine_extra_params = False
    m.ba_local_num_images = o.ba_local_num_images
    m.filter_min_tri_angle = o.min_tri_angle_deg
    m.num_threads = o.mapper_num_threads
    m.random_seed = o.random_seed
    opts.triangulation.min_angle = o.min_tri_angle_deg
    opts.triangulation.random_seed = o.random_seed
    return opts


def _global_options(pycolmap: object, o: ColmapOptions, names: list[str]) -> object:
    opts = pycolmap.GlobalPipelineOptions()  # type: ignore[attr-defined]
    opts.image_names = names
    opts.num_threads = o.mapper_num_threads
    opts.random_seed = o.random_seed
    opts.multiple_models = True
    opts.min_model_size = o.min_model_size
    m = opts.mapper
    m.num_threads = o.mapper_num_threads
    m.random_seed = o.random_seed
    m.global_positioning.use_gpu = False
    ba = m.bundle_adjustment
    ba.refine_focal_length = o.refine_intrinsics
    ba.refine_principal_point = False
    ba.refine_extra_params = False
    ba.ceres.use_gpu = False
    m.min_tri_angle_deg = min(o.min_tri_angle_deg, m.min_tri_angle_deg)
    return opts


def _focal_change(fx: float, fy: float, fx0: float, fy0: float) -> float:
    """Largest relative change ``|f / f0 - 1|`` of the focal lengths (pixels) from calibration."""
    return max(abs(fx / fx0 - 1.0), abs(fy / fy0 - 1.0))


def _pieces_from_models(
    models: dict,
    label: str,
    focal0: tuple[float, float] | None = None,
    max_change: float = 0.5,
) -> list[_Piece]:
    """Camera-to-world poses per registered frame of each model.

    Args:
        models: pycolmap reconstructions by model index.
        label: names the chunk in log messages.
        focal0: calibrated (fx, fy) in pixels; when given, a model whose camera's focal lengths
            changed by more than ``max_change`` (see `_focal_change`) is dropped as degenerate.
        max_change: see ``focal0``.
    """
    pieces = []
    for key, rec in models.items():
        degenerate = False
        for camera in rec.cameras.values():
            logger.debug("colmap: %s model %d camera %s", label, key, camera.params_to_string())
            if focal0 is not None:
                change = _focal_change(camera.focal_length_x, camera.focal_length_y, *focal0)
                degenerate = degenerate or change > max_change
        if degenerate:
            logger.info(
                "colmap: %s model %d (%d frames) dropped: focal lengths %s moved by > %.0f %% "
                "from the calibration",
                label,
                key,
                rec.num_reg_images(),
                [round(c.focal_length_x, 1) for c in rec.cameras.values()]
                + [round(c.focal_length_y, 1) for c in rec.cameras.values()],
                100 * max_change,
            )
            continue
        T, n_tracked = {}, {}
        for image in rec.images.values():
            if not image.has_pose:
                continue
            i = int(Path(image.name).stem)
            cam_from_world = np.eye(4)
            cam_from_world[:3] = image.cam_from_world().matrix()
            T[i] = np.linalg.inv(cam_from_world)
            n_tracked[i] = int(image.num_points3D)
        if T:
            camera = next(iter(rec.cameras.values()))
            focal = (float(camera.focal_length_x), float(camera.focal_length_y))
            pieces.append(_Piece(T, n_tracked, f"{label} model {key}", focal))
    return pieces


def _map_chunk(
    pycolmap: object,
    db_path: Path,
    image_dir: Path,
    out_dir: Path,
    names: list[str],
    o: ColmapOptions,
    advance: Callable[[int], None],
    cancel: object | None = None,
) -> dict:
    """Map the frames `names` into ``out_dir``; the models (pycolmap reconstructions) by index.

    COLMAP's random generator is per thread, so the calling thread's is seeded first with
    ``o.random_seed``: the chunk's random stream does not depend on which thread maps it or on
    what ran there before.
    ``advance(k)`` is called as k more frames are done, from the thread that maps. ``cancel`` (a
    ``pycolmap.CancellationToken``) stops the incremental mapper early (it then raises
    InterruptedError); the global mapper takes none and runs to its end.
    """
    pycolmap.set_random_seed(o.random_seed)  # type: ignore[attr-defined]
    out_dir.mkdir(parents=True, exist_ok=True)
    if o.mapper == "global":
        models = pycolmap.global_mapping(  # type: ignore[attr-defined]
            db_path, image_dir, out_dir, _global_options(pycolmap, o, names)
        )
        advance(len(names))
        return models
    return pycolmap.incremental_mapping(  # type: ignore[attr-defined]
        db_path,
        image_dir,
        out_dir,
        _incremental_options(pycolmap, o, names),
        next_image_callback=lambda: advance(1),
        cancellation_token=cancel,
    )


def _two_view_inliers(
    pycolmap: object, db_path: Path, ids: dict[str, int], names: list[str], valid: np.ndarray
) -> np.ndarray:
    """Verified matches between each valid frame and the previous valid frame (0 for the first)."""
    n_inliers = np.zeros(len(names), np.int64)
    db = pycolmap.Database.open(db_path)  # type: ignore[attr-defined]
    try:
        prev = None
        for i in np.flatnonzero(valid):
            if prev is not None:
                a, b = ids[names[prev]], ids[names[i]]
                if db.exists_two_view_geometry(a, b):
                    n_inliers[i] = len(db.read_two_view_geometry(a, b).inlier_matches)
            prev = i
    finally:
        db.close()
    return n_inliers


def _map_chunks(
    pycolmap: object,
    work: Path,
    names: list[str],
    usable: list[int],
    focal0: tuple[float, float],
    name: str,
    options: ColmapOptions,
) -> list[_Piece]:
    """Map each chunk of the usable frames; the pieces of all chunks' models, in chunk order.

    ``work`` holds ``database.db`` and ``images/``; each chunk's models go to
    ``sparse/<chunk>``. ``focal0`` is the calibrated (fx, fy) in pixels: models whose refined
    focal moved too far are dropped and, with ``calibrated_rotations``, the others' turns are
    taken back to it. Up to ``options.map_workers`` chunks map at once (see `_map_all`), each
    worker on its own copy of the database (``database.<k>.db``: COLMAP's SQLite database,
    opened by two mappers at the same moment, can refuse one with "database is locked"); the
    models are turned into pieces, and logged, in chunk order once all are mapped.
    """
    db_path, image_dir = work / "database.db", work / "images"
    chunks = _chunks(len(names), options.chunk_size, options.chunk_overlap)
    jobs = [(c, a, b, [names[i] for i in usable if a <= i < b]) for c, (a, b) in enumerate(chunks)]
    skipped = sum(b - a for _, a, b, chunk_names in jobs if len(chunk_names) < 2)
    jobs = [job for job in jobs if len(job[3]) >= 2]
    workers = options.map_workers if options.map_workers > 0 else os.cpu_count() or 1
    workers = max(1, min(workers, len(jobs)))
    databases: queue.SimpleQueue[Path] = queue.SimpleQueue()
    databases.put(db_path)
    for k in range(1, workers):
        databases.put(_copy_database(db_path, work / f"database.{k}.db"))
    lock = threading.Lock()
    with tqdm(
        total=sum(b - a for a, b in chunks),
        desc=f"colmap {options.mapper} {name}",
        unit="frame",
        disable=not options.show_progress,
    ) as bar:

        def advance(k: int) -> None:
            with lock:  # tqdm.update's counter is not guarded by tqdm's own lock
                bar.update(k)

        advance(skipped)  # chunks with fewer than 2 usable frames are not mapped

        def map_one(c: int, chunk_names: list[str], cancel: object) -> dict:
            database = databases.get()  # one per worker: never two mappers on one file
            try:
                return _map_chunk(
                    pycolmap,
                    database,
                    image_dir,
                    work / "sparse" / f"{c:03d}",
                    chunk_names,
                    options,
                    advance,
                    cancel,
                )
            finally:
                databases.put(database)

        all_models = _map_all(pycolmap, map_one, [(c, ns) for c, _, _, ns in jobs], workers)
    pieces: list[_Piece] = []
    for (c, a, b, _), models in zip(jobs, all_models, strict=True):
        new = _pieces_from_models(
            models,
            f"chunk {c} [{a}, {b})",
            focal0 if options.refine_intrinsics else None,
            options.max_focal_change,
        )
        if options.calibrated_rotations and options.refine_intrinsics:
            new = [_piece_at_calibrated_focal(p, focal0) for p in new]
        logger.info(
            "colmap: chunk %d [%d, %d): %d model(s), %s frames registered",
            c,
            a,
            b,
            len(new),
            [len(p) for p in new],
        )
        pieces.extend(new)
    return pieces


def _copy_database(src: Path, dst: Path) -> Path:
    """Copy the SQLite database `src` to `dst` (SQLite's backup, whatever its journal mode)."""
    source, target = sqlite3.connect(src), sqlite3.connect(dst)
    try:
        source.backup(target)
    finally:
        target.close()
        source.close()
    return dst


def _map_all(
    pycolmap: object,
    map_one: Callable[[int, list[str], object], dict],
    jobs: list[tuple[int, list[str]]],
    workers: int,
) -> list[dict]:
    """``map_one(chunk, names, cancel)`` for each job, up to `workers` at once, in threads.

    pycolmap releases the GIL while it maps, so threads map chunks in parallel. Returns the
    results in job order. When a chunk fails, the chunks still mapping are cancelled (their
    cancellation tokens), those not started are not started, and once every thread has ended
    the failure is raised as it was raised in its thread (the exception of the sequential
    path; of several at once, the first in job order). An interrupt while waiting cancels the
    same way.
    """
    tokens = [pycolmap.CancellationToken() for _ in jobs]  # type: ignore[attr-defined]
    if workers <= 1:
        return [map_one(c, names, token) for (c, names), token in zip(jobs, tokens, strict=True)]
    with ThreadPoolExecutor(workers, thread_name_prefix="colmap-map") as pool:
        futures = [
            pool.submit(map_one, c, names, token)
            for (c, names), token in zip(jobs, tokens, strict=True)
        ]

        def cancel_all() -> None:
            for future in futures:  # first, so that no freed thread starts a pending chunk
                future.cancel()
            for token in tokens:
                token.cancel()  # type: ignore[attr-defined]

        try:
            wait(futures, return_when=FIRST_EXCEPTION)
        except BaseException:
            cancel_all()
            raise
        # the failures before cancelling (a cancelled chunk raises InterruptedError)
        failed = [f for f in futures if f.done() and not f.cancelled() and f.exception()]
        if failed:
            cancel_all()
            wait(futures)
            raise failed[0].exception()  # type: ignore[misc]
        return [future.result() for future in futures]


def _in_first_camera_frame(joined: _Piece, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, 4, 4) in the frame of the first registered camera, and tracked points (n,).

    Frames the joined piece did not register get the identity and 0.
    """
    first = min(joined.T_world_cam)
    world_from_first = np.linalg.inv(joined.T_world_cam[first])
    T = np.tile(np.eye(4), (n, 1, 1))
    n_tracked = np.zeros(n, np.int64)
    for i, Ti in joined.T_world_cam.items():
        T[i] = world_from_first @ Ti
        n_tracked[i] = joined.n_tracked[i]
    return T, n_tracked


def run_colmap(seq: Sequence, options: ColmapOptions) -> VoTrajectory:
    """Reconstruct `seq` with pycolmap (see the module docstring for the pipeline).

    Args:
        seq: the sequence; only `len(seq)`, `seq.image_paths` (or `seq.frame(i)`), `seq.times_s`
            and `seq.intrinsics` are read.
        options: the backend settings.

    Returns:
        Per-frame camera-to-world poses (N, 4, 4) in the reconstruction's arbitrary scale, the
        world being the first registered camera; ``is_valid`` False for frames no joined model
        registered (their poses bridged in time).

    Raises:
        ValueError: If ``seq.times_s`` does not have one time per frame.
        ReconstructionError: If no model could be built.

    Example:
        >>> from vo import open_sequence  # doctest: +SKIP
        >>> seq = open_sequence("kitti_seq2_nielsen")  # doctest: +SKIP
        >>> traj = run_colmap(seq, ColmapOptions())  # doctest: +SKIP
    """
    import pycolmap

    n = len(seq)
    times_s = np.asarray(seq.times_s, dtype=np.float64)
    if times_s.shape != (n,):
        raise ValueError(f"seq.times_s: expected shape ({n},), got {times_s.shape}")
    if n < 2:
        raise ReconstructionError(f"colmap backend: needs at least 2 frames, got {n}")
    name = getattr(seq, "name", "sequence")
    started = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="vo_colmap_", dir=options.workdir))
    pycolmap.set_random_seed(options.random_seed)
    try:
        with _quiet_colmap(pycolmap):
            image_dir = work / "images"
            image_dir.mkdir()
            names = _link_images(seq, image_dir)
            db_path = work / "database.db"
            logger.info("colmap: extracting SIFT features of %d frames of %s", n, name)
            _extract(pycolmap, db_path, image_dir, names, seq, options)
            _order_image_ids(pycolmap, db_path, names)
            t_extract = time.perf_counter()
            ids, usable = _match(pycolmap, db_path, work, names, options)
            t_match = time.perf_counter()
            focal0 = (float(seq.intrinsics.fx), float(seq.intrinsics.fy))
            pieces = _map_chunks(pycolmap, work, names, usable, focal0, name, options)
            if not pieces:
                raise ReconstructionError(f"colmap backend: no model could be built for {name}")
            joined, dropped = _join_pieces(pieces, options.min_shared_frames)
            for piece in dropped:
                logger.warning(
                    "colmap: %s (%d frames) shares too few frames to be joined; marked invalid",
                    piece.label,
                    len(piece),
                )
            is_valid = np.zeros(n, bool)
            is_valid[list(joined.T_world_cam)] = True
            n_inliers = _two_view_inliers(pycolmap, db_path, ids, names, is_valid)
    finally:
        if options.keep_workdir:
            logger.info("colmap: work folder kept at %s", work)
        else:
            shutil.rmtree(work, ignore_errors=True)
    T, n_tracked = _in_first_camera_frame(joined, n)
    T = bridge_invalid_poses(times_s, T, is_valid)
    elapsed = time.perf_counter() - started
    logger.info(
        "colmap: %d/%d frames registered in %.1f s "
        "(%.2f s/frame: extract %.2f, match %.2f, map %.2f)",
        int(is_valid.sum()),
        n,
        elapsed,
        elapsed / n,
        (t_extract - started) / n,
        (t_match - t_extract) / n,
        (time.perf_counter() - t_match) / n,
    )
    return VoTrajectory(
        times_s=times_s,
        T_world_cam=T,
        is_valid=is_valid,
        n_tracked=n_tracked,
        n_inliers=n_inliers,
        backend="colmap",
    )
