"""The main job in a tiny form: it runs end to end and writes well-formed outputs."""

from __future__ import annotations

import csv
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from evo.tools import file_interface
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from anfis_torch import load_fis
from anfis_torch.export import load_state
from experiments.config import CONFIG_DIR, to_schema
from experiments.pipeline import FUSED_METHODS, METHODS, run

CONF = CONFIG_DIR
# A tiny run: the tiny drive of conftest.py, 2 MFs per input (8 rules), a few epochs.
TINY = ["anfis.n_mfs=2", "trainer.epochs=3"]
N_STEPS = 199
STEP_COLUMNS = ["t", "split", "omega_vo", "v_vo", "v_tacho", "v_gt"] + [
    f"v_{m}" for m in FUSED_METHODS
]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory, tiny_overrides: list[str]):
    out = tmp_path_factory.mktemp("pipeline")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(
            "pipeline",
            overrides=[*tiny_overrides, *TINY, f"paths.output_dir={out}"],
            return_hydra_config=True,
        )
    HydraConfig.instance().set_config(cfg)
    metrics = run(to_schema(cfg))
    return out, metrics


def _steps(folder: Path) -> dict[str, np.ndarray]:
    with (folder / "steps.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def test_metrics_json_holds_every_method_with_its_keys(tiny_run) -> None:
    folder, returned = tiny_run
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["test"]["anfis"]["mae_m"] == pytest.approx(returned["test"]["anfis"]["mae_m"])
    for split in ("test", "train"):
        assert set(metrics[split]) == set(METHODS)
        for method in METHODS:
            entry = metrics[split][method]
            for key in ("mae_m", "mae_pct", "final_error_m", "ate_m"):
                assert isinstance(entry[key], float) and math.isfinite(entry[key]), (split, method)
    assert metrics["split"]["train_steps"] + metrics["split"]["test_steps"] == N_STEPS
    assert metrics["split"]["train_steps"] == round(0.7 * N_STEPS)
    assert metrics["training"]["n_rules"] == 8
    # trainer.ridge=auto: the kept epoch's ridge, chosen on the checking data from the grid
    from anfis_torch.lstsq import DEFAULT_RIDGE_GRID

    assert min(DEFAULT_RIDGE_GRID) <= metrics["training"]["ridge"] <= max(DEFAULT_RIDGE_GRID)
    assert set(metrics["test_exact"]) == set(METHODS)  # a generated drive has exact poses
    assert 0 < metrics["reference_floor"]["mae_m"] < 1.0


def test_steps_csv_has_one_row_per_step_and_the_columns(tiny_run) -> None:
    folder, metrics = tiny_run
    steps = _steps(folder)
    assert list(steps)[: len(STEP_COLUMNS)] == STEP_COLUMNS
    assert len(steps["t"]) == N_STEPS
    assert np.all(np.diff(steps["t"].astype(float)) > 0)
    n_train = metrics["split"]["train_steps"]
    assert set(steps["split"][:n_train]) == {"train"} and set(steps["split"][n_train:]) == {"test"}
    # Baseline A is the tachometer translation itself.
    np.testing.assert_array_equal(steps["v_tacho_vo_rotation"], steps["v_tacho"])


def test_exported_fis_and_torchscript_reproduce_the_fused_translation(tiny_run) -> None:
    folder, _ = tiny_run
    steps = _steps(folder)
    valid = steps["vo_valid"].astype(int) == 1
    reloaded = load_fis(folder / "anfis.fis")
    # the default config names each input after the steps.csv column (signal) that feeds it
    assert reloaded.input_names == ["omega_vo", "v_vo_scaled", "v_tacho"]
    # the deployed fusion holds inputs to the training domain, which the .fis ranges state
    lo, hi = np.array(reloaded.input_ranges).T
    X = np.stack([steps[c].astype(float) for c in reloaded.input_names], axis=1)[valid]
    X = torch.tensor(np.clip(X, lo, hi))
    expected = steps["v_anfis"].astype(float)[valid]
    with torch.no_grad():
        fired = reloaded.layers(X).firing.sum(-1).numpy() >= 1e-3  # else baseline C stands in
        kept = fired & (reloaded(X).numpy() >= 0)  # negative outputs are clipped to 0
    assert kept.mean() > 0.9
    X, expected = X[kept], expected[kept]
    with torch.no_grad():
        np.testing.assert_allclose(reloaded(X).numpy(), expected, rtol=1e-7, atol=1e-8)
        with warnings.catch_warnings():  # torch 2.x deprecates jit; the export is TorchScript
            warnings.simplefilter("ignore", DeprecationWarning)
            scripted = torch.jit.load(str(folder / "anfis_torchscript.pt"))
        np.testing.assert_allclose(scripted(X).numpy(), expected, rtol=1e-7, atol=1e-8)
    listing = (folder / "consequents.txt").read_text().splitlines()
    assert sum(line.startswith("out1mf") for line in listing) == 8
    assert json.loads((folder / "anfis.json").read_text())
    state = load_state(folder / "anfis_state.pt")
    with torch.no_grad():
        np.testing.assert_allclose(state(X).numpy(), expected, rtol=1e-7, atol=1e-8)


def test_routes_are_tum_files_that_evo_reads(tiny_run) -> None:
    folder, metrics = tiny_run
    n_test = metrics["split"]["test_steps"]
    for method in (*METHODS, "reference"):
        traj = file_interface.read_tum_trajectory_file(str(folder / f"route_{method}.tum"))
        assert traj.num_poses == n_test + 1
        assert np.all(np.diff(traj.timestamps) > 0)


def test_tensorboard_events_hold_the_training_curves(tiny_run) -> None:
    folder, _ = tiny_run
    events = sorted((folder / "tensorboard").rglob("events.out.tfevents.*"))
    assert events
    tags, images = set(), set()
    for path in events:
        acc = EventAccumulator(str(path))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
        images |= set(acc.Tags()["images"])
    assert {"rmse/train", "rmse/check", "step_size"} <= tags
    assert "mfs" in images  # the MF plot of plots/mfs.png


def test_plots_are_non_empty_pngs(tiny_run) -> None:
    folder, _ = tiny_run
    expected = [
        "routes_gt_vs_vo.png",
        "routes_train.png",
        "routes_test.png",
        "step_errors_train.png",
        "step_errors_test.png",
        "mfs.png",
    ]
    plots = folder / "plots"
    surfaces = sorted(plots.glob("surface_*.png"))
    assert len(surfaces) == 3
    for path in [plots / name for name in expected] + surfaces:
        data = path.read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000, path.name


def test_resolved_config_is_written_beside_the_results(tiny_run) -> None:
    folder, _ = tiny_run
    text = (folder / "config_resolved.yaml").read_text()
    assert "mf_type: gaussmf" in text and "n_mfs: 2" in text and "${" not in text


def test_gps_target_is_the_receivers_speed_over_ground_integrated_per_step(tiny_run) -> None:
    from vo.datasets import open_sequence
    from vo.signals import speed_steps

    folder, metrics = tiny_run
    steps = _steps(folder)
    seq = open_sequence(metrics["dataset"]["root"])
    fixes = seq.gps_fixes
    expected = speed_steps(seq.times_s, fixes.times_s, fixes.speed_mps)
    np.testing.assert_allclose(steps["v_gt"].astype(float), expected, rtol=1e-8, atol=1e-9)
    floor = metrics["reference_floor"]
    assert floor["recording_steps"] == "gps_speed"
    # Eq. 1 on 1 Hz fixes with metres of correlated error is far noisier per step
    from vo.metrics import per_step_mae
    from vo.signals import ground_truth_steps

    v_pos = ground_truth_steps(seq.times_s, seq.ground_truth.times_s, seq.ground_truth.xz_m)
    exact = steps["v_exact"].astype(float)
    assert floor["mae_pct"] < per_step_mae(v_pos, exact).mae_pct / 2


def test_apply_fuses_a_recording_with_the_exported_fusion_as_the_run_did(tiny_run, tmp_path):
    from experiments.apply import apply

    folder, metrics = tiny_run
    steps = _steps(folder)
    summary = apply(folder, metrics["dataset"]["root"], tmp_path / "applied")
    with (tmp_path / "applied" / "steps.csv").open() as fh:
        applied = np.array([float(r["v_fused"]) for r in csv.DictReader(fh)])
    # the same recording, model and signals: the run's own fused steps, exactly
    np.testing.assert_array_equal(applied, steps["v_fuzzy_kalman"].astype(float))
    assert summary["mode"] == "smoother (offline)"
    assert 0.0 <= summary["mae_pct"] < 5.0  # the generator's exact steps as reference
    route = file_interface.read_tum_trajectory_file(str(tmp_path / "applied" / "route.tum"))
    assert route.positions_xyz.shape == (N_STEPS + 1, 3)


def test_checking_block_is_contiguous_and_apart_from_the_fitting_rows(tiny_run) -> None:
    _, metrics = tiny_run
    check = np.array(metrics["split"]["check_index"])
    assert check.size > 0 and np.all(np.diff(check) == 1)  # one block of rows
    n_fit = metrics["training"]["n_fit"]
    # the fitting rows are all before the block, 15 rows (1 s at 15 Hz) apart from it
    assert n_fit == check[0] - 15
    assert (
        metrics["fuzzy_kalman"]["n_fit"]
        + metrics["fuzzy_kalman"]["gap_steps"]
        + metrics["fuzzy_kalman"]["n_check"]
        == metrics["split"]["train_steps"]
    )
    assert metrics["fuzzy_kalman"]["gap_steps"] == 15
