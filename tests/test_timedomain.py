"""Exact time-domain values (tuner.timedomain) against dense simulations by SciPy."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from tuner import timedomain as td

# strictly proper, stable: fast and slow, lightly damped, a non-minimum-phase zero, stiff
CASES = [
    ([1.0], [1.0, 0.2, 1.0]),
    ([2.0, 1.0], [1.0, 3.0, 3.0, 1.0]),
    ([1.0, -2.0, 1.0], [1.0, 1.5, 2.0, 1.2]),
    ([1.0, 1.0], list(np.poly([-1e3, -1e-2, -1 + 3j, -1 - 3j]).real)),
]


def dense(num: list[float], den: list[float]) -> tuple[np.ndarray, np.ndarray]:
    slowest = float(np.min(-np.roots(den).real))
    t = np.linspace(0.0, 35.0 / slowest, 1_000_001)
    _, y = signal.impulse((num, den), T=t)
    return t, np.asarray(y)


@pytest.mark.parametrize(("num", "den"), CASES)
def test_itae_sign_changes_and_peak_against_a_dense_simulation(
    num: list[float], den: list[float]
) -> None:
    t, y = dense(num, den)
    motion = td.Motion.of(num, den)
    assert_allclose(td.itae(motion), np.trapezoid(t * np.abs(y), t), rtol=1e-6)
    for c in td.crossings(motion):
        assert abs(td.impulse(motion, c)) < 1e-12 * float(np.max(np.abs(y)))
    offset = 0.3
    peak, where = td.peak_abs(motion, offset)
    assert_allclose(peak, float(np.max(np.abs(offset + y))), rtol=1e-6)
    assert_allclose(abs(offset + td.impulse(motion, where)), peak, rtol=1e-12)


@pytest.mark.parametrize(("num", "den"), CASES)
def test_symbolic_values_are_the_numeric_ones(num: list[float], den: list[float]) -> None:
    t = ca.SX.sym("t")
    f = ca.Function("f", [t], [*td.sx_impulse_and_moment(num, den, t), td.sx_impulse(num, den, t)])
    motion = td.Motion.of(num, den)
    for when in (0.0, 0.37, 3.7, 37.0):
        y, F, y_alone = (float(v) for v in f(when))
        scale = max(abs(td.impulse(motion, 0.0)), 1.0)
        assert abs(y - td.impulse(motion, when)) <= 1e-9 * scale
        assert y_alone == y
        assert_allclose(F, td.moment_antiderivative(motion, when), rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("den", [[1.0, 0.5, -1.0], [1.0, 0.0, 1.0]])
def test_a_motion_that_does_not_decay_has_no_itae(den: list[float]) -> None:
    # an unstable or undamped trial point of a solve: an ArithmeticError, which the solves
    # take for "no value here" (a ValueError from an empty sampling crashed a tune)
    with pytest.raises(ArithmeticError):
        td.itae(td.Motion.of([1.0], den))
