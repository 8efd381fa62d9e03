"""The roots of a delayed loop's characteristic polynomial p(z) = z^l*D(z) + K*N(z).

At l = 1000 the companion-matrix eigenvalues (np.roots) take about a second a call, and a
tune with its verification asks for a dozen. p has only the few coefficients of D and N, so
the Aberth-Ehrlich iteration (all roots at once, O(n^2) a sweep, each p(z) in O(deg D)) from
Bini's starts on the Newton polygon's circles settles in a few tens of sweeps instead, each
root to the rounding of p there. Where it does not settle, np.roots answers.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["delay_roots"]

DIRECT_DEGREE = 100  # up to this degree np.roots is faster (1 ms at 65, 16 at 100): used
SWEEPS = 100  # Aberth sweeps before another start (a few tens are the rule)
# the starts' angles (rad): a start can send a root across a crowd of others into a region
# where z^l underflows; turned, the same circles do not (then np.roots)
START_TURNS = (0.7, 1.9, 3.1)
POLISH_STEPS = 8
EPS = np.finfo(float).eps


def delay_roots(D: np.ndarray, N: np.ndarray, l: int, K: float) -> np.ndarray:
    """All l + deg D roots of z^l*D(z) + K*N(z) (coefficients in descending powers,
    deg N <= deg D), complex even when every one is real."""
    D, N = np.asarray(D, dtype=float), np.asarray(N, dtype=float)
    if l + len(D) - 1 <= DIRECT_DEGREE:
        return np.roots(_dense(D, N, l, K)).astype(complex)
    for turn in START_TURNS:
        z = _aberth(D / D[0], K * N / D[0], l, turn)
        if z is not None:
            return z
    return np.roots(_dense(D, N, l, K)).astype(complex)


def _dense(D: np.ndarray, N: np.ndarray, l: int, K: float) -> np.ndarray:
    return np.asarray(np.polyadd(np.polymul(D, np.r_[1.0, np.zeros(l)]), K * N))


def _aberth(d: np.ndarray, n_: np.ndarray, l: int, turn: float) -> np.ndarray | None:
    """Aberth-Ehrlich for monic z^l*d + n_ (deg n_ <= deg d); None if it does not settle."""
    if not np.any(n_):  # K = 0: p = z^l*d
        return np.concatenate([np.zeros(l, dtype=complex), np.roots(d).astype(complex)])
    trailing = len(n_) - len(np.trim_zeros(n_, "b"))
    if trailing:  # z^m divides p: m roots at 0 and the same form with l - m
        m = min(trailing, l)
        rest = _aberth(d, n_[: len(n_) - m], l - m, turn)
        return None if rest is None else np.r_[np.zeros(m, dtype=complex), rest]
    z = _starts(d, n_, l, turn)
    done = np.zeros(len(z), dtype=bool)
    for _ in range(SWEEPS):
        active = np.flatnonzero(~done)
        diff = z[active][:, None] - z[None, :]
        diff[np.arange(len(active)), active] = np.inf  # not itself
        with np.errstate(all="ignore"):  # a wandering root is caught below
            p, dp, size = _scaled_values(d, n_, l, z[active])
            ratio = p / dp
            step = ratio / (1.0 - ratio * (1.0 / diff).sum(axis=1))
        if not np.all(np.isfinite(step)):
            return None
        z[active] -= step
        # settled to p's rounding before this step: the step polished it
        done[active] = np.abs(p) <= 4 * (l + len(d)) * EPS * size
        if done.all():
            return _polished(d, n_, l, z)
    return None


def _polished(d: np.ndarray, n_: np.ndarray, l: int, z: np.ndarray) -> np.ndarray:
    """z after Newton steps in extended precision until they are below double rounding (at
    most POLISH_STEPS): the double-precision iteration stops a root in a cluster near z = 1
    (slow plant poles, a small K) where p's rounding hides it, up to ~1e-5 from the root."""
    d, n_, wide = d.astype(np.longdouble), n_.astype(np.longdouble), z.astype(np.clongdouble)
    for _ in range(POLISH_STEPS):
        p, dp, _size = _scaled_values(d, n_, l, wide)
        step = p / dp
        wide = wide - step
        if np.all(np.abs(step) <= EPS * np.abs(wide)):
            break
    return wide.astype(complex)


def _starts(d: np.ndarray, n_: np.ndarray, l: int, turn: float) -> np.ndarray:
    """Bini's starting points: for each edge of the upper convex hull of (k, log|a_k|), as
    many points as its width on the circle of radius exp(-slope), their angles spread."""
    n = l + len(d) - 1
    a = np.zeros(n + 1)  # a[k]: |the coefficient of z^k|
    a[l : l + len(d)] = np.abs(d[::-1])
    a[: len(n_)] += np.abs(n_[::-1])
    k = np.flatnonzero(a > 0)
    log_a = np.log(a[k])
    hull: list[int] = []
    for i in range(len(k)):
        while len(hull) >= 2:
            i0, i1 = hull[-2], hull[-1]
            cross = (k[i1] - k[i0]) * (log_a[i] - log_a[i0]) - (log_a[i1] - log_a[i0]) * (
                k[i] - k[i0]
            )
            if cross < 0:  # a right turn: i1 stays on the upper hull
                break
            hull.pop()
        hull.append(i)
    circles = []
    for h0, h1 in itertools.pairwise(hull):
        m = int(k[h1] - k[h0])
        radius = math.exp((log_a[h0] - log_a[h1]) / m)
        angles = 2 * np.pi * np.arange(m) / m + 2 * np.pi * k[h0] / n + turn
        circles.append(radius * np.exp(1j * angles))
    return np.concatenate(circles)


def _scaled_values(
    d: np.ndarray, n_: np.ndarray, l: int, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, p', sum |a_k| |z|^k) at z, those beyond the unit circle divided by z^l (or |z|^l)
    so that nothing overflows: there p/z^l = D + N*z^-l."""
    outside = np.abs(z) > 1
    power = np.where(outside, 1.0 / z, z) ** l
    r = np.abs(z)
    Dz, dDz, Nz = np.polyval(d, z), np.polyval(np.polyder(d), z), np.polyval(n_, z)
    dNz = np.polyval(np.polyder(n_), z) if len(n_) > 1 else np.zeros_like(z)
    size_D, size_N = np.polyval(np.abs(d), r), np.polyval(np.abs(n_), r)
    p = np.where(outside, Dz + Nz * power, power * Dz + Nz)
    dp = np.where(outside, l * Dz / z + dDz + dNz * power, power * (l * Dz / z + dDz) + dNz)
    size = np.where(outside, size_D + size_N * np.abs(power), np.abs(power) * size_D + size_N)
    return p, dp, size
