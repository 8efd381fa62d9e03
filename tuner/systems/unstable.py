"""Seed 001: two- and three-loop control of an unstable third-order object.

Work in progress (issue 3): the closed loops and the article's closed-form synthesis; the
optimiser and the API come next. Not yet part of the public request models.

Object W_oy = k_oy / (a0*p^3 + a1*p^2 + a2*p - 1) with position sensor k_oc. Inner loop: PD
regulator k_nd*(T_nd*p + 1) with the derivative feedback k_dif*p of the measured position;
outer loop: P regulator k_n on x_set - k_oc*x; the third loop puts the integral regulator
1/(T_u*p) on x_set - k_oc*x in front of the two-loop system. With
k_p1 = k_nd*k_oy*k_dif*k_oc and k_p2 = k_n*k_nd*k_oy*k_oc:

    W2 = x/x_set = k_p2*(T_nd*p + 1) / (k_oc*D2),
    D2 = a0*p^3 + (a1 + k_p1*T_nd)*p^2 + (a2 + k_p1 + k_p2*T_nd)*p + (k_p2 - 1)      (eq. 2)
    W3 = (T_nd*p + 1) / (k_oc*D3),   D3 = D2*T_u*p/k_p2 + T_nd*p + 1

(D3 is the article's fourth-order denominator, written as that product.)
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy import signal
from scipy.optimize import minimize

from tuner.criteria import (
    bounds_stable_set,
    h2_squared,
    lienard_chipart,
    max_real_part,
    peak_gain,
    poly_add,
    poly_mul,
    poly_shift,
)
from tuner.solver import NlpSpec, exchange, peak_rows, resonances

__all__ = [
    "Design",
    "Loop",
    "Object",
    "PaperDesign",
    "UnstableFormulation",
    "closed_loop",
    "evaluate",
    "ise",
    "itae",
    "loop_of",
    "optimise",
    "paper_design",
    "refine_itae",
    "step_error",
    "t_u_boundary",
]

GAINS_TWO_LOOP = ("k_nd", "k_n", "T_nd", "k_dif")
GAINS_THREE_LOOP = (*GAINS_TWO_LOOP, "T_u")


@dataclass(frozen=True)
class Object:
    """The unstable object and its sensor (floats, or CasADi symbols inside the NLP)."""

    a0: Any
    a1: Any
    a2: Any
    k_oy: Any
    k_oc: Any

    @property
    def time_scale(self) -> float:
        """a0^(1/3): the object's own time unit (3.7 ms for the magnetic bearing)."""
        return float(self.a0 ** (1.0 / 3.0))

    def in_time_scale(self) -> Object:
        """The same object with time in units of time_scale (a0 becomes 1)."""
        t0 = self.time_scale
        return Object(1.0, self.a1 / t0**2, self.a2 / t0, self.k_oy, self.k_oc)


@dataclass(frozen=True)
class Loop:
    """Polynomials in descending powers of p (generic coefficients)."""

    den: list[Any]  # characteristic polynomial, D2 or D3
    num: list[Any]  # x/x_set = num/den
    control_num: list[Any]  # u/x_set = control_num/den (u: the PD regulator's output)


def closed_loop(
    obj: Object, k_nd: Any, k_n: Any, T_nd: Any, k_dif: Any, T_u: Any | None = None
) -> Loop:
    """W2 (T_u None) or W3, and the regulator output, from the article's eqs 2 and W3."""
    k_p1 = k_nd * obj.k_oy * k_dif * obj.k_oc
    k_p2 = k_n * k_nd * obj.k_oy * obj.k_oc
    d2 = [obj.a0, obj.a1 + k_p1 * T_nd, obj.a2 + k_p1 + k_p2 * T_nd, k_p2 - 1.0]
    zero = [T_nd, 1.0]
    plant = [obj.a0, obj.a1, obj.a2, -1.0]
    num = [k_p2 * c / obj.k_oc for c in zero]
    # W3 = (T_nd p + 1)/(k_oc D3), with numerator and denominator multiplied by k_p2
    den = d2 if T_u is None else poly_add(poly_mul(d2, [T_u, 0.0]), [k_p2 * c for c in zero])
    # u = x * plant / k_oy
    control_num = poly_mul(num, [c / obj.k_oy for c in plant])
    return Loop(den=den, num=num, control_num=control_num)


