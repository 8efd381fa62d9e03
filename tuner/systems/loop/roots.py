"""The loop's characteristic quasi-polynomial χ(s) = P(s) + Q(s)·e^{-sL} and two independent
ways to judge it: its rightmost roots (a spectral discretisation of the delay equation,
refined by Newton's method on the exact χ) and the number of its roots right of a line (the
argument principle on the loop's frequency response: the Nyquist criterion).

Polynomials are numpy coefficient arrays in descending powers of s. Both methods work in the
loop's own time unit τ (z = s·τ), so that a loop in seconds and the same loop in hours give
the same roots in their own units.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from tuner.systems.loop.plant import AnyController, Plant

__all__ = [
    "certified_roots",
    "characteristic",
    "neutral_abscissa",
    "rightmost_roots",
    "unstable_count",
]

_NODES_MIN = 8  # Chebyshev nodes of the collocation, at least ...
_NODES_MAX = 128  # ... and at most (an eigenproblem of order deg P + 128, ~5 ms)
_NEWTON_STEPS = 40
_NEWTON_RTOL = 1e-14  # a Newton step this small (relative to |z| + 1) ends the iteration
_RESIDUAL_RTOL = 1e-12  # |χ| relative to the sum of its terms' moduli at a root
_SAME_ROOT_RTOL = 1e-10  # refined roots closer than this (relative to |z| + 1) are one
_REAL_RTOL = 1e-12  # |Im z| below this (relative to |z| + 1): a real root
_SECTORS = 120  # annuli of the root-location bound, geometric over three decades

_ON_LINE_RTOL = 1e-7  # an open-loop pole this close to the line is indented around
_INDENT_RTOL = 1e-4  # radius of the first indentation, relative to |pole| + 1/τ
_TAIL = 0.5  # beyond the path's end |L| <= |L(∞)| + 0.5·(1 - |L(∞)|) < 1
_TINY = 1e-10  # |1 + L| / (1 + |L|) below this: a root of χ on the line
_CHORD = 0.5  # neighbouring samples of 1 + L differ by at most this fraction of their size
_DEPTH = 60  # bisections of a frequency interval before the criterion gives up
_SAMPLES_MAX = 2_000_000  # evaluations of 1 + L on one piece of the path, at most


def characteristic(plant: Plant, controller: AnyController) -> tuple[np.ndarray, np.ndarray, float]:
    """The closed loop's characteristic function as χ(s) = P(s) + Q(s)·e^{-sL}.

    Parameters
    ----------
    plant : Plant
        N(s)/D(s)·e^{-sL}.
    controller : Controller or Rational
        The PID-family controller Nc(s)/Dc(s), in unity feedback.

    Returns
    -------
    P, Q : numpy.ndarray
        P = D·Dc and Q = N·Nc, coefficients in descending powers of s.
    L : float
        The plant's delay.
    """
    P = np.polymul(plant.den, controller.den)
    Q = np.polymul(plant.num, controller.num)
    return np.asarray(P, dtype=float), np.asarray(Q, dtype=float), float(plant.delay)


def _trim(p: np.ndarray) -> np.ndarray:
    """Without leading zeros (at least one coefficient)."""
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nonzero = np.flatnonzero(p)
    return p[nonzero[0] :] if nonzero.size else p[-1:]


def _roots(p: np.ndarray) -> np.ndarray:
    return np.roots(p).astype(complex) if len(p) > 1 else np.zeros(0, dtype=complex)


def _time_unit(P: np.ndarray, Q: np.ndarray, L: float) -> float:
    """L plus the time constants of the nonzero roots of P and Q (as ``Plant.time_unit``)."""
    roots = np.concatenate([_roots(P), _roots(Q)])
    unit = L + float(np.sum(1.0 / np.abs(roots[roots != 0])))
    return unit if unit > 0 else 1.0


def _scaled(P: np.ndarray, Q: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """P and Q in z = s·τ, both divided by P's leading coefficient (P monic), Q padded to
    P's length (deg Q <= deg P)."""
    n, m = len(P) - 1, len(Q) - 1
    p = P * tau ** np.arange(n + 1) / P[0]
    q = Q * tau ** np.arange(n - m, n + 1) / P[0]
    return p, np.concatenate([np.zeros(n - m), q])


