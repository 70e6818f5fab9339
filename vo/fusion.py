"""Fusion of VO and wheel signals into a metric translation per step, v_F (paper Eq. 5).

Methods (:class:`FusionMethod`):

- ``"tacho_vo_rotation"`` -- baseline A, the paper's green line: the tachometer's translation
  with the VO rotation, ``v_fused = v_tacho``.
- ``"scale_window"`` -- baseline B, the indoor robot paper's scale compensation (its Eqs. 7-12,
  :func:`scale_compensation`): the ratio of wheel to camera displacement over the first
  ``interval`` steps (Delta delta) of each window of ``moving_factor * interval`` steps (Delta k)
  scales the camera motion of that window. With the tachometer as the wheel source only the
  distance is known, so the norm-based scale ``sum v_tacho / sum v_vo`` is used.
- ``"tacho_scaled_vo"`` -- baseline C, beyond both papers: ``v_fused = v_vo_scaled``, the VO
  translation through the running tachometer / VO distance ratio of a centred window
  (:func:`vo.signals.tacho_scaled_vo`; ``compute_signals(scale_window_steps=...)``). It is the
  ANFIS's second input in the main job, so the fusion can be judged against its own input.
- ``"anfis"`` -- a trained :class:`anfis_torch.ANFIS` evaluated on the (omega_vo, v_vo, v_tacho)
  rows (Eq. 5).

This is the one vo module that imports :mod:`anfis_torch` (lazily, for the "anfis" method).

Example:
    >>> import numpy as np
    >>> from vo.signals import compute_signals
    >>> xz = np.stack([np.zeros(5), np.arange(5.0)], axis=1)  # VO: 1 unit per step
    >>> sig = compute_signals(xz, np.arange(5.0), v_tacho_m=np.full(4, 2.0))
    >>> fuse(sig, "scale_window", interval=2).tolist()
    [2.0, 2.0, 2.0, 2.0]
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vo.errors import VoError
from vo.signals import INPUT_NAMES, Signals, fill_index

if TYPE_CHECKING:
    import torch

__all__ = [
    "FusionError",
    "FusionMethod",
    "ScaleVariant",
    "WindowScales",
    "fuse",
    "mapping_scales",
    "scale_compensation",
]

logger = logging.getLogger(__name__)


class FusionError(VoError, ValueError):
    """Fusion inputs that cannot be fused (wrong shapes, no model, no usable interval)."""


class FusionMethod(str, enum.Enum):
    """How v_F is formed (see the module docstring)."""

    TACHO_VO_ROTATION = "tacho_vo_rotation"
    SCALE_WINDOW = "scale_window"
    TACHO_SCALED_VO = "tacho_scaled_vo"
    ANFIS = "anfis"


ScaleVariant = Literal["axes", "norm"]
"""Mapping scale of Eqs. 11-12: per axis (m_x, m_y, the paper) or of the displacement norms."""


@dataclass(frozen=True)
class WindowScales:
    """Mapping scales of the Delta k windows of a scale compensation.

    Attributes:
        starts: (W,) index of each window's first sample; window w covers samples
            ``starts[w] .. starts[w + 1]`` (the last one runs to the end).
        scales: (W, 2) the mapping scale (m_x, m_y) of each window (both equal for "norm").
        is_measured: (W,) bool, False where the window's interval had no usable motion and the
            scale was carried over from the nearest measured window.
    """

    starts: np.ndarray
    scales: np.ndarray
    is_measured: np.ndarray


def _check_window(interval: int, moving_factor: int) -> tuple[int, int]:
    if int(interval) != interval or interval < 1:
        raise FusionError(f"interval must be a positive integer (steps), got {interval}")
    if int(moving_factor) != moving_factor or moving_factor < 1:
        raise FusionError(f"moving_factor must be a positive integer, got {moving_factor}")
    return int(interval), int(interval) * int(moving_factor)


def _fill_unmeasured(scales: np.ndarray, measured: np.ndarray) -> np.ndarray:
    if not np.any(measured):
        raise FusionError(
            "no scale interval has both camera and wheel motion; cannot compensate the scale"
        )
    return scales[fill_index(measured)]  # leading windows take the first measured one


def mapping_scales(
    cam_xz: np.ndarray,
    wheel: np.ndarray,
    *,
    interval: int,
    moving_factor: int = 10,
    variant: ScaleVariant = "axes",
    near_zero: float = 0.05,
    min_wheel_motion_m: float = 1e-6,
) -> WindowScales:
    """The mapping scale of each Delta k window (robot paper Eqs. 7-12).

    For the window starting at sample ``a`` with ``b = a + interval`` (clipped to the end):
    Eqs. 7-8 ``dw = w_b - w_a`` (wheel-based rough estimate), Eqs. 9-10 ``dc = c_b - c_a``
    (camera), Eqs. 11-12 ``m_x = dw_x / dc_x``, ``m_y = dw_y / dc_y``.

    - ``variant="axes"`` (the paper; needs 2-D wheel positions in axes aligned with the
      camera's): a component with ``|dc_j| < near_zero * |dc|`` gives an ill-conditioned
      ratio, so that component takes the norm-based scale ``|dw| / |dc|`` with the sign of the
      last well-conditioned ``m_j`` (+ at first).
    - ``variant="norm"``: ``m_x = m_y = |dw| / |dc|`` (rotation invariant). With a 1-D wheel
      (cumulative distance, e.g. a tachometer) the norm variant is the only one, and the
      camera's path length over the interval is compared with the wheel distance.

    A window whose interval has no camera motion or less than ``min_wheel_motion_m`` of wheel
    motion is not measured and takes the scale of the previous measured window (the first
    measured one for leading windows).

    Args:
        cam_xz: (N, 2) camera positions (VO units).
        wheel: (N, 2) wheel-based positions in metres, or (N,) cumulative wheel distance, metres,
            at the same samples.
        interval: Delta delta, in samples (steps).
        moving_factor: Delta k / Delta delta (the paper's 10).
        variant: "axes" or "norm".
        near_zero: Relative size under which a camera displacement component is near zero.
        min_wheel_motion_m: Wheel motion under which an interval is not measured.

    Returns:
        The window scales.

    Raises:
        FusionError: On inconsistent shapes, bad settings, or no measured window.
    """
    c = np.asarray(cam_xz, dtype=np.float64)
    w = np.asarray(wheel, dtype=np.float64)
    n = c.shape[0]
    if c.ndim != 2 or c.shape[1] != 2 or n < 2:
        raise FusionError(f"cam_xz must have shape (N, 2) with N >= 2, got {c.shape}")
    if w.shape not in ((n,), (n, 2)):
        raise FusionError(f"wheel must have shape ({n},) or ({n}, 2), got {w.shape}")
    if variant not in ("axes", "norm"):
        raise FusionError(f"variant must be 'axes' or 'norm', got {variant!r}")
    if w.ndim == 1 and variant == "axes":
        raise FusionError("variant 'axes' needs 2-D wheel positions; a distance gives only 'norm'")
    dd, dk = _check_window(interval, moving_factor)
    starts = np.arange(0, n - 1, dk)
    ends = np.minimum(starts + dd, n - 1)
    if w.ndim == 1:
        cam_len = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        dc_norm = cam_len[ends] - cam_len[starts]
        dw_norm = w[ends] - w[starts]
        measured = (dc_norm > 0) & (np.abs(dw_norm) >= min_wheel_motion_m)
        s = np.where(measured, dw_norm / np.where(dc_norm > 0, dc_norm, 1.0), 0.0)
        scales = np.stack([s, s], axis=1)
    else:
        dc = c[ends] - c[starts]
        dw = w[ends] - w[starts]
        dc_norm = np.linalg.norm(dc, axis=1)
        dw_norm = np.linalg.norm(dw, axis=1)
        measured = (dc_norm > 0) & (dw_norm >= min_wheel_motion_m)
        norm_scale = np.where(measured, dw_norm / np.where(dc_norm > 0, dc_norm, 1.0), 0.0)
        scales = np.stack([norm_scale, norm_scale], axis=1)
        if variant == "axes":
            sign = np.ones(2)
            for i in np.flatnonzero(measured):
                for j in range(2):
                    if abs(dc[i, j]) >= near_zero * dc_norm[i]:
                        scales[i, j] = dw[i, j] / dc[i, j]  # Eqs. 11-12
                        sign[j] = 1.0 if scales[i, j] >= 0 else -1.0
                    else:
                        scales[i, j] = sign[j] * norm_scale[i]
    scales = _fill_unmeasured(scales, measured)
    return WindowScales(starts=starts, scales=scales, is_measured=measured)


def scale_compensation(
    cam_xz: np.ndarray,
    wheel: np.ndarray,
    *,
    interval: int,
    moving_factor: int = 10,
    variant: ScaleVariant = "axes",
    start_xz: tuple[float, float] | np.ndarray | None = None,
    near_zero: float = 0.05,
    min_wheel_motion_m: float = 1e-6,
) -> np.ndarray:
    """Scale-compensated camera trajectory (robot paper Eqs. 7-12), metres.

    The samples are cut into Delta k windows of ``moving_factor * interval`` steps; each
    window's camera motion is mapped with that window's scale (:func:`mapping_scales`), and the
    short mapped pieces are chained: ``p_k = p_a + m (c_k - c_a)`` for k in window [a, a').

    Args:
        cam_xz: (N, 2) camera positions (VO units).
        wheel: (N, 2) wheel-based positions in metres (the rough estimate, axes aligned with
            the camera's for "axes"), or (N,) cumulative wheel distance in metres ("norm").
        interval: Delta delta, in samples.
        moving_factor: Delta k / Delta delta.
        variant: "axes" (the paper) or "norm".
        start_xz: First position; default the wheel estimate's first position (2-D wheel) or
            the camera's first position (1-D wheel).
        near_zero: See :func:`mapping_scales`.
        min_wheel_motion_m: See :func:`mapping_scales`.

    Returns:
        (N, 2) positions, metres, in the camera's axes.

    Raises:
        FusionError: On inconsistent shapes, bad settings, or no measured window.

    Example:
        >>> c = np.stack([np.arange(30.0), 0.5 * np.arange(30.0)], axis=1)
        >>> p = scale_compensation(c, 4.0 * c, interval=3)
        >>> bool(np.allclose(p, 4.0 * c))
        True
    """
    c = np.asarray(cam_xz, dtype=np.float64)
    w = np.asarray(wheel, dtype=np.float64)
    ws = mapping_scales(
        c,
        w,
        interval=interval,
        moving_factor=moving_factor,
        variant=variant,
        near_zero=near_zero,
        min_wheel_motion_m=min_wheel_motion_m,
    )
    n = c.shape[0]
    if start_xz is None:
        start = w[0] if w.ndim == 2 else c[0]
    else:
        start = np.asarray(start_xz, dtype=np.float64).reshape(2)
    # per-step scale: the scale of the window containing the step's start
    window_of_step = np.searchsorted(ws.starts, np.arange(n - 1), side="right") - 1
    steps = np.diff(c, axis=0) * ws.scales[window_of_step]
    return np.concatenate([start[None], start[None] + np.cumsum(steps, axis=0)])


def _torch_inputs(model: Any, inputs: np.ndarray) -> torch.Tensor:
    import torch

    try:
        p = next(iter(model.parameters()))
        dtype, device = p.dtype, p.device
    except (AttributeError, StopIteration):
        dtype, device = torch.float64, torch.device("cpu")
    return torch.as_tensor(inputs, dtype=dtype, device=device)


def _anfis(signals: Signals, model: Any, inputs: tuple[str, ...]) -> np.ndarray:
    import torch

    if model is None:
        raise FusionError("method 'anfis' needs a trained model (model=anfis_torch.ANFIS)")
    n_in = getattr(model, "n_inputs", len(inputs))
    if n_in != len(inputs):
        raise FusionError(f"model has {n_in} inputs; fusion feeds {len(inputs)} {inputs}")
    try:
        X = signals.columns(inputs)
    except ValueError as exc:
        raise FusionError(f"method 'anfis': {exc}") from None
    with torch.no_grad():
        out = model(_torch_inputs(model, X))
    v = out.detach().to("cpu", torch.float64).numpy().reshape(-1)
    if v.shape != (len(signals),):
        raise FusionError(f"model returned {v.shape} values for {len(signals)} steps")
    return v


def fuse(
    signals: Signals,
    method: FusionMethod | str,
    *,
    model: Any = None,
    inputs: tuple[str, ...] = INPUT_NAMES,
    interval: int = 15,
    moving_factor: int = 10,
    invalid_steps: Literal["tacho", "keep"] = "tacho",
) -> np.ndarray:
    """The fused translation per step, v_F in metres (paper Eq. 5 or a baseline).

    Args:
        signals: Per-step signals (:func:`vo.signals.compute_signals`); ``v_gt`` is not used.
        method: A :class:`FusionMethod` or its value.
        model: The trained ANFIS (``anfis_torch.ANFIS`` or an exported module with the same
            call) for ``"anfis"``.
        inputs: ``"anfis"``: the signals fed to the model, in its input order (the model's
            training columns; default the paper's (omega_vo, v_vo, v_tacho)).
        interval: ``"scale_window"``: Delta delta in steps (default 15 = 1 s at 15 Hz).
        moving_factor: ``"scale_window"``: Delta k / Delta delta (the paper's 10).
        invalid_steps: Steps whose VO inputs are not measurements (``signals.is_valid``):
            ``"tacho"`` uses the tachometer there, ``"keep"`` the method's output.

    Returns:
        (N-1,) v_fused, metres. Route recovery then uses ``signals.omega_vo`` (the paper's
        omega_F = omega_O).

    Raises:
        FusionError: On an unknown method, a missing model, unusable signals, or a non-finite
            result (named by its step).
    """
    try:
        m = FusionMethod(method)
    except ValueError:
        choices = ", ".join(x.value for x in FusionMethod)
        raise FusionError(f"method must be one of {choices}; got {method!r}") from None
    if m is FusionMethod.TACHO_VO_ROTATION:
        v = np.asarray(signals.v_tacho, dtype=np.float64).copy()
    elif m is FusionMethod.SCALE_WINDOW:
        # invalid VO steps (bridged poses) take no part in the scale ratios
        ok = signals.valid_mask
        cam_len = np.concatenate([[0.0], np.cumsum(np.where(ok, signals.v_vo, 0.0))])
        wheel_len = np.concatenate([[0.0], np.cumsum(np.where(ok, signals.v_tacho, 0.0))])
        # a 1-D path: positions along a line whose step lengths are v_vo
        line = np.stack([cam_len, np.zeros_like(cam_len)], axis=1)
        ws = mapping_scales(
            line, wheel_len, interval=interval, moving_factor=moving_factor, variant="norm"
        )
        window_of_step = np.searchsorted(ws.starts, np.arange(len(signals)), side="right") - 1
        v = signals.v_vo * ws.scales[window_of_step, 0]
    elif m is FusionMethod.TACHO_SCALED_VO:
        if signals.v_vo_scaled is None:
            raise FusionError(
                "method 'tacho_scaled_vo' needs signals.v_vo_scaled "
                "(compute_signals(..., scale_window_steps=...))"
            )
        v = np.asarray(signals.v_vo_scaled, dtype=np.float64).copy()
    else:
        v = _anfis(signals, model, tuple(inputs))
    if invalid_steps == "tacho":
        bad = ~signals.valid_mask
        if np.any(bad):
            logger.debug("fuse: %d invalid VO steps take the tachometer", int(bad.sum()))
            v = np.where(bad, signals.v_tacho, v)
    elif invalid_steps != "keep":
        raise FusionError(f"invalid_steps must be 'tacho' or 'keep', got {invalid_steps!r}")
    if not np.all(np.isfinite(v)):
        k = int(np.flatnonzero(~np.isfinite(v))[0])
        raise FusionError(
            f"method {m.value!r} gave a non-finite v_fused at step {k} (of {len(v)}); inputs "
            f"(omega_vo, v_vo, v_tacho) there: {tuple(float(x) for x in signals.inputs[k])}"
        )
    return v
