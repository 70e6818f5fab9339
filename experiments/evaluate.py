"""The fusion over many drives and VO draws: `python -m experiments.evaluate` (`make evaluate`).

One run of a chaotic process is a sample: the VO, and everything downstream of it, changes
with the machine and with a 1e-9 change of the focal length. This command runs the main job
(`experiments.pipeline.run`) over every drive of a preset x VO draws (`vo.draw`) x both modes
(offline: centred scale window, the fusion smooths; causal: trailing window, the fusion
filters), then applies the fusion trained on the first drive to the others (transfer), and
writes `results.json` and `results.md` into the output folder:

- per drive and mode: each method's test MAE vs the exact steps (% of the mean step; the
  recording's ground truth where there is no exact one) as mean +- sd over the draws, the
  worst step error and the smallest step;
- per mode, over all runs: the fusion against each baseline, paired by run: mean difference,
  the number of runs where the fusion is better, and a one-sided Wilcoxon signed-rank p-value;
- transfer: the fusion and D / E trained on the first drive only, applied to the whole of each
  other drive.

Each run lands in its own folder under `OUT/runs/` and is skipped when its `metrics.json` was
written by the same config and code (`run_key`; the command resumes, and a run left by older
code is run again); `--jobs` runs that many at once (joblib processes).

    python -m experiments.evaluate                          # the default preset, into results/
    python -m experiments.evaluate --preset tiny --out /tmp/eval   # seconds, what tests run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments import _outputs as out
from experiments.pipeline import METHODS
from vo.evaluation import mean_sd, paired_comparison

log = logging.getLogger(__name__)

FUSION = "fuzzy_kalman"
"""The method judged (the default fusion of the main job)."""
JUDGED_AGAINST = {"centred": "kalman_smoother", "trailing": "kalman_filter"}
"""The filter each mode's fusion must beat: the smoother offline, the filter when causal."""
COMPARED = tuple(m for m in METHODS if m != FUSION)
"""Every other method of the main job (`experiments.pipeline.METHODS`), in its order."""
MODES = ("centred", "trailing")


@dataclass(frozen=True)
class DriveSpec:
    """One drive of a preset: a name for the tables and the pipeline overrides that make it."""

    name: str
    overrides: tuple[str, ...]
    draws: int


@dataclass(frozen=True)
class Preset:
    """The drives of an evaluation, the overrides common to all runs, and the transfer source."""

    drives: tuple[DriveSpec, ...]
    common: tuple[str, ...] = ()
    transfer_from: str | None = None
    notes: list[str] = field(default_factory=list)


_QUIET = ("outputs.plots=false", "outputs.tensorboard=false", "outputs.torchscript=false")


def _synth(name: str, seed: int, frames: int, draws: int, *extra: str) -> DriveSpec:
    over = (f"dataset.name={name}", f"dataset.seed={seed}", f"dataset.frames={frames}", *extra)
    return DriveSpec(f"{name}_s{seed}", over, draws)


EVALUATION_PRESETS: dict[str, Preset] = {
    "default": Preset(
        drives=(
            _synth("synth_urban", 7, 2000, 5),  # the main job's drive
            _synth("synth_urban", 11, 2000, 5),
            _synth("synth_urban", 23, 2000, 5),
            _synth("synth_cars", 31, 2000, 5, "dataset.synth.moving_cars_per_km=30.0"),
            DriveSpec("kitti00", ("dataset=kitti00", "anfis.n_mfs=2"), 5),
            DriveSpec("kitti05", ("dataset=kitti05", "anfis.n_mfs=2"), 5),
            _synth("paper_scale", 7, 13900, 5),
        ),
        common=_QUIET,
        transfer_from="synth_urban_s7",
        notes=[
            "kitti_seq2_nielsen is not in the preset: its 51 frames leave 35 training steps, "
            "fewer than the rules (and the per-step ANFIS's 32 consequents) need.",
        ],
    ),
    "tiny": Preset(
        drives=(
            _synth("synth_tiny", 7, 300, 2, "anfis.n_mfs=2", "anfis.order=constant"),
            _synth("synth_tiny", 8, 300, 1, "anfis.n_mfs=2", "anfis.order=constant"),
        ),
        common=(*_QUIET, "trainer.epochs=4"),
        transfer_from="synth_tiny_s7",
    ),
}


@dataclass(frozen=True)
class RunSpec:
    """One pipeline run: drive x draw x mode, and the folder it writes."""

    drive: str
    draw: int
    mode: str
    overrides: tuple[str, ...]

    @property
    def key(self) -> str:
        """The run's folder name."""
        return f"{self.drive}/{self.mode}/draw{self.draw}"


