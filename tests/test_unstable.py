"""Seed 001: the closed loops against a block diagram, the article's
synthesis against its magnetic-bearing example and exact roots."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import control as ct
import numpy as np
import pytest
from hypothesis import assume, given, settings
from numpy.testing import assert_allclose

import tuner
from tests.independent import LEVITATED, unstable_object_itae, unstable_object_time_moment
from tuner import timedomain as td
from tuner.criteria import peak_gain
from tuner.systems.unstable.formulation import (
    ExactItae,
    UnstableFormulation,
    optimise,
    optimise_itae,
)
from tuner.systems.unstable.loops import (
    Design,
    Limits,
    Object,
    closed_loop,
    evaluate,
    ise,
    t_u_boundary,
)
from tuner.systems.unstable.paper import PaperDesign, paper_design
from tuner.systems.unstable.verification import (
    UnstableClaims,
    _blocks,
    _error_motion,
    _Wiring,
    rewired_loop,
    unstable_loops,
    verify_unstable,
)

# m = 2 kg, k_x = 2e5 N/m, L = 0.01 H, R = 2 Ohm (seeds.md): a0 = mL/(k_x R), a1 = m/k_x, a2 = -L/R
BEARING = Object(a0=2 * 0.01 / (2e5 * 2), a1=2 / 2e5, a2=-0.01 / 2, k_oy=1 / 2e5, k_oc=1e4)


def block_diagram(
    obj: Object, k_nd: float, k_n: float, T_nd: float, k_dif: float, T_u: float | None
) -> tuple[Callable[[np.ndarray], np.ndarray], ct.InputOutputSystem]:
    """The verifier's block diagram: (s -> (x/x_set, u/x_set) at s, the system itself)."""
    gains = {"k_nd": k_nd, "k_n": k_n, "T_nd": T_nd, "k_dif": k_dif} | (
        {} if T_u is None else {"T_u": T_u}
    )
    loop = unstable_loops(obj, gains)

    def response(s: np.ndarray) -> np.ndarray:  # with two loops x_set' = s*x_set is an input
        h = np.asarray(loop(s))
        return h[:, 0] + (s * h[:, 1] if loop.ninputs == 2 else 0.0)

    return response, loop


def step_of_x(loop: ct.InputOutputSystem, t: np.ndarray) -> np.ndarray:
    """x for a unit step of x_set (and the unit impulse of x_set' with two loops)."""
    x = np.asarray(ct.step_response(loop[0, 0], t).outputs).ravel()
    if loop.ninputs == 2:
        x = x + np.asarray(ct.impulse_response(loop[0, 1], t).outputs).ravel()
    return x


@pytest.mark.parametrize("T_f", [0.0, 2e-4])
@pytest.mark.parametrize("T_u", [None, 0.002])
def test_closed_loop_is_the_block_diagram(T_u: float | None, T_f: float) -> None:
    obj = replace(BEARING, T_f=T_f)
    k_nd, k_n, T_nd, k_dif = 32.0, 16.0, 0.003, 0.03
    loop = closed_loop(obj, k_nd, k_n, T_nd, k_dif, T_u)
    response, system = block_diagram(obj, k_nd, k_n, T_nd, k_dif, T_u)
    s = 1j * np.array([3.0, 30.0, 300.0, 3000.0])
    x, u = response(s)
    assert_allclose(x, np.polyval(loop.num, s) / np.polyval(loop.den, s), rtol=1e-9)
    assert_allclose(u, np.polyval(loop.control_num, s) / np.polyval(loop.den, s), rtol=1e-9)
    poles = np.sort_complex(system.poles())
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
    response, system = block_diagram(BEARING, d.k_nd, d.k_n, d.T_nd, d.k_dif, d.T_u)
    decay = -np.max(np.roots(loop.den).real)
    t = np.linspace(0.0, 30.0 / decay, 200001)
    e = 1.0 - step_of_x(system, t) / float(np.real(response(np.array([0.0]))[0][0]))
    assert_allclose(ise(loop), np.trapezoid(e**2, t), rtol=1e-4)


def exact_claims(d: PaperDesign, loops: int) -> tuple[dict[str, float], UnstableClaims]:
    g = {"k_nd": d.k_nd, "k_n": d.k_n, "T_nd": d.T_nd, "k_dif": d.k_dif}
    if loops == 3 and d.T_u is not None:
        g["T_u"] = d.T_u
    loop = closed_loop(BEARING, *g.values())
    w0 = loop.num[-1] / loop.den[-1]
    claims = UnstableClaims(
        ise=ise(loop),
        M=peak_gain(loop.num, loop.den)[0] / abs(w0),
        stability_degree=float(-np.max(np.roots(loop.den).real)),
        static_gain=w0,
    )
    return g, claims


