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
from dataclasses import dataclass
from typing import Any

import numpy as np

from tuner.criteria import h2_squared, poly_add, poly_mul

__all__ = [
    "Loop",
    "Object",
    "PaperDesign",
    "closed_loop",
    "ise",
    "paper_design",
    "t_u_boundary",
]

GAINS_TWO_LOOP = ("k_nd", "k_n", "T_nd", "k_dif")
GAINS_THREE_LOOP = (*GAINS_TWO_LOOP, "T_u")


@dataclass(frozen=True)
class Object:
    """The unstable object and its sensor."""

    a0: float
    a1: float
    a2: float
    k_oy: float
    k_oc: float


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


def ise(loop: Loop) -> Any:
    """ISE of the normalised step error e(t) = 1 - x(t)/x(inf), exactly (generic).

    E(s) = (W(0)*D(s) - N(s)) / (W(0)*s*D(s)); the numerator vanishes at s = 0, so dropping
    its constant term divides it by s.
    """
    w0 = loop.num[-1] / loop.den[-1]
    error_num = poly_add([w0 * c for c in loop.den], [-c for c in loop.num])[:-1]
    return h2_squared(error_num, [w0 * c for c in loop.den])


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
    positive = sorted(float(r.real) for r in roots if abs(r.imag) < 1e-12 * abs(r) and r.real > 0)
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
