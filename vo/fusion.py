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
- ``"kalman_filter"`` -- baseline D: the causal Kalman filter of the step length over
  ``v_vo_scaled`` and the tachometer's counted distance (:mod:`vo.kalman`), its noise
  variances tuned by maximum likelihood on the training part.
- ``"kalman_smoother"`` -- baseline E: the same model's Rauch-Tung-Striebel smoother (offline).
- ``"anfis"`` -- a trained :class:`anfis_torch.ANFIS` evaluated on the (omega_vo, v_vo, v_tacho)
  rows (Eq. 5): the paper's per-step map. Its inputs are held to the training domain, its
  output to ``[0, max step]``, and where its rules barely fire baseline C stands in
  (:class:`AnfisBounds`).
- ``"fuzzy_kalman"`` -- the project's fusion (:class:`FuzzyKalman`): the same state model with
  the tachometer's pulse times as the distance measurement, and fuzzy rules that set each
  step's VO and tachometer noise from the VO's pose inliers, the turn rate and the pulse
  interval; a filter (causal) or a smoother (offline).

This is the one vo module that imports :mod:`anfis_torch` (lazily, for the "anfis" and
"fuzzy_kalman" methods).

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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vo.errors import VoError
from vo.kalman import MeasurementLikelihood, StepNoise, filter_steps, tune_noise
from vo.signals import INPUT_NAMES, Signals, fill_index

if TYPE_CHECKING:
    import torch

