"""numba's compilation paid once: every kernel cached, the warm-up stamp, the visible first run."""
from __future__ import annotations

import json
import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "legtrack"


def test_every_numba_kernel_is_cached_on_disk():
    found = 0
    for f in SRC.rglob("*.py"):
        for m in re.finditer(r"@(?:numba\.)?n?jit\b(\([^)]*\))?", f.read_text()):
            found += 1
            assert m.group(1) and "cache=True" in m.group(1), f"{f}: {m.group(0)} compiles on every run (cache=True)"
    assert found >= 10


def test_the_kernel_modules_list_is_complete():
    from legtrack.cli.warmup import KERNEL_MODULES
    with_njit = sorted("legtrack." + ".".join(f.relative_to(SRC).with_suffix("").parts)
                       for f in SRC.rglob("*.py") if any(d in f.read_text() for d in ("@njit", "@numba.njit", "@inner(")))
    # (legtrack._jit too: its compile options are part of every helper's compiled code)
    assert sorted(with_njit + ["legtrack._jit"]) == sorted(KERNEL_MODULES)


def test_stamp_decides_and_first_run_says_so(tmp_path, monkeypatch, capsys):
    from legtrack.cli import warmup
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("LEGTRACK_NO_WARMUP", raising=False)
    assert not warmup.is_warm()
    warmup.ensure_warm("simulate")            # needs no kernel: no check, no message
    assert capsys.readouterr().err == ""
    warmup.ensure_warm("track")               # empty cache: the compile minute is announced
    assert "first run in this environment: numba compiles the numerical kernels" in capsys.readouterr().err
    (tmp_path / "legtrack_x").mkdir()
    (tmp_path / "legtrack_x" / "k.nbi").write_bytes(b"")
    warmup.ensure_warm("track")               # kernels in the cache: silent
    assert capsys.readouterr().err == ""
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": warmup.stamp_key()}))
    assert warmup.is_warm()
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": "another environment"}))
    assert not warmup.is_warm()


def test_warmup_command_when_warm(tmp_path, monkeypatch, capsys):
    from legtrack.cli import warmup
    from legtrack.cli.main import main
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": warmup.stamp_key()}))
    assert main(["warmup"]) == 0
    assert "already compiled for this environment" in capsys.readouterr().err


def test_read_only_inputs_do_not_compile_a_second_split_kernel():
    """A read-only array (a frozen configuration's field, a memory-mapped recording) is a
    different numba type: the wrapper copies the small inputs, so one signature serves both."""
    import numpy as np

    from legtrack.imu.split import _split_kernel, split_orientation
    n = 50
    t = np.arange(n) * 0.01
    gyr = np.zeros((n, 3))
    acc = np.tile([0.0, 0.0, -9.81], (n, 1))
    mag = np.tile([20.0, 0.0, 40.0], (n, 1))
    field = np.array([20.0, 0.0, 40.0])
    a = split_orientation(t, gyr, acc, mag, field)
    before = len(_split_kernel.signatures)
    field.flags.writeable = False
    bias0 = np.zeros(3)
    bias0.flags.writeable = False
    b = split_orientation(t, gyr, acc, mag, field, bias0_rad_s=bias0)
    assert len(_split_kernel.signatures) == before
    np.testing.assert_array_equal(a.q_world_sensor, b.q_world_sensor)


def test_a_track_scope_stamp_covers_track_not_live(tmp_path, monkeypatch, capsys):
    """``legtrack warmup --scope track`` (what ``make demo`` runs) covers the tracking commands;
    ``live`` and ``orientation`` then say that they compile their own kernels on first use."""
    from legtrack.cli import warmup
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("LEGTRACK_NO_WARMUP", raising=False)
    (tmp_path / "legtrack_x").mkdir()
    (tmp_path / "legtrack_x" / "k.nbi").write_bytes(b"")
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": warmup.stamp_key(), "scope": "track"}))
    assert warmup.is_warm("track") and not warmup.is_warm("all") and not warmup.is_warm()
    for command in ("track", "batch", "demo", "overlay", "calibrate", "evaluate"):
        warmup.ensure_warm(command)
        assert capsys.readouterr().err == "", command
    for command in ("live", "orientation"):
        assert warmup.ensure_warm(command) is True
        assert f"first `legtrack {command}` in this environment: numba compiles its kernels" in capsys.readouterr().err
    # said once: after a run of `legtrack live` to its end, only `orientation` is still new
    warmup.note_first_use("live")
    assert warmup.ensure_warm("live") is False and capsys.readouterr().err == ""
    assert warmup.ensure_warm("orientation") is True
    assert "first `legtrack orientation`" in capsys.readouterr().err
    assert json.loads((tmp_path / warmup.STAMP_NAME).read_text())["scope"] == "track"
    # a full warm-up's stamp covers both; one written before scopes existed counts as full
    for stamp in ({"key": warmup.stamp_key(), "scope": "all"}, {"key": warmup.stamp_key()}):
        (tmp_path / warmup.STAMP_NAME).write_text(json.dumps(stamp))
        assert warmup.is_warm("track") and warmup.is_warm("all")
        warmup.ensure_warm("live")
        assert capsys.readouterr().err == ""
    # a narrower stamp does not stop a full warm-up: warm() goes on to compile (checked by its guard)
    (tmp_path / warmup.STAMP_NAME).write_text(json.dumps({"key": warmup.stamp_key(), "scope": "track"}))
    assert warmup.warm(scope="track") is False
    import pytest
    with pytest.raises(ValueError, match="expected one of track, all"):
        warmup.warm(scope="everything")


