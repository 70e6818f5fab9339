"""The Table 2 sweep in a tiny form (2 MF types x {3, 4}, 2 folds) and its gathering step."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from PIL import Image
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard.plugins.hparams import plugin_data_pb2

from experiments import table2
from experiments._outputs import load_result
from experiments.config import CONFIG_DIR, PAPER_MF_TYPES, SignificanceTest, to_schema

ROOT = Path(__file__).resolve().parents[2]
CONF = CONFIG_DIR
TYPES = ["trimf", "gaussmf"]
# Constant consequents keep 4 MFs per input (64 rules) solvable on a 2-fold split of 199 steps
# (blocked folds; without the 1 s gaps, which would leave 57 fitting rows for 64 parameters).
SWEEP = [
    "anfis.order=constant",
    "cv.folds=2",
    "cv.gap_s=0",
    "trainer.check_gap_s=0",
    "trainer.epochs=2",
    "hydra/launcher=basic",
]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory, tiny_overrides: list[str]) -> Path:
    sweep_dir = tmp_path_factory.mktemp("table2")
    # The cache comes in through $ANFIS_VO_CACHE, so the default paths group resolves as in a
    # user's run (also in the callback that prepares the drive before the jobs).
    cache = [o for o in tiny_overrides if o.startswith("paths.cache_dir=")]
    cmd = [
        sys.executable,
        "-m",
        "experiments.table2",
        *[o for o in tiny_overrides if o not in cache],
        *SWEEP,
        f"anfis.mf_type={','.join(TYPES)}",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    env = {
        **os.environ,
        "PYTHONWARNINGS": "ignore",
        "ANFIS_VO_CACHE": cache[0].split("=", 1)[1],
    }
    done = subprocess.run(
        cmd, cwd=sweep_dir, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Callback" not in done.stderr, done.stderr[-3000:]  # the callbacks ran cleanly
    (sweep_dir / "launch.log").write_text(done.stdout + done.stderr)
    return sweep_dir


def _hparams(folder: Path) -> dict[str, dict]:
    sessions = {}
    for path in folder.glob("events.out.tfevents.*"):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if value.metadata.plugin_data.plugin_name != "hparams":
                    continue
                data = plugin_data_pb2.HParamsPluginData.FromString(
                    value.metadata.plugin_data.content
                )
                if data.HasField("session_start_info"):
                    hp = data.session_start_info.hparams
                    sessions[str(path)] = {
                        k: v.string_value or v.number_value for k, v in hp.items()
                    }
    return sessions


def test_sweep_runs_every_configuration_and_gathers_the_table(sweep: Path) -> None:
    with (sweep / "table2.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["mf_type"] for r in rows] == TYPES  # the paper's row order
    for row in rows:
        for n in (3, 4):
            # 64 rules on ~85 rows say nothing about accuracy; the cells must be numbers.
            assert np.isfinite(float(row[f"mae_{n}mf_m"])) and float(row[f"mae_{n}mf_m"]) > 0
            assert float(row[f"std_{n}mf_m"]) >= 0.0
            assert np.isfinite(float(row[f"median_{n}mf_m"]))
            assert float(row[f"rel_{n}mf_pct"]) > 0.0
            assert row[f"folds_{n}mf"] == "2"
    md = (sweep / "table2.md").read_text()
    assert "| trimf |" in md and "| gaussmf |" in md and "**" in md
    for mf_type in TYPES:
        for n in (3, 4):
            job = sweep / f"{mf_type}_{n}"
            result = json.loads((job / "result.json").read_text())
            assert (result["mf_type"], result["n_mfs"]) == (mf_type, n)
            assert len(result["folds"]) == 2
            assert np.isclose(result["mae_mean_m"], np.mean([f["mae_m"] for f in result["folds"]]))
            folds = json.loads((job / "folds.json").read_text())
            assert folds["seed"] == 0 and folds["k"] == 2
            assert sorted(sum(folds["test_rows"], [])) == list(range(result["n_rows"]))
            assert (job / table2.MF_FIGURE).read_bytes().startswith(b"\x89PNG")


def test_event_files_hold_the_hparams_of_every_configuration(sweep: Path) -> None:
    seen = set()
    for job in sweep.iterdir():
        if (job / "tensorboard").is_dir():
            for hp in _hparams(job / "tensorboard").values():
                seen.add((hp["mf_type"], int(hp["n_mfs"])))
            curves = EventAccumulator(str(job / "tensorboard" / "folds"))
            curves.Reload()
            tags = set(curves.Tags()["scalars"])
            assert {"rmse/train/0", "rmse/train/1", "rmse/check/0", "rmse/check/1"} <= tags
            images = EventAccumulator(str(job / "tensorboard" / "figures"))
            images.Reload()
            assert set(images.Tags()["images"]) == {"mfs/folds"}  # one figure, every fold
    assert seen == {(t, n) for t in TYPES for n in (3, 4)}


def test_jobs_start_with_the_largest_rule_base(sweep: Path) -> None:
    # Hydra's launcher logs "#k : overrides" in launch order; 4-MF jobs (64 rules) go first
    launched = re.findall(r"#(\d+) : (.*)", (sweep / "launch.log").read_text())
    n_mfs = [int(re.search(r"anfis\.n_mfs=(\d+)", o).group(1)) for _, o in launched]
    assert [int(k) for k, _ in launched] == list(range(len(TYPES) * 2))
    assert n_mfs == sorted(n_mfs, reverse=True) and set(n_mfs) == {3, 4}


def test_the_mf_figure_is_rendered_once_for_png_and_tensorboard(sweep: Path) -> None:
    for mf_type in TYPES:
        job = sweep / f"{mf_type}_4"
        png = np.asarray(Image.open(job / table2.MF_FIGURE).convert("RGB"))
        images = EventAccumulator(str(job / "tensorboard" / "figures"))
        images.Reload()
        (event,) = images.Images("mfs/folds")
        logged = np.asarray(Image.open(io.BytesIO(event.encoded_image_string)).convert("RGB"))
        assert png.shape == logged.shape and png.shape[1] > png.shape[0]  # a row of panels
        assert np.array_equal(png, logged)
        assert (png < 250).any(axis=-1).mean() > 0.01  # something is drawn


def test_rerun_skips_a_finished_job(
    sweep: Path, tiny_overrides: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    job = sweep / "gaussmf_4"
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(
            "table2",
            overrides=[
                *tiny_overrides,
                *SWEEP,
                "anfis.mf_type=gaussmf",
                "anfis.n_mfs=4",
                f"paths.output_dir={job}",
            ],
            return_hydra_config=True,
        )
    HydraConfig.instance().set_config(cfg)

    def no_work(*args, **kwargs):
        raise AssertionError("a finished job must not reconstruct or train again")

    monkeypatch.setattr(table2, "prepare_drive", no_work)
    monkeypatch.setattr(table2, "_train_folds", no_work)
    before = (job / "result.json").read_text()
    result = table2.run_job(to_schema(cfg))
    assert result == json.loads(before)
    assert (job / "result.json").read_text() == before
    # Another config (here: more epochs) is not the finished one: it runs again.
    assert load_result(job / table2.RESULT_FILE, "another-config") is None


def _fake_results(folder: Path, worse: str) -> None:
    rng = np.random.default_rng(3)
    base = 0.040 + 0.002 * rng.standard_normal(10)
    for mf_type in PAPER_MF_TYPES:
        for n in (3, 4):
            shift = 0.01 if mf_type == worse else 0.0005 * rng.standard_normal()
            maes = base + shift + 0.0001 * rng.standard_normal(10)
            result = {
                "mf_type": mf_type,
                "n_mfs": n,
                "folds": [
                    {"fold": f, "mae_m": float(m), "mae_pct": 100 * m} for f, m in enumerate(maes)
                ],
                "mae_mean_m": float(maes.mean()),
                "mae_std_m": float(maes.std(ddof=1)),
                "mae_pct_mean": float(100 * maes.mean()),
                "n_rows": 1000,
                "reference": "recording",
                "cv": {"folds": 10, "seed": 0},
                "trainer": {"method": "hybrid", "epochs": 100},
                "dataset": {"name": "fake"},
            }
            (folder / f"{mf_type}_{n}").mkdir()
            (folder / f"{mf_type}_{n}" / "result.json").write_text(json.dumps(result))


@pytest.mark.parametrize("test", list(SignificanceTest), ids=lambda t: t.value)
def test_gather_writes_the_full_8x2_layout_and_flags_a_worse_type(
    tmp_path: Path, test: SignificanceTest
) -> None:
    _fake_results(tmp_path, worse="pimf")
    cells = table2.gather(tmp_path, test=test, alpha=0.05)
    assert len(cells) == 16 and sum(c.is_best for c in cells) == 1
    with (tmp_path / "table2.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["mf_type"] for r in rows] == list(PAPER_MF_TYPES)
    for row in rows:
        assert all(np.isfinite(float(row[f"mae_{n}mf_m"])) for n in (3, 4))
    pimf = next(r for r in rows if r["mf_type"] == "pimf")
    assert float(pimf["p_vs_best_3mf"]) < 0.05 and float(pimf["p_vs_best_4mf"]) < 0.05
    md = (tmp_path / "table2.md").read_text()
    assert md.count("\n| ") == 2 + 8  # header, rule and 8 rows
    assert "Significantly worse than the best" in md and "pimf × 3" in md


def test_gather_without_results_names_the_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        table2.gather(tmp_path)


def test_a_diverged_fold_is_nan_and_its_configuration_never_the_best(tmp_path: Path) -> None:
    assert all(math.isnan(x) for x in table2._fold_mae(np.array([1.0, np.inf]), np.ones(2)))
    _fake_results(tmp_path, worse="pimf")
    path = tmp_path / "gaussmf_4" / "result.json"
    result = json.loads(path.read_text())
    result["folds"][3]["mae_m"] = math.nan  # the fold's model blew up on its held-out rows
    result["mae_mean_m"] = float(np.mean([f["mae_m"] for f in result["folds"]]))
    path.write_text(json.dumps(result))
    cells = table2.gather(tmp_path)
    diverged = next(c for c in cells if (c.mf_type, c.n_mfs) == ("gaussmf", 4))
    assert not diverged.is_best and math.isnan(diverged.mae_mean_m)
    assert math.isnan(diverged.p_value)
    with (tmp_path / "table2.csv").open() as fh:
        row = next(r for r in csv.DictReader(fh) if r["mf_type"] == "gaussmf")
    assert math.isnan(float(row["mae_4mf_m"])) and math.isfinite(float(row["mae_3mf_m"]))