@pytest.mark.parametrize("loops", [2, 3])
def test_verification_of_the_paper_design(loops: int) -> None:
    gains, claims = exact_claims(paper_design(BEARING, 32.0, loops=loops), loops)
    v = verify_unstable(BEARING, gains, claims)
    assert v.passed, v.checks
    assert v.step is not None and v.step.settling_time is not None
    static = next(c for c in v.checks if c.name.startswith("static gain"))
    k_p2 = 32.0**2 * BEARING.k_oy * BEARING.k_oc
    expected = 1 / BEARING.k_oc if loops == 3 else k_p2 / (BEARING.k_oc * (k_p2 - 1))
    assert static.measured is not None
    assert_allclose(static.measured, expected, rtol=1e-9)


def test_a_wrong_ise_claim_fails() -> None:
    gains, claims = exact_claims(paper_design(BEARING, 32.0), 2)
    wrong = UnstableClaims(claims.ise * 1.03, claims.M, claims.stability_degree, claims.static_gain)
    v = verify_unstable(BEARING, gains, wrong)
    assert [c.name for c in v.checks if not c.passed] == ["ISE of the normalised step error"]


def paper_gains(d: PaperDesign) -> dict[str, float]:
    g = {"k_nd": d.k_nd, "k_n": d.k_n, "T_nd": d.T_nd, "k_dif": d.k_dif}
    return g if d.T_u is None else g | {"T_u": d.T_u}


def starts_from(g: dict[str, float]) -> dict[str, dict[str, float]]:
    return {
        "the design": g,
        "k_dif doubled": g | {"k_dif": 2 * g["k_dif"]},
        "k_dif halved": g | {"k_dif": 0.5 * g["k_dif"]},
        "T_nd x 1.5": g | {"T_nd": 1.5 * g["T_nd"]},
    }


def check_beats_paper(obj: Object, loops: int, k: float) -> tuple[Design, Design]:
    """Same bounds (k_nd, k_n <= k), M_d = the paper's M, eta just below its degree."""
    d = paper_design(obj, k, loops=loops)
    paper = evaluate(obj, paper_gains(d))
    t0 = obj.time_scale
    lo = {"k_nd": 1e-3, "k_n": 1e-3, "T_nd": t0 * 1e-3, "k_dif": 1e-9, "T_u": t0 * 1e-3}
    hi = {"k_nd": k, "k_n": k, "T_nd": t0 * 1e3, "k_dif": 1e3, "T_u": t0 * 1e4}
    eta = 0.999 * paper.stability_degree
    limits = Limits(lo, hi, paper.M, eta)
    best, _ = optimise(obj, loops, limits, starts_from(paper.gains), time.monotonic() + 30)
    assert best is not None
    assert best.ise <= paper.ise * (1 + 1e-9)
    assert best.M <= paper.M * (1 + 1e-6) and best.stability_degree > eta
    assert all(v <= hi[n] * (1 + 1e-9) for n, v in best.gains.items())
    # independently: the block diagram and its simulation agree with the claimed values
    loop = closed_loop(obj, *best.gains.values())
    claims = UnstableClaims(
        best.ise, best.M, best.stability_degree, loop.num[-1] / loop.den[-1], paper.M, eta
    )
    v = verify_unstable(obj, best.gains, claims)
    assert v.passed, v.checks
    return paper, best


@pytest.mark.parametrize("loops", [2, 3])
def test_optimiser_beats_the_paper_on_the_bearing(loops: int) -> None:
    paper, best = check_beats_paper(BEARING, loops, 32.0)
    assert best.ise < 0.99 * paper.ise  # and clearly so


@settings(max_examples=6, deadline=None)
@given(*LEVITATED)
def test_optimiser_never_worse_than_the_paper(
    m: float, k_x: float, L: float, R: float, k_oc: float, loops: int
) -> None:
    obj = Object(a0=m * L / (k_x * R), a1=m / k_x, a2=-L / R, k_oy=1 / k_x, k_oc=k_oc)
    k = 32.0
    d = paper_design(obj, k, loops=loops)
    paper = evaluate(obj, paper_gains(d))
    assume(paper.stability_degree > 0 and math.isfinite(paper.M))
    check_beats_paper(obj, loops, k)


