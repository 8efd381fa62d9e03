"""Seed 001: two- and three-loop control of an unstable third-order object.

The closed loops and their exact values: ISE, ITAE, the peak of u, M and the stability
degree of a design.

Object W_oy = k_oy / (a0*p^3 + a1*p^2 + a2*p - 1) with position sensor k_oc. Inner loop: PD
regulator k_nd*(T_nd*p + 1) with the derivative feedback k_dif*p of the measured position;
outer loop: P regulator k_n on x_set - k_oc*x; the third loop puts the integral regulator
1/(T_u*p) on x_set - k_oc*x in front of the two-loop system. With
k_p1 = k_nd*k_oy*k_dif*k_oc and k_p2 = k_n*k_nd*k_oy*k_oc:

    W2 = x/x_set = k_p2*(T_nd*p + 1) / (k_oc*D2),
    D2 = a0*p^3 + (a1 + k_p1*T_nd)*p^2 + (a2 + k_p1 + k_p2*T_nd)*p + (k_p2 - 1)      (eq. 2)
    W3 = (T_nd*p + 1) / (k_oc*D3),   D3 = D2*T_u*p/k_p2 + T_nd*p + 1

(D3 is the article's fourth-order denominator, written as that product.) A derivative
filter T_f > 0 (not in the article) makes the PD regulator k_nd*(T_nd*p + 1)/(T_f*p + 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tuner import timedomain as td
from tuner.criteria import (
    h2_squared,
    max_real_part,
    peak_gain,
    poly_add,
    poly_mul,
)
from tuner.systems.unstable.models import UnstableObjectSystem

GAINS_TWO_LOOP = ("k_nd", "k_n", "T_nd", "k_dif")


GAINS_THREE_LOOP = (*GAINS_TWO_LOOP, "T_u")


TIMED_GAINS = ("T_nd", "T_u", "k_dif")  # the gains that carry time (s)


def gain_names(loops: int) -> tuple[str, ...]:
    """The gains of the two- or three-loop system."""
    return GAINS_THREE_LOOP if loops == 3 else GAINS_TWO_LOOP


@dataclass(frozen=True)
class Object:
    """The unstable object, its sensor and the PD regulator's derivative filter T_f
    (floats, or CasADi symbols inside the NLP; T_f = 0 is the article's ideal PD)."""

    a0: Any
    a1: Any
    a2: Any
    k_oy: Any
    k_oc: Any
    T_f: Any = 0.0

    @property
    def time_scale(self) -> float:
        """a0^(1/3): the object's own time unit (3.7 ms for the magnetic bearing)."""
        return float(self.a0 ** (1.0 / 3.0))

    def in_time_scale(self) -> Object:
        """The same object with time in units of time_scale (a0 becomes 1)."""
        t0 = self.time_scale
        return Object(1.0, self.a1 / t0**2, self.a2 / t0, self.k_oy, self.k_oc, self.T_f / t0)

    def gains_in_time_scale(self, gains: dict[str, Any]) -> dict[str, Any]:
        """The gains of a design (floats, or arrays of many) in the object's time scale:
        those that carry time (T_nd, T_u, and k_dif, a gain on a derivative) divided by
        time_scale."""
        t0 = self.time_scale
        return {n: v / t0 if n in TIMED_GAINS else v for n, v in gains.items()}


def gain_scales(a0: float, k_oy: float, k_oc: float) -> dict[str, float]:
    """The natural size of each gain: k_nd = k_n = 1/sqrt(k_oy*k_oc) make k_p2 = 1 (and the
    loop depends on k_nd only through k_nd*k_n and k_nd*k_dif), T_nd and T_u are times,
    a0^(1/3), and k_dif is k_nd's natural size times that time."""
    t0 = a0 ** (1.0 / 3.0)
    k = 1.0 / math.sqrt(k_oy * k_oc)
    return {"k_nd": k, "k_n": k, "T_nd": t0, "k_dif": k * t0, "T_u": t0}


@dataclass(frozen=True)
class Loop:
    """Polynomials in descending powers of p (generic coefficients)."""

    den: list[Any]  # characteristic polynomial, D2 or D3
    num: list[Any]  # x/x_set = num/den
    control_num: list[Any]  # u/x_set = control_num/den (u: the PD regulator's output)
    error_num: list[Any]  # E(s) = error_num/den: the normalised step error's transform


def closed_loop(
    obj: Object, k_nd: Any, k_n: Any, T_nd: Any, k_dif: Any, T_u: Any | None = None
) -> Loop:
    """W2 (T_u None) or W3, and the regulator output, from the article's eqs 2 and W3.

    With the filter the regulator is k_nd*(T_nd*p + 1)/(T_f*p + 1) and D2 becomes
    (a0*p^3 + a1*p^2 + a2*p - 1)*(T_f*p + 1) + k_nd*k_oy*k_oc*(T_nd*p + 1)*(k_dif*p + k_n).
    """
    k_p1 = k_nd * obj.k_oy * k_dif * obj.k_oc
    k_p2 = k_n * k_nd * obj.k_oy * obj.k_oc
    plant = [obj.a0, obj.a1, obj.a2, -1.0]
    zero = [T_nd, 1.0]
    filtered = poly_mul(plant, [obj.T_f, 1.0])
    feedback = [c * k_nd * obj.k_oy * obj.k_oc for c in poly_mul(zero, [k_dif, k_n])]
    d2 = poly_add(filtered, feedback)
    num = [k_p2 * c / obj.k_oc for c in zero]
    # W3 = (T_nd p + 1)/(k_oc D3), with numerator and denominator multiplied by k_p2
    den = d2 if T_u is None else poly_add(poly_mul(d2, [T_u, 0.0]), [k_p2 * c for c in zero])
    # 1 - W/W(0) = (den - den(0)·zero)/den, written so that nothing cancels: in two loops
    # D2 - (k_p2 - 1)·zero = plant·(T_f p + 1) + zero·(k_p1 p + 1), in three T_u·p·D2.
    # (Formed as den - den(0)·zero, terms of k_p2·T_nd ~ 1e13 cancelled to leave ~1: the
    # three-loop ITAE of problem 49 of bench.unstable_properties' 60 was 1e-4 off.) The
    # constant terms are exactly 0: E = that over p·den
    error = poly_add(filtered, poly_mul(zero, [k_p1, 1.0])) if T_u is None else poly_mul(d2, [T_u])
    error_num = error[:-1] if T_u is None else error
    # u = x * plant / k_oy
    control_num = poly_mul(num, [c / obj.k_oy for c in plant])
    return Loop(den=den, num=num, control_num=control_num, error_num=error_num)


def loop_of(obj: Object, gains: dict[str, float]) -> Loop:
    """The closed loop of a design given by name (T_u present: three loops)."""
    return closed_loop(
        obj, gains["k_nd"], gains["k_n"], gains["T_nd"], gains["k_dif"], gains.get("T_u")
    )


def error_transform(loop: Loop) -> tuple[list[Any], list[Any]]:
    """(num, den) of E(s), the transform of the normalised step error e = 1 - x/x(inf)
    (generic; e(0) = 1).

    E(s) = (1 - W(s)/W(0))/s, its numerator formed in closed_loop from the loop's structure.
    """
    return loop.error_num, loop.den


def control_deviation(loop: Loop) -> tuple[list[Any], Any] | None:
    """(num, u(inf)) such that u(t) - u(inf) is the impulse response of num/den, for a unit
    set-point step; None when u/x_set is improper (an ideal PD regulator turns the step into
    an impulse in u, so no peak limit can hold)."""
    if len(loop.control_num) > len(loop.den):
        return None
    u_inf = loop.control_num[-1] / loop.den[-1]
    return poly_add(loop.control_num, [-u_inf * c for c in loop.den])[:-1], u_inf


def ise(loop: Loop) -> Any:
    """ISE of the normalised step error, exactly from a Lyapunov equation (generic)."""
    return h2_squared(*error_transform(loop))


def itae(loop: Loop) -> float:
    """ITAE, the integral of t*|e(t)| of the normalised step error, exact between its sign
    changes."""
    num, den = error_transform(loop)
    try:
        return td.itae(td.Motion.of(num, den))
    except ArithmeticError:  # a fast mode rings on past any sampling: no design to keep
        return math.inf


def control_peak(loop: Loop) -> float:
    """The largest |u(t)| of the regulator output for a unit set-point step (inf for an
    ideal PD regulator in the two-loop system)."""
    deviation = control_deviation(loop)
    if deviation is None:
        return math.inf
    num, u_inf = deviation
    try:
        return td.peak_abs(td.Motion.of(num, loop.den), float(u_inf))[0]
    except ArithmeticError:  # as for the ITAE
        return math.inf


def design_poles(obj: Object, gains: dict[str, float]) -> np.ndarray:
    """The closed-loop poles of a design, in the object's time unit."""
    loop = loop_of(obj.in_time_scale(), obj.gains_in_time_scale(gains))
    return np.roots(np.asarray(loop.den, dtype=float))


def rings_past_sampling(obj: Object, gains: dict[str, float], pieces: int = td.MAX_PIECES) -> bool:
    """Whether a stable design's step response needs more than ``pieces`` of td.time_pieces'
    pieces (by default: more than any sampling) over the ITAE's horizon, longer than the
    verification's simulation: a lightly damped fast mode that rings on through the slow
    tail."""
    poles = design_poles(obj, gains)
    try:
        return len(td.time_pieces(poles, 30.0 / float(-np.max(poles.real)))) > pieces
    except ArithmeticError:
        return True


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


LIMIT_RTOL = 1e-6  # a design meets M_d and u_max within this


@dataclass(frozen=True)
class Design:
    """A design with its exact values: ISE and ITAE (s, s^2), M, the stability degree (1/s)
    and the peak |u| for a unit set-point step."""

    gains: dict[str, float]
    ise: float
    M: float
    stability_degree: float
    converged: bool = False  # the end point of a converged local solve
    itae: float = math.nan  # computed on request
    u_peak: float = math.nan  # computed on request
    origin: str = ""  # where the design comes from, for the result's message
    note: str = ""  # what an optimal result's message adds about it


@dataclass(frozen=True)
class Limits:
    """What a design must meet: the gain box, M_d, eta and optionally u_max."""

    lo: dict[str, float]
    hi: dict[str, float]
    M_d: float
    eta: float
    u_max: float | None = None

    def met_by(self, design: Design) -> bool:
        inside = all(self.lo[n] <= v <= self.hi[n] for n, v in design.gains.items())
        effort = self.u_max is None or design.u_peak <= self.u_max * (1 + LIMIT_RTOL)
        return (
            inside
            and effort
            and design.stability_degree > self.eta
            and design.M <= self.M_d * (1 + LIMIT_RTOL)
        )


def evaluate(
    obj: Object, gains: dict[str, float], with_itae: bool = False, with_effort: bool = False
) -> Design:
    """Exact ISE, M and stability degree of a design (from the closed-loop formulas), and
    its ITAE and peak |u| when asked.

    Computed in the object's time scale, where the loop's coefficients stay near 1 whatever
    the object's own time unit (in seconds those of M's equation would span up to its 18th
    power); ISE, ITAE and the degree are then converted back to seconds (a time rescaling
    leaves M and the amplitudes of u as they are).
    """
    t0 = obj.time_scale
    loop = loop_of(obj.in_time_scale(), obj.gains_in_time_scale(gains))
    degree = -max_real_part(np.asarray(loop.den, dtype=float)) / t0
    if degree <= 0:
        return Design(dict(gains), math.inf, math.inf, degree, itae=math.inf, u_peak=math.inf)
    w0 = abs(loop.num[-1] / loop.den[-1])
    M = peak_gain(loop.num, loop.den)[0] / w0
    return Design(
        dict(gains),
        float(ise(loop)) * t0,
        M,
        degree,
        itae=itae(loop) * t0**2 if with_itae else math.nan,
        u_peak=control_peak(loop) if with_effort else math.nan,
    )


def object_of(system: UnstableObjectSystem) -> Object:
    """The object of a system model."""
    return Object(system.a0, system.a1, system.a2, system.k_oy, system.k_oc, system.T_f)
