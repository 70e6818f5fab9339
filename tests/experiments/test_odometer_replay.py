"""Offline = replay: the odometer fed the tiny drive frame by frame gives the pipeline's causal
mode step for step, and it survives 30 black frames on the wheel alone."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from experiments.config import CONFIG_DIR, to_schema
from experiments.pipeline import load_sequence, run
from vo.reconstruct.opencv import MAPPINGS
from vo.route import recover_route
from vo.stream import odometer_for, replay

CONF = CONFIG_DIR
CAUSAL = ["anfis.n_mfs=2", "trainer.epochs=3", "signals.scale_window_align=trailing"]
MEASURED_AT_ITS_TIME = ("tracked", "initialised")
"""Frame outcomes whose VO pose the odometer has when the frame arrives."""


@pytest.fixture(scope="module")
def causal_run(tmp_path_factory: pytest.TempPathFactory, tiny_overrides: list[str]):
    out = tmp_path_factory.mktemp("causal")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(
            "pipeline",
            overrides=[*tiny_overrides, *CAUSAL, f"paths.output_dir={out}"],
            return_hydra_config=True,
        )
    HydraConfig.instance().set_config(cfg)
    schema = to_schema(cfg)
    run(schema)
    seq = load_sequence(schema.dataset, schema.signals, schema.paths, progress=False)
    with (out / "steps.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    steps = {k: np.array([float(r[k]) for r in rows]) for k in ("omega_vo", "v_fuzzy_kalman")}
    steps["vo_valid"] = np.array([r["vo_valid"] == "1" for r in rows])
    return out, seq, steps


@pytest.mark.parametrize("mapping", MAPPINGS)
def test_replay_gives_the_pipelines_causal_steps(causal_run, mapping) -> None:
    out, seq, ref = causal_run
    got = []
    report = replay(seq, odometer_for(seq, out, mapping=mapping), on_step=got.append)
    assert report.frames == len(seq) and len(ref["v_fuzzy_kalman"]) == len(seq) - 1
    steps = got[1:]
    v = np.array([s.v_fused_m for s in steps])
    omega = np.array([s.omega_rad for s in steps])
    measured = np.array([s.vo_status in MEASURED_AT_ITS_TIME for s in steps])
    assert measured.sum() > 0.8 * len(steps)
    # a step whose end frame had its final VO pose on arrival is the pipeline's step (the CSV
    # keeps 9 digits); the others were reported on the wheel, or at a keyframe's PnP pose while
    # its mapping ran (deferred), and fused again when the final pose came
    provisional = np.array([s.is_provisional for s in steps])
    assert provisional.any() == (mapping == "deferred")
    final = measured & ~provisional
    np.testing.assert_allclose(v[final], ref["v_fuzzy_kalman"][final], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(omega[final], ref["omega_vo"][final], rtol=1e-8, atol=1e-9)
    assert [s.is_vo_valid for s in np.array(steps)[final]] == ref["vo_valid"][final].tolist()
    assert not any(s.is_vo_valid for s in np.array(steps)[~measured])
    # each provisional pose is revised at the next image
    assert all(steps[k + 1].is_revised for k in np.flatnonzero(provisional[:-1]))
    # after the revisions, the route is the pipeline's whole-drive route (Eqs. 6-8)
    route = recover_route(ref["v_fuzzy_kalman"], ref["omega_vo"])
    np.testing.assert_allclose(report.route_xz_m[-1], route[-1], atol=1e-6)
    assert any(s.is_revised for s in steps)


def test_thirty_black_frames_are_bridged_on_the_wheel_and_vo_restarts(causal_run) -> None:
    out, seq, _ = causal_run
    black = range(90, 120)
    blank = np.zeros((seq.intrinsics.height, seq.intrinsics.width), np.uint8)
    got = []
    report = replay(
        seq,
        odometer_for(seq, out),
        frames=lambda i: blank if i in black else seq.frame(i),
        on_step=got.append,
    )
    gap = got[black.start : black.stop]
    assert all(s.vo_status == "blank" and s.is_wheel_only for s in gap)
    assert all(s.v_fused_m == s.v_tacho_m for s in gap)  # the pose moves on the wheel alone
    assert gap[-1].distance_m > gap[0].distance_m + 1.0
    after = got[black.stop :]
    assert any(s.vo_status == "initialised" for s in after)  # VO re-initialised ...
    assert after[-1].is_vo_valid  # ... and tracks to the end
    assert report.final_error_pct is not None and report.final_error_pct < 2.0


def test_retiring_keyframes_and_map_points_changes_no_pose(causal_run) -> None:
    import cv2

    from vo.reconstruct.opencv import OpenCVOptions, OpenCVTracker

    _, seq, _ = causal_run
    o = OpenCVOptions(show_progress=False)
    poses, sizes = [], []
    for retire in (True, False):
        cv2.setRNGSeed(o.seed)
        tracker = OpenCVTracker(seq.intrinsics.K, np.zeros(5), o, retire=retire)
        got = {}
        for i in range(120):
            r = tracker.process(seq.frame(i), float(seq.times_s[i]))
            got.update(r.located)
            if r.pose is not None:
                got[i] = r.pose
        poses.append(got)
        sizes.append(tracker.fe.xyz.shape[0])
    assert poses[0].keys() == poses[1].keys() and len(poses[0]) > 100
    for i in poses[0]:
        np.testing.assert_array_equal(poses[0][i][1], poses[1][i][1])
    assert sizes[0] < 0.7 * sizes[1]  # and it did retire map points
