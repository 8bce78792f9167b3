"""`make demo`'s set-up: the venv without ensurepip where the outer pip can install into it."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


def _recipe(*args) -> str:
    """The commands `make demo` would run from scratch (nothing run: ``make -n -B``)."""
    return subprocess.run(["make", "-n", "-B", "-C", str(ROOT), "demo", *args], capture_output=True, text=True,
                          check=True).stdout


def test_an_outer_pip_installs_into_a_venv_made_without_ensurepip():
    out = _recipe("OUTER_PIP=yes", "PY=python3")
    assert "python3 -m venv --without-pip .venv" in out
    assert "python3 -m pip --python .venv/bin/python install --quiet --no-compile pip -e ." in out
    assert ".venv/bin/pip install" not in out
    assert out.index("--without-pip") < out.index("legtrack warmup --scope track") < out.index("legtrack demo")


def test_without_an_outer_pip_the_venvs_own_pip_installs():
    out = _recipe("OUTER_PIP=no", "PY=python3")
    assert "python3 -m venv .venv\n" in out and "--without-pip" not in out
    assert ".venv/bin/pip install --quiet --no-compile -e ." in out


def test_the_outer_pip_is_used_when_it_has_the_python_option(tmp_path):
    """pip 22.3 added ``--python``: the check decides by the version of $(PY)'s pip."""
    try:
        import pip
    except ImportError:
        has = False
    else:
        has = tuple(map(int, pip.__version__.split(".")[:2])) >= (22, 3)
    out = _recipe(f"PY={sys.executable}")
    assert ("--without-pip" in out) == has
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    bare = tmp_path / "bare" / "bin" / "python"                      # a Python without pip
    out = _recipe(f"PY={bare}")
    assert "--without-pip" not in out and f"{bare} -m venv .venv" in out