def loop_of(obj: Object, gains: dict[str, float]) -> Loop:
    """The closed loop of a design given by name (T_u present: three loops)."""
    return closed_loop(
        obj, gains["k_nd"], gains["k_n"], gains["T_nd"], gains["k_dif"], gains.get("T_u")
    )


def ise(loop: Loop) -> Any:
    """ISE of the normalised step error e(t) = 1 - x(t)/x(inf), exactly (generic).

    E(s) = (W(0)*D(s) - N(s)) / (W(0)*s*D(s)); the numerator vanishes at s = 0, so dropping
    its constant term divides it by s.
    """
    w0 = loop.num[-1] / loop.den[-1]
    error_num = poly_add([w0 * c for c in loop.den], [-c for c in loop.num])[:-1]
    return h2_squared(error_num, [w0 * c for c in loop.den])


def step_error(loop: Loop, points: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, e) of the normalised step error e = 1 - x/x(inf), from the exact step response
    (the state transition over each sample is exact) until the slowest pole has decayed."""
    num = np.asarray(loop.num, dtype=float)
    den = np.asarray(loop.den, dtype=float)
    poles = np.roots(den)
    t = np.linspace(0.0, 25.0 / float(-np.max(poles.real)), points + 1)
    _, y = signal.step((num, den), T=t)
    return t, 1.0 - np.asarray(y) * den[-1] / num[-1]


def itae(loop: Loop, points: int = 20_000) -> float:
    """ITAE, the integral of t*|e(t)| of the normalised step error (trapezoidal rule)."""
    t, e = step_error(loop, points)
    return float(np.trapezoid(t * np.abs(e), t))


def t_u_boundary(obj: Object, k_nd: float, k_n: float, T_nd: float, k_dif: float) -> float:
    """T_u.gr of eqs 11-12: the smallest stable T_u of the three-loop system (eq. 10)."""
    k_p1 = k_nd * obj.k_oy * k_dif * obj.k_oc
    k_p2 = k_n * k_nd * obj.k_oy * obj.k_oc
    A = obj.a1 + k_p1 * T_nd
    B = obj.a2 + k_p1 + k_p2 * T_nd
    a = (k_p2 - 1) * (A * B - obj.a0 * (k_p2 - 1))
    b = k_p2 * T_nd * A * B - 2 * obj.a0 * k_p2 * (k_p2 - 1) * T_nd - k_p2 * A**2
    c = -obj.a0 * k_p2**2 * T_nd**2
    return float((-b + math.sqrt(b * b - 4 * a * c)) / (2 * a))


@dataclass(frozen=True)
class PaperDesign:
    """The article's closed-form design and the exact values it is checked against."""

    k_nd: float
    k_n: float
    T_nd: float
    k_dif: float
    T_u: float | None
    xi: float  # the damping that eq. 9 was solved for
    xi_eq8: float  # eq. 8 evaluated at the design (equals xi: a consistency check)
    k_nd_min: float  # the article's boundary formula
    k_n_min: float
    T_u_gr: float | None


def paper_design(
    obj: Object, k: float, xi: float = 0.75, loops: int = 2, t_u_factor: float = 4.0
) -> PaperDesign:
    """The article's synthesis with k_nd = k_n = k.

    T_nd: eq. 7 at the smallest relative pole error, Delta = 0. There the cubic reads
    T^3 + a2*T^2 - a1*T + a0 = 0, whose roots are -1/p_i for the object's poles p_i: the PD
    zero cancels a stable pole of the object exactly. Of the positive roots the smallest (the
    fastest stable pole) is taken, as in the magnetic-bearing example of the digest.
    """
    roots = np.roots([1.0, obj.a2, -obj.a1, obj.a0])
    # a double pole (equal mechanical and electrical poles) splits into a pair ~sqrt(eps) apart
    positive = sorted(float(r.real) for r in roots if abs(r.imag) < 1e-6 * abs(r) and r.real > 0)
    if not positive:
        raise ValueError("the object has no stable real pole for the PD zero to cancel (eq. 7)")
    T_nd = positive[0]
    ko = obj.k_oy * obj.k_oc
    k_dif = (
        2 * xi * math.sqrt(obj.a0 / (ko * T_nd))
        - obj.a1 / (k * ko * T_nd)
        + obj.a0 / (k * ko * T_nd**2)
    )
    k_p1 = k * obj.k_oy * k_dif * obj.k_oc
    k_p2 = k * k * ko
    xi_eq8 = (obj.a1 + k_p1 * T_nd - obj.a0 / T_nd) / (2 * math.sqrt(obj.a0 * (k_p2 - 1) * T_nd))
    s = obj.a1 + (obj.a2 + T_nd) * T_nd
    c = obj.k_oy * k_dif * obj.k_oc
    k_nd_min = (-s + math.sqrt(s * s - 4 * obj.a1 * (obj.a2 + T_nd) * T_nd)) / (2 * c * T_nd)
    T_u_gr = t_u_boundary(obj, k, k, T_nd, k_dif) if loops == 3 else None
    return PaperDesign(
        k_nd=k,
        k_n=k,
        T_nd=T_nd,
        k_dif=k_dif,
        T_u=t_u_factor * T_u_gr if T_u_gr is not None else None,
        xi=xi,
        xi_eq8=xi_eq8,
        k_nd_min=k_nd_min,
        k_n_min=1.0 / (k * ko),
        T_u_gr=T_u_gr,
    )


