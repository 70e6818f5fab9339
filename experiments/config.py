"""Dataclass schemas of every config group, registered in Hydra's ConfigStore (STYLE §6).

Each YAML file under `experiments/conf/<group>/` (shipped with the package, so an installed
wheel runs; the entry points read it as :data:`CONFIG_PATH`) starts its defaults list with the
group's schema (`base_<group>`; `base_vo_<backend>` for the `vo` group), so a mistyped key or a
value of the wrong type fails when the config is composed, not halfway through a run. Closed
choices are enums; OmegaConf turns the strings of the YAML files and of command-line overrides
into them (and rejects anything else). The schemas of the VO backends' options and of the drive
generator's settings are generated from the library's own dataclasses, so a field added there is
a config field with no change here.

The primary configs are `pipeline.yaml` (schema `PipelineConfig`), `table2.yaml`
(`Table2Config`) and `robot.yaml` (`RobotConfig`). Library functions never see these objects:
`experiments/` reads the fields and passes plain typed arguments.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import math
import typing
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf, open_dict

from anfis_torch import training_methods
from anfis_torch.lstsq import RidgeTarget
from anfis_torch.membership import MF_TYPES
from anfis_torch.train import PremiseSpace
from vo.artifacts import PROJECT_PACKAGES, code_digest, stage_key
from vo.reconstruct import BACKENDS
from vo.robot import HeadingSource, PoseSource, ScaleVariant
from vo.signals import WindowAlign
from vo.synth import DriveConfig as SynthDriveConfig

#: The Hydra config folder, shipped inside the package (`experiments/conf/`).
CONFIG_DIR = Path(__file__).resolve().with_name("conf")
#: `config_path` of the entry points: the package's config folder, found by import (not by a
#: path relative to a source checkout), so an installed wheel runs from any folder.
CONFIG_PATH = "pkg://experiments.conf"


class ConfigError(ValueError):
    """A composed config that cannot run; the message names the field."""


class _Choice(str, enum.Enum):
    """A closed choice whose string (also in interpolations, e.g. output paths) is its value."""

    def __str__(self) -> str:
        return str(self.value)


# The MF types the config accepts are exactly the keys of the library's registry (one place per
# concept): a ninth registered type is accepted with no change here.
MFTypeName = _Choice("MFTypeName", {name: name for name in sorted(MF_TYPES)})
MFTypeName.__doc__ = "A membership-function type of `anfis_torch.membership.MF_TYPES` (MATLAB)."

#: The MF types of the paper's Table 2, in its row order: the `sweep` group sweeps them and the
#: gathered table lists them in this order.
PAPER_MF_TYPES: tuple[str, ...] = (
    *("trimf", "trapmf", "gbellmf", "gaussmf", "gauss2mf", "pimf", "dsigmf", "psigmf"),
)
#: MFs per input of the paper's Table 2.
PAPER_N_MFS: tuple[int, ...] = (3, 4)
if not set(PAPER_MF_TYPES) <= set(MF_TYPES):  # a renamed registry entry is caught at import
    raise ImportError(f"PAPER_MF_TYPES: {sorted(set(PAPER_MF_TYPES) - set(MF_TYPES))} unknown")

# The backends are the keys of the library's table, the training methods its list.
VoBackend = _Choice("VoBackend", {name: name for name in BACKENDS})
VoBackend.__doc__ = "A key of `vo.reconstruct.BACKENDS`."
TrainingMethod = _Choice("TrainingMethod", {name: name for name in training_methods()})
TrainingMethod.__doc__ = (
    "`hybrid` (MATLAB's anfis) or a torch.optim optimiser (`anfis_torch.training_methods`)."
)
for _enum in (MFTypeName, VoBackend, TrainingMethod):  # picklable (joblib workers) by module name
    _enum.__module__ = __name__


def _literal_choice(name: str, values: tuple[str, ...]) -> type[enum.Enum]:
    choice = _Choice(name, {value: value for value in values})
    choice.__module__ = __name__
    globals()[name] = choice
    return choice


def structured_twin(source: type, name: str, *, exclude: Collection[str] = ()) -> type:
    """A config schema with the fields, types and defaults of the dataclass `source`.

    The library's option dataclasses are frozen (a frozen dataclass makes a read-only config, which
    no override could set) and may use `Literal` choices (which OmegaConf does not know); the twin
    is a mutable dataclass of the same fields with each `Literal` turned into an enum of its
    values. It is made a name of this module, so configs holding it pickle (joblib workers).

    Args:
        source: the library's dataclass.
        name: the twin's class name.
        exclude: fields set elsewhere in the config (one field per concept).

    Returns:
        The twin dataclass; :func:`plain_fields` turns an instance back into `source`'s keywords.
    """
    hints = typing.get_type_hints(source)
    specs = []
    for f in dataclasses.fields(source):
        if f.name in exclude or not f.init:
            continue
        kind = hints[f.name]
        if f.default is not dataclasses.MISSING:
            default = field(default=f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = field(default_factory=f.default_factory)
        else:
            default = field(default=MISSING)
        if typing.get_origin(kind) is Literal:
            camel = "".join(part.title() for part in f.name.split("_"))
            kind = _literal_choice(f"{name}{camel}", typing.get_args(kind))
            if f.default is not dataclasses.MISSING:
                default = field(default=kind(f.default))
        specs.append((f.name, kind, default))
    twin = dataclasses.make_dataclass(name, specs)
    twin.__module__ = __name__
    twin.__doc__ = f"The fields of `{source.__module__}.{source.__qualname__}` as a config schema."
    globals()[name] = twin
    return twin


def plain_fields(obj: Any) -> dict[str, Any]:
    """A twin's (or any schema dataclass's) fields as keywords, enums as their values."""
    return {
        f.name: (v.value if isinstance(v := getattr(obj, f.name), enum.Enum) else v)
        for f in dataclasses.fields(obj)
    }


def changed_fields(obj: Any, source: type) -> dict[str, Any]:
    """The fields of a twin whose values differ from the defaults of its library dataclass."""
    defaults = {f.name: f.default for f in dataclasses.fields(source)}
    return {k: v for k, v in plain_fields(obj).items() if defaults.get(k, MISSING) != v}


# Settings of the drive generator that other fields set: frames and seed (`dataset`), the
# tachometer (`signals`).
_SYNTH_ELSEWHERE = ("frames", "seed", "magnets", "tyre_diameter_m", "slip")
SynthConfig = structured_twin(SynthDriveConfig, "SynthConfig", exclude=_SYNTH_ELSEWHERE)


class DatasetSource(_Choice):
    """Where a dataset's frames come from."""

    synth = "synth"  # a drive generated by vo.synth, cached under paths.cache_dir
    recording = "recording"  # a folder on disk read by vo.open_sequence


