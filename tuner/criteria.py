"""Stability and frequency-domain criteria on polynomials.

Polynomials are coefficient sequences in descending powers, as in numpy and python-control.
The helpers marked *generic* use only ``+``, ``-`` and ``*`` on the coefficients, so the same
code serves floats (analysis) and CasADi symbols (the optimiser's constraints).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.polynomial import polynomial as P

__all__ = [
    "bounds_stable_set",
    "companion",
    "eval_jw",
    "h2_squared",
    "lienard_chipart",
    "local_maxima",
    "max_real_part",
    "peak_gain",
    "poly_add",
    "poly_mul",
    "poly_shift",
    "squared_magnitude",
]

# numeric coefficients: a list or an array
Numeric = Sequence[float] | np.ndarray


def _trim(p: Sequence[Any]) -> list[Any]:
    """Drop leading coefficients that are exactly the number zero (not symbols)."""
    out = list(p)
    while len(out) > 1 and isinstance(out[0], int | float) and out[0] == 0:
        out.pop(0)
    return out


def poly_add(p: Sequence[Any], q: Sequence[Any]) -> list[Any]:
    """Sum of two polynomials (generic)."""
    n = max(len(p), len(q))
    p = [0.0] * (n - len(p)) + list(p)
    q = [0.0] * (n - len(q)) + list(q)
    return _trim([a + b for a, b in zip(p, q, strict=True)])


def poly_mul(p: Sequence[Any], q: Sequence[Any]) -> list[Any]:
    """Product of two polynomials (generic)."""
    out: list[Any] = [0.0] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            out[i + j] = out[i + j] + a * b
    return _trim(out)


def poly_shift(p: Sequence[Any], eta: Any) -> list[Any]:
    """Coefficients of p(mu - eta) in powers of mu (generic).

    p(lambda) has all roots with Re <= -eta exactly when p(mu - eta) is Hurwitz in mu.
    """
    out: list[Any] = [p[0]]
    for c in p[1:]:  # Horner's scheme with the factor (mu - eta)
        out = poly_add(poly_mul(out, [1.0, -eta]), [c])
    return out


def _det(m: list[list[Any]]) -> Any:
    """Determinant by cofactor expansion (generic; the matrices here are at most 5x5)."""
    if len(m) == 1:
        return m[0][0]
    total: Any = 0.0
    for j, a in enumerate(m[0]):
        if isinstance(a, int | float) and a == 0:
            continue
        minor = [row[:j] + row[j + 1 :] for row in m[1:]]
        term = a * _det(minor)
        total = total + term if j % 2 == 0 else total - term
    return total


def lienard_chipart(p: Sequence[Any]) -> list[Any]:
    """Expressions that are all positive exactly when p is Hurwitz (leading coefficient > 0).

    Liénard–Chipart: every coefficient positive and the Hurwitz minors Δ_{n-1}, Δ_{n-3}, …
    positive (generic).
    """
    c = list(p)
    n = len(c) - 1
    hurwitz = [
        [c[2 * j - i + 1] if 0 <= 2 * j - i + 1 <= n else 0.0 for j in range(n)] for i in range(n)
    ]
    minors = [_det([row[:m] for row in hurwitz[:m]]) for m in range(n - 1, 1, -2)]
    return c[1:] + minors


def eval_jw(p: Sequence[Any], w: Any) -> tuple[Any, Any]:
    """Real and imaginary parts of p(jw) (generic)."""
    re: Any = 0.0
    im: Any = 0.0
    power: Any = 1.0  # w**k built by multiplication: no 0**0 (or its NaN derivative) at w = 0
    for k, a in enumerate(reversed(p)):
        term = a * power
        if k % 4 == 0:
            re = re + term
        elif k % 4 == 1:
            im = im + term
        elif k % 4 == 2:
            re = re - term
        else:
            im = im - term
        power = power * w
    return re, im


# Polynomials in x = w^2 below are in ascending powers, multiplied and differentiated with
# plain numpy: numpy.polynomial's checks of its arguments were most of the exact peak search,
# which the exchange and the drive's diagnosis run thousands of times (same bits)


def _trimmed(c: np.ndarray) -> np.ndarray:
    """Without its high-order zeros (at least one coefficient), as numpy.polynomial keeps
    its operands: the lengths decide the order of np.convolve's sums, so its bits."""
    n = len(c)
    while n > 1 and c[n - 1] == 0:
        n -= 1
    return c[:n]


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _trimmed(np.convolve(_trimmed(a), _trimmed(b)))