def neutral_abscissa(P: npt.ArrayLike, Q: npt.ArrayLike, L: float) -> float:
    """The vertical asymptote of the root chains of a neutral χ (deg Q = deg P, L > 0).

    With p_n, q_n the leading coefficients, the roots far from the origin satisfy
    e^{-sL} → -p_n/q_n, so infinitely many of them approach Re s = ln|q_n/p_n|/L. The loop is
    strongly stable (stable also under small changes of the delay) only if this is < 0.

    Parameters
    ----------
    P, Q : array_like
        χ(s) = P(s) + Q(s)·e^{-sL}, descending coefficients.
    L : float
        The delay.

    Returns
    -------
    float
        ln|q_n/p_n|/L, or -inf when χ is retarded (deg Q < deg P) or L = 0.

    Raises
    ------
    ValueError
        When deg Q > deg P and L > 0 (advanced type: roots with Re s → +∞).
    """
    P, Q = _trim(np.asarray(P, dtype=float)), _trim(np.asarray(Q, dtype=float))
    if L == 0 or not Q.any() or len(Q) < len(P):
        return -math.inf
    if len(Q) > len(P):
        raise ValueError(
            "deg Q > deg P with a delay (an improper loop C·P): χ is of advanced type, its "
            "roots reach Re s → +∞"
        )
    return math.log(abs(Q[0] / P[0])) / L


# ---------------------------------------------------------------------------------------------
# Where the roots right of a line can be: |P(z)| = |Q(z)|·e^{-h·Re z} at a root


def _radius(p: np.ndarray, q: np.ndarray, factor: float) -> float:
    """The least r with |P(z)| > factor·|Q(z)| wherever |z| >= r (P monic, q as long as p),
    from |P| >= r^n - Σ|p_k| r^k and |Q| <= Σ|q_k| r^k on |z| = r: their difference has one
    sign change (Descartes), so it stays positive beyond its one positive root. Requires
    factor·|q_n| < 1."""
    f = -(np.abs(p) + factor * np.abs(q))
    f[0] = 1.0 - factor * abs(q[0])
    if not f[1:].any():
        return 0.0
    r = np.roots(f)
    return float(np.max(r.real[np.abs(r.imag) <= 1e-9 * np.abs(r)])) * (1 + 1e-9)


def _arc_distance(a: np.ndarray, r: np.ndarray, sigma: float) -> np.ndarray:
    """The distance from points a (columns) to the arcs {|z| = r, Re z >= sigma} (rows)."""
    modulus = np.abs(a)
    # the point of the circle nearest to a is r·a/|a| (any point when a = 0)
    nearest_re = np.where(modulus > 0, r * a.real / np.where(modulus > 0, modulus, 1.0), r)
    y = np.sqrt(np.maximum(r * r - sigma * sigma, 0.0))
    ends = np.minimum(np.abs(a - (sigma + 1j * y)), np.abs(a - (sigma - 1j * y)))
    d = np.where((nearest_re >= sigma) | (sigma <= -r), np.abs(modulus - r), ends)
    return np.where(sigma > r, np.inf, d)


def _sector_distance(a: np.ndarray, r1: np.ndarray, r2: np.ndarray, sigma: float) -> np.ndarray:
    """The distance from points a to the sectors {r1 <= |z| <= r2, Re z >= sigma}: zero
    inside, else the nearest of their arcs and their pieces of the line Re z = sigma."""
    a, r1, r2 = a[None, :], r1[:, None], r2[:, None]
    y1 = np.sqrt(np.maximum(r1 * r1 - sigma * sigma, 0.0))
    y2 = np.sqrt(np.maximum(r2 * r2 - sigma * sigma, 0.0))
    im = np.abs(a.imag)  # the segments lie symmetric about the real axis
    segment = np.hypot(a.real - sigma, np.clip(im, y1, y2) - im)
    segment = np.where(r2 >= abs(sigma), segment, np.inf)
    d = np.minimum(np.minimum(_arc_distance(a, r1, sigma), _arc_distance(a, r2, sigma)), segment)
    inside = (np.abs(a) >= r1) & (np.abs(a) <= r2) & (a.real >= sigma)
    return np.where(inside, 0.0, d)