class InputSignal(_Choice):
    """A per-step signal that can feed an ANFIS input (a key of `vo.signals.SIGNAL_UNITS`)."""

    omega_vo = "omega_vo"  # VO rotation, rad (Eq. 4)
    v_vo = "v_vo"  # VO translation, VO units (Eq. 1): the paper's input
    v_vo_scaled = "v_vo_scaled"  # VO translation through the running tachometer scale, m
    v_tacho = "v_tacho"  # tachometer translation, m


class GpsSteps(_Choice):
    """How the per-step translation of a GPS ground truth (v_G) is formed."""

    position = "position"  # Eq. 1 on the fixes interpolated to the image times (the paper)
    speed = "speed"  # the receiver's speed over ground (RMC), integrated over each step
    auto = "auto"  # speed where every fix carries one, else position


class ConsequentOrder(_Choice):
    """Order of the Takagi-Sugeno consequents."""

    constant = "constant"
    linear = "linear"


class Reference(_Choice):
    """Which ground truth is the training target and the `test` reference."""

    recording = "recording"  # the recording's own (GPS for a capture): the paper's protocol
    exact = "exact"  # the generator's exact poses (generated drives only)


class SignificanceTest(_Choice):
    """Paired test across folds of each Table 2 configuration against the best one."""

    wilcoxon = "wilcoxon"
    ttest_rel = "ttest_rel"


@dataclass
class DatasetConfig:
    """A sequence to run on.

    Attributes:
        name: short name, used in output and cache paths.
        source: `synth` (generate with vo.synth) or `recording` (open `root`).
        root: the recording folder (source=recording); relative paths are taken from the
            directory the job was launched in.
        layout: force a reader of vo.open_sequence ("capture", "kitti", "tum", ...); None detects.
        frames: frames to generate (source=synth).
        seed: generator seed (source=synth).
        synth: the generator's other settings (`vo.synth.DriveConfig`'s fields but frames, seed
            and the tachometer's, which `signals` sets), e.g. `gps_rate_hz`.
        start: first frame used; stop: one past the last frame used (None: to the end).
        simulate_wheel: simulate tachometer readings from the ground truth where the recording has
            none (the shared KITTI excerpts); else such a recording is an error.
    """

    name: str = MISSING
    source: DatasetSource = DatasetSource.synth
    root: str | None = None
    layout: str | None = None
    frames: int = 600
    seed: int = 7
    synth: SynthConfig = field(default_factory=SynthConfig)  # type: ignore[valid-type]
    start: int = 0
    stop: int | None = None
    simulate_wheel: bool = True


@dataclass
class VoConfig:
    """The monocular reconstruction; each backend has its subclass in :data:`VO_SCHEMAS`.

    Attributes:
        backend: a key of vo.reconstruct.BACKENDS, set by the group option (`vo=colmap`).
        cache: reuse the on-disk reconstruction cache under `paths.cache_dir`.
        draw: which draw of the chaotic reconstruction: the focal lengths are scaled by
            ``1 + 1e-9 * draw`` (0: as calibrated). Results are compared over several draws.
        options: (in the backend's subclass) the fields of its options dataclass
            (`OpenCVOptions`, `ColmapOptions`), typed, with their defaults.
    """

    backend: VoBackend = MISSING  # type: ignore[valid-type]
    cache: bool = True
    draw: int = 0


def _vo_schema(backend: str) -> type:
    """The `vo` schema of one backend: `VoConfig` with the backend's typed `options`."""
    module, _, options_name = BACKENDS[backend]
    options_type = getattr(importlib.import_module(module), options_name)
    options = structured_twin(options_type, f"{options_name}Config")
    name = f"{options_name.removesuffix('Options')}VoConfig"
    schema = dataclasses.make_dataclass(
        name,
        [
            ("backend", VoBackend, field(default=VoBackend(backend))),
            ("options", options, field(default_factory=options)),
        ],
        bases=(VoConfig,),
    )
    schema.__module__ = __name__
    schema.__doc__ = f"`VoConfig` of the {backend} backend, its options `{options_name}`'s fields."
    globals()[name] = schema
    return schema


#: Backend -> its `vo` schema (stored as `vo/base_vo_<backend>`).
VO_SCHEMAS: dict[str, type] = {backend.value: _vo_schema(backend.value) for backend in VoBackend}