# --- the optimisation problem (work in progress) ---------------------------------------------

MARGIN = 1e-5  # extra stability degree in the NLP, in units of 1/time_scale
EXCHANGE_TOL = 1e-7
TINY = 1e-30


class UnstableFormulation:
    """min log ISE over x = log(k_nd, k_n, T_nd, k_dif[, T_u]) in the object's time scale,
    with every pole left of -eta and |W(jw)|/|W(0)| <= M_d (fixed and tracked frequencies)."""

    def __init__(
        self,
        obj: Object,
        loops: int,
        eta: float,
        M_d: float,
        lo: dict[str, float],
        hi: dict[str, float],
    ) -> None:
        self.obj, self.loops, self.M_d = obj, loops, M_d
        self.t0 = obj.time_scale
        self.scaled = obj.in_time_scale()
        self.eta = eta * self.t0 + MARGIN
        self.names = GAINS_THREE_LOOP if loops == 3 else GAINS_TWO_LOOP
        self.lo = np.array([self._to_scaled(n, lo[n]) for n in self.names])
        self.hi = np.array([self._to_scaled(n, hi[n]) for n in self.names])

    def _to_scaled(self, name: str, value: float) -> float:
        """T_nd, T_u and k_dif (a gain on a derivative) carry time: divide by time_scale."""
        return value / self.t0 if name in ("T_nd", "T_u", "k_dif") else value

    @property
    def n_base(self) -> int:
        return len(self.names)

    def gains(self, x: np.ndarray) -> dict[str, float]:
        """Physical gains of an NLP point."""
        return {
            n: float(math.exp(v)) * (self.t0 if n in ("T_nd", "T_u", "k_dif") else 1.0)
            for n, v in zip(self.names, x[: self.n_base], strict=True)
        }

    def initial_x(self, gains: dict[str, float]) -> np.ndarray:
        scaled = np.array([self._to_scaled(n, gains[n]) for n in self.names])
        return np.asarray(np.log(np.maximum(np.clip(scaled, self.lo, self.hi), TINY)))

    def _loop(self, values: Any, obj: Object) -> Loop:
        T_u = values[4] if self.loops == 3 else None
        return closed_loop(obj, values[0], values[1], values[2], values[3], T_u)

    def key(self, sizes: tuple[int, ...]) -> Hashable:
        return ("unstable_object", self.loops, sizes)

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        n_m, _, n_t = sizes
        x = ca.SX.sym("x", self.n_base + n_t)
        a1, a2, k_oy, k_oc, eta, log_md2 = (
            ca.SX.sym(n) for n in ("a1", "a2", "k_oy", "k_oc", "eta", "log_md2")
        )
        w_m = ca.SX.sym("w_m", n_m)
        p = ca.vertcat(a1, a2, k_oy, k_oc, eta, log_md2, w_m)
        loop = self._loop(
            [ca.exp(x[i]) for i in range(self.n_base)], Object(1.0, a1, a2, k_oy, k_oc)
        )
        rows = [
            (c, 0.0, ca.inf)
            for c in lienard_chipart(poly_shift(loop.den, eta))
            if ca.depends_on(c, x)
        ]
        w0 = loop.num[-1] / loop.den[-1]
        z = [x[self.n_base + j] for j in range(n_t)]
        rows += peak_rows(loop.num, loop.den, log_md2 + ca.log(w0**2), w_m, z)
        g, lbg, ubg = zip(*rows, strict=True)
        return NlpSpec(x, p, ca.log(ise(loop)), ca.vertcat(*g), np.array(lbg), np.array(ubg))

    def params(self, sets: tuple[list[float], ...]) -> np.ndarray:
        o = self.scaled
        head = [o.a1, o.a2, o.k_oy, o.k_oc, self.eta, 2.0 * math.log(self.M_d)]
        return np.array(head + list(sets[0]), dtype=float)

    def x_bounds(self, n_t: int) -> tuple[np.ndarray, np.ndarray]:
        grid = self.m_grid()
        lo = np.log(np.maximum(self.lo, TINY))
        hi = np.log(np.maximum(self.hi, TINY))
        return (np.append(lo, [math.log(grid[0])] * n_t), np.append(hi, [math.log(grid[-1])] * n_t))

    def m_grid(self) -> list[float]:
        return [float(w) for w in np.logspace(-3, 3, 37)]

    def _numeric_loop(self, x: np.ndarray) -> Loop:
        return self._loop([math.exp(v) for v in x[: self.n_base]], self.scaled)

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        return (self.m_grid(), [], self.tracked(x0))

    def tracked(self, x: np.ndarray) -> list[float]:
        loop = self._numeric_loop(x)
        grid = self.m_grid()
        w0 = abs(loop.num[-1] / loop.den[-1])
        return resonances(loop.num, loop.den, self.M_d * w0, (grid[0], grid[-1]))

    def worst(self, x: np.ndarray) -> tuple[float | None, ...]:
        loop = self._numeric_loop(x)
        w0 = abs(loop.num[-1] / loop.den[-1])
        m, w = peak_gain(loop.num, loop.den)
        return (w if m > self.M_d * w0 * (1 + EXCHANGE_TOL) and math.isfinite(w) else None, None)


