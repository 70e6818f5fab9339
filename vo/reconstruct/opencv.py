"""The OpenCV monocular front end: FAST + KLT tracks, PnP against a map, keyframe bundle adjustment.

Pipeline per frame (the backend ``"opencv"`` of `vo.reconstruct.BACKENDS`):

1. Frame check: a frame with almost no texture (black, washed out) or one that repeats the previous
   frame is skipped (marked invalid); tracking continues from the last good frame.
2. KLT (`cv2.calcOpticalFlowPyrLK`) tracks every feature from the last good frame, with a
   forward-backward check.
3. Initialising: once the median flow from the reference frame is large enough, an essential matrix
   (USAC) and `cv2.recoverPose` give the relative pose; points with enough parallax, in front of
   both cameras and with a small reprojection error seed the map. Frames between the reference and
   the initial frame are then located by PnP.
4. Tracking: PnP RANSAC on the tracked 2D-3D correspondences, then Levenberg-Marquardt on the
   inliers, so the scale of the map is carried along the sequence.
5. Keyframes (few tracked points, large parallax or a frame budget): candidate tracks are
   triangulated against the keyframe they were born in once their rays meet at 3 degrees or more
   (narrower ones wait for a later keyframe), a local bundle adjustment (`bundle_adjust`:
   Levenberg-Marquardt with analytic Jacobians, Schur complement, Huber loss) refines the last
   keyframes and their points with the oldest two held fixed (gauge and scale), and new FAST
   corners refill the empty cells of an image grid. Before the adjustment, map points of the
   window that are no longer tracked are searched for again (`OpenCVOptions.map_search`): each is
   projected with the keyframe pose and its ORB descriptor, stored when it was triangulated, is
   matched against the keyframe's FAST corners near the projection; a match tracks it again.
   After it, the map is rescaled so that the camera's height above the road plane (fitted to
   the tracked map points below the camera) stays at its value of the first keyframes
   (`OpenCVOptions.ground_scale`): the scale of a monocular map creeps, the height of a camera
   fixed on a vehicle does not.
6. Tracking loss (too few PnP inliers): the map is dropped and the front end re-initialises. The
   new map is anchored at a constant-velocity extrapolation of the last tracked pose, and its scale
   is set so that the speed of the old map (VO units per second over the last tracked steps) is
   kept across the gap. Frames that could not be tracked keep ``is_valid = False``; their poses
   are interpolated in time between the nearest tracked frames (linear in position, slerp in
   rotation), or held at the ends of the sequence.

Steps 2-4 are tracking, step 5 local mapping. Frame by frame (`OpenCVTracker`), the mapping of a
keyframe can run after the frame's PnP pose is returned, in a worker thread, and be joined before
the next frame is tracked (``mapping="deferred"``); the refined pose then comes with the next
frame's result. The poses are the same, bit for bit, as when it runs first (``"inline"``).

The estimator reads only images, timestamps and intrinsics of the sequence, never ground truth.
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from vo.errors import ReconstructionError
from vo.reconstruct.ground import ground_height
from vo.reconstruct.types import VoTrajectory, bridge_invalid_poses

if TYPE_CHECKING:
    from vo.datasets import Sequence

logger = logging.getLogger(__name__)


class TrackingState(enum.Enum):
    """State of the front end between frames."""

    NO_REFERENCE = "no_reference"
    INITIALISING = "initialising"
    TRACKING = "tracking"


class FrameStatus(enum.Enum):
    """Outcome for one frame (logged; invalid unless TRACKED or INITIALISED)."""

    TRACKED = "tracked"
    INITIALISED = "initialised"
    WAITING = "waiting"  # initialising, not enough parallax yet
    BLANK = "blank"  # too little texture (black, washed out)
    DUPLICATE = "duplicate"  # same image as the previous good frame
    LOST = "lost"  # too few PnP inliers
    DROPPED = "dropped"  # not processed (`OpenCVTracker.skip`: it came too late)


@dataclass(frozen=True)
class OpenCVOptions:
    """Settings of the OpenCV front end. Pixel values are at the input resolution.

    The defaults were chosen by the mean ATE over several VO draws (focal x (1 + 1e-9 k),
    `python -m bench.bench_vo --repeats N`); what was measured is in docs/decisions.md.

    Attributes:
        grid_cell_px: side of the detection grid cells; at most one new corner per empty cell.
        max_tracks: most features tracked at once (map points + candidates).
        fast_threshold: FAST intensity threshold.
        klt_window_px: KLT window side. 11 px rather than 15 px: KLT costs about the window
            area and the smaller window was no less accurate.
        klt_levels: KLT pyramid levels above the full image.
        klt_iterations: KLT iterations per level.
        klt_epsilon_px: KLT stops a level when its update is below this.
        fb_threshold_px: forward-backward KLT check; <= 0 disables it.
        klt_predict: start KLT at the constant-velocity prediction (else at the last position).
        init_min_flow_px: median flow from the reference frame needed to try initialising.
        init_min_points: triangulated points needed to accept an initialisation.
        init_max_frames: frames to wait for parallax before choosing a new reference frame.
        init_min_parallax_deg: smallest ray angle of a point of the two-view initialisation
            (a wider one delays or prevents initialising on slow starts).
        essential_threshold_px: RANSAC threshold of the essential matrix.
        pnp_threshold_px: RANSAC and inlier threshold of PnP.
        pnp_iterations: PnP RANSAC iterations.
        min_pnp_inliers: fewer PnP inliers than this is a tracking loss.
        keyframe_min_tracked: a keyframe is made when fewer map points than this are tracked ...
        keyframe_min_tracked_ratio: ... or fewer than this share of the last keyframe's ...
        keyframe_parallax_px: ... or the median rotation-compensated flow of the tracks born at
            the last keyframe exceeds this ...
        keyframe_max_gap: ... or this many frames have passed.
        min_parallax_deg: smallest ray angle of a point triangulated at a keyframe; a candidate
            below it stays a candidate and is tried again, against its birth keyframe, at the
            next keyframe (a wider baseline gives better-conditioned depths, so less scale drift).
        wide_parallax_deg: candidates whose rays meet at this angle or more are triangulated at
            every keyframe ...
        thin_map_tracks: ... narrower ones (down to `min_parallax_deg`) only while fewer map
            points than this are tracked, the widest first. 0 (off) by default: a thin-map fill
            lost tracking on KITTI 05.
        max_reprojection_px: largest reprojection error of a triangulated point.
        ba_window: keyframes in the local bundle adjustment.
        ba_fixed: oldest keyframes of the window held fixed (2 holds gauge and scale).
        ba_iterations: Levenberg-Marquardt iterations of one bundle adjustment.
        ba_huber_px: Huber loss scale of the bundle adjustment.
        map_search: at each keyframe, find the untracked map points of the bundle-adjustment
            window again: project them with the keyframe pose and match the ORB descriptor stored
            at their creation against the FAST corners within `map_search_radius_px` (Hamming
            distance, ratio test); a match becomes a track of that map point again.
        map_search_radius_px: search radius around the projection, pixels.
        map_search_max_hamming: largest Hamming distance (of 256 bits) of a match.
        map_search_ratio: the best match must beat the second best by this ratio.
        ground_scale: hold the camera height above the road constant in map units (a camera
            fixed on a car or a robot; turn it off for a hand-held one): at each keyframe the road
            plane is fitted to the tracked map points below the camera (`ground.ground_height`),
            the median of the first `ground_window` heights is the reference, and the map is
            rescaled about the keyframe by reference / median of the last `ground_window`
            heights, at most `ground_max_step` per keyframe. The output scale stays arbitrary
            (the first map's); only its drift is removed. A keyframe less than a quarter of a
            height from the last measurement measures nothing (a stopped car would fill the
            median with one value).
        ground_window: keyframes of the reference and of the running median height.
        ground_min_points: fewest road-plane inliers of a height measurement.
        ground_min_depression_deg: smallest angle below the optical axis of a road point (the
            points near the horizon are far and their depths uncertain).
        ground_max_tilt_deg: largest angle between the road's normal and the camera's y axis.
        ground_max_lateral_ratio: road points lie within this many camera heights sideways.
        ground_inlier_ratio: road-plane inlier distance, as a share of the camera height.
        ground_max_step: largest rescaling of one keyframe, as a share (0.0025 = 0.25 %).
        min_texture_std: a frame whose gray-level standard deviation is below this is blank.
        duplicate_max_diff: a frame whose mean absolute difference to the previous good frame is
            below this (gray levels) is a duplicate.
        num_threads: threads of OpenCV (`cv2.setNumThreads`) and of numpy's BLAS during the
            run (restored after); the image prefetch thread comes on top.
        seed: seed of OpenCV's RANSAC random numbers (`cv2.setRNGSeed`), so runs repeat.
        prefetch: decode the next image in a background thread.
        show_progress: show a tqdm progress bar over frames.
    """

    grid_cell_px: int = 16
    max_tracks: int = 2000
    fast_threshold: int = 15
    klt_window_px: int = 11
    klt_levels: int = 3
    klt_iterations: int = 20
    klt_epsilon_px: float = 0.03
    fb_threshold_px: float = 0.0
    klt_predict: bool = True
    init_min_flow_px: float = 15.0
    init_min_points: int = 100
    init_max_frames: int = 30
    init_min_parallax_deg: float = 1.0
    essential_threshold_px: float = 1.0
    pnp_threshold_px: float = 2.0
    pnp_iterations: int = 100
    min_pnp_inliers: int = 30
    keyframe_min_tracked: int = 150
    keyframe_min_tracked_ratio: float = 0.5
    keyframe_parallax_px: float = 40.0
    keyframe_max_gap: int = 8
    min_parallax_deg: float = 3.0
    wide_parallax_deg: float = 3.0
    thin_map_tracks: int = 0
    max_reprojection_px: float = 2.0
    ba_window: int = 8
    ba_fixed: int = 2
    ba_iterations: int = 3
    ba_huber_px: float = 1.0
    map_search: bool = True
    map_search_radius_px: float = 8.0
    map_search_max_hamming: int = 64
    map_search_ratio: float = 0.8
    ground_scale: bool = True
    ground_window: int = 25
    ground_min_points: int = 12
    ground_min_depression_deg: float = 3.0
    ground_max_tilt_deg: float = 15.0
    ground_max_lateral_ratio: float = 2.5
    ground_inlier_ratio: float = 0.05
    ground_max_step: float = 0.0025
    min_texture_std: float = 4.0
    duplicate_max_diff: float = 0.5
    num_threads: int = 1
    seed: int = 0
    prefetch: bool = True
    show_progress: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if not isinstance(value, (int, float)) or value != value:
                raise ValueError(f"OpenCVOptions.{f.name}: expected a number, got {value!r}")
        positive = [
            "grid_cell_px",
            "max_tracks",
            "klt_window_px",
            "klt_iterations",
            "klt_epsilon_px",
            "init_min_points",
            "init_max_frames",
            "essential_threshold_px",
            "pnp_threshold_px",
            "pnp_iterations",
            "min_pnp_inliers",
            "keyframe_max_gap",
            "max_reprojection_px",
            "ba_iterations",
            "ba_huber_px",
            "map_search_radius_px",
            "map_search_max_hamming",
            "map_search_ratio",
            "ground_window",
            "ground_min_points",
            "ground_max_lateral_ratio",
            "ground_inlier_ratio",
            "ground_max_step",
            "num_threads",
        ]
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"OpenCVOptions.{name}: must be > 0, got {getattr(self, name)}")
        angles = ("init_min_parallax_deg", "min_parallax_deg", "wide_parallax_deg")
        angles += ("ground_min_depression_deg", "ground_max_tilt_deg")
        for name in angles:
            if not 0.0 <= getattr(self, name) < 90.0:
                raise ValueError(
                    f"OpenCVOptions.{name}: must be in [0, 90) degrees, got {getattr(self, name)}"
                )
        if self.wide_parallax_deg < self.min_parallax_deg:
            raise ValueError(
                "OpenCVOptions.wide_parallax_deg: must be >= min_parallax_deg, got "
                f"{self.wide_parallax_deg} < {self.min_parallax_deg}"
            )
        if self.min_pnp_inliers < 6:
            raise ValueError("OpenCVOptions.min_pnp_inliers: PnP needs at least 6 inliers")
        if self.ba_fixed < 2 or self.ba_window <= self.ba_fixed:
            raise ValueError(
                "OpenCVOptions.ba_window/ba_fixed: need ba_fixed >= 2 (gauge and scale) and "
                f"ba_window > ba_fixed, got {self.ba_window}/{self.ba_fixed}"
            )


# ----------------------------------------------------------------------------- geometry helpers


def _rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors -> (M, 3, 3) rotation matrices."""
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-12
    axis = rvecs / np.where(small, 1.0, theta)[:, None]
    x, y, z = axis.T
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=1).reshape(-1, 3, 3)
    s = np.sin(theta)[:, None, None]
    c = (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3)[None] + s * k + c * (k @ k)


