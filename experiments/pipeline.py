"""The main job, `python -m experiments.pipeline` (`make run`).

One drive (by default a generated urban drive, cached after the first run) -> monocular
reconstruction (cached) -> per-step signals (omega_vo, v_vo, v_tacho -> target v_gt) -> the
paper's split (first 70 % of the steps train, the last 30 % are the test route) -> ANFIS with
hybrid learning (checking data carved from the training part) -> v_fused -> recovered routes ->
metrics, for the ANFIS and the baselines. Everything lands in the Hydra run directory:

- metrics.json: `{"test": {method: {...}}, "test_exact": {...}, "train": {...}, ...}`, each method
  with mae_m, mae_pct, final_error_m, ate_m (and route_length_error_pct);
- steps.csv: one row per step; route_<method>.tum (test route) and route_<method>_train.tum;
- anfis.fis, anfis.json, anfis_torchscript.pt, anfis_state.pt, consequents.txt (Appendix A);
- plots/*.png; tensorboard/ event files; config_resolved.yaml.

Routes are recovered per segment (train, test) from the fused translation and the VO rotation
(Eqs. 6-8), starting at the origin with heading 0 (the estimator knows no world pose), and are
then placed on the reference by a rigid SE(3) Umeyama alignment (no scale) before the final-
position error and the ATE are measured; raw VO ("vo_sim3") gets a Sim(3) alignment instead.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from experiments import _outputs as out
from experiments.config import (
    CONFIG_PATH,
    DatasetConfig,
    DatasetSource,
    FusionConfig,
    GpsSteps,
    PathsConfig,
    PipelineConfig,
    SignalsConfig,
    Table2Config,
    VoConfig,
    synth_settings,
    to_schema,
    validate,
    vo_backend_options,
)
from vo.evaluation import Drive, SegmentResult, evaluate_segment, split_index
from vo.reconstruct import FOCAL_DRAW_STEP

if TYPE_CHECKING:
    from anfis_torch.model import ANFIS
    from anfis_torch.train import History
    from vo.datasets import Sequence
    from vo.reconstruct import VoTrajectory
    from vo.signals import Signals

log = logging.getLogger(__name__)

FUSED_METHODS = (
    "fuzzy_kalman",
    "anfis",
    "tacho_vo_rotation",
    "scale_window",
    "tacho_scaled_vo",
    "kalman_filter",
    "kalman_smoother",
)
"""Methods that produce a metric translation per step (v_fused); routes via Eqs. 6-8."""
BASELINE_LETTERS = {
    "tacho_vo_rotation": "A",
    "scale_window": "B",
    "tacho_scaled_vo": "C",
    "kalman_filter": "D",
    "kalman_smoother": "E",
}
"""The baselines' letters in the README and the results files."""
METHODS = ("vo_sim3", *FUSED_METHODS)
"""Every method of the comparison table, raw monocular VO first."""


# ---------------------------------------------------------------------------------------------
# Data: sequence -> reconstruction -> signals (shared with experiments.table2)


def _use_gps_speed(seq: Sequence, gps_steps: GpsSteps) -> bool:
    """Whether the recording's per-step ground truth comes from the GPS speed over ground."""
    from vo.errors import RecordingError

    if gps_steps is GpsSteps.position:
        return False
    gt, fixes = seq.ground_truth, seq.gps_fixes
    if gt is None or gt.source != "gps" or fixes is None:
        if gps_steps is GpsSteps.speed:
            raise RecordingError(
                f"{seq.root}: fusion.gps_steps=speed, but the ground truth is not a GPS log"
            )
        return False
    if fixes.has_speed:
        return True
    if gps_steps is GpsSteps.speed:
        raise RecordingError(
            f"{fixes.source}: fusion.gps_steps=speed, but not every fix carries a speed over "
            "ground (RMC field 7 / CSV column speed)"
        )
    log.info("%s: no speed over ground in every fix; v_G from the positions (Eq. 1)", fixes.source)
    return False


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    start = time.perf_counter()
    yield
    timings[stage] = time.perf_counter() - start
    log.info("%s: %.1f s", stage, timings[stage])


def _synth_dir(dataset: DatasetConfig, settings: dict[str, Any], paths: PathsConfig) -> Path:
    """The cache folder of a generated drive, named by its settings and the generator's code."""
    from vo.artifacts import stage_key
    from vo.synth import generator_code

    inputs = {"frames": dataset.frames, "seed": dataset.seed}
    digest = stage_key("drive", inputs, settings, code=generator_code())[:10]
    name = f"{dataset.name}-f{dataset.frames}-s{dataset.seed}-{digest}"
    return Path(paths.cache_dir) / "drives" / name


