"""The loop under a digital controller: the optimiser's exact formulas of the sampled loop.

The controller runs at the period T behind a zero-order hold. Its PID family is discretised
by backward differences (the integral I_k = I_(k-1) + ki·T·e_k, the filtered derivative
D_k = (Tf·D_(k-1) + kd·(e_k - e_(k-1)))/(Tf + T)):

    C(z) = kp + ki·T·z/(z - 1) + kd·(z - 1)/((Tf + T)·z - Tf).

The plant N(s)/D(s)·e^{-sL}, strictly proper, is sampled exactly: with L = l·T + θ
(0 <= θ < T) the held input v_k = u_k + d_k reaches it l whole periods late and, within a
period, switches θ after the sampling instant, so over one period

    x_(k+1) = Φ x_k + Γ0 v_(k-l) + Γ1 v_(k-l-1),
    Φ = e^{AT}, Γ0 = ∫_0^{T-θ} e^{As} ds B, Γ1 = e^{A(T-θ)} ∫_0^θ e^{As} ds B

(the delay z^-l exact; the fraction θ by the modified z-transform, exact too; both from
matrix exponentials, no Padé). The load d enters at the plant input, before its delay, and
the set point at the comparison: e_k = r_k - y(kT).

Everything follows from one state-space recurrence of the closed loop (the plant's states,
the register of the last held inputs, the controller's states): its poles are the roots of
the closed-loop characteristic polynomial (the eigenvalues of its matrix, better
conditioned than the polynomial's coefficients when T is small); the frequency quantities on
the unit circle z = e^{jωT}, 0 < ω <= π/T; the objective between the samples, from the exact
state at SUBSTEPS points a period.

The objective (IAE, ISE, ITAE) is the integral of the piecewise-linear interpolant ê of the
continuous error e(t) = r - y(t) through those points (exactly: |ê| split at its zero
crossings), over a horizon by which the slowest closed-loop pole has decayed to SETTLED.
Its difference from the exact integral of e(t) is O((T/SUBSTEPS)^2): the verification
measures it on four times as many points.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import minimize_scalar

from tuner.criteria import companion
from tuner.systems.loop import frequency as fr
from tuner.systems.loop.plant import Plant

__all__ = [
    "SUBSTEPS",
    "DigitalController",
    "SampledLoop",
    "SampledPlant",
    "interpolant_integral",
    "sampled_plant",
]

SUBSTEPS = 16  # points a period of the inter-sample output, for the objective
SETTLED = 1e-9  # the horizon: the slowest closed-loop pole decayed to this
MAX_PERIODS = 200_000  # the simulation's horizon, in periods, at most
WHOLE = 1e-9  # a delay within this many periods of a whole number is that number
GRID_PER_TURN = 32  # unit-circle points per turn of the loop's phase (one per period of delay)
LOG_POINTS = 400  # ... and log-spaced points below the Nyquist frequency
PEAK_RIVALS = 1.05  # grid maxima within this of the largest are refined too


@dataclass(frozen=True)
class DigitalController:
    """kp + ki·T·z/(z - 1) + kd·(z - 1)/((Tf + T)·z - Tf) (absent terms 0)."""

    kp: float
    ki: float
    kd: float
    Tf: float
    T: float

    @property
    def num(self) -> tuple[float, ...]:
        """The numerator in descending powers of z over ``den``."""
        num = np.array([self.kp])
        den = np.array([1.0])
        if self.ki:
            num, den = (
                np.polyadd(np.polymul(num, [1.0, -1.0]), [self.ki * self.T, 0.0]),
                np.polymul(den, [1.0, -1.0]),
            )
        if self.kd:
            lag = [self.Tf + self.T, -self.Tf]
            num = np.polyadd(np.polymul(num, lag), np.polymul(den, [self.kd, -self.kd]))
            den = np.polymul(den, lag)
        return tuple(float(c) for c in np.atleast_1d(num))

    @property
    def den(self) -> tuple[float, ...]:
        den = np.array([1.0])
        if self.ki:
            den = np.polymul(den, [1.0, -1.0])
        if self.kd:
            den = np.polymul(den, [self.Tf + self.T, -self.Tf])
        return tuple(float(c) for c in np.atleast_1d(den))

    def realisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(Ac, Bc, Cc, Dc) of the recurrences: the state I_(k-1) of the integral, and
        a·D_(k-1) - b·e_(k-1) of the derivative (a = Tf/(Tf + T), b = kd/(Tf + T))."""
        A, B, C = [], [], []
        D = self.kp
        if self.ki:
            A.append(1.0)
            B.append(self.ki * self.T)
            C.append(1.0)
            D += self.ki * self.T
        if self.kd:
            a, b = self.Tf / (self.Tf + self.T), self.kd / (self.Tf + self.T)
            A.append(a)
            B.append(b * (a - 1.0))
            C.append(1.0)
            D += b
        return np.diag(A), np.array(B), np.array(C), float(D)

    def response(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=complex)
        out = self.kp + 0j * z
        if self.ki:
            out = out + self.ki * self.T * z / (z - 1.0)
        if self.kd:
            out = out + self.kd * (z - 1.0) / ((self.Tf + self.T) * z - self.Tf)
        return np.asarray(out)