def runs_of(preset: Preset, *, draws: int | None = None) -> list[RunSpec]:
    """Every run of a preset (at most `draws` per drive where given)."""
    specs = []
    for drive in preset.drives:
        n = drive.draws if draws is None else min(draws, drive.draws)
        for mode in MODES:
            for draw in range(n):
                over = (
                    *drive.overrides,
                    *preset.common,
                    f"vo.draw={draw}",
                    f"signals.scale_window_align={mode}",
                )
                specs.append(RunSpec(drive.name, draw, mode, over))
    return specs


def compose_pipeline(overrides: tuple[str, ...], output_dir: Path, cache_dir: Path) -> Any:
    """The pipeline's typed config for `overrides`, writing into `output_dir`."""
    from hydra import compose, initialize_config_dir

    from experiments.config import CONFIG_DIR, to_schema

    shared = Path(__file__).resolve().parents[2] / "shared" / "data"
    paths = (
        f"paths.output_dir={output_dir}",
        f"paths.cache_dir={cache_dir}",
        f"paths.shared_data_dir={shared}",
        "outputs.progress=false",
    )
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = compose("pipeline", overrides=[*overrides, *paths])
    return to_schema(cfg)


def run_key(cfg: Any) -> str:
    """The key of one run's result: its config less `paths` and progress, and the main job's code.

    Stored as ``config_hash`` in the run's metrics.json; a run whose key differs (older code, an
    edited conf file) is run again instead of being summarised.
    """
    from experiments.config import config_digest

    return config_digest(cfg, "evaluation run", "experiments.pipeline")


def _run_one(
    spec: RunSpec, root: Path, cache_dir: Path, *, only_finished: bool = False
) -> dict[str, Any] | None:
    """Run one pipeline run, or reuse the one written with the same key; returns its metrics.

    With `only_finished`, a run not written with this key is not run: None.
    """
    from experiments.pipeline import run

    folder = root / "runs" / spec.key
    cfg = compose_pipeline(spec.overrides, folder, cache_dir)
    key = run_key(cfg)
    done = out.load_result(folder / "metrics.json", key)
    if done is not None or only_finished:
        return done
    logging.basicConfig(level=logging.WARNING)
    if (folder / "metrics.json").exists():
        log.warning("%s: written by other code or config, run again", spec.key)
    metrics = {**run(cfg, folder), "config_hash": key}
    out.save_json(folder / "metrics.json", metrics)
    return metrics


def _reference(metrics: dict[str, Any]) -> str:
    return "test_exact" if "test_exact" in metrics else "test"


def summarise(runs: dict[RunSpec, dict[str, Any]]) -> dict[str, Any]:
    """Per drive and mode mean +- sd of each method, and the paired tests per mode."""
    methods = (FUSION, *COMPARED)
    per_drive: dict[str, dict[str, Any]] = {}
    pooled: dict[str, dict[str, list[float]]] = {m: {k: [] for k in methods} for m in MODES}
    for spec, metrics in runs.items():
        ref = metrics[_reference(metrics)]
        cell = per_drive.setdefault(spec.drive, {}).setdefault(
            spec.mode, {"reference": _reference(metrics), "draws": 0, "methods": {}}
        )
        cell["draws"] += 1
        for m in methods:
            row = cell["methods"].setdefault(m, {"mae_pct": [], "max_step_error_m": [], "min": []})
            row["mae_pct"].append(ref[m]["mae_pct"])
            row["max_step_error_m"].append(ref[m]["max_step_error_m"])
            row["min"].append(ref[m]["min_step_m"])
            pooled[spec.mode][m].append(ref[m]["mae_pct"])
    for modes in per_drive.values():
        for cell in modes.values():
            for m, row in cell["methods"].items():
                mean, sd = mean_sd(row["mae_pct"])
                cell["methods"][m] = {
                    "mae_pct_mean": mean,
                    "mae_pct_sd": sd,
                    "mae_pct_draws": row["mae_pct"],
                    "max_step_error_m": float(max(row["max_step_error_m"])),
                    "min_step_m": float(min(row["min"])),
                }
            fusion = cell["methods"][FUSION]["mae_pct_draws"]
            cell["paired"] = {
                m: paired_comparison(fusion, cell["methods"][m]["mae_pct_draws"]) for m in COMPARED
            }
    tests = {
        mode: {m: paired_comparison(pooled[mode][FUSION], pooled[mode][m]) for m in COMPARED}
        for mode in MODES
        if pooled[mode][FUSION]
    }
    return {"per_drive": per_drive, "pooled": tests}


