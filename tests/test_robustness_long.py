"""Long recordings (issue 10, item 4), the in-suite part: a 5-minute simulated session through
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
    # Memory is measured by `make bench` (bench/scaling.py: peak per 1000 samples and its
    # exponent); this bound only catches a gross blow-up. A warm child peaks at 290-300 MB
    # (~250 MB is numba, numpy, scipy and opencv loaded); inside the whole suite on a fresh
    # clone it has also read 980-990 MB (docs/robustness.md), so the bound sits above that.
    assert f["peak_rss_mb_before_truth"] < 2000
    assert f["rmse_cm"]["knee"] < 2.0 and f["rmse_cm"]["ankle"] < 2.5, f["rmse_cm"]
