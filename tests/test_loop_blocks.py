"""The verifier's blocks: the circles round root clusters, a slow mode continued in closed
form after a shortened simulation, against exact integrals, and a stiff loop's step
coarsened after its first delays, against the uniform step halved."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from tuner.systems.loop import blocks as bl
from tuner.systems.loop import verification as V
from tuner.systems.loop.plant import Controller, Plant
from tuner.systems.loop.roots import rightmost_roots
from tuner.vocabulary import StepErrorObjective


def test_a_circle_is_clear_of_the_other_roots_not_of_its_own() -> None:
    """A root that rounding to 15 decimals moves was once counted among the others, and
    its circle shrank to 1e-16: no root inside it."""
    root = np.array([-0.014628977341938864 + 0j])
    other = np.array([-0.3 + 0.1234567890123456789j])
    (circle,) = bl.circles(root, other, 1.0)
    assert circle.radius == pytest.approx(1e-3 * (abs(root[0]) + 1.0))
    chi = lambda s: ((s - root[0]) * (s - other[0]), 2 * s - root[0] - other[0])  # noqa: E731
    assert_allclose(bl.roots_in(chi, circle), root, rtol=1e-12)


def _cut(plant: Plant, c: Controller, load: bool) -> tuple[bl.Blocks, V._Cut, float, float]:
    """The blocks, the cut of the IAE's simulation, its full horizon and the step h of the
    simulation over it."""
    b = bl.blocks(plant, c)
    N, D, Nc, Dc = b.polynomials()
    roots = rightmost_roots(np.polymul(D, Dc), np.polymul(N, Nc), plant.delay, 6)
    objective = StepErrorObjective(name="iae", input="load" if load else "setpoint")
    horizon = V.horizon_of(b, objective, -roots[0].real)
    h = bl.simulate(b, load, horizon)[0].step
    cut = V._cut(plant, c, roots, objective, horizon, h)
    assert cut is not None
    return b, cut, horizon, h


@pytest.mark.parametrize("ki", [0.01, 0.002])
def test_a_slow_mode_continues_the_simulation_in_closed_form(ki: float) -> None:
    """A PI's slow integral on 1/(100s + 1)·e^{-s}: a real root near -ki/kp, 100 to 500
    times slower than the next. The simulation is cut where the others have decayed and
    the slow mode continues it: the load step's error keeps its sign, so its IAE is its
    IE, 1/ki exactly (the integral action's identity); its ISE and ITAE are those of the
    simulation over the whole horizon (a different computation, 60-300 times longer)."""
    plant, c = Plant(num=(1.0,), den=(100.0, 1.0), delay=1.0), Controller(kp=10.0, ki=ki)
    b, cut, horizon, h = _cut(plant, c, load=True)
    assert cut.count == 1 and cut.horizon * 50 <= horizon
    whole = bl.simulate_at(b, True, horizon, h)
    assert np.all(whole.e <= 0)  # one sign: IAE = |IE|
    assert_allclose(cut.integral(plant, c, b, True, "iae"), 1 / ki, rtol=1e-7)
    for name in ("ise", "itae"):
        whole_value = bl.extrapolated(b, True, horizon, h, name)
        assert_allclose(cut.integral(plant, c, b, True, name), whole_value, rtol=2e-5)


def test_a_cancelled_mode_leaves_no_tail() -> None:
    """The PI's zero on the plant's pole: the closed loop keeps the root -1/T, and the
    set-point error has no residue there. The tail adds nothing; the IAE is the
    simulation's over the whole horizon."""
    T = 50.0
    plant = Plant(num=(2.0,), den=(T, 1.0), delay=0.5)
    c = Controller(kp=5.0, ki=5.0 / T)
    b, cut, horizon, h = _cut(plant, c, load=False)
    tail = cut.tail(plant, c, b, False, cut.horizon)
    assert tail is not None
    assert tail["iae"] <= 1e-12
    whole_value = bl.extrapolated(b, False, horizon, h, "iae")
    assert_allclose(cut.integral(plant, c, b, False, "iae"), whole_value, rtol=1e-6)


def test_a_stiff_pids_step_is_coarsened_after_its_first_delays() -> None:
    """A PID's filter 800 times below the delay (1.22·e^{-40s}/s, Tf 0.05, set point): the
    verifier's step resolves Tf, but only the first delays, where the set point's kick
    passes the loop, need it. Coarsened after them (the controller driven by the error
    interpolated over each coarse step, the plant by its output averaged), a tenth of the steps
    give the IAE that the uniform step halved gives (Richardson over h, h/2, h/4)."""
    plant = Plant((1.22,), (1.0, 0.0), 40.0)
    c = Controller(kp=0.006, ki=1.69e-5, kd=0.0969, Tf=0.05)
    b = bl.blocks(plant, c)
    horizon = 3700.0
    pair = bl.simulate(b, False, horizon)
    h = pair[0].step
    coarse = bl.coarsened(
        b, False, horizon, h, "iae", bl.extrapolated(b, False, horizon, h, "iae", pair)
    )
    assert coarse is not None and coarse.ratio >= 64
    assert len(bl.simulate_at(b, False, horizon, h, coarse).t) < 0.1 * len(pair[0].t)
    finer = bl.extrapolated(b, False, horizon, h / 2, "iae")
    assert_allclose(bl.extrapolated(b, False, horizon, h, "iae", coarse=coarse), finer, rtol=2e-6)


@pytest.mark.parametrize("length", [bl.FFT_FROM - 1, bl.FFT_FROM, 3 * bl.FFT_FROM + 5])
def test_a_blocks_outputs_are_its_state_recursion_step_by_step(length: int) -> None:
    """A block of steps at once (by its Toeplitz matrix, or by FFT from FFT_FROM steps) gives
    what the state recursion x+ = A x + B w, z = C x + D w gives one step at a time, for a
    full block and a shorter last one."""
    rng = np.random.default_rng(length)
    A = np.diag([0.999, 0.95, -0.5]) + 0.01 * rng.standard_normal((3, 3))
    block = bl._Sampled(A, rng.standard_normal(3), rng.standard_normal(3), 0.7)
    stepper = bl._Stepper.of(block, length)
    x0 = rng.standard_normal(3)
    for k in (length, length // 2 + 1):
        w = rng.standard_normal(k)
        x, expected = x0.copy(), np.empty(k)
        for i in range(k):
            expected[i] = block.C @ x + block.D * w[i]
            x = A @ x + block.B * w[i]
        assert_allclose(stepper.outputs(x0, w), expected, rtol=0, atol=1e-11)
    w = rng.standard_normal(length)
    assert_allclose(stepper.advance(x0, w), _advanced(block, x0, w))


def _advanced(block: bl._Sampled, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    for value in w:
        x = block.A @ x + block.B * value
    return x