@dataclass(frozen=True)
class Design:
    """A design with its exact values: ISE (s), M and the stability degree (1/s)."""

    gains: dict[str, float]
    ise: float
    M: float
    stability_degree: float
    converged: bool = False  # the end point of a converged local solve
    itae: float = math.nan  # computed on request (it needs a simulation)


def evaluate(obj: Object, gains: dict[str, float], with_itae: bool = False) -> Design:
    """Exact ISE, M and stability degree of a design (from the closed-loop formulas), and
    its ITAE when asked."""
    loop = loop_of(obj, gains)
    degree = -max_real_part(np.asarray(loop.den, dtype=float))
    if degree <= 0:
        return Design(dict(gains), math.inf, math.inf, degree, itae=math.inf)
    w0 = abs(loop.num[-1] / loop.den[-1])
    M = peak_gain(loop.num, loop.den)[0] / w0
    value = itae(loop) if with_itae else math.nan
    return Design(dict(gains), float(ise(loop)), M, degree, itae=value)


def optimise(
    obj: Object,
    loops: int,
    lo: dict[str, float],
    hi: dict[str, float],
    M_d: float,
    eta: float,
    starts: list[dict[str, float]],
    deadline: float,
) -> tuple[Design | None, ExchangeTotals]:
    """The least-ISE design that meets every constraint (or None), and the solver's totals.

    The starts inside the bounds count as candidates too, so the result is never worse than
    the best of them (the article's design, when it is a start); ``converged`` says whether
    the returned design is the end of a converged local solve.
    """
    form = UnstableFormulation(obj, loops, eta, M_d, lo, hi)
    best = None

    def consider(design: Design, converged: bool) -> None:
        nonlocal best
        inside = all(lo[n] <= v <= hi[n] for n, v in design.gains.items())
        meets = design.stability_degree > eta and design.M <= M_d * (1 + 1e-6)
        if inside and meets and (best is None or design.ise < best.ise):
            best = replace(design, converged=converged)

    ends: list[float] = []  # the ISE where each converged solve ended
    rounds = iterations = 0
    for start in starts:
        consider(evaluate(obj, start), converged=False)
        out = exchange(form, form.initial_x(start), deadline)
        rounds, iterations = rounds + out.rounds, iterations + out.iterations
        end = evaluate(obj, form.gains(out.x))
        consider(end, converged=out.converged)
        if out.converged:
            ends.append(end.ise)
    agreed = sum(best is not None and abs(e - best.ise) <= 1e-5 * best.ise for e in ends)
    return best, ExchangeTotals(len(ends), agreed, rounds, iterations)


