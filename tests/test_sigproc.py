"""legtrack.sigproc against scipy.signal: the Butterworth design, filtfilt with scipy's
defaults and the peak finder with the options the gait events use, on random signals."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from legtrack import sigproc

signal = pytest.importorskip("scipy.signal")

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@given(wn=st.floats(1e-4, 0.9999))
def test_butterworth_design_is_scipys(wn):
    b, a = sigproc.butter2_lowpass(wn)
    bs, as_ = signal.butter(2, wn)
    np.testing.assert_allclose(b, bs, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a, as_, rtol=1e-12, atol=1e-12)


def test_butterworth_is_a_unit_gain_low_pass_at_its_cut_off():
    """Analytic: gain 1 at DC, 0 at Nyquist, 1/sqrt(2) at the cut-off."""
    wn = 0.24
    b, a = sigproc.butter2_lowpass(wn)
    for f, want in ((0.0, 1.0), (1.0, 0.0), (wn, 2 ** -0.5)):
        z = np.exp(1j * np.pi * f)
        gain = abs(np.polyval(b, z) / np.polyval(a, z))
        assert gain == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize("wn", [0.0, 1.0, -0.1, 1.5])
def test_butterworth_rejects_a_cut_off_outside_nyquist(wn):
    with pytest.raises(ValueError, match="between 0 and 1"):
        sigproc.butter2_lowpass(wn)


@settings(max_examples=60, deadline=None)
@given(x=arrays(float, st.integers(10, 400), elements=finite), wn=st.floats(0.01, 0.95))
def test_filtfilt_is_scipys(x, wn):
    b, a = signal.butter(2, wn)
    want = signal.filtfilt(b, a, x)
    got = sigproc.filtfilt(b, a, x)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(x).max()))


def test_filtfilt_along_an_axis_and_its_initial_conditions():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=(300, 3)), axis=0) + 50.0     # offset: the initial conditions matter
    b, a = sigproc.butter2_lowpass(0.1)
    np.testing.assert_allclose(sigproc.filtfilt(b, a, x, axis=0), signal.filtfilt(b, a, x, axis=0), rtol=1e-12)
    np.testing.assert_allclose(sigproc.lfilter_zi(b, a), signal.lfilter_zi(b, a), rtol=1e-12)
    # a constant passes unchanged (steady-state initial conditions, unit DC gain)
    np.testing.assert_allclose(sigproc.filtfilt(b, a, np.full(50, 7.0)), 7.0, rtol=1e-12)


def test_filtfilt_of_a_higher_order_filter_and_too_short_a_signal():
    b, a = signal.butter(4, 0.2)
    x = np.sin(np.arange(200) * 0.3) + 0.1 * np.arange(200)
    np.testing.assert_allclose(sigproc.filtfilt(b, a, x), signal.filtfilt(b, a, x), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="padlen = 9"):
        sigproc.filtfilt(*sigproc.butter2_lowpass(0.2), np.zeros(9))


# signals from a few levels, so that flat tops, ties and equal heights occur
levels = st.integers(-4, 4).map(float)


@settings(max_examples=300, deadline=None)
@given(x=st.one_of(arrays(float, st.integers(0, 120), elements=levels),
                   arrays(float, st.integers(0, 300), elements=finite)),
       height=st.one_of(st.none(), st.floats(-5, 5)), prominence=st.one_of(st.none(), st.floats(0, 6)),
       distance=st.one_of(st.none(), st.integers(1, 30), st.floats(1, 30)))
def test_find_peaks_is_scipys(x, height, prominence, distance):
    want, _ = signal.find_peaks(x, height=height, prominence=prominence, distance=distance)
    got = sigproc.find_peaks(x, height=height, prominence=prominence, distance=distance)
    assert got.dtype.kind == "i"
    np.testing.assert_array_equal(got, want)


def test_find_peaks_on_a_known_signal():
    """A flat top's middle sample; a low peak dropped by height, a shoulder by prominence,
    a close neighbour by distance."""
    x = np.array([0, 1, 5, 5, 5, 1, 0, 2, 0, 3, 2.5, 3.2, 0, 6, 0, 0.5, 0], float)
    assert sigproc.find_peaks(x).tolist() == [3, 7, 9, 11, 13, 15]
    assert sigproc.find_peaks(x, height=2.5).tolist() == [3, 9, 11, 13]
    assert sigproc.find_peaks(x, prominence=1.0).tolist() == [3, 7, 11, 13]     # 9: 0.5 above the saddle
    assert sigproc.find_peaks(x, distance=3).tolist() == [3, 9, 13]     # 13 drops 11 and 15, 9 drops 7
    with pytest.raises(ValueError, match="at least 1"):
        sigproc.find_peaks(x, distance=0.5)