def _bound(
    p: np.ndarray, q: np.ndarray, zeros: tuple[np.ndarray, np.ndarray], factor: float, sigma: float
) -> float:
    """A radius R with |P(z)| > factor·|Q(z)| wherever Re z >= sigma and |z| >= R (z units,
    P monic; zeros: the roots of P and of Q); inf when factor·|q_n| >= 1.

    Beyond ``_radius`` nothing is left; below it, on each of a geometric sequence of annular
    sectors, |P| >= Π(distance of its roots to the sector) and |Q| <= |q_m|·Π(r2 + |its
    roots|) exclude the sector or not. Much tighter than ``_radius`` alone when the roots'
    sizes differ (a fast controller lag).
    """
    if factor * abs(q[0]) >= 1:
        return math.inf
    outer = _radius(p, q, factor)
    if outer == 0:
        return 0.0
    roots_p, roots_q = zeros
    edges = outer * np.geomspace(1e-3, 1.0, _SECTORS + 1)
    lower = np.prod(_sector_distance(roots_p, edges[:-1], edges[1:], sigma), axis=1)
    upper = abs(_trim(q)[0]) * np.prod(edges[1:, None] + np.abs(roots_q)[None, :], axis=1)
    open_ = np.flatnonzero(~(lower > factor * upper))
    return float(edges[open_[-1] + 1]) if open_.size else float(edges[0])


# ---------------------------------------------------------------------------------------------
# The rightmost roots: Chebyshev collocation of the delay equation, Newton on the exact χ


def _resolved(nodes: int) -> float:
    """|z|·h up to which the collocation with this many nodes gives every root to 1 %.

    Measured on s + a·e^{-s} (its roots are Lambert W values) over a in [-3, 30]: every root
    with |s| <= 0.9·N (N = 8), 1.4·N (N = 12), 1.5·N (N = 20), 1.7·N (N >= 32) is within 1 %.
    """
    return 1.5 * nodes - 6.0


def _nodes(reach: float) -> int:
    """The fewest nodes that resolve |z|·h up to reach (``_resolved`` inverted), clipped."""
    if reach >= _resolved(_NODES_MAX):
        return _NODES_MAX
    return max(_NODES_MIN, math.ceil((reach + 6.0) / 1.5))


def _chebyshev(nodes: int) -> np.ndarray:
    """The differentiation matrix at the Chebyshev points cos(jπ/N) on [-1, 1] (1 first)."""
    x = np.cos(np.pi * np.arange(nodes + 1) / nodes)
    c = np.where((np.arange(nodes + 1) % nodes) == 0, 2.0, 1.0) * (-1.0) ** np.arange(nodes + 1)
    D = np.outer(c, 1 / c) / (x[:, None] - x[None, :] + np.eye(nodes + 1))
    return np.asarray(D - np.diag(D.sum(axis=1)))


def _generator(p: np.ndarray, q: np.ndarray, h: float, nodes: int) -> np.ndarray:
    """The discretised infinitesimal generator of the delay equation of χ (z units).

    χ = P·(1 + G·e^{-zh}) with G = Q/P = c(zI - A)^{-1}b + d: the loop x' = A·x + b·w,
    v = c·x + d·w, w(t) = -v(t - h). Its state is x(0) and the history of the scalar v on
    [-h, 0], collocated at Chebyshev nodes (Breda, Maset, Vermiglio). The node θ = 0 is
    algebraic, v(0) = c·x(0) - d·v(-h), and substituted: an eigenproblem of order
    deg P + nodes, and a neutral loop (d ≠ 0) needs no derivative of the history.
    """
    n = len(p) - 1
    d = q[0]
    c = (q - d * p)[:0:-1]  # ascending powers of z
    D = _chebyshev(nodes) * (2.0 / h)
    M = np.zeros((n + nodes, n + nodes))
    M[:n, :n] = np.eye(n, k=1)
    M[n - 1, :n] = -p[:0:-1]
    M[n - 1, -1] = -1.0  # b·w(0) = -b·v(-h)
    M[n:, :n] = np.outer(D[1:, 0], c)
    M[n:, n:] = D[1:, 1:]
    M[n:, -1] -= d * D[1:, 0]
    return M


