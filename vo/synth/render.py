"""A fast renderer of textured planar quads (OpenCV warps + an exact per-pixel z-buffer).

A scene is a bank of textures and a list of planar quads (parallelograms), each showing a
rectangle of one texture. `render_frame` draws the scene for a pinhole camera: every quad is
culled against the view frustum, clipped against the near plane, mapped with the exact
plane-to-image homography ``H = K [R e_u | R e_v | R o + t]`` by ``cv2.warpPerspective`` on the
quad's image bounding box only (not at all when none of its pixels passes the z-test), at the
mip level that matches its projected texel size, and composited through a z-buffer. The
inverse depth of a plane is affine in the pixel coordinates, ``1/z = a u + b v + c``, so the
z-buffer is exact (no painter's-order artefacts, intersecting quads are right).

Frames: world coordinates are any right-handed metric frame; the camera is OpenCV's (x right,
y down, z forward) and poses are camera-to-world ``T_world_cam`` (4, 4). Images are 8-bit gray.

Moving objects: a quad added with ``group=g > 0`` is given in the local frame of object ``g``;
`render_frame` places it with ``object_poses[g]`` (T_world_obj, 4x4) and skips the groups that are
absent from that mapping.

Example (an indoor room for a low robot camera; H8 builds on this):
    >>> import numpy as np
    >>> from vo.synth.render import QuadScene, SimpleIntrinsics, render_frame, noise_texture
    >>> scene = QuadScene()
    >>> wall = scene.add_texture(noise_texture(256, 256, seed=1))
    >>> _ = scene.add_quad((-2, 3, 2), (2, 3, 2), (-2, 3, 0), wall)  # a wall 3 m north (ENU)
    >>> T = np.eye(4); T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]; T[2, 3] = 0.2  # looks north
    >>> img = render_frame(scene, T, SimpleIntrinsics(320, 320, 320, 240, 640, 480))
    >>> img.shape, img.dtype
    ((480, 640), dtype('uint8'))
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from vo.errors import VoError

__all__ = [
    "IntrinsicsLike",
    "QuadScene",
    "SceneError",
    "SimpleIntrinsics",
    "noise_texture",
    "render_frame",
    "sky_gradient",
]

_SUBPIXEL_BITS = 4
_SUBPIXEL = float(1 << _SUBPIXEL_BITS)


class SceneError(VoError, ValueError):
    """A scene or render argument that cannot be used; the message names the argument."""


class IntrinsicsLike(Protocol):
    """Anything with pinhole intrinsics (``vo.datasets.Intrinsics`` fits)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class SimpleIntrinsics:
    """Pinhole intrinsics in pixels (no distortion): a stand-in for ``vo.datasets.Intrinsics``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


def _to_gray_alpha(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise SceneError(f"texture must be uint8, got dtype {img.dtype}")
    if img.ndim == 2:
        return np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[2] == 2:
        return np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        gray = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
        return np.ascontiguousarray(np.dstack([gray, img[:, :, 3]]))
    raise SceneError(
        f"texture must have shape (H, W), (H, W, 2) gray+alpha, (H, W, 3) BGR or (H, W, 4) BGRA; "
        f"got {img.shape}"
    )


def _pyramid(image: np.ndarray, min_size: int = 4) -> list[np.ndarray]:
    levels = [image]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


@dataclass(frozen=True)
class _QuadArrays:
    origin: np.ndarray  # (Q, 3) world point of texel coordinate (0, 0) of the texture
    axis_u: np.ndarray  # (Q, 3) world vector per texel along texture columns
    axis_v: np.ndarray  # (Q, 3) world vector per texel along texture rows
    rect: np.ndarray  # (Q, 4) u0, v0, u1, v1 texel rectangle shown by the quad
    texture: np.ndarray  # (Q,) int texture index
    group: np.ndarray  # (Q,) int, 0 = static world, g > 0 = object g's local frame
    cell: np.ndarray  # (Q,) int visibility cell, -1 = always a candidate
    texel_m: np.ndarray  # (Q,) metres per texel (geometric mean of both axes)
    n_levels: np.ndarray  # (T,) int, mip levels of each texture
    groups: tuple[int, ...]


class QuadScene:
    """A bank of textures and a list of textured planar quads.

    Quads are parallelograms given by three corners: the world points where the top-left,
    top-right and bottom-left corners of a texel rectangle of one texture appear. Quads are
    double-sided. Textures are 8-bit gray, optionally with an alpha channel (pixels with
    alpha < 128 are transparent: trees, fences, signs).
    """

    def __init__(self) -> None:
        self._textures: list[list[np.ndarray]] = []
        self._origin: list[np.ndarray] = []
        self._axis_u: list[np.ndarray] = []
        self._axis_v: list[np.ndarray] = []
        self._rect: list[tuple[float, float, float, float]] = []
        self._texture: list[int] = []
        self._group: list[int] = []
        self._cell: list[int] = []
        self._arrays: _QuadArrays | None = None

    def __len__(self) -> int:
        return len(self._texture)

    @property
    def n_textures(self) -> int:
        """Number of textures in the bank."""
        return len(self._textures)

    def texture_size(self, texture: int) -> tuple[int, int]:
        """(width, height) in texels of a texture's finest level."""
        h, w = self._textures[texture][0].shape[:2]
        return w, h

    def add_texture(self, image: np.ndarray) -> int:
        """Add a texture; returns its index.

        Args:
            image: uint8 (H, W) gray, (H, W, 2) gray+alpha, (H, W, 3) BGR or (H, W, 4) BGRA.

        Returns:
            The texture index to pass to `add_quad`.

        Raises:
            SceneError: if the image has another dtype or shape.
        """
        img = _to_gray_alpha(image)
        if min(img.shape[:2]) < 1:
            raise SceneError(f"texture must not be empty, got shape {img.shape}")
        self._textures.append(_pyramid(img))
        self._arrays = None
        return len(self._textures) - 1

    def add_quad(
        self,
        top_left: Sequence[float] | np.ndarray,
        top_right: Sequence[float] | np.ndarray,
        bottom_left: Sequence[float] | np.ndarray,
        texture: int,
        *,
        texel_rect: tuple[float, float, float, float] | None = None,
        group: int = 0,
        cell: int = -1,
    ) -> int:
        """Add a textured parallelogram; returns its index.

        Args:
            top_left: (3,) metres: where the top-left corner of the texel rectangle lies.
            top_right: (3,) metres: its top-right corner.
            bottom_left: (3,) metres: its bottom-left corner (the fourth corner is implied).
            texture: Index from `add_texture`.
            texel_rect: (u0, v0, width, height) in texels of the texture's finest level; the
                whole texture if None. Rectangles beyond the texture repeat its border texels.
            group: 0 for the static world; g > 0 puts the corners in object g's local frame
                (placed per frame by ``render_frame(..., object_poses={g: T_world_obj})``).
            cell: visibility cell (>= 0) of a static quad, or -1 (always a candidate); see
                ``render_frame(..., visible_cells=...)``.

        Returns:
            The quad index.

        Raises:
            SceneError: on an unknown texture, a degenerate quad or a negative group.
        """
        if not 0 <= int(texture) < len(self._textures):
            raise SceneError(
                f"texture must be an index in [0, {len(self._textures)}), got {texture}"
            )
        if int(group) < 0:
            raise SceneError(f"group must be >= 0, got {group}")
        p0 = np.asarray(top_left, dtype=np.float64).reshape(3)
        p1 = np.asarray(top_right, dtype=np.float64).reshape(3)
        p3 = np.asarray(bottom_left, dtype=np.float64).reshape(3)
        if texel_rect is None:
            w_tex, h_tex = self.texture_size(int(texture))
            u0, v0, w, h = 0.0, 0.0, float(w_tex), float(h_tex)
        else:
            u0, v0, w, h = (float(x) for x in texel_rect)
        if w <= 0 or h <= 0:
            raise SceneError(f"texel_rect width and height must be > 0, got {texel_rect}")
        eu = (p1 - p0) / w
        ev = (p3 - p0) / h
        n = (
            eu[1] * ev[2] - eu[2] * ev[1],
            eu[2] * ev[0] - eu[0] * ev[2],
            eu[0] * ev[1] - eu[1] * ev[0],
        )
        if math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2) <= 1e-12:
            raise SceneError("quad corners are collinear or coincide (degenerate quad)")
        self._origin.append(p0 - u0 * eu - v0 * ev)
        self._axis_u.append(eu)
        self._axis_v.append(ev)
        self._rect.append((u0, v0, u0 + w, v0 + h))
        self._texture.append(int(texture))
        self._group.append(int(group))
        self._cell.append(int(cell))
        self._arrays = None
        return len(self._texture) - 1

    def add_box(
        self,
        center_bottom: Sequence[float],
        size_m: tuple[float, float, float],
        textures: Mapping[str, int],
        *,
        yaw_rad: float = 0.0,
        group: int = 0,
        cell: int = -1,
        up: Sequence[float] = (0.0, 0.0, 1.0),
    ) -> list[int]:
        """Add the faces of an upright box (no bottom face); returns the quad indices.

        The box stands on ``center_bottom`` with length ``size_m[0]`` along its heading
        (yaw about ``up`` from the world x axis), width ``size_m[1]`` and height ``size_m[2]``.

        Args:
            center_bottom: (3,) metres, centre of the bottom face.
            size_m: (length, width, height) metres.
            textures: texture index per face, keys among "front", "back", "left", "right",
                "top"; missing faces are not drawn. Each face shows its whole texture, upright.
            yaw_rad: heading of the box's length axis, radians.
            group: as in `add_quad`.
            cell: as in `add_quad`.
            up: the world's up direction: (0, 0, 1) for ENU, (0, -1, 0) for a y-down frame.

        Returns:
            Indices of the added quads.
        """
        c = np.asarray(center_bottom, dtype=np.float64).reshape(3)
        z = np.asarray(up, dtype=np.float64).reshape(3)
        z = z / np.linalg.norm(z)
        ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x0 = ref - z * (ref @ z)
        x0 /= np.linalg.norm(x0)
        y0 = np.cross(z, x0)
        f = math.cos(yaw_rad) * x0 + math.sin(yaw_rad) * y0  # forward (length)
        left = np.cross(z, f)
        length, width, height = (float(s) for s in size_m)
        hl, hw = 0.5 * length * f, 0.5 * width * left
        top = height * z
        faces = {
            # name: (top_left, top_right, bottom_left) seen from outside
            "front": (c + hl - hw + top, c + hl + hw + top, c + hl - hw),
            "back": (c - hl + hw + top, c - hl - hw + top, c - hl + hw),
            "left": (c + hl + hw + top, c - hl + hw + top, c + hl + hw),
            "right": (c - hl - hw + top, c + hl - hw + top, c - hl - hw),
            "top": (c - hl + hw + top, c + hl + hw + top, c - hl - hw + top),
        }
        out = []
        for name, tex in textures.items():
            if name not in faces:
                raise SceneError(f"textures key must be one of {sorted(faces)}, got {name!r}")
            out.append(self.add_quad(*faces[name], tex, group=group, cell=cell))
        return out

    def arrays(self) -> _QuadArrays:
        """The quads as packed arrays (cached until the next add)."""
        if self._arrays is None:
            eu = np.asarray(self._axis_u, dtype=np.float64).reshape(-1, 3)
            ev = np.asarray(self._axis_v, dtype=np.float64).reshape(-1, 3)
            group = np.asarray(self._group, dtype=np.int64)
            self._arrays = _QuadArrays(
                origin=np.asarray(self._origin, dtype=np.float64).reshape(-1, 3),
                axis_u=eu,
                axis_v=ev,
                rect=np.asarray(self._rect, dtype=np.float64).reshape(-1, 4),
                texture=np.asarray(self._texture, dtype=np.int64),
                group=group,
                cell=np.asarray(self._cell, dtype=np.int64),
                texel_m=np.sqrt(np.linalg.norm(eu, axis=1) * np.linalg.norm(ev, axis=1)),
                n_levels=np.array([len(lv) for lv in self._textures], dtype=np.int64),
                groups=tuple(sorted(set(group.tolist()))),
            )
        return self._arrays

    def levels(self, texture: int) -> list[np.ndarray]:
        """The mip pyramid of a texture (finest first)."""
        return self._textures[texture]


