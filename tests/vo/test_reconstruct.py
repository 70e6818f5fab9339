"""vo.reconstruct: backend table, on-disk cache, TUM writer, command line and validity mask."""

from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from vo.errors import VoError
from vo.reconstruct import VoTrajectory, reconstruct, save_tum

# `vo.reconstruct` is also the name of the function that `vo` exports; take the module itself.
rec = importlib.import_module("vo.reconstruct")

ROOT = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- a counting backend


@dataclasses.dataclass(frozen=True)
class FakeOptions:
    step: float = 1.0
    show_progress: bool = True


class FakeSequence:
    def __init__(self, n: int = 5, tag: str = "a") -> None:
        self.name = f"fake/{tag}"
        self.times_s = 0.1 * np.arange(n)
        self.tag = tag

    def __len__(self) -> int:
        return len(self.times_s)

    def fingerprint(self) -> str:
        return f"fake-{self.tag}-{len(self)}"


@pytest.fixture
def fake_backend(monkeypatch):
    """Register backend "fake" whose run counts its calls."""
    calls = []

    def run_fake(seq, options):
        calls.append((seq.name, options))
        n = len(seq)
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, 2, 3] = options.step * np.arange(n)
        valid = np.ones(n, bool)
        valid[1] = False
        return VoTrajectory(
            times_s=np.asarray(seq.times_s, float),
            T_world_cam=T,
            is_valid=valid,
            n_tracked=np.full(n, 7),
            n_inliers=np.full(n, 5),
            backend="fake",
        )

    module = types.ModuleType("fake_vo_backend")
    module.run_fake = run_fake
    module.FakeOptions = FakeOptions
    monkeypatch.setitem(sys.modules, "fake_vo_backend", module)
    monkeypatch.setitem(rec.BACKENDS, "fake", ("fake_vo_backend", "run_fake", "FakeOptions"))
    return calls


