"""The Table 2 sweep, `python -m experiments.table2` (`make table2`), and its gathering step.

A Hydra multirun (`experiments/conf/table2.yaml`; the `sweep` group lists the values) over MF
type x MFs per input. Before the jobs start, `Table2Callback.on_multirun_start` prepares the
drive once (generation, reconstruction: both cached on disk), so every job only reads the caches
(once per worker process) and computes the signals; the 4-MF jobs start first (the config says
why). Each job runs k-fold cross-validation (`anfis_torch.train.kfold_indices`,
seeded by `cv.seed`, the same folds for every configuration, so the per-fold errors are paired)
of the ANFIS on the paper's training table of the whole drive, and writes `result.json`
(per-fold MAE, mean, std), `folds.json` (the fold assignment), TensorBoard events per fold and an
HParams entry, and one figure of every fold's MFs (`mfs_folds.png`). A rerun skips a job whose
`result.json` was written for the same config and the same recording (fingerprint).

When the multirun ends, the callback gathers the jobs' results into `table2.md` / `table2.csv` in
the sweep directory (`gather`, also `python -m experiments.table2 gather SWEEP_DIR`): rows MF type,
columns MAE with 3 MF and with 4 MF (mean over folds, std, relative error in %), and a paired test
across folds of each configuration against the best one (and of 3 against 4 MFs per type).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from experiments import _outputs as out
from experiments.config import (
    CONFIG_PATH,
    PAPER_MF_TYPES,
    SignificanceTest,
    Table2Config,
    config_digest,
    to_schema,
)
from experiments.pipeline import anfis_signals, load_sequence, prepare_drive
from vo.evaluation import mean_sd, paired_p_value

if TYPE_CHECKING:
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)

RESULT_FILE = "result.json"


def config_hash(cfg: Table2Config) -> str:
    """The stage key of a job: the config that determines its result and the code computing it.

    Left out: the `paths` group (where things are read and written; which recording was read
    is checked by its fingerprint), the `sweep` lists (the job's own values are in `anfis`),
    progress bars and `skip_finished`.
    """
    return config_digest(
        dataclasses.replace(cfg, skip_finished=False),
        "table2 job",
        "experiments.table2",
        drop=("sweep",),
    )


# ---------------------------------------------------------------------------------------------
# One job: k-fold cross-validation of one (MF type, MFs per input)


def _fold_split(
    n: int, cfg: Table2Config, gap_rows: int
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The CV folds of the n table rows: contiguous blocks with a gap, or the paper's shuffle."""
    from anfis_torch.train import kfold_indices

    if cfg.cv.blocked:
        return kfold_indices(n, cfg.cv.folds, shuffle=False, gap=gap_rows)
    return kfold_indices(n, cfg.cv.folds, seed=cfg.cv.seed)


def _check_split(
    n: int, cfg: Table2Config, fold: int, gap_rows: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions (fit, check) in a fold's training part.

    Blocked CV: the last of k = round(1 / check_fraction) contiguous blocks, `gap_rows` after
    the fitting rows (as in the pipeline); shuffled CV (the paper's): fold 0 of k shuffled
    folds, seeded per fold.
    """
    from anfis_torch.train import kfold_indices

    if cfg.trainer.check_fraction <= 0:
        return torch.arange(n), torch.zeros(0, dtype=torch.long)
    k = max(2, int(round(1.0 / cfg.trainer.check_fraction)))
    if cfg.cv.blocked:
        return kfold_indices(n, k, shuffle=False, gap=gap_rows)[-1]
    return kfold_indices(n, k, seed=cfg.trainer.seed + fold)[0]


_DRIVES: dict[str, Any] = {}
"""Prepared drives per drive config (its YAML), kept for the process's next jobs."""


def _shared_drive(cfg: Table2Config) -> Any:
    """`prepare_drive` for the job's drive, once per process and drive config.

    A worker runs several jobs of one drive; the stages it reads are cached on disk under
    keys of these configs and of the code (fixed for the process), so the next job of the
    same drive config reuses the loaded one instead of reading the caches again.
    """
    parts = (cfg.dataset, cfg.vo, cfg.signals, cfg.fusion)
    key = "\n".join(OmegaConf.to_yaml(OmegaConf.structured(c)) for c in parts)
    key += f"\n{cfg.paths.cache_dir}\n{cfg.paths.shared_data_dir}"
    if key not in _DRIVES:
        _DRIVES.clear()  # one drive at a time: a sweep has one, and a drive is megabytes
        _DRIVES[key] = prepare_drive(
            cfg.dataset, cfg.vo, cfg.signals, cfg.paths, cfg.fusion, progress=False
        )
    return _DRIVES[key]


_BASELINES: dict[str, dict[str, np.ndarray]] = {}
"""Baseline estimates per drive (a digest of its signals), kept for the process's next jobs."""


def _baseline_estimates(signals: Any) -> dict[str, np.ndarray]:
    """The step lengths (m) of baselines C, D and E over the drive, once per process and drive.

    D and E's variances are tuned by likelihood on the drive's inputs (VO and tachometer; no
    target is used, so no fold's held-out target is seen). Every job of a sweep has the same
    drive and a worker process runs several jobs, so it tunes them once (about a second).
    """
    from dataclasses import fields

    from vo.fusion import fuse
    from vo.kalman import tune_noise

    digest = hashlib.sha256()
    for f in fields(signals):
        value = getattr(signals, f.name)
        digest.update(f.name.encode())
        digest.update(
            repr(value).encode() if not isinstance(value, np.ndarray) else value.tobytes()
        )
    key = digest.hexdigest()
    if key not in _BASELINES:
        s = signals
        noise = tune_noise(s.v_vo_scaled, s.valid_mask, np.cumsum(s.v_tacho))
        _BASELINES[key] = {
            "tacho_scaled_vo": fuse(s, "tacho_scaled_vo"),
            "kalman_filter": fuse(s, "kalman_filter", noise=noise),
            "kalman_smoother": fuse(s, "kalman_smoother", noise=noise),
        }
    return _BASELINES[key]


def _baseline_fold_maes(drive: Any, table: Any, folds: list) -> dict[str, list]:
    """Per fold, the held-out MAE (m) of baselines C, D and E against the table's target."""
    s = drive.signals
    fused = _baseline_estimates(s)
    maes: dict[str, list] = {m: [] for m in fused}
    for _, test_idx in folds:
        steps = table.step_index[test_idx.numpy()]
        for m, v in fused.items():
            maes[m].append(_fold_mae(v[steps], s.v_gt[steps])[0])
    return maes


def _initial_model(X: torch.Tensor, y: torch.Tensor, cfg: Table2Config) -> Any:
    from anfis_torch import ANFIS

    a = cfg.anfis
    return ANFIS.from_data(
        X,
        n_mfs=a.n_mfs,
        mf_type=a.mf_type.value,
        order=a.order.value,
        input_names=list(a.input_names),
        mf_names=None if a.mf_names is None else [list(n) for n in a.mf_names],
        output_name=a.output_name,
        y=y,
        name=a.name,
    )


def _train_folds(
    X: torch.Tensor,
    y: torch.Tensor,
    folds: list[tuple[torch.Tensor, torch.Tensor]],
    cfg: Table2Config,
    tb_root: Path | None,
    gap_rows: int = 0,
) -> list[tuple[Any, Any]]:
    """One trained model and its history per fold (batched into one tensor program if asked).

    Each fold's model is initialised from its own fitting rows (MATLAB genfis1 over their
    ranges) and trained with checking data carved from its training part.
    """
    from anfis_torch import ANFIS, fit
    from anfis_torch.train import fit_batched, pack_folds

    t = cfg.trainer
    pairs = []
    for f, (train, _) in enumerate(folds):
        fit_pos, check_pos = _check_split(len(train), cfg, f, gap_rows)
        pairs.append((train[fit_pos], train[check_pos]))
    models = [_initial_model(X[fit_idx], y[fit_idx], cfg) for fit_idx, _ in pairs]
    has_check = all(len(check) > 0 for _, check in pairs)
    if cfg.cv.batched:
        batch = ANFIS.stack(models)
        packed = pack_folds(X, y, pairs)
        histories = fit_batched(
            batch,
            packed.X,
            packed.y,
            method=t.method.value,
            epochs=t.epochs,
            X_check=packed.X_check if has_check else None,
            y_check=packed.y_check if has_check else None,
            step_size=t.step_size,
            error_goal=t.error_goal,
            ridge=t.ridge,
            ridge_target=t.ridge_target.value,
            premise_space=t.premise_space.value,
            log_dir=None if tb_root is None else str(tb_root / "folds"),
            progress=False,
            weight=packed.weight,
            check_weight=packed.check_weight if has_check else None,
        )
        return [(batch.select(b), h) for b, h in enumerate(histories)]
    trained = []
    for f, ((fit_idx, check_idx), model) in enumerate(zip(pairs, models, strict=True)):
        history = fit(
            model,
            X[fit_idx],
            y[fit_idx],
            method=t.method.value,
            epochs=t.epochs,
            X_check=X[check_idx] if has_check else None,
            y_check=y[check_idx] if has_check else None,
            step_size=t.step_size,
            error_goal=t.error_goal,
            ridge=t.ridge,
            ridge_target=t.ridge_target.value,
            premise_space=t.premise_space.value,
            seed=t.seed,
            log_dir=None if tb_root is None else str(tb_root / f"fold_{f:02d}"),
            progress=False,
        )
        trained.append((model, history))
    return trained


def run_job(cfg: Table2Config, output_dir: str | Path | None = None) -> dict[str, Any]:
    """Cross-validate one configuration and write its result (or reuse a finished one).

    Args:
        cfg: the resolved config of this job.
        output_dir: the job's folder (default `cfg.paths.output_dir`).

    Returns:
        The contents of result.json.
    """
    from anfis_torch.memory import retain_freed_memory
    from vo.signals import training_table

    folder = Path(output_dir if output_dir is not None else cfg.paths.output_dir)
    digest = config_hash(cfg)
    done = _reusable_result(cfg, folder, digest)
    if done is not None:
        return done
    folder.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.trainer.threads)
    retain_freed_memory()  # the epochs' temporaries stay in the heap (anfis_torch.memory)
    started = time.perf_counter()
    drive = _shared_drive(cfg)
    table = training_table(drive.signals, inputs=anfis_signals(cfg))
    X = torch.as_tensor(table.inputs, dtype=torch.float64)
    y = torch.as_tensor(table.target, dtype=torch.float64)
    exact = drive.ref_v.get("exact")
    y_exact = None if exact is None else exact[table.step_index]
    gap_rows = int(round(cfg.cv.gap_s / float(np.median(np.diff(drive.seq.times_s)))))
    folds = _fold_split(len(y), cfg, gap_rows)
    tb_root = folder / "tensorboard" if cfg.outputs.tensorboard else None
    trained = _train_folds(X, y, folds, cfg, tb_root, gap_rows)
    per_fold = _evaluate_folds(folder, X, table.target, y_exact, folds, trained)
    if cfg.outputs.plots:
        title = f"{cfg.anfis.mf_type.value} x {cfg.anfis.n_mfs}, {len(folds)} folds"
        _write_mf_figure([model for model, _ in trained], title, folder, tb_root)
    result = _job_result(cfg, per_fold, drive, table, folds, gap_rows)
    result["config_hash"] = digest
    if y_exact is not None:
        result["mae_exact_mean_m"] = float(np.mean([r["mae_exact_m"] for r in per_fold]))
    result["seconds"] = time.perf_counter() - started
    if tb_root is not None:
        _log_hparams(tb_root, result)
    _write_job(folder, cfg, table.step_index, folds, result)
    return result


def _reusable_result(cfg: Table2Config, folder: Path, digest: str) -> dict[str, Any] | None:
    """The finished result of this config in `folder` if its recording is unchanged, else None.

    Off when `cfg.skip_finished` is false. The recording's fingerprint is compared, so a drive
    regenerated or re-recorded since the result runs the job again.
    """
    done = out.load_result(folder / RESULT_FILE, digest) if cfg.skip_finished else None
    if done is None:
        return None
    seq = load_sequence(cfg.dataset, cfg.signals, cfg.paths, progress=False)
    if done.get("dataset", {}).get("fingerprint") == seq.fingerprint():
        log.info("%s: finished before (config %s), skipped", folder.name, digest)
        return done
    log.info("%s: the recording changed since the last result; running again", folder.name)
    return None


def _evaluate_folds(
    folder: Path,
    X: torch.Tensor,
    target: np.ndarray,
    y_exact: np.ndarray | None,
    folds: list[tuple[torch.Tensor, torch.Tensor]],
    trained: list[tuple[Any, Any]],
) -> list[dict[str, Any]]:
    """One result row per fold: held-out MAE (Eq. 9) against the target (and exact speed).

    A fold whose model gives non-finite outputs is recorded as diverged with a NaN MAE (the
    cell shows it) rather than failing the whole job.
    """
    per_fold = []
    for f, ((train_idx, test_idx), (model, history)) in enumerate(zip(folds, trained, strict=True)):
        with torch.no_grad():
            v_hat = model(X[test_idx]).numpy()
        diverged = not np.all(np.isfinite(v_hat))
        if diverged:
            log.warning(
                "%s fold %d: %d non-finite outputs on the held-out rows; its MAE is NaN",
                folder.name,
                f,
                int((~np.isfinite(v_hat)).sum()),
            )
        held_out = test_idx.numpy()
        mae_m, mae_pct = _fold_mae(v_hat, target[held_out])
        row = {
            "fold": f,
            "n_train": len(train_idx),
            "n_test": len(test_idx),
            "mae_m": mae_m,
            "mae_pct": mae_pct,
            "diverged": diverged,
            "best_epoch": history.best_epoch,
            "train_rmse": history.best_train_rmse,
            "check_rmse": history.best_check_rmse,
        }
        if y_exact is not None:
            row["mae_exact_m"], row["mae_exact_pct"] = _fold_mae(v_hat, y_exact[held_out])
        per_fold.append(row)
    return per_fold


def _job_result(
    cfg: Table2Config,
    per_fold: list[dict[str, Any]],
    drive: Any,
    table: Any,
    folds: list[tuple[torch.Tensor, torch.Tensor]],
    gap_rows: int,
) -> dict[str, Any]:
    """The summary of a job's folds (result.json up to the config hash), with its baselines."""
    maes = np.array([r["mae_m"] for r in per_fold])
    mae_mean_m, mae_std_m = mean_sd(maes)
    return {
        "mf_type": cfg.anfis.mf_type.value,
        "n_mfs": cfg.anfis.n_mfs,
        "folds": per_fold,
        "mae_mean_m": mae_mean_m,
        "mae_std_m": mae_std_m,
        "mae_median_m": float(np.median(maes)),
        "mae_pct_mean": float(np.mean([r["mae_pct"] for r in per_fold])),
        "n_rows": len(table.target),
        "reference": drive.reference,
        "baselines_mae_m": _baseline_fold_maes(drive, table, folds),
        "cv": {
            "folds": cfg.cv.folds,
            "blocked": cfg.cv.blocked,
            "gap_rows": gap_rows if cfg.cv.blocked else 0,
            "seed": cfg.cv.seed,
            "batched": cfg.cv.batched,
        },
        "trainer": {
            "method": cfg.trainer.method.value,
            "epochs": cfg.trainer.epochs,
            "seed": cfg.trainer.seed,
        },
        "dataset": {"name": cfg.dataset.name, "fingerprint": drive.seq.fingerprint()},
    }


def _write_job(
    folder: Path,
    cfg: Table2Config,
    step_index: np.ndarray,
    folds: list[tuple[torch.Tensor, torch.Tensor]],
    result: dict[str, Any],
) -> None:
    """Write the job's fold layout (folds.json) and result (result.json), then log its MAE."""
    out.save_json(
        folder / "folds.json",
        {
            "seed": cfg.cv.seed,
            "k": cfg.cv.folds,
            "step_index": step_index,
            "test_rows": [test.tolist() for _, test in folds],
        },
    )
    out.save_json(folder / RESULT_FILE, result)
    log.info(
        "%s x %d: MAE %.5f +- %.5f m over %d folds (%.1f s)",
        result["mf_type"],
        result["n_mfs"],
        result["mae_mean_m"],
        result["mae_std_m"],
        len(result["folds"]),
        result["seconds"],
    )


MF_FIGURE = "mfs_folds.png"
"""Every fold's trained MFs of a job, one figure (also in TensorBoard, tag `mfs/folds`)."""


def _mf_figure(models: list[Any], title: str) -> Figure:
    """The trained MFs of every fold in one figure: one panel per input (MATLAB `plotmf`).

    Fold 0 is drawn bold and labelled, the other folds thin in the same colour per MF (one
    line collection per MF), so a panel shows how far the folds' MFs spread. One figure per
    configuration, its legends at a fixed place: drawing the axes, ticks and legends (and
    matplotlib's search for a "best" legend place) is the cost of a figure, not its curves.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from anfis_torch.plot import mf_curves

    spec = models[0].to_spec()
    n_inputs = len(spec.inputs)
    fig = Figure(figsize=(4.2 * n_inputs, 3.4), dpi=110)
    axes = fig.subplots(1, n_inputs, squeeze=False)[0]
    fig.subplots_adjust(left=0.22 / n_inputs, right=0.98, bottom=0.16, top=0.87, wspace=0.3)
    for i, ax in enumerate(axes):
        curves = [mf_curves(model, i) for model in models]
        x0, degrees0, names = curves[0]
        for j, name in enumerate(names):
            colour = f"C{j % 10}"
            others = [np.column_stack([x.numpy(), mu[j].numpy()]) for x, mu, _ in curves[1:]]
            if others:
                ax.add_collection(LineCollection(others, colors=colour, linewidths=0.6, alpha=0.45))
            ax.plot(x0.numpy(), degrees0[j].numpy(), color=colour, linewidth=1.8, label=name)
        ax.autoscale_view()
        ax.set_xlabel(spec.inputs[i].name)
        ax.set_ylabel("degree of membership")
        ax.set_ylim(-0.02, 1.3)  # room for the legend row above the peaks
        ax.legend(fontsize="x-small", loc="upper center", ncols=len(names), frameon=False)
    fig.suptitle(f"{title} (bold: fold 0)")
    return fig


def _write_mf_figure(models: list[Any], title: str, folder: Path, tb_root: Path | None) -> None:
    """Render the folds' MF figure once; write it as PNG and, with TensorBoard, as an image."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    fig = _mf_figure(models, title)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3].copy()  # (H, W, 3) uint8
    fig.clear()
    out.atomic_write(folder / MF_FIGURE, lambda tmp: Image.fromarray(rgb).save(tmp, format="png"))
    if tb_root is not None:
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(log_dir=str(tb_root / "figures")) as writer:
            writer.add_image("mfs/folds", rgb, dataformats="HWC")


def _log_hparams(tb_root: Path, result: dict[str, Any]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(log_dir=str(tb_root)) as writer:
        writer.add_hparams(
            {"mf_type": result["mf_type"], "n_mfs": result["n_mfs"]},
            {
                "hparam/mae_mean_m": result["mae_mean_m"],
                "hparam/mae_std_m": result["mae_std_m"],
                "hparam/mae_pct": result["mae_pct_mean"],
            },
            run_name=".",
        )


# ---------------------------------------------------------------------------------------------
# Gathering


@dataclass(frozen=True)
class Cell:
    """One configuration's cross-validated error and its test against the best configuration."""

    mf_type: str
    n_mfs: int
    mae_mean_m: float
    mae_std_m: float
    mae_pct: float
    fold_maes: tuple[float, ...]
    p_value: float  # vs the best configuration (NaN for the best itself)
    is_best: bool


def _fold_mae(v_hat: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """Eq. 9 MAE (m, %) of a fold's held-out predictions; NaN for a diverged (non-finite) fold."""
    from vo.metrics import per_step_mae

    if not np.all(np.isfinite(v_hat)):
        return math.nan, math.nan
    err = per_step_mae(v_hat, reference)
    return err.mae_m, err.mae_pct


def gather(
    sweep_dir: str | Path,
    *,
    test: SignificanceTest = SignificanceTest.wilcoxon,
    alpha: float = 0.05,
    counts: tuple[int, ...] | None = None,
    seconds: float | None = None,
) -> list[Cell]:
    """Collect the jobs' result.json files under `sweep_dir` into table2.md and table2.csv.

    Args:
        sweep_dir: the multirun folder (one sub-folder per job).
        test: the paired test across folds against the best configuration.
        alpha: the significance level stated in the table.
        counts: the MF counts that form the columns (None: those found, ascending).
        seconds: the sweep's wall time, stated in table2.md when given.

    Returns:
        One cell per configuration found.

    Raises:
        FileNotFoundError: when no job result is found.
    """
    sweep_dir = Path(sweep_dir)
    results = [json.loads(p.read_text()) for p in sorted(sweep_dir.glob(f"*/{RESULT_FILE}"))]
    if not results:
        raise FileNotFoundError(f"{sweep_dir}: no */{RESULT_FILE} to gather")
    best = min(  # a configuration with a diverged fold (NaN mean) is never the best
        results, key=lambda r: r["mae_mean_m"] if math.isfinite(r["mae_mean_m"]) else math.inf
    )
    best_folds = np.array([f["mae_m"] for f in best["folds"]])
    cells = []
    for r in results:
        folds = np.array([f["mae_m"] for f in r["folds"]])
        is_best = r is best
        cells.append(
            Cell(
                mf_type=r["mf_type"],
                n_mfs=int(r["n_mfs"]),
                mae_mean_m=r["mae_mean_m"],
                mae_std_m=r["mae_std_m"],
                mae_pct=r["mae_pct_mean"],
                fold_maes=tuple(folds.tolist()),
                p_value=math.nan if is_best else paired_p_value(folds, best_folds, test=test.value),
                is_best=is_best,
            )
        )
    from anfis_torch.membership import MF_TYPES

    types = sorted(
        {c.mf_type for c in cells},
        key=lambda t: (
            PAPER_MF_TYPES.index(t) if t in PAPER_MF_TYPES else len(PAPER_MF_TYPES),
            t,
        ),
    )
    unknown = sorted(set(types) - set(MF_TYPES))
    if unknown:
        log.warning("%s: results of unregistered MF types %s", sweep_dir, unknown)
    grid = {(c.mf_type, c.n_mfs): c for c in cells}
    if counts is None:
        counts = tuple(sorted({c.n_mfs for c in cells}))
    _write_csv(sweep_dir / "table2.csv", types, counts, grid, test)
    _write_md(sweep_dir / "table2.md", types, counts, grid, test, alpha, best, seconds)
    return cells


def _three_vs_four(
    grid: dict, mf_type: str, counts: tuple[int, ...], test: SignificanceTest
) -> float:
    if len(counts) != 2 or any((mf_type, n) not in grid for n in counts):
        return math.nan
    a, b = (np.array(grid[(mf_type, n)].fold_maes) for n in counts)
    return paired_p_value(a, b, test=test.value)


def _write_csv(path: Path, types: list[str], counts: tuple[int, ...], grid: dict, test) -> None:
    columns: dict[str, list[Any]] = {"mf_type": list(types)}
    for n in counts:
        cells = [grid.get((t, n)) for t in types]
        columns[f"mae_{n}mf_m"] = [c.mae_mean_m if c else math.nan for c in cells]
        columns[f"std_{n}mf_m"] = [c.mae_std_m if c else math.nan for c in cells]
        columns[f"median_{n}mf_m"] = [
            float(np.median(c.fold_maes)) if c else math.nan for c in cells
        ]
        columns[f"rel_{n}mf_pct"] = [c.mae_pct if c else math.nan for c in cells]
        columns[f"p_vs_best_{n}mf"] = [c.p_value if c else math.nan for c in cells]
        columns[f"folds_{n}mf"] = [len(c.fold_maes) if c else 0 for c in cells]
    if len(counts) == 2:
        columns[f"p_{counts[0]}_vs_{counts[1]}"] = [
            _three_vs_four(grid, t, counts, test) for t in types
        ]
    out.write_csv(path, columns)


def _write_md(
    path: Path,
    types: list[str],
    counts: tuple[int, ...],
    grid: dict,
    test: SignificanceTest,
    alpha: float,
    best: dict[str, Any],
    seconds: float | None,
) -> None:
    def cell(c: Cell | None) -> str:
        if c is None:
            return "—"
        text = f"{c.mae_mean_m:.5f} ± {c.mae_std_m:.5f} ({c.mae_pct:.2f} %)"
        text = f"**{text}**" if c.is_best else f"{text}, p = {c.p_value:.3g}"
        return text

    header = "| Type of MF | " + " | ".join(f"MAE TRANS with {n} MF (m)" for n in counts) + " |"
    protocol = (
        f"blocked cross-validation (contiguous folds, {best['cv'].get('gap_rows', 0)} rows left "
        "out of the training part on each side)"
        if best["cv"].get("blocked")
        else f"shuffled cross-validation (the paper's; seed {best['cv']['seed']})"
    )
    lines = [
        "# Table 2: MAE in translation with different types and numbers of MFs",
        "",
        f"{best['cv']['folds']}-fold {protocol} on "
        f"{best['n_rows']} steps of `{best['dataset']['name']}` (reference: {best['reference']}), "
        f"{best['trainer']['method']} learning, {best['trainer']['epochs']} epochs. Cells: mean "
        "over folds ± standard deviation (relative error: MAE as % of the mean step), and the "
        f"p-value of a paired {test.value} test across folds against the best configuration "
        f"(bold: {best['mf_type']} × {best['n_mfs']}).",
        "",
        header,
        "|" + " --- |" * (len(counts) + 1),
    ]
    for t in types:
        lines.append(f"| {t} | " + " | ".join(cell(grid.get((t, n))) for n in counts) + " |")
    others = [c for c in grid.values() if not c.is_best and math.isfinite(c.p_value)]
    significant = sorted(f"{c.mf_type} × {c.n_mfs}" for c in others if c.p_value < alpha)
    lines += ["", f"Significance level α = {alpha}."]
    if significant:
        lines.append(
            f"Significantly worse than the best (p < {alpha}): {', '.join(significant)}; "
            f"the other {len(others) - len(significant)} configurations are not."
        )
    else:
        lines.append(
            f"No configuration differs significantly from the best (all {len(others)} p ≥ {alpha})."
        )
    if len(counts) == 2:
        p34 = {t: _three_vs_four(grid, t, counts, test) for t in types}
        diff = sorted(t for t, p in p34.items() if math.isfinite(p) and p < alpha)
        lines.append(
            f"{counts[0]} vs {counts[1]} MFs per input (paired {test.value} per type): "
            + (f"significant for {', '.join(diff)}." if diff else "no significant difference.")
            + " p: "
            + ", ".join(f"{t} {p:.3g}" for t, p in p34.items() if math.isfinite(p))
        )
    baselines = best.get("baselines_mae_m")
    if baselines:
        names = {"tacho_scaled_vo": "C", "kalman_filter": "D", "kalman_smoother": "E"}
        lines.append(
            "Baselines over the same held-out rows (mean over folds, m): "
            + ", ".join(
                f"{names.get(m, m)} ({m}) {np.mean(v):.5f} ± {np.std(v, ddof=1):.5f}"
                for m, v in baselines.items()
            )
            + "."
        )
    if seconds is not None:
        lines.append(f"\nSweep wall time: {seconds:.1f} s.")
    out.write_text(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# Hydra wiring


class Table2Callback(Callback):
    """Prepares the shared drive before the jobs and gathers the table after them."""

    def __init__(self) -> None:
        self._started = 0.0

    def _schema(self, config: DictConfig, output_dir: str) -> Table2Config:
        # Outside a job Hydra has not set its config yet; `${hydra:...}` needs it to resolve.
        if not HydraConfig.initialized():
            HydraConfig.instance().set_config(config)
        node = config.copy()
        with open_dict(node):
            node.paths.output_dir = output_dir
        return to_schema(node)  # type: ignore[return-value]

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """Generate and reconstruct the drive once, so the jobs only read the caches."""
        self._started = time.perf_counter()
        cfg = self._schema(config, str(config.hydra.sweep.dir))
        log.info("table2: preparing %s once for all jobs", cfg.dataset.name)
        prepare_drive(
            cfg.dataset,
            cfg.vo,
            cfg.signals,
            cfg.paths,
            cfg.fusion,
            progress=cfg.outputs.progress,
        )

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Gather the jobs' results into table2.md / table2.csv in the sweep directory."""
        sweep_dir = Path(str(config.hydra.sweep.dir))
        cfg = self._schema(config, str(sweep_dir))
        seconds = time.perf_counter() - self._started if self._started else None
        cells = gather(sweep_dir, test=cfg.cv.test, alpha=cfg.cv.alpha, seconds=seconds)
        text = (sweep_dir / "table2.md").read_text()
        print(f"\n{text}\n{len(cells)} configurations gathered in {sweep_dir}")


@hydra.main(version_base=None, config_path=CONFIG_PATH, config_name="table2")
def main(cfg: DictConfig) -> float:
    """One job of the sweep; returns its mean cross-validated MAE.

    The job runs the imported `experiments.table2`, not this `__main__` copy: the joblib
    launcher pickles a `__main__` function by value, with fresh copies of its globals, so the
    per-process caches (`_DRIVES`, `_BASELINES`) would start empty in every job.
    """
    import importlib

    module = importlib.import_module("experiments.table2")
    schema = to_schema(cfg)
    output_dir = HydraConfig.get().runtime.output_dir
    result = module.run_job(schema, output_dir)
    return float(result["mae_mean_m"])


def _gather_cli(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m experiments.table2 gather")
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument("--test", choices=[t.value for t in SignificanceTest], default="wilcoxon")
    parser.add_argument("--alpha", type=float, default=0.05)
    args = parser.parse_args(argv)
    gather(args.sweep_dir, test=SignificanceTest(args.test), alpha=args.alpha)
    print((args.sweep_dir / "table2.md").read_text())
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "gather":
        raise SystemExit(_gather_cli(sys.argv[2:]))
    main()