def bearing_limits(loops: int, **kw: float | None) -> Limits:
    t0 = BEARING.time_scale
    lo = {"k_nd": 1e-3, "k_n": 1e-3, "T_nd": t0 * 1e-3, "k_dif": 1e-9, "T_u": t0 * 1e-3}
    hi = {"k_nd": 32.0, "k_n": 32.0, "T_nd": t0 * 1e3, "k_dif": 1.0, "T_u": t0 * 1e4}
    names = ("k_nd", "k_n", "T_nd", "k_dif", "T_u")[: 4 if loops == 2 else 5]
    return Limits({n: lo[n] for n in names}, {n: hi[n] for n in names}, **kw)  # type: ignore[arg-type]


def simulated_itae(obj: Object, gains: dict[str, float]) -> float:
    """ITAE by trapezoidal quadrature of a dense simulation of the block diagram."""
    response, system = block_diagram(obj, *gains.values(), gains.get("T_u"))  # type: ignore[misc]
    decay = -float(np.max(system.poles().real))
    t = np.linspace(0.0, 30.0 / decay, 100_001)
    e = 1.0 - step_of_x(system, t) / float(np.real(response(np.array([0.0]))[0][0]))
    return float(np.trapezoid(t * np.abs(e), t))


def test_itae_optimum_is_a_certified_local_minimum_below_the_paper() -> None:
    d = paper_design(BEARING, 32.0, loops=2)
    paper = evaluate(BEARING, paper_gains(d), with_itae=True)
    limits = bearing_limits(2, M_d=1.2, eta=100.0)  # the paper: M = 1, degree 316/s
    deadline = time.monotonic() + 60
    best, _ = optimise(BEARING, 2, limits, starts_from(paper.gains), deadline)
    assert best is not None
    itae_best, _ = optimise_itae(BEARING, 2, limits, best, deadline)
    assert itae_best.converged and limits.met_by(itae_best)
    assert itae_best.itae < 0.9 * paper.itae  # clearly better than the article's design
    # independently: a dense simulation gives the same ITAE, and no feasible small move of
    # the gains (within the bounds) lowers the simulated ITAE
    here = simulated_itae(BEARING, itae_best.gains)
    assert_allclose(itae_best.itae, here, rtol=1e-4)
    rng = np.random.default_rng(7)
    for _ in range(8):
        moved = {
            n: min(max(v * math.exp(rng.uniform(-1e-2, 1e-2)), limits.lo[n]), limits.hi[n])
            for n, v in itae_best.gains.items()
        }
        if limits.met_by(evaluate(BEARING, moved)):
            assert simulated_itae(BEARING, moved) >= here * (1 - 1e-6)


def test_the_itae_beside_a_near_cancelled_slow_pole_against_exact_rationals() -> None:
    # problem 49 of bench.unstable_properties' 60 at its end of 2026-12-25: three loops,
    # poles from -0.053 to a pair at 1.25e9 rad/s, the PD zero beside the slow pole; e keeps
    # one sign, so its ITAE is the exact -E'(0). Formed as W(0)·D - N, the error's
    # numerator had cancelled k_p2·T_nd ~ 1e13 and the ITAE was 1e-4 off
    obj = (
        6.864407997442947e-06,
        6.864407997442947e-06,
        0.0,
        6.864407997442947e-06,
        25688.99873995162,
    )
    gains = {
        "k_nd": 200448884.15711987,
        "k_n": 15969.035699734626,
        "T_nd": 19.004992222297673,
        "k_dif": 9.079420752525881e-08,
        "T_u": 1.9004992222297675e-05,
    }
    exact = unstable_object_time_moment(obj, gains)
    assert_allclose(evaluate(Object(*obj), gains, with_itae=True).itae, exact, rtol=1e-8)
    # and the verifier's, on the blocks: from the loop's float matrices it was 20 times this
    error, unit = _error_motion(Object(*obj), gains)
    assert_allclose(td.itae(error) * unit**2, exact, rtol=1e-8)


