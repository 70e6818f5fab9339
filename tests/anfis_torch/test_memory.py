"""anfis_torch.memory: the malloc settings apply on glibc and refuse bad thresholds."""

from __future__ import annotations

import platform
import statistics
import subprocess
import sys

import pytest

from anfis_torch.memory import retain_freed_memory


def test_a_threshold_out_of_glibc_range_is_refused_naming_the_argument():
    with pytest.raises(ValueError, match="threshold_bytes"):
        retain_freed_memory(64 * 1024 * 1024)
    with pytest.raises(ValueError, match="threshold_bytes"):
        retain_freed_memory(0)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="needs glibc's mallopt")
def test_an_epochs_temporaries_are_reused_without_new_page_faults():
    # In a fresh process: 20 ridge paths of a 256-unknown pooled system (the temporaries of
    # ridge="auto" in one epoch). With glibc's defaults their blocks are new mappings every
    # time and their pages fault in again; once retained, they are reused. The count of
    # minor page faults is the kernel's own record. The median call is compared: a retained
    # heap still grows now and then (a few hundred pages in 2 or 3 of the 20 calls), and the
    # totals of one process moved by 2x between runs.
    code = """
import resource, sys
import torch
from anfis_torch.lstsq import pooling_matrix, solve_ridge_path
from anfis_torch.memory import retain_freed_memory
torch.set_num_threads(1)
if sys.argv[1] == "1":
    assert retain_freed_memory()
A = torch.randn(1000, 256, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
G, r = A.T @ A, A.T @ A[:, 0]
pool = pooling_matrix(torch.ones(64, 4, dtype=torch.bool), torch.float64)
solve_ridge_path(G, r, [1e-6, 1e-3, 1.0, 10.0], pool=pool)
faults = []
for _ in range(20):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    solve_ridge_path(G, r, [1e-6, 1e-3, 1.0, 10.0], pool=pool)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(" ".join(map(str, faults)))
"""
    faults = [
        [
            int(n)
            for n in subprocess.check_output([sys.executable, "-c", code, flag], text=True).split()
        ]
        for flag in ("0", "1")
    ]
    default_median, retained_median = (statistics.median(calls) for calls in faults)
    assert default_median > 100, faults  # the default really does fault in every call
    assert retained_median <= default_median / 10, faults