def _realisation(plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of N/D strictly proper: the controllable canonical form in the plant's
    time unit τ (coefficients O(1) there), read in seconds (A/τ, B/τ)."""
    tau = plant.time_unit
    num = np.array(plant.num) * tau ** -np.arange(len(plant.num) - 1, -1, -1.0)
    den = np.array(plant.den) * tau ** -np.arange(len(plant.den) - 1, -1, -1.0)
    A, C = companion(list(num / den[0]), list(den / den[0]))
    n = len(C)
    B = np.zeros(n)
    B[-1] = 1.0
    return np.array(A, dtype=float) / tau, B / tau, np.array(C, dtype=float)


def _hold(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{At}, ∫_0^t e^{As} ds B)."""
    n = len(B)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A * t, B * t
    E = expm(M)
    return E[:n, :n], E[:n, n]


@dataclass(frozen=True)
class SampledPlant:
    """The plant under the hold at period T: x_(k+1) = Φ x_k + Γ0 v_(k-l) + Γ1 v_(k-l-1),
    y_k = C x_k; and at the fraction j/SUBSTEPS of a period
    x(kT + jT/SUBSTEPS) = E_j x_k + G0_j v_(k-l) + G1_j v_(k-l-1)."""

    T: float
    l: int
    theta: float  # the delay's fraction of a period, s (0 <= theta < T)
    C: np.ndarray
    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    E: np.ndarray  # (SUBSTEPS, n, n)
    G0: np.ndarray  # (SUBSTEPS, n)
    G1: np.ndarray
    time_unit: float
    integrators: int

    @property
    def taps(self) -> int:
        """The held inputs the plant's next state needs beyond v_k: l, or l + 1 with a
        fraction."""
        return self.l + (1 if self.theta > 0 else 0)

    def response(self, z: np.ndarray) -> np.ndarray:
        """G(z) = C (zI - Φ)^{-1} (Γ0 z^-l + Γ1 z^-(l+1)), solved at each z."""
        z = np.asarray(z, dtype=complex)
        n = len(self.C)
        M = z[:, None, None] * np.eye(n)[None] - self.Phi[None]
        rhs = np.stack([self.Gamma0, self.Gamma1], axis=1).astype(complex)
        X = np.linalg.solve(M, np.broadcast_to(rhs, (len(z), n, 2)))
        y = X.transpose(0, 2, 1) @ self.C
        return np.asarray(z ** (-self.l) * (y[:, 0] + y[:, 1] / z))


@functools.lru_cache(maxsize=64)
def sampled_plant(plant: Plant, T: float) -> SampledPlant:
    """The plant sampled exactly at period T (see the module's docstring)."""
    A, B, C = _realisation(plant)
    periods = plant.delay / T
    l = math.floor(periods + WHOLE)
    theta = plant.delay - l * T
    if theta <= WHOLE * T:
        theta = 0.0
    Phi, Gamma_T = _hold(A, B, T)
    if theta:
        Gamma0 = _hold(A, B, T - theta)[1]
        E_rest, _ = _hold(A, B, T - theta)
        Gamma1 = E_rest @ _hold(A, B, theta)[1]
    else:
        Gamma0, Gamma1 = Gamma_T, np.zeros_like(Gamma_T)
    n = len(B)
    E = np.empty((SUBSTEPS, n, n))
    G0, G1 = np.zeros((SUBSTEPS, n)), np.zeros((SUBSTEPS, n))
    Gamma_theta = _hold(A, B, theta)[1] if theta else np.zeros(n)
    for j in range(SUBSTEPS):
        t = T * j / SUBSTEPS
        E[j], Gamma_t = _hold(A, B, t)
        if t <= theta:
            G1[j] = Gamma_t
        else:
            E_after, G0[j] = _hold(A, B, t - theta)
            G1[j] = E_after @ Gamma_theta
    return SampledPlant(
        T,
        l,
        theta,
        C,
        Phi,
        Gamma0,
        Gamma1,
        E,
        G0,
        G1,
        plant.time_unit,
        plant.integrators,
    )


def interpolant_integral(t: np.ndarray, e: np.ndarray, name: str) -> float:
    """∫ f(ê) dt of the piecewise-linear interpolant ê of the samples e at the times t:
    |ê| (IAE), ê² (ISE), t·|ê| (ITAE), each exact for the interpolant (|ê| split at its
    zero crossings: the trapezoid rule, corrected on the few intervals where e changes
    sign)."""
    a, b = e[:-1], e[1:]
    t0, h = t[:-1], np.diff(t)
    if name == "ise":
        return float(np.sum(h * (a * a + a * b + b * b)) / 3.0)
    if name not in ("iae", "itae"):
        raise ValueError(f"unknown objective {name!r}")
    weight = name == "itae"
    abs_e = np.abs(e)
    if weight:  # ∫ (t0 + s)|a + (b - a)s/h| ds over [0, h] where the sign holds
        whole = h * (t0 * (abs_e[:-1] + abs_e[1:]) / 2.0 + h * (abs_e[:-1] + 2.0 * abs_e[1:]) / 6.0)
    else:
        whole = h * (abs_e[:-1] + abs_e[1:]) / 2.0
    total = float(np.sum(whole))
    cross = np.flatnonzero(a * b < 0)
    if len(cross):
        ca_, cb_ = np.abs(a[cross]), np.abs(b[cross])
        hc, tc = h[cross], t0[cross]
        c = ca_ / (ca_ + cb_)  # the crossing's fraction of the interval
        if weight:
            first, second = c * hc, (1.0 - c) * hc
            split = ca_ * first * (tc / 2.0 + first / 6.0) + cb_ * second * (
                (tc + first) / 2.0 + second / 3.0
            )
        else:
            split = hc * (ca_**2 + cb_**2) / (2.0 * (ca_ + cb_))
        total += float(np.sum(split - whole[cross]))
    return total


@dataclass(frozen=True)
class Step:
    """A step response between the samples: t (SUBSTEPS points a period), y(t), e(t) and
    the held input u (its value over each point's period)."""

    t: np.ndarray
    y: np.ndarray
    e: np.ndarray
    u: np.ndarray


class SampledLoop:
    """The closed loop of a sampled plant and a digital controller, as one recurrence
    ξ_(k+1) = F ξ_k + g·w of the state ξ = (x, v_(k-1) ... v_(k-taps), controller) for a
    step w of the set point or the load."""

    def __init__(self, plant: SampledPlant, c: DigitalController) -> None:
        self.plant, self.c = plant, c
        Ac, Bc, Cc, Dc = c.realisation()
        n, m, q = len(plant.C), plant.taps, len(Bc)
        self.n, self.m, self.q = n, m, q
        size = n + m + q
        # v_k = Cc q_k + Dc (r - C x_k) + d as a row over ξ (and its input coefficients)
        v_row = np.zeros(size)
        v_row[:n] = -Dc * plant.C
        v_row[n + m :] = Cc
        self.v_row = v_row
        self.v_input = {"setpoint": Dc, "load": 1.0}

        def tap(i: int) -> tuple[np.ndarray, dict[str, float]]:
            """v_(k-i) as (row over ξ, input coefficients)."""
            if i == 0:
                return v_row, self.v_input
            row = np.zeros(size)
            row[n + i - 1] = 1.0
            return row, {"setpoint": 0.0, "load": 0.0}

        self.tap0, self.tap1 = tap(plant.l), tap(plant.l + 1) if plant.theta else None
        F = np.zeros((size, size))
        g = {"setpoint": np.zeros(size), "load": np.zeros(size)}
        F[:n, :n] = plant.Phi
        F[:n] += np.outer(plant.Gamma0, self.tap0[0])
        for k in g:
            g[k][:n] += plant.Gamma0 * self.tap0[1][k]
        if self.tap1 is not None:
            F[:n] += np.outer(plant.Gamma1, self.tap1[0])
        if m:
            F[n] = v_row
            for k in g:
                g[k][n] = self.v_input[k]
            for i in range(1, m):
                F[n + i, n + i - 1] = 1.0
        F[n + m :, :n] = -np.outer(Bc, plant.C)
        F[n + m :, n + m :] = Ac
        g["setpoint"][n + m :] = Bc
        self.F, self.g = F, g

    @functools.cached_property
    def poles(self) -> np.ndarray:
        """The closed-loop poles, largest modulus first."""
        p = np.linalg.eigvals(self.F) if len(self.F) else np.zeros(0, dtype=complex)
        return p[np.argsort(-np.abs(p))]

    @property
    def radius(self) -> float:
        return float(np.max(np.abs(self.poles), initial=0.0))

    @property
    def degree(self) -> float:
        """The stability degree -ln(max|z|)/T: every pole inside the circle of radius
        e^{-ηT} exactly when this exceeds η."""
        r = self.radius
        return math.inf if r == 0 else -math.log(r) / self.plant.T

    # --- frequency --------------------------------------------------------------------

    def frequency(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """L, S, T and C·S at z = e^{jωT}."""
        z = np.exp(1j * np.asarray(w, dtype=float) * self.plant.T)
        C = self.c.response(z)
        L = C * self.plant.response(z)
        S = 1.0 / (1.0 + L)
        return {"L": L, "S": S, "T": L * S, "CS": C * S}

    def grid(self) -> np.ndarray:
        """Frequencies in (0, π/T]: log-spaced from 1e-3/τ, evenly spaced with GRID_PER_TURN
        points per turn of the phase (a delay of l periods winds it l times), and 1e-9/τ."""
        T, p = self.plant.T, self.plant
        nyquist = math.pi / T
        lo = min(1e-3 / p.time_unit, 1e-3 * nyquist)
        turns = p.l + 1 + self.n + self.q
        even = np.linspace(0.0, nyquist, GRID_PER_TURN * turns + 1)[1:]
        # and ω -> 0 (as 1e-9/τ): a magnitude that falls from its value there peaks there
        log = np.logspace(math.log10(lo), math.log10(nyquist), LOG_POINTS)
        return np.unique(np.r_[self._dc(), log, even])

    def magnitude(self, kind: str) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
        """|kind| as a function of ω (Md: |T|/|T(1)|), with that scale."""
        dc = 1.0
        if kind == "Md":
            dc = abs(complex(self.frequency(np.array([self._dc()]))["T"][0]))
        key = "T" if kind == "Md" else kind

        def f(w: np.ndarray) -> np.ndarray:
            return np.asarray(np.abs(self.frequency(w)[key]) / dc)

        return dc, f

    def _dc(self) -> float:
        return 1e-9 / self.plant.time_unit

    def peaks(self, kind: str, ratio: float = 1.0) -> list[tuple[float, float]]:
        """The largest |S|, |T|, |C·S| or |T|/|T(1)| on the unit circle, (value, ω), from the
        dense grid refined by Brent's method between the neighbours of each grid maximum;
        the largest first, those within ``ratio`` of it."""
        _, f = self.magnitude(kind)
        w = self.grid()
        mag = f(w)
        padded = np.r_[-np.inf, mag, -np.inf]
        at = np.flatnonzero((mag >= padded[:-2]) & (mag >= padded[2:]))
        at = at[mag[at] * max(ratio, PEAK_RIVALS) >= mag.max()]
        out = []
        for i in at[np.argsort(-mag[at])[:8]]:
            best, where = float(mag[i]), float(w[i])
            lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
            if hi > lo:
                res = minimize_scalar(
                    lambda x: -float(f(np.array([x]))[0]),
                    bounds=(lo, hi),
                    method="bounded",
                    options={"xatol": 1e-13 * hi},
                )
                if -float(res.fun) > best:
                    best, where = -float(res.fun), float(res.x)
            out.append((best, where))
        largest = max(v for v, _ in out)
        return sorted(((v, x) for v, x in out if v * ratio >= largest), reverse=True)

    def local_peak(self, kind: str, w: float, window: float) -> tuple[float, float]:
        """The largest magnitude of one kind within ``window`` (a ratio) of ω = w, below
        the Nyquist frequency: a peak followed as the gains move."""
        _, f = self.magnitude(kind)
        nyquist = math.pi / self.plant.T
        lo, hi = w / window, min(w * window, nyquist)
        res = minimize_scalar(
            lambda x: -float(f(np.array([x]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-13 * hi},
        )
        ends = f(np.array([lo, hi]))
        candidates = [(-float(res.fun), float(res.x)), (float(ends[0]), lo), (float(ends[1]), hi)]
        return max(candidates)

    def margins(self) -> fr.Margins:
        """The gain and phase margins on the unit circle."""
        return fr.margins_of(lambda w: self.frequency(w)["L"], self.grid())

    # --- time ---------------------------------------------------------------------------

    def horizon(self, given: float | None = None) -> float:
        """The objective's horizon, s: the given one, or until the slowest pole has decayed
        to SETTLED after the delay and two time units."""
        if given is not None:
            return given
        T = self.plant.T
        decay = math.log(1.0 / SETTLED) / max(self.degree, 1e-3 / self.plant.time_unit)
        return (self.plant.l + 1) * T + decay + 2.0 * self.plant.time_unit

    def step(self, input: str, horizon: float) -> Step:
        """The response to a unit step of the set point or the load (r = 0) at t = 0."""
        T = self.plant.T
        N = min(max(math.ceil(horizon / T * (1 - 1e-12)), 2), MAX_PERIODS)
        size = len(self.F)
        g = self.g[input]
        # ξ_k = (I - F^k) ξ_∞ for ξ_0 = 0, ξ_∞ = (I - F)^{-1} g (the loop is stable)
        xi_inf = np.linalg.solve(np.eye(size) - self.F, g)
        Xi = (xi_inf[:, None] - _powers_applied(self.F, xi_inf, N)).T  # (N, size)
        p, n = self.plant, self.n
        v = Xi @ self.v_row + self.v_input[input]
        # x(kT + jT/S) = E_j x_k + G0_j v_(k-l) + G1_j v_(k-l-1)
        y = np.einsum("c,jcd,kd->kj", p.C, p.E, Xi[:, :n])
        row0, in0 = self.tap0
        y += np.outer(Xi @ row0 + in0[input], p.G0 @ p.C)
        if self.tap1 is not None:
            row1, in1 = self.tap1
            y += np.outer(Xi @ row1 + in1[input], p.G1 @ p.C)
        t = (T * (np.arange(N)[:, None] + np.arange(SUBSTEPS)[None, :] / SUBSTEPS)).ravel()
        y = y.ravel()
        r = 1.0 if input == "setpoint" else 0.0
        u = np.repeat(v - (1.0 if input == "load" else 0.0), SUBSTEPS)
        return Step(t, y, r - y, u)

    def objective(self, name: str, input: str, horizon: float) -> float:
        s = self.step(input, horizon)
        return interpolant_integral(s.t, s.e, name)


def _powers_applied(F: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    """Columns F^k x0, k = 0 .. n-1, in blocks: about 2·sqrt(n) matrix products."""
    block = max(1, math.isqrt(max(n - 1, 0)) + 1)
    head = [x0]
    for _ in range(block - 1):
        head.append(F @ head[-1])
    columns = [np.column_stack(head)]
    jump = np.linalg.matrix_power(F, block)
    total = block
    while total < n:
        columns.append(jump @ columns[-1])
        total += block
    return np.hstack(columns)[:, :n]