def test_second_run_reads_the_cache_and_does_not_reconstruct(fake_backend, tmp_path):
    seq = FakeSequence()
    first = reconstruct(seq, "fake", cache_dir=tmp_path)
    second = reconstruct(seq, "fake", cache_dir=tmp_path)
    assert len(fake_backend) == 1
    for field in ("times_s", "T_world_cam", "is_valid", "n_tracked", "n_inliers"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
    assert second.backend == "fake"
    assert second.is_valid.dtype == bool
    assert len(list(tmp_path.glob("fake-*.npz"))) == 1
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write left no temporary file


def test_cache_key_follows_sequence_and_options_but_not_the_progress_bar(fake_backend, tmp_path):
    reconstruct(FakeSequence(), "fake", cache_dir=tmp_path)
    reconstruct(FakeSequence(), "fake", FakeOptions(show_progress=False), cache_dir=tmp_path)
    assert len(fake_backend) == 1
    traj = reconstruct(FakeSequence(), "fake", FakeOptions(step=2.0), cache_dir=tmp_path)
    assert len(fake_backend) == 2
    assert traj.T_world_cam[-1, 2, 3] == pytest.approx(8.0)
    reconstruct(FakeSequence(tag="b"), "fake", cache_dir=tmp_path)
    assert len(fake_backend) == 3


def test_two_callers_of_one_reconstruction_compute_it_once(fake_backend, tmp_path, monkeypatch):
    # Two evaluation runs of one VO draw, started together: the second waits for the first's
    # cache file instead of reconstructing the same sequence a second time.
    import threading
    import time

    backend = sys.modules[rec.BACKENDS["fake"][0]]
    run_fake = backend.run_fake

    def run_slowly(seq, options):
        time.sleep(0.3)
        return run_fake(seq, options)

    monkeypatch.setattr(backend, "run_fake", run_slowly)
    got = []
    threads = [
        threading.Thread(
            target=lambda: got.append(reconstruct(FakeSequence(), "fake", cache_dir=tmp_path))
        )
        for _ in range(2)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(fake_backend) == 1 and len(got) == 2
    np.testing.assert_array_equal(got[0].T_world_cam, got[1].T_world_cam)


def test_cache_false_always_reconstructs_and_writes_nothing(fake_backend, tmp_path):
    reconstruct(FakeSequence(), "fake", cache=False, cache_dir=tmp_path)
    reconstruct(FakeSequence(), "fake", cache=False, cache_dir=tmp_path)
    assert len(fake_backend) == 2
    assert not list(tmp_path.iterdir())


def test_cache_dir_defaults_to_the_environment_variable(fake_backend, tmp_path, monkeypatch):
    monkeypatch.setenv(rec.CACHE_ENV, str(tmp_path / "env-cache"))
    reconstruct(FakeSequence(), "fake")
    assert len(list((tmp_path / "env-cache").glob("*.npz"))) == 1


def test_unreadable_cache_file_is_recomputed(fake_backend, tmp_path):
    reconstruct(FakeSequence(), "fake", cache_dir=tmp_path)
    (path,) = tmp_path.glob("*.npz")
    path.write_bytes(b"not an npz")
    reconstruct(FakeSequence(), "fake", cache_dir=tmp_path)
    assert len(fake_backend) == 2


def test_unknown_backend_and_wrong_options_are_named(fake_backend):
    with pytest.raises(ValueError, match="backend: unknown 'nope'"):
        reconstruct(FakeSequence(), "nope")
    with pytest.raises(ValueError, match="options: backend 'fake' takes FakeOptions"):
        reconstruct(FakeSequence(), "fake", options=object(), cache=False)


def test_backend_options_sets_and_parses_fields_and_names_bad_ones(fake_backend):
    assert rec.backend_options("fake") == FakeOptions()
    options = rec.backend_options("fake", {"step": "2.5"}, show_progress=False)
    assert options == FakeOptions(step=2.5, show_progress=False)
    assert rec.backend_options("fake", {"show_progress": "false"}).show_progress is False
    assert rec.backend_options("fake", {"step": 3}).step == 3
    with pytest.raises(ValueError, match=r"vo\.options: unknown field\(s\) \['stp'\]"):
        rec.backend_options("fake", {"stp": 1}, source="vo.options")
    with pytest.raises(ValueError, match=r"--option\.step: expected float, got 'fast'"):
        rec.backend_options("fake", {"step": "fast"}, source="--option")
    with pytest.raises(ValueError, match="show_progress: expected true or false"):
        rec.backend_options("fake", {"show_progress": "maybe"})


def test_option_pairs_are_split_at_the_first_equals_sign():
    assert rec.parse_option_pairs(["a=1", "b=x=y", "c="]) == {"a": "1", "b": "x=y", "c": ""}
    with pytest.raises(ValueError, match="'ground_scale': expected NAME=VALUE"):
        rec.parse_option_pairs(["ground_scale"])


def test_cli_passes_options_to_the_backend(fake_backend, tmp_path, monkeypatch, capsys):
    import vo.datasets

    monkeypatch.setattr(vo.datasets, "open_sequence", lambda path, layout=None: FakeSequence())
    out = tmp_path / "t.txt"
    argv = [str(tmp_path), "--backend", "fake", "--out", str(out), "--no-cache", "-q"]
    assert rec.main([*argv, "--option", "step=2"]) == 0
    assert fake_backend[-1][1] == FakeOptions(step=2.0, show_progress=False)
    assert np.loadtxt(out)[-1, 3] == pytest.approx(8.0)  # frame 4 at 4 x 2 m along z
    assert rec.main([*argv, "--option", "steps=2"]) == 1
    assert "--option: unknown field(s) ['steps']" in capsys.readouterr().err


def test_save_tum_writes_valid_frames_only(fake_backend, tmp_path):
    traj = reconstruct(FakeSequence(), "fake", cache=False)
    out = tmp_path / "t.txt"
    assert save_tum(traj, out) == 4
    rows = np.loadtxt(out)
    assert rows.shape == (4, 8)
    np.testing.assert_allclose(rows[:, 0], traj.times_s[traj.is_valid])
    np.testing.assert_allclose(rows[:, 1:4], traj.positions_vo[traj.is_valid])
    np.testing.assert_allclose(rows[:, 4:], np.tile([0, 0, 0, 1.0], (4, 1)))  # qx qy qz qw


def test_save_tum_refuses_a_trajectory_without_valid_frames(tmp_path):
    traj = VoTrajectory(
        np.arange(2.0),
        np.tile(np.eye(4), (2, 1, 1)),
        np.zeros(2, bool),
        np.zeros(2),
        np.zeros(2),
        "x",
    )
    with pytest.raises(VoError, match="no valid frame"):
        save_tum(traj, tmp_path / "t.txt")


def test_import_stays_light():
    code = (
        "import sys, vo.reconstruct; "
        "bad = {'cv2', 'pycolmap', 'torch', 'evo', 'scipy'} & set(sys.modules); "
        "print(sorted(bad)); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


# ----------------------------------------------------------------------------- command line


def test_cli_writes_tum_lines_of_valid_frames_and_then_reads_the_cache(
    shared_data, tmp_path, monkeypatch
):
    from vo.datasets import open_sequence

    out = tmp_path / "traj.txt"
    cache = tmp_path / "cache"

    def argv(path):
        recording = str(shared_data / "kitti_seq2_nielsen")
        return [recording, "--backend", "opencv", "--out", str(path), "--stop", "20"] + [
            "--cache-dir",
            str(cache),
            "-q",
        ]

    assert rec.main(argv(out)) == 0
    rows = np.loadtxt(out)
    assert rows.ndim == 2 and rows.shape[1] == 8
    seq = open_sequence(shared_data / "kitti_seq2_nielsen").subset(0, 20)
    assert set(rows[:, 0]) <= set(seq.times_s)
    assert rows.shape[0] >= 15  # a clean excerpt: nearly every frame tracked
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(rows[0, 1:4], 0.0, atol=1e-9)  # world = first valid camera
    # second run: served from the cache, the backend must not run
    import vo.reconstruct.opencv as frontend

    def boom(seq, options):
        raise AssertionError("reconstruction ran despite the cache")

    monkeypatch.setattr(frontend, "run_opencv", boom)
    out2 = tmp_path / "traj2.txt"
    assert rec.main(argv(out2)) == 0
    np.testing.assert_array_equal(np.loadtxt(out2), rows)


def test_cli_reports_a_missing_directory(tmp_path, capsys):
    assert rec.main([str(tmp_path / "absent"), "--out", str(tmp_path / "t.txt")]) == 1
    assert "absent" in capsys.readouterr().err


def test_cli_runs_as_a_module(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "vo.reconstruct", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert result.returncode == 0
    assert "--backend" in result.stdout


# ----------------------------------------------------------------------------- validity mask


class InjectedFrames:
    """A sequence whose frames `black` are black and `duplicate` repeat the frame before them."""

    def __init__(self, base, *, black=(), duplicate=()) -> None:
        self.base, self.black, self.duplicate = base, set(black), set(duplicate)
        self.name = f"{base.name}-injected"
        self.times_s = base.times_s
        self.intrinsics = base.intrinsics

    def __len__(self) -> int:
        return len(self.base)

    def frame(self, i: int) -> np.ndarray:
        if i in self.black:
            return np.zeros_like(self.base.frame(i))
        j = i
        while j in self.duplicate:
            j -= 1
        return self.base.frame(j)

    def fingerprint(self) -> str:
        return f"{self.base.fingerprint()}-{sorted(self.black)}-{sorted(self.duplicate)}"

    @property
    def ground_truth(self):
        raise AssertionError("the estimator read ground truth")


@pytest.mark.slow
def test_validity_mask_marks_black_and_duplicated_frames(shared_data):
    from vo.datasets import open_sequence
    from vo.metrics import ate

    base = open_sequence(shared_data / "kitti05_f0-299").subset(0, 60)
    black, duplicate = range(20, 24), range(38, 41)
    seq = InjectedFrames(base, black=black, duplicate=duplicate)
    traj = reconstruct(seq, "opencv", cache=False)
    injected = np.zeros(len(seq), bool)
    injected[list(black) + list(duplicate)] = True
    assert not traj.is_valid[injected].any()
    assert traj.is_valid[~injected].mean() >= 0.9
    # bridged poses lie between their tracked neighbours and are finite
    assert np.isfinite(traj.T_world_cam).all()
    z = traj.positions_vo[:, 2]
    assert z[19] <= z[21] <= z[24] or z[19] >= z[21] >= z[24]
    # the tracked frames still form one consistent trajectory
    v = traj.is_valid
    err = ate(seq.times_s[v], traj.positions_vo[v], base.ground_truth.positions_m[v], align="sim3")
    assert err.rmse_pct < 3.0