def vo_backend_options(vo: VoConfig, *, progress: bool = True) -> Any:
    """The backend's options dataclass built from `vo.options` (its own checks run here).

    Args:
        vo: the `vo` node (a schema of :data:`VO_SCHEMAS`).
        progress: False turns the backend's progress bar off (a field the cache key ignores).

    Raises:
        ConfigError: naming `vo.options` and the field the backend's checks refuse.
    """
    from vo.errors import VoError
    from vo.reconstruct import backend_options as build

    try:
        return build(
            vo.backend.value,
            plain_fields(vo.options),  # type: ignore[attr-defined]
            show_progress=None if progress else False,
            source="vo.options",
        )
    except (ValueError, TypeError, VoError) as exc:
        text = str(exc)
        raise ConfigError(
            text if text.startswith("vo.options") else f"vo.options: {text}"
        ) from None


@dataclass
class SignalsConfig:
    """The wheel sensor and the pre-processing constants (one field each, read in one place).

    Attributes:
        magnets: Hall-sensor magnets on the rim (pulses per wheel revolution).
        tyre_diameter_m: tyre diameter, metres (2014 Jetta: 0.632 m).
        slip: relative wheel slip of simulated tachometer readings (0 = none).
        seed: seed of simulated wheel readings.
        min_step_fraction: VO steps shorter than this fraction of the median VO step keep the
            previous heading (vo.signals' `min_step`): a stopped car's VO jitter has no heading,
            and without it omega_vo jumps by up to pi at every stop. 0 disables it.
        scale_window_s: window of the running tachometer / VO distance ratio that turns v_vo
            into the metric `v_vo_scaled` (vo.signals.tacho_scaled_vo), seconds.
        scale_window_align: "centred" (offline) or "trailing" (causal) window.
    """

    magnets: int = 8
    tyre_diameter_m: float = 0.632
    slip: float = 0.0
    seed: int = 0
    min_step_fraction: float = 0.05
    scale_window_s: float = 10.0
    scale_window_align: WindowAlign = WindowAlign.centred


@dataclass
class AnfisConfig:
    """The fuzzy system (the paper: 3 inputs, 4 gaussmf each, 64 rules, linear consequents).

    Attributes:
        mf_type: MATLAB MF type of every input.
        n_mfs: MFs per input.
        order: consequent order.
        signals: the per-step signal feeding each input, in input order (the paper:
            omega_vo, v_vo, v_tacho).
        name: system name written into the `.fis` file.
        input_names: one name per input, in the order of `signals`.
        mf_names: per input, one label per MF (the paper's linguistic terms); None: in1mf1, ...
        output_name: the output variable's name.
    """

    mf_type: MFTypeName = MFTypeName.gaussmf  # type: ignore[attr-defined]
    n_mfs: int = 4
    order: ConsequentOrder = ConsequentOrder.linear
    signals: list[InputSignal] = field(
        default_factory=lambda: [InputSignal.omega_vo, InputSignal.v_vo, InputSignal.v_tacho]
    )
    name: str = "anfis_vo"
    input_names: list[str] = field(default_factory=lambda: ["omega_vo", "v_vo", "v_tacho"])
    mf_names: list[list[str]] | None = None
    output_name: str = "v_fused"


@dataclass
class TrainerConfig:
    """Training of the ANFIS.

    Attributes:
        method: "hybrid" (MATLAB's anfis), "adam" or any torch.optim optimiser name.
        epochs: training epochs.
        step_size: the initial step size of hybrid learning (MATLAB's default 0.01), or the
            learning rate of a torch.optim method (`anfis_torch.fit`'s step_size).
        error_goal: stop when the training RMSE reaches it (0: never).
        check_fraction: share of the training part held out as checking data (MATLAB's chkFIS
            keeps the epoch with the lowest checking error): a contiguous block at the end of
            the training part, `check_gap_s` after the last fitting row (neighbouring 15 Hz
            steps are near copies, so shuffled checking rows would be training rows).
        check_gap_s: seconds left out between the fitting rows and the checking block.
        seed: seed of the training.
        threads: torch threads (one is fastest on small problems on this machine).
        ridge: relative ridge (>= 0) of the consequents' least squares (None: the library's
            default, anfis_torch.lstsq.default_ridge; larger values tame rules that rarely
            fire), or "auto": chosen at every epoch from a grid by the checking RMSE (hybrid,
            needs check_fraction > 0). OmegaConf takes no Literal in a union, so any other text
            is refused by :func:`validate`.
        ridge_target: what the ridge shrinks the consequents toward.
        premise_space: where the hybrid premise step is taken ("matlab": MATLAB's parameters).
    """

    method: TrainingMethod = TrainingMethod.hybrid  # type: ignore[attr-defined,valid-type]
    epochs: int = 100
    step_size: float = 0.01
    error_goal: float = 0.0
    check_fraction: float = 0.15
    check_gap_s: float = 1.0
    seed: int = 0
    threads: int = 1
    ridge: int | float | str | None = None
    ridge_target: RidgeTarget = RidgeTarget.zero
    premise_space: PremiseSpace = PremiseSpace.free

    @property
    def is_hybrid(self) -> bool:
        """Whether the method is MATLAB's hybrid learning (least squares + premise steps)."""
        return self.method.value == "hybrid"


