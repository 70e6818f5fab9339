"""vo.artifacts: stage keys follow inputs, options and the code of every module a stage imports."""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

import pytest

from anfis_torch import atomic
from vo import artifacts


def test_vo_writes_through_the_one_atomic_implementation() -> None:
    for name in atomic.__all__:
        assert getattr(artifacts, name) is getattr(atomic, name), name


def test_closure_of_the_opencv_backend_holds_what_it_imports_and_not_the_rest() -> None:
    names = {name for name, _ in artifacts.module_closure("vo.reconstruct.opencv")}
    assert {"vo.reconstruct.opencv", "vo.reconstruct.ground", "vo.reconstruct.types"} <= names
    assert {"vo.reconstruct", "vo"} <= names  # parent packages run too
    # imported only for type checking, or by other stages: not part of the reconstruction
    assert not names & {"vo.datasets", "vo.fusion", "vo.reconstruct.colmap", "anfis_torch.model"}


def _copy_package(tmp_path: Path) -> Path:
    """A private copy of the vo and anfis_torch sources, importable first on sys.path."""
    root = Path(artifacts.__file__).resolve().parents[1]
    for package in artifacts.PROJECT_PACKAGES:
        shutil.copytree(
            root / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    return tmp_path


def test_an_edit_to_any_module_the_opencv_backend_imports_changes_its_cache_key(
    tmp_path: Path,
) -> None:
    """Edits to the backend, to ground.py (which it imports) and to the types change the key."""
    import subprocess

    root = _copy_package(tmp_path)
    script = "from vo.artifacts import code_digest; print(code_digest('vo.reconstruct.opencv'))"
    env = {**os.environ, "PYTHONPATH": str(root)}

    def digest() -> str:
        out = subprocess.run(
            [sys.executable, "-c", script],
            env=env,
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()

    seen = {digest()}
    for module in ("reconstruct/opencv.py", "reconstruct/ground.py", "reconstruct/types.py"):
        with (root / "vo" / module).open("a") as handle:
            handle.write("\n# an edit\n")
        seen.add(digest())
    assert len(seen) == 4
    (root / "vo" / "fusion.py").open("a").write("\n# not imported by the backend\n")
    assert digest() in seen


def test_stage_key_changes_with_each_part() -> None:
    base = artifacts.stage_key("drive", {"seed": 1}, {"fps": 15.0}, code="a")
    assert len(base) == 32
    assert base == artifacts.stage_key("drive", {"seed": 1}, {"fps": 15.0}, code="a")
    others = {
        artifacts.stage_key("reconstruction", {"seed": 1}, {"fps": 15.0}, code="a"),
        artifacts.stage_key("drive", {"seed": 2}, {"fps": 15.0}, code="a"),
        artifacts.stage_key("drive", {"seed": 1}, {"fps": 10.0}, code="a"),
        artifacts.stage_key("drive", {"seed": 1}, {"fps": 15.0}, code="b"),
    }
    assert base not in others and len(others) == 4


def test_atomic_folder_appears_whole_or_not_at_all(tmp_path: Path) -> None:
    target = tmp_path / "drive"
    with pytest.raises(RuntimeError), artifacts.atomic_folder(target) as tmp:
        (tmp / "a.txt").write_text("half")
        raise RuntimeError("killed")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with artifacts.atomic_folder(target) as tmp:
        (tmp / "a.txt").write_text("whole")
    assert (target / "a.txt").read_text() == "whole"
    with artifacts.atomic_folder(target) as tmp:
        (tmp / "b.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    with pytest.raises(FileExistsError), artifacts.atomic_folder(target, replace=False):
        pass
    assert [p.name for p in tmp_path.iterdir()] == ["drive"]


def test_remove_stale_temporaries_leaves_fresh_ones_and_real_files(tmp_path: Path) -> None:
    stale_dir = tmp_path / ".drive.abc.tmp"
    stale_dir.mkdir()
    (stale_dir / "img.png").write_bytes(b"x")
    stale_file = tmp_path / ".traj.xyz.tmp.npz"
    stale_file.write_bytes(b"x")
    fresh = tmp_path / ".other.def.tmp"
    fresh.mkdir()
    kept = tmp_path / "result.tmp.txt"  # not hidden: not ours
    kept.write_text("keep")
    old = time.time() - 7200
    for path in (stale_dir, stale_file, kept):
        os.utime(path, (old, old))
    assert artifacts.remove_stale_temporaries(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.def.tmp", "result.tmp.txt"]
    assert artifacts.remove_stale_temporaries(tmp_path / "missing") == 0


def test_stage_lock_excludes_another_process_until_released(tmp_path: Path) -> None:
    import subprocess

    import filelock

    result = tmp_path / "drive"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from vo.artifacts import stage_lock\n"
            "with stage_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(30)",
            str(result),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(filelock.Timeout):
            with artifacts.stage_lock(result, timeout_s=0.2):
                pass
    finally:
        holder.kill()
        holder.wait()
    with artifacts.stage_lock(result, timeout_s=5.0):  # the kernel released the killed holder's
        pass


def test_stage_lock_in_a_folder_nobody_can_write_is_a_no_op(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(artifacts.os, "access", lambda path, mode: False)
    with artifacts.stage_lock(tmp_path / "drive"):
        pass
    assert list(tmp_path.iterdir()) == []
