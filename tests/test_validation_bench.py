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


def _record(name, realism, scenario, seed, fig, disturbed=False, family="validation", fig_in_view=None,
            stretches=()):
    figures = {m: {j: {k: fig(m, j, k) for k in V.METRICS} for j in V.JOINTS} for m in V.MODES}
    fiv = fig_in_view or fig
    in_view = {m: {j: {k: fiv(m, j, k) for k in V.METRICS} for j in V.JOINTS} for m in V.MODES}
    return {"family": family, "name": name, "realism": realism, "scenario": scenario, "seed": seed,
            "disturbed": disturbed, "status": "done", "figures": figures, "figures_in_view": in_view,
            "stretches": list(stretches)}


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
    ts = V.targets(recs, "figures")
    by = {t["name"]: t for t in ts}
    assert all(t["met"] for n, t in by.items() if n.startswith("validation clean")), ts
    lab = next(t for n, t in by.items() if n.startswith("validation lab, every session"))
    assert not lab["met"] and "3 of 5 comparisons won" in lab["verdict"] and "walk-lab-902 ankle" in lab["verdict"]
    dist = next(t for n, t in by.items() if "within 1.5x" in n)
    # knee and hip 1.4x, ankle 0.84 / 2.5: the worst ratio is 1.4
    assert dist["met"] and abs(dist["measured"] - 1.4) < 1e-9
    recs[3]["figures"]["fusion"]["knee"]["3d"] = 0.6 * 1.6
    dist = next(t for t in V.targets(recs, "figures") if "within 1.5x" in t["name"])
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


def _stretch(distance_m, max_percent):
    return {"start_s": 5.0, "duration_s": 10.0, "distance_m": distance_m, "end_percent": 0.1,
            "max_percent": max_percent, "end_cm": 0.1, "max_cm": max_percent * distance_m}


def test_targets_on_the_rows_with_the_camera_and_the_drift_without():
    def whole(m, j, k):
        return 30.0          # an overground walk: the whole session mixes the drift in

    def in_view(m, j, k):
        return {"imu": 2.0, "camera": 0.5 if k == "2d" else 1.0, "fusion": 0.6}[m]
    walks = [_record("walk-clean-904", "clean", "walk", 904, whole, fig_in_view=in_view,
                     stretches=[_stretch(14.0, 2.0), _stretch(0.3, 80.0)]),     # in place: not judged
             _record("walk-clean-908", "clean", "walk", 908, in_view, stretches=[_stretch(12.0, 4.0)])]
    by = {t["name"]: t for t in V.targets(walks)}
    knee = next(t for n, t in by.items() if "fusion knee 3D worst" in n)
    assert knee["met"] and knee["measured"] == pytest.approx(0.6)
    drift = next(t for n, t in by.items() if "drift" in n)
    assert "2 stretches" in drift["name"] and drift["met"] and drift["measured"] == pytest.approx(4.0)
    assert "median 3.00 %" in drift["verdict"] and "walk-clean-908" in drift["verdict"]
    whole_knee = next(t for t in V.targets(walks, "figures") if "fusion knee 3D worst" in t["name"])
    assert not whole_knee["met"] and whole_knee["measured"] == pytest.approx(30.0)
    assert not any("drift" in t["name"] for t in V.targets(walks, "figures"))
    walks[1]["stretches"][0]["max_percent"] = 6.0
    drift = next(t for t in V.targets(walks) if "drift" in t["name"])
    assert not drift["met"] and drift["measured"] == pytest.approx(6.0)
    table = V.drift_table(walks).splitlines()
    assert len(table) == 2 + 2 and "walk-clean-904" in table[2]


def test_session_figures_and_stretches_from_an_evaluation():
    stats = {"norm": 1.5, "xz": 0.5, "Y": 1.2}
    ev = {"moving_start_s": 3.0,
          "position": {"moving": {"fusion": {"joints": {"knee": {"norm": 9.0, "xz": 9.0, "Y": 9.0}}}}},
          "camera_split": {"position": {"moving": {"with_camera": {"fusion": {"joints": {"knee": stats}}},
                                                   "without_camera": {}}},
                           "stretches": [{"start_s": 1.0, "end_s": 2.0, "duration_s": 1.0, "distance_m": 0.0,
                                          "drift": {"fusion": {"end_m": 0.01, "max_m": 0.02}}},
                                         {"start_s": 6.0, "end_s": 16.0, "duration_s": 10.0, "distance_m": 12.0,
                                          "drift": {"fusion": {"end_m": 0.01, "max_m": 0.24, "end_percent": 0.083,
                                                               "max_percent": 2.0}}}]}}
    assert V.session_figures(ev)["fusion"]["knee"]["3d"] == 9.0
    assert V.session_figures(ev, view="in_view")["fusion"]["knee"] == {"3d": 1.5, "2d": 0.5, "depth": 1.2}
    assert np.isnan(V.session_figures(ev, view="out_of_view")["fusion"]["knee"]["3d"])
    st = V.session_stretches(ev)
    assert len(st) == 1 and st[0]["max_cm"] == pytest.approx(24.0) and st[0]["max_percent"] == 2.0