@pytest.mark.parametrize("loops", [2, 3])
def test_the_exact_itae_and_its_gradient_against_differences_of_the_formula(loops: int) -> None:
    """ExactItae (the descent's objective: F at the sign changes, its gradient with them
    held) against evaluate's ITAE (numpy's matrix exponential) and central differences of
    it in the log-gains."""
    limits = bearing_limits(loops, M_d=1.2, eta=100.0)
    form = UnstableFormulation(BEARING, loops, limits)
    paper = paper_gains(paper_design(BEARING, 16.0, loops=loops))  # inside the box
    # T_nd off the article's value, where the PD zero cancels the object's stable pole
    # exactly and the ITAE is not smooth in T_nd
    gains = paper | {"T_nd": 1.2 * paper["T_nd"]}
    x = form.initial_x(gains)
    scale = evaluate(BEARING, gains, with_itae=True).itae / form.t0**2
    value, gradient = ExactItae(form, scale)(x)
    assert_allclose(value, 1.0, rtol=1e-9)

    def itae(y: np.ndarray) -> float:
        return evaluate(BEARING, form.gains(y), with_itae=True).itae / form.t0**2 / scale

    for k in range(len(form.names)):
        step = np.zeros(len(x))
        step[k] = 1e-4  # (the differences' error falls as step^2, below 1e-9 at 1e-5)
        difference = (itae(x + step) - itae(x - step)) / 2e-4
        assert abs(gradient[k] - difference) <= 1e-6 * np.linalg.norm(gradient)


def test_three_loop_itae_with_many_sign_changes_is_a_verified_optimum() -> None:
    """Problem 4 of bench.unstable_properties: the three-loop ITAE optimum's error changes
    sign 15 times (a fast pair of damping 0.24 beside a slow pole near the PD zero). Before,
    the NLP followed 12 of them, its ITAE was off beyond the 12th, and every round's end was
    rejected until the budget ran out ("timeout" at 1.81e-6); and the symbolic matrix
    exponential lost 1e-7 of e(t) to the companion form's scale, on which IPOPT stalled."""
    body = {
        "system": {
            "type": "unstable_object",
            "loops": 3,
            "a0": 9.718130780336649e-07,
            "a1": 0.0,
            "a2": 0.0,
            "k_oy": 0.0031622776601683794,
            "k_oc": 31.622776601683793,
        },
        "objective": {"name": "itae"},
        "constraints": {"M_d": 1.9, "eta": 0.0},
        "bounds": {"k_nd": [1.0, 30.0], "k_n": [1.0, 30.0]},
        # (the default budget takes 3-5 s of it; more, so that a loaded machine is no timeout)
        "options": {"series": False, "max_wall_time": 30.0},
    }
    result = tuner.tune(body)
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    assert result.gains is not None and result.objective.value is not None
    s = body["system"]
    obj = (s["a0"], s["a1"], s["a2"], s["k_oy"], s["k_oc"])
    # independently: the partial fractions of E(s) integrated on a fine grid
    assert_allclose(result.objective.value, unstable_object_itae(obj, result.gains), rtol=1e-5)
    # Nelder-Mead on the exact ITAE (penalised outside the limits), restarted six times from
    # the ISE optimum, ended at 1.598209e-6 (k_nd = k_n = 30, T_nd = 0.4217, M = M_d)
    assert result.objective.value <= 1.598209e-6 * (1 + 1e-6)


def test_control_effort_limit_holds_in_the_simulation() -> None:
    d = paper_design(BEARING, 32.0, loops=3)
    start = paper_gains(d)
    free, _ = optimise(
        BEARING, 3, bearing_limits(3, M_d=1.2, eta=100.0), starts_from(start), time.monotonic() + 60
    )
    assert free is not None
    u_max = 100.0  # of the unconstrained optimum's ~1.4e4; holding x(inf) takes 20
    assert evaluate(BEARING, free.gains, with_effort=True).u_peak > 100 * u_max
    limits = bearing_limits(3, M_d=1.2, eta=100.0, u_max=u_max)
    best, _ = optimise(BEARING, 3, limits, starts_from(start), time.monotonic() + 60)
    assert best is not None and best.converged
    assert best.ise >= free.ise  # the limit costs tracking
    loop = closed_loop(BEARING, *best.gains.values())
    claims = UnstableClaims(
        best.ise,
        best.M,
        best.stability_degree,
        loop.num[-1] / loop.den[-1],
        1.2,
        100.0,
        u_peak=best.u_peak,
        u_max=u_max,
    )
    v = verify_unstable(BEARING, best.gains, claims)
    assert v.passed, v.checks
    assert v.control_peak is not None
    assert_allclose(v.control_peak, u_max, rtol=1e-3)  # active, and met