def load_sequence(
    dataset: DatasetConfig,
    signals: SignalsConfig,
    paths: PathsConfig,
    *,
    progress: bool = True,
    workers: int = 1,
) -> Sequence:
    """Open (or generate, then open) the configured sequence, with wheel readings.

    Args:
        dataset: which data.
        signals: tachometer constants (for simulated wheel readings).
        paths: the cache folder of generated drives.
        progress: show the generator's progress bar.
        workers: processes rendering a drive that is not cached (the files do not depend on
            it). Spawned processes import the launching script again, so more than 1 needs
            the ``if __name__ == "__main__"`` guard there (the entry points have it).

    Returns:
        The sequence, cut to [dataset.start, dataset.stop).

    Raises:
        vo.errors.RecordingError: a bad recording, or one without wheel readings when
            `dataset.simulate_wheel` is false.
    """
    from vo.datasets import open_sequence
    from vo.errors import RecordingError

    if dataset.source is DatasetSource.synth:
        from vo import synth

        settings = synth_settings(dataset, signals)
        root = _synth_dir(dataset, settings, paths)
        synth.generate_drive(
            root,
            frames=dataset.frames,
            seed=dataset.seed,
            progress=progress,
            workers=workers,
            **settings,
        )
        seq = open_sequence(root, layout="capture")
    else:
        root = Path(str(dataset.root)).expanduser()
        if not root.is_absolute():
            root = Path(hydra.utils.get_original_cwd() if _has_hydra() else ".") / root
        seq = open_sequence(root, layout=dataset.layout)
    if dataset.start != 0 or dataset.stop is not None:
        seq = seq.subset(dataset.start, dataset.stop)
    if seq.wheel is None:
        if not dataset.simulate_wheel:
            raise RecordingError(
                f"{seq.root}: no wheel readings (set dataset.simulate_wheel=true to simulate "
                "them from the ground truth)"
            )
        log.info("%s: simulating tachometer readings from the ground truth", seq.name)
        seq = simulated_tachometer(seq, signals)
    return seq


def simulated_tachometer(seq: Sequence, signals: SignalsConfig) -> Sequence:
    """`seq` with the configured tachometer simulated from its ground truth (`signals`)."""
    return seq.with_simulated_wheel(
        magnets=signals.magnets,
        tyre_diameter_m=signals.tyre_diameter_m,
        slip=signals.slip,
        rng=np.random.default_rng(signals.seed),
    )


def _has_hydra() -> bool:
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.initialized()


def reconstruct_sequence(
    seq: Sequence, vo_cfg: VoConfig, paths: PathsConfig, *, progress: bool = True
) -> VoTrajectory:
    """The monocular reconstruction of `seq`, from the on-disk cache when it holds it.

    `vo_cfg.draw` > 0 scales the focal lengths by ``1 + 1e-9 * draw``: a change far below any
    calibration's accuracy that gives another draw of the chaotic reconstruction.
    """
    from vo.reconstruct import reconstruct

    if vo_cfg.draw:
        factor = 1.0 + FOCAL_DRAW_STEP * vo_cfg.draw
        intr = seq.intrinsics
        intr = dataclasses.replace(intr, fx=intr.fx * factor, fy=intr.fy * factor)
        seq = dataclasses.replace(seq, intrinsics=intr)
    return reconstruct(
        seq,
        backend=vo_cfg.backend.value,
        options=vo_backend_options(vo_cfg, progress=progress),
        cache=vo_cfg.cache,
        cache_dir=Path(paths.cache_dir) / "vo",
    )


def _ground_truths(seq: Sequence) -> dict[str, Any]:
    gts = {}
    if seq.ground_truth is not None:
        gts["recording"] = seq.ground_truth
    if seq.exact_ground_truth is not None:
        gts["exact"] = seq.exact_ground_truth
    return gts


