"""Exact time-domain values of a strictly proper, stable transfer function Y = num/den.

With the controllable canonical form (A, B = e_n, C) of Y, its impulse response is
y(t) = C e^{At} B, and G(t) = (t A^-1 - A^-2) e^{At} is an antiderivative of t e^{At}, so
the integral of t*y(t) over [a, b] is F(b) - F(a) with F(t) = C G(t) B and F(inf) = 0.
Between the sign changes of y this gives the ITAE integral of t*|y| exactly. The symbolic
forms (CasADi SX) put these values into an NLP; the numeric ones evaluate them with SciPy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from tuner.criteria import companion

__all__ = [
    "Motion",
    "crossings",
    "impulse",
    "itae",
    "local_peaks",
    "moment_antiderivative",
    "peak_abs",
    "slope",
    "sx_impulse",
    "sx_impulse_and_moment",
    "time_pieces",
]

PADE_ORDER = 6
# e^{At} = (e^{At/2^s})^(2^s); with ||A t|| <= 3e4 (time in the object's own units) the
# scaled argument stays below 1/2, where the [6/6] Padé approximant is exact to rounding
SQUARINGS = 16
PIECE_STEPS = 500  # samples per uniform piece of the grid that brackets sign changes and peaks
STEPS_PER_TIME_CONSTANT = 20
MAX_PIECES = 4000  # 2e6 samples: beyond, a lightly damped fast mode outlives the slow tail


def _sx_realization(num: Sequence[Any], den: Sequence[Any]) -> tuple[ca.SX, ca.SX]:
    A, C = companion(num, den)
    return ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in A])), ca.SX(ca.horzcat(*C))


def _sx_frequency_scaled(
    num: Sequence[Any], den: Sequence[Any]
) -> tuple[list[Any], list[Any], ca.SX]:
    """(num(rho q), den(rho q), rho), rho = |den(0)/lead|^(1/n) the geometric mean of the
    poles' moduli: y(t) = rho * y_q(rho t) for the impulse response y_q of the scaled pair.

    Unscaled, the companion form of poles spread over 1e-2..1e3 has entries up to their
    product and the symbolic solves, which do not pivot, lose up to 1e-7 of e(t) (an ITAE
    sign change then moves by 1e-7 time units, and IPOPT stalls on that noise); scaled, the
    coefficients are near 1 and the values good to 1e-13."""
    rho = ca.SX(ca.fabs(den[-1] / den[0]) ** (1.0 / (len(den) - 1)))

    def at_rho_q(poly: Sequence[Any]) -> list[Any]:
        return [c * rho ** (len(poly) - 1 - k) for k, c in enumerate(poly)]

    return at_rho_q(num), at_rho_q(den), rho


def _sx_expm_b(A: ca.SX, t: Any) -> ca.SX:
    """e^{At} e_n by scaling and squaring of the [6/6] Padé approximant (symbolic)."""
    n = A.shape[0]
    X = A * t / 2.0**SQUARINGS
    coef = [1.0]
    for k in range(1, PADE_ORDER + 1):
        coef.append(coef[-1] * (PADE_ORDER - k + 1) / (k * (2 * PADE_ORDER - k + 1)))
    power = ca.SX.eye(n)
    N = ca.SX.zeros(n, n)
    D = ca.SX.zeros(n, n)
    for k, c in enumerate(coef):
        N += c * power
        D += (-1) ** k * c * power
        power = ca.mtimes(power, X)
    E = ca.solve(D, N)
    for _ in range(SQUARINGS):
        E = ca.mtimes(E, E)
    return E[:, n - 1]


def sx_impulse(num: Sequence[Any], den: Sequence[Any], t: Any) -> ca.SX:
    """y(t) (symbolic in the coefficients and t)."""
    num, den, rho = _sx_frequency_scaled(num, den)
    A, C = _sx_realization(num, den)
    return ca.mtimes(C, _sx_expm_b(A, rho * t)) * rho


def sx_impulse_and_moment(num: Sequence[Any], den: Sequence[Any], t: Any) -> tuple[ca.SX, ca.SX]:
    """y(t) and F(t), the antiderivative of t*y(t) that vanishes at infinity (symbolic), from
    one matrix exponential: with y(t) = rho*y_q(rho*t), F(t) = F_q(rho*t)/rho."""
    num, den, rho = _sx_frequency_scaled(num, den)
    A, C = _sx_realization(num, den)
    q = rho * t
    v = _sx_expm_b(A, q)
    w = ca.solve(A, v)
    return rho * ca.mtimes(C, v), ca.mtimes(C, q * w - ca.solve(A, w)) / rho


@dataclass(frozen=True)
class Motion:
    """y(t) = c e^{At} b: the impulse response of a strictly proper num/den (its
    controllable canonical form, b = e_n), or the free motion of any state-space model from
    the state b."""

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray

    @classmethod
    def of(cls, num: Sequence[float], den: Sequence[float]) -> Motion:
        A, C = companion([float(c) for c in num], [float(c) for c in den])
        b = np.zeros(len(A))
        b[-1] = 1.0
        return cls(np.array(A, dtype=float), b, np.array(C, dtype=float))


def impulse(y: Motion, t: float) -> float:
    """y(t)."""
    return float(y.c @ expm(y.A * t) @ y.b)


def slope(y: Motion, t: float) -> float:
    """y'(t)."""
    return float(y.c @ y.A @ expm(y.A * t) @ y.b)