def test_itae_of_a_near_cancelled_slow_pole_is_simulated_right() -> None:
    """A three-loop design whose slow pole (-0.1176 1/s, beside poles near -6e4) a PD zero
    nearly cancels: its residue of 3.5e-9 over the slow tail carries nearly all the ITAE.
    The formulas' ITAE, the verification's simulated one and an independent integral of the
    partial fractions agree (the simulation used to settle 4.5e-13 off x(inf), which the
    weight t turned into +7 %)."""
    obj = Object(6.15134379316238e-07, 0.0, 0.0, 0.001, 770.5679772421521)
    gains = {
        "k_nd": 29.99999999938981,
        "k_n": 29.999999999396152,
        "T_nd": 8.504654333470276,
        "k_dif": 0.0003063738588821686,
        "T_u": 2.0424899613783783e-05,
    }
    design = evaluate(obj, gains, with_itae=True)
    reference = unstable_object_itae((obj.a0, obj.a1, obj.a2, obj.k_oy, obj.k_oc), gains)
    assert design.itae == pytest.approx(reference, rel=1e-5)
    loop = closed_loop(obj, *(gains[n] for n in ("k_nd", "k_n", "T_nd", "k_dif", "T_u")))
    claims = UnstableClaims(
        design.ise, design.M, design.stability_degree, loop.num[-1] / loop.den[-1], itae=design.itae
    )
    check = next(c for c in verify_unstable(obj, gains, claims).checks if "ITAE" in c.name)
    assert check.passed and check.measured == pytest.approx(reference, rel=1e-4)


@pytest.mark.parametrize("T_f", [0.0, 2e-4])
@pytest.mark.parametrize("T_u", [None, 0.002])
def test_the_rewired_loop_is_python_controls_interconnection(T_u: float | None, T_f: float) -> None:
    """The verification's loops, the blocks' new matrices on the wiring of one
    interconnection (of these gains, or of the structure's sample object), are
    python-control's interconnection at other gains."""
    obj = replace(BEARING, T_f=T_f)
    gains = {"k_nd": 32.0, "k_n": 16.0, "T_nd": 0.003, "k_dif": 0.03} | (
        {} if T_u is None else {"T_u": T_u}
    )
    wiring = _Wiring.of(unstable_loops(obj, gains))
    for factor in (0.5, 1.7):
        other = {n: v * factor for n, v in gains.items()}
        expected = unstable_loops(obj, other)
        for rewired in (wiring.loop(_blocks(obj, other)), rewired_loop(obj, other)):
            for name in "ABCD":
                want, got = np.asarray(getattr(expected, name)), np.asarray(getattr(rewired, name))
                assert_allclose(got, want, rtol=1e-12, atol=1e-12 * max(np.max(np.abs(want)), 1))


def test_a_narrow_resonance_is_in_the_measured_peak() -> None:
    """A three-loop design with a pole pair at 1.35e8 rad/s damped by 3.2e-3 (from a random
    object of the search): its resonance, 0.6 % wide, fell between the verification's grid
    points (0.7 % apart over twelve decades), which measured M = 1 against the formulas'
    1.0148. The article's W3 written out by hand on a fine grid around the pair agrees with
    both now."""
    obj = Object(1e-9, 0.0, 0.0, 1.4543567061911512e-05, 10.0)
    gains = {
        "k_nd": 236176461.12155417,
        "k_n": 5321.445327947481,
        "T_nd": 0.09974676793407451,
        "k_dif": 5.095067704478925e-07,
        "T_u": 1.1374250954454192e-06,
    }
    k_nd, k_n, T_nd, k_dif, T_u = gains.values()
    k_p1, k_p2 = k_nd * obj.k_oy * k_dif * obj.k_oc, k_n * k_nd * obj.k_oy * obj.k_oc
    d2 = [obj.a0, obj.a1 + k_p1 * T_nd, obj.a2 + k_p1 + k_p2 * T_nd, k_p2 - 1]
    d3 = np.polyadd(np.polymul(d2, [T_u, 0.0]), k_p2 * np.array([T_nd, 1.0]))
    w = np.linspace(1.34e8, 1.36e8, 200_001)
    by_hand = np.max(np.abs(np.polyval([T_nd, 1.0], 1j * w) / np.polyval(d3, 1j * w)))
    by_hand /= 1.0 / d3[-1]
    design = evaluate(obj, gains)
    assert design.M == pytest.approx(by_hand, rel=1e-6)
    loop = closed_loop(obj, k_nd, k_n, T_nd, k_dif, T_u)
    claims = UnstableClaims(
        design.ise, design.M, design.stability_degree, loop.num[-1] / loop.den[-1]
    )
    check = next(c for c in verify_unstable(obj, gains, claims).checks if c.name.startswith("osc"))
    assert check.passed and check.measured == pytest.approx(by_hand, rel=1e-6)