def drive_signals(seq: Sequence, traj: VoTrajectory, signals_cfg: SignalsConfig) -> Signals:
    """The per-step signals of a reconstructed sequence (no ground truth: `v_gt` is None).

    In trailing (causal) mode every step uses only the past: the heading threshold is the
    fraction of the median VO step so far (`vo.signals.causal_min_steps`), the pulse-timed
    distance is extrapolated from past pulses, the scale window trails; `vo.odometer.Odometer`
    computes the same steps one frame at a time.
    """
    from vo.signals import causal_min_steps, compute_signals, vo_steps

    v_vo = vo_steps(traj.positions_xz)[0]
    pair_valid = traj.is_valid[1:] & traj.is_valid[:-1]
    if signals_cfg.scale_window_align.value == "trailing":
        min_step: float | np.ndarray = causal_min_steps(
            v_vo, pair_valid, signals_cfg.min_step_fraction
        )
    else:
        moving = v_vo[pair_valid]
        min_step = signals_cfg.min_step_fraction * float(np.median(moving)) if moving.size else 0.0
    frame_period_s = float(np.median(np.diff(seq.times_s)))
    return compute_signals(
        traj.positions_xz,
        seq.times_s,
        wheel=seq.wheel,
        vo_is_valid=traj.is_valid,
        min_step=min_step,
        scale_window_steps=max(1, int(round(signals_cfg.scale_window_s / frame_period_s))),
        scale_window_align=signals_cfg.scale_window_align.value,
        vo_inliers=traj.n_inliers,
    )


def prepare_drive(
    dataset: DatasetConfig,
    vo_cfg: VoConfig,
    signals_cfg: SignalsConfig,
    paths: PathsConfig,
    fusion: FusionConfig,
    *,
    progress: bool = True,
    workers: int = 1,
) -> Drive:
    """Sequence -> reconstruction -> signals, each stage from its cache where possible.

    ``workers`` render a drive that is not cached (see `load_sequence`). `signals.v_gt` (the
    training target) is the per-step translation of the ground truth that `fusion.reference`
    names; for a GPS ground truth `fusion.gps_steps` picks Eq. 1 on the
    interpolated fixes or the receiver's speed over ground integrated over each step.

    Raises:
        vo.errors.RecordingError: a recording without the ground truth `reference` names, or
            gps_steps=speed on a GPS log without speeds.
    """
    from vo.errors import RecordingError
    from vo.sensors.gps import interpolate_to_times
    from vo.signals import speed_steps, vo_steps

    reference = fusion.reference

    timings: dict[str, float] = {}
    with _timed(timings, "sequence"):
        seq = load_sequence(dataset, signals_cfg, paths, progress=progress, workers=workers)
    with _timed(timings, "reconstruction"):
        traj = reconstruct_sequence(seq, vo_cfg, paths, progress=progress)
    gts = _ground_truths(seq)
    if reference.value not in gts:
        raise RecordingError(
            f"{seq.root}: no {reference.value!r} ground truth (fusion.reference); has {sorted(gts)}"
        )
    ref_xz = {
        name: interpolate_to_times(seq.times_s, gt.times_s, gt.xz_m, what=f"{name} ground truth")
        for name, gt in gts.items()
    }
    ref_v = {name: vo_steps(xz)[0] for name, xz in ref_xz.items()}
    recording_steps = "positions"
    if "recording" in gts and _use_gps_speed(seq, fusion.gps_steps):
        recording_steps = "gps_speed"
        fixes = seq.gps_fixes
        ref_v["recording"] = speed_steps(
            seq.times_s, fixes.times_s, fixes.speed_mps, what=f"{fixes.source}: speed over ground"
        )
    with _timed(timings, "signals"):
        signals = drive_signals(seq, traj, signals_cfg)
        signals = dataclasses.replace(signals, v_gt=ref_v[reference.value])
    log.info(
        "%s: %d frames, %d steps (%d with valid VO), reference %s",
        seq.name,
        len(seq),
        len(signals),
        int(signals.is_valid.sum()),
        reference.value,
    )
    return Drive(seq, traj, signals, reference.value, ref_xz, ref_v, timings, recording_steps)


# ---------------------------------------------------------------------------------------------
# Training


def anfis_signals(cfg: PipelineConfig | Table2Config) -> tuple[str, ...]:
    """The signal names feeding the ANFIS inputs (`anfis.signals`), in input order."""
    return tuple(str(name) for name in cfg.anfis.signals)