def _to_rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(R))[0].ravel()


def _project(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Project world points X (M, 3) with world-to-camera (R, t); returns (M, 2) px, (M,) depth."""
    Xc = X @ R.T + t
    z = Xc[:, 2]
    uv = (Xc[:, :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)[:, None]) * [K[0, 0], K[1, 1]]
    return uv + [K[0, 2], K[1, 2]], z


def _triangulate(
    K: np.ndarray,
    pose1: tuple[np.ndarray, np.ndarray],
    pose2: tuple[np.ndarray, np.ndarray],
    uv1: np.ndarray,
    uv2: np.ndarray,
    min_parallax_deg: float,
    max_reprojection_px: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangulate matches between two world-to-camera poses.

    A point is kept when it lies in front of both cameras, its two viewing rays meet at more than
    `min_parallax_deg`, and it reprojects within `max_reprojection_px` in both views.

    Returns:
        points (M, 3), the keep mask (M,) and the cosine of the angle between the two rays at
        each point (M,).
    """
    (R1, t1), (R2, t2) = pose1, pose2
    P1 = K @ np.hstack([R1, t1[:, None]])
    P2 = K @ np.hstack([R2, t2[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, uv1.T.astype(np.float64), uv2.T.astype(np.float64))
    w = Xh[3]
    ok = np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(ok, w, 1.0)).T
    p1, z1 = _project(K, R1, t1, X)
    p2, z2 = _project(K, R2, t2, X)
    c1, c2 = -R1.T @ t1, -R2.T @ t2
    r1 = X - c1
    r2 = X - c2
    cos = np.einsum("ij,ij->i", r1, r2) / (
        np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1) + 1e-300
    )
    e1 = np.linalg.norm(p1 - uv1, axis=1)
    e2 = np.linalg.norm(p2 - uv2, axis=1)
    ok &= (z1 > 0) & (z2 > 0) & (cos < np.cos(np.deg2rad(min_parallax_deg)))
    ok &= (e1 < max_reprojection_px) & (e2 < max_reprojection_px)
    return X, ok, cos


def _accept_triangulated(
    ok: np.ndarray, cos: np.ndarray, n_tracked: int, wide_parallax_deg: float, thin_map_tracks: int
) -> np.ndarray:
    """Which triangulated candidates become map points at a keyframe.

    Points whose rays meet at `wide_parallax_deg` or more always do; the narrower ones (already
    past the `ok` tests) only while the map is thin: the widest first, until `n_tracked` map
    tracks plus the new points reach `thin_map_tracks`.

    Args:
        ok: (M,) triangulation passed (`_triangulate`'s mask).
        cos: (M,) cosine of the ray angle of each point.
        n_tracked: map points tracked now.
        wide_parallax_deg: ray angle that is always wide enough, degrees.
        thin_map_tracks: map size below which narrower points are taken.

    Returns:
        (M,) mask of the accepted points.
    """
    accept = ok & (cos < np.cos(np.deg2rad(wide_parallax_deg)))
    room = thin_map_tracks - n_tracked - int(accept.sum())
    if room > 0:
        narrow = np.flatnonzero(ok & ~accept)
        accept[narrow[np.argsort(cos[narrow], kind="stable")[:room]]] = True
    return accept


def _relative_pose(
    K: np.ndarray, uv1: np.ndarray, uv2: np.ndarray, threshold_px: float, min_inliers: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Relative pose of view 2 from matched undistorted pixels (M, 2) of views 1 and 2.

    Essential matrix by USAC (`cv2.USAC_DEFAULT`: PROSAC-style sampling, SPRT verification, local
    optimisation, deterministic seed), then `cv2.recoverPose` (cheirality): an order of magnitude
    faster than `cv2.RANSAC` on KITTI pairs, and right on a highway pair where RANSAC was not.

    Returns:
        (R (3, 3), t (3,) unit norm, inlier mask (M,)) with x_2 = R x_1 + s t, or None when fewer
        than `min_inliers` matches support the essential matrix.
    """
    E, mask = cv2.findEssentialMat(uv1, uv2, K, cv2.USAC_DEFAULT, 0.999, threshold_px)
    if E is None or E.shape != (3, 3) or mask is None or int(mask.sum()) < min_inliers:
        return None
    _, R, t, mask = cv2.recoverPose(E, uv1, uv2, K, mask=mask.copy())
    t = t.ravel() / max(np.linalg.norm(t), 1e-12)
    return R, t, mask.ravel() > 0


_ORB_PATCH_PX = 31
# ground_scale: a keyframe measures the camera height only this many heights away from the last
# measurement (a stopped car's keyframes would repeat one measurement into the running median)
_GROUND_MIN_TRAVEL = 0.25
_SEARCH_K = 4  # corners compared per projected map point


def _orb_describe(orb: cv2.ORB, img: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upright ORB descriptors at raw pixels `xy` (M, 2); returns (K, 32) uint8 and a mask (M,).

    The orientation is fixed at 0 (a car's camera does not roll), so the descriptor is steered
    BRIEF at the full resolution; corners too close to the border get none (mask False).
    """
    keypoints = [
        cv2.KeyPoint(float(x), float(y), _ORB_PATCH_PX, 0.0, 0.0, 0, k)
        for k, (x, y) in enumerate(xy)
    ]
    keypoints, desc = orb.compute(img, keypoints)
    ok = np.zeros(xy.shape[0], bool)
    if desc is None or not keypoints:
        return np.zeros((0, 32), np.uint8), ok
    index = np.fromiter((kp.class_id for kp in keypoints), np.int64, len(keypoints))
    ok[index] = True
    out = np.zeros((xy.shape[0], 32), np.uint8)
    out[index] = desc
    return out[ok], ok


def _hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamming distances of binary descriptors a, b (M, 32) uint8 -> (M,) bits."""
    return np.bitwise_count(np.bitwise_xor(a, b)).sum(axis=1, dtype=np.int64)


def _invert(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World-to-camera (R, t) -> (4, 4) camera-to-world."""
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ t
    return T


# ----------------------------------------------------------------------------- bundle adjustment


def bundle_adjust(
    K: np.ndarray,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    points: np.ndarray,
    cam_idx: np.ndarray,
    pt_idx: np.ndarray,
    uv: np.ndarray,
    *,
    n_fixed: int,
    huber_px: float,
    max_iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local bundle adjustment of world-to-camera poses and points (robust reprojection error).

    Minimises sum_j rho(||pi(K, R_c(j) X_p(j) + t_c(j)) - uv_j||) with the Huber rho of scale
    `huber_px` (iteratively reweighted), over the poses of cameras ``n_fixed..C-1`` and all
    points; the first `n_fixed` cameras hold the gauge and the scale. Levenberg-Marquardt with
    analytic Jacobians; the points are eliminated by the Schur complement, so each step solves a
    dense system of 6 (C - n_fixed) unknowns. Poses are updated on the left,
    R <- exp(dtheta) R, t <- exp(dtheta) t + dt.

    Args:
        K: (3, 3) intrinsics.
        rvecs: (C, 3) rotation vectors, world-to-camera.
        tvecs: (C, 3) translations, world-to-camera.
        points: (P, 3) world points.
        cam_idx: (M,) camera of each observation.
        pt_idx: (M,) point of each observation.
        uv: (M, 2) observed pixels.
        n_fixed: cameras held fixed (the first ones).
        huber_px: Huber scale, pixels.
        max_iterations: most Levenberg-Marquardt iterations.

    Returns:
        Refined (rvecs, tvecs, points), new arrays.
    """
    ba = _BAProblem(K, cam_idx, pt_idx, uv, n_fixed, rvecs.shape[0] - n_fixed, points.shape[0])
    R = _rodrigues(rvecs)
    t = tvecs.astype(np.float64).copy()
    X = points.astype(np.float64).copy()
    r, Xc = ba.residuals(R, t, X)
    cost = _huber_cost(r, huber_px)
    lam = 1e-3
    for _ in range(max_iterations):
        system = ba.normal_equations(R, r, Xc, huber_px)
        while True:
            step = ba.solve(system, lam)
            if step is None:
                lam *= 10.0
                if lam > 1e8:
                    return np.concatenate([rvecs[:n_fixed], _to_rvecs(R[n_fixed:])]), t, X
                continue
            R_new, t_new, X_new = ba.update(R, t, X, *step)
            r_new, Xc_new = ba.residuals(R_new, t_new, X_new)
            cost_new = _huber_cost(r_new, huber_px)
            if cost_new < cost:
                R, t, X, r, Xc = R_new, t_new, X_new, r_new, Xc_new
                converged = cost - cost_new < 1e-4 * cost
                cost = cost_new
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 5.0
            if lam > 1e8:
                return np.concatenate([rvecs[:n_fixed], _to_rvecs(R[n_fixed:])]), t, X
        if converged:
            break
    return np.concatenate([rvecs[:n_fixed], _to_rvecs(R[n_fixed:])]), t, X


def _huber_cost(r: np.ndarray, huber_px: float) -> float:
    """Sum of the Huber rho (scale `huber_px`, pixels) of the residual norms of `r` (M, 2)."""
    e = np.linalg.norm(r, axis=1)
    quad = e <= huber_px
    return float(np.sum(0.5 * e[quad] ** 2) + np.sum(huber_px * (e[~quad] - 0.5 * huber_px)))


@dataclass(frozen=True)
class _NormalEquations:
    """The Gauss-Newton system of one linearisation, blocks per point (P) and free camera (F)."""

    V: np.ndarray  # (P, 3, 3) point blocks
    gp: np.ndarray  # (P, 3) point gradients
    U: np.ndarray  # (F, 6, 6) camera blocks
    gc: np.ndarray  # (F, 6) camera gradients
    Wt: np.ndarray  # (P, 3, 6F) camera-point coupling W_p^T
    Wt2: np.ndarray  # (3P, 6F) the same, stacked


class _BAProblem:
    """The observations of one `bundle_adjust` call and the steps of its Schur-complement LM."""

    def __init__(
        self,
        K: np.ndarray,
        cam_idx: np.ndarray,
        pt_idx: np.ndarray,
        uv: np.ndarray,
        n_fixed: int,
        n_free: int,
        n_pts: int,
    ) -> None:
        self.fx, self.fy, self.cx, self.cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        self.cam_idx, self.pt_idx, self.uv = cam_idx, pt_idx, uv
        self.n_fixed, self.n_free, self.n_pts = n_fixed, n_free, n_pts
        self.free = cam_idx >= n_fixed  # observations by a free camera
        self.fc = cam_idx[self.free] - n_fixed
        self.fpt = pt_idx[self.free]

    def residuals(
        self, R: np.ndarray, t: np.ndarray, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reprojection residuals (M, 2), pixels, and the points in their cameras (M, 3)."""
        Xc = np.einsum("mij,mj->mi", R[self.cam_idx], X[self.pt_idx]) + t[self.cam_idx]
        z = np.maximum(Xc[:, 2], 1e-6)
        r = (
            np.column_stack([self.fx * Xc[:, 0] / z + self.cx, self.fy * Xc[:, 1] / z + self.cy])
            - self.uv
        )
        return r, Xc

    def normal_equations(
        self, R: np.ndarray, r: np.ndarray, Xc: np.ndarray, huber_px: float
    ) -> _NormalEquations:
        """Linearise at the current poses (analytic Jacobians, IRLS Huber weights)."""
        fx, fy, free, fc, n_pts, n_free = (
            self.fx,
            self.fy,
            self.free,
            self.fc,
            self.n_pts,
            self.n_free,
        )
        e = np.linalg.norm(r, axis=1)
        w = np.where(e <= huber_px, 1.0, huber_px / np.maximum(e, 1e-12))  # IRLS Huber weights
        z = np.maximum(Xc[:, 2], 1e-6)
        A = np.zeros((r.shape[0], 2, 3))  # d(u, v) / d Xc
        A[:, 0, 0] = fx / z
        A[:, 0, 2] = -fx * Xc[:, 0] / z**2
        A[:, 1, 1] = fy / z
        A[:, 1, 2] = -fy * Xc[:, 1] / z**2
        Jp = A @ R[self.cam_idx]  # (M, 2, 3)
        skew = np.zeros((r.shape[0], 3, 3))
        skew[:, 0, 1], skew[:, 0, 2] = Xc[:, 2], -Xc[:, 1]
        skew[:, 1, 0], skew[:, 1, 2] = -Xc[:, 2], Xc[:, 0]
        skew[:, 2, 0], skew[:, 2, 1] = Xc[:, 1], -Xc[:, 0]  # = -[Xc]x
        Jc = np.concatenate([A @ skew, A], axis=2)[free]  # (Mf, 2, 6)
        JpT = w[:, None, None] * Jp.transpose(0, 2, 1)
        V = _sum_by(self.pt_idx, JpT @ Jp, n_pts)  # (P, 3, 3)
        gp = _sum_by(self.pt_idx, (JpT @ r[:, :, None])[:, :, 0], n_pts)  # (P, 3)
        JcT = w[free][:, None, None] * Jc.transpose(0, 2, 1)
        U = _sum_by(fc, JcT @ Jc, n_free)  # (F, 6, 6)
        gc = _sum_by(fc, (JcT @ r[free][:, :, None])[:, :, 0], n_free)  # (F, 6)
        # camera-point coupling W_p^T, one (3, 6) block per observation: (P, 3, 6F)
        Wt = np.zeros((n_pts, 3, n_free, 6))
        Wt[self.fpt, :, fc, :] = JpT[free] @ Jc
        Wt = Wt.reshape(n_pts, 3, 6 * n_free)
        Wt2 = Wt.reshape(3 * n_pts, 6 * n_free)
        return _NormalEquations(V, gp, U, gc, Wt, Wt2)

    def solve(self, system: _NormalEquations, lam: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The LM step (camera (F, 6), point (P, 3)) at damping `lam`; None if S is singular."""
        n_pts, n_free = self.n_pts, self.n_free
        eye3, eye6 = np.eye(3), np.eye(6)
        V, gp, U, gc, Wt, Wt2 = system.V, system.gp, system.U, system.gc, system.Wt, system.Wt2
        Vinv = np.linalg.inv(V + lam * (V * eye3) + 1e-9 * eye3)
        Z = (Vinv @ Wt).reshape(3 * n_pts, 6 * n_free)  # V_p^-1 W_p^T
        # Schur complement S = U - sum_p W_p V_p^-1 W_p^T, dense (6F, 6F)
        S = -(Wt2.T @ Z)
        for c in range(n_free):
            S[6 * c : 6 * c + 6, 6 * c : 6 * c + 6] += U[c] + lam * (U[c] * eye6) + 1e-9 * eye6
        rhs = -gc.ravel() + Z.T @ gp.ravel()
        try:
            dc = np.linalg.solve(S, rhs)
        except np.linalg.LinAlgError:
            return None
        dp = -(Vinv @ (gp + (Wt2 @ dc).reshape(n_pts, 3))[:, :, None])[:, :, 0]
        return dc.reshape(n_free, 6), dp

    def update(
        self, R: np.ndarray, t: np.ndarray, X: np.ndarray, dc: np.ndarray, dp: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """New arrays: free poses moved on the left by `dc`, points by `dp`."""
        n_fixed = self.n_fixed
        R_new, t_new = R.copy(), t.copy()
        dR = _rodrigues(dc[:, :3])
        R_new[n_fixed:] = dR @ R[n_fixed:]
        t_new[n_fixed:] = (dR @ t[n_fixed:, :, None])[:, :, 0] + dc[:, 3:]
        return R_new, t_new, X + dp


def _sum_by(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum rows of `values` (M, ...) that share `index` (M,) into (n, ...), via bincount."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((n, flat.shape[1]))
    for k in range(flat.shape[1]):
        out[:, k] = np.bincount(index, weights=flat[:, k], minlength=n)
    return out.reshape((n, *values.shape[1:]))


def _to_rvecs(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


# ----------------------------------------------------------------------------- the front end


@dataclass
class _Keyframe:
    frame: int
    R: np.ndarray  # world-to-camera
    t: np.ndarray
    point_ids: np.ndarray  # (k,) map points observed here
    uv: np.ndarray  # (k, 2) their undistorted pixels


class _FrontEnd:
    """Mutable state of one run; `run_opencv` is the public entry point."""

    def __init__(
        self,
        options: OpenCVOptions,
        K: np.ndarray,
        distortion: np.ndarray,
        times_s: np.ndarray | dict[int, float],
    ) -> None:
        self.o = options
        self.times = times_s  # frame -> time, s (an array, or the recent frames' times)
        self.prev_time = 0.0  # time of the last good frame, s
        self.flow_dt = 0.0  # time over which `flow` was measured, s
        self.K = K
        self.dist = distortion if np.any(distortion != 0) else None
        self.fast = cv2.FastFeatureDetector_create(options.fast_threshold, True)
        # one level: descriptors at the full resolution only (no pyramid built per call)
        self.orb = cv2.ORB_create(nlevels=1, edgeThreshold=_ORB_PATCH_PX, patchSize=_ORB_PATCH_PX)
        win = (options.klt_window_px, options.klt_window_px)
        criteria = (
            cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
            options.klt_iterations,
            options.klt_epsilon_px,
        )
        self.klt = {"winSize": win, "maxLevel": options.klt_levels, "criteria": criteria}
        self.state = TrackingState.NO_REFERENCE
        self.keyframes: list[_Keyframe] = []
        self.kf_first = 0  # keyframe index of keyframes[0] (older ones are retired)
        self._clear_map()
        # tracks: pixel (raw, for KLT), map id (-1 = candidate), birth keyframe, birth pixel
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.birth_kf = np.zeros(0, np.int64)
        self.birth_uv = np.zeros((0, 2))
        self.flow = np.zeros((0, 2), np.float32)  # image motion of each track at the last frame
        self.prev_img: np.ndarray | None = None
        self.prev_pose: tuple[np.ndarray, np.ndarray] | None = None
        # last relative motion (rotation vector, translation, its duration in s), world-to-camera
        self.velocity: tuple[np.ndarray, np.ndarray, float] | None = None
        self.frames_since_kf = 0
        self.kf_tracked = 0
        # initialisation
        self.ref_frame = -1
        self.ref_uv = np.zeros((0, 2))
        self.init_history: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.track_origin = np.zeros(0, np.int64)
        # motion prior of a re-initialisation: (R_cw, centre, time, velocity) of the last tracked
        # frame; None for the first map (world = reference camera, unit baseline)
        self.prior: tuple[np.ndarray, np.ndarray, float, np.ndarray] | None = None
        # ground_scale: camera heights measured at the last keyframes (current map units) and the
        # reference height that the scale is held to (None until `ground_window` measurements)
        self.ground_heights: list[float] = []
        self.ground_ref: float | None = None
        self.ground_centre = np.zeros(3)  # camera centre of the last height measurement
        self.ground_counts = {"keyframes": 0, "measured": 0, "rescaled": 0}  # for the run's log
        self.ground_rng = np.random.default_rng(options.seed)

    @property
    def n_keyframes(self) -> int:
        """Keyframes made since the map was started, retired ones included."""
        return self.kf_first + len(self.keyframes)

    def retire(self) -> None:
        """Drop the keyframes and map points that no later frame can use (bounded memory).

        A keyframe stays while it is in the bundle-adjustment window or a candidate track was
        born in it (its pose triangulates that candidate; outside the window only its pose is
        kept); a map point stays while it is tracked or observed in the window. Nothing else
        reads older ones (bundle adjustment, map search and the camera-height hold work on the
        window), so retiring them changes no pose.
        """
        if not self.keyframes:
            return
        keep_from = self.n_keyframes - self.o.ba_window
        candidates = self.birth_kf[self.ids < 0]
        if candidates.size:
            keep_from = min(keep_from, int(candidates.min()))
        drop = keep_from - self.kf_first
        if drop > 0:
            del self.keyframes[:drop]
            self.kf_first = keep_from
        for kf in self.keyframes[: -self.o.ba_window]:
            kf.point_ids, kf.uv = kf.point_ids[:0], kf.uv[:0]
        n_points = self.xyz.shape[0]
        used = np.zeros(n_points, bool)
        used[self.ids[self.ids >= 0]] = True
        for kf in self.keyframes:
            used[kf.point_ids] = True
        if used.all():
            return
        new_id = np.cumsum(used) - 1  # order kept: ids stay sorted as they were
        self.xyz, self.good = self.xyz[used], self.good[used]
        self.desc, self.has_desc = self.desc[used], self.has_desc[used]
        is_map = self.ids >= 0
        self.ids = np.where(is_map, new_id[np.maximum(self.ids, 0)], -1)
        for kf in self.keyframes:
            kf.point_ids = new_id[kf.point_ids]

    # -- features -------------------------------------------------------------------------------

    def _undistort(self, pts: np.ndarray) -> np.ndarray:
        if self.dist is None:
            return pts.astype(np.float64)
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), self.K, self.dist)
        return out.reshape(-1, 2) @ self.K[:2, :2].T + self.K[:2, 2]

    def _detect(
        self,
        img: np.ndarray,
        existing: np.ndarray,
        keypoints: tuple[cv2.KeyPoint, ...] | None = None,
    ) -> np.ndarray:
        """New FAST corners, the strongest one per grid cell not holding an existing track.

        `keypoints` are the FAST corners of `img` when already detected.
        """
        room = self.o.max_tracks - existing.shape[0]
        if room <= 0:
            return np.zeros((0, 2), np.float32)
        if keypoints is None:
            keypoints = self.fast.detect(img)
        if not keypoints:
            return np.zeros((0, 2), np.float32)
        xy = cv2.KeyPoint_convert(keypoints).reshape(-1, 2)
        response = np.fromiter((kp.response for kp in keypoints), np.float64, len(keypoints))
        cell = self.o.grid_cell_px
        h, w = img.shape
        border = self.o.klt_window_px // 2 + 1
        inside = (
            (xy[:, 0] >= border)
            & (xy[:, 0] < w - border)
            & (xy[:, 1] >= border)
            & (xy[:, 1] < h - border)
        )
        xy, response = xy[inside], response[inside]
        n_cols = w // cell + 1
        cell_id = (xy[:, 1] // cell).astype(np.int64) * n_cols + (xy[:, 0] // cell).astype(np.int64)
        if existing.shape[0]:
            taken = (existing[:, 1] // cell).astype(np.int64) * n_cols + (
                existing[:, 0] // cell
            ).astype(np.int64)
            free = ~np.isin(cell_id, taken)
            xy, response, cell_id = xy[free], response[free], cell_id[free]
        order = np.argsort(-response, kind="stable")
        _, first = np.unique(cell_id[order], return_index=True)
        chosen = order[first]
        chosen = chosen[np.argsort(-response[chosen], kind="stable")][:room]
        return xy[chosen]

    def _predict(self, t_now: float) -> np.ndarray:
        """Where the tracks should be at time `t_now` (KLT's initial flow).

        Map points are projected with the constant-velocity pose; candidates (and every track
        when there is no motion model or the camera is distorted) move by their last flow. Both
        are scaled by the time since the last good frame, so skipped frames are bridged.
        """
        dt = t_now - self.prev_time
        ratio = dt / self.flow_dt if self.flow_dt > 0 else 1.0
        guess = self.pts + self.flow * np.float32(ratio)
        if self.velocity is None or self.prev_pose is None or self.dist is not None:
            return guess
        (rvec, tv, dt_v), (Rp, tp) = self.velocity, self.prev_pose
        ratio = dt / dt_v if dt_v > 0 else 1.0
        Rv = _rodrigues(ratio * rvec[None])[0]
        is_map = self.ids >= 0
        if is_map.any():
            uv, z = _project(self.K, Rv @ Rp, Rv @ tp + ratio * tv, self.xyz[self.ids[is_map]])
            uv[z <= 0] = guess[is_map][z <= 0]
            guess[is_map] = uv
        return guess

    def _track(self, img: np.ndarray, i: int) -> np.ndarray:
        """KLT from the previous good frame to frame i; updates the tracks, returns a keep mask."""
        t_now = float(self.times[i])
        if self.pts.shape[0] == 0:
            self.flow_dt, self.prev_time = t_now - self.prev_time, t_now
            return np.zeros(0, bool)
        p0 = self.pts.reshape(-1, 1, 2)
        guess = self._predict(t_now) if self.o.klt_predict else self.pts
        guess = guess.astype(np.float32).reshape(-1, 1, 2)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            self.prev_img, img, p0, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self.klt
        )
        ok = status.ravel() == 1
        if self.o.fb_threshold_px > 0:
            back, status_b, _ = cv2.calcOpticalFlowPyrLK(img, self.prev_img, p1, None, **self.klt)
            fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
            ok &= (status_b.ravel() == 1) & (fb < self.o.fb_threshold_px)
        p1 = p1.reshape(-1, 2)
        h, w = img.shape
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] < w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] < h - 1)
        self.flow = p1 - self.pts
        self.pts = p1
        self.flow_dt, self.prev_time = t_now - self.prev_time, t_now
        return ok

    def _keep(self, mask: np.ndarray) -> None:
        self.pts = self.pts[mask]
        self.ids = self.ids[mask]
        self.birth_kf = self.birth_kf[mask]
        self.birth_uv = self.birth_uv[mask]
        self.flow = self.flow[mask]
        if self.state is TrackingState.INITIALISING:
            self.track_origin = self.track_origin[mask]

    def _add_candidates(
        self, img: np.ndarray, kf_index: int, corners: tuple[cv2.KeyPoint, ...] | None = None
    ) -> None:
        new = self._detect(img, self.pts, corners)
        n = new.shape[0]
        self.pts = np.vstack([self.pts, new]).astype(np.float32)
        self.ids = np.concatenate([self.ids, np.full(n, -1)])
        self.birth_kf = np.concatenate([self.birth_kf, np.full(n, kf_index)])
        self.birth_uv = np.vstack([self.birth_uv, self._undistort(new)])
        self.flow = np.vstack([self.flow, np.zeros((n, 2), np.float32)])

    # -- initialisation -------------------------------------------------------------------------

    def _clear_map(self) -> None:
        """An empty map: points, their flags and ORB descriptors (map_search), keyframes."""
        self.xyz = np.zeros((0, 3))
        self.good = np.zeros(0, bool)
        self.desc = np.zeros((0, 32), np.uint8)  # ORB descriptor of each map point
        self.has_desc = np.zeros(0, bool)
        self.keyframes = []
        self.kf_first = 0

    def start_reference(self, i: int, img: np.ndarray) -> None:
        """Choose frame i as the reference of a new two-view initialisation."""
        self.state = TrackingState.INITIALISING
        self._clear_map()
        self.ref_frame = i
        self.pts = self._detect(img, np.zeros((0, 2), np.float32))
        n = self.pts.shape[0]
        self.ids = np.full(n, -1)
        self.birth_kf = np.zeros(n, np.int64)
        self.ref_uv = self._undistort(self.pts)
        self.birth_uv = self.ref_uv.copy()
        self.track_origin = np.arange(n)
        self.flow = np.zeros((n, 2), np.float32)
        self.velocity = None
        self.prev_pose = None
        self.init_history = []
        self.prev_img = img
        self.prev_time = float(self.times[i])
        self.flow_dt = 0.0

    def try_initialise(self, i: int, times_s: np.ndarray | dict[int, float]) -> bool:
        """Two-view initialisation between the reference frame and frame i."""
        o = self.o
        uv_ref = self.ref_uv[self.track_origin]
        uv = self._undistort(self.pts)
        if uv.shape[0] < o.init_min_points:
            return False
        if np.median(np.linalg.norm(uv - uv_ref, axis=1)) < o.init_min_flow_px:
            return False
        relative = _relative_pose(self.K, uv_ref, uv, o.essential_threshold_px, o.init_min_points)
        if relative is None:
            return False
        R, t, inlier = relative
        X, ok, _ = _triangulate(
            self.K,
            (np.eye(3), np.zeros(3)),
            (R, t),
            uv_ref,
            uv,
            o.init_min_parallax_deg,
            o.max_reprojection_px,
        )
        ok &= inlier
        if int(ok.sum()) < o.init_min_points:
            return False
        # Anchor: reference camera pose in the world and the scale of the new map.
        if self.prior is None:
            R0, t0, scale = np.eye(3), np.zeros(3), 1.0
            self.ground_heights, self.ground_ref = [], None  # a new, unrelated scale
        else:
            R0, c_last, t_last, velocity = self.prior
            c_ref = c_last + velocity * (times_s[self.ref_frame] - t_last)
            t0 = -R0 @ c_ref
            scale = float(np.linalg.norm(velocity)) * (times_s[i] - times_s[self.ref_frame])
        # camera-ref coordinates -> world: X_w = R0^T (s X_r - t0)
        X_w = (scale * X[ok] - t0) @ R0
        R1 = R @ R0
        t1 = scale * t + R @ t0  # x_1 = R (R0 X_w + t0) + s t
        n_new = X_w.shape[0]
        self.xyz = X_w
        self.good = np.ones(n_new, bool)
        self.desc = np.zeros((0, 32), np.uint8)
        self.has_desc = np.zeros(0, bool)
        self._add_descriptors(self.prev_img, self.pts[ok])
        ids = np.full(uv.shape[0], -1)
        ids[ok] = np.arange(n_new)
        self.ids = ids
        self.keyframes = [
            _Keyframe(self.ref_frame, R0, t0, np.arange(n_new), uv_ref[ok]),
            _Keyframe(i, R1, t1, np.arange(n_new), uv[ok]),
        ]
        self.birth_kf = np.zeros(uv.shape[0], np.int64)
        self.birth_uv = uv_ref.copy()
        self.state = TrackingState.TRACKING
        self.kf_tracked = n_new
        self.frames_since_kf = 0
        logger.info(
            "frame %d: initialised against frame %d with %d points (scale %.3g)",
            i,
            self.ref_frame,
            n_new,
            scale,
        )
        return True

    def locate_init_frames(self, poses: dict[int, tuple[np.ndarray, np.ndarray]]) -> dict[int, int]:
        """PnP for the frames tracked between the reference and the initial frame.

        Returns:
            frame -> PnP inliers, for the frames located.
        """
        origin_to_id = np.full(self.ref_uv.shape[0], -1)
        origin_to_id[self.track_origin] = self.ids
        located = {}
        for frame, origin, uv in self.init_history:
            ids = origin_to_id[origin]
            keep = ids >= 0
            pose = self._pnp(self.xyz[ids[keep]], uv[keep], None)
            if pose is not None:
                poses[frame] = pose[:2]
                located[frame] = int(pose[2].sum())
        self.init_history = []
        return located

    # -- tracking -------------------------------------------------------------------------------

    def _pnp(
        self,
        X: np.ndarray,
        uv: np.ndarray,
        guess: tuple[np.ndarray, np.ndarray] | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """PnP RANSAC + LM refine; returns (R, t, inlier mask) or None."""
        o = self.o
        if X.shape[0] < o.min_pnp_inliers:
            return None
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X,
            uv,
            self.K,
            None,
            iterationsCount=o.pnp_iterations,
            reprojectionError=o.pnp_threshold_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_AP3P,
        )
        if not ok or inliers is None or len(inliers) < o.min_pnp_inliers:
            return None
        inl = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], self.K, None, rvec, tvec)
        R = cv2.Rodrigues(rvec)[0]
        t = tvec.ravel()
        proj, z = _project(self.K, R, t, X)
        mask = (np.linalg.norm(proj - uv, axis=1) < o.pnp_threshold_px) & (z > 0)
        if int(mask.sum()) < o.min_pnp_inliers:
            return None
        return R, t, mask

    def track_frame(
        self, i: int, img: np.ndarray
    ) -> tuple[FrameStatus, int, int, tuple | None, np.ndarray | None]:
        """Track frame i against the map (KLT, then PnP); the keyframe, if one is due, waits.

        Returns:
            status, map tracks followed, PnP inliers, the PnP pose (R, t) or None, and the
            undistorted pixels (M, 2) of the kept tracks when the frame should become a keyframe
            (`_make_keyframe`), else None.
        """
        kept = self._track(img, i)
        self._keep(kept)
        is_map = self.ids >= 0
        n_tracked = int(is_map.sum())
        uv = self._undistort(self.pts)
        result = self._pnp(self.xyz[self.ids[is_map]], uv[is_map], self.prev_pose)
        if result is None:
            return FrameStatus.LOST, n_tracked, 0, None, None
        R, t, inl = result
        logger.debug("frame %d: PnP %d inliers of %d map tracks", i, int(inl.sum()), inl.size)
        drop = np.zeros(self.ids.shape[0], bool)
        drop[np.flatnonzero(is_map)[~inl]] = True
        self._keep(~drop)
        uv = uv[~drop]
        self.frames_since_kf += 1
        n_inl = int(inl.sum())
        self.prev_img = img
        keyframe_uv = uv if self._needs_keyframe(n_inl, uv, R) else None
        return FrameStatus.TRACKED, n_tracked, n_inl, (R, t), keyframe_uv

    def _needs_keyframe(self, n_inliers: int, uv: np.ndarray, R: np.ndarray) -> bool:
        o = self.o
        if n_inliers < o.keyframe_min_tracked:
            return True
        if n_inliers < o.keyframe_min_tracked_ratio * self.kf_tracked:
            return True
        if self.frames_since_kf >= o.keyframe_max_gap:
            return True
        last = self.n_keyframes - 1
        born_here = self.birth_kf == last
        if born_here.sum() >= 20:
            # rotation-compensated flow: where the birth pixel would be under the rotation alone
            H = self.K @ R @ self.keyframes[-1].R.T @ np.linalg.inv(self.K)
            rotated = np.c_[self.birth_uv[born_here], np.ones(int(born_here.sum()))] @ H.T
            rotated = rotated[:, :2] / rotated[:, 2:]
            flow = np.linalg.norm(uv[born_here] - rotated, axis=1)
            if np.median(flow) > o.keyframe_parallax_px:
                return True
        return False

    def _make_keyframe(
        self, i: int, img: np.ndarray, R: np.ndarray, t: np.ndarray, uv: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Make frame i (PnP pose (R, t), track pixels `uv`) a keyframe; returns its refined pose.

        The local mapping: triangulation, descriptors, map search, local bundle adjustment,
        camera-height hold and new candidates. It reads and writes the map and the tracks, so
        nothing else may touch this object while it runs (`OpenCVTracker` joins it first).
        """
        o = self.o
        kf_index = self.n_keyframes
        # 1. triangulate candidates against their birth keyframe
        cand = np.flatnonzero(self.ids < 0)
        cand = cand[self._wide_enough(cand, R, uv[cand])]
        X_all = np.zeros((cand.size, 3))
        ok_all = np.zeros(cand.size, bool)
        cos_all = np.ones(cand.size)
        for b in np.unique(self.birth_kf[cand]):
            group = self.birth_kf[cand] == b
            sel = cand[group]
            kf = self.keyframes[b - self.kf_first]
            X_all[group], ok_all[group], cos_all[group] = _triangulate(
                self.K,
                (kf.R, kf.t),
                (R, t),
                self.birth_uv[sel],
                uv[sel],
                o.min_parallax_deg,
                o.max_reprojection_px,
            )
        accept = _accept_triangulated(
            ok_all, cos_all, int((self.ids >= 0).sum()), o.wide_parallax_deg, o.thin_map_tracks
        )
        n_new = 0
        for b in np.unique(self.birth_kf[cand[accept]]):
            group = accept & (self.birth_kf[cand] == b)
            sel, X = cand[group], X_all[group]
            kf = self.keyframes[b - self.kf_first]
            new_ids = np.arange(self.xyz.shape[0], self.xyz.shape[0] + sel.size)
            self.xyz = np.vstack([self.xyz, X])
            self.good = np.concatenate([self.good, np.ones(sel.size, bool)])
            self.ids[sel] = new_ids
            kf.point_ids = np.concatenate([kf.point_ids, new_ids])
            kf.uv = np.vstack([kf.uv, self.birth_uv[sel]])
            n_new += sel.size
        # one ORB call for all new points (in id order: the groups were appended in turn)
        new_tracks = np.flatnonzero(self.ids >= self.desc.shape[0])
        new_tracks = new_tracks[np.argsort(self.ids[new_tracks])]
        self._add_descriptors(img, self.pts[new_tracks])
        is_map = self.ids >= 0
        self.keyframes.append(_Keyframe(i, R, t, self.ids[is_map].copy(), uv[is_map].copy()))
        corners = self.fast.detect(img)
        n_found = self._search_map(img, corners, R, t, kf_index) if o.map_search else 0
        # 2. local bundle adjustment
        if self.n_keyframes > o.ba_fixed:
            self._local_ba()
            kf = self.keyframes[-1]
            R, t = kf.R, kf.t
            bad = (self.ids >= 0) & ~self.good[np.maximum(self.ids, 0)]
            self._keep(~bad)
        if o.ground_scale:
            self._hold_ground_height(R, t)
        # 3. refill the grid with new candidates born at this keyframe
        self._add_candidates(img, kf_index, corners)
        self.frames_since_kf = 0
        self.kf_tracked = int((self.ids >= 0).sum())
        logger.debug(
            "frame %d: keyframe %d, %d new points, %d found again, %d map tracks, %d tracks",
            i,
            kf_index,
            n_new,
            n_found,
            self.kf_tracked,
            self.ids.shape[0],
        )
        return R, t

    def _hold_ground_height(self, R: np.ndarray, t: np.ndarray) -> None:
        """Rescale the map about the keyframe (R, t) so that its camera height stays constant.

        The height above the road (`ground_height` of the tracked map points) is measured at each
        keyframe; the median of the first `ground_window` measurements is the reference; after
        that, the map (points and keyframes) is scaled about the camera centre by
        reference / median of the last `ground_window` measurements, at most `ground_max_step`
        per keyframe, and the stored measurements with it. (The motion model is re-measured at
        the next frame; its one-frame lag only moves KLT's first guess.)
        """
        o = self.o
        self.ground_counts["keyframes"] += 1
        centre = -R.T @ t
        if self.ground_heights and np.linalg.norm(centre - self.ground_centre) < (
            _GROUND_MIN_TRAVEL * float(np.median(self.ground_heights))
        ):
            return  # standing (nearly) still: the same road points, no new measurement
        ids = self.ids[self.ids >= 0]
        ids = ids[self.good[ids]]
        height = ground_height(
            self.xyz[ids] @ R.T + t,
            self.ground_rng,
            min_points=o.ground_min_points,
            min_depression_deg=o.ground_min_depression_deg,
            max_tilt_deg=o.ground_max_tilt_deg,
            max_lateral_ratio=o.ground_max_lateral_ratio,
            inlier_ratio=o.ground_inlier_ratio,
        )
        if height is None:
            return
        self.ground_centre = centre
        self.ground_counts["measured"] += 1
        self.ground_heights = [*self.ground_heights[-(o.ground_window - 1) :], height]
        if len(self.ground_heights) < o.ground_window:
            return
        if self.ground_ref is None:
            self.ground_ref = float(np.median(self.ground_heights))
            return
        ratio = self.ground_ref / float(np.median(self.ground_heights))
        c = float(np.clip(ratio, 1.0 - o.ground_max_step, 1.0 + o.ground_max_step))
        self.xyz = centre + c * (self.xyz - centre)
        for kf in self.keyframes:
            kf.t = -kf.R @ (centre + c * (-kf.R.T @ kf.t - centre))
        self.ground_heights = [c * h for h in self.ground_heights]
        self.ground_counts["rescaled"] += 1
        logger.debug(
            "ground height %.4g (reference %.4g): map scaled by %.4f", height, self.ground_ref, c
        )

    def _add_descriptors(self, img: np.ndarray, xy: np.ndarray) -> None:
        """Append the ORB descriptors at raw pixels `xy` (M, 2) of `img` for M new map points."""
        n = xy.shape[0]
        desc = np.zeros((n, 32), np.uint8)
        has = np.zeros(n, bool)
        if self.o.map_search and n:
            d, ok = _orb_describe(self.orb, img, xy)
            desc[ok], has[ok] = d, True
        self.desc = np.vstack([self.desc, desc])
        self.has_desc = np.concatenate([self.has_desc, has])

    def _search_map(
        self,
        img: np.ndarray,
        corners: tuple[cv2.KeyPoint, ...],
        R: np.ndarray,
        t: np.ndarray,
        kf_index: int,
    ) -> int:
        """Find untracked map points of the window again in keyframe `kf_index` (`map_search`).

        Returns:
            the number of map points found again; each becomes a track and an observation of the
            new keyframe.
        """
        if not corners:
            return 0
        visible = self._visible_untracked(img.shape, R, t)
        if visible is None:
            return 0
        local, proj = visible
        xy = cv2.KeyPoint_convert(corners).reshape(-1, 2)
        xy_u = self._undistort(xy)
        pairs = self._free_corners_near(proj, xy_u)
        if pairs is None:
            return 0
        matched = self._match_descriptors(img, local, xy, *pairs)
        if matched is None:
            return 0
        pts_sel, corner_sel = matched
        found = local[pts_sel]
        n = found.size
        self.pts = np.vstack([self.pts, xy[corner_sel]]).astype(np.float32)
        self.ids = np.concatenate([self.ids, found])
        self.birth_kf = np.concatenate([self.birth_kf, np.full(n, kf_index)])
        self.birth_uv = np.vstack([self.birth_uv, xy_u[corner_sel]])
        self.flow = np.vstack([self.flow, np.zeros((n, 2), np.float32)])
        kf = self.keyframes[kf_index - self.kf_first]
        kf.point_ids = np.concatenate([kf.point_ids, found])
        kf.uv = np.vstack([kf.uv, xy_u[corner_sel]])
        return n

    def _visible_untracked(
        self, shape: tuple[int, ...], R: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Map points of the window not tracked, with a descriptor, projecting inside the image.

        Returns their ids (L,) and undistorted pixels (L, 2) at pose (R, t), or None if none.
        """
        window = self.keyframes[-self.o.ba_window :]
        local = np.unique(np.concatenate([kf.point_ids for kf in window]))
        tracked = np.zeros(self.xyz.shape[0], bool)
        tracked[self.ids[self.ids >= 0]] = True
        local = local[self.good[local] & self.has_desc[local] & ~tracked[local]]
        if local.size == 0:
            return None
        h, w = shape
        proj, z = _project(self.K, R, t, self.xyz[local])
        border = _ORB_PATCH_PX // 2 + 1
        inside = (
            (z > 0)
            & (proj[:, 0] >= border)
            & (proj[:, 0] < w - border)
            & (proj[:, 1] >= border)
            & (proj[:, 1] < h - border)
        )
        local, proj = local[inside], proj[inside]
        if local.size == 0:
            return None
        return local, proj

    def _free_corners_near(
        self, proj: np.ndarray, xy_u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(projection, corner) index pairs: corners within `map_search_radius_px` of a projection.

        At most `_SEARCH_K` corners per projection; a corner within 3 px of an existing track
        is that track and is left out. None if no pair is left.
        """
        dist_px, nearest = cKDTree(xy_u).query(
            proj, k=_SEARCH_K, distance_upper_bound=self.o.map_search_radius_px
        )
        hit = np.isfinite(dist_px)
        pair_pt = np.broadcast_to(np.arange(proj.shape[0])[:, None], hit.shape)[hit]
        pair_corner = nearest[hit]
        if pair_pt.size == 0:
            return None
        if self.pts.shape[0]:
            near, _ = cKDTree(self._undistort(self.pts)).query(
                xy_u[pair_corner], distance_upper_bound=3.0
            )
            free = ~np.isfinite(near)
            pair_pt, pair_corner = pair_pt[free], pair_corner[free]
            if pair_pt.size == 0:
                return None
        return pair_pt, pair_corner

    def _match_descriptors(
        self,
        img: np.ndarray,
        local: np.ndarray,
        xy: np.ndarray,
        pair_pt: np.ndarray,
        pair_corner: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """One corner per map point by ORB distance: ratio test, then one map point per corner.

        Returns the matched indices into `local` and into the corners `xy` (raw pixels), or
        None if nothing matches.
        """
        o = self.o
        used = np.unique(pair_corner)
        desc, ok = _orb_describe(self.orb, img, xy[used])
        lookup = np.full(xy.shape[0], -1)
        lookup[used[ok]] = np.arange(int(ok.sum()))
        slot = lookup[pair_corner]
        keep = slot >= 0
        pair_pt, pair_corner, slot = pair_pt[keep], pair_corner[keep], slot[keep]
        if pair_pt.size == 0:
            return None
        dist = _hamming(self.desc[local[pair_pt]], desc[slot])
        # best and second best corner per map point
        order = np.lexsort((dist, pair_pt))
        pair_pt, pair_corner, dist = pair_pt[order], pair_corner[order], dist[order]
        first = np.flatnonzero(np.r_[True, pair_pt[1:] != pair_pt[:-1]])
        best = dist[first]
        has_second = np.r_[first[1:], pair_pt.size] - first > 1
        second = np.where(has_second, dist[np.minimum(first + 1, pair_pt.size - 1)], 256)
        accept = (best <= o.map_search_max_hamming) & (best < o.map_search_ratio * second)
        pts_sel, corner_sel, best = pair_pt[first][accept], pair_corner[first][accept], best[accept]
        if pts_sel.size == 0:
            return None
        # a corner claimed by two map points goes to the closer descriptor
        order = np.lexsort((best, corner_sel))
        pts_sel, corner_sel = pts_sel[order], corner_sel[order]
        unique_corner = np.r_[True, corner_sel[1:] != corner_sel[:-1]]
        pts_sel, corner_sel = pts_sel[unique_corner], corner_sel[unique_corner]
        if pts_sel.size == 0:
            return None
        return pts_sel, corner_sel

    def _wide_enough(self, cand: np.ndarray, R: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Mask of the candidates whose two viewing rays may meet at `min_parallax_deg`.

        The angle between the ray of the birth pixel (birth keyframe) and the ray of the current
        pixel (rotation R) is the parallax of the triangulated point when the rays meet; a
        candidate 10 % below the threshold is kept for the exact test of `_triangulate`. On a
        highway most far candidates wait for a wider baseline at every keyframe; this one
        vectorised test spares their triangulation.
        """
        if cand.size == 0:
            return np.zeros(0, bool)
        Kinv = np.linalg.inv(self.K)
        R_birth = np.stack([kf.R for kf in self.keyframes])[self.birth_kf[cand] - self.kf_first]
        ray_birth = np.c_[self.birth_uv[cand], np.ones(cand.size)] @ Kinv.T
        ray_birth = np.einsum("mji,mj->mi", R_birth, ray_birth)  # world frame: R^T ray
        ray_now = (np.c_[uv, np.ones(cand.size)] @ Kinv.T) @ R
        cos = np.einsum("ij,ij->i", ray_birth, ray_now) / (
            np.linalg.norm(ray_birth, axis=1) * np.linalg.norm(ray_now, axis=1)
        )
        return cos < np.cos(np.deg2rad(0.9 * self.o.min_parallax_deg))

    def _local_ba(self) -> None:
        o = self.o
        window = self.keyframes[-o.ba_window :]
        cam_idx = np.concatenate([np.full(kf.point_ids.size, c) for c, kf in enumerate(window)])
        pids = np.concatenate([kf.point_ids for kf in window])
        uv = np.vstack([kf.uv for kf in window])
        alive = self.good[pids]
        cam_idx, pids, uv = cam_idx[alive], pids[alive], uv[alive]
        unique, inverse, counts = np.unique(pids, return_inverse=True, return_counts=True)
        multi = counts[inverse] >= 2
        cam_idx, pids, uv = cam_idx[multi], pids[multi], uv[multi]
        unique, pt_idx = np.unique(pids, return_inverse=True)
        if unique.size < 10:
            return
        rvecs = np.array([_to_rvec(kf.R) for kf in window])
        tvecs = np.array([kf.t for kf in window])
        rvecs, tvecs, X = bundle_adjust(
            self.K,
            rvecs,
            tvecs,
            self.xyz[unique],
            cam_idx,
            pt_idx,
            uv,
            n_fixed=o.ba_fixed,
            huber_px=o.ba_huber_px,
            max_iterations=o.ba_iterations,
        )
        Rs = _rodrigues(rvecs)
        for c, kf in enumerate(window):
            kf.R, kf.t = Rs[c], tvecs[c]
        self.xyz[unique] = X
        # cull points that still reproject badly in any window keyframe, or lie behind one
        Xc = np.einsum("mij,mj->mi", Rs[cam_idx], X[pt_idx]) + tvecs[cam_idx]
        z = Xc[:, 2]
        proj = Xc[:, :2] / np.maximum(z, 1e-9)[:, None] * [self.K[0, 0], self.K[1, 1]]
        err = np.linalg.norm(proj + self.K[:2, 2] - uv, axis=1)
        bad_obs = (err > 2.0 * o.max_reprojection_px) | (z <= 0)
        culled = unique[np.unique(pt_idx[bad_obs])]
        self.good[culled] = False
        logger.debug(
            "bundle adjustment: %d keyframes, %d points, %d observations, %d points culled",
            len(window),
            unique.size,
            uv.shape[0],
            culled.size,
        )


def _frame_problem(
    img: np.ndarray, prev: np.ndarray | None, o: OpenCVOptions
) -> FrameStatus | None:
    small = img[::4, ::4]
    if float(small.std()) < o.min_texture_std:
        return FrameStatus.BLANK
    if prev is not None and float(cv2.absdiff(small, prev[::4, ::4]).mean()) < o.duplicate_max_diff:
        return FrameStatus.DUPLICATE
    return None


@dataclass(frozen=True)
class FrameResult:
    """What the front end learnt from one frame (`OpenCVTracker.process`).

    Attributes:
        index: the frame's index (0, 1, ... in the order processed).
        status: the frame's outcome; its pose is measured for TRACKED and INITIALISED.
        pose: (R, t) world-to-camera of this frame, or None (not tracked).
        located: earlier frames given a pose only now: on initialising, the frames between the
            reference and this one (PnP against the new map), and the reference itself for the
            first map: frame -> (R, t). With deferred mapping it also holds the previous
            frame's refined pose when that frame became a keyframe (``is_provisional`` there):
            a revision of a pose already given.
        n_tracked: map tracks (or initialisation tracks) followed into this frame.
        n_inliers: pose inliers of this frame and of the `located` ones: frame -> count.
        new_keyframe: whether this frame became a keyframe.
        is_provisional: whether `pose` is the frame's PnP pose, its keyframe mapping (which
            refines it by bundle adjustment) still running: the refined pose comes in the next
            result's `located` (or from `OpenCVTracker.flush`).
    """

    index: int
    status: FrameStatus
    pose: tuple[np.ndarray, np.ndarray] | None
    located: dict[int, tuple[np.ndarray, np.ndarray]]
    n_tracked: int
    n_inliers: dict[int, int]
    new_keyframe: bool = False
    is_provisional: bool = False

    @property
    def is_tracked(self) -> bool:
        """Whether this frame has a measured pose."""
        return self.pose is not None


_RECENT_POSES = 6
"""Tracked poses kept by `OpenCVTracker`: the motion prior of a re-initialisation reads them."""


Mapping = Literal["deferred", "inline"]
"""Where a keyframe's local mapping runs: after the frame's pose is returned, in a worker thread
(``"deferred"``), or before it (``"inline"``). Both give the same poses, bit for bit."""

MAPPINGS: tuple[Mapping, ...] = ("deferred", "inline")


class MappingError(ReconstructionError):
    """A keyframe's local mapping failed in the worker thread (raised in the caller's thread)."""


class OpenCVTracker:
    """The OpenCV front end one frame at a time: `process(image, time)` for each frame in order.

    `run_opencv` (a whole recording) and `vo.odometer.Odometer` (frames as they arrive) both
    drive this object, so a replay gives the batch run's poses. It holds only what later frames
    can use: the map of the bundle-adjustment window (`_FrontEnd.retire`) and the last tracked
    poses, so its memory does not grow with the drive. It does not set OpenCV's thread count or
    RNG seed (process-wide settings): its user does, once, before the first frame.

    Tracking and local mapping (ORB-SLAM's split, kept deterministic). A frame's pose is known
    once KLT and PnP are done; when the frame becomes a keyframe, the local mapping
    (triangulation, map search, local bundle adjustment, camera-height hold, new candidates)
    refines that pose and the map. With ``mapping="deferred"`` `process` returns the PnP pose
    at once, flagged ``is_provisional``, and the mapping runs in a worker thread while the
    caller waits for the next image (started at once, or by `start_mapping` once the caller has
    done its own work for the frame: Python runs one thread at a time, so the worker would slow
    that work down); the next `process` (or `skip`, `flush`) joins it before anything else, and
    its result carries the refined pose in ``located``. The state changes happen in the
    synchronous order, so every pose (the refined ones included) is bit for bit the one of
    ``mapping="inline"``, which maps before returning. An exception in the worker is raised, as
    :class:`MappingError` naming the frame, by the call that joins it; the tracker is then
    unusable. `close` joins the worker and stops it.

    Args:
        K: (3, 3) camera matrix, pixels.
        distortion: OpenCV distortion coefficients (zeros: none).
        options: the front-end settings.
        retire: retire old keyframes and map points (False only to test that it changes nothing).
        mapping: where a keyframe's local mapping runs (`Mapping`).

    Raises:
        ValueError: on an unknown `mapping`.
    """

    def __init__(
        self,
        K: np.ndarray,
        distortion: np.ndarray,
        options: OpenCVOptions,
        *,
        retire: bool = True,
        mapping: Mapping = "deferred",
    ) -> None:
        if mapping not in MAPPINGS:
            raise ValueError(f"mapping: one of {MAPPINGS}, got {mapping!r}")
        self.times: dict[int, float] = {}
        self.fe = _FrontEnd(
            options, np.asarray(K, np.float64), np.asarray(distortion, np.float64), self.times
        )
        self.poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.retire = retire
        self.mapping = mapping
        self.n_frames = 0
        self._worker: ThreadPoolExecutor | None = None
        # the deferred keyframe: its job, and its future once started in the worker
        self._pending: tuple[_KeyframeJob, Future[tuple[np.ndarray, np.ndarray]] | None] | None
        self._pending = None
        self._failure: MappingError | None = None

    def process(self, img: np.ndarray, time_s: float, *, start_mapping: bool = True) -> FrameResult:
        """Process the next frame (gray uint8, (H, W)) taken at `time_s` seconds.

        Args:
            img: the image.
            time_s: its time, s.
            start_mapping: start a deferred keyframe mapping in the worker at once; False leaves
                it to `start_mapping` (a caller with more to do for this frame first, which then
                does not share the interpreter with the worker) or to the next call.

        Raises:
            MappingError: if the previous keyframe's deferred mapping failed.
        """
        revised = self.flush()
        fe, i = self.fe, self.n_frames
        self.times[i] = float(time_s)
        before = set(self.poses)
        n_tracked: dict[int, int] = {}
        n_inliers: dict[int, int] = {}
        status, job = _step(fe, i, img, self.times, self.poses, n_tracked, n_inliers)
        self.n_frames += 1
        is_provisional = job is not None and self.mapping == "deferred"
        if job is not None:
            if is_provisional:
                self._pending = (job, None)
                if start_mapping:
                    self.start_mapping()
            else:
                self.poses[i] = _map_keyframe(fe, job, retire=self.retire)
        pose = self.poses.get(i)
        located = {f: self.poses[f] for f in self.poses if f != i and f not in before}
        located.update(revised)
        self._forget(i)
        return FrameResult(
            i,
            status,
            pose,
            located,
            n_tracked.get(i, 0),
            n_inliers,
            new_keyframe=job is not None,
            is_provisional=is_provisional,
        )

    def skip(self, time_s: float) -> FrameResult:
        """Count the next frame as not processed (DROPPED), as a blank frame is skipped.

        Its result carries the previous keyframe's refined pose, if that was pending.
        """
        revised = self.flush()
        i = self.n_frames
        self.times[i] = float(time_s)
        self.n_frames += 1
        self._forget(i)
        return FrameResult(i, FrameStatus.DROPPED, None, revised, 0, {})

    def start_mapping(self) -> None:
        """Start the pending keyframe mapping in the worker thread (no-op if none or started)."""
        if self._pending is None or self._pending[1] is not None:
            return
        job = self._pending[0]
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="vo-mapping")
        self._pending = (job, self._worker.submit(_map_keyframe, self.fe, job, retire=self.retire))

    def flush(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Finish the pending keyframe mapping, if any; returns {frame: refined (R, t)} or {}.

        Waits for the worker, or maps here if the mapping was not started.

        Raises:
            MappingError: if the mapping failed (then and at every later call).
        """
        if self._failure is not None:
            raise self._failure
        if self._pending is None:
            return {}
        job, future = self._pending
        self._pending = None
        try:
            if future is None:
                pose = _map_keyframe(self.fe, job, retire=self.retire)
            else:
                pose = future.result()
        except Exception as exc:
            where = "in the worker thread" if future is not None else "(not started)"
            self._failure = MappingError(
                f"frame {job.frame}: the keyframe's local mapping failed {where}: "
                f"{type(exc).__name__}: {exc}"
            )
            raise self._failure from exc
        self.poses[job.frame] = pose
        return {job.frame: pose}

    def close(self) -> None:
        """Join the pending mapping (its error, if any, is raised) and stop the worker thread."""
        try:
            if self._failure is None:
                self.flush()
        finally:
            if self._worker is not None:
                self._worker.shutdown(wait=True)
                self._worker = None

    def _forget(self, i: int) -> None:
        """Keep the last tracked poses and the times of the frames that later steps read."""
        if len(self.poses) > _RECENT_POSES:
            for f in sorted(self.poses)[:-_RECENT_POSES]:
                del self.poses[f]
        oldest = min([i, *self.poses])
        if self.fe.state is TrackingState.INITIALISING:
            oldest = min(oldest, self.fe.ref_frame)
        for f in [f for f in self.times if f < oldest]:
            del self.times[f]


def run_opencv(
    seq: Sequence, options: OpenCVOptions, *, mapping: Mapping = "inline"
) -> VoTrajectory:
    """Reconstruct `seq` with the OpenCV front end (see the module docstring for the pipeline).

    Args:
        seq: the sequence; only `len(seq)`, `seq.frame(i)`, `seq.times_s` and `seq.intrinsics`
            are read.
        options: the front-end settings.
        mapping: where keyframe mapping runs (`OpenCVTracker`); the trajectory is the same.
            A batch run feeds the next frame at once, so the worker thread buys it nothing.

    Returns:
        Per-frame camera-to-world poses in the map's arbitrary scale, the world being the first
        tracked camera; ``is_valid`` False for frames that were skipped or lost.

    Raises:
        ReconstructionError: when no frame of the sequence could be tracked.

    Example:
        >>> from vo import open_sequence  # doctest: +SKIP
        >>> traj = run_opencv(open_sequence("kitti00"), OpenCVOptions())  # doctest: +SKIP
    """
    n = len(seq)
    times_s = np.asarray(seq.times_s, dtype=np.float64)
    if times_s.shape != (n,):
        raise ValueError(f"seq.times_s: expected shape ({n},), got {times_s.shape}")
    intr = seq.intrinsics
    K = np.asarray(intr.K, dtype=np.float64)
    dist = np.asarray(getattr(intr, "distortion", (0.0,) * 5), dtype=np.float64)
    tracker = OpenCVTracker(K, dist, options, mapping=mapping)
    with _thread_budget(options):
        started = time.perf_counter()
        try:
            poses, n_tracked, n_inliers = _track_all(seq, tracker, times_s, options)
            poses.update(tracker.flush())  # the last keyframe's refined pose
        finally:
            tracker.close()
    if not poses:
        raise ReconstructionError(
            f"opencv front end: no frame of {getattr(seq, 'name', 'the sequence')} could be tracked"
        )
    is_valid = np.zeros(n, bool)
    T = np.tile(np.eye(4), (n, 1, 1))
    for i, (R, t) in poses.items():
        is_valid[i] = True
        T[i] = _invert(R, t)
    T = bridge_invalid_poses(times_s, T, is_valid)
    _log_run(tracker.fe, options, is_valid, time.perf_counter() - started)
    return VoTrajectory(
        times_s=times_s.copy(),
        T_world_cam=T,
        is_valid=is_valid,
        n_tracked=n_tracked,
        n_inliers=n_inliers,
        backend="opencv",
    )


@contextmanager
def _thread_budget(options: OpenCVOptions) -> Iterator[None]:
    """OpenCV's threads and RNG seed, and numpy's BLAS threads, set for one run, then restored.

    The BLAS behind numpy (bundle adjustment) gets the same budget: its small products gain
    nothing from threads, and idle OpenBLAS threads spin on a shared machine.
    """
    old_threads = cv2.getNumThreads()
    cv2.setNumThreads(options.num_threads)
    cv2.setRNGSeed(options.seed)
    blas_limit = threadpool_limits(limits=options.num_threads)
    try:
        yield
    finally:
        cv2.setNumThreads(old_threads)
        blas_limit.restore_original_limits()


def _track_all(
    seq: Sequence, tracker: OpenCVTracker, times_s: np.ndarray, options: OpenCVOptions
) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
    """Every frame through `tracker` in order (the next one read ahead when `prefetch`).

    Returns the world-to-camera poses of the tracked frames, and the tracks followed into and
    pose inliers of each frame, (N,) each.
    """
    n = len(seq)
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    n_tracked = np.zeros(n, np.int64)
    n_inliers = np.zeros(n, np.int64)
    last_status: FrameStatus | None = None
    executor = ThreadPoolExecutor(max_workers=1) if options.prefetch else None
    try:
        pending = executor.submit(seq.frame, 0) if executor and n else None
        for i in tqdm(
            range(n),
            desc=f"opencv vo {getattr(seq, 'name', '')}",
            disable=not options.show_progress,
            unit="frame",
        ):
            if executor is not None:
                img = pending.result()
                if i + 1 < n:
                    pending = executor.submit(seq.frame, i + 1)
            else:
                img = seq.frame(i)
            result = tracker.process(img, float(times_s[i]))
            if result.pose is not None:
                poses[i] = result.pose
            poses.update(result.located)
            n_tracked[i] = result.n_tracked
            for frame, count in result.n_inliers.items():
                n_inliers[frame] = count
            if result.status != last_status:
                lost_or_found = result.status in (FrameStatus.LOST, FrameStatus.INITIALISED)
                level = logging.INFO if lost_or_found else logging.DEBUG
                logger.log(level, "frame %d: %s", i, result.status.value)
                last_status = result.status
    finally:
        if executor is not None:
            executor.shutdown(wait=True)
    return poses, n_tracked, n_inliers


def _log_run(fe: _FrontEnd, options: OpenCVOptions, is_valid: np.ndarray, elapsed_s: float) -> None:
    """Log the run's summary: frames tracked, keyframes, speed, camera-height holds."""
    n = is_valid.shape[0]
    logger.info(
        "opencv front end: %d/%d frames tracked, %d keyframes, %.1f fps",
        int(is_valid.sum()),
        n,
        fe.n_keyframes,
        n / max(elapsed_s, 1e-9),
    )
    if options.ground_scale:
        counts = fe.ground_counts
        logger.info(
            "opencv front end: camera height measured at %d of %d keyframes, map rescaled at %d%s",
            counts["measured"],
            counts["keyframes"],
            counts["rescaled"],
            ""
            if fe.ground_ref is not None
            else " (too few heights for a reference: scale not held)",
        )


def _step(
    fe: _FrontEnd,
    i: int,
    img: np.ndarray,
    times_s: np.ndarray | dict[int, float],
    poses: dict[int, tuple[np.ndarray, np.ndarray]],
    n_tracked: np.ndarray | dict[int, int],
    n_inliers: np.ndarray | dict[int, int],
) -> tuple[FrameStatus, _KeyframeJob | None]:
    """Process frame i; records its pose in `poses` when it is tracked (and located ones).

    Returns the frame's status and, when it is to become a keyframe, the mapping job: its
    PnP pose is in `poses` and the motion model waits for `_map_keyframe`.
    """
    problem = _frame_problem(img, fe.prev_img, fe.o)
    if problem is not None:
        return problem, None
    if fe.state is TrackingState.NO_REFERENCE:
        fe.start_reference(i, img)
        return FrameStatus.WAITING, None
    if fe.state is TrackingState.INITIALISING:
        kept = fe._track(img, i)
        fe._keep(kept)
        fe.prev_img = img
        n_tracked[i] = fe.pts.shape[0]
        if fe.try_initialise(i, times_s):
            kf0, kf1 = fe.keyframes
            if fe.prior is None:  # after a loss the reference pose is extrapolated, not measured
                poses[kf0.frame] = (kf0.R, kf0.t)
            poses[kf1.frame] = (kf1.R, kf1.t)
            for frame, inliers in fe.locate_init_frames(poses).items():
                n_inliers[frame] = inliers
            fe.prev_pose = (kf1.R, kf1.t)
            fe._add_candidates(img, 1)
            n_inliers[i] = len(kf1.point_ids)
            return FrameStatus.INITIALISED, None
        too_few = fe.pts.shape[0] < 2 * fe.o.init_min_points
        if too_few or i - fe.ref_frame >= fe.o.init_max_frames:
            fe.start_reference(i, img)
        else:
            fe.init_history.append((i, fe.track_origin.copy(), fe._undistort(fe.pts)))
        return FrameStatus.WAITING, None
    status, tracked, inliers, pose, keyframe_uv = fe.track_frame(i, img)
    n_tracked[i] = tracked
    n_inliers[i] = inliers
    if pose is None:
        _prepare_reinit(fe, i, times_s, poses)
        fe.start_reference(i, img)
        return status, None
    poses[i] = pose
    if keyframe_uv is not None:
        return status, _KeyframeJob(i, img, pose[0], pose[1], keyframe_uv)
    _set_motion(fe, pose)
    return status, None


@dataclass(frozen=True)
class _KeyframeJob:
    """A frame that becomes a keyframe: its image, PnP pose (world-to-camera) and track pixels."""

    frame: int
    img: np.ndarray
    R: np.ndarray
    t: np.ndarray
    uv: np.ndarray  # (M, 2) undistorted pixels of the tracks kept by PnP


def _map_keyframe(
    fe: _FrontEnd, job: _KeyframeJob, *, retire: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The local mapping of `job`, then the motion model of its refined pose (and retirement).

    This is what the synchronous front end does after PnP on a keyframe, in the same order;
    `OpenCVTracker` runs it inline or in its worker thread. Returns the refined (R, t).
    """
    pose = fe._make_keyframe(job.frame, job.img, job.R, job.t, job.uv)
    _set_motion(fe, pose)
    if retire:
        fe.retire()
    return pose


def _set_motion(fe: _FrontEnd, pose: tuple[np.ndarray, np.ndarray]) -> None:
    """Frame's final pose (R, t) -> the constant-velocity model and the previous pose."""
    if fe.prev_pose is not None:
        R_rel = pose[0] @ fe.prev_pose[0].T
        fe.velocity = (_to_rvec(R_rel), pose[1] - R_rel @ fe.prev_pose[1], fe.flow_dt)
    fe.prev_pose = pose


def _prepare_reinit(
    fe: _FrontEnd,
    i: int,
    times_s: np.ndarray | dict[int, float],
    poses: dict[int, tuple[np.ndarray, np.ndarray]],
) -> None:
    """Motion prior of the next map: last tracked pose and velocity over the last tracked frames."""
    tracked = sorted(f for f in poses if f < i)
    if len(tracked) < 2:
        fe.prior = None
        return
    a, b = tracked[-min(len(tracked), 6)], tracked[-1]
    Ra, ta = poses[a]
    Rb, tb = poses[b]
    ca, cb = -Ra.T @ ta, -Rb.T @ tb
    velocity = (cb - ca) / max(times_s[b] - times_s[a], 1e-9)  # world units / s
    fe.prior = (Rb, cb, float(times_s[b]), velocity)
    logger.info(
        "frame %d: tracking lost; the next map is anchored by constant velocity (speed %.3g / s)",
        i,
        float(np.linalg.norm(velocity)),
    )
