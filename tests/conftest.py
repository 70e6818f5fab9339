"""Shared fixtures: device, dtype and the path of the shared real data."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _devices() -> list:
    """CPU always; CUDA where a device is present, marked `gpu` (`pytest -m gpu` runs those)."""
    import torch

    cuda = [pytest.param("cuda", marks=pytest.mark.gpu)] if torch.cuda.is_available() else []
    return ["cpu", *cuda]


@pytest.fixture(params=_devices())
def device(request: pytest.FixtureRequest):
    import torch

    return torch.device(request.param)


@pytest.fixture(params=["float32", "float64"])
def dtype(request: pytest.FixtureRequest):
    import torch

    return getattr(torch, request.param)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The read-only shared data folder; tests that need it skip where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Run the `slow` tests first, the rest in their collected order.

    `make test` hands whole test modules to one pytest-xdist worker per core (`--dist
    loadscope`, in the order of their first test); started first, the modules of the
    minutes-long end-to-end runs overlap the thousand short tests instead of running alone at
    the end.
    """
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