def train_anfis(
    X: np.ndarray,
    y: np.ndarray,
    cfg: PipelineConfig,
    *,
    log_dir: Path | None,
    gap_rows: int = 0,
) -> tuple[ANFIS, History, dict[str, Any]]:
    """Build the configured ANFIS from the training rows and train it.

    Checking data (MATLAB's chkFIS) are carved from the training rows as one contiguous block
    at their end (the last of k = round(1 / trainer.check_fraction) unshuffled folds of
    `anfis_torch.train.kfold_indices`), with `gap_rows` rows left out before it.

    Returns:
        The trained model (the epoch with the lowest checking error), its history, and the
        split actually used ({"n_fit", "n_check", "check_index"}).
    """
    from anfis_torch import ANFIS, fit
    from anfis_torch.train import kfold_indices

    t = cfg.trainer
    Xt = torch.as_tensor(X, dtype=torch.float64)
    yt = torch.as_tensor(y, dtype=torch.float64)
    fit_idx, check_idx = torch.arange(len(yt)), torch.zeros(0, dtype=torch.long)
    if t.check_fraction > 0:
        k = max(2, int(round(1.0 / t.check_fraction)))
        fit_idx, check_idx = kfold_indices(len(yt), k, shuffle=False, gap=gap_rows)[-1]
    model = ANFIS.from_data(
        Xt[fit_idx],
        n_mfs=cfg.anfis.n_mfs,
        mf_type=cfg.anfis.mf_type.value,
        order=cfg.anfis.order.value,
        input_names=list(cfg.anfis.input_names),
        mf_names=None if cfg.anfis.mf_names is None else [list(n) for n in cfg.anfis.mf_names],
        output_name=cfg.anfis.output_name,
        y=yt[fit_idx],
        name=cfg.anfis.name,
    )
    has_check = len(check_idx) > 0
    history = fit(
        model,
        Xt[fit_idx],
        yt[fit_idx],
        method=t.method.value,
        epochs=t.epochs,
        X_check=Xt[check_idx] if has_check else None,
        y_check=yt[check_idx] if has_check else None,
        step_size=t.step_size,
        error_goal=t.error_goal,
        ridge=t.ridge,
        ridge_target=t.ridge_target.value,
        premise_space=t.premise_space.value,
        seed=t.seed,
        log_dir=None if log_dir is None else str(log_dir),
        progress=cfg.outputs.progress,
    )
    split = {"n_fit": len(fit_idx), "n_check": len(check_idx), "check_index": check_idx.tolist()}
    return model, history, split


# ---------------------------------------------------------------------------------------------
# Evaluation


def anfis_bounds(cfg: PipelineConfig) -> Any:
    """The per-step ANFIS's `vo.fusion.AnfisBounds` from `fusion.bounds`."""
    from vo.fusion import AnfisBounds

    b = cfg.fusion.bounds
    return AnfisBounds(b.clamp_inputs, b.max_speed_mps, b.min_firing)


def is_offline(cfg: PipelineConfig) -> bool:
    """Whether the run may look ahead (centred scale window): the fusion smooths, else filters."""
    return cfg.signals.scale_window_align.value == "centred"


@dataclass(frozen=True)
class TrainedFusion:
    """What the training part taught: the per-step ANFIS, the fuzzy Kalman, D/E's variances."""

    anfis: ANFIS
    history: History
    check_split: dict[str, Any]
    fuzzy_kalman: Any
    fuzzy_kalman_report: dict[str, Any]
    baseline_noise: Any


def train_fusion(
    drive: Drive, k: int, cfg: PipelineConfig, *, log_dir: Path | None
) -> TrainedFusion:
    """Train every learnt method on the first `k` steps (the training part) only."""
    from vo.fusion import FuzzyKalman
    from vo.kalman import tune_noise
    from vo.signals import training_table

    s = drive.signals
    frame_period_s = float(np.median(np.diff(s.times_s)))
    gap_steps = int(round(cfg.trainer.check_gap_s / frame_period_s))
    table = training_table(s, inputs=anfis_signals(cfg))
    is_train_row = table.step_index < k
    model, history, check_split = train_anfis(
        table.inputs[is_train_row],
        table.target[is_train_row],
        cfg,
        log_dir=log_dir,
        gap_rows=gap_steps,
    )
    fk = cfg.fusion.fuzzy_kalman
    fuzzy, report = FuzzyKalman.fit(
        s,
        k,
        smooth=is_offline(cfg),
        n_mfs=fk.n_mfs,
        ridges=tuple(float(r) for r in fk.ridges),
        check_fraction=fk.check_fraction,
        gap_steps=int(round(fk.gap_s / frame_period_s)),
        max_speed_mps=cfg.fusion.bounds.max_speed_mps,
    )
    noise = tune_noise(s.v_vo_scaled[:k], s.valid_mask[:k], np.cumsum(s.v_tacho)[:k])
    return TrainedFusion(model, history, check_split, fuzzy, report, noise)