def _sum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = _trimmed(a), _trimmed(b)
    out = np.zeros(max(len(a), len(b)))
    out[: len(a)] += a
    out[: len(b)] += b
    return _trimmed(out)


def _derivative(c: np.ndarray) -> np.ndarray:
    return c[1:] * np.arange(1, len(c)) if len(c) > 1 else np.zeros(1)


def _squared_gain(num: Numeric, den: Numeric, x: float) -> np.float64:
    """|num(jw)/den(jw)|^2 at w = sqrt(x), each polynomial by Horner's rule in complex
    arithmetic (a numpy float: a divide by zero gives inf, as numpy does).

    Not from the squared magnitudes in x: beside a lightly damped pair |den(jw)|^2 has a
    near-double root, and its expanded coefficients cancel there to their rounding (a
    damping of 7e-9 at 1.3e8 in the time unit: 0.1 where the gain is 50, and the
    resonance, M = 498.5, went unseen)."""
    jw = 1j * math.sqrt(x)
    values = []
    for p in (num, den):
        y = 0j
        for a in p:
            y = y * jw + float(a)
        values.append(np.float64(y.real * y.real + y.imag * y.imag))
    return values[0] / values[1]


def squared_magnitude(p: Numeric) -> np.ndarray:
    """|p(jw)|^2 as a polynomial in x = w^2, coefficients in ascending powers of x."""
    asc = np.asarray(p, dtype=float)[::-1]
    even = np.array([asc[k] * (-1) ** (k // 2) for k in range(0, len(asc), 2)])
    odd = np.array([asc[k] * (-1) ** (k // 2) for k in range(1, len(asc), 2)] or [0.0])
    return _sum(_product(even, even), np.concatenate([[0.0], _product(odd, odd)]))


def _stationary(n2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """The numerator of d/dx (n2/d2): its real roots are where n2/d2 is stationary."""
    return _sum(_product(_derivative(n2), d2), -_product(n2, _derivative(d2)))


def _real_roots_in(poly: np.ndarray, lo: float, hi: float, rtol: float) -> list[float]:
    """Real roots in [lo, hi] of a polynomial in ascending coefficients."""
    trimmed = _trimmed(poly)
    if len(trimmed) < 2:
        return []
    roots = P.polyroots(trimmed)
    return [
        float(r.real)
        for r in roots
        if abs(r.imag) <= rtol * max(1.0, abs(r.real)) and lo <= r.real <= hi
    ]


def peak_gain(
    num: Numeric, den: Numeric, w_lo: float = 0.0, w_hi: float = math.inf
) -> tuple[float, float]:
    """Exact maximum of |num(jw)/den(jw)| over w in [w_lo, w_hi], and where it is.

    The squared gain is a rational function of x = w^2; its maximum lies at an end of the
    interval or at a real root of the numerator of its derivative. Returns (inf, w) when den
    has a root on the imaginary axis inside the interval.

    The polynomials belong in a family's own time unit (the callers scale time away): the
    root tests take an imaginary part below rtol*max(1, |x|) for rounding, 1 being that
    unit's frequency squared, and in seconds the coefficients would span unit^±12.
    """
    n2 = squared_magnitude(num)
    d2 = squared_magnitude(den)
    x_lo, x_hi = w_lo**2, w_hi**2
    on_axis = _real_roots_in(d2, x_lo, x_hi, 1e-12)
    if on_axis:
        return math.inf, math.sqrt(max(on_axis[0], 0.0))
    candidates = [x_lo, *([x_hi] if math.isfinite(x_hi) else [])]
    candidates += _real_roots_in(_stationary(n2, d2), x_lo, x_hi, 1e-9)
    values = [float(_squared_gain(num, den, x)) for x in candidates]
    i = int(np.argmax(values))
    best, where = values[i], candidates[i]
    if not math.isfinite(x_hi) and len(n2) == len(d2) and n2[-1] / d2[-1] > best:
        best, where = float(n2[-1] / d2[-1]), math.inf  # the limit w -> inf
    return math.sqrt(best), math.sqrt(where)


def local_maxima(num: Numeric, den: Numeric) -> list[tuple[float, float]]:
    """Every interior local maximum (w, |num(jw)/den(jw)|) over w > 0, exactly located."""
    n2 = squared_magnitude(num)
    d2 = squared_magnitude(den)
    out = []
    for x in _real_roots_in(_stationary(n2, d2), 0.0, math.inf, 1e-9):
        if x <= 0 or not math.isfinite(_squared_gain(num, den, x)):  # a pole on the axis
            continue

        def gain2(v: float) -> float:
            return float(_squared_gain(num, den, v))

        here = gain2(x)
        if here > gain2(x * (1 - 1e-5)) and here > gain2(x * (1 + 1e-5)):
            out.append((math.sqrt(x), math.sqrt(here)))
    return out


def companion(num: Sequence[Any], den: Sequence[Any]) -> tuple[list[list[Any]], list[Any]]:
    """(A, C) of the controllable canonical form of num/den strictly proper, with B = e_n:
    x' = A x + B u, y = C x (generic)."""
    lead = den[0]
    a = [c / lead for c in den[1:]]
    n = len(a)
    b = list(num)[-n:] if len(num) >= n else [0.0] * (n - len(num)) + list(num)
    A = [[0.0] * n for _ in range(n)]
    for i in range(n - 1):
        A[i][i + 1] = 1.0
    for j in range(n):
        A[n - 1][j] = -a[n - 1 - j]
    return A, [c / lead for c in reversed(b)]


def h2_squared(num: Sequence[Any], den: Sequence[Any]) -> Any:
    """The integral of y(t)^2 over t >= 0 for Y(s) = num(s)/den(s) strictly proper and stable
    (the ISE of an error whose transform is Y), by Åström's recursion.

    The recursion is the Routh table of den carried along with num: each row removes the
    leading power, with alpha_k = a0/a1 and beta_k = b1/a1 of the current pair, and the
    integral is the sum of beta_k^2/(2 alpha_k) (every alpha_k > 0 exactly when den is
    Hurwitz). O(n^2) operations, where a Lyapunov equation solved as a linear system takes
    O(n^6): a short expression for the optimiser, and no pivot-free elimination in it.
    Generic: floats give a float, CasADi SX coefficients an SX expression.
    """
    a = list(den)
    n = len(a) - 1
    b = ([0.0] * (n - len(num)) + list(num))[-n:]
    total: Any = 0.0
    for k in range(n, 0, -1):
        alpha, beta = a[0] / a[1], b[0] / a[1]
        total = total + beta * beta / (2.0 * alpha)
        a_next, b_next = [*a, 0.0, 0.0], [*b, 0.0, 0.0]
        # odd entries lose the next row's contribution; even ones shift up
        a = [a_next[i + 1] - (alpha * a_next[i + 2] if i % 2 else 0.0) for i in range(k)]
        b = [b_next[i + 1] - (beta * a_next[i + 2] if i % 2 else 0.0) for i in range(k - 1)]
    return total


def bounds_stable_set(p: Numeric, eta: float = 0.0) -> bool:
    """No root of p lies right of -eta (to 1e-7 of the largest root): a point on a
    D-decomposition curve where this holds bounds the set of stable points."""
    scale = float(np.max(np.abs(np.roots(np.asarray(p, dtype=float)))))
    return max_real_part(p) <= -eta + 1e-7 * max(scale, 1e-300)


def max_real_part(p: Numeric) -> float:
    """Largest real part of the roots of p (the negative of its stability degree)."""
    return float(np.max(np.roots(np.asarray(p, dtype=float)).real))
