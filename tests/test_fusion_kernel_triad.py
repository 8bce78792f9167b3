"""The kernel's TRIAD measurement (``qnabla_mode = "triad"``) against the NumPy reference
``model.triad_measurement``: random orientations and samples, the measured up antiparallel
to the predicted one, no magnetometer, no acceleration."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack._jit import from_python
from legtrack.fusion import _kernel as K
from legtrack.fusion import model as M
from legtrack.rotations import quat_rotate

FIELD = np.array([20.0, 1.5, 44.0])


def _kernel_triad(q, acc, mag):
    out = np.empty(4)
    from_python(K._triad)(q, acc, mag, FIELD, out)
    return out


def test_triad_equals_the_reference_on_random_samples():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        acc = rng.normal(size=3) * 5.0
        mag = rng.normal(size=3) * 30.0
        np.testing.assert_allclose(_kernel_triad(q, acc, mag), M.triad_measurement(q, acc, mag, FIELD),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_triad_equals_the_reference_with_the_measured_up_antiparallel(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    up = quat_rotate(q * np.array([1.0, -1.0, -1.0, -1.0]), np.array([0.0, 0.0, -1.0]))
    acc = -9.81 * up                                     # exactly opposite the predicted up
    for mag in (rng.normal(size=3) * 30.0, np.zeros(3)):
        got, want = _kernel_triad(q, acc, mag), M.triad_measurement(q, acc, mag, FIELD)
        assert np.isclose(abs(got @ want), 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_triad_keeps_the_prior_without_acceleration():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    np.testing.assert_array_equal(_kernel_triad(q, np.zeros(3), np.ones(3)), q)