def fused_translations(
    drive: Drive, trained: TrainedFusion, cfg: PipelineConfig
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """v_fused (N-1,) in metres per fused method over the whole drive, and the bounds counts.

    The counts are the per-step ANFIS's (`vo.fusion.anfis_steps`), over the whole drive and,
    prefixed `test_`, over the test route.
    """
    from vo.fusion import anfis_steps, fuse

    s = drive.signals
    _, flags = anfis_steps(s, trained.anfis, anfis_signals(cfg), anfis_bounds(cfg))
    k = split_index(drive.n_steps, cfg.fusion.train_fraction)
    v = {
        "fuzzy_kalman": fuse(s, "fuzzy_kalman", model=trained.fuzzy_kalman),
        "anfis": fuse(
            s, "anfis", model=trained.anfis, inputs=anfis_signals(cfg), bounds=anfis_bounds(cfg)
        ),
        "tacho_vo_rotation": fuse(s, "tacho_vo_rotation"),
        "scale_window": fuse(
            s,
            "scale_window",
            interval=cfg.fusion.scale_window.interval,
            moving_factor=cfg.fusion.scale_window.moving_factor,
        ),
        "tacho_scaled_vo": fuse(s, "tacho_scaled_vo"),
        "kalman_filter": fuse(s, "kalman_filter", noise=trained.baseline_noise),
        "kalman_smoother": fuse(s, "kalman_smoother", noise=trained.baseline_noise),
    }
    counts = {f"test_{name}": int(f[k:].sum()) for name, f in flags.items()}
    return v, {**counts, **{name: int(f.sum()) for name, f in flags.items()}}


def _table(results: dict[str, SegmentResult]) -> str:
    header = ["method"]
    for name in results:
        header += [f"{name} MAE m", f"{name} MAE %", f"{name} final m", f"{name} ATE m"]
    rows = []
    for method in METHODS:
        row: list[Any] = [method]
        for res in results.values():
            m = res.metrics[method]
            row += [m["mae_m"], m["mae_pct"], m["final_error_m"], m["ate_m"]]
        rows.append(row)
    return out.format_table(rows, header)


# ---------------------------------------------------------------------------------------------
# Outputs


def _write_steps(
    path: Path, drive: Drive, v_fused: dict[str, np.ndarray], k: int, vo_scale_test: float
) -> None:
    s = drive.signals
    n = len(s)
    columns: dict[str, Any] = {
        "t": s.times_s[1:],
        "split": np.where(np.arange(n) < k, "train", "test"),
        "omega_vo": s.omega_vo,
        "v_vo": s.v_vo,
        "v_tacho": s.v_tacho,
        "v_gt": drive.ref_v["recording"] if "recording" in drive.ref_v else s.v_gt,
    }
    for method in FUSED_METHODS:
        columns[f"v_{method}"] = v_fused[method]
    if s.v_vo_scaled is not None:
        columns["v_vo_scaled"] = s.v_vo_scaled
    if "exact" in drive.ref_v:
        columns["v_exact"] = drive.ref_v["exact"]
    columns["v_vo_sim3_test_scale"] = s.v_vo * vo_scale_test
    columns["vo_valid"] = s.is_valid.astype(int)
    out.write_csv(path, columns)


def _write_routes(folder: Path, seg: SegmentResult, suffix: str) -> None:
    from vo.metrics import write_tum

    write_tum(folder / f"route_reference{suffix}.tum", seg.times_s, seg.ref_xz)
    for method, route in seg.routes_xz.items():
        write_tum(folder / f"route_{method}{suffix}.tum", seg.times_s, route)


def _write_plots(
    folder: Path,
    drive: Drive,
    model: ANFIS,
    results: dict[str, SegmentResult],
    k: int,
    *,
    min_firing: float | None = None,
) -> list[Path]:
    from anfis_torch.plot import plot_mfs, plot_surface
    from vo.plot import plot_routes, plot_step_errors

    folder.mkdir(parents=True, exist_ok=True)
    ref = drive.reference
    paths = []
    full_vo, _ = _aligned_vo(drive, ref)
    paths.append(
        out.save_figure(
            plot_routes(
                {"ground truth": drive.ref_xz[ref], "vo_sim3": full_vo},
                title="ground truth vs monocular VO (Sim(3)-aligned), whole drive",
                marks={"test start": k},
            ),
            folder / "routes_gt_vs_vo.png",
        )
    )
    for name in ("train", "test"):
        seg = results[name]
        routes = {"ground truth": seg.ref_xz}
        routes.update({m: seg.routes_xz[m] for m in FUSED_METHODS})
        paths.append(
            out.save_figure(
                plot_routes(routes, title=f"{name} route: fusion vs ground truth vs baselines"),
                folder / f"routes_{name}.png",
            )
        )
        errors = {m: np.abs(seg.v_m[m] - seg.ref_v) for m in FUSED_METHODS}
        paths.append(
            out.save_figure(
                plot_step_errors(
                    seg.times_s[1:] - seg.times_s[0],
                    errors,
                    title=f"{name} route: per-step error (time from the route's start)",
                ),
                folder / f"step_errors_{name}.png",
            )
        )
    paths.append(out.save_figure(plot_mfs(model), folder / "mfs.png"))
    for i, j in ((2, 0), (1, 0), (1, 2)):
        names = model.input_names
        paths.append(
            out.save_figure(
                plot_surface(model, (i, j), min_firing=min_firing),
                folder / f"surface_{names[i]}_{names[j]}.png",
            )
        )
    return paths


def _aligned_vo(drive: Drive, reference: str) -> tuple[np.ndarray, float]:
    from vo.metrics import align_positions

    aligned, scale = align_positions(drive.traj.positions_xz, drive.ref_xz[reference], align="sim3")
    return aligned[:, :2], scale


def _write_exports(folder: Path, model: ANFIS, fuzzy: Any, cfg: PipelineConfig) -> dict[str, str]:
    """Write the trained systems: the ANFIS and the fuzzy Kalman fusion.

    The ANFIS as .fis, JSON, a state file, TorchScript and the Appendix A listing; the fuzzy
    Kalman fusion by `vo.fusion.FuzzyKalman.save`.
    """
    from anfis_torch import save_fis
    from anfis_torch.export import save_state, save_torchscript
    from anfis_torch.fis import write_json

    files = {
        "fis": folder / "anfis.fis",
        "json": folder / "anfis.json",
        "state": folder / "anfis_state.pt",
        "consequents": folder / "consequents.txt",
        "fuzzy_kalman": folder / "fuzzy_kalman.pt",
    }
    save_fis(model, files["fis"])
    write_json(model.to_spec(), files["json"])
    save_state(model, files["state"])
    fuzzy.save(files["fuzzy_kalman"])
    out.write_text(files["consequents"], out.consequent_listing(model))
    if cfg.outputs.torchscript:
        files["torchscript"] = folder / "anfis_torchscript.pt"
        save_torchscript(model, files["torchscript"])
    return {k: v.name for k, v in files.items()}


def _log_tensorboard(
    log_dir: Path,
    cfg: PipelineConfig,
    model: ANFIS,
    metrics: dict[str, Any],
    table: str,
    *,
    mfs_png: Path | None = None,
) -> None:
    """The comparison table, the trained MFs and the run's hyperparameters for TensorBoard.

    ``mfs_png``: the MF plot already written (plots/mfs.png), logged as it is rather than drawn
    a second time; None draws it.
    """
    from torch.utils.tensorboard import SummaryWriter

    from anfis_torch.plot import plot_mfs

    writer = SummaryWriter(log_dir=str(log_dir))
    try:
        writer.add_text("comparison", "```\n" + table + "\n```")
        if mfs_png is not None:
            from PIL import Image

            with Image.open(mfs_png) as image:
                pixels = np.asarray(image.convert("RGB"))
            writer.add_image("mfs", pixels, dataformats="HWC")
        else:
            writer.add_figure("mfs", plot_mfs(model), close=True)
        test = metrics["test"]
        writer.add_hparams(
            {
                "mf_type": cfg.anfis.mf_type.value,
                "n_mfs": cfg.anfis.n_mfs,
                "order": cfg.anfis.order.value,
                "method": cfg.trainer.method.value,
                "epochs": cfg.trainer.epochs,
            },
            {f"test/{m}/mae_m": test[m]["mae_m"] for m in METHODS},
            run_name=".",
        )
    finally:
        writer.close()


# ---------------------------------------------------------------------------------------------
# The job


def run(
    cfg: PipelineConfig, output_dir: str | Path | None = None, *, workers: int = 1
) -> dict[str, Any]:
    """Run the whole pipeline and write its outputs.

    Args:
        cfg: the resolved config.
        output_dir: where to write (default `cfg.paths.output_dir`).
        workers: processes rendering a drive that is not cached (see `load_sequence`).

    Returns:
        The contents of metrics.json.

    Raises:
        ConfigError: for a config that cannot run, before any drive is generated or
            reconstructed (see `experiments.config.validate`).
    """
    validate(cfg)
    folder = Path(output_dir if output_dir is not None else cfg.paths.output_dir)
    folder.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.trainer.threads)
    started = time.perf_counter()
    drive = prepare_drive(
        cfg.dataset,
        cfg.vo,
        cfg.signals,
        cfg.paths,
        cfg.fusion,
        progress=cfg.outputs.progress,
        workers=workers,
    )
    timings = dict(drive.timings_s)
    k = split_index(drive.n_steps, cfg.fusion.train_fraction)
    tb_dir = folder / "tensorboard" if cfg.outputs.tensorboard else None
    with _timed(timings, "training"):
        trained = train_fusion(drive, k, cfg, log_dir=tb_dir)
    with _timed(timings, "evaluation"):
        v_fused, bounds_counts = fused_translations(drive, trained, cfg)
        results = _evaluate_segments(drive, v_fused, k)
    comparison = _table({k_: results[k_] for k_ in ("test", "test_exact") if k_ in results})
    metrics = _run_metrics(cfg, drive, trained, results, k, bounds_counts)
    with _timed(timings, "outputs"):
        metrics["exports"] = _write_outputs(
            folder, cfg, drive, trained, results, v_fused, k, tb_dir, metrics, comparison
        )
    timings["total"] = time.perf_counter() - started
    metrics["timings_s"] = timings
    out.save_json(folder / "metrics.json", metrics)
    out.write_text(
        folder / "config_resolved.yaml", OmegaConf.to_yaml(OmegaConf.structured(cfg), resolve=True)
    )
    out.write_text(folder / "comparison.txt", comparison + "\n")
    log.info("results in %s", folder)
    print(f"\n{cfg.dataset.name}: test route ({drive.n_steps - k} steps)\n{comparison}\n")
    return metrics