def test_track_scope_leaves_out_the_live_and_orientation_steps(tmp_path):
    from legtrack.cli import warmup
    assert [w for w, _ in warmup._steps(tmp_path, "track")] == [
        "a 2 s simulated session", "tracking, default preset", "the report's modules"]
    assert [w for w, _ in warmup._steps(tmp_path, "all")][1:-1] == [
        "tracking, default preset", "tracking, paper preset", "IMU orientation methods", "live tracking"]
    assert warmup.units_of("track") == ("ekf", "camera", "hip", "split")
    assert warmup.units_of("all") == tuple(warmup.UNITS)


def test_assignment_longest_processing_time_first():
    """Known answers: the largest unit alone when it outweighs the rest's best split; every
    unit once; a following unit with the one it follows; the same answer every time."""
    from legtrack.cli.warmup import assign
    costs = {"ekf": 21.0, "camera": 17.0, "hip": 8.0, "split": 7.0, "orientation": 4.0, "live": 6.0}
    # 21 | 17 -> hip to 17 (25) -> split to 21 (28) -> LPT's answer, loads 28 and 25
    assert assign(("ekf", "camera", "hip", "split"), 2, costs) == (("ekf", "split"), ("camera", "hip"))
    assert assign(("ekf", "camera", "hip", "split"), 1, costs) == (("ekf", "camera", "hip", "split"),)
    assert assign(("ekf", "camera", "hip", "split"), 4, costs) == (("ekf",), ("camera",), ("hip",), ("split",))
    assert assign(("ekf", "hip"), 4, costs) == (("ekf",), ("hip",))          # no empty process
    # the EKF outweighing everything else together: alone in its process
    big = dict(costs, ekf=40.0)
    assert assign(("ekf", "camera", "hip", "split"), 2, big) == (("ekf",), ("camera", "hip", "split"))
    # live follows the EKF: one group of 27 (ekf 21 + live 6) first, then 17, 8, 7, 4
    assert assign(tuple(costs), 2, costs) == (("ekf", "live", "orientation"), ("camera", "hip", "split"))
    # equal costs: the order of the units decides, so the answer does not depend on the dict's order
    flat = dict.fromkeys(costs, 1.0)
    assert assign(("ekf", "camera", "hip", "split"), 2, flat) == (("ekf", "hip"), ("camera", "split"))
    import pytest
    with pytest.raises(ValueError, match="at least 1"):
        assign(("ekf",), 0, costs)


def test_assignment_covers_every_unit_once_for_any_costs():
    from hypothesis import given, settings, strategies as st

    from legtrack.cli.warmup import FOLLOWS, UNITS, assign, units_of

    @settings(max_examples=200, deadline=None)
    @given(st.lists(st.floats(0.0, 100.0), min_size=len(UNITS), max_size=len(UNITS)), st.integers(1, 6),
           st.sampled_from(("track", "all")))
    def check(values, n, scope):
        costs = dict(zip(UNITS, values))
        units = units_of(scope)
        plan = assign(units, n, costs)
        assert plan == assign(units, n, dict(reversed(list(costs.items()))))     # deterministic
        flat = [u for p in plan for u in p]
        assert sorted(flat) == sorted(units) and len(plan) <= n and all(plan)
        for u, first in FOLLOWS.items():       # a following unit runs after its unit, in its process
            if u in units:
                p = next(p for p in plan if u in p)
                assert first in p and p.index(first) < p.index(u)
        # LPT's bound: no process above the mean load plus the largest group
        loads = [sum(costs[u] for u in p) for p in plan]
        groups = [costs[u] + sum(costs[v] for v, f in FOLLOWS.items() if f == u and v in units)
                  for u in units if u not in FOLLOWS or FOLLOWS[u] not in units]
        assert max(loads) <= sum(loads) / len(plan) + max(groups) + 1e-9
    check()


