"""Polynomial criteria against numpy roots and dense grids."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from tuner.criteria import (
    eval_jw,
    h2_squared,
    lienard_chipart,
    max_real_part,
    peak_gain,
    poly_shift,
    squared_magnitude,
)

coefficient = st.floats(min_value=-5, max_value=5, allow_nan=False).filter(lambda c: abs(c) > 1e-3)


@given(st.lists(coefficient, min_size=2, max_size=6), st.floats(0, 3))
def test_shift_moves_every_root(p: list[float], eta: float) -> None:
    shifted = poly_shift(p, eta)
    assert_allclose(
        np.sort_complex(np.roots(shifted)), np.sort_complex(np.roots(p) + eta), atol=1e-6
    )


@given(st.lists(st.floats(0.05, 5), min_size=3, max_size=6))
def test_lienard_chipart_agrees_with_roots(p: list[float]) -> None:
    roots_stable = max_real_part(p) < 0
    conditions = lienard_chipart(p)
    margin = max_real_part(p)
    if abs(margin) > 1e-6:  # away from the boundary both tests must agree
        assert all(c > 0 for c in conditions) == roots_stable


def test_lienard_chipart_textbook_cases() -> None:
    # 3rd order: a2*a1 > a3*a0
    assert lienard_chipart([1, 2, 3, 4])[-1] == 2 * 3 - 1 * 4
    # 4th order: a3*a2*a1 - a4*a1^2 - a3^2*a0
    assert lienard_chipart([1, 2, 3, 4, 1])[-1] == 2 * 3 * 4 - 1 * 16 - 4 * 1


@given(st.lists(coefficient, min_size=1, max_size=6), st.floats(0, 10))
def test_eval_jw_and_squared_magnitude(p: list[float], w: float) -> None:
    re, im = eval_jw(p, w)
    v = np.polyval(p, 1j * w)
    assert_allclose([re, im], [v.real, v.imag], rtol=1e-12, atol=1e-12)
    assert_allclose(
        np.polynomial.polynomial.polyval(w**2, squared_magnitude(p)),
        abs(v) ** 2,
        rtol=1e-10,
        atol=1e-10,
    )


@settings(max_examples=50)
@given(
    st.lists(st.floats(0.1, 3), min_size=3, max_size=5),
    st.lists(st.floats(0.1, 3), min_size=1, max_size=2),
)
@example(den=[1.0, 1.0, 1.34375, 1.3359375], num=[1.0])  # a sharp peak (M = 169)
def test_peak_gain_bounds_and_matches_dense_grid(den: list[float], num: list[float]) -> None:
    if max_real_part(den) >= -1e-3:
        return
    peak, where = peak_gain(num, den)

    def gain(w: np.ndarray) -> np.ndarray:
        return np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))

    w = np.logspace(-4, 4, 200001)
    i = int(np.argmax(gain(w)))
    zoom = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 20001)  # sharp peaks
    sampled = max(gain(w).max(), gain(zoom).max())
    assert peak >= sampled * (1 - 1e-9)  # exact: never below any sampled value
    assert_allclose(peak, max(sampled, abs(num[-1] / den[-1])), rtol=1e-6)
    if math.isfinite(where) and where > 0:
        assert_allclose(
            abs(np.polyval(num, 1j * where) / np.polyval(den, 1j * where)), peak, rtol=1e-9
        )


def test_peak_gain_of_a_lightly_damped_pair_far_above_a_slow_pole() -> None:
    # the three-loop closed loop of bench.unstable_properties' problem 21 (of 60) at its
    # 2026-12-25 end, in the object's time unit: poles -1 ± 1.348e8j, -997 and -1, zero -1.
    # The squared magnitudes' coefficients cancelled to their rounding at the pair, where
    # the gain was evaluated as 0.1 (M = 1): the peak is 498.5 times the static gain
    num = [1.81806378e15, 1.81806378e15]
    den = [1.00300855e-03, 1.00300903e00, 1.82353352e13, 1.81988731e16, 1.81806378e16]
    peak, where = peak_gain(num, den)
    poles, zeros = np.roots(den), np.roots(num)
    pair = poles[np.argmax(np.abs(poles.imag))]

    def factored(w: np.ndarray) -> np.ndarray:  # |W(jw)|/|W(0)| from the poles and zeros
        out = np.prod([(1j * w - z) / -z for z in zeros], axis=0)
        return np.abs(out / np.prod([(1j * w - p) / -p for p in poles], axis=0))

    damping = -pair.real / abs(pair)
    w = abs(pair.imag) * (1 + np.linspace(-5, 5, 100001) * damping)  # across the peak
    static = num[-1] / den[-1]
    assert_allclose(peak / static, factored(w).max(), rtol=1e-6)
    assert_allclose(where, w[np.argmax(factored(w))], rtol=damping)
    assert peak / static > 400


def test_peak_gain_on_an_interval() -> None:
    # |1/(s+1)| falls with w: on [2, 5] its largest value is at w = 2
    peak, where = peak_gain([1.0], [1.0, 1.0], 2.0, 5.0)
    assert_allclose((peak, where), (1 / math.sqrt(5), 2.0))


@settings(max_examples=30)
@given(
    st.lists(st.floats(0.2, 3), min_size=2, max_size=5),
    st.lists(st.floats(-2, 2), min_size=1, max_size=4),
)
def test_h2_squared_against_scipy_lyapunov(den: list[float], num: list[float]) -> None:
    import control as ct
    import scipy.linalg as sl

    den = [1.0, *den]
    num = num[-(len(den) - 1) :]
    while num and abs(num[0]) < 1e-6:  # a numerator of lower degree, said as such
        num = num[1:]
    if max_real_part(den) >= -1e-2 or not num:
        return
    sys = ct.ss(ct.tf(num, den))
    gram = sl.solve_continuous_lyapunov(sys.A, -sys.B @ sys.B.T)
    assert_allclose(h2_squared(num, den), (sys.C @ gram @ sys.C.T).item(), rtol=1e-8, atol=1e-12)


def test_h2_squared_symbolic_matches_numeric() -> None:
    import casadi as ca

    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [h2_squared([x[0], 2.0, 1.0], [1.0, 3.0, x[1], 2.5])])
    assert_allclose(
        float(f([0.5, 4.0])), h2_squared([0.5, 2.0, 1.0], [1.0, 3.0, 4.0, 2.5]), rtol=1e-12
    )
