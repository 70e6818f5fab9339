"""Odometry as it happens: a causal, frame-by-frame odometer (VO + wheel + trained fusion).

:class:`Odometer` takes the measurements of a vehicle in time order -- images with their
times, tachometer pulses (or cumulative wheel distance), differential-drive encoder ticks, yaw
rates, GPS fixes -- and after each image returns the fused pose, the fused step v_F and the
step's flags (:class:`OdometryStep`). It computes, one step at a time, what the pipeline computes
over a whole recording in causal mode (``signals.scale_window_align=trailing``), with the same
functions: the OpenCV front end (:class:`vo.reconstruct.opencv.OpenCVTracker`), the per-step
signals (Eqs. 1-4, the causal heading threshold :class:`vo.signals.StepThreshold`, the trailing
scale :class:`vo.signals.TrailingScale`, the causal pulse timing
:func:`vo.sensors.wheel.causal_pulse_distance`), the fuzzy Kalman's per-step noise and the
Kalman filter step (:func:`vo.kalman.kalman_step`), and the route (:func:`vo.route.route_step`).

Late VO poses. The front end gives some frames a pose only later: on initialising it locates
the frames between its reference and the initial frame, and the batch run bridges frames it
could not track (`vo.reconstruct.bridge_invalid_poses`). Such frames are reported at their own
time on the wheel alone (``wheel_only``); when the next pose arrives, the odometer goes back to
its state at the last frame with a pose, bridges the gap as the batch run does and fuses the
gap's steps again (``revised``), so from that frame on its state equals the pipeline's. Gaps
longer than ``max_replay_frames`` are not revised beyond that many frames (bounded memory and
time); there the route holds its heading (or follows the gyro / encoders) and differs from the
offline bridge.

Keyframe revisions. The front end's local mapping of a new keyframe (bundle adjustment and
the rest) runs by default after the image's answer, in a worker thread, while the odometer
waits for the next measurement (``mapping="deferred"``; ``"inline"`` maps first and answers
later, in one thread). The keyframe image is then answered at its PnP pose
(``is_provisional``); the next image joins the mapping, and its step is fused from the refined
pose as a late pose is (``is_revised``), so from that image on the state is the one of
``"inline"`` and of the pipeline, bit for bit. At the end of a recording :meth:`Odometer.finish`
waits for the last mapping and answers the last image again.

GPS never enters the estimate (the fusion is trained without it, STYLE.md §3); the last fix is
passed through in each step for logging and evaluation.

Example:
    >>> import numpy as np
    >>> from vo.odometer import Odometer, TachometerModel
    >>> K = np.array([[350.0, 0, 336], [0, 350.0, 188], [0, 0, 1]])
    >>> odo = Odometer(K, TachometerModel(magnets=8, tyre_diameter_m=0.632))
    >>> odo.add_pulses([0.01, 0.05])
    >>> step = odo.add_image(0.0, np.zeros((376, 672), np.uint8))
    >>> step.index, step.x_m, step.is_vo_valid
    (0, 0.0, False)
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vo.errors import VoError
from vo.kalman import INITIAL_STATE, KalmanState, StepNoise, kalman_step
from vo.route import RoutePose, route_step
from vo.signals import StepThreshold, TrailingScale, wrap_angle

if TYPE_CHECKING:
    from vo.fusion import FuzzyKalman
    from vo.reconstruct.opencv import FrameResult, Mapping, OpenCVOptions

__all__ = [
    "DiffDriveModel",
    "OdometerError",
    "Odometer",
    "OdometryStep",
    "OutOfOrderError",
    "TachometerModel",
]


class OdometerError(VoError, ValueError):
    """A measurement the odometer cannot take (named sensor and value)."""


class OutOfOrderError(OdometerError):
    """A measurement older than the last one of its sensor: nothing is reordered silently."""


@dataclass(frozen=True)
class TachometerModel:
    """A Hall tachometer on the wheel rim (the car): ``pi * tyre_diameter_m / magnets`` per pulse.

    Attributes:
        magnets: magnets on the rim (pulses per revolution).
        tyre_diameter_m: tyre diameter, m.
        reads: what the sensor delivers: "pulses" (pulse times, :meth:`Odometer.add_pulses`)
            or "distance" (cumulative distance readings, :meth:`Odometer.add_distance`).
    """

    magnets: int = 8
    tyre_diameter_m: float = 0.632
    reads: Literal["pulses", "distance"] = "pulses"

    @property
    def pulse_m(self) -> float:
        """Metres per pulse."""
        from vo.sensors.wheel import pulse_spacing_m

        return pulse_spacing_m(self.magnets, self.tyre_diameter_m)


@dataclass(frozen=True)
class DiffDriveModel:
    """Wheel encoders of a differential-drive robot (with an optional gyro).

    The distance is the mean of the two wheels' rolled distances; the yaw change is their
    difference over the track (used only where the VO has no rotation).

    Attributes:
        ticks_per_rev: encoder ticks per wheel revolution.
        wheel_radius_m: wheel radius, m.
        track_m: distance between the two wheels' contact points, m.
    """

    ticks_per_rev: float
    wheel_radius_m: float
    track_m: float

    @property
    def tick_m(self) -> float:
        """Metres rolled per tick."""
        return 2.0 * math.pi * self.wheel_radius_m / self.ticks_per_rev


@dataclass(frozen=True)
class OdometryStep:
    """The odometer's answer to one image.

    Step ``index`` runs from image ``index - 1`` to image ``index`` (image 0 has no step: its
    values are 0). The route starts at the origin with heading 0 (the estimator knows no world
    pose), X right and Z forward of the first camera seen from above.

    Attributes:
        index: the image's index (0, 1, ...).
        time_s: its time, s.
        x_m: fused position X, m.
        z_m: fused position Z, m.
        heading_rad: heading of the last step (Eq. 8), rad, not wrapped.
        v_fused_m: fused step length v_F, m.
        omega_rad: the step's rotation, rad (omega_O; the gyro's or encoders' where the VO has
            none).
        v_tacho_m: the tachometer's counted step, m.
        v_vo_scaled_m: the VO step through the trailing scale, m (0 without VO).
        distance_m: fused distance since image 0, m.
        vo_status: the front end's outcome for this image (`FrameStatus` value, or "dropped").
        is_vo_valid: whether the step's VO inputs are measurements (else it is on the wheel).
        is_revised: whether this image gave earlier frames a VO pose, or a final one, and the
            odometer fused their steps again (the pose jumps to the revised route).
        is_provisional: whether this image's VO pose is the front end's PnP pose of a new
            keyframe whose mapping (bundle adjustment) runs after this answer: the next image's
            step is fused from the refined pose and says ``is_revised``.
        is_clipped: whether v_F was clipped to ``[0, max speed * step duration]``.
        gps_xz_m: the last GPS fix as received (not used by the estimate), or None.
    """

    index: int
    time_s: float
    x_m: float
    z_m: float
    heading_rad: float
    v_fused_m: float
    omega_rad: float
    v_tacho_m: float
    v_vo_scaled_m: float
    distance_m: float
    vo_status: str
    is_vo_valid: bool
    is_revised: bool = False
    is_provisional: bool = False
    is_clipped: bool = False
    gps_xz_m: tuple[float, float] | None = None

    @property
    def is_wheel_only(self) -> bool:
        """Whether the step was bridged on the wheel alone (VO lost, blank, dropped, waiting)."""
        return not self.is_vo_valid


# ----------------------------------------------------------------------------- the fusion state


@dataclass(eq=False)
class _Frame:
    """What the odometer keeps of one image until its VO pose is final."""

    index: int
    time_s: float
    counted_m: float  # tachometer's counted distance at the image, m
    timed_m: float  # pulse-timed (causal) distance, m (the counted one without pulse times)
    interval_s: float | None  # pulse interval at the image, s (None without pulse times)
    yaw_rad: float  # gyro / encoder yaw since the start, rad (0 without one)
    status: str
    xz: tuple[float, float] | None = None  # VO position (measured or bridged), VO units
    is_valid: bool = False  # the VO pose is a measurement
    is_final: bool = False  # ... and the front end will not revise it
    inliers: int = 0
    T: np.ndarray | None = None  # (4, 4) camera-to-world, measured frames only


@dataclass
class _Fusion:
    """The causal per-step state: everything step k needs from steps 0 .. k - 1."""

    threshold: StepThreshold
    scale: TrailingScale
    kalman: KalmanState = INITIAL_STATE
    pose: RoutePose = RoutePose(0.0, 0.0, 0.0)
    k: int = 0  # the next step's index
    prev: _Frame | None = None  # the last frame
    prev_valid2: bool = False  # validity of the frame before it
    heading: float | None = None  # last defined VO heading (Eqs. 2-3), None before any motion
    tacho_sum: float = 0.0  # cumulative counted tachometer distance since image 0, m
    timed0: float = 0.0  # pulse-timed distance at image 0, m
    distance: float = 0.0  # fused distance, m
    last: dict[str, Any] = field(default_factory=dict)  # the last step's values

    def clone(self) -> _Fusion:
        th = StepThreshold(self.threshold.fraction, self.threshold.capacity)
        th.sorted, th.order = list(self.threshold.sorted), deque(self.threshold.order)
        sc = TrailingScale(self.scale.window.maxlen or 1)
        sc.window = deque(self.scale.window, sc.window.maxlen)
        sc.ratio, sc.max_vo = self.scale.ratio, self.scale.max_vo
        return _Fusion(
            th,
            sc,
            self.kalman,
            self.pose,
            self.k,
            self.prev,
            self.prev_valid2,
            self.heading,
            self.tacho_sum,
            self.timed0,
            self.distance,
            dict(self.last),
        )


class Odometer:
    """A causal odometer: VO, wheel and (optionally) a trained fuzzy Kalman fusion.

    Args:
        K: (3, 3) camera matrix, pixels (``Intrinsics.K``).
        wheel: the wheel sensor: :class:`TachometerModel` (pulses or cumulative distance) or
            :class:`DiffDriveModel` (encoder ticks).
        vo_options: the OpenCV front end's settings (default `OpenCVOptions()`).
        fusion: a trained :class:`vo.fusion.FuzzyKalman` (``fuzzy_kalman.pt`` of a pipeline
            run, :meth:`from_run`); it runs as a filter even if it was trained as a smoother.
            None: the plain Kalman filter with ``noise`` where given, else the trailing-scaled
            VO step (baseline C), the tachometer where the VO has none.
        noise: the plain filter's variances (used only without ``fusion``).
        distortion: OpenCV distortion coefficients (default none).
        scale_window_steps: steps of the trailing tachometer / VO scale window.
        min_step_fraction: the heading threshold's fraction of the median VO step.
        max_speed_mps: fused steps are clipped to ``[0, max_speed_mps * step duration]``
            (the fusion's own limit where one is given).
        max_replay_frames: the longest gap whose steps are fused again once the VO has poses
            for it (see the module docstring).
        mapping: where the front end's keyframe mapping runs (`vo.reconstruct.opencv.Mapping`):
            ``"deferred"`` (after the answer, in a worker thread: a keyframe image is answered
            at its PnP pose, ``is_provisional``, and revised at the next image) or ``"inline"``
            (before the answer, no thread). The revised steps are the same in both.

    Raises:
        OdometerError: on bad settings.
    """

    def __init__(
        self,
        K: np.ndarray,
        wheel: TachometerModel | DiffDriveModel,
        *,
        vo_options: OpenCVOptions | None = None,
        fusion: FuzzyKalman | None = None,
        noise: StepNoise | None = None,
        distortion: np.ndarray | None = None,
        scale_window_steps: int = 150,
        min_step_fraction: float = 0.05,
        max_speed_mps: float = 60.0,
        max_replay_frames: int = 300,
        mapping: Mapping = "deferred",
    ) -> None:
        from vo.reconstruct.opencv import OpenCVOptions, OpenCVTracker, _thread_budget

        if not isinstance(wheel, TachometerModel | DiffDriveModel):
            raise OdometerError(f"wheel: a TachometerModel or DiffDriveModel, got {wheel!r}")
        if int(scale_window_steps) != scale_window_steps or scale_window_steps < 1:
            raise OdometerError(f"scale_window_steps: a positive integer, got {scale_window_steps}")
        if max_replay_frames < 1:
            raise OdometerError(f"max_replay_frames: >= 1, got {max_replay_frames}")
        self.options = OpenCVOptions() if vo_options is None else vo_options
        self.wheel = wheel
        self.fusion = fusion
        self.noise = noise
        self.max_speed_mps = fusion.max_speed_mps if fusion is not None else float(max_speed_mps)
        self.max_replay_frames = int(max_replay_frames)
        dist = np.zeros(5) if distortion is None else np.asarray(distortion, np.float64)
        # process-wide OpenCV / BLAS settings, as run_opencv sets them for a batch run, held
        # until close()
        self._budget = contextlib.ExitStack()
        self._budget.enter_context(_thread_budget(self.options))
        self.tracker = OpenCVTracker(np.asarray(K, np.float64), dist, self.options, mapping=mapping)
        self._state = _Fusion(StepThreshold(min_step_fraction), TrailingScale(scale_window_steps))
        self._provisional: _Fusion | None = None
        self._log: list[_Frame] = []  # frames since the last one with a final VO pose
        self._anchor: _Frame | None = None  # that frame
        self._frame_of: dict[int, _Frame] = {}  # tracker index -> frame, for the log
        # sensor buffers (per sensor, times non-decreasing)
        self._pulses: deque[float] = deque()
        self._n_pulses = 0
        self._pulse_a = self._pulse_b = 0.0
        self._distance: tuple[float, float] | None = None  # (time, cumulative m)
        self._distance_last = -math.inf
        self._distances: deque[tuple[float, float]] = deque()
        self._ticks: deque[tuple[float, float, float]] = deque()
        self._ticks_now: tuple[float, float] | None = None
        self._gyro: deque[tuple[float, float]] = deque()
        self._gyro_last: tuple[float, float] | None = None  # (time, rate)
        self._yaw = 0.0
        self._yaw_time: float | None = None
        self._gps: tuple[float, float] | None = None
        self._last_time: dict[str, float] = {}
        self._n_images = 0
        self._last: _Frame | None = None  # the last image's frame

    # -- construction from a pipeline run --------------------------------------------------------

    @classmethod
    def from_run(
        cls,
        run_dir: str | Path,
        K: np.ndarray,
        wheel: TachometerModel,
        *,
        frame_period_s: float = 1.0 / 15.0,
        **kwargs: Any,
    ) -> Odometer:
        """An odometer with the fusion and settings a pipeline run exported.

        Reads ``RUN_DIR/fuzzy_kalman.pt`` and, from ``RUN_DIR/config_resolved.yaml``, the VO
        options (``vo.options``; the focal draw ``vo.draw`` is applied to K), the scale window
        (``signals.scale_window_s`` over ``frame_period_s``, the recording's median frame
        interval, as the pipeline rounds it) and the heading threshold
        (``signals.min_step_fraction``). Keywords override.

        Raises:
            OdometerError: if the folder is not a pipeline run or its VO backend is not opencv.
        """
        import yaml

        from vo.fusion import FuzzyKalman
        from vo.reconstruct import backend_options

        run_dir = Path(run_dir)
        path = run_dir / "config_resolved.yaml"
        try:
            cfg = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise OdometerError(f"{path}: not a pipeline run's config: {exc}") from None
        vo_cfg, sig = cfg.get("vo", {}), cfg.get("signals", {})
        if vo_cfg.get("backend", "opencv") != "opencv":
            raise OdometerError(f"{path}: vo.backend={vo_cfg.get('backend')!r}; needs opencv")
        options = backend_options(
            "opencv", dict(vo_cfg.get("options") or {}), show_progress=False, source="vo.options"
        )
        K = np.array(K, dtype=np.float64)
        draw = int(vo_cfg.get("draw", 0) or 0)
        if draw:
            from vo.reconstruct import FOCAL_DRAW_STEP

            K[0, 0] *= 1.0 + FOCAL_DRAW_STEP * draw
            K[1, 1] *= 1.0 + FOCAL_DRAW_STEP * draw
        window_s = float(sig.get("scale_window_s", 10.0))
        settings: dict[str, Any] = {
            "vo_options": options,
            "fusion": FuzzyKalman.load(run_dir / "fuzzy_kalman.pt"),
            "scale_window_steps": max(1, int(round(window_s / frame_period_s))),
            "min_step_fraction": float(sig.get("min_step_fraction", 0.05)),
        }
        settings.update(kwargs)
        return cls(K, wheel, **settings)

    # -- measurements ---------------------------------------------------------------------------

    def _check_time(self, sensor: str, time_s: float, *, strict: bool = False) -> float:
        t = float(time_s)
        if not math.isfinite(t):
            raise OdometerError(f"{sensor}: time {time_s!r} is not finite")
        last = self._last_time.get(sensor)
        if last is not None and (t < last or (strict and t == last)):
            raise OutOfOrderError(
                f"{sensor}: time {t!r} s does not follow the last {sensor} time {last!r} s; "
                "measurements must arrive in time order"
            )
        self._last_time[sensor] = t
        return t

    def add_pulses(self, times_s: Any) -> None:
        """Tachometer pulse times, s (each sensor's times non-decreasing).

        A pulse counts for the images at or after its time; pulses may arrive ahead of them.
        """
        if not isinstance(self.wheel, TachometerModel) or self.wheel.reads != "pulses":
            raise OdometerError("pulses: the wheel model is not a TachometerModel reading pulses")
        for t in np.atleast_1d(np.asarray(times_s, dtype=np.float64)).tolist():
            self._pulses.append(self._check_time("tachometer pulses", t))

    def add_distance(self, time_s: float, distance_m: float) -> None:
        """A cumulative wheel distance reading, m (non-decreasing).

        The last reading at or before an image is its distance (the capture format records one
        per image).
        """
        t = self._check_time("wheel distance", time_s)
        d = float(distance_m)
        if not math.isfinite(d) or d < self._distance_last:
            raise OdometerError(
                f"wheel distance: {d!r} m at {t!r} s after {self._distance_last!r} m; a wheel "
                "counts rolled distance, which does not decrease"
            )
        self._distance_last = d
        self._distances.append((t, d))

    def add_encoders(self, time_s: float, left_ticks: float, right_ticks: float) -> None:
        """Cumulative encoder ticks of the left and right wheel (:class:`DiffDriveModel`)."""
        if not isinstance(self.wheel, DiffDriveModel):
            raise OdometerError("encoders: the wheel model is not a DiffDriveModel")
        t = self._check_time("encoders", time_s)
        self._ticks.append((t, float(left_ticks), float(right_ticks)))

    def add_gyro(self, time_s: float, yaw_rate_rad_s: float) -> None:
        """A yaw rate about the vertical axis, rad/s (left turn positive, as omega)."""
        t = self._check_time("gyro", time_s)
        self._gyro.append((t, float(yaw_rate_rad_s)))

    def add_gps(self, time_s: float, xz_m: tuple[float, float]) -> None:
        """A GPS fix in a local metric frame, m; passed through, never fused (module docstring)."""
        self._check_time("gps", time_s)
        x, z = (float(v) for v in xz_m)
        self._gps = (x, z)

    # -- the wheel at an image time ---------------------------------------------------------------

    def _wheel_at(self, t: float) -> tuple[float, float, float | None, float]:
        """(counted m, timed m, pulse interval s or None, yaw rad) at image time t."""
        from vo.sensors.wheel import causal_pulse_distance

        while self._pulses and self._pulses[0] <= t:
            self._pulse_b, self._pulse_a = self._pulse_a, self._pulses.popleft()
            self._n_pulses += 1
        while self._distances and self._distances[0][0] <= t:
            self._distance = self._distances.popleft()
        while self._ticks and self._ticks[0][0] <= t:
            _, left, right = self._ticks.popleft()
            if self._ticks_now is not None and isinstance(self.wheel, DiffDriveModel):
                dl, dr = left - self._ticks_now[0], right - self._ticks_now[1]
                self._yaw += (dr - dl) * self.wheel.tick_m / self.wheel.track_m
            self._ticks_now = (left, right)
        while self._gyro and self._gyro[0][0] <= t:
            tg, rate = self._gyro.popleft()
            if self._gyro_last is not None:
                self._yaw += self._gyro_last[1] * (tg - self._gyro_last[0])
            self._gyro_last = (tg, rate)
        yaw = self._yaw
        if self._gyro_last is not None:  # the last rate held up to the image time
            yaw += self._gyro_last[1] * (t - self._gyro_last[0])
        if isinstance(self.wheel, DiffDriveModel):
            left, right = self._ticks_now or (0.0, 0.0)
            d = 0.5 * (left + right) * self.wheel.tick_m
            return d, d, None, yaw
        if self.wheel.reads == "pulses":
            p = self.wheel.pulse_m
            counted = float(self._n_pulses) * p
            timed, interval = causal_pulse_distance(
                t, self._n_pulses, self._pulse_a, self._pulse_b, p
            )
            return counted, float(timed), float(interval), yaw
        if self._distance is None:
            raise OdometerError(f"image at {t!r} s: no wheel distance reading at or before it")
        return self._distance[1], self._distance[1], None, yaw

    # -- images ---------------------------------------------------------------------------------

    def add_image(self, time_s: float, image: np.ndarray | None) -> OdometryStep:
        """The next image (gray uint8 (H, W), or None for a frame dropped unprocessed).

        Returns:
            The fused pose and step of this image (:class:`OdometryStep`).

        Raises:
            OutOfOrderError: if the time is not after the last image's.
        """
        t = self._check_time("image", time_s, strict=True)
        counted, timed, interval, yaw = self._wheel_at(t)
        if image is None:
            result = self.tracker.skip(t)
        else:
            result = self.tracker.process(image, t, start_mapping=False)
        frame = _Frame(
            self._n_images, t, counted, timed, interval, yaw, result.status.value, None, False
        )
        self._n_images += 1
        self._frame_of[result.index] = frame
        revised = self._take(frame, result)
        live = {id(f) for f in self._log}
        self._frame_of = {j: f for j, f in self._frame_of.items() if id(f) in live}
        self._last = frame
        state = self._provisional if self._provisional is not None else self._state
        answer = self._answer(frame, state, revised, result.is_provisional)
        self.tracker.start_mapping()  # after the answer: the worker does not slow it down
        return answer

    def finish(self) -> OdometryStep | None:
        """Wait for the front end's pending keyframe mapping (the end of a recording).

        Returns:
            The last image's step again, fused from its refined pose (``is_revised``), if its
            pose was provisional; else None.

        Raises:
            vo.reconstruct.opencv.MappingError: if that mapping failed.
        """
        located = self.tracker.flush()
        if not any(j in self._frame_of for j in located) or self._last is None:
            return None
        self._revise(located)
        revised = self._settle(None)
        state = self._provisional if self._provisional is not None else self._state
        return self._answer(self._last, state, revised, False)

    def _take(self, frame: _Frame, result: FrameResult) -> bool:
        """Fold the front end's result into the fusion; returns whether steps were revised."""
        from vo.reconstruct.opencv import _invert

        for j, count in result.n_inliers.items():
            if j in self._frame_of:
                self._frame_of[j].inliers = count
        self._revise(result.located)
        if result.pose is not None:
            frame.T, frame.is_valid = _invert(*result.pose), True
            frame.is_final = not result.is_provisional
            if result.is_provisional:  # fused now at its PnP pose, again once it is refined
                frame.xz = (float(frame.T[0, 3]), float(frame.T[2, 3]))
        self._log.append(frame)
        return self._settle(frame)

    def _revise(self, located: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """Final poses the front end gives frames of the log only now (initialising, mapping)."""
        from vo.reconstruct.opencv import _invert

        for j, (R, t) in located.items():
            if j in self._frame_of:
                f = self._frame_of[j]
                f.T, f.is_valid, f.is_final = _invert(R, t), True, True

    def _settle(self, current: _Frame | None) -> bool:
        """Fuse the log up to its last frame with a final pose into the state.

        Frames after that one (no pose yet, or a provisional one) are fused into a provisional
        copy of the state, which answers until their poses are final. Returns whether frames
        already answered (all but `current`) were fused again.
        """
        final = [n for n, f in enumerate(self._log) if f.is_final]
        if not final:
            if self._provisional is None:
                self._provisional = self._state.clone()
            self._step(self._provisional, self._log[-1])
            if len(self._log) > self.max_replay_frames:
                # too long a gap to revise: its oldest frame is final as it was fused
                old = self._log.pop(0)
                self._step(self._state, old)
            return False
        done, self._log = self._log[: final[-1] + 1], self._log[final[-1] + 1 :]
        # a final pose after frames without one: bridge them as the batch run does
        from vo.reconstruct.types import bridge_invalid_poses

        rows = ([self._anchor] if self._anchor is not None else []) + done
        valid = np.array([f.is_valid for f in rows])
        T = np.stack([f.T if f.T is not None else np.eye(4) for f in rows])
        T = bridge_invalid_poses(np.array([f.time_s for f in rows]), T, valid)
        for f, Tf in zip(rows, T, strict=True):
            f.xz = (float(Tf[0, 3]), float(Tf[2, 3]))
        revised = any(f is not current for f in done)
        self._provisional = None
        for f in done:
            self._step(self._state, f)
        self._anchor = done[-1]
        if self._log:
            self._provisional = self._state.clone()
            for f in self._log:
                self._step(self._provisional, f)
        return revised

    def _step(self, s: _Fusion, f: _Frame) -> None:
        """Fuse the step from `s.prev` to frame `f` into `s` (or start at image 0)."""
        prev = s.prev
        if prev is None:  # image 0: no step yet
            s.prev, s.timed0 = f, f.timed_m
            s.last = {"v": 0.0, "omega": 0.0, "v_tacho": 0.0, "v_scaled": 0.0, "valid": False}
            return
        k = s.k
        pair_valid = prev.is_valid and f.is_valid
        step_valid = pair_valid and (k == 0 or s.prev_valid2)
        if prev.xz is not None and f.xz is not None:
            dx = np.float64(f.xz[0]) - np.float64(prev.xz[0])
            dz = np.float64(f.xz[1]) - np.float64(prev.xz[1])
            v_vo = float(np.hypot(dx, dz))
        else:
            dx = dz = np.float64(0.0)
            v_vo = 0.0
        # Eqs. 2-4 with the causal threshold (vo.signals.headings / vo_steps, one step)
        min_step = s.threshold.step(v_vo, pair_valid)
        heading = s.heading
        if v_vo > min_step:
            heading = float(wrap_angle(np.arctan2(dz, dx)))
        if k == 0 or s.heading is None or heading is None:
            omega = 0.0
        else:
            omega = float(wrap_angle(heading - s.heading))
        if f.xz is None or prev.xz is None:  # no VO rotation: the gyro or encoders, if any
            omega = f.yaw_rad - prev.yaw_rad
        v_tacho = f.counted_m - prev.counted_m
        v_scaled = s.scale.step(v_vo, v_tacho, step_valid)
        s.tacho_sum += v_tacho
        v, clipped = self._fuse(s, k, v_scaled, step_valid, v_tacho, f, prev, omega)
        s.pose = route_step(s.pose, v, omega)
        s.distance += v
        s.prev_valid2 = prev.is_valid
        s.prev, s.heading, s.k = f, heading, k + 1
        s.last = {
            "v": v,
            "omega": omega,
            "v_tacho": v_tacho,
            "v_scaled": v_scaled if step_valid else 0.0,
            "valid": step_valid,
            "clipped": clipped,
        }

    def _fuse(
        self,
        s: _Fusion,
        k: int,
        v_scaled: float,
        step_valid: bool,
        v_tacho: float,
        f: _Frame,
        prev: _Frame,
        omega: float,
    ) -> tuple[float, bool]:
        """v_F of step k (`vo.fusion.fuse` of the configured method, one step)."""
        fusion = self.fusion
        if fusion is None and self.noise is None:
            return (v_scaled if step_valid else v_tacho), False
        if fusion is not None:
            from vo.fusion import noise_features

            noise = fusion.noise
            interval = None if f.interval_s is None else np.array([f.interval_s])
            if fusion.uses_pulse_times and interval is None:
                raise OdometerError(
                    "this fuzzy_kalman was trained on pulse-timed tachometer distances; the "
                    "odometer gets no tachometer pulses (add_pulses)"
                )
            vo_x, tacho_x = noise_features(
                np.array([min(prev.inliers, f.inliers)], np.float64),
                np.array([omega]),
                interval if fusion.uses_pulse_times else None,
            )
            vo_scale, tacho_scale = fusion.feature_scales(vo_x, tacho_x)
            r_vo = noise.r_vo * float(vo_scale[0])
            r_t = noise.r_tacho * (1.0 if tacho_scale is None else float(tacho_scale[0]))
            c = (f.timed_m - s.timed0) if fusion.uses_pulse_times else s.tacho_sum
        else:
            noise = self.noise
            r_vo, r_t, c = noise.r_vo, noise.r_tacho, s.tacho_sum
        ok = step_valid and math.isfinite(v_scaled)
        _, s.kalman, _ = kalman_step(
            s.kalman, k, float(v_scaled), ok, float(c), float(noise.q), r_vo, r_t
        )
        v = s.kalman[1]
        if fusion is not None:
            top = self.max_speed_mps * (f.time_s - prev.time_s)
            out = float(np.clip(v, 0.0, top))
        else:
            out = max(v, 0.0)
        clipped = out != v
        if not step_valid:
            return v_tacho, False
        return out, clipped

    def _answer(self, frame: _Frame, s: _Fusion, revised: bool, provisional: bool) -> OdometryStep:
        last = s.last
        return OdometryStep(
            index=frame.index,
            time_s=frame.time_s,
            x_m=s.pose.x,
            z_m=s.pose.z,
            heading_rad=s.pose.heading_rad,
            v_fused_m=float(last.get("v", 0.0)),
            omega_rad=float(last.get("omega", 0.0)),
            v_tacho_m=float(last.get("v_tacho", 0.0)),
            v_vo_scaled_m=float(last.get("v_scaled", 0.0)),
            distance_m=s.distance,
            vo_status=frame.status,
            is_vo_valid=bool(last.get("valid", False)),
            is_revised=revised,
            is_provisional=provisional,
            is_clipped=bool(last.get("clipped", False)),
            gps_xz_m=self._gps,
        )

    def close(self) -> None:
        """Join and stop the front end's mapping thread; restore the OpenCV / BLAS settings.

        Raises:
            vo.reconstruct.opencv.MappingError: if the pending keyframe mapping failed.
        """
        try:
            self.tracker.close()
        finally:
            self._budget.close()
