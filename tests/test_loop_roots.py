"""The loop family's characteristic quasi-polynomial: its rightmost roots and the Nyquist
count, each against references that share no code with them (Lambert W, the phase
crossover, D-decomposition, python-control's rational closed loop, a simulation of the
delay equation) and against each other."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq, newton
from scipy.special import lambertw

from tuner.systems.loop.plant import Controller, Plant
from tuner.systems.loop.roots import (
    characteristic,
    neutral_abscissa,
    rightmost_roots,
    unstable_count,
)

CONTROLLERS = [
    Controller(kp=1.3),
    Controller(kp=0.7, ki=0.4),
    Controller(kp=0.9, kd=0.3, Tf=0.05),
    Controller(kp=1.1, ki=0.5, kd=0.4, Tf=0.08),
]


def roots_of(plant: Plant, controller: Controller, count: int = 8) -> np.ndarray:
    return rightmost_roots(*characteristic(plant, controller), count=count)


def term_sizes(P: np.ndarray, Q: np.ndarray, L: float, s: np.ndarray) -> np.ndarray:
    """Σ|p_k s^k| + Σ|q_k s^k|·|e^{-sL}|: the size of χ's terms, which its rounding scales."""
    return np.polyval(np.abs(P), np.abs(s)) + np.polyval(np.abs(Q), np.abs(s)) * np.abs(
        np.exp(-s * L)
    )


def assert_roots_of_chi(P: np.ndarray, Q: np.ndarray, L: float, roots: np.ndarray) -> None:
    """Every root makes χ vanish to rounding, pairs are exact conjugates, real roots real."""
    chi = np.polyval(P, roots) + np.polyval(Q, roots) * np.exp(-roots * L)
    assert np.all(np.abs(chi) <= 1e-11 * term_sizes(P, Q, L, roots))
    upper, lower = roots[roots.imag > 0], roots[roots.imag < 0]
    assert np.array_equal(np.sort_complex(upper.conj()), np.sort_complex(lower))
    assert np.all(np.diff(roots.real) <= 0)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_characteristic_is_the_loop_of_the_blocks(controller: Controller) -> None:
    """P + Q·e^{-sL} = D·Dc·(1 + C·P) with D·Dc written out by hand."""
    plant = Plant((0.5, 2.0), (1.0, 3.0, 2.0), 0.4)
    P, Q, L = characteristic(plant, controller)
    s = np.array([0.3 + 1.1j, -0.8 + 2.5j, 1.7 - 0.2j, 4.0j])
    dc = (s if controller.ki else 1) * (controller.Tf * s + 1 if controller.kd else 1)
    by_hand = np.polyval(plant.den, s) * dc
    blocks = by_hand * (1 + controller.response(s) * plant.response(s))
    assert L == 0.4
    assert_allclose(np.polyval(P, s) + np.polyval(Q, s) * np.exp(-s * L), blocks, rtol=1e-12)


def lambert_roots(a: float, L: float, branches: int = 30) -> np.ndarray:
    """Roots of s + a·e^{-sL}: s = -a·e^{-sL} gives sL·e^{sL} = -aL, so s = W_k(-aL)/L."""
    s = np.array([lambertw(-a * L, k) / L for k in range(-branches, branches + 1)])
    return s[np.lexsort((-s.imag, -s.real))]


@pytest.mark.parametrize(
    ("a", "L", "count"),
    [
        (0.5, 1.0, 12),
        (1.0, 1.0, 12),
        (2.0, 1.0, 12),
        (5.0, 0.3, 12),
        (20.0, 0.1, 12),
        (-1.0, 1.0, 12),
        (0.3, 2.0, 40),  # up to |s|·L ≈ 125: some 90 nodes
    ],
)
def test_lambert_w(a: float, L: float, count: int) -> None:
    """s + a·e^{-sL} is the integrator e^{-sL}/s under P control a, stable iff 0 < aL < π/2."""
    roots = rightmost_roots([1.0, 0.0], [a], L, count=count)
    reference = lambert_roots(a, L, branches=count)[: len(roots)]
    assert len(roots) in (count, count + 1)  # count + 1: the last pair is not cut
    assert_allclose(roots, reference, rtol=1e-11, atol=1e-12 / L)
    unstable = int(np.sum(reference.real > 0))
    assert unstable_count(Plant((1.0,), (1.0, 0.0), L), Controller(kp=a)) == unstable
    assert np.sum(roots.real > 0) == unstable
    assert (0 < a * L < math.pi / 2) == (unstable == 0)


