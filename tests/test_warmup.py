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
                       for f in SRC.rglob("*.py") if "@njit" in f.read_text() or "@numba.njit" in f.read_text())
    assert with_njit == sorted(KERNEL_MODULES)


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