def _refined(p: np.ndarray, q: np.ndarray, h: float, seeds: np.ndarray) -> np.ndarray:
    """The distinct roots of the exact χ that Newton's method reaches from the seeds (those
    in the upper half plane), with their conjugates (z units, q as long as p)."""
    powers = np.arange(len(p) - 1, 0, -1)
    dp, dq = p[:-1] * powers, q[:-1] * powers
    z = seeds[seeds.imag >= 0].astype(complex)
    active = np.ones(z.size, dtype=bool)
    with np.errstate(all="ignore"):  # far-left seeds overflow e^{-zh}; they are dropped below
        for _ in range(_NEWTON_STEPS):
            w = z[active]
            V = np.vander(w, len(p))
            e = np.exp(-h * w)
            qw = V @ q
            step = (V @ p + qw * e) / (V[:, 1:] @ dp + (V[:, 1:] @ dq - h * qw) * e)
            z[active] = w - step
            active[active] = np.abs(step) > _NEWTON_RTOL * (np.abs(w) + 1)
            if not active.any():
                break
        V = np.vander(z, len(p))
        e = np.exp(-h * z)
        residual = np.abs(V @ p + (V @ q) * e)
        terms = np.abs(V) @ np.abs(p) + (np.abs(V) @ np.abs(q)) * np.abs(e)
        z = z[np.isfinite(residual) & (residual <= _RESIDUAL_RTOL * terms)]
    z = np.where(np.abs(z.imag) <= _REAL_RTOL * (np.abs(z) + 1), z.real + 0j, z)
    z = z[np.argsort(-z.real, kind="stable")]
    close = np.abs(z[:, None] - z[None, :]) <= _SAME_ROOT_RTOL * (np.abs(z)[None, :] + 1)
    z = z[~np.triu(close, 1).any(axis=0)]
    upper = z[z.imag > 0]
    return np.concatenate([z[z.imag == 0], upper, upper.conj()])


def _ordered(roots: np.ndarray) -> np.ndarray:
    """By real part, descending; of a conjugate pair the upper root first."""
    return roots[np.lexsort((-roots.imag, -roots.real))]


def _first(roots: np.ndarray, count: int) -> np.ndarray:
    """The first count of ordered roots, and the partner of a conjugate pair cut in two."""
    if len(roots) > count and roots[count - 1].imag > 0:
        count += 1
    return roots[:count]