@pytest.mark.parametrize(("T", "L"), [(1.0, 0.2), (1.0, 1.0), (0.1, 3.0), (50.0, 1.0)])
def test_first_order_plant_under_p_control_crosses_at_the_phase_crossover(
    T: float, L: float
) -> None:
    """e^{-sL}/(Ts + 1) with gain k: the loop's phase is -π at arctan(ωT) + ωL = π, and there
    |k/(jωT + 1)| = 1 at k_cr = sqrt(1 + ω²T²)."""
    w = brentq(lambda w: math.atan(w * T) + w * L - math.pi, 1e-12, math.pi / L)
    k_cr = math.hypot(1.0, w * T)
    plant = Plant((1.0,), (T, 1.0), L)
    edge = roots_of(plant, Controller(kp=k_cr))
    assert abs(edge[0].real) * L < 1e-10
    assert_allclose(abs(edge[0].imag), w, rtol=1e-10)
    for k, unstable in [(0.999 * k_cr, 0), (1.001 * k_cr, 2)]:
        roots = roots_of(plant, Controller(kp=k))
        assert unstable_count(plant, Controller(kp=k)) == unstable == np.sum(roots.real > 0)
    with pytest.raises(ValueError, match="on the line"):
        unstable_count(plant, Controller(kp=k_cr))


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize(
    "den", [(1.0, 0.4, 1.0), (2.0, 3.0, 1.0), (1.0, 0.0), (1.0, -1.0), (0.5, 1.5, 1.0, 0.3)]
)
def test_without_delay_the_roots_are_the_rational_closed_loop_poles(
    den: tuple[float, ...], controller: Controller
) -> None:
    plant = Plant((0.8, 1.0), den, 0.0)
    loop = ct.feedback(
        ct.tf(list(controller.num), list(controller.den)) * ct.tf(list(plant.num), list(den))
    )
    poles = np.asarray(loop.poles())
    roots = roots_of(plant, controller, count=20)
    assert len(roots) == len(poles)
    assert_allclose(np.sort_complex(roots), np.sort_complex(poles), rtol=1e-9, atol=1e-12)
    assert unstable_count(plant, controller) == np.sum(poles.real > 0)


def test_pi_on_an_integrator_with_delay_meets_its_d_decomposition_boundary() -> None:
    """e^{-s}/s under kp + ki/s: χ(jω) = 0 gives kp = ω·sin ω, ki = ω²·cos ω; at kp = 0.5 the
    loop is stable below that ki and has a pair of unstable roots above it."""
    kp = 0.5
    w = brentq(lambda w: w * math.sin(w) - kp, 1e-9, math.pi / 2)
    ki_cr = w * w * math.cos(w)
    plant = Plant((1.0,), (1.0, 0.0), 1.0)
    edge = roots_of(plant, Controller(kp=kp, ki=ki_cr))
    assert abs(edge[0].real) < 1e-10
    assert_allclose(abs(edge[0].imag), w, rtol=1e-10)
    for ki, unstable in [(0.5 * ki_cr, 0), (0.999 * ki_cr, 0), (1.001 * ki_cr, 2)]:
        roots = roots_of(plant, Controller(kp=kp, ki=ki))
        assert unstable_count(plant, Controller(kp=kp, ki=ki)) == unstable
        assert np.sum(roots.real > 0) == unstable


def simulated_mode(kp: float, ki: float, L: float = 0.2, dt: float = 1e-3) -> complex:
    """The slowest mode of x' = x + u(t - L), u = -kp·x - ki·∫x (the loop of e^{-sL}/(s - 1)
    under PI): Heun steps with the delayed input read exactly from the stored samples, then
    Prony's method on the late samples, x_{k+2} = a·x_{k+1} + b·x_k, whose roots are e^{λΔ}."""
    lag = round(L / dt)
    steps = round(24.0 / dt)
    x, z = np.zeros(steps + 1), np.zeros(steps + 1)
    u = np.zeros(steps + 1 + lag)  # u[i + lag] is u at step i; zero before t = 0
    x[0] = 1.0
    for i in range(steps):
        u[i + lag] = -kp * x[i] - ki * z[i]
        predicted = x[i] + dt * (x[i] + u[i])
        x[i + 1] = x[i] + 0.5 * dt * (x[i] + u[i] + predicted + u[i + 1])
        z[i + 1] = z[i] + 0.5 * dt * (x[i] + predicted)
    every = 250
    y = x[round(10.0 / dt) :: every]
    (a, b), *_ = np.linalg.lstsq(np.column_stack([y[1:-1], y[:-2]]), y[2:], rcond=None)
    modes = np.log(np.roots([1.0, -a, -b]).astype(complex)) / (every * dt)
    return complex(modes[np.argmax(modes.real + 1e-9 * modes.imag)])