@dataclass
class BoundsConfig:
    """What keeps the per-step ANFIS physically possible (`vo.fusion.AnfisBounds`).

    Attributes:
        clamp_inputs: hold each input to the training domain (the model's input ranges).
        max_speed_mps: fused steps are clipped to [0, max_speed_mps * step duration].
        min_firing: below this total firing strength a step falls back to baseline C.
    """

    clamp_inputs: bool = True
    max_speed_mps: float = 60.0
    min_firing: float = 1e-3


@dataclass
class FuzzyKalmanConfig:
    """The fuzzy-adaptive Kalman fusion (`vo.fusion.FuzzyKalman`).

    Attributes:
        n_mfs: gaussmf per noise-rule input (3: 9 VO rules, 3 tachometer rules).
        ridges: candidate ridges of the rules' consequents (the infinite one, the plain
            filter, is always a candidate); picked on the checking block.
        check_fraction: share of the training part, at its end, that checks the ridge.
        gap_s: seconds between the fitting rows and the checking block.
    """

    n_mfs: int = 3
    ridges: list[float] = field(default_factory=lambda: [0.3, 3.0, 30.0])
    check_fraction: float = 0.15
    gap_s: float = 1.0


@dataclass
class ScaleWindowConfig:
    """Baseline B, the windowed wheel / camera scale compensation (`vo.fusion.fuse`).

    Attributes:
        interval: Delta delta, steps over which the scale is measured (15 = 1 s at 15 Hz).
        moving_factor: Delta k / Delta delta, the window the scale applies over (the robot
            paper's 10).
    """

    interval: int = 15
    moving_factor: int = 10


@dataclass
class FusionConfig:
    """The paper's protocol around the ANFIS.

    Attributes:
        train_fraction: the first share of the drive used for training (the paper: 70 %).
        reference: training target and `test` reference (the paper: the recording's GPS).
        gps_steps: how a GPS reference gives the per-step translation v_G.
        scale_window: baseline B's window.
        bounds: the per-step ANFIS's bounds.
        fuzzy_kalman: the fuzzy-adaptive Kalman fusion; it smooths (offline) when
            `signals.scale_window_align` is centred and filters (causal) when trailing.
    """

    train_fraction: float = 0.7
    reference: Reference = Reference.recording
    gps_steps: GpsSteps = GpsSteps.auto
    scale_window: ScaleWindowConfig = field(default_factory=ScaleWindowConfig)
    bounds: BoundsConfig = field(default_factory=BoundsConfig)
    fuzzy_kalman: FuzzyKalmanConfig = field(default_factory=FuzzyKalmanConfig)


@dataclass
class CvConfig:
    """Cross-validation of the Table 2 sweep.

    Attributes:
        folds: number of folds (the paper: 10).
        blocked: contiguous folds in time (time series: neighbouring 15 Hz steps are near
            copies, so shuffled folds test on training rows in disguise); false gives the
            paper's shuffled folds (`experiment=paper_table2`).
        gap_s: seconds left out of the training part on each side of a blocked test fold (and
            before each fold's contiguous checking block).
        seed: seed of the fold assignment of shuffled folds (written beside the results).
        batched: train the folds as one batched tensor program where the library allows.
        test: paired significance test of each configuration against the best one.
        alpha: significance level.
    """

    folds: int = 10
    blocked: bool = True
    gap_s: float = 1.0
    seed: int = 0
    batched: bool = True
    test: SignificanceTest = SignificanceTest.wilcoxon
    alpha: float = 0.05


@dataclass
class SweepConfig:
    """What the Table 2 multirun sweeps (`hydra.sweeper.params` reads these lists).

    Attributes:
        mf_types: the MF types, one job each per entry of `n_mfs` (group `sweep`: `paper` is
            :data:`PAPER_MF_TYPES`).
        n_mfs: MFs per input.
    """

    mf_types: list[MFTypeName] = field(  # type: ignore[valid-type]
        default_factory=lambda: [MFTypeName(name) for name in PAPER_MF_TYPES]
    )
    n_mfs: list[int] = field(default_factory=lambda: list(PAPER_N_MFS))


def _sweep_values(values: Any) -> str:
    """`${sweep_values:${sweep.mf_types}}`: a list as a Hydra sweep ("a,b,c")."""
    items = list(values)
    if not items:
        raise ConfigError("sweep: an empty list sweeps nothing")
    return ",".join(str(v) for v in items)


OmegaConf.register_new_resolver("sweep_values", _sweep_values, replace=True)


@dataclass
class PathsConfig:
    """Where things go; relative paths are taken from the launch directory.

    Attributes:
        output_dir: this job's outputs (the Hydra run directory).
        cache_dir: generated drives and reconstructions, shared by all jobs.
        shared_data_dir: the read-only real sequences.
    """

    output_dir: str = "${hydra:runtime.output_dir}"
    cache_dir: str = "${oc.env:ANFIS_VO_CACHE,${hydra:runtime.cwd}/.cache/anfis-vo}"
    shared_data_dir: str = "${oc.env:ANFIS_VO_SHARED_DATA,${hydra:runtime.cwd}/../shared/data}"


@dataclass
class OutputsConfig:
    """Which optional outputs a job writes.

    Attributes:
        plots: PNG plots (routes, errors, MFs, surfaces).
        tensorboard: TensorBoard event files.
        torchscript: a TorchScript export of the trained model.
        progress: progress bars.
    """

    plots: bool = True
    tensorboard: bool = True
    torchscript: bool = True
    progress: bool = True


