"""The fusion's results file: its runs' keys, its summary arithmetic, the README quoting it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.evaluate import (
    COMPARED,
    EVALUATION_PRESETS,
    FUSION,
    README_END,
    README_START,
    RunSpec,
    _run_one,
    compose_pipeline,
    readme_block,
    run_key,
    runs_of,
    summarise,
)

ROOT = Path(__file__).resolve().parents[2]


def _metrics(values: dict[str, float]) -> dict:
    return {
        "test_exact": {
            m: {"mae_pct": v, "max_step_error_m": v / 100, "min_step_m": 0.1}
            for m, v in values.items()
        }
    }


def test_summary_gives_mean_sd_and_paired_counts_per_drive_and_mode():
    runs = {}
    rng = np.random.default_rng(0)
    for drive in ("a", "b"):
        for draw in range(4):
            values = {m: 1.0 + rng.random() for m in COMPARED}
            values[FUSION] = values["kalman_smoother"] - 0.1 * (draw + 1)
            runs[RunSpec(drive, draw, "centred", ())] = _metrics(values)
    summary = summarise(runs)
    cell = summary["per_drive"]["a"]["centred"]
    draws = [
        runs[RunSpec("a", d, "centred", ())]["test_exact"][FUSION]["mae_pct"] for d in range(4)
    ]
    assert cell["draws"] == 4
    assert cell["methods"][FUSION]["mae_pct_mean"] == pytest.approx(np.mean(draws))
    assert cell["methods"][FUSION]["mae_pct_sd"] == pytest.approx(np.std(draws, ddof=1))
    pooled = summary["pooled"]["centred"]["kalman_smoother"]
    assert pooled["n"] == 8 and pooled["fusion_better"] == 8
    assert pooled["mean_difference_pct"] == pytest.approx(-0.25)
    assert pooled["worst_excess_pct"] == pytest.approx(-0.1)
    assert pooled["wilcoxon_p_less"] < 0.01
    assert "trailing" not in summary["pooled"]
    block = readme_block(summary)
    assert block.startswith(README_START) and block.endswith(README_END)
    assert "better in 8/8 runs" in block


def test_readme_quotes_the_committed_results_file():
    results = json.loads((ROOT / "results" / "results.json").read_text())
    readme = (ROOT / "README.md").read_text()
    start, end = readme.index(README_START), readme.index(README_END) + len(README_END)
    assert readme[start:end] == readme_block(results), (
        "README.md's results block differs from results/results.json: rerun "
        "`python -m experiments.evaluate --only-finished --update-readme README.md`"
    )


def test_a_run_is_keyed_by_its_config_not_by_where_it_writes(tmp_path: Path) -> None:
    base = ("dataset.name=synth_tiny", "vo.draw=0")
    key = run_key(compose_pipeline(base, tmp_path / "a", tmp_path / "cache"))
    assert key == run_key(compose_pipeline(base, tmp_path / "b", tmp_path / "other_cache"))
    assert key != run_key(compose_pipeline((*base[:1], "vo.draw=1"), tmp_path / "a", tmp_path))


def test_a_finished_run_is_reused_only_when_written_with_the_same_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import experiments.pipeline

    spec = RunSpec("synth_tiny_s7", 0, "centred", ("dataset.name=synth_tiny",))
    folder = tmp_path / "runs" / spec.key
    folder.mkdir(parents=True)
    calls = []

    def fake_run(cfg, output_dir):  # the pipeline itself is tested elsewhere
        calls.append(output_dir)
        return {"test": {}}

    monkeypatch.setattr(experiments.pipeline, "run", fake_run)
    (folder / "metrics.json").write_text(json.dumps({"test": {"stale": True}}))  # older code
    assert _run_one(spec, tmp_path, tmp_path / "cache", only_finished=True) is None
    assert calls == []  # --only-finished runs nothing
    first = _run_one(spec, tmp_path, tmp_path / "cache")
    assert calls == [folder] and "stale" not in first["test"]
    written = json.loads((folder / "metrics.json").read_text())
    assert written["config_hash"] == first["config_hash"]
    assert _run_one(spec, tmp_path, tmp_path / "cache") == written
    assert calls == [folder]  # the second call reused the run


@pytest.mark.parametrize("preset", sorted(EVALUATION_PRESETS))
def test_every_run_of_every_preset_composes_into_a_valid_config(
    preset: str, tmp_path: Path
) -> None:
    from experiments.config import validate

    for spec in runs_of(EVALUATION_PRESETS[preset]):
        validate(compose_pipeline(spec.overrides, tmp_path / spec.key, tmp_path / "cache"))