@dataclass(frozen=True)
class ExchangeTotals:
    converged: int  # starts whose solves and exchange converged
    agreed: int  # of those, the ones that ended at the returned ISE (1e-5)
    rounds: int
    iterations: int


# --- the stability region in the (k_nd, k_n) plane ---------------------------------------------


def region_curves(
    obj: Object,
    T_nd: float,
    k_dif: float,
    k_nd_range: tuple[float, float],
    k_n_range: tuple[float, float],
    points: int,
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The boundary of the stable set of the two-loop system for fixed T_nd and k_dif (eq. 3).

    With k_p1 = k_nd*k_oy*k_dif*k_oc and k_p2 = k_n*k_nd*k_oy*k_oc, the boundaries are
    k_p2 = 1 (a pole at the origin), the Hurwitz determinant A*B - a0*(k_p2 - 1) = 0 (a pair
    on the imaginary axis; linear in k_p2 for given k_nd) and B = 0, with A = a1 + k_p1*T_nd,
    B = a2 + k_p1 + k_p2*T_nd. Each is solved exactly for k_n along k_nd; only the points
    where no other pole lies in the right half-plane bound the region and are returned.
    """
    ko = obj.k_oy * obj.k_oc
    k_nd = np.geomspace(k_nd_range[0], k_nd_range[1], 8 * points)
    k_p1 = k_nd * obj.k_oy * k_dif * obj.k_oc
    A = obj.a1 + k_p1 * T_nd
    with np.errstate(divide="ignore", invalid="ignore"):
        candidates = {
            "k_p2 = 1": np.ones_like(k_nd),
            "hurwitz determinant": (A * (obj.a2 + k_p1) + obj.a0) / (obj.a0 - A * T_nd),
            "coefficient of p": -(obj.a2 + k_p1) / T_nd,
        }
    curves = []
    for kind, k_p2 in candidates.items():
        k_n = k_p2 / (k_nd * ko)
        keep = np.isfinite(k_n) & (k_n >= k_n_range[0]) & (k_n <= k_n_range[1])
        keep &= np.array(
            [
                ok and bounds_stable_set(closed_loop(obj, a, b, T_nd, k_dif).den)
                for ok, a, b in zip(keep, k_nd, k_n, strict=True)
            ]
        )
        if keep.sum() >= 2:
            curves.append((kind, k_nd[keep], k_n[keep]))
    return curves


def refine_itae(
    obj: Object,
    lo: dict[str, float],
    hi: dict[str, float],
    M_d: float,
    eta: float,
    start: Design,
    deadline: float,
) -> Design:
    """The ITAE optimum near a feasible start (the ISE optimum, say).

    ITAE has no Lyapunov form and |e| is not smooth, so a derivative-free search
    (Nelder-Mead in the logarithms of the gains) minimises the ITAE of the exact step
    response; points outside the constraints count as +inf. ``converged`` says whether it
    stopped by its tolerance rather than its budget.
    """
    names = list(start.gains)
    log_lo = [math.log(max(lo[n], 1e-300)) for n in names]
    log_hi = [math.log(hi[n]) for n in names]

    def cost(z: np.ndarray) -> float:
        if time.monotonic() >= deadline:
            return math.inf
        gains = {n: math.exp(v) for n, v in zip(names, np.clip(z, log_lo, log_hi), strict=True)}
        d = evaluate(obj, gains)
        if not (d.stability_degree > eta and d.M <= M_d * (1 + 1e-6)):
            return math.inf
        return itae(loop_of(obj, gains), points=2_000)

    z0 = np.log([start.gains[n] for n in names])
    res = minimize(
        cost, z0, method="Nelder-Mead", options={"maxfev": 400, "xatol": 1e-6, "fatol": 0.0}
    )
    best = {n: math.exp(v) for n, v in zip(names, np.clip(res.x, log_lo, log_hi), strict=True)}
    if not math.isfinite(float(res.fun)) or float(res.fun) > cost(z0):
        best = dict(start.gains)
    return replace(evaluate(obj, best, with_itae=True), converged=bool(res.success))