def transfer(
    runs: dict[RunSpec, dict[str, Any]], root: Path, cache_dir: Path, source: str
) -> dict[str, Any]:
    """Fusion and D / E trained on `source` (draw 0), applied to the whole of every other drive."""
    from experiments.pipeline import prepare_drive
    from vo.fusion import FusionError, FuzzyKalman, fuse
    from vo.kalman import StepNoise
    from vo.metrics import per_step_mae

    result: dict[str, Any] = {"source": source, "targets": {}}
    for mode in MODES:
        src = [s for s in runs if s.drive == source and s.mode == mode and s.draw == 0]
        if not src:
            continue
        model = FuzzyKalman.load(root / "runs" / src[0].key / "fuzzy_kalman.pt")
        noise = StepNoise(**runs[src[0]]["kalman_baselines"]["noise"])
        for spec in runs:
            if spec.drive == source or spec.mode != mode or spec.draw != 0:
                continue
            cfg = compose_pipeline(spec.overrides, root / "runs" / spec.key, cache_dir)
            drive = prepare_drive(
                cfg.dataset, cfg.vo, cfg.signals, cfg.paths, cfg.fusion, progress=False
            )
            ref = drive.ref_v.get("exact", drive.ref_v["recording"])
            try:
                v_fusion = fuse(drive.signals, FUSION, model=model)
            except FusionError as exc:  # e.g. a recording without pulse times: say so, go on
                result["targets"].setdefault(spec.drive, {})[mode] = {"error": str(exc)}
                continue
            row = {}
            for name, v in (
                (FUSION, v_fusion),
                ("kalman_filter", fuse(drive.signals, "kalman_filter", noise=noise)),
                ("kalman_smoother", fuse(drive.signals, "kalman_smoother", noise=noise)),
            ):
                row[name] = per_step_mae(v, ref).mae_pct
            result["targets"].setdefault(spec.drive, {})[mode] = row
    return result


def _fmt(mean: float, sd: float) -> str:
    return f"{mean:.3f} ± {sd:.3f}"


