"""TOML writing and editing: tomli-w for new files, tomlkit edits that keep what the user wrote."""
from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legtrack.io import read_session_config, write_session_config
from legtrack.io.toml_write import dumps, edit, write_toml

# keys and strings with any characters TOML can hold (no surrogates), non-ASCII included
_text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
_keys = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=8)
_scalars = st.one_of(_text, st.booleans(), st.integers(-2**63, 2**63 - 1),
                     st.floats(allow_nan=False), st.just(float("nan")))
_values = st.one_of(_scalars, st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
                    st.lists(_text, max_size=3))
_docs = st.dictionaries(_keys, st.one_of(_values, st.dictionaries(_keys, _values, max_size=4)), max_size=5)


def _equal(a, b):
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


@settings(max_examples=150, deadline=None)
@given(_docs)
def test_dumps_round_trips_any_keys_and_strings(doc):
    assert _equal(tomllib.loads(dumps(doc)), doc)


@settings(max_examples=100, deadline=None)
@given(_docs, _docs)
def test_edit_round_trips_and_keeps_comments(old, new):
    text = "# written by hand\n" + dumps(old)
    out = edit(text, new)
    got = tomllib.loads(out)
    assert out.startswith("# written by hand\n")
    for k, v in new.items():  # every new value is there
        if isinstance(v, dict) and isinstance(old.get(k), dict):
            assert all(_equal(got[k][kk], vv) for kk, vv in v.items())
        else:
            assert _equal(got[k], v)
    for k in old:  # nothing else is dropped
        assert k in got


def test_non_ascii_table_key_is_quoted():
    text = dumps({"é": {"a": 1}, "calibration": {"Größe": "1,80 m"}})
    assert '["é"]' in text and '"Größe" = "1,80 m"' in text
    assert tomllib.loads(text) == {"é": {"a": 1}, "calibration": {"Größe": "1,80 m"}}


def test_numpy_values_and_nan_are_written_exactly():
    doc = {"a": np.float64(0.1), "b": np.array([1.0, np.nan]), "c": np.int64(3), "d": np.bool_(True)}
    got = tomllib.loads(dumps(doc))
    assert got["a"] == 0.1 and got["c"] == 3 and got["d"] is True
    assert got["b"][0] == 1.0 and math.isnan(got["b"][1])


def test_edit_keeps_formatting_of_unchanged_values_and_removes_listed_keys():
    text = ('# top\n[camera] # the phone\nfps = 30.0   # nominal\nframes = "frames.csv"\nlens = "wide"\n'
            'q = [1, 0, 0, 0]\n')
    out = edit(text, {"camera": {"fps": 29.97, "q": [1, 0, 0, 0]}}, delete=lambda path: path[-1] in ("frames", "fps"))
    assert "# the phone" in out and "lens = \"wide\"" in out and "q = [1, 0, 0, 0]" in out
    assert "fps = 29.97   # nominal" in out or "fps = 29.97  # nominal" in out
    assert "frames" not in out


def test_write_toml_new_then_edited(tmp_path):
    p = tmp_path / "x.toml"
    write_toml(p, {"a": {"b": 1}})
    p.write_text("# mine\n" + p.read_text())
    write_toml(p, {"a": {"b": 2, "c": "ü"}})
    assert p.read_text().startswith("# mine\n")
    assert tomllib.loads(p.read_text()) == {"a": {"b": 2, "c": "ü"}}


def test_session_edit_keeps_comments_order_and_unknown_keys(tmp_path):
    from legtrack.io.sample import write_sample_session
    root = write_sample_session(tmp_path / "s")
    path = root / "session.toml"
    text = path.read_text(encoding="utf-8")
    text = text.replace("[subject]", "# measured with a tape\n[subject] # by hand\nage_years = 31  # ours", 1)
    text += '\n[notes]\n"Größe" = "1,80 m"  # the subject\'s height\n'
    path.write_text(text, encoding="utf-8")
    cfg = read_session_config(root)
    cfg = replace(cfg, subject=replace(cfg.subject, thigh_length_m=0.455),
                  extra={**cfg.extra, "é table": {"ключ": "значение"}})
    write_session_config(root, cfg)
    out = path.read_text(encoding="utf-8")
    for kept in ("# measured with a tape", "[subject] # by hand", "age_years = 31  # ours",
                 '"Größe" = "1,80 m"  # the subject\'s height'):
        assert kept in out
    assert out.index("[subject]") < out.index("[world]")  # order kept
    back = read_session_config(root)
    assert back.subject.thigh_length_m == 0.455
    assert back.extra["é table"] == {"ключ": "значение"} and back.extra["notes"] == {"Größe": "1,80 m"}
    assert tomllib.loads(out)["subject"]["age_years"] == 31


def test_session_edit_removes_a_dropped_optional_key(tmp_path):
    from legtrack.io.sample import write_sample_session
    root = write_sample_session(tmp_path / "s")
    cfg = read_session_config(root)
    if cfg.imus["thigh"].acc_range_m_s2 is None:
        pytest.skip("the sample session has no acc_range_m_s2 to drop")
    imus = {k: replace(v, acc_range_m_s2=None) for k, v in cfg.imus.items()}
    write_session_config(root, replace(cfg, imus=imus))
    assert "acc_range_m_s2" not in (root / "session.toml").read_text(encoding="utf-8")
    assert read_session_config(root).imus["thigh"].acc_range_m_s2 is None


def test_session_edit_removes_a_table_dropped_from_extra(tmp_path):
    from legtrack.io.sample import write_sample_session
    root = write_sample_session(tmp_path / "s")
    cfg = read_session_config(root)
    write_session_config(root, replace(cfg, extra={"calibration": {"intrinsics": {"rms_px": 0.3}}, "x": 1}))
    write_session_config(root, replace(cfg, extra={"x": 1}))
    doc = tomllib.loads((root / "session.toml").read_text(encoding="utf-8"))
    assert "calibration" not in doc and doc["x"] == 1
