"""Independent references for the tests: the article's formulas written out by hand,
numpy roots and dense frequency grids. Nothing here imports the code under test."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from hypothesis import strategies as st
from scipy.linalg import expm

# A levitated rotor (seeds.md): mass m, negative stiffness k_x, coil L, R, sensor gain k_oc,
# and the number of loops; a0 = m*L/(k_x*R), a1 = m/k_x, a2 = -L/R, k_oy = 1/k_x.
LEVITATED = (
    st.floats(0.5, 5.0),  # m, kg
    st.floats(1e4, 1e6),  # k_x, N/m
    st.floats(1e-3, 0.05),  # L, H
    st.floats(0.5, 10.0),  # R, Ohm
    st.sampled_from([1e3, 1e4, 1e5]),  # k_oc
    st.sampled_from([2, 3]),  # loops
)


def characteristic(tau: float, tau_m: float, tau_p: float, alpha: float, beta: float) -> np.ndarray:
    """Eq. 20 (tau_p = 0) and the 4th-order polynomial of eq. 22, expanded by hand."""
    if tau_p == 0:
        return np.array([tau * tau_m, tau_m, 1 + beta, alpha])
    return np.array(
        [tau_p * tau * tau_m, tau_p * tau_m + tau * tau_m, tau_p + tau_m, 1 + beta, alpha]
    )


def phi_numerator(tau_p: float, alpha: float, beta: float) -> np.ndarray:
    return np.array([tau_p, 1 + beta, alpha]) if tau_p else np.array([1 + beta, alpha])


def efficiency_eq15(tau: float, tau_m: float, alpha: float, beta: float, w: float) -> float:
    """K_E exactly as printed in eq. 15 of the article (tau_p = 0)."""
    num = w * math.sqrt((1 - tau * tau_m * w**2) ** 2 + tau_m**2 * w**2)
    den = math.sqrt((1 + beta - tau * tau_m * w**2) ** 2 * w**2 + (alpha - tau_m * w**2) ** 2)
    return num / den


def efficiency_lag(
    tau: float, tau_m: float, tau_p: float, alpha: float, beta: float, w: float
) -> float:
    s = 1j * w
    p0 = tau * tau_m * s**3 + tau_m * s**2 + s
    return abs((tau_p * s + 1) * p0) / abs(
        np.polyval(characteristic(tau, tau_m, tau_p, alpha, beta), s)
    )


def degree(tau: float, tau_m: float, tau_p: float, alpha: float, beta: float) -> float:
    return float(-np.max(np.roots(characteristic(tau, tau_m, tau_p, alpha, beta)).real))


def dense_M(
    tau: float, tau_m: float, tau_p: float, alpha: float, beta: float, n: int = 20000
) -> float:
    """max |Phi(jw)| on a dense log grid around the poles (Phi(0) = 1)."""
    den = characteristic(tau, tau_m, tau_p, alpha, beta)
    r = np.abs(np.roots(den))
    w = np.logspace(math.log10(r.min()) - 2, math.log10(r.max()) + 2, n)
    return float(
        np.max(
            np.abs(np.polyval(phi_numerator(tau_p, alpha, beta), 1j * w) / np.polyval(den, 1j * w))
        )
    )


def brute_force(
    tau: float,
    tau_m: float,
    tau_p: float,
    r_over_s: float,
    omega: float,
    M_d: float,
    eta: float,
    k_range: tuple[float, float],
    k1_range: tuple[float, float],
    n: int = 120,
    zooms: int = 3,
    band: tuple[float, float] | None = None,
) -> tuple[float, tuple[float, float] | None]:
    """The least K_E over a grid of (k, k1) meeting the constraints, zoomed in around the best.

    With ``band`` the objective is the largest K_E over 400 frequencies of the band instead
    of K_E at ``omega``. Returns (inf, None) when no grid point is feasible.
    """
    omegas = [omega] if band is None else list(np.geomspace(band[0], band[1], 400))
    w = np.logspace(-4, 3.5, 1500) / tau
    s = 1j * w

    def feasible_ke(k: float, k1: float) -> float:
        alpha, beta = r_over_s * k, r_over_s * k1
        den = characteristic(tau, tau_m, tau_p, alpha, beta)
        if -np.max(np.roots(den).real) <= eta:
            return math.inf
        M = np.max(np.abs(np.polyval(phi_numerator(tau_p, alpha, beta), s) / np.polyval(den, s)))
        if M > M_d:
            return math.inf
        return max(efficiency_lag(tau, tau_m, tau_p, alpha, beta, w) for w in omegas)

    def grid(lo: float, hi: float) -> np.ndarray:
        return lo + (hi - lo) * np.concatenate([[0.0], np.logspace(-7, 0, n)])

    best, where = math.inf, None
    ks, k1s = grid(*k_range), grid(*k1_range)
    for _ in range(zooms + 1):
        for k in ks:
            for k1 in k1s:
                v = feasible_ke(float(k), float(k1))
                if v < best:
                    best, where = v, (float(k), float(k1))
        if where is None:
            return best, None
        dk = max(abs(where[0]) * 0.05, 1e-9 * (k_range[1] - k_range[0]))
        dk1 = max(abs(where[1]) * 0.05, 1e-9 * (k1_range[1] - k1_range[0]))
        ks = np.linspace(max(k_range[0], where[0] - dk), min(k_range[1], where[0] + dk), 41)
        k1s = np.linspace(max(k1_range[0], where[1] - dk1), min(k1_range[1], where[1] + dk1), 41)
    return best, where


def _hurwitz_shifted_cubic(
    a3: float, a2: float, a1: np.ndarray, a0: np.ndarray, eta: float
) -> np.ndarray:
    """Whether every root of a3 λ³ + a2 λ² + a1 λ + a0 has Re < -eta (elementwise): the
    Hurwitz conditions of the polynomial in μ = λ + eta."""
    q3 = a3
    q2 = a2 - 3 * a3 * eta
    q1 = a1 - 2 * a2 * eta + 3 * a3 * eta**2
    q0 = a0 - a1 * eta + a2 * eta**2 - a3 * eta**3
    return (q2 > 0) & (q1 > 0) & (q0 > 0) & (q2 * q1 > q3 * q0)


def drive_scenarios_grid(
    tau: float,
    tau_ms: list[float],
    omega: float,
    M_d: float,
    eta: float,
    alphas: np.ndarray,
    betas: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """K_E (eq. 15) of each drive (r/s = 1, tau_p = 0) at every (alpha, beta) of the grid,
    shape (systems, len(alphas), len(betas)), and whether every drive meets eta (Hurwitz of
    the shifted eq. 20) and M <= M_d (a dense grid of Phi = (alpha + (1+beta)λ)/P(λ))."""
    A, B = np.meshgrid(alphas, betas, indexing="ij")
    w = np.logspace(-2, 3, 1500) / tau
    s = 1j * w
    kes, ok = [], np.ones(A.shape, dtype=bool)
    a1, a0 = 1 + B[..., None], A[..., None]
    for tau_m in tau_ms:
        ok &= _hurwitz_shifted_cubic(tau * tau_m, tau_m, 1 + B, A, eta)
        P = tau * tau_m * s**3 + tau_m * s**2 + a1 * s + a0
        ok &= np.max(np.abs((a0 + a1 * s) / P), axis=-1) <= M_d
        jw = 1j * omega
        P_w = tau * tau_m * jw**3 + tau_m * jw**2 + (1 + B) * jw + A
        kes.append(np.abs(tau * tau_m * jw**3 + tau_m * jw**2 + jw) / np.abs(P_w))
    return np.array(kes), ok


def fotd_iae(
    K: float,
    T: float,
    L: float,
    kp: np.ndarray,
    ki: np.ndarray,
    h: float,
    horizon: float,
    kd: np.ndarray | float = 0.0,
    Tf: float = 1.0,
    load: bool = True,
) -> np.ndarray:
    """IAE of a unit load step at the input (or of a set-point step) of K e^{-Ls}/(Ts + 1)
    under kp + ki/s + kd s/(Tf s + 1) on the error, for many gains at once: the plant exact
    under a held input over steps h (L a multiple of h), the derivative's filter under the
    error held, the integrals by the trapezoid rule."""
    m = round(L / h)
    a = math.exp(-h / T)
    b = math.exp(-h / Tf)
    shape = np.broadcast(kp, ki, kd).shape
    y = np.zeros(shape)
    z = np.zeros(shape)
    lagged = np.zeros(shape)  # the derivative filter's state (the error through 1/(Tf s + 1))
    past = [np.zeros(shape) for _ in range(m)]  # u(t - L), oldest first
    iae = np.zeros(shape)
    r, d = (0.0, 1.0) if load else (1.0, 0.0)
    for _ in range(round(horizon / h)):
        e = r - y
        u = kp * e + ki * z + kd * (e - lagged) / Tf
        past.append(u)
        y_next = a * y + K * (1 - a) * (past.pop(0) + d)
        e_next = r - y_next
        z = z + h * (e + e_next) / 2
        lagged = b * lagged + (1 - b) * e
        iae += h * (abs(e) + abs(e_next)) / 2
        y = y_next
    return iae


def fotd_ms(
    K: float,
    T: float,
    L: float,
    kp: np.ndarray,
    ki: np.ndarray,
    kd: np.ndarray | float = 0.0,
    Tf: float = 1.0,
) -> np.ndarray:
    """max |1/(1 + C P)| on a dense grid, for many gains at once."""
    w = np.logspace(-3, 2, 6000) / (T + L)
    s = 1j * w
    P = K * np.exp(-L * s) / (T * s + 1)
    kd = np.asarray(kd)[..., None]
    C = np.asarray(kp)[..., None] + np.asarray(ki)[..., None] / s + kd * s / (Tf * s + 1)
    return np.max(np.abs(1 / (1 + C * P)), axis=-1)


def _tracking_cascade(T1: float, T2: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of 1/(p (T1 p + 1)(T2 p + 1)) as an integrator and the lags in series, with
    time in periods (so that the matrix exponential sees ratios of the lags to T)."""
    lags = [t / T for t in (T1, T2) if t]
    n = 1 + len(lags)
    A = np.zeros((n, n))
    for i, lag in enumerate(lags, start=1):
        A[i, i - 1], A[i, i] = 1.0 / lag, -1.0 / lag
    B = np.zeros(n)
    B[0] = T  # x0 integrates u over seconds: T per period
    return A, B


