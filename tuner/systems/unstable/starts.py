"""Stable starts for the unstable object's search when the article's design does not apply
(no stable real pole of the object for its zero to cancel) or leads nowhere.

In the object's time scale (a0 = 1) with the ideal PD the two-loop D2 = p^3 + c2 p^2 + c1 p
+ c0 has c2 = a1 + k_p1 T_nd, c1 = a2 + k_p1 + k_p2 T_nd and c0 = k_p2 - 1, so given the
coefficients T_nd solves k_p2 T^2 - (c1 - a2) T + (c2 - a1) = 0 and k_p1 = (c2 - a1)/T_nd.
A real root needs (c1 - a2)^2 >= 4 k_p2 (c2 - a1): c1 large beside c2, poles far apart. So
the starts place a slow real pole -sigma and a fast pair of damping 0.7 and modulus w
(sigma w^2 = k_p2 - 1): the zero -1/T_nd of the larger root nearly cancels the slow pole,
as at the optimum for eta = 0. Three loops add the integral regulator at T_u = 4 T_u.gr
(the article's eqs 12-13) of that two-loop design.
"""

from __future__ import annotations

import math

import numpy as np

from tuner.criteria import h2_squared
from tuner.systems.unstable.loops import (
    TIMED_GAINS,
    Design,
    Limits,
    Object,
    closed_loop,
    error_transform,
    evaluate,
    gain_names,
    t_u_boundary,
)

__all__ = ["scanned_starts", "stable_starts"]

DAMPING = 0.7
# w over its least reachable size (8 damping k_p2)^(1/3): the first SPREADS of 2, 4, 8, ...
# whose designs fit in the bounds
SPREADS, MAX_SPREAD_POWER = 3, 12
KP2_STEP, KP2_TRIES = 2.0, 64  # k_p2 - 1 tried from 0.9 of its bound down by this factor


def stable_starts(obj: Object, loops: int, limits: Limits) -> dict[str, dict[str, float]]:
    """Gains of stable designs (for the ideal PD; with a filter they are only starts),
    named for the result's message, at k_p2 near the largest the bounds allow."""
    ko = obj.k_oy * obj.k_oc
    k_p2_max = limits.hi["k_nd"] * limits.hi["k_n"] * ko
    starts: dict[str, dict[str, float]] = {}
    if k_p2_max <= 1:
        return starts
    spreads = 0
    for spread in 2.0 ** np.arange(1, MAX_SPREAD_POWER + 1):
        # the largest k_p2 whose design the bounds on T_nd and k_dif admit (a k_p2 near its
        # own bound can need a k_p1, a k_dif, far above k_dif's; a wider spread, a smaller
        # k_p1 beside k_p2)
        for k_p2 in 1.0 + 0.9 * (k_p2_max - 1.0) * KP2_STEP ** -np.arange(KP2_TRIES):
            found = _designs(obj, loops, limits, float(spread), float(k_p2))
            if found:
                starts |= found
                spreads += 1
                break
        if spreads == SPREADS:
            break
    return starts


def _designs(
    obj: Object, loops: int, limits: Limits, spread: float, k_p2: float
) -> dict[str, dict[str, float]]:
    """The designs of a spread at k_p2 (one per real root T_nd) that lie in the bounds."""
    s, t0 = obj.in_time_scale(), obj.time_scale
    # (and beyond the object's own coefficients, which the gains must outweigh)
    w = spread * (8.0 * DAMPING * k_p2) ** (1.0 / 3.0) + math.sqrt(abs(s.a2)) + max(s.a1, 0)
    sigma = (k_p2 - 1.0) / w**2
    c2, c1 = sigma + 2 * DAMPING * w, w**2 + 2 * DAMPING * w * sigma
    designs: dict[str, dict[str, float]] = {}
    if c2 <= s.a1:  # k_p1 = (c2 - a1)/T_nd would not be positive
        return designs
    for T in np.roots([k_p2, -(c1 - s.a2), c2 - s.a1]):
        if abs(T.imag) > 0 or T.real <= 0:
            continue
        gains = _gains(obj, (c2 - s.a1) / float(T.real), k_p2, float(T.real), limits)
        if loops == 3:
            g = gains
            try:  # (no real boundary: the integral loop is left at the time unit)
                T_u_gr = t_u_boundary(obj, g["k_nd"], g["k_n"], g["T_nd"], g["k_dif"])
            except (ValueError, ZeroDivisionError):
                continue
            # (above T_u.gr it is stable: raised to its lower bound if need be)
            T_u = 4.0 * T_u_gr if T_u_gr > 0 else t0
            gains["T_u"] = min(max(T_u, limits.lo["T_u"]), limits.hi["T_u"])
        if all(limits.lo[n] <= v <= limits.hi[n] for n, v in gains.items()):
            kind = "slow" if T.real * sigma > 0.1 else "fast"
            designs[f"a stable design with a {kind} PD zero (spread {spread:g})"] = gains
    return designs