@pytest.mark.parametrize(("kp", "ki", "stable"), [(2.0, 0.5, True), (0.8, 0.5, False)])
def test_open_loop_unstable_plant_under_pi_against_a_simulation(
    kp: float, ki: float, stable: bool
) -> None:
    """e^{-0.2s}/(s - 1): a PI with kp > 1 stabilises it, kp = 0.8 is too small a gain."""
    plant = Plant((1.0,), (1.0, -1.0), 0.2)
    controller = Controller(kp=kp, ki=ki)
    roots = roots_of(plant, controller)
    mode = simulated_mode(kp, ki)
    assert (mode.real < 0) == stable
    assert_allclose(roots[0], mode, rtol=1e-4)
    assert unstable_count(plant, controller) == np.sum(roots.real > 0)
    assert (unstable_count(plant, controller) == 0) == stable


def random_loops(seed: int, n: int) -> list[tuple[Plant, Controller]]:
    """FOPDT and SOPDT plants (delay from 1/100 to 3 times the lag; also an integrating and an
    open-loop unstable lag), PI and PID gains spread a factor of five around a rule of thumb,
    so that stable and unstable loops both occur."""
    rng = np.random.default_rng(seed)
    loops = []
    for _ in range(n):
        T = 10 ** rng.uniform(-1, 1)
        L = T * 10 ** rng.uniform(-2, 0.5)
        den = [
            (T, 1.0),
            tuple(np.polymul([T, 1.0], [rng.uniform(0.05, 1) * T, 1.0])),
            (T, 1.0, 0.0),
            (T, -1.0),
        ][rng.choice(4, p=[0.4, 0.4, 0.1, 0.1])]
        kp = min(0.5 * T / L, 20.0) * 10 ** rng.uniform(-0.7, 0.7)
        ki = kp / (min(T, 8 * L) * 10 ** rng.uniform(-0.5, 0.5))
        if rng.random() < 0.5:
            controller = Controller(kp=kp, ki=ki)
        else:
            kd = 0.4 * kp * L * 10 ** rng.uniform(-0.5, 0.5)
            controller = Controller(kp=kp, ki=ki, kd=kd, Tf=0.1 * kd / kp)
        loops.append((Plant((1.0,), den, L), controller))
    return loops


def assert_counts_agree(plant: Plant, controller: Controller, roots: np.ndarray) -> None:
    """On every line between two listed real parts the Nyquist count is the number of listed
    roots right of it (the list is complete down to its last real part); on the imaginary
    axis too, or at least the listed ones when all of them are unstable."""
    levels = np.unique(roots.real)[::-1]
    for sigma in 0.5 * (levels[:-1] + levels[1:]):
        assert unstable_count(plant, controller, sigma) == np.sum(roots.real > sigma)
    unstable = unstable_count(plant, controller)
    assert unstable == np.sum(roots.real > 0) or (unstable > len(roots) and levels[-1] > 0)


@pytest.mark.parametrize("delay", [0.0, 0.2])
@pytest.mark.parametrize("gap", [2e-7, 2e-6])
def test_a_line_beside_a_nearly_cancelled_pole_counts_the_root_beside_it(
    delay: float, gap: float
) -> None:
    """A PI zero `gap` right of the pole of 1/(5s + 1) leaves a closed-loop root beside it,
    and a line 1e-9 right of the pole (an open-loop pole on it, indented round) has that root
    right of it: |L| is large on the indentation's circle and still 1 + L = 0 inside it, so
    only the winding of 1 + L round the whole circle proves it empty. Without delay the
    roots are python-control's closed-loop poles; with one, ``rightmost_roots``."""
    plant = Plant((1.0,), (5.0, 1.0), delay)
    kp = 12.0
    controller = Controller(kp=kp, ki=kp * (0.2 - gap))
    if delay:
        roots = rightmost_roots(*characteristic(plant, controller), count=6, time_unit=5.2)
    else:
        loop = ct.feedback(ct.tf([kp, kp * (0.2 - gap)], [1.0, 0.0]) * ct.tf([1.0], [5.0, 1.0]))
        roots = np.asarray(loop.poles())
    assert np.any((roots.real > -0.2) & (roots.real < -0.2 + 2 * gap))
    sigma = -0.2 + 1e-9
    assert unstable_count(plant, controller, sigma) == np.sum(roots.real > sigma)