def write_markdown(
    path: Path,
    summary: dict[str, Any],
    moved: dict[str, Any],
    not_run: list[str],
    notes: list[str] | None = None,
) -> None:
    """results.md: the tables of `summary` and `moved` (the transfer) for people."""
    methods = (FUSION, *COMPARED)
    lines = [
        "# Fusion over drives and VO draws",
        "",
        "Written by `python -m experiments.evaluate`; do not edit by hand. Test-route MAE per",
        "step (paper Eq. 9) in % of the mean step, against the exact steps where the drive has",
        "them (generated drives), else the recording's ground truth (KITTI poses); mean ± sd",
        "over VO draws (focal length x (1 + 1e-9 draw)). Offline: centred scale window, the",
        "fusion smooths (judged against E); causal: trailing window, it filters (against D).",
        "",
    ]
    for mode in MODES:
        lines += [f"## {mode} ({'offline' if mode == 'centred' else 'causal'})", ""]
        header = ["drive", "draws", *methods, "worst fused step error m", "min fused step m"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for drive, modes in summary["per_drive"].items():
            if mode not in modes:
                continue
            cell = modes[mode]
            row = [drive, str(cell["draws"])]
            row += [
                _fmt(cell["methods"][m]["mae_pct_mean"], cell["methods"][m]["mae_pct_sd"])
                for m in methods
            ]
            row += [
                f"{cell['methods'][FUSION]['max_step_error_m']:.3f}",
                f"{cell['methods'][FUSION]['min_step_m']:.3f}",
            ]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
        if mode in summary["pooled"]:
            lines += [
                f"Paired across all runs ({mode}): {FUSION} minus each method, in points.",
                "",
                "| method | runs | mean difference | fusion better | worst excess "
                "| p (Wilcoxon, less) |",
                "|---|---|---|---|---|---|",
            ]
            for m, t in summary["pooled"][mode].items():
                lines.append(
                    f"| {m} | {t['n']} | {t['mean_difference_pct']:+.3f} | "
                    f"{t['fusion_better']}/{t['n']} | {t['worst_excess_pct']:+.3f} | "
                    f"{t['wilcoxon_p_less']:.2g} |"
                )
            lines.append("")
    if moved.get("targets"):
        lines += [
            f"## Transfer: trained on {moved['source']} (draw 0), applied to whole drives",
            "",
            "| drive | mode | fuzzy_kalman | kalman_filter (D) | kalman_smoother (E) |",
            "|---|---|---|---|---|",
        ]
        for drive, modes in moved["targets"].items():
            for mode, row in modes.items():
                if "error" in row:
                    lines.append(f"| {drive} | {mode} | {row['error']} | | |")
                    continue
                lines.append(
                    f"| {drive} | {mode} | {row[FUSION]:.3f} | {row['kalman_filter']:.3f} | "
                    f"{row['kalman_smoother']:.3f} |"
                )
        lines.append("")
    for note in notes or []:
        lines += [note, ""]
    if not_run:
        lines += [
            f"Not run ({len(not_run)} runs of the preset, the evaluation was stopped before "
            "them): " + ", ".join(not_run),
            "",
        ]
    out.write_text(path, "\n".join(lines))


README_START = "<!-- results:fusion start (written by python -m experiments.evaluate) -->"
README_END = "<!-- results:fusion end -->"


def readme_block(results: dict[str, Any]) -> str:
    """The README's summary of a results.json: per mode, the fusion against every baseline.

    The README quotes this block verbatim between `README_START` and `README_END`;
    `tests/experiments/test_results.py` checks that it matches the committed results file.
    """
    lines = [README_START, ""]
    for mode, tests in results["pooled"].items():
        judged = JUDGED_AGAINST[mode]
        cells = [
            (drive, modes[mode]) for drive, modes in results["per_drive"].items() if mode in modes
        ]
        n_runs = sum(cell["draws"] for _, cell in cells)
        fusion = np.mean([c["methods"][FUSION]["mae_pct_mean"] for _, c in cells])
        against = np.mean([c["methods"][judged]["mae_pct_mean"] for _, c in cells])
        worse = [
            d
            for d, c in cells
            if c["methods"][FUSION]["mae_pct_mean"] > c["methods"][judged]["mae_pct_mean"]
        ]
        t = tests[judged]
        lines.append(
            f"- {'offline' if mode == 'centred' else 'causal'} ({mode} window, {len(cells)} "
            f"drives, {n_runs} runs): {FUSION} {fusion:.3f} % against {judged} {against:.3f} % "
            f"(mean of the drives' means; ratio {fusion / against:.2f}); better in "
            f"{t['fusion_better']}/{t['n']} runs, worst excess {t['worst_excess_pct']:+.3f} "
            f"points, Wilcoxon p = {t['wilcoxon_p_less']:.2g}; drives where its mean is above "
            f"{judged}'s: {', '.join(worse) if worse else 'none'}."
        )
    lines += ["", README_END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: run a preset, write results.json and results.md."""
    parser = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__)
    parser.add_argument("--preset", choices=sorted(EVALUATION_PRESETS), default="default")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    parser.add_argument("--draws", type=int, default=None, help="at most this many per drive")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (processes)")
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="drives and VO (default $ANFIS_VO_CACHE)"
    )
    parser.add_argument(
        "--drives",
        default=None,
        help="comma-separated drive names of the preset to run (default all)",
    )
    parser.add_argument(
        "--only-finished",
        action="store_true",
        help="summarise the runs already written by this code (e.g. of an interrupted "
        "evaluation); run none",
    )
    parser.add_argument(
        "--update-readme",
        type=Path,
        default=None,
        metavar="README",
        help="rewrite the results block of this README from the new results",
    )
    args = parser.parse_args(argv)
    import os

    from joblib import Parallel, delayed
    from tqdm import tqdm

    preset = EVALUATION_PRESETS[args.preset]
    if args.drives:
        wanted = set(args.drives.split(","))
        unknown = wanted - {d.name for d in preset.drives}
        if unknown:
            parser.error(f"--drives: not in preset {args.preset}: {sorted(unknown)}")
        preset = dataclasses.replace(
            preset, drives=tuple(d for d in preset.drives if d.name in wanted)
        )
    root = args.out.resolve()
    cache = args.cache_dir or Path(os.environ.get("ANFIS_VO_CACHE", ".cache/anfis-vo"))
    cache = cache.resolve()
    specs = runs_of(preset, draws=args.draws)
    results = Parallel(n_jobs=args.jobs, return_as="generator")(
        delayed(_run_one)(spec, root, cache, only_finished=args.only_finished) for spec in specs
    )
    runs, missing = {}, []
    for spec, metrics in tqdm(zip(specs, results, strict=True), total=len(specs), desc="runs"):
        if metrics is None:
            missing.append(spec.key)
        else:
            runs[spec] = metrics
    summary = summarise(runs)
    moved = transfer(runs, root, cache, preset.transfer_from) if preset.transfer_from else {}
    out.save_json(
        root / "results.json",
        {"preset": args.preset, **summary, "transfer": moved, "not_run": missing},
    )
    write_markdown(root / "results.md", summary, moved, missing, preset.notes)
    print((root / "results.md").read_text())
    if args.update_readme is not None:
        text = args.update_readme.read_text()
        start, end = text.index(README_START), text.index(README_END) + len(README_END)
        block = readme_block(json.loads((root / "results.json").read_text()))
        out.write_text(args.update_readme, text[:start] + block + text[end:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