def _gains(obj: Object, k_p1: float, k_p2: float, T: float, limits: Limits) -> dict[str, float]:
    """Physical gains for (k_p1, k_p2, T_nd) in the time scale: k_nd as near
    sqrt(k_p2/(k_oy k_oc)) (the article's k_nd = k_n) as the bounds on k_n and k_dif allow."""
    t0, ko = obj.time_scale, obj.k_oy * obj.k_oc
    k_dif_max = limits.hi["k_dif"] / t0
    lo = max(
        limits.lo["k_nd"],
        k_p2 / (ko * limits.hi["k_n"]),
        k_p1 / (ko * k_dif_max) if k_dif_max > 0 else math.inf,
    )
    hi = min(
        limits.hi["k_nd"], k_p2 / (ko * limits.lo["k_n"]) if limits.lo["k_n"] > 0 else math.inf
    )
    k_nd = min(max(math.sqrt(k_p2 / ko), lo), max(hi, lo))
    scaled = {"k_nd": k_nd, "k_n": k_p2 / (ko * k_nd), "T_nd": T, "k_dif": k_p1 / (ko * k_nd)}
    return {n: v * t0 if n in TIMED_GAINS else v for n, v in scaled.items()}


# the scan of the gain box: points per gain (log-spaced), and how many of the points whose
# sampled M meets M_d are evaluated exactly, least ISE first, to find SCAN_STARTS starts
SCAN_POINTS = {"k_nd": 10, "k_n": 10, "T_nd": 9, "k_dif": 6, "T_u": 7}
SCAN_EXACT, SCAN_STARTS = 40, 3
SCAN_SPAN = 1e-9  # a lower bound of 0 scanned from this fraction of the upper bound


def scanned_starts(
    obj: Object, loops: int, limits: Limits
) -> tuple[dict[str, dict[str, float]], Design | None]:
    """The least-ISE points of a log grid over the gain box that meet every limit, and the
    grid's point of least sampled M among those beyond eta, evaluated (None if none is): the
    search's last resort when no start of the article's or of stable_starts' designs leads
    to such a point (on bench.unstable_properties' problem 48 of 60 k_dif's default bound,
    the k_p1 of 1e3 time units at k_nd's upper bound, lies far below the k_p1 that
    stable_starts' fast pair needs: none of its designs fits in the box).

    The grid is evaluated at once: the poles of every point as eigenvalues of its
    companion matrix, the ISE by Åström's recursion, and M sampled at the poles' own
    frequencies (where a lightly damped pair peaks; a lower bound of M). The points whose
    sampled M meets M_d are then evaluated exactly, least ISE first. (On problem 47 of the
    60 none does: the least M, 11.34, lies at the box's corner of largest damping.)"""
    names = gain_names(loops)
    axes = []
    for n in names:
        lo, hi = limits.lo[n], limits.hi[n]
        span = np.geomspace(max(lo, SCAN_SPAN * hi), hi, SCAN_POINTS[n]) if hi > 0 else [lo]
        axes.append(np.unique(span))
    grid = {n: a.ravel() for n, a in zip(names, np.meshgrid(*axes, indexing="ij"), strict=True)}
    s = obj.in_time_scale()
    scaled = obj.gains_in_time_scale(grid)
    loop = closed_loop(s, *(scaled[n] for n in names))
    count = len(grid["k_nd"])
    den = np.stack([np.broadcast_to(c, count) for c in loop.den], axis=1)
    num = np.stack([np.broadcast_to(c, count) for c in loop.num], axis=1)
    order = den.shape[1] - 1
    matrices = np.zeros((count, order, order))
    matrices[:, 0, :] = -den[:, 1:] / den[:, :1]
    matrices[:, np.arange(1, order), np.arange(order - 1)] = 1.0
    poles = np.linalg.eigvals(matrices)
    stable = -poles.real.max(axis=1) / obj.time_scale > limits.eta
    with np.errstate(all="ignore"):
        ise = np.where(stable, h2_squared(*error_transform(loop)), np.inf)
        w = np.concatenate([np.zeros((count, 1)), np.abs(poles.imag), np.abs(poles)], axis=1)
        gain = np.abs(_at(num, 1j * w) / _at(den, 1j * w))
        sampled_M = gain.max(axis=1) / gain[:, 0]
    candidates = np.flatnonzero(stable & (sampled_M <= limits.M_d) & np.isfinite(ise))
    starts: dict[str, dict[str, float]] = {}
    effort = limits.u_max is not None

    def point(i: int) -> dict[str, float]:
        return {n: float(grid[n][i]) for n in names}

    for i in candidates[np.argsort(ise[candidates])][:SCAN_EXACT]:
        gains = point(i)
        if limits.met_by(evaluate(obj, gains, with_effort=effort)):
            starts[f"a point of a scan of the gain box ({len(starts) + 1})"] = gains
            if len(starts) == SCAN_STARTS:
                break
    least = None
    if stable.any():
        least = evaluate(obj, point(int(np.argmin(np.where(stable, sampled_M, np.inf)))))
    return starts, least


def _at(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Each row's polynomial (descending coefficients) at each row's points, by Horner."""
    y = np.zeros(x.shape, dtype=complex)
    for j in range(p.shape[1]):
        y = y * x + p[:, j : j + 1]
    return y