def _evaluate_segments(
    drive: Drive, v_fused: dict[str, np.ndarray], k: int
) -> dict[str, SegmentResult]:
    """Every method on the train and test routes, and on the test route against "exact"."""
    segments = {"train": slice(0, k), "test": slice(k, drive.n_steps)}
    results = {
        "test": evaluate_segment(drive, v_fused, segments["test"], "recording"),
        "train": evaluate_segment(drive, v_fused, segments["train"], "recording"),
    }
    if "exact" in drive.ref_xz:
        results["test_exact"] = evaluate_segment(drive, v_fused, segments["test"], "exact")
    return results


def _run_metrics(
    cfg: PipelineConfig,
    drive: Drive,
    trained: TrainedFusion,
    results: dict[str, SegmentResult],
    k: int,
    bounds_counts: dict[str, int],
) -> dict[str, Any]:
    """metrics.json without its exports and timings: per-segment metrics, then the run's facts."""
    from vo.metrics import per_step_mae

    metrics: dict[str, Any] = {name: res.metrics for name, res in results.items()}
    if "exact" in drive.ref_v and "recording" in drive.ref_v:
        floor = per_step_mae(drive.ref_v["recording"][k:], drive.ref_v["exact"][k:])
        metrics["reference_floor"] = {
            "description": "recording ground truth (GPS) vs exact, per step, test route (Eq. 9)",
            "recording_steps": drive.recording_steps,
            "mae_m": floor.mae_m,
            "mae_pct": floor.mae_pct,
        }
    best_ref = "exact" if "exact" in drive.ref_xz else "recording"
    metrics["vo"] = _vo_facts(drive, best_ref)
    metrics["training"] = _training_facts(cfg, trained)
    metrics["bounds"] = {
        "description": "per-step ANFIS: steps whose inputs were held to the training domain, "
        "that fell back to baseline C (weak firing), whose output was clipped to "
        "[0, max step]; whole drive and test_ (test route)",
        "max_speed_mps": cfg.fusion.bounds.max_speed_mps,
        "min_firing": cfg.fusion.bounds.min_firing,
        **bounds_counts,
    }
    metrics["fuzzy_kalman"] = {
        "mode": "smoother (offline)" if is_offline(cfg) else "filter (causal)",
        **trained.fuzzy_kalman_report,
    }
    metrics["kalman_baselines"] = {"noise": trained.baseline_noise.as_dict()}
    metrics["split"] = {
        "train_fraction": cfg.fusion.train_fraction,
        "train_steps": k,
        "test_steps": drive.n_steps - k,
        "check_fraction": cfg.trainer.check_fraction,
        "check_index": trained.check_split["check_index"],
        "reference": drive.reference,
    }
    metrics["dataset"] = {
        "name": cfg.dataset.name,
        "root": str(drive.seq.root),
        "frames": len(drive.seq),
        "fingerprint": drive.seq.fingerprint(),
        "path_length_m": float(
            np.linalg.norm(np.diff(drive.ref_xz[best_ref], axis=0), axis=1).sum()
        ),
    }
    return metrics


