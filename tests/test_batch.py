"""``legtrack batch``: process pool and Dask agree, a killed batch resumes, failures are reported."""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from legtrack.batch import BatchParams, find_sessions, run_batch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def batch_root(tmp_path_factory):
    """Three tiny IMU-only sessions (3 s walks, no video, with a reference) and one broken one."""
    from legtrack.simulate import simulate_session
    root = tmp_path_factory.mktemp("batch") / "root"
    for i, name in enumerate(("lab/s1", "lab/s2", "s3")):
        simulate_session(root / name, scenario="walk", seed=10 + i, duration_s=3.0, static_s=0.5,
                         render_video=False, progress=False)
    (root / "broken").mkdir()
    (root / "broken" / "session.toml").write_text('format = "legtrack-session/1"\n', encoding="utf-8")
    return root


def _rows(out: Path, drop=("wall_s",)) -> list:
    rows = list(csv.DictReader(io.StringIO((out / "summary.csv").read_text(encoding="utf-8"))))
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


def test_find_sessions_skips_the_output_folder(batch_root, tmp_path):
    inside = batch_root / "out_inside"
    found = [p.relative_to(batch_root).as_posix() for p in find_sessions(batch_root, exclude=inside)]
    assert found == ["broken", "lab/s1", "lab/s2", "s3"]


@pytest.fixture
def restored_environ():
    """The process environment as it was, put back after the test (LocalCluster sets thread and
    malloc variables in its caller's environment for its workers; no later test may inherit them)."""
    saved = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(saved)


def test_pool_and_dask_give_identical_summaries(batch_root, tmp_path, restored_environ):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed "
                                                                 "(pip install 'legtrack[dask]')")
    rows_pool = run_batch(batch_root, tmp_path / "pool", jobs=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"PYTHONPATH": os.environ.get("PYTHONPATH", str(ROOT / "src"))}) as cluster:
        rows_dask = run_batch(batch_root, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert [r["status"] for r in rows_pool] == ["failed", "done", "done", "done"]
    assert _rows(tmp_path / "pool") == _rows(tmp_path / "dask")
    got = {r["session"]: r for r in _rows(tmp_path / "pool")}
    assert "key subject.side: missing required key" in got["broken"]["error"]
    for name in ("lab/s1", "lab/s2", "s3"):
        r = got[name]
        assert r["modes"] == "imu" and float(r["duration_s"]) == pytest.approx(3.0, abs=0.05)
        # the simulator's clean IMUs: knee and ankle within a few centimetres of the reference
        assert 0.0 < float(r["rmse_imu_knee_cm"]) < 3.0 and 0.0 < float(r["rmse_imu_ankle_cm"]) < 5.0
        assert (tmp_path / "pool" / name / "angles_imu.mot").is_file()
        assert (tmp_path / "pool" / name / "evaluation.json").is_file()
    md = (tmp_path / "pool" / "summary.md").read_text(encoding="utf-8")
    assert "## Overall" in md and "| failed | 1 |" in md and "| done | 3 |" in md


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    return [sys.executable, "-m", "legtrack.cli.main", *args], env


def _finished(out: Path) -> list:
    """Sessions the summary lists as finished (the batch rewrites it after each one)."""
    try:
        return [r for r in _rows(out) if r["status"] == "done"]
    except (OSError, KeyError):
        return []


def test_killed_batch_resumes_and_redoes_nothing(batch_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(batch_root, root, ignore=shutil.ignore_patterns("broken"))
    out = tmp_path / "out"
    cmd, env = _cli("batch", str(root), "--out", str(out), "--jobs", "1", "--quiet")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not _finished(out):
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        assert _finished(out), "no session finished before the batch stopped or timed out"
        os.killpg(proc.pid, signal.SIGKILL)  # the batch and its pool worker
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    done_first = {p.parent.relative_to(out).as_posix(): p.read_bytes() for p in out.glob("**/run.json")
                  if (p.parent / "evaluation.json").is_file()}
    assert 1 <= len(done_first) < 3, "the kill came too late to test a resume"
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    status = {row["session"]: row["status"] for row in _rows(out)}
    assert set(status) == {"lab/s1", "lab/s2", "s3"}
    for name, before in done_first.items():
        assert status[name] == "skipped"
        assert (out / name / "run.json").read_bytes() == before  # not redone
    assert sorted(v for k, v in status.items() if k not in done_first) == ["done"] * (3 - len(done_first))
    assert not list(out.glob("**/.staging-*"))
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "0 done, 3 skipped" in r.stdout


def test_a_changed_parameter_or_input_reruns_the_session(batch_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(batch_root / "s3", root / "s3")
    out = tmp_path / "out"
    assert [r["status"] for r in run_batch(root, out, jobs=1, progress=False)] == ["done"]
    assert [r["status"] for r in run_batch(root, out, jobs=1, progress=False)] == ["skipped"]
    from legtrack.io.opensim import OpenSimParams
    p = BatchParams(opensim=OpenSimParams(trc_units="m"))
    assert [r["status"] for r in run_batch(root, out, p, jobs=1, progress=False)] == ["done"]
    with open(root / "s3" / "session.toml", "a", encoding="utf-8") as f:
        f.write("\n# a comment changes the file's hash\n")
    assert [r["status"] for r in run_batch(root, out, p, jobs=1, progress=False)] == ["done"]
    run = json.loads((out / "s3" / "run.json").read_text())
    assert run["opensim"]["trc_units"] == "m"


def test_cli_exit_status_and_one_line_errors(batch_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(batch_root / "broken", root / "broken")
    cmd, env = _cli("batch", str(root), "--out", str(tmp_path / "out"), "--jobs", "1", "--quiet")
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1
    lines = [x for x in r.stderr.splitlines() if x.startswith("legtrack batch: broken:")]
    assert len(lines) == 1 and "session.toml: key subject.side: missing required key" in lines[0]
    assert "Traceback" not in r.stderr
    cmd, env = _cli("batch", str(tmp_path / "nothing"), "--out", str(tmp_path / "o2"))
    (tmp_path / "nothing").mkdir()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "no session folder" in r.stderr