@dataclass
class PipelineConfig:
    """`python -m experiments.pipeline`: one drive -> VO -> ANFIS fusion -> metrics."""

    dataset: DatasetConfig = MISSING
    vo: VoConfig = MISSING
    signals: SignalsConfig = MISSING
    anfis: AnfisConfig = MISSING
    # not MISSING: OmegaConf 2.3 cannot expand a MISSING node holding a Union field (ridge)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    fusion: FusionConfig = MISSING
    paths: PathsConfig = MISSING
    outputs: OutputsConfig = field(default_factory=OutputsConfig)


@dataclass
class Table2Config:
    """`python -m experiments.table2`: one job per (MF type, MFs per input), k-fold CV inside."""

    dataset: DatasetConfig = MISSING
    vo: VoConfig = MISSING
    signals: SignalsConfig = MISSING
    anfis: AnfisConfig = MISSING
    # not MISSING: OmegaConf 2.3 cannot expand a MISSING node holding a Union field (ridge)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    fusion: FusionConfig = MISSING
    cv: CvConfig = MISSING
    sweep: SweepConfig = MISSING
    paths: PathsConfig = MISSING
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    skip_finished: bool = True


@dataclass
class RobotDriveConfig:
    """Nominal drive geometry (TurtleBot3-Burger) and motor limit."""

    wheel_radius_m: float = 0.033
    track_m: float = 0.160
    ticks_per_rev: int = 4096
    max_wheel_rad_s: float = 6.4
    heading_source: HeadingSource = HeadingSource.gyro


@dataclass
class PlantConfig:
    """The true robot's deviations from nominal: slip and wheel radii."""

    slip_mean_ratio: float = 0.01
    slip_std_ratio: float = 0.01
    slip_tau_s: float = 1.0
    slip_turn_ratio_per_rad_s: float = 0.02
    radius_scale_left: float = 1.01
    radius_scale_right: float = 0.995


@dataclass
class SensorsConfig:
    """Encoders, gyro (MPU-class) and camera (Raspberry Pi camera v2) with their clocks."""

    encoder_rate_hz: float = 50.0
    encoder_phase_s: float = 0.0
    gyro_rate_hz: float = 100.0
    gyro_phase_s: float = 0.0037
    gyro_noise_deg_s_sqrt_hz: float = 0.005
    gyro_bias_deg_s: float = 0.2
    gyro_bias_walk_deg_s_sqrt_s: float = 0.002
    camera_rate_hz: float = 15.0
    camera_phase_s: float = 0.0
    width: int = 640
    height: int = 480
    fx: float = 500.0
    fy: float = 500.0
    cx: float = 319.5
    cy: float = 239.5
    camera_height_m: float = 0.19
    camera_forward_m: float = 0.04
    camera_pitch_deg: float = 5.0


@dataclass
class RoomConfig:
    """The room and its grid map. Boxes are `[x_min, y_min, x_max, y_max, height]` metres."""

    width_m: float = 5.76
    depth_m: float = 4.32
    wall_height_m: float = 2.4
    cell_m: float = 0.36
    boxes: list[list[float]] = field(
        default_factory=lambda: [
            [1.80, 1.44, 2.52, 2.16, 0.75],
            [3.96, 2.52, 4.68, 3.24, 0.45],
            [0.00, 3.60, 1.08, 4.32, 1.80],
            [4.68, 0.00, 5.76, 0.72, 1.00],
        ]
    )
    texture_px: int = 512
    seed: int = 0


@dataclass
class RouteConfig:
    """One planned route: start, via points and goal on the grid map (world x, y metres)."""

    name: str = MISSING
    waypoints: list[list[float]] = MISSING


@dataclass
class ControlConfig:
    """The P-D follower (Eqs. 13-14), its rates and the pose it is given."""

    pose_source: PoseSource = PoseSource.fused
    kp: float = 1.5
    kd: float = 0.1
    speed_m_s: float = 0.15
    max_yaw_rate_rad_s: float = 0.6
    lookahead_m: float = 0.25
    slow_down_rad: float = 0.8
    min_speed_fraction: float = 0.15
    goal_tolerance_m: float = 0.05
    control_rate_hz: float = 20.0
    physics_rate_hz: float = 200.0
    max_time_s: float = 300.0
    robot_radius_m: float = 0.105


@dataclass
class ScaleConfig:
    """Scale compensation (Eqs. 7-12): Delta delta in frames, Delta k / Delta delta, variant."""

    interval_frames: int = 5
    moving_factor: int = 10
    variant: ScaleVariant = ScaleVariant.norm


@dataclass
class VoModelConfig:
    """The VO measurement model of the closed loop (and of `render=false`)."""

    scale: float = 0.37
    scale_walk_per_sqrt_m: float = 0.01
    noise_m: float = 0.002
    yaw_walk_deg_per_sqrt_m: float = 0.1


@dataclass
class BagConfig:
    """A recorded robot run as a ROS bag (`vo.datasets.BagTopics` names its topics).

    Attributes:
        path: the ROS 1 ``.bag`` file or ROS 2 bag folder (None: no bag, simulate the routes).
        image: the camera's ``Image`` / ``CompressedImage`` topic.
        camera_info: its ``CameraInfo`` topic.
        wheel: ``nav_msgs/Odometry`` or ``sensor_msgs/JointState`` of the wheels.
        wheel_joint: JointState: the joint to read (None: the first).
        wheel_radius_m: JointState: the wheel radius, m.
    """

    path: str | None = None
    image: str = "/camera/image_raw"
    camera_info: str | None = "/camera/camera_info"
    wheel: str = "/wheel/odom"
    wheel_joint: str | None = None
    wheel_radius_m: float | None = None