def moment_antiderivative(y: Motion, t: float) -> float:
    """F(t)."""
    w = np.linalg.solve(y.A, expm(y.A * t) @ y.b)
    return float(y.c @ (t * w - np.linalg.solve(y.A, w)))


def time_pieces(poles: np.ndarray, horizon: float) -> list[tuple[float, float]]:
    """(start, step) of uniform pieces of PIECE_STEPS samples that cover [0, horizon]: the
    step starts at 1/20 of the fastest time constant and doubles as the fast modes die
    out, never above 1/20 of the time constant of the modes still alive (decayed by less
    than e^-30), so a stiff loop and its slow tail are both resolved."""
    fastest = float(np.max(np.abs(poles)))
    step = 1.0 / (STEPS_PER_TIME_CONSTANT * fastest)
    start, pieces = 0.0, list[tuple[float, float]]()
    while start < horizon:
        if len(pieces) >= MAX_PIECES:  # a fast mode that rings on for the whole horizon
            raise ArithmeticError(
                f"the response rings for more than {MAX_PIECES * PIECE_STEPS:.0e} samples of "
                "its fastest time constant: too long to sample"
            )
        pieces.append((start, step))
        start += PIECE_STEPS * step
        alive = np.abs(poles[poles.real * start > -30.0])
        cap = 1.0 / (STEPS_PER_TIME_CONSTANT * float(np.max(alive))) if len(alive) else step
        step = max(step, min(2.0 * step, cap))
    return pieces


def _samples(y: Motion) -> tuple[np.ndarray, np.ndarray]:
    """y until the slowest pole has decayed by e^-30 (exact transitions between samples)."""
    A, C = y.A, y.c
    poles = np.linalg.eigvals(A)
    if not np.max(poles.real) < 0:  # (a trial point of a solve can be one)
        raise ArithmeticError("the response does not decay: a pole on or right of the axis")
    state = np.asarray(y.b, dtype=float)
    times, values = [], []
    for start, step in time_pieces(poles, 30.0 / float(-np.max(poles.real))):
        # the states of a piece by doubling: [s, P s] -> [s, P s, P^2 s, P^3 s] -> ...
        power = expm(A * step)
        states = state[:, None]
        while states.shape[1] < PIECE_STEPS:
            states = np.hstack([states, power @ states])
            power = power @ power
        states = states[:, :PIECE_STEPS]
        state = expm(A * step) @ states[:, -1]
        times.append(start + step * np.arange(PIECE_STEPS))
        values.append(C @ states)
    return np.concatenate(times), np.concatenate(values)


def crossings(y: Motion) -> list[float]:
    """The times where y changes sign, each located to rounding by Brent's method."""
    t, v = _samples(y)
    floor = 1e-12 * float(np.max(np.abs(v)))  # below this y is rounding, not a sign
    out = []
    for i in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
        if max(abs(v[i]), abs(v[i + 1])) > floor:
            xtol = 1e-14 * float(t[i + 1])  # relative: the time unit is the caller's
            out.append(float(brentq(lambda s: impulse(y, s), t[i], t[i + 1], xtol=xtol)))
    return out


def _lobes(y: Motion, times: Sequence[float]) -> np.ndarray:
    """The integrals of t*|y| between consecutive sign changes (and after the last)."""
    F = [moment_antiderivative(y, t) for t in [0.0, *times]] + [0.0]
    return np.abs(np.diff(F))


def itae(y: Motion) -> float:
    """The integral of t*|y(t)| over t >= 0, exact between the sign changes of y."""
    return float(np.sum(_lobes(y, crossings(y))))


def _golden_max(f: Any, lo: float, hi: float) -> float:
    """Where the unimodal f is largest on [lo, hi] (golden-section search)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        if f(a) > f(b):
            hi = b
        else:
            lo = a
    return 0.5 * (lo + hi)


PEAK_CANDIDATES = 0.9  # peak_abs refines the sampled maxima within this of the largest


def local_peaks(y: Motion, offset: float, within: float = 0.0) -> list[tuple[float, float]]:
    """Every interior local maximum (t, |offset + y(t)|) over t > 0, refined; with
    ``within``, only those sampled at least that fraction of the largest sampled one."""
    t, v = _samples(y)
    values = np.abs(offset + v)
    out = []
    maxima = np.flatnonzero((values[1:-1] > values[:-2]) & (values[1:-1] >= values[2:])) + 1
    if within and len(maxima):
        maxima = maxima[values[maxima] >= within * np.max(values[maxima])]
    for i in maxima:
        where = _golden_max(lambda s: abs(offset + impulse(y, s)), float(t[i - 1]), float(t[i + 1]))
        out.append((where, abs(offset + impulse(y, where))))
    return out


def peak_abs(y: Motion, offset: float) -> tuple[float, float]:
    """The largest |offset + y(t)| over t >= 0 and where it is."""
    start = abs(offset + impulse(y, 0.0))
    # a ringing response has hundreds of maxima, each refined with matrix exponentials; the
    # samples (20 per time constant of the live modes) miss a maximum by far less than 10 %,
    # so those sampled below 90 % of the largest cannot hold the peak
    peaks = local_peaks(y, offset, PEAK_CANDIDATES)
    return max([(start, 0.0), *((v, w) for w, v in peaks)])