def test_rightmost_roots_and_the_nyquist_count_agree_on_random_loops() -> None:
    verdicts = set()
    for plant, controller in random_loops(seed=2026, n=80):
        P, Q, L = characteristic(plant, controller)
        roots = rightmost_roots(P, Q, L, count=6, time_unit=plant.time_unit)
        assert len(roots) >= 6
        assert_roots_of_chi(P, Q, L, roots)
        assert_counts_agree(plant, controller, roots)
        verdicts.add(bool(roots[0].real < 0))
    assert verdicts == {True, False}


def test_the_computation_is_scale_free() -> None:
    """The same loop in seconds and in hours: the roots in their own units agree."""
    roots, counts = [], []
    for unit in (1.0, 3600.0):
        plant = Plant((1.0,), (2 * unit**2, 3 * unit, 1.0), 0.7 * unit)
        controller = Controller(kp=0.8, ki=0.3 / unit, kd=0.2 * unit, Tf=0.02 * unit)
        roots.append(roots_of(plant, controller) * unit)
        counts.append([unstable_count(plant, controller, s / unit) for s in (0.0, -0.4, -0.6)])
    assert_allclose(roots[1], roots[0], rtol=1e-9)
    assert counts[1] == counts[0]


def test_a_neutral_loop_lists_the_roots_right_of_its_chains() -> None:
    """A biproper plant (s/2 + 1)/(s + 1)·e^{-s} under PI: deg Q = deg P, and far out
    e^{-sL} → -p_n/q_n = -1/0.6 puts infinitely many roots near s = (ln 0.6 - jπ(2k + 1))/L
    (Newton from there finds them); the Nyquist count is finite right of that line and
    refuses left of it."""
    plant = Plant((0.5, 1.0), (1.0, 1.0), 1.0)
    controller = Controller(kp=1.2, ki=0.4)
    P, Q, L = characteristic(plant, controller)
    chain = neutral_abscissa(P, Q, L)
    assert_allclose(chain, math.log(1.2 * 0.5) / L, rtol=1e-12)

    def chi(s: complex) -> complex:
        return complex(np.polyval(P, s) + np.polyval(Q, s) * np.exp(-s * L))

    def slope(s: complex) -> complex:
        return complex(
            np.polyval(np.polyder(P), s)
            + (np.polyval(np.polyder(Q), s) - L * np.polyval(Q, s)) * np.exp(-s * L)
        )

    far = [newton(chi, (math.log(0.6) - 1j * math.pi * (2 * k + 1)) / L, slope) for k in (10, 40)]
    distance = [abs(s.real - chain) for s in far]
    assert distance[1] < distance[0] < 1e-2
    roots = rightmost_roots(P, Q, L, count=3)
    assert len(roots) == 3
    assert_roots_of_chi(P, Q, L, roots)
    assert np.all(roots.real > chain)
    assert_counts_agree(plant, controller, roots)
    assert unstable_count(plant, controller, chain + 0.01) >= len(roots)
    with pytest.raises(ValueError, match="infinitely many"):
        unstable_count(plant, controller, chain - 0.01)


def test_a_neutral_loop_with_its_chains_right_of_the_line_is_reported() -> None:
    plant = Plant((0.5, 1.0), (1.0, 1.0), 1.0)
    controller = Controller(kp=2.5, ki=0.4)  # |q_n/p_n| = 1.25
    P, Q, L = characteristic(plant, controller)
    assert_allclose(neutral_abscissa(P, Q, L), math.log(1.25), rtol=1e-12)
    with pytest.raises(ValueError, match="neutral"):
        rightmost_roots(P, Q, L)
    with pytest.raises(ValueError, match=">= 1"):
        unstable_count(plant, controller)


def test_an_improper_loop_with_delay_is_refused() -> None:
    """A biproper plant under an ideal PD: deg Q > deg P, roots with Re s → +∞."""
    plant = Plant((0.5, 1.0), (1.0, 1.0), 0.3)
    controller = Controller(kp=1.0, kd=0.2)
    P, Q, L = characteristic(plant, controller)
    with pytest.raises(ValueError, match="advanced"):
        rightmost_roots(P, Q, L)
    with pytest.raises(ValueError, match="improper"):
        unstable_count(plant, controller)