@dataclass
class RobotConfig:
    """`python -m experiments.robot`: routes -> closed loop -> render -> VO -> fusion -> errors.

    Attributes:
        routes: the planned routes (group `robot_routes`).
        drive: nominal geometry; plant: the true robot's slip and radii; sensors: encoders,
            gyro and camera; room: the room and its grid map; control: the P-D follower and the
            pose it drives on; scale: the scale compensation; vo_model: the VO measurement model
            of the closed loop (and of ``render=false``).
        vo: the reconstruction of the rendered frames (group `vo`; `vo.cache` also keeps the
            renderings under ``paths.cache_dir/robot``).
        render: render the room along the true path and reconstruct it with `vo` for the
            recorded fused estimate; false: the VO measurement model `vo_model` stands in (no
            rendering; fast).
        compare_control_with: further pose sources each route is driven on (no rendering),
            for the route-following comparison.
        record_every_m: spacing of the recorded estimates along the true path (the paper's 36 cm).
        keep_frames: keep the rendered images (else only the recording's text files stay).
        plots: write the PNG plots.
        progress: show progress bars.
        paths: output and cache folders (group `paths`).
        seed: seed of every random draw (per route: ``seed * 1000 + route index``).
        bag: a recorded run to read instead of the simulated routes (``bag.path`` None:
            simulate): its frames are reconstructed and scale-compensated against its wheel
            distance (`experiments.robot.run_bag`).
    """

    routes: list[RouteConfig] = MISSING
    drive: RobotDriveConfig = field(default_factory=RobotDriveConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    room: RoomConfig = field(default_factory=RoomConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    vo_model: VoModelConfig = field(default_factory=VoModelConfig)
    vo: VoConfig = MISSING
    render: bool = True
    compare_control_with: list[PoseSource] = field(
        default_factory=lambda: [PoseSource.rough, PoseSource.true]
    )
    record_every_m: float = 0.36
    keep_frames: bool = False
    plots: bool = True
    progress: bool = True
    paths: PathsConfig = MISSING
    seed: int = 0
    bag: BagConfig = field(default_factory=BagConfig)


def _check(cfg: PipelineConfig | Table2Config) -> None:
    if cfg.dataset.source is DatasetSource.recording and not cfg.dataset.root:
        raise ConfigError("dataset.root: a recording needs its folder (dataset.root=PATH)")
    if cfg.dataset.source is DatasetSource.synth and cfg.dataset.frames < 10:
        raise ConfigError(f"dataset.frames: need at least 10 frames, got {cfg.dataset.frames}")
    if cfg.anfis.n_mfs < 2:
        raise ConfigError(f"anfis.n_mfs: need at least 2 MFs per input, got {cfg.anfis.n_mfs}")
    n_in = len(cfg.anfis.signals)
    if n_in < 1 or len(set(cfg.anfis.signals)) != n_in:
        raise ConfigError(f"anfis.signals: need distinct signals, got {list(cfg.anfis.signals)}")
    if len(cfg.anfis.input_names) != n_in:
        raise ConfigError(
            f"anfis.input_names: need one name per anfis.signals entry ({n_in}), "
            f"got {list(cfg.anfis.input_names)}"
        )
    if cfg.anfis.mf_names is not None and (
        len(cfg.anfis.mf_names) != n_in
        or any(len(n) != cfg.anfis.n_mfs for n in cfg.anfis.mf_names)
    ):
        raise ConfigError(
            f"anfis.mf_names: need {n_in} lists of anfis.n_mfs={cfg.anfis.n_mfs} labels, "
            f"got {cfg.anfis.mf_names}"
        )
    if not cfg.signals.scale_window_s > 0.0:
        raise ConfigError(
            f"signals.scale_window_s: must be > 0 s, got {cfg.signals.scale_window_s}"
        )
    if not 0.0 < cfg.fusion.train_fraction < 1.0:
        raise ConfigError(
            f"fusion.train_fraction: must lie in (0, 1), got {cfg.fusion.train_fraction}"
        )
    if not 0.0 <= cfg.trainer.check_fraction < 0.5:
        raise ConfigError(
            f"trainer.check_fraction: must lie in [0, 0.5), got {cfg.trainer.check_fraction}"
        )
    if not 0.0 <= cfg.signals.min_step_fraction < 1.0:
        raise ConfigError(
            f"signals.min_step_fraction: must lie in [0, 1), got {cfg.signals.min_step_fraction}"
        )
    ridge = cfg.trainer.ridge
    if not (
        ridge is None
        or ridge == "auto"
        or (isinstance(ridge, int | float) and not isinstance(ridge, bool) and ridge >= 0)
    ):
        raise ConfigError(f"trainer.ridge: must be a number >= 0, 'auto' or null, got {ridge!r}")
    if ridge == "auto" and cfg.trainer.is_hybrid and cfg.trainer.check_fraction <= 0:
        raise ConfigError(
            "trainer.ridge: 'auto' chooses the ridge on checking data; "
            "set trainer.check_fraction > 0"
        )
    if cfg.trainer.epochs < 1:
        raise ConfigError(f"trainer.epochs: must be >= 1, got {cfg.trainer.epochs}")
    if isinstance(cfg, Table2Config) and cfg.cv.folds < 2:
        raise ConfigError(f"cv.folds: need at least 2 folds, got {cfg.cv.folds}")
    if isinstance(cfg, Table2Config) and not cfg.cv.gap_s >= 0.0:
        raise ConfigError(f"cv.gap_s: must be >= 0 s, got {cfg.cv.gap_s}")
    if not cfg.trainer.check_gap_s >= 0.0:
        raise ConfigError(f"trainer.check_gap_s: must be >= 0 s, got {cfg.trainer.check_gap_s}")
    b, fk = cfg.fusion.bounds, cfg.fusion.fuzzy_kalman
    if not (math.isfinite(b.max_speed_mps) and b.max_speed_mps > 0.0):
        raise ConfigError(f"fusion.bounds.max_speed_mps: must be > 0, got {b.max_speed_mps}")
    if not b.min_firing >= 0.0:
        raise ConfigError(f"fusion.bounds.min_firing: must be >= 0, got {b.min_firing}")
    if fk.n_mfs < 2:
        raise ConfigError(f"fusion.fuzzy_kalman.n_mfs: need at least 2, got {fk.n_mfs}")
    if not all(math.isfinite(r) and r > 0.0 for r in fk.ridges):
        raise ConfigError(f"fusion.fuzzy_kalman.ridges: need finite values > 0, got {fk.ridges}")
    if not 0.0 <= fk.check_fraction < 0.5:
        raise ConfigError(
            f"fusion.fuzzy_kalman.check_fraction: must lie in [0, 0.5), got {fk.check_fraction}"
        )
    if not fk.gap_s >= 0.0:
        raise ConfigError(f"fusion.fuzzy_kalman.gap_s: must be >= 0 s, got {fk.gap_s}")
    w = cfg.fusion.scale_window
    for name in ("interval", "moving_factor"):
        if getattr(w, name) < 1:
            raise ConfigError(f"fusion.scale_window.{name}: must be >= 1, got {getattr(w, name)}")


def _check_vo(vo: VoConfig, *, progress: bool = True) -> None:
    """The `vo` node's schema matches its backend and the backend accepts its options."""
    expected = VO_SCHEMAS[vo.backend.value]
    if type(vo) is not expected:
        raise ConfigError(
            f"vo.backend: {vo.backend.value} with the options of {type(vo).__name__}; "
            f"choose the backend by its group: vo={vo.backend.value}"
        )
    vo_backend_options(vo, progress=progress)


def synth_settings(dataset: DatasetConfig, signals: SignalsConfig) -> dict[str, Any]:
    """The keyword arguments of `vo.synth.generate_drive` but frames and seed.

    The tachometer constants come from `signals` (one place for them); of `dataset.synth` only
    the fields that differ from the generator's defaults are passed, so the drive cache key
    (`experiments.pipeline`) is the one of the same drive asked for by fewer keys.
    """
    return {
        "magnets": signals.magnets,
        "tyre_diameter_m": signals.tyre_diameter_m,
        "slip": signals.slip,
        **changed_fields(dataset.synth, SynthDriveConfig),
    }


def check_known_keys(cfg: DictConfig, where: str = "") -> None:
    """Refuse keys that no schema field declares (``+trainer.epochz=5``, ``+anfis.foo=1``).

    Hydra's ``+`` appends a key even to a struct config; here every node made from a dataclass
    schema is walked (the backends' options and the generator's settings included), and a key
    that is not one of the dataclass's fields is an error naming it and the fields it could have
    meant.

    Raises:
        ConfigError: naming the unknown key and its schema.
    """
    schema = OmegaConf.get_type(cfg)
    if schema is None or not dataclasses.is_dataclass(schema):
        return
    names = [f.name for f in dataclasses.fields(schema)]
    for key in cfg.keys():
        full = f"{where}{key}"
        if key not in names:
            raise ConfigError(
                f"{full}: not a field of {schema.__name__} (fields: {', '.join(names)})"
            )
        node = cfg._get_node(key)
        if isinstance(node, DictConfig) and not node._is_missing() and not node._is_none():
            check_known_keys(node, f"{full}.")


def validate(cfg: PipelineConfig | Table2Config | RobotConfig) -> None:
    """Every check of a config that can run before any drive is generated or reconstructed.

    The ranges of :func:`to_schema`, the trainer's options as `anfis_torch.fit` checks them
    (method, epochs, step size, error goal), the size of the rule grid, the VO backend's
    options (its options dataclass's own checks) and the generator's settings. Each costs
    milliseconds, so a wrong override fails in seconds, not after the reconstruction.

    Raises:
        ConfigError: naming the field.
    """
    if isinstance(cfg, RobotConfig):
        _check_robot(cfg)
        return
    from anfis_torch import AnfisError, check_grid_size, check_training_options

    _check(cfg)
    _check_vo(cfg.vo)
    t = cfg.trainer
    try:
        check_training_options(
            method=t.method.value,
            epochs=t.epochs,
            step_size=t.step_size,
            error_goal=t.error_goal,
            step_decrease=0.9,
            step_increase=1.1,
            seed=t.seed,
        )
    except AnfisError as exc:
        raise ConfigError(f"trainer.{exc}") from None
    if isinstance(t.threads, bool) or t.threads < 1:
        raise ConfigError(f"trainer.threads: must be >= 1, got {t.threads}")
    n_in = len(cfg.anfis.signals)
    try:
        n_rules = check_grid_size([cfg.anfis.n_mfs] * n_in)
    except AnfisError as exc:
        raise ConfigError(f"anfis.{exc}") from None
    if cfg.dataset.source is DatasetSource.synth:
        # least squares needs at least as many training rows as consequents; a generated
        # drive has at most frames * train_fraction of them (all frames in Table 2's folds)
        n_params = n_rules * (n_in + 1 if cfg.anfis.order is ConsequentOrder.linear else 1)
        share = 1.0 if isinstance(cfg, Table2Config) else cfg.fusion.train_fraction
        most_rows = int(cfg.dataset.frames * share)
        if t.is_hybrid and n_params > most_rows:
            raise ConfigError(
                f"anfis.n_mfs: {n_rules:,} rules have {n_params:,} consequents, more than the at "
                f"most {most_rows:,} training steps of dataset.frames={cfg.dataset.frames}"
                + ("" if share == 1.0 else f" x fusion.train_fraction={share}")
            )
    if cfg.dataset.source is DatasetSource.synth:
        from vo.errors import VoError

        settings = synth_settings(cfg.dataset, cfg.signals)
        try:
            SynthDriveConfig(frames=cfg.dataset.frames, seed=cfg.dataset.seed, **settings)
        except (ValueError, TypeError, VoError) as exc:
            raise ConfigError(f"dataset.synth / signals: {exc}") from None


def _check_robot(cfg: RobotConfig) -> None:
    if not cfg.routes:
        raise ConfigError("routes: the config lists no route")
    names = [route.name for route in cfg.routes]
    for index, name in enumerate(names):
        if name in names[:index]:
            raise ConfigError(f"routes[{index}].name: {name!r} is used twice")
    if cfg.vo.draw != 0:
        raise ConfigError(
            f"vo.draw: the robot renders with its exact camera; no draws (got {cfg.vo.draw})"
        )
    _check_vo(cfg.vo, progress=cfg.progress)


def to_schema(cfg: DictConfig) -> PipelineConfig | Table2Config | RobotConfig:
    """Resolve a composed config into its dataclass, checking what the types cannot.

    Args:
        cfg: the composed config (with or without the `hydra` node).

    Returns:
        The PipelineConfig, Table2Config or RobotConfig instance, every interpolation resolved.

    Raises:
        ConfigError: an unknown key, a missing mandatory value or a value out of range (see
            :func:`validate`); names the field.
    """
    cfg = cfg.copy()
    if "hydra" in cfg:
        with open_dict(cfg):
            del cfg["hydra"]
    check_known_keys(cfg)
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(f"missing mandatory value(s): {', '.join(missing)} (set them: KEY=VALUE)")
    obj = OmegaConf.to_object(cfg)
    if not isinstance(obj, PipelineConfig | Table2Config | RobotConfig):
        raise ConfigError(f"expected a pipeline, table2 or robot config, got {type(obj).__name__}")
    validate(obj)
    return obj


def load_resolved(path: str | Path) -> PipelineConfig:
    """The pipeline config a run wrote (`config_resolved.yaml`), typed and checked again.

    Raises:
        ConfigError: naming the file, for a file that is not a pipeline config of this version.
    """
    from omegaconf.errors import OmegaConfBaseException

    try:
        text = OmegaConf.load(path)
        node = OmegaConf.structured(PipelineConfig)
        backend = text.get("vo", {}).get("backend", MISSING)
        if backend in VO_SCHEMAS:  # the `vo` node takes its backend's schema, as composed
            node.vo = OmegaConf.structured(VO_SCHEMAS[backend])
        merged = OmegaConf.merge(node, text)
    except (OSError, OmegaConfBaseException) as exc:
        raise ConfigError(f"{path}: not a pipeline config of this version ({exc})") from None
    return to_schema(merged)  # type: ignore[return-value]


GROUP_SCHEMAS: dict[str, type] = {
    "dataset": DatasetConfig,
    "vo": VoConfig,
    "signals": SignalsConfig,
    "anfis": AnfisConfig,
    "trainer": TrainerConfig,
    "fusion": FusionConfig,
    "cv": CvConfig,
    "sweep": SweepConfig,
    "paths": PathsConfig,
}


def config_digest(
    cfg: PipelineConfig | Table2Config, stage: str, entry_module: str, *, drop: tuple[str, ...] = ()
) -> str:
    """A 16-hex-digit key of a job's result: its resolved config and the code that computes it.

    Left out of the config: the `paths` group (where things are read and written), the
    progress bars and the top-level groups named in ``drop``. The code is
    :func:`vo.artifacts.code_digest` of ``entry_module`` and every project module it imports
    (`experiments` included), so an edit anywhere in the job's code, or in a conf file that
    changes the config, gives another key.

    Args:
        cfg: the job's resolved config.
        stage: what the job is ("table2 job", "evaluation run").
        entry_module: the module that runs the job, e.g. ``"experiments.pipeline"``.
        drop: further top-level keys that do not change the result.
    """
    node = OmegaConf.structured(cfg)
    with open_dict(node):
        for key in ("paths", *drop):
            del node[key]
        node.outputs.progress = False
    code = code_digest(entry_module, packages=(*PROJECT_PACKAGES, "experiments"))
    return stage_key(stage, {}, OmegaConf.to_yaml(node, resolve=True), code=code)[:16]


def register_configs() -> None:
    """Store the primary schemas and the `base_<group>` schemas of the groups.

    The `vo` group has one schema per backend, `base_vo_<backend>` (:data:`VO_SCHEMAS`).
    """
    cs = ConfigStore.instance()
    cs.store(name="pipeline_schema", node=PipelineConfig)
    cs.store(name="table2_schema", node=Table2Config)
    cs.store(name="robot_schema", node=RobotConfig)
    for group, schema in GROUP_SCHEMAS.items():
        if group != "vo":
            cs.store(group=group, name=f"base_{group}", node=schema)
    for backend, schema in VO_SCHEMAS.items():
        cs.store(group="vo", name=f"base_vo_{backend}", node=schema)


register_configs()