def _vo_facts(drive: Drive, best_ref: str) -> dict[str, Any]:
    """The reconstruction: backend, valid fraction, whole-drive Sim(3) scale, scale consistency."""
    from vo.metrics import scale_consistency

    _, full_scale = _aligned_vo(drive, drive.reference)
    return {
        "backend": drive.traj.backend,
        "valid_fraction": float(np.mean(drive.traj.is_valid)),
        "sim3_scale": full_scale,
        "scale_consistency_cv": scale_consistency(drive.traj.positions_xz, drive.ref_xz[best_ref]),
        "reference": best_ref,
    }


def _training_facts(cfg: PipelineConfig, trained: TrainedFusion) -> dict[str, Any]:
    """The ANFIS training: method, epochs, the kept epoch's errors and ridge, rules, split."""
    history, check_split = trained.history, trained.check_split
    return {
        "method": history.method,
        "epochs_run": len(history.train_rmse),
        "best_epoch": history.best_epoch,
        "best_train_rmse": history.best_train_rmse,
        "best_check_rmse": history.best_check_rmse,
        # the relative ridge of the kept epoch's least squares (chosen there with ridge=auto)
        "ridge": history.ridge[history.best_epoch] if history.ridge else None,
        "ridge_target": cfg.trainer.ridge_target.value,
        "n_rules": trained.anfis.n_rules,
        "n_fit": check_split["n_fit"],
        "n_check": check_split["n_check"],
        "seed": cfg.trainer.seed,
    }