def _held(A: np.ndarray, B: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A f}, ∫_0^f e^{A s} ds B): the state after a fraction f of a period of held input."""
    n = len(B)
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = A, B
    E = expm(aug * fraction)
    return E[:n, :n], E[:n, n]


def tracking_open_loop_partial_fractions(
    T1: float, T2: float, T: float, l: int, theta: np.ndarray
) -> np.ndarray:
    """W(e^{jθ}) at K = 1 from the hold's sampling of the partial fractions of
    1/(s^2 (T1 s + 1)(T2 s + 1)) (T1 != T2): G(z) = T/(z - 1) - (T1 + T2)
    + Σ Ti^2/(Ti - Tj)·(z - 1)/(z - e^{-T/Ti}), every z - 1 and z - e^{-T/Ti} as a difference
    of expm1's: accurate near z = 1, where a stiff loop's slow poles crowd."""
    z, zm1 = np.exp(1j * theta), np.expm1(1j * theta)
    G = T / zm1 - (T1 + T2)
    for Ti, Tj in ((T1, T2), (T2, T1)):
        if Ti:
            G = G + Ti**2 / (Ti - Tj) * zm1 / (zm1 - math.expm1(-T / Ti))
    return np.asarray(G * z ** (-l))


def tracking_phi_partial_fractions(
    T1: float, T2: float, T: float, l: int, K: float, c: tuple[float, float], theta: np.ndarray
) -> np.ndarray:
    """|Φ^k(e^{jθ})| = |(1 + φ) W/(1 + W)| of :func:`tracking_open_loop_partial_fractions`."""
    W = K * tracking_open_loop_partial_fractions(T1, T2, T, l, theta)
    d = 1.0 - np.exp(-1j * theta)
    return np.asarray(np.abs((1.0 + c[0] * d + c[1] * d**2) * W / (1.0 + W)))


def tracking_brute_force(
    T1: float,
    T2: float,
    T: float,
    l: int,
    filters: dict[str, Callable[[float], tuple[float, float]]],
    kind: str,
    size: float,
    measure: str,
    horizon: float,
    M_d: float,
    K_box: tuple[float, float] | None = None,
    points: int = 300,
) -> tuple[float, float]:
    """(the least tracking error over a dense geometric scan of K with M <= M_d, the K_cr of
    the scan) for the digital tracking loop, written out independently: the lags' state
    stepped by matrix exponentials with the input held over each period, the error at the
    samples delayed l periods, the output 20 times a period (the error's ISE by the
    trapezoid rule on those points, or its largest magnitude); M = max |Φ^k| on a unit-
    circle grid of 256 points per order of the loop, G(z) = C (zI - A_d)^-1 B_d there.
    ``filters`` maps a name to (c1, c2) as a function of K. inf when no K qualifies."""
    A, B = _tracking_cascade(T1, T2, T)
    n = len(B)
    C = np.zeros(n)
    C[-1] = 1.0
    Ad, Bd = _held(A, B, 1.0)
    theta = np.linspace(1e-9, math.pi, 256 * (l + n + 1) + 1)
    z = np.exp(1j * theta)
    G = np.array([C @ np.linalg.solve(zk * np.eye(n) - Ad, Bd) for zk in z]) * z ** (-l)
    # K_cr: where 1 + K G = 0 on the circle, the smallest K with G real and negative
    crossings = np.flatnonzero(np.sign(G.imag[:-1]) != np.sign(G.imag[1:]))
    negative = [-1.0 / G[i].real for i in crossings if G[i].real < 0] + (
        [-1.0 / G[-1].real] if G[-1].real < 0 else []
    )
    K_cr = min(negative) if negative else math.inf
    lo, hi = K_box if K_box is not None else (1e-6 * K_cr, K_cr)
    hi = min(hi, K_cr * (1 - 1e-6))
    if lo >= hi:
        return math.inf, K_cr
    K_grid = np.geomspace(lo, hi, points)
    periods = math.ceil(horizon / T * (1 - 1e-12))
    fractions = [_held(A, B, j / 20) for j in range(20)]
    t_k = T * np.arange(periods)
    r_k = {"step": size * np.ones(periods), "ramp": size * t_k, "parabola": 0.5 * size * t_k**2}[
        kind
    ]
    t = (t_k[:, None] + T * np.arange(20)[None, :] / 20).ravel()
    r = {"step": size * np.ones_like(t), "ramp": size * t, "parabola": 0.5 * size * t**2}[kind]
    d1 = np.diff(r_k, prepend=0.0)
    d2 = np.diff(d1, prepend=0.0)
    best = math.inf
    for c_of in filters.values():
        c = np.array([c_of(float(K)) for K in K_grid])  # (K, 2)
        d = 1.0 - 1.0 / z
        loop = K_grid[:, None] * G[None, :]
        M = np.max(np.abs((1 + c[:, :1] * d + c[:, 1:] * d**2) * loop / (1 + loop)), axis=1)
        ok = M <= M_d
        if not ok.any():
            continue
        Ks, cs = K_grid[ok], c[ok]
        v = r_k[None, :] + cs[:, :1] * d1[None, :] + cs[:, 1:] * d2[None, :]
        x = np.zeros((len(Ks), n))
        u = np.zeros((len(Ks), periods))
        e = np.zeros((len(Ks), periods))
        X = np.zeros((len(Ks), periods, n))
        for k in range(periods):
            X[:, k] = x
            e[:, k] = v[:, k] - x @ C
            if k >= l:
                u[:, k] = Ks * e[:, k - l]
            x = x @ Ad.T + u[:, k : k + 1] * Bd[None, :]
        y = np.stack([X @ (C @ E) + u * (C @ F) for E, F in fractions], axis=2)
        err = r[None, :] - y.reshape(len(Ks), -1)
        values = (
            np.max(np.abs(err), axis=1) if measure == "max" else np.trapezoid(err**2, t, axis=1)
        )
        best = min(best, float(np.min(values)))
    return best, K_cr


def unstable_object_grid(
    obj: tuple[float, float, float, float, float],
    T_nd: float,
    k_dif: float,
    T_u: float | None,
    k_nds: np.ndarray,
    k_ns: np.ndarray,
    M_d: float,
    degree: float,
) -> tuple[np.ndarray, np.ndarray]:
    """ISE of the normalised set-point error of the unstable object under two-loop (T_u
    None) or three-loop control at every (k_nd, k_n) of the grid, from the article's W2 and
    W3 written out by hand, a state-space model and scipy's Lyapunov solver; and whether
    each point has every pole left of -degree and max |W(jw)|/|W(0)| <= M_d on a dense
    grid. obj = (a0, a1, a2, k_oy, k_oc); T_f = 0. Time is in the object's unit a0^(1/3),
    where the coefficients stay near 1 (in seconds the Lyapunov solve of a stiff loop
    could return a negative ISE)."""
    from scipy.linalg import matrix_balance, solve_continuous_lyapunov
    from scipy.signal import tf2ss

    a0, a1, a2, k_oy, k_oc = obj
    t0 = a0 ** (1.0 / 3.0)
    a0, a1, a2, T_nd, k_dif = 1.0, a1 / t0**2, a2 / t0, T_nd / t0, k_dif / t0
    T_u, degree = (None if T_u is None else T_u / t0), degree * t0
    ise = np.full((len(k_nds), len(k_ns)), np.inf)
    ok = np.zeros(ise.shape, dtype=bool)
    for i, k_nd in enumerate(k_nds):
        for j, k_n in enumerate(k_ns):
            k_p1, k_p2 = k_nd * k_oy * k_dif * k_oc, k_n * k_nd * k_oy * k_oc
            d2 = np.array([a0, a1 + k_p1 * T_nd, a2 + k_p1 + k_p2 * T_nd, k_p2 - 1])
            num = k_p2 * np.array([T_nd, 1.0])
            den = d2 if T_u is None else np.polyadd(np.polymul(d2, [T_u, 0.0]), num)
            roots = np.roots(den)
            if np.max(roots.real) >= 0:
                continue
            w0 = num[-1] / den[-1]
            # e = 1 - x/x(inf): E(s) = (w0 den - num)/(w0 s den), the constant cancelling
            e_num = np.polysub(w0 * den, num)[:-1]
            A, B, C, _ = tf2ss(e_num, w0 * den)
            # balanced first: the companion form of a loop whose poles span 1e6 (gains near
            # 1e9) gave the Lyapunov solve negative ISEs even in the object's time unit
            A, (scale, _) = matrix_balance(A, permute=False, separate=True)
            B, C = B / scale[:, None], C * scale[None, :]
            P = solve_continuous_lyapunov(A, -B @ B.T)
            ise[i, j] = float((C @ P @ C.T).item()) * t0
            r = np.abs(roots)
            w = np.logspace(math.log10(r.min()) - 2, math.log10(r.max()) + 2, 4000)
            M = np.max(np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))) / abs(w0)
            ok[i, j] = -np.max(roots.real) > degree and M <= M_d
    return ise, ok


def unstable_object_itae(
    obj: tuple[float, float, float, float, float], gains: dict[str, float]
) -> float:
    """ITAE of the normalised set-point error of the unstable object (T_f = 0), from the
    article's W2 or W3 written out by hand and the partial fractions of E(s): e(t) is the
    sum of r_i e^{p_i t}, and t·|e| is integrated by the trapezoidal rule on a geometric grid
    of 4e6 points from 1e-6 of the fastest time constant to 60 of the slowest."""
    a0, a1, a2, k_oy, k_oc = obj
    k_nd, k_n, T_nd, k_dif = (gains[n] for n in ("k_nd", "k_n", "T_nd", "k_dif"))
    t0 = a0 ** (1.0 / 3.0)  # in the object's time unit, where the coefficients are near 1
    T_nd, k_dif = T_nd / t0, k_dif / t0
    k_p1, k_p2 = k_nd * k_oy * k_dif * k_oc, k_n * k_nd * k_oy * k_oc
    d2 = np.array([1.0, a1 / t0**2 + k_p1 * T_nd, a2 / t0 + k_p1 + k_p2 * T_nd, k_p2 - 1])
    num = k_p2 * np.array([T_nd, 1.0])
    T_u = gains.get("T_u")
    den = d2 if T_u is None else np.polyadd(np.polymul(d2, [T_u / t0, 0.0]), num)
    w0 = num[-1] / den[-1]
    e_num, e_den = np.polysub(w0 * den, num)[:-1], w0 * den
    p = np.roots(e_den)
    r = np.polyval(e_num, p) / np.polyval(np.polyder(e_den), p)
    rates = np.abs(p.real)
    t = np.r_[0.0, np.geomspace(1e-6 / rates.max(), 60.0 / rates.min(), 4_000_000)]
    e = np.zeros(len(t))
    for pi, ri in zip(p, r, strict=True):
        e += np.real(ri * np.exp(pi * t))
    return float(np.trapezoid(t * np.abs(e), t)) * t0**2


def unstable_object_time_moment(
    obj: tuple[float, float, float, float, float], gains: dict[str, float]
) -> float:
    """The integral of t·e(t) over t >= 0 for the unstable object's normalised set-point
    error (T_f = 0), in exact rational arithmetic: -E'(0) of E(s) = (1 - W(s)/W(0))/s, with
    W2 or W3 written out by hand from the floats given. Where e keeps one sign this is its
    ITAE; every ITAE is at least its magnitude."""
    from fractions import Fraction

    def mul(p: list[Fraction], q: list[Fraction]) -> list[Fraction]:
        out = [Fraction(0)] * (len(p) + len(q) - 1)
        for i, a in enumerate(p):
            for j, b in enumerate(q):
                out[i + j] += a * b
        return out

    def add(p: list[Fraction], q: list[Fraction]) -> list[Fraction]:
        n = max(len(p), len(q))
        p, q = [Fraction(0)] * (n - len(p)) + p, [Fraction(0)] * (n - len(q)) + q
        return [a + b for a, b in zip(p, q, strict=True)]

    a0, a1, a2, k_oy, k_oc = (Fraction(v) for v in obj)
    k_nd, k_n, T_nd, k_dif = (Fraction(gains[n]) for n in ("k_nd", "k_n", "T_nd", "k_dif"))
    k_p1, k_p2 = k_nd * k_oy * k_dif * k_oc, k_n * k_nd * k_oy * k_oc
    zero = [T_nd, Fraction(1)]
    d2 = add([a0, a1, a2, Fraction(-1)], mul(zero, [k_p1, k_p2]))
    num = [k_p2 * c for c in zero]  # (1/k_oc leaves W/W(0) alone)
    den = d2 if "T_u" not in gains else add(mul(d2, [Fraction(gains["T_u"]), Fraction(0)]), num)
    w0 = num[-1] / den[-1]
    e_num = add(den, [-c / w0 for c in num])  # den - num/W(0): E = that/(s·den)
    assert e_num[-1] == 0
    n0, n1, d0, d1 = e_num[-2], e_num[-3], den[-1], den[-2]
    return float(-(n1 * d0 - n0 * d1) / d0**2)