def rightmost_roots(
    P: npt.ArrayLike,
    Q: npt.ArrayLike,
    L: float,
    count: int = 8,
    *,
    time_unit: float | None = None,
) -> np.ndarray:
    """The rightmost roots of χ(s) = P(s) + Q(s)·e^{-sL}.

    The delay equation's infinitesimal generator is discretised by Chebyshev collocation of
    the delayed signal on [-L, 0] (Breda, Maset, Vermiglio); its eigenvalues seed Newton's
    method on the exact χ, χ'(s) = P' + (Q' - L·Q)·e^{-sL}, and a root is kept only where
    |χ| <= 1e-12·(Σ|p_k·s^k| + Σ|q_k·s^k|·|e^{-sL}|), rounding level for its terms.
    Conjugate pairs are exact conjugates, real roots exactly real. No rational approximation
    of the delay enters.

    Which roots are reliable: N collocation nodes resolve every root with |s|·L <= 1.5·N - 6
    (measured against the Lambert W roots of s + a·e^{-s}), and every root with Re s >= σ
    lies in a disk |s| < R(σ) (from |P(s)| = |Q(s)|·e^{-L·Re s}, bounded on annular sectors
    by the roots of P and Q). N starts from the delay chain's count-th root, |s|·L ≈ π·count,
    and grows (up to 128) until R(σ)·L is within the resolution at the real part σ of the
    count-th root found: the result holds every root with Re s >= its last real part. Where
    128 nodes cannot certify count roots (chains of roots that stay flat far out, roots
    close to a neutral chain, very many roots wanted), only the rightmost ones they do
    certify are returned.

    Parameters
    ----------
    P, Q : array_like
        Real coefficients, descending powers of s; P's leading one nonzero, deg Q <= deg P.
    L : float
        The delay, >= 0. L = 0 (or Q = 0) gives the roots of the polynomial P + Q (all of
        them when count is at least their number).
    count : int
        How many roots (one more when the last one's conjugate would be cut off).
    time_unit : float, optional
        The loop's time scale τ (e.g. ``Plant.time_unit``): the computation runs in z = s·τ.
        By default L plus the time constants of the nonzero roots of P and Q.

    Returns
    -------
    numpy.ndarray
        Complex roots sorted by real part, descending (the upper of a conjugate pair
        first). A neutral χ (deg Q = deg P) also has chains of roots approaching
        Re s = ``neutral_abscissa(P, Q, L)`` < 0 as |s| → ∞; only roots right of that line
        are listed (possibly none), and the spectral abscissa is the larger of it and the
        first root's real part.

    Raises
    ------
    ValueError
        When χ is neutral with its chains at Re s >= 0 (the loop is not strongly stable:
        infinitely many roots there), of advanced type (deg Q > deg P with a delay),
        identically zero, or (retarded) when no root can be certified with 128 nodes.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if not L >= 0 or (time_unit is not None and not time_unit > 0):
        raise ValueError(f"need L >= 0 and time_unit > 0, got L = {L}, time_unit = {time_unit}")
    P, Q = _trim(np.asarray(P, dtype=float)), _trim(np.asarray(Q, dtype=float))
    if not P.any():
        raise ValueError("P is zero")
    if L == 0 or not Q.any():
        chi = _trim(np.polyadd(P, Q))
        if not chi.any():
            raise ValueError("χ = P + Q is identically zero")
        return _first(_ordered(_roots(chi)), count)
    chain = neutral_abscissa(P, Q, L)
    if chain >= 0:
        raise ValueError(
            f"neutral loop (deg Q = deg P): infinitely many roots approach Re s = {chain:.6g} "
            ">= 0 (|q_n/p_n| >= 1), not strongly stable"
        )
    tau = _time_unit(P, Q, L) if time_unit is None else float(time_unit)
    p, q = _scaled(P, Q, tau)
    h = L / tau
    zeros = (_roots(p), _roots(_trim(q)))

    def reach(sigma: float) -> float:  # |z|·h within which all roots right of sigma lie
        return _bound(p, q, zeros, math.exp(min(-h * sigma, 700.0)), sigma) * h

    nodes = _nodes(math.pi * count)
    while True:
        seeds = np.linalg.eigvals(_generator(p, q, h, nodes))
        # Eigenvalues beyond the resolved disk are unreliable, and the roots there lie left
        # of every level certified: they are not refined.
        roots = _ordered(_refined(p, q, h, seeds[np.abs(seeds) * h <= 1.1 * _resolved(nodes)]))
        roots = roots[roots.real > chain * tau]  # a neutral chain's tail is not listed
        if len(roots) >= count:
            needed = reach(float(roots[count - 1].real))
            if needed <= _resolved(nodes):
                return _first(roots, count) / tau
            more = _nodes(needed)
        else:
            more = 2 * nodes
        if nodes == _NODES_MAX:
            break
        nodes = min(_NODES_MAX, max(min(more, 2 * nodes), nodes + 1))
    # The most that 128 nodes certify: the roots down to the last one whose level they reach.
    certified = 0
    while certified < len(roots) and reach(float(roots[certified].real)) <= _resolved(nodes):
        certified += 1
    if not certified and chain == -math.inf:
        raise ValueError(
            f"no root of χ can be certified with {_NODES_MAX} collocation nodes (roots right "
            f"of every one found may lie beyond |s|·L = {_resolved(_NODES_MAX):g})"
        )
    return roots[:certified] / tau


def certified_roots(
    P: npt.ArrayLike, Q: npt.ArrayLike, L: float, count: int, *, time_unit: float | None = None
) -> tuple[np.ndarray, float]:
    """``rightmost_roots`` with the spectral abscissa: the larger of the first root's real
    part and a neutral loop's chains. Where stability cannot be decided (chains at
    Re s >= 0, or no root certified with 128 nodes) there are no roots and the abscissa is
    inf: a loop not known to be stable is treated as unstable."""
    chain = neutral_abscissa(P, Q, L)
    if chain >= 0:
        return np.zeros(0, dtype=complex), math.inf
    try:
        roots = rightmost_roots(P, Q, L, count, time_unit=time_unit)
    except ValueError:
        return np.zeros(0, dtype=complex), math.inf
    return roots, max(chain, float(roots[0].real)) if len(roots) else chain


# ---------------------------------------------------------------------------------------------
# The number of roots right of a line: the argument principle on L(s) = C(s)·P(s)


def _phase_change(f: Callable[[np.ndarray], np.ndarray], t: np.ndarray) -> float:
    """The continuous change of arg f along the path t[0] -> t[-1].

    Intervals are halved until each one's ends and midpoint differ by at most half the least
    of their moduli: then arg f moves by less than 30 degrees from sample to sample, and to
    go round the origin unseen between them f would have to come back to its size and phase
    within one interval on both sides of its midpoint.
    """

    def values(t: np.ndarray) -> np.ndarray:
        v = f(t)
        loop_gain = np.abs(v - 1.0)
        tiny = ~(np.abs(v) > _TINY * (1.0 + loop_gain))  # also NaN
        if tiny.any():
            raise ValueError(
                "a root of χ lies on the line (|1 + L| = "
                f"{float(np.min(np.abs(v))):.3g}): the count is undecided"
            )
        return v

    a, b = t[:-1], t[1:]
    fv = values(t)
    fa, fb = fv[:-1], fv[1:]
    total = 0.0
    samples = len(t)
    for _ in range(_DEPTH):
        m = 0.5 * (a + b)
        fm = values(m)
        samples += len(m)
        size = np.minimum(np.minimum(np.abs(fa), np.abs(fb)), np.abs(fm))
        ok = (np.abs(fm - fa) <= _CHORD * size) & (np.abs(fb - fm) <= _CHORD * size)
        total += float(np.sum(np.angle(fm[ok] / fa[ok]) + np.angle(fb[ok] / fm[ok])))
        keep = ~ok
        if not keep.any():
            return total
        if samples > _SAMPLES_MAX:
            break
        a, m, b = a[keep], m[keep], b[keep]
        fa, fm, fb = fa[keep], fm[keep], fb[keep]
        a, b = np.concatenate([a, m]), np.concatenate([m, b])
        fa, fb = np.concatenate([fa, fm]), np.concatenate([fm, fb])
    raise ValueError(
        "the phase of 1 + L could not be followed (a root of χ on or within rounding of the "
        "line, or too many encirclements): the count is undecided"
    )


def _frequency_grid(tau: float, L: float, end: float, features: np.ndarray) -> np.ndarray:
    """The first frequencies of the Nyquist path, 0 < ω < end: 40 a decade from far below
    the loop's features, steps of π/8 in ω·L (the delay's phase), and the features."""
    features = features[(features > 0) & (features < end)]
    low = min(1e-4 / tau, 0.1 * float(features.min(initial=math.inf)))
    grid = [np.geomspace(low, end, max(2, math.ceil(40 * math.log10(end / low))))[:-1], features]
    if L > 0:
        step = math.pi / (8 * L)
        if end / step > _SAMPLES_MAX:
            raise ValueError(
                f"the Nyquist path must reach ω·L = {end * L:.3g} before |L| is safely below "
                "1: too many turns to follow, the count undecided"
            )
        grid.append(np.arange(step, end, step))
    return np.unique(np.concatenate(grid))


def _indentations(offsets: np.ndarray, tau: float) -> list[tuple[float, float]]:
    """The open-loop poles on the line (their offsets p - sigma, Im >= 0 taken) grouped into
    indentations: (centre frequency, largest distance of a pole of the group from it).
    Poles closer than four first radii share one, centred at 0 when it reaches the axis."""
    groups: list[tuple[float, float]] = []
    for p in sorted(offsets, key=lambda p: abs(p.imag)):
        c = abs(p.imag)
        if groups and c - groups[-1][0] <= 4 * _INDENT_RTOL * (c + 1 / tau):
            centre = groups[-1][0]
            groups[-1] = (centre, max(groups[-1][1], abs(complex(p.real, c - centre))))
        elif c <= 4 * _INDENT_RTOL / tau:
            groups.append((0.0, abs(complex(p.real, c))))
        else:
            groups.append((c, abs(p.real)))
    return groups


def _indentation(
    around: Callable[[complex, float], Callable[[np.ndarray], np.ndarray]],
    centre: complex,
    radius: float,
    smallest: float,
    poles: np.ndarray,
) -> float:
    """A radius, at most the given one and more than smallest, of a half circle to the right
    of the open-loop pole at centre with no root of χ inside: 1 + L winds round 0 along the
    whole circle once clockwise for each open-loop pole within it (the argument principle).
    A large |L| on the circle is not enough: a zero beside the pole makes |L| large there
    and still 1 + L = 0 between them."""
    full = np.linspace(-np.pi, np.pi, 17)
    while radius > smallest:
        inside = int(np.sum(np.abs(poles - centre) < radius))
        try:
            winding = _phase_change(around(centre, radius), full) / (2 * np.pi)
        except ValueError:  # a root of χ on the circle
            winding = math.nan
        if abs(winding + inside) <= 1e-6:
            return radius
        radius *= 0.1
    raise ValueError(
        f"an open-loop pole on the line at s = {centre:.6g} is (nearly) cancelled by a zero or "
        "has a root of χ right beside it: the count is undecided"
    )


def unstable_count(plant: Plant, controller: AnyController, sigma: float = 0.0) -> int:
    """The number of roots of χ(s) = D·Dc + N·Nc·e^{-sL} with Re s > sigma (the Nyquist
    criterion), independent of ``rightmost_roots``.

    The argument principle on the half plane Re s > sigma: the count is the number of
    open-loop poles (roots of D and Dc) there minus the winding number of 1 + L(s) around
    0, L = C·P evaluated from the blocks, along s = sigma + jω, ω from -∞ to ∞, with small
    half circles to the right of the open-loop poles on the line (integrators, at
    sigma = 0). By symmetry only ω >= 0 is followed, on a grid in the plant's time unit
    (log-spaced, steps of π/8 in ω·L, the open-loop poles' and zeros' frequencies) halved
    until neighbouring samples of 1 + L differ by at most half their modulus. Beyond a
    radius where |L| <= (1 + |L(∞)|)/2 < 1 (a bound, as in ``rightmost_roots``), 1 + L stays
    in the right half plane and the rest of the path closes without encircling 0; without a
    delay L tends to a constant d, and it is enough that 1 + L stays near 1 + d ≠ 0.

    Parameters
    ----------
    plant : Plant
    controller : Controller or Rational
    sigma : float
        The line Re s = sigma, in the plant's time units (sigma = -η for a stability
        degree η).

    Returns
    -------
    int
        The number of roots, with multiplicity, right of the line.

    Raises
    ------
    ValueError
        When the criterion cannot decide: a root of χ on the line (|1 + L| tiny there), an
        open-loop pole on the line cancelled by a zero, |L| >= 1 as |ω| → ∞ with a delay (a
        neutral loop whose root chains lie on or right of the line), an improper C·P, or
        1 + L(∞) = 0 without a delay.
    """
    P, Q, L = characteristic(plant, controller)
    P, Q = _trim(P), _trim(Q)
    if len(Q) > len(P):
        raise ValueError("C·P is improper (|L(jω)| → ∞): the Nyquist criterion does not apply")
    tau = plant.time_unit
    p, q = _scaled(P, Q, tau)
    if L == 0:  # L → d: beyond the end |L - d| <= |1 + d|/2, and 1 + L stays near 1 + d
        d = q[0]
        limit = 1.0 + d
        if abs(limit) <= _TINY:
            raise ValueError("1 + L(∞) = 0: the closed loop is improper, the count undecided")
        rest = q - d * p
        end = _bound(p, rest, (_roots(p), _roots(_trim(rest))), 2 / abs(limit), sigma * tau)
    else:  # L·e^{sL} → d: |L| must stay below 1 far out, where e^{-sL} turns it round
        shift = math.exp(min(-sigma * L, 700.0))  # |e^{-sL}| on the line
        at_infinity = abs(q[0]) * shift
        if at_infinity >= 1:
            raise ValueError(
                f"|L(s)| → {at_infinity:.6g} >= 1 as |ω| → ∞ on Re s = {sigma:g}: a neutral "
                "loop with its root chains on or right of the line, infinitely many roots there"
            )
        limit = 1.0
        tail = at_infinity + _TAIL * (1 - at_infinity)
        end = _bound(p, q, (_roots(p), _roots(_trim(q))), shift / tail, sigma * tau)
    end /= tau

    def one_plus_loop(s: np.ndarray) -> np.ndarray:
        return np.asarray(1.0 + controller.response(s) * plant.response(s))

    def along(w: np.ndarray) -> np.ndarray:
        return one_plus_loop(sigma + 1j * w)

    def around(centre: complex, radius: float) -> Callable[[np.ndarray], np.ndarray]:
        return lambda phi: one_plus_loop(centre + radius * np.exp(1j * phi))

    poles = np.concatenate([plant.poles, _roots(np.asarray(controller.den))])
    on_line = np.abs(poles.real - sigma) <= _ON_LINE_RTOL * (np.abs(poles) + 1 / tau)
    right = int(np.sum((poles.real > sigma) & ~on_line))
    zeros = np.concatenate([plant.zeros, _roots(np.asarray(controller.num))])
    indents = _indentations(poles[on_line] - sigma, tau)
    top = max(end, 2 * max((c for c, _ in indents), default=0.0), 10 / tau)
    features = np.abs(np.concatenate([poles.imag, zeros.imag]))
    grid = np.append(_frequency_grid(tau, L, top, features), top)

    # The path upwards from the real axis, piece by piece: the line, a half circle to the
    # right of each open-loop pole sigma + jc on it (a quarter circle when c = 0).
    turn = 0.0
    w = 0.0
    for c, spread in indents:
        scale = c + 1 / tau
        centre = complex(sigma, c)
        radius = _indentation(
            around, centre, _INDENT_RTOL * scale, 2 * spread + 1e-12 * scale, poles
        )
        if c == 0:
            arc = np.linspace(0.0, np.pi / 2, 5)
        else:
            line = np.r_[w, grid[(grid > w) & (grid < c - radius)], c - radius]
            turn += _phase_change(along, line)
            arc = np.linspace(-np.pi / 2, np.pi / 2, 9)
        turn += _phase_change(around(centre, radius), arc)
        w = c + radius
    line = np.r_[w, grid[grid > w]]
    turn += _phase_change(along, line)

    last = complex(along(line[-1:])[0]) / limit
    winding = (turn - math.atan2(last.imag, last.real)) / math.pi  # counter-clockwise turns
    count = right - round(winding)
    if abs(winding - round(winding)) > 1e-6 or count < 0:
        raise ValueError(f"the Nyquist count is inconsistent (winding {winding:.6g}): undecided")
    return count
