"""Long recordings, the in-suite part: a 5-minute simulated session through
the fusion in a child process (tests/long_recording_check.py): every sample present, no NaN,
peak RSS bounded. The 60-minute figures are in docs/robustness.md (same script, run by hand)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.slow
def test_five_minute_session_complete_and_bounded(tmp_path):
    spec = importlib.util.spec_from_file_location("long_recording_check", HERE / "long_recording_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.check(300.0, work=str(tmp_path))
    f = r["fusion"]
    assert f["rows"] == f["thigh_samples"] == 30000
    assert f["nan_rows"] == 0 and f["nan_rows_unflagged"] == 0
    assert r["camera"]["frames"] == 9000
    assert set(f["files"]) == {"joints_fusion.csv", "orientations_fusion.csv", "diagnostics_fusion.npz",
                               "fusion_flags_fusion.csv"}
    lines = (tmp_path / "results" / "joints_fusion.csv").read_text().splitlines()
    assert len(lines) == 1 + 30000
    # Memory scaling is measured by `make bench` (bench/scaling.py: peak per 1000 samples and
    # its exponent); this bound catches a blow-up. A warm child peaks at 290-300 MB (~250 MB is
    # numba, numpy, scipy and opencv loaded).
    assert f["peak_rss_mb_before_truth"] < 600
    assert f["rmse_cm"]["knee"] < 2.0 and f["rmse_cm"]["ankle"] < 2.5, f["rmse_cm"]


def test_child_peak_memory_is_its_own_not_the_parents():
    # ru_maxrss survives exec on Linux: a child of a large parent would report the parent's
    # size. The check reads the child's own high-water mark.
    if not Path("/proc/self/status").is_file():
        pytest.skip("needs /proc/self/status (Linux)")
    import subprocess
    import sys

    ballast = bytearray(400 * 2**20)
    ballast[::4096] = b"\x01" * len(ballast[::4096])  # resident, not just reserved
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('c', sys.argv[1])\n"
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
            "print(m._peak_rss_mb())\n")
    r = subprocess.run([sys.executable, "-c", code, str(HERE / "long_recording_check.py")],
                       capture_output=True, text=True, check=True)
    rss_parent_mb = next(int(ln.split()[1]) / 1024 for ln in Path("/proc/self/status").read_text().splitlines()
                         if ln.startswith("VmRSS:"))
    del ballast
    assert rss_parent_mb > 400.0  # the parent really was large when the child started
    assert float(r.stdout) < 100.0, r.stdout