def sky_gradient(width: int, height: int, *, top: int = 150, bottom: int = 235) -> np.ndarray:
    """A plain vertical sky gradient, uint8 (height, width), brighter towards the horizon."""
    col = np.linspace(top, bottom, height, dtype=np.float32)
    return np.repeat(col[:, None], width, axis=1).round().astype(np.uint8)


def noise_texture(width: int, height: int, *, seed: int, octaves: int = 5, contrast: float = 1.0):
    """Multi-scale value noise, uint8 (height, width): a generic feature-rich texture.

    Args:
        width: texels.
        height: texels.
        seed: seed of the noise.
        octaves: number of scales (each half the size of the previous).
        contrast: multiplies the deviation from mid-gray.

    Returns:
        uint8 (height, width) texture with mean ~128.
    """
    rng = np.random.default_rng(seed)
    acc = np.zeros((height, width), np.float32)
    amp = 1.0
    for k in range(octaves):
        step = 2 ** (octaves - k)
        small = rng.standard_normal((max(2, height // step + 2), max(2, width // step + 2)))
        acc += amp * cv2.resize(small.astype(np.float32), (width, height), cv2.INTER_CUBIC)
        amp *= 0.6
    acc = (acc - acc.mean()) / (acc.std() + 1e-6)
    return np.clip(128 + 45 * contrast * acc, 0, 255).astype(np.uint8)


def _clip_near(poly: np.ndarray, z_near: float) -> np.ndarray:
    """Sutherland–Hodgman clip of a convex polygon (n, 3) against the plane z >= z_near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= z_near, b[2] >= z_near
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (z_near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out)


class _Canvas:
    """Per-size cached pixel grids and the sky."""

    _cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @classmethod
    def get(cls, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = (width, height)
        if key not in cls._cache:
            cls._cache[key] = (
                np.arange(width, dtype=np.float32)[None, :],
                np.arange(height, dtype=np.float32)[:, None],
                sky_gradient(width, height),
            )
        return cls._cache[key]


def _fixed_point(pu: np.ndarray, pv: np.ndarray) -> np.ndarray:
    """Pixel coordinates as `cv2.fillPoly`'s int32 points with `_SUBPIXEL_BITS` fraction bits."""
    pts = np.stack([pu, pv], axis=-1) * _SUBPIXEL
    return np.clip(pts, -(2.0**28), 2.0**28).round().astype(np.int32)


def _inverse_depth_planes(
    oc: np.ndarray, euc: np.ndarray, evc: np.ndarray, cam: SimpleIntrinsics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per quad the plane ``1/z = a u + b v + c`` over pixels (u, v): (a, b, c, edge_on).

    ``oc``, ``euc``, ``evc`` (n, 3) are origins and texel axes in the camera frame; an edge-on
    quad (its plane through the camera centre) gets a dummy plane and ``edge_on`` True.
    """
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    normal = np.cross(euc, evc)
    d0 = np.einsum("ij,ij->i", normal, oc)
    edge_on = np.abs(d0) < 1e-9 * np.linalg.norm(normal, axis=1)
    d0 = np.where(edge_on, 1.0, d0)
    pa = normal[:, 0] / (fx * d0)
    pb = normal[:, 1] / (fy * d0)
    pc = (normal[:, 2] - normal[:, 0] * cx / fx - normal[:, 1] * cy / fy) / d0
    return pa, pb, pc, edge_on


def _texel_homographies(
    qa: _QuadArrays,
    q_idx: np.ndarray,
    z: np.ndarray,
    oc: np.ndarray,
    euc: np.ndarray,
    evc: np.ndarray,
    cam: SimpleIntrinsics,
    z_near: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each quad's mip level and the homography (n, 3, 3) from that level's texels to pixels.

    The level matches the projected size of one texel at the mean corner depth ``z`` (n, 4);
    texel index (i, j) at level l is the continuous texel coordinate ``2**l * (i + 0.5)``.
    """
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    z_mean = np.maximum(z.mean(1), z_near)
    px_per_texel = fx * qa.texel_m[q_idx] / z_mean
    n_levels = qa.n_levels[qa.texture[q_idx]]
    level = np.floor(np.log2(1.0 / np.minimum(px_per_texel, 1.0))).astype(np.int64)
    level = np.clip(level, 0, n_levels - 1)
    sc = np.exp2(level.astype(np.float64))
    H = np.empty((len(q_idx), 3, 3))
    H[:, :, 0] = euc * sc[:, None]
    H[:, :, 1] = evc * sc[:, None]
    H[:, :, 2] = oc + 0.5 * sc[:, None] * (euc + evc)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return level, np.einsum("ij,njk->nik", K, H)


def _screen_boxes(
    corners: np.ndarray, clipped: np.ndarray, cam: SimpleIntrinsics
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixel bounding boxes (x0, x1, y0, y1, clipped to the image) and fixed-point corners.

    For quads crossing the near plane (``clipped``) both are placeholders, made per quad by
    `_clipped_roi`.
    """
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    z = corners[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        pu_all = np.where(clipped[:, None], 0.0, fx * corners[..., 0] / z + cx)
        pv_all = np.where(clipped[:, None], 0.0, fy * corners[..., 1] / z + cy)
    bx0 = np.maximum(np.floor(pu_all.min(1)), 0).astype(np.int64)
    bx1 = np.minimum(np.ceil(pu_all.max(1)) + 1, cam.width).astype(np.int64)
    by0 = np.maximum(np.floor(pv_all.min(1)), 0).astype(np.int64)
    by1 = np.minimum(np.ceil(pv_all.max(1)) + 1, cam.height).astype(np.int64)
    return bx0, bx1, by0, by1, _fixed_point(pu_all, pv_all)


def _clipped_roi(
    corners: np.ndarray, H: np.ndarray, cam: SimpleIntrinsics, z_near: float
) -> tuple[int, int, int, int, np.ndarray, np.ndarray] | None:
    """A quad crossing the near plane: its clipped polygon's box, points and box homography.

    ``corners`` (4, 3) in the camera frame, ``H`` its texel-to-pixel homography. Returns
    (x0, x1, y0, y1, points, H relative to the box), or None if nothing of it is on screen.
    """
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    poly = _clip_near(corners, z_near)
    if len(poly) < 3:
        return None
    pu = fx * poly[:, 0] / poly[:, 2] + cx
    pv = fy * poly[:, 1] / poly[:, 2] + cy
    x0 = max(int(math.floor(pu.min())), 0)
    x1 = min(int(math.ceil(pu.max())) + 1, cam.width)
    y0 = max(int(math.floor(pv.min())), 0)
    y1 = min(int(math.ceil(pv.max())) + 1, cam.height)
    if x0 >= x1 or y0 >= y1:
        return None
    Hj = H.copy()
    Hj[0] -= x0 * Hj[2]
    Hj[1] -= y0 * Hj[2]
    return x0, x1, y0, y1, _fixed_point(pu, pv), Hj


def _draw_quads(
    scene: QuadScene,
    qa: _QuadArrays,
    q_idx: np.ndarray,
    corners: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray],
    cam: SimpleIntrinsics,
    z_near: float,
    image: np.ndarray,
    inv_depth: np.ndarray,
) -> None:
    """Draw the frustum-visible quads front to back, skipping those hidden by nearer ones.

    ``q_idx`` (n,) are the quads, ``corners`` (n, 4, 3) their corners and ``frame`` all quads'
    (origin, axis_u, axis_v) in the camera frame; ``image`` and ``inv_depth`` (1/m) are
    updated in place.
    """
    z_min = np.maximum(corners[..., 2].min(1), z_near)
    order = np.argsort(z_min, kind="stable")
    q_idx, corners, z_min = q_idx[order], corners[order], z_min[order]
    z = corners[..., 2]
    oc, euc, evc = (a[q_idx] for a in frame)
    pa, pb, pc, edge_on = _inverse_depth_planes(oc, euc, evc, cam)
    level, H = _texel_homographies(qa, q_idx, z, oc, euc, evc, cam, z_near)
    clipped = z.min(1) < z_near
    bx0, bx1, by0, by1, pts_fp = _screen_boxes(corners, clipped, cam)
    todo = ~edge_on & (clipped | ((bx0 < bx1) & (by0 < by1)))
    max_inv_z = (1.0 / z_min).tolist()
    # ROI-relative homographies of the unclipped quads
    H_roi = H.copy()
    H_roi[:, 0, :] -= bx0[:, None] * H[:, 2, :]
    H_roi[:, 1, :] -= by0[:, None] * H[:, 2, :]
    bx0, bx1, by0, by1 = bx0.tolist(), bx1.tolist(), by0.tolist(), by1.tolist()
    # float32 scalars: what numpy would cast the Python floats to, without the cast per call
    pa, pb, pc = (list(c.astype(np.float32)) for c in (pa, pb, pc))
    level, tex_ids, clipped = level.tolist(), qa.texture[q_idx].tolist(), clipped.tolist()
    levels_of = scene.levels
    grid_u, grid_v, _ = _Canvas.get(cam.width, cam.height)
    gu, gv = grid_u[0], grid_v[:, 0]
    for j in np.flatnonzero(todo).tolist():
        if clipped[j]:
            roi = _clipped_roi(corners[j], H[j], cam, z_near)
            if roi is None:
                continue
            x0, x1, y0, y1, pts, Hj = roi
        else:
            x0, x1, y0, y1 = bx0[j], bx1[j], by0[j], by1[j]
            pts, Hj = pts_fp[j], H_roi[j]
        zroi = inv_depth[y0:y1, x0:x1]
        if cv2.minMaxLoc(zroi)[0] > max_inv_z[j]:
            continue  # everything under its bounding box is nearer: fully hidden
        w_roi, h_roi = x1 - x0, y1 - y0
        mask = np.zeros((h_roi, w_roi), np.uint8)
        cv2.fillPoly(
            mask,
            [pts],
            1,
            cv2.LINE_8,
            _SUBPIXEL_BITS,
            (-x0 << _SUBPIXEL_BITS, -y0 << _SUBPIXEL_BITS),
        )
        iz = gv[y0:y1, None] * pb[j] + (gu[x0:x1] * pa[j] + pc[j])
        cond = mask.view(bool)
        cond &= iz > zroi
        if not cv2.countNonZero(mask):
            continue  # hidden where it is drawn (its box shows farther things beside it)
        # the warp keeps the whole box: a smaller one changes the homography's rounding, and
        # with it a rare pixel (see docs/decisions.md, "generator speed")
        warped = cv2.warpPerspective(
            levels_of(tex_ids[j])[level[j]],
            Hj,
            (w_roi, h_roi),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        if warped.ndim == 3:
            cond &= warped[:, :, 1] >= 128
            warped = warped[:, :, 0]
        cv2.copyTo(warped, mask, image[y0:y1, x0:x1])
        cv2.copyTo(iz, mask, zroi)


def _checked_camera(
    T_world_cam: np.ndarray, intrinsics: IntrinsicsLike, z_near: float
) -> tuple[np.ndarray, SimpleIntrinsics]:
    """The pose as a float64 (4, 4) array and the intrinsics, or `SceneError` naming the bad one."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SceneError(f"T_world_cam must be a finite (4, 4) matrix, got shape {T.shape}")
    width, height = int(intrinsics.width), int(intrinsics.height)
    fx, fy, cx, cy = (
        float(intrinsics.fx),
        float(intrinsics.fy),
        float(intrinsics.cx),
        float(intrinsics.cy),
    )
    if width <= 0 or height <= 0 or fx <= 0 or fy <= 0:
        raise SceneError(f"intrinsics must have positive size and focal lengths, got {intrinsics}")
    if z_near <= 0:
        raise SceneError(f"z_near must be > 0, got {z_near}")
    return T, SimpleIntrinsics(fx, fy, cx, cy, width, height)


def _background_image(background: np.ndarray | int | None, cam: SimpleIntrinsics) -> np.ndarray:
    """A fresh uint8 (height, width) image of ``background`` (None: the sky gradient)."""
    width, height = cam.width, cam.height
    if background is None:
        return _Canvas.get(width, height)[2].copy()
    if np.isscalar(background):
        return np.full((height, width), int(background), np.uint8)
    image = np.array(background, dtype=np.uint8, copy=True)
    if image.shape != (height, width):
        raise SceneError(f"background must have shape {(height, width)}, got {image.shape}")
    return image


def _camera_frame(
    qa: _QuadArrays,
    T: np.ndarray,
    object_poses: Mapping[int, np.ndarray] | None,
    visible_cells: np.ndarray | Sequence[int] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quad origins and texel axes in the camera frame, and which quads are to be drawn.

    Static quads (group 0) of cells outside ``visible_cells`` and groups without a pose are
    left out (their rows of the arrays are left unset).
    """
    R_cw = T[:3, :3].T
    t_cw = -R_cw @ T[:3, 3]
    origin = np.empty_like(qa.origin)
    axis_u = np.empty_like(qa.axis_u)
    axis_v = np.empty_like(qa.axis_v)
    drawn = np.zeros(len(qa.texture), bool)
    for g in qa.groups:
        sel = qa.group == g
        if g == 0:
            R, t = R_cw, t_cw
            if visible_cells is not None:
                cells = np.asarray(visible_cells, dtype=np.int64).reshape(-1)
                table = np.zeros(max(int(qa.cell.max(initial=-1)), 0) + 2, bool)
                table[-1] = True  # cell -1
                cells = cells[(cells >= 0) & (cells < len(table) - 1)]
                table[cells] = True
                sel = sel & table[qa.cell]
        else:
            if object_poses is None or g not in object_poses:
                continue
            T_wo = np.asarray(object_poses[g], dtype=np.float64)
            R, t = R_cw @ T_wo[:3, :3], R_cw @ T_wo[:3, 3] + t_cw
        origin[sel] = qa.origin[sel] @ R.T + t
        axis_u[sel] = qa.axis_u[sel] @ R.T
        axis_v[sel] = qa.axis_v[sel] @ R.T
        drawn |= sel
    return origin, axis_u, axis_v, drawn


def _in_frustum(
    qa: _QuadArrays,
    idx: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray],
    cam: SimpleIntrinsics,
    z_near: float,
    z_far: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Of quads ``idx``, those not wholly outside the view frustum, and their corners (n, 4, 3).

    A quad is culled when all four corners lie beyond one of the six planes (near, far and
    the four image borders).
    """
    fx, fy, cx, cy, width, height = cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height
    origin, axis_u, axis_v = frame
    u0, v0, u1, v1 = (qa.rect[idx, k : k + 1] for k in range(4))
    o, eu, ev = origin[idx, None, :], axis_u[idx, None, :], axis_v[idx, None, :]
    us = np.concatenate([u0, u1, u1, u0], axis=1)[..., None]
    vs = np.concatenate([v0, v0, v1, v1], axis=1)[..., None]
    corners = o + us * eu + vs * ev  # (n, 4, 3) camera frame
    x, y, z = corners[..., 0], corners[..., 1], corners[..., 2]
    keep = (z.max(1) > z_near) & (z.min(1) < z_far)
    keep &= ~np.all(fx * x + cx * z < 0, axis=1)
    keep &= ~np.all(fx * x - (width - cx) * z > 0, axis=1)
    keep &= ~np.all(fy * y + cy * z < 0, axis=1)
    keep &= ~np.all(fy * y - (height - cy) * z > 0, axis=1)
    sel = np.flatnonzero(keep)
    return idx[sel], corners[sel]


def render_frame(
    scene: QuadScene,
    T_world_cam: np.ndarray,
    intrinsics: IntrinsicsLike,
    *,
    object_poses: Mapping[int, np.ndarray] | None = None,
    visible_cells: np.ndarray | Sequence[int] | None = None,
    background: np.ndarray | int | None = None,
    z_near: float = 0.25,
    z_far: float = 300.0,
    return_depth: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Render a quad scene for a pinhole camera.

    Args:
        scene: the quads and textures.
        T_world_cam: (4, 4) camera-to-world pose (OpenCV camera axes: x right, y down, z fwd).
        intrinsics: fx, fy, cx, cy (pixels), width, height; distortion, if any, is ignored.
        object_poses: T_world_obj (4, 4) per object group (> 0) to draw; others are skipped.
        visible_cells: cells whose quads may be seen from this pose (a potentially-visible set
            the caller knows, e.g. streets in line of sight); quads of other cells (>= 0) are
            skipped. None draws every cell.
        background: uint8 (height, width) image or a gray level behind everything; a sky
            gradient if None.
        z_near: near clipping distance, metres (> 0).
        z_far: quads entirely beyond this depth are culled, metres.
        return_depth: also return the depth image.

    Returns:
        uint8 (height, width) gray image; with ``return_depth`` also float32 (height, width)
        depth along the optical axis in metres (inf where nothing is drawn).

    Raises:
        SceneError: on a malformed pose or intrinsics.
    """
    T, cam = _checked_camera(T_world_cam, intrinsics, z_near)
    image = _background_image(background, cam)
    inv_depth = np.zeros((cam.height, cam.width), np.float32)
    if len(scene) == 0:
        return (image, np.full(inv_depth.shape, np.inf, np.float32)) if return_depth else image
    qa = scene.arrays()
    *frame, drawn = _camera_frame(qa, T, object_poses, visible_cells)
    q_idx, corners = _in_frustum(qa, np.flatnonzero(drawn), tuple(frame), cam, z_near, z_far)
    if q_idx.size:
        _draw_quads(scene, qa, q_idx, corners, tuple(frame), cam, z_near, image, inv_depth)
    if return_depth:
        with np.errstate(divide="ignore"):
            depth = np.where(inv_depth > 0, 1.0 / np.maximum(inv_depth, 1e-12), np.inf)
        return image, depth.astype(np.float32)
    return image