def test_the_unit_costs_name_every_unit_and_unknown_units_are_refused(tmp_path):
    import pytest

    from legtrack.cli import warmup
    assert set(warmup.UNIT_COST_S) == set(warmup.UNITS)
    assert all(v > 0 for v in warmup.UNIT_COST_S.values())
    assert set(warmup.FOLLOWS) <= set(warmup.UNITS) and set(warmup.FOLLOWS.values()) <= set(warmup.UNITS)
    with pytest.raises(ValueError, match="expected one of ekf, camera"):
        warmup.run_unit("everything", tmp_path)


def test_bytecode_is_written_where_python_does_not(tmp_path, monkeypatch):
    """``PYTHONDONTWRITEBYTECODE``: the warm-up writes the bytecode of the modules imported."""
    import importlib
    import importlib.util
    import sys

    from legtrack.cli import warmup
    src = tmp_path / "legtrack_bytecode_probe.py"
    src.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    importlib.invalidate_caches()
    mod = importlib.import_module("legtrack_bytecode_probe")
    cfile = Path(importlib.util.cache_from_source(str(src)))
    assert mod.X == 1 and not cfile.exists()
    warmup._write_bytecode()
    assert cfile.is_file()
    sys.modules.pop("legtrack_bytecode_probe")
    cfile.unlink()
    # inside the warm-up Python writes it as it imports; the flag is put back after
    with warmup._bytecode():
        assert not sys.dont_write_bytecode
        importlib.import_module("legtrack_bytecode_probe")
    assert sys.dont_write_bytecode and cfile.is_file()
    sys.modules.pop("legtrack_bytecode_probe")


def test_no_kernel_is_compiled_again_for_a_literal_argument():
    """A constant passed from one kernel to another (``f(x, 3)``, ``n = 0`` then ``f(x, n)``)
    makes numba compile a second copy of the callee typed for that literal: seconds of the
    first run each. The kernels of these sources in this environment's cache (filled by
    ``legtrack warmup`` and the tests before this one) must hold none."""
    import importlib

    import pytest
    from numba.core.dispatcher import Dispatcher

    from legtrack.cli.warmup import KERNEL_MODULES
    mods = [importlib.import_module(name) for name in KERNEL_MODULES]
    # A callee's index keeps the entries an older version of its callers made (its own source
    # did not change): only entries written since the newest kernel source count.
    newest_source = max(Path(m.__file__).stat().st_mtime for m in mods)
    literal, checked = [], 0
    for name, mod in zip(KERNEL_MODULES, mods):
        for attr, disp in sorted(vars(mod).items()):
            if not isinstance(disp, Dispatcher) or disp.py_func.__module__ != name:
                continue
            try:    # numba's cache index, as numba reads it: empty when missing or made for older sources
                cache_file = disp._cache._cache_file
                index = cache_file._load_index()
                folder = Path(cache_file._cache_path)
            except Exception as e:   # another numba's private layout: nothing to check
                pytest.skip(f"numba's cache index of {name}.{attr} cannot be read here ({e!r})")
            for key, data_file in index.items():
                data = folder / data_file
                if not data.is_file() or data.stat().st_mtime < newest_source:
                    continue
                checked += 1
                if "Literal[" in repr(key):
                    literal.append(f"{name}.{attr}")
    if not checked:
        pytest.skip("no kernel of these sources in the numba cache to inspect")
    assert not literal, f"kernels compiled for a literal argument: {literal}"


def test_the_track_scope_compiles_no_orientation_filter_of_legtrack_orientation(tmp_path, monkeypatch):
    """Gradient descent and Madgwick as single-IMU filters serve ``legtrack orientation`` only
    (scope ``all``); the EKF unit runs neither the split filter nor a hip kernel."""
    import legtrack.fusion
    from legtrack.cli import warmup
    ran = []
    monkeypatch.setattr(warmup, "_orientation_methods", lambda d, methods: ran.append(methods))
    monkeypatch.setattr(warmup, "_hip_kernels", lambda d: ran.append("hip"))
    monkeypatch.setattr(warmup, "_live", lambda d: ran.append("live"))
    monkeypatch.setattr(legtrack.fusion, "run_fusion", lambda *a, **kw: ran.append((a[2], kw)))
    monkeypatch.setattr("legtrack.io.read_session", lambda *a, **kw: None)
    for u in warmup.units_of("track"):
        if u != "camera":
            warmup.run_unit(u, tmp_path)
    assert ran[1:] == ["hip", ("split",)]
    mode, kw = ran[0]
    assert mode == "imu" and kw["hip"] == "none" and kw["params"].imu_orientation == "gd"
    ran.clear()
    for u in ("orientation", "live"):
        warmup.run_unit(u, tmp_path)
    assert ran == [("gd", "madgwick"), ("ekf",), "live"]