def _write_outputs(
    folder: Path,
    cfg: PipelineConfig,
    drive: Drive,
    trained: TrainedFusion,
    results: dict[str, SegmentResult],
    v_fused: dict[str, np.ndarray],
    k: int,
    tb_dir: Path | None,
    metrics: dict[str, Any],
    comparison: str,
) -> dict[str, str]:
    """Write steps.csv, the routes, the exported systems, plots and TensorBoard.

    Returns the exported files' names (metrics.json's "exports").
    """
    model = trained.anfis
    _write_steps(
        folder / "steps.csv",
        drive,
        v_fused,
        k,
        results["test"].metrics["vo_sim3"]["sim3_scale"],
    )
    _write_routes(folder, results["test"], "")
    _write_routes(folder, results["train"], "_train")
    exports = _write_exports(folder, model, trained.fuzzy_kalman, cfg)
    mfs_png = None
    if cfg.outputs.plots:
        plots = _write_plots(
            folder / "plots", drive, model, results, k, min_firing=cfg.fusion.bounds.min_firing
        )
        mfs_png = next(p for p in plots if p.name == "mfs.png")
    if tb_dir is not None:
        _log_tensorboard(tb_dir, cfg, model, metrics, comparison, mfs_png=mfs_png)
    return exports


@hydra.main(version_base=None, config_path=CONFIG_PATH, config_name="pipeline")
def main(cfg: DictConfig) -> float:
    """Hydra entry point; returns the fusion's test MAE (for sweepers that optimise it)."""
    # one rendering process per core for a drive not yet cached (this module has the guard)
    metrics = run(to_schema(cfg), workers=os.cpu_count() or 1)  # type: ignore[arg-type]
    return float(metrics["test"]["fuzzy_kalman"]["mae_m"])


if __name__ == "__main__":
    main()
