"""Numeric CSV: round trips within %.9g, and strict errors that name file, line and column."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from legtrack.errors import InputError
from legtrack.io.csvio import format_rows, parse_numeric_csv, read_numeric_csv, write_numeric_csv

COLS = ("time_s", "a_m", "b_m")
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=finite))
def test_finite_floats_round_trip_within_9_digits(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("csv") / "x.csv"
    write_numeric_csv(p, COLS, data)
    back = read_numeric_csv(p, COLS)
    assert back.shape == data.shape
    # %.9g keeps 9 significant digits: relative error below 5e-9 (plus subnormal slack).
    np.testing.assert_allclose(back, data, rtol=5.1e-9, atol=1e-300)


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 5), st.just(3)),
              elements=st.one_of(finite, st.just(np.nan))))
def test_nan_written_empty_reads_back_nan(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("csv") / "x.csv"
    write_numeric_csv(p, COLS, data, empty_nan=True)
    back = read_numeric_csv(p, COLS, allow_empty=COLS)
    np.testing.assert_array_equal(np.isnan(back), np.isnan(data))
    ok = ~np.isnan(data)
    np.testing.assert_allclose(back[ok], data[ok], rtol=5.1e-9, atol=1e-300)


def test_deterministic_text_and_int_columns():
    s = format_rows(np.array([[0, 0.1, 1e-20], [3, -2.5, 123456789012.0]]), int_columns=(0,))
    assert s == "0,0.1,1e-20\n3,-2.5,1.23456789e+11\n"


def _write(tmp_path, text, name="x.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, where, msg", [
    ("", "", "empty file: expected the header time_s,a_m,b_m"),
    ("time_s,a_m\n1,2\n", "line 1", "missing column b_m: expected the header"),
    ("time_s,a_m,bb_m\n1,2,3\n", "line 1", "missing column b_m (found 'bb_m': misnamed?)"),
    ("time_s,b_m,a_m\n1,2,3\n", "line 1", "columns in the wrong order"),
    ("time_s;a_m;b_m\n1;2;3\n", "line 1", "the header is not comma-separated"),
    ("time_s,a_m,b_m,c\n1,2,3,4\n", "line 1", "unexpected column 'c'"),
    ("time_s,a_m,b_m\n", "", "expected at least 1 data row(s), found 0"),
    ("time_s,a_m,b_m\n1,2,3\n4,5\n", "line 3", "expected 3 comma-separated values, found 2"),
    ("time_s,a_m,b_m\n1,2,3\n4,five,6\n", "line 3, column a_m", "expected a number, got 'five'"),
    ("time_s,a_m,b_m\n1,,3\n", "line 2, column a_m", "empty cell: expected a number"),
])
def test_strict_errors_name_the_place(tmp_path, text, where, msg):
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as e:
        read_numeric_csv(p, COLS)
    [prob] = e.value.problems
    assert prob.file == str(p) and prob.where == where
    assert msg in prob.message


def test_not_utf8_and_missing_file(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes("time_s,a_m,b_m\n1,2,3\n".encode("utf-16"))
    with pytest.raises(InputError, match="not UTF-8 text"):
        read_numeric_csv(p, COLS)
    with pytest.raises(InputError, match="missing file"):
        read_numeric_csv(tmp_path / "nope.csv", COLS)


def test_bom_crlf_nan_and_empty_allowed(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes(b"\xef\xbb\xbftime_s,a_m,b_m\r\n1,nan,3\r\n2,,inf\r\n")
    a = read_numeric_csv(p, COLS, allow_empty=("a_m",))
    assert a[0, 0] == 1 and np.isnan(a[0, 1]) and np.isnan(a[1, 1]) and np.isinf(a[1, 2])


def test_collecting_mode_reports_every_cell(tmp_path):
    rows = ["time_s,a_m,b_m"] + [f"{i},x{i},{i}" for i in range(30)] + ["1,2"]
    p = _write(tmp_path, "\n".join(rows) + "\n")
    data, unreadable, probs = parse_numeric_csv(p, COLS)
    assert data.shape == (31, 3) and unreadable[:30, 1].all() and unreadable[30].all()
    assert not unreadable[:30, [0, 2]].any()
    np.testing.assert_array_equal(data[:30, 0], np.arange(30))
    assert len(probs) == 21  # 20 listed, then the count
    assert probs[0].where == "line 2, column a_m" and probs[0].message == "expected a number, got 'x0'"
    assert probs[-1].message == "... and 11 more unreadable cells or rows"
    collected: list = []
    assert read_numeric_csv(p, COLS, problems=collected) is not None and len(collected) == 21


def _tricky(n=400, k=7, seed=3):
    """Values whose text is easy to get wrong: signed zeros, NaN, infinities, integers, tiny and huge."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, k)) * 10.0 ** rng.integers(-20, 20, size=(n, k))
    special = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, -1.0, 123456789.0, 0.1, 1e16, 5e-324, 2.0 ** 53])
    a.flat[rng.choice(a.size, a.size // 3, replace=False)] = rng.choice(special, a.size // 3)
    return a


def test_format_table_is_each_cell_formatted_alone():
    import io
    from legtrack.io.csvio import format_table
    a = _tricky()
    # np.savetxt's text (format_rows before it formatted whole rows), NaN and inf included
    b = np.where(np.isfinite(a), a, 0.0)
    b[:, 0] = np.round(b[:, 0] * 1e-15)
    buf = io.StringIO()
    np.savetxt(buf, b, delimiter=",", fmt=["%d"] + ["%.9g"] * 6)
    assert format_rows(b, int_columns=(0,)) == buf.getvalue()
    buf = io.StringIO()
    np.savetxt(buf, a, delimiter=",", fmt="%.9g")
    assert format_rows(a) == buf.getvalue()
    # the per-cell f-strings of the OpenSim and TRC writers, with a text for non-finite cells
    for sub in ("NaN", ""):
        want = ["\t".join(f"{x:.10g}" if np.isfinite(x) else sub for x in row) for row in a]
        assert format_table(a, "%.10g", "\t", sub) == want
    seps = ["\t", ",", ",", ",", "\t", ","]
    want = ["".join(c + s for c, s in zip([f"{x:.6g}" if np.isfinite(x) else "" for x in row], seps + [""]))
            for row in a]
    assert format_table(a, "%.6g", seps, "") == want
    # one column left to its format's own text of NaN, the others replaced
    want = ["\t".join(f"{x:.9g}" if j == 0 or np.isfinite(x) else "NaN" for j, x in enumerate(row)) for row in a]
    assert format_table(a, "%.9g", "\t", [None] + ["NaN"] * 6) == want
