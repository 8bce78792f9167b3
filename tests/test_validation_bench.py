"""bench/validation.py's bookkeeping against known answers: the families, the statistics and
the target checks (the simulation and tracking run in tests/test_bench_smoke.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import validation as V  # noqa: E402


def test_families_are_disjoint_and_the_validation_family_fills_every_cell():
    t, v = set(V.FAMILY_SEEDS["tuning"]), set(V.FAMILY_SEEDS["validation"])
    assert not t & v
    specs = V.family_specs("validation", disturbed=True)
    base = [s for s in specs if not s.disturbed]
    assert len(base) == 24 and len({s.seed for s in base}) == 24
    for cell in V.CELLS:
        assert sum((s.scenario, s.realism) == cell for s in base) == 6
    dist = [s for s in specs if s.disturbed]
    assert len(dist) == 12 and all(s.realism == "lab" for s in dist)
    assert {(s.scenario, s.seed) for s in dist} == {(s.scenario, s.seed) for s in base if s.realism == "lab"}
    assert V.cell_of("validation", 900) == ("walk", "clean") and V.cell_of("validation", 903) == ("run", "lab")
    assert len({s.name for s in specs}) == len(specs)
    with pytest.raises(ValueError):
        V.family_specs("validation", [100])


def _record(name, realism, scenario, seed, fig, disturbed=False, family="validation"):
    figures = {m: {j: {k: fig(m, j, k) for k in V.METRICS} for j in V.JOINTS} for m in V.MODES}
    return {"family": family, "name": name, "realism": realism, "scenario": scenario, "seed": seed,
            "disturbed": disturbed, "status": "done", "figures": figures}


def test_stats_median_and_worst():
    recs = [_record(f"s{i}", "clean", "walk", 900 + 4 * i, lambda m, j, k, i=i: float(i + 1)) for i in range(5)]
    recs[2]["figures"]["fusion"]["knee"]["3d"] = float("nan")   # a missing figure is left out
    st = V.stats(recs)
    assert st["camera"]["ankle"]["2d"] == {"median": 3.0, "worst": 5.0, "n": 5}
    assert st["fusion"]["knee"]["3d"] == {"median": 3.0, "worst": 5.0, "n": 4}


def test_targets_known_answers():
    def good(m, j, k):
        return {"imu": 2.0, "camera": 0.5 if k == "2d" else 1.0, "fusion": 0.6}[m]
    recs = [_record("walk-clean-900", "clean", "walk", 900, good),
            _record("run-clean-901", "clean", "run", 901, good),
            _record("walk-lab-902", "lab", "walk", 902, good),
            _record("walk-lab-disturbed-902", "lab", "walk", 902, lambda m, j, k: 0.6 * 1.4, disturbed=True),
            # the tuning family is never checked, however bad
            _record("walk-clean-100", "clean", "walk", 100, lambda m, j, k: 99.0, family="tuning")]
    recs[2]["figures"]["fusion"]["ankle"]["3d"] = 2.5            # loses to the IMU (2.0) and the camera (1.0)
    ts = V.targets(recs)
    by = {t["name"]: t for t in ts}
    assert all(t["met"] for n, t in by.items() if n.startswith("validation clean")), ts
    lab = next(t for n, t in by.items() if n.startswith("validation lab, every session"))
    assert not lab["met"] and "3 of 5 comparisons won" in lab["verdict"] and "walk-lab-902 ankle" in lab["verdict"]
    dist = next(t for n, t in by.items() if "within 1.5x" in n)
    # knee and hip 1.4x, ankle 0.84 / 2.5: the worst ratio is 1.4
    assert dist["met"] and abs(dist["measured"] - 1.4) < 1e-9
    recs[3]["figures"]["fusion"]["knee"]["3d"] = 0.6 * 1.6
    dist = next(t for t in V.targets(recs) if "within 1.5x" in t["name"])
    assert not dist["met"] and "walk-lab-disturbed-902 knee" in dist["verdict"]


def test_targets_without_sessions_are_not_met():
    ts = V.targets([])
    assert ts and not any(t["met"] for t in ts)
    assert all("not measured" in t["verdict"] for t in ts)


def test_group_table_shape():
    st = V.stats([_record("a", "clean", "walk", 900, lambda m, j, k: 1.0)])
    tab = V.group_table(st).splitlines()
    assert len(tab) == 2 + 7                                  # imu 3D, camera and fusion 3D/2D/depth
    assert tab[2].startswith("| imu 3D | (reference) | 1.00 / 1.00")
    assert np.isfinite(st["fusion"]["hip"]["depth"]["median"])