__all__ = [
    "AnfisBounds",
    "FusionError",
    "FuzzyKalman",
    "FusionMethod",
    "ScaleVariant",
    "WindowScales",
    "anfis_steps",
    "fuse",
    "max_step_m",
    "mapping_scales",
    "noise_features",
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
    KALMAN_FILTER = "kalman_filter"
    KALMAN_SMOOTHER = "kalman_smoother"
    ANFIS = "anfis"
    FUZZY_KALMAN = "fuzzy_kalman"


class ScaleVariant(str, enum.Enum):
    """How the mapping scale of the robot paper's Eqs. 11-12 is formed."""

    axes = "axes"  # the paper's m_x, m_y per axis
    norm = "norm"  # |Delta w| / |Delta c|: rotation invariant, well conditioned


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


@dataclass(frozen=True)
class AnfisBounds:
    """What keeps a per-step ANFIS physically possible where it was not trained.

    Attributes:
        clamp_inputs: hold each input to the model's input range (the training domain, also
            the ``.fis`` ranges) before evaluation.
        max_speed_mps: the fused step is clipped to ``[0, max_speed_mps * step duration]``
            (None: not clipped).
        min_firing: where the rules' total firing strength is below this, the step is baseline
            C's (``v_vo_scaled``; the tachometer where that is not computed).
    """

    clamp_inputs: bool = True
    max_speed_mps: float | None = 60.0
    min_firing: float = 1e-3


def max_step_m(signals: Signals, max_speed_mps: float) -> np.ndarray:
    """(N-1,) the longest physically possible step, metres: speed limit times step duration."""
    return max_speed_mps * np.diff(np.asarray(signals.times_s, dtype=np.float64))


def _fallback_steps(signals: Signals) -> np.ndarray:
    if signals.v_vo_scaled is not None:
        return np.asarray(signals.v_vo_scaled, dtype=np.float64)
    return np.asarray(signals.v_tacho, dtype=np.float64)


def anfis_steps(
    signals: Signals,
    model: Any,
    inputs: tuple[str, ...] = INPUT_NAMES,
    bounds: AnfisBounds | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A per-step ANFIS's v_F with its bounds applied, and where each bound acted.

    Args:
        signals: Per-step signals.
        model: The trained ANFIS (``anfis_torch.ANFIS``; an exported module with the same call
            is evaluated without the firing-strength fallback).
        inputs: The signals fed to the model, in its input order.
        bounds: The bounds (default :class:`AnfisBounds`); None fields are not applied.

    Returns:
        (N-1,) metres, and (N-1,) bool flags ``{"inputs_clamped", "fallback",
        "output_clipped"}`` (steps where any input was moved to the domain, steps given to
        baseline C, steps whose output was clipped to ``[0, max step]``).

    Raises:
        FusionError: On a missing model or a model of another input count.
    """
    import torch

    bounds = AnfisBounds() if bounds is None else bounds
    if model is None:
        raise FusionError("method 'anfis' needs a trained model (model=anfis_torch.ANFIS)")
    n_in = getattr(model, "n_inputs", len(inputs))
    if n_in != len(inputs):
        raise FusionError(f"model has {n_in} inputs; fusion feeds {len(inputs)} {inputs}")
    try:
        X = signals.columns(inputs)
    except ValueError as exc:
        raise FusionError(f"method 'anfis': {exc}") from None
    n = len(signals)
    flags = {k: np.zeros(n, dtype=bool) for k in ("inputs_clamped", "fallback", "output_clipped")}
    ranges = getattr(model, "input_ranges", None)
    if bounds.clamp_inputs and ranges is not None:
        lo, hi = np.array(ranges, dtype=np.float64).T
        clamped = np.clip(X, lo, hi)
        flags["inputs_clamped"] = np.any(clamped != X, axis=1)
        X = clamped
    with torch.no_grad():
        Xt = _torch_inputs(model, X)
        if hasattr(model, "layers"):
            layers = model.layers(Xt)
            out, total = layers.output, layers.firing.sum(-1)
        else:
            out, total = model(Xt), None
    v = out.detach().to("cpu", torch.float64).numpy().reshape(-1)
    if v.shape != (n,):
        raise FusionError(f"model returned {v.shape} values for {n} steps")
    if total is not None and bounds.min_firing > 0:
        weak = total.detach().to("cpu", torch.float64).numpy().reshape(-1) < bounds.min_firing
        flags["fallback"] = weak
        v = np.where(weak, _fallback_steps(signals), v)
    if bounds.max_speed_mps is not None:
        clipped = np.clip(v, 0.0, max_step_m(signals, bounds.max_speed_mps))
        flags["output_clipped"] = clipped != v
        v = clipped
    return v, flags


_TACHO_NOISE_FLOOR_M2 = 1e-6
"""Smallest tachometer distance variance, m^2 (1 mm): pulse-timed distances are near exact at
speed, and an unbounded likelihood would let the filter ignore the VO altogether."""
_LOG_SCALE_LIMIT = 8.0
"""Largest |log| noise multiplier a rule base may set (a factor of about 3000)."""


def _noise_inputs(signals: Signals) -> tuple[np.ndarray, np.ndarray | None]:
    """The fuzzy noise rules' inputs, VO (K, 2) and tachometer (K, 1).

    VO: log pose inliers and |omega_vo| (rad); tachometer: log pulse interval (s), None
    without pulse times.
    """
    return noise_features(signals.vo_inliers, signals.omega_vo, signals.pulse_interval_s)


def noise_features(
    vo_inliers: np.ndarray | None, omega_vo: np.ndarray, pulse_interval_s: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The fuzzy noise rules' inputs of K steps, VO (K, 2) and tachometer (K, 1).

    Args:
        vo_inliers: (K,) the fewer pose inliers of each step's two frames (None: unknown, 0).
        omega_vo: (K,) VO rotation, rad.
        pulse_interval_s: (K,) tachometer pulse interval, s; None without pulse times.

    Returns:
        VO: log pose inliers and |omega_vo| (rad); tachometer: log pulse interval (s), None
        without pulse times.
    """
    omega = np.asarray(omega_vo, dtype=np.float64)
    log_inliers = (
        np.zeros(omega.shape[0]) if vo_inliers is None else np.log(np.maximum(vo_inliers, 1.0))
    )
    vo = np.column_stack([log_inliers, np.abs(omega)])
    if pulse_interval_s is None:
        return vo, None
    tacho = np.log(np.clip(np.asarray(pulse_interval_s, dtype=np.float64), 1e-2, 1e1))
    return vo, tacho[:, None]


def _rule_weights(model: Any, X: np.ndarray) -> np.ndarray:
    """(K, R) normalised firing strengths of `model` at X held to its input ranges."""
    import torch

    lo, hi = np.array(model.input_ranges, dtype=np.float64).T
    with torch.no_grad():
        layers = model.layers(_torch_inputs(model, np.clip(X, lo, hi)))
    return layers.normalized.detach().to("cpu", torch.float64).numpy()


class _RuleLikelihood:
    """Negative log-likelihood of the measurements under the rule-scaled filter.

    ``theta`` is (log q, log r_vo, log r_tacho, the VO rules' constants, the tachometer
    rules' constants); ``w_vo`` (K, R_vo) and ``w_t`` (K, R_t) are the rules' normalised
    firing strengths (``w_t`` None without pulse times), ``floor`` the least r_tacho, m^2.
    Each block of rows keeps the closed-form likelihood of the steps from 0 to its end
    (:class:`vo.kalman.MeasurementLikelihood`), built once and evaluated for every ``theta``.
    """

    def __init__(
        self,
        z: np.ndarray,
        ok: np.ndarray,
        c: np.ndarray,
        w_vo: np.ndarray,
        w_t: np.ndarray | None,
        floor: float,
    ) -> None:
        self.z, self.ok, self.c = z, ok, c
        self.w_vo, self.w_t, self.floor = w_vo, w_t, floor
        self._prefixes: dict[int, MeasurementLikelihood] = {}

    def unpack(self, theta: np.ndarray) -> tuple[StepNoise, np.ndarray, np.ndarray | None]:
        """The base variances and the two rule bases' constants of ``theta``."""
        n_vo = self.w_vo.shape[1]
        q, r_vo, r_t = np.exp(np.clip(theta[:3], -40.0, 20.0))
        noise = StepNoise(float(q), float(r_vo), max(float(r_t), self.floor))
        a = theta[3 : 3 + n_vo]
        b = theta[3 + n_vo :] if self.w_t is not None else None
        return noise, a, b

    def _prefix(self, theta: np.ndarray, stop: int) -> float:
        """The negative log-likelihood of steps 0 .. stop - 1."""
        if stop not in self._prefixes:
            self._prefixes[stop] = MeasurementLikelihood(
                self.z[:stop], self.ok[:stop], self.c[:stop]
            )
        noise, a, b = self.unpack(theta)
        r_vo = noise.r_vo * _scales(self.w_vo[:stop], a)
        r_t = noise.r_tacho
        if b is not None and self.w_t is not None:
            r_t = r_t * _scales(self.w_t[:stop], b)
        return self._prefixes[stop](noise.q, r_vo, r_t)

    def __call__(self, theta: np.ndarray, rows: slice) -> float:
        """The negative log-likelihood of the steps of ``rows`` (filtered from step 0)."""
        start, stop = rows.start or 0, rows.stop
        total = self._prefix(theta, stop)
        return total - self._prefix(theta, start) if start > 0 else total


def _pick_ridge(
    nll: _RuleLikelihood,
    plain: np.ndarray,
    ridges: tuple[float, ...],
    fit_rows: slice,
    check_rows: slice | None,
) -> tuple[float, dict[float, float], np.ndarray]:
    """Fit ``theta`` for each ridge (and the infinite one, ``plain``); keep the best checked.

    Each ridge's penalised likelihood of the fitting rows is minimised from ``plain`` by
    L-BFGS-B; the ridge whose fit gives ``check_rows`` the least negative log-likelihood is
    kept (without a checking block, the smallest ridge).

    Returns:
        The ridge kept, each candidate's checking negative log-likelihood, and its ``theta``.
    """
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    candidates = {math.inf: plain}
    # one BLAS thread: see vo.kalman.tune_noise
    with threadpool_limits(1, user_api="blas"):
        for lam in ridges:
            res = minimize(
                lambda th, lam=lam: nll(th, fit_rows) + lam * float(th[3:] @ th[3:]),
                plain,
                method="L-BFGS-B",
                options={"maxiter": 60},
            )
            candidates[lam] = res.x
    if check_rows is not None:
        scores = {lam: nll(th, check_rows) for lam, th in candidates.items()}
        best = min(scores, key=lambda lam: scores[lam])
    else:
        scores, best = {}, min(candidates)
    return best, scores, candidates[best]


@dataclass
class FuzzyKalman:
    """A fuzzy-adaptive Kalman filter (or RTS smoother) of the step length.

    The state model is :mod:`vo.kalman`'s. Two zero-order (constant-consequent) ANFIS rule
    bases set each step's measurement noise as multipliers of the tuned variances:
    ``r_vo * exp(vo_rules(log inliers, |omega|))`` and ``r_tacho * exp(tacho_rules(log pulse
    interval))``. The rules say when to trust the VO (many inliers, straight) and when the
    pulse-timed distance (short pulse intervals); a linear-Gaussian filter trusts both alike at
    every step. Everything is learnt on the training part by maximum likelihood of the
    measurements (no ground truth), the ridge on the consequents picked on a contiguous
    checking block; all-zero consequents (infinite ridge) give the plain filter exactly.

    Attributes:
        noise: the base variances.
        smooth: True: the RTS smoother (offline); False: the causal filter.
        vo_rules: ANFIS over (log pose inliers, |omega_vo|) -> log VO-noise multiplier.
        tacho_rules: ANFIS over (log pulse interval) -> log tachometer-noise multiplier; None
            where the training recording had no pulse times.
        ridge: the consequents' ridge kept (inf: the rules were shrunk to the plain filter).
        max_speed_mps: fused steps are clipped to ``[0, max_speed_mps * step duration]``.
    """

    noise: StepNoise
    smooth: bool
    vo_rules: Any
    tacho_rules: Any | None
    ridge: float
    max_speed_mps: float = 60.0

    @property
    def uses_pulse_times(self) -> bool:
        """Whether the model fuses the pulse-timed distance (else the counted one)."""
        return self.tacho_rules is not None

    def noise_scales(self, signals: Signals) -> tuple[np.ndarray, np.ndarray | None]:
        """(K,) VO-noise and (K,) tachometer-noise multipliers of each step (None: all 1)."""
        return self.feature_scales(*_noise_inputs(signals))

    def feature_scales(
        self, vo_x: np.ndarray, tacho_x: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The multipliers of steps given by their :func:`noise_features` (one step or many)."""
        vo = _scales(_rule_weights(self.vo_rules, vo_x), _constants(self.vo_rules))
        if self.tacho_rules is None or tacho_x is None:
            return vo, None
        return vo, _scales(_rule_weights(self.tacho_rules, tacho_x), _constants(self.tacho_rules))

    def __call__(self, signals: Signals) -> np.ndarray:
        """(N-1,) fused step lengths, metres, clipped to ``[0, max step]``."""
        if signals.v_vo_scaled is None or signals.tacho_distance_m is None:
            raise FusionError("fuzzy_kalman needs signals.v_vo_scaled and tacho_distance_m")
        if self.tacho_rules is None:
            tacho = np.cumsum(signals.v_tacho)
        elif signals.pulse_interval_s is None:
            raise FusionError(
                "this fuzzy_kalman was trained on pulse-timed tachometer distances; the "
                "recording has no pulse times (tacho_pulses.txt)"
            )
        else:
            tacho = signals.tacho_distance_m
        vo_scale, tacho_scale = self.noise_scales(signals)
        v = filter_steps(
            signals.v_vo_scaled,
            signals.valid_mask,
            tacho,
            self.noise,
            smooth=self.smooth,
            r_vo_scale=vo_scale,
            r_tacho_scale=tacho_scale,
        )
        return np.clip(v, 0.0, max_step_m(signals, self.max_speed_mps))

    @classmethod
    def fit(
        cls,
        signals: Signals,
        train_steps: int,
        *,
        smooth: bool,
        n_mfs: int = 3,
        ridges: tuple[float, ...] = (0.3, 3.0, 30.0),
        check_fraction: float = 0.15,
        gap_steps: int = 15,
        max_speed_mps: float = 60.0,
        pulse_times: bool = True,
        rule_sets: tuple[str, ...] = ("vo", "tacho"),
    ) -> tuple[FuzzyKalman, dict[str, Any]]:
        """Learn the base variances and the rules on steps ``0 .. train_steps - 1``.

        The last ``check_fraction`` of those steps are the checking block; the ``gap_steps``
        before it are left out, so the fitting rows never touch it. Each ridge of ``ridges``
        (and the infinite one: no rules) is fitted on the fitting rows; the one whose filter
        gives the checking block the highest likelihood is kept.

        ``pulse_times=False`` uses the counted distance even where pulse times are recorded;
        ``rule_sets`` names the rule bases that are learnt (``"vo"``, ``"tacho"``; the others
        keep all-zero consequents, multipliers of 1). Both exist for ablations.

        Returns:
            The model and a report (ridge per candidate with its checking log-likelihood,
            the rows used).
        """
        import torch

        from anfis_torch import ANFIS

        if signals.v_vo_scaled is None or signals.tacho_distance_m is None:
            raise FusionError("fuzzy_kalman needs signals.v_vo_scaled and tacho_distance_m")
        n_check = int(round(check_fraction * train_steps))
        n_fit = train_steps - n_check - (gap_steps if n_check else 0)
        if n_fit < 10 * n_mfs**2:
            raise FusionError(
                f"fuzzy_kalman: {n_fit} fitting steps are too few for {n_mfs**2} rules"
            )
        fit_rows, check_rows = slice(0, n_fit), slice(train_steps - n_check, train_steps)
        z, ok = np.asarray(signals.v_vo_scaled), signals.valid_mask
        unknown = set(rule_sets) - {"vo", "tacho"}
        if unknown:
            raise FusionError(f"rule_sets: unknown {sorted(unknown)}; known: vo, tacho")
        vo_x, tacho_x = _noise_inputs(signals)
        if not pulse_times:
            tacho_x = None
        has_pulses = tacho_x is not None
        c = signals.tacho_distance_m if has_pulses else np.cumsum(signals.v_tacho)
        floor = _TACHO_NOISE_FLOOR_M2 if has_pulses else 0.0
        base = tune_noise(z[fit_rows], ok[fit_rows], c[fit_rows], min_r_tacho=floor)

        def rules(X: np.ndarray) -> Any:
            return ANFIS.from_data(
                torch.as_tensor(X[fit_rows]), n_mfs=n_mfs, mf_type="gaussmf", order="constant"
            )

        vo_rules = rules(vo_x)
        w_vo = _rule_weights(vo_rules, vo_x)
        tacho_rules = rules(tacho_x) if has_pulses else None
        w_t = _rule_weights(tacho_rules, tacho_x) if has_pulses else None
        # a rule base that is not learnt has no firing to weight: its constants stay at 0
        if "vo" not in rule_sets:
            w_vo = np.zeros_like(w_vo)
        if w_t is not None and "tacho" not in rule_sets:
            w_t = np.zeros_like(w_t)
        likelihood = _RuleLikelihood(z, ok, c, w_vo, w_t, floor)
        n_rules = w_vo.shape[1] + (w_t.shape[1] if w_t is not None else 0)
        plain = np.concatenate([np.log([base.q, base.r_vo, base.r_tacho]), np.zeros(n_rules)])
        best, scores, theta = _pick_ridge(
            likelihood,
            plain,
            ridges if rule_sets else (),
            fit_rows,
            check_rows if n_check else None,
        )
        noise, a, b = likelihood.unpack(theta)
        _set_constants(vo_rules, a)
        if tacho_rules is not None and b is not None:
            _set_constants(tacho_rules, b)
        model = cls(noise, smooth, vo_rules, tacho_rules, best, max_speed_mps)
        report = {
            "ridge": best,
            "check_nll": {str(k): v for k, v in scores.items()},
            "n_fit": n_fit,
            "n_check": n_check,
            "gap_steps": gap_steps if n_check else 0,
            "pulse_times": has_pulses,
            "rule_sets": list(rule_sets),
            "noise": noise.as_dict(),
        }
        return model, report

    def save(self, path: str | Path) -> None:
        """Write the model (variances, rules, settings) as one torch file, atomically."""
        import torch

        from vo.artifacts import atomic_path

        payload = {
            "format": "anfis-vo.fuzzy_kalman/1",
            "noise": self.noise.as_dict(),
            "smooth": self.smooth,
            "ridge": self.ridge,
            "max_speed_mps": self.max_speed_mps,
            "vo_rules": self.vo_rules.to_spec(),
            "tacho_rules": None if self.tacho_rules is None else self.tacho_rules.to_spec(),
        }
        with atomic_path(path, make_parents=True) as tmp, tmp.open("wb") as fh:
            torch.save(payload, fh)

    @classmethod
    def load(cls, path: str | Path) -> FuzzyKalman:
        """Read a model written by :meth:`save`.

        Raises:
            FusionError: If the file is missing or not such a model (the path is named).
        """
        import torch

        from anfis_torch import ANFIS

        try:
            payload = torch.load(Path(path), weights_only=False)
        except (OSError, RuntimeError, EOFError) as exc:
            raise FusionError(f"{path}: cannot read a fuzzy_kalman model: {exc}") from None
        if not isinstance(payload, dict) or payload.get("format") != "anfis-vo.fuzzy_kalman/1":
            raise FusionError(f"{path}: not a fuzzy_kalman model (anfis-vo.fuzzy_kalman/1)")
        tacho = payload["tacho_rules"]
        return cls(
            StepNoise(**payload["noise"]),
            bool(payload["smooth"]),
            ANFIS.from_spec(payload["vo_rules"]),
            None if tacho is None else ANFIS.from_spec(tacho),
            float(payload["ridge"]),
            float(payload["max_speed_mps"]),
        )


def _scales(weights: np.ndarray, log_constants: np.ndarray) -> np.ndarray:
    """The noise multipliers: exp of the rules' output (firing-weighted constants)."""
    return np.exp(np.clip(weights @ log_constants, -_LOG_SCALE_LIMIT, _LOG_SCALE_LIMIT))


def _constants(model: Any) -> np.ndarray:
    return model.consequents.detach().to("cpu").double().numpy()[:, -1].copy()


def _set_constants(model: Any, values: np.ndarray) -> None:
    import torch

    with torch.no_grad():
        model.consequents[:, -1] = torch.as_tensor(values, dtype=model.consequents.dtype)


def fuse(
    signals: Signals,
    method: FusionMethod | str,
    *,
    model: Any = None,
    inputs: tuple[str, ...] = INPUT_NAMES,
    interval: int = 15,
    moving_factor: int = 10,
    noise: StepNoise | None = None,
    bounds: AnfisBounds | None = None,
    invalid_steps: Literal["tacho", "keep"] = "tacho",
) -> np.ndarray:
    """The fused translation per step, v_F in metres (paper Eq. 5 or a baseline).

    Args:
        signals: Per-step signals (:func:`vo.signals.compute_signals`); ``v_gt`` is not used.
        method: A :class:`FusionMethod` or its value.
        model: The trained ANFIS (``anfis_torch.ANFIS`` or an exported module with the same
            call) for ``"anfis"``; the :class:`FuzzyKalman` for ``"fuzzy_kalman"``.
        inputs: ``"anfis"``: the signals fed to the model, in its input order (the model's
            training columns; default the paper's (omega_vo, v_vo, v_tacho)).
        interval: ``"scale_window"``: Delta delta in steps (default 15 = 1 s at 15 Hz).
        moving_factor: ``"scale_window"``: Delta k / Delta delta (the paper's 10).
        noise: ``"kalman_filter"`` / ``"kalman_smoother"``: the variances (default: tuned on
            the whole recording by :func:`vo.kalman.tune_noise`; pass those of the training
            part to keep the test route unseen).
        bounds: ``"anfis"``: see :class:`AnfisBounds` (default on).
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
    elif m in (FusionMethod.KALMAN_FILTER, FusionMethod.KALMAN_SMOOTHER):
        if signals.v_vo_scaled is None:
            raise FusionError(f"method {m.value!r} needs signals.v_vo_scaled")
        tacho = np.cumsum(signals.v_tacho)
        if noise is None:
            noise = tune_noise(signals.v_vo_scaled, signals.valid_mask, tacho)
        v = filter_steps(
            signals.v_vo_scaled,
            signals.valid_mask,
            tacho,
            noise,
            smooth=m is FusionMethod.KALMAN_SMOOTHER,
        )
        v = np.maximum(v, 0.0)
    elif m is FusionMethod.FUZZY_KALMAN:
        if not isinstance(model, FuzzyKalman):
            raise FusionError("method 'fuzzy_kalman' needs model=FuzzyKalman (FuzzyKalman.fit)")
        v = model(signals)
    else:
        v, _ = anfis_steps(signals, model, tuple(inputs), bounds)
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
