"""Seed 001 (work in progress): the closed loops against a block diagram, the article's
synthesis against its magnetic-bearing example and exact roots."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from tuner.systems.unstable import Object, closed_loop, ise, paper_design, t_u_boundary

# m = 2 kg, k_x = 2e5 N/m, L = 0.01 H, R = 2 Ohm (seeds.md): a0 = mL/(k_x R), a1 = m/k_x, a2 = -L/R
BEARING = Object(a0=2 * 0.01 / (2e5 * 2), a1=2 / 2e5, a2=-0.01 / 2, k_oy=1 / 2e5, k_oc=1e4)


def block_diagram(
    obj: Object, k_nd: float, k_n: float, T_nd: float, k_dif: float, T_u: float | None
) -> tuple[ct.TransferFunction, ct.TransferFunction]:
    """Fig. 1 / Fig. 2 of the article by transfer-function algebra: (x/x_set, u/x_set)."""
    s = ct.tf("s")
    plant = ct.tf([obj.k_oy], [obj.a0, obj.a1, obj.a2, -1.0])
    pd = k_nd * (T_nd * s + 1)
    inner = ct.feedback(pd * plant, obj.k_oc * k_dif * s)  # derivative feedback of k_oc*x
    loop = ct.feedback(k_n * inner, obj.k_oc)  # P regulator on x_set - k_oc*x
    if T_u is not None:  # the integral regulator in front, on x_set - k_oc*x again
        loop = ct.feedback(loop / (T_u * s), obj.k_oc)
    return loop, loop / plant  # u is what the object turns into x


@pytest.mark.parametrize("T_u", [None, 0.002])
def test_closed_loop_is_the_block_diagram(T_u: float | None) -> None:
    k_nd, k_n, T_nd, k_dif = 32.0, 16.0, 0.003, 0.03
    loop = closed_loop(BEARING, k_nd, k_n, T_nd, k_dif, T_u)
    x, u = block_diagram(BEARING, k_nd, k_n, T_nd, k_dif, T_u)
    w = np.array([3.0, 30.0, 300.0, 3000.0])
    s = 1j * w
    assert_allclose(x(s), np.polyval(loop.num, s) / np.polyval(loop.den, s), rtol=1e-9)
    assert_allclose(u(s), np.polyval(loop.control_num, s) / np.polyval(loop.den, s), rtol=1e-9)
    poles = np.sort_complex(ct.minreal(x, verbose=False).poles())
    assert_allclose(poles, np.sort_complex(np.roots(loop.den)), rtol=1e-6)


def test_static_errors() -> None:
    k_nd, k_n, T_nd, k_dif = 32.0, 32.0, 0.003, 0.03
    k_p2 = k_n * k_nd * BEARING.k_oy * BEARING.k_oc
    two = closed_loop(BEARING, k_nd, k_n, T_nd, k_dif)
    three = closed_loop(BEARING, k_nd, k_n, T_nd, k_dif, 0.002)
    assert_allclose(two.num[-1] / two.den[-1], k_p2 / (BEARING.k_oc * (k_p2 - 1)))
    assert_allclose(three.num[-1] / three.den[-1], 1 / BEARING.k_oc)


def test_paper_design_of_the_magnetic_bearing() -> None:
    d = paper_design(BEARING, 32.0, xi=0.75, loops=3)
    # seeds.md: T_nd ~ 3.15 ms, k_dif ~ 0.028; eq. 7 at Delta = 0 cancels the pole at -316 1/s
    assert_allclose(d.T_nd, 1 / math.sqrt(1e5), rtol=1e-9)
    assert abs(d.T_nd - 3.15e-3) < 0.02e-3
    assert abs(d.k_dif - 0.028) < 0.0005
    roots = np.roots(closed_loop(BEARING, d.k_nd, d.k_n, d.T_nd, d.k_dif).den)
    assert np.max(roots.real) < 0
    pair = roots[np.abs(roots.imag) > 0][0]
    # eq. 9 takes k_p2 - 1 ~ k_p2: the exact damping is xi*sqrt(k_p2/(k_p2 - 1)), as eq. 8 says
    k_p2 = 32.0**2 * BEARING.k_oy * BEARING.k_oc
    assert_allclose(-pair.real / abs(pair), 0.75 * math.sqrt(k_p2 / (k_p2 - 1)), rtol=1e-9)
    assert_allclose(d.xi_eq8, -pair.real / abs(pair), rtol=1e-9)
    # the three-loop design, T_u = 4 T_u.gr, is stable
    assert d.T_u is not None and d.T_u_gr is not None
    assert np.max(np.roots(closed_loop(BEARING, 32.0, 32.0, d.T_nd, d.k_dif, d.T_u).den).real) < 0


def test_t_u_boundary_is_where_a_pole_crosses() -> None:
    k_nd, k_n, T_nd, k_dif = 32.0, 32.0, 0.0031, 0.028
    t_gr = t_u_boundary(BEARING, k_nd, k_n, T_nd, k_dif)

    def max_re(T_u: float) -> float:
        return float(np.max(np.roots(closed_loop(BEARING, k_nd, k_n, T_nd, k_dif, T_u).den).real))

    assert max_re(t_gr * 1.01) < 0 < max_re(t_gr * 0.99)


def test_k_nd_min_is_a_corner_of_the_stability_region() -> None:
    d = paper_design(BEARING, 32.0)
    # at k_nd = k_nd.min with k_n = k_n.min(k_nd): both conditions (3) hold with equality
    k_nd = d.k_nd_min
    k_n = 1 / (k_nd * BEARING.k_oy * BEARING.k_oc)
    den = closed_loop(BEARING, k_nd, k_n, d.T_nd, d.k_dif).den
    assert abs(den[-1]) < 1e-12  # k_p2 - 1 = 0: a pole at the origin
    hurwitz = den[1] * den[2] - den[0] * den[3]
    assert abs(hurwitz) < 1e-12 * abs(den[1] * den[2]) + 1e-18


@pytest.mark.parametrize("loops", [2, 3])
def test_ise_is_the_simulated_integral(loops: int) -> None:
    d = paper_design(BEARING, 32.0, loops=loops)
    loop = closed_loop(BEARING, d.k_nd, d.k_n, d.T_nd, d.k_dif, d.T_u)
    x, _ = block_diagram(BEARING, d.k_nd, d.k_n, d.T_nd, d.k_dif, d.T_u)
    x = ct.minreal(x, verbose=False)
    decay = -np.max(np.roots(loop.den).real)
    t = np.linspace(0.0, 30.0 / decay, 200001)
    y = np.asarray(ct.step_response(x, t).outputs).ravel()
    e = 1.0 - y / float(np.real(x(0)))
    assert_allclose(ise(loop), np.trapezoid(e**2, t), rtol=1e-4)
