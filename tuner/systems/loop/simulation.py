"""Step responses of the loop and their integral criteria: a numeric simulation with an exact
dead time, and the same computation as a CasADi function of the gains for the optimiser.

The loop is the plant P(s) = N(s)/D(s)·e^{-sL} under C(s) = kp + ki/s + kd·s/(Tf·s + 1) (its
set point weighted by b and c in a 2-DOF PID) or under a proper rational C(s) = Nc(s)/Dc(s),
with unity feedback, from rest; the input is a unit step of the load d at the plant input
(y = P·(u + d), r = 0, e = -y) or of the set point r (e = r - y).

Method
------
Time is cut into steps of h with the delay a whole number of them, L = m·h. The breakpoints
of a delay loop, the multiples of L where a signal or one of its derivatives may jump (a
direct feedthrough N/D passes the jumps of u on to e, one delay later), are then step
boundaries, and inside a step every signal is smooth.

- The rational part of the loop, from the plant input w(t) = u(t - L) + d(t - L) to e and u
  (the plant's N/D, the integrator, the derivative filter), is advanced over a step exactly:
  for w a cubic over the step, one matrix exponential of the state matrix augmented with the
  cubic's generator (Van Loan) gives the state at the end.
- That cubic is the Hermite interpolant of the controller output u and du/dt at the two ends
  of the step one delay earlier (their one-sided values: no step straddles a breakpoint).
  Its error is at most h⁴/384·max|u⁗|: the method is of fourth order, halving the step
  divides the error by 16.
- Without a delay the loop closes inside the step: a rational system under a constant
  input, advanced by its matrix exponential, exact to rounding. With a direct feedthrough
  (deg N = deg D) u is then given by an algebraic loop, solved once: the loop's feedthrough
  is divided by 1 + C(∞)·P(∞), and is refused where that is 0.
- The integrals: on each step the error is the Hermite cubic of e and de/dt at its ends.
  ∫e and ∫e² are exact for it; ∫|e| and ∫t·|e| are exact on its lobes, a sign change
  between the ends located by four Newton steps on the cubic from the secant root (to
  rounding unless the cubic is far from straight, and a lobe's area moves only to second
  order with its end). Also of fourth order. A cubic that dips through zero and back
  within one step (no sign change at its ends) is taken as one lobe: an error of twice
  that sliver, negligible on a step that resolves the response.
- So |e| needs no smoothing: ∫|e| is as smooth in the gains as the exact one, C¹ (its
  gradient ∫sign(e)·∂e/∂k is continuous while the crossings are simple). When a crossing
  moves from one step into the next, the area of the vanishing lobe goes to zero
  quadratically, so value and gradient pass over continuously; a trapezoid of |e| would
  have a kink there, a jump of 2h·|∂e/∂k| in the gradient.

The matrices of a step come from one symbolic formulation (CasADi SX) for both uses: the
numeric simulation evaluates them and takes SciPy's matrix exponential; the CasADi function
takes a Padé exponential of its own, unrolls a chunk of about 64 steps (whole delays) into
one SX function and maps it over the horizon with ``mapaccum`` (a delay of more than 512
steps, a stiff loop's refined head, in parts that divide it, each delay's parts mapped in
turn): one build per structure, the plant's coefficients, the gains and the step its
inputs. Time inside is in units of the step, which keeps the step's matrices well scaled.

Accuracy and limits
-------------------
On the grids of :func:`grid` (rtol 1e-4) the four criteria of the benchmark loops agree
with solve_ivp by the method of steps to better than 2e-5 (tests/test_loop_simulation.py);
the CasADi function agrees with the numeric simulation to rounding (1e-11). The step has
to resolve the loop's fastest time scales (the filter Tf, fast poles, a kick of the
derivative) where they are excited: after the breakpoints of the first delays (a jump
passes the loop once a delay, smoothed each time). A stiff loop's grid is therefore graded:
its first delays (the head) on a step refined by a power of 2, the rest on a step of up to
one delay (the states rescaled from the one step's time unit to the other's, the plant
input over the first delay after the head taken from the head's controller output at the
rest's step ends). The grid is chosen for given gains, so an optimiser re-checks it at its
optimum. The symbolic exponential needs |G|₁ <= 512, which such a step keeps. The plant
needs a pole (deg D >= 1). With a delay and a direct feedthrough, a jump of u comes back
multiplied by -C(∞)·P(∞) after each delay: the loop is only stable for |C(∞)·P(∞)| < 1.
Speed: bench/loop_simulation.py.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace
from typing import Any, Literal, NamedTuple

import casadi as ca
import numpy as np
from scipy.linalg import expm
from scipy.signal import fftconvolve

from tuner.criteria import companion
from tuner.systems.loop.plant import AnyController, Controller, Plant, Rational
from tuner.verification import powers_applied

__all__ = [
    "GAINS",
    "OBJECTIVES",
    "Form",
    "Grid",
    "OutOfTimeError",
    "Response",
    "Structure",
    "arguments",
    "form_of",
    "gain_vector",
    "grid",
    "objective_function",
    "objectives",
    "response",
    "response_on",
]

Input = Literal["load", "setpoint"]
# "p", "pi", "pd", "pid"; with set-point weights "piw", "pidw"; a rational
# controller of deg Dc = n "tf<n>"
Form = str
ObjectiveName = Literal["iae", "ise", "itae", "ie"]

# the gains of each form, in the order of the CasADi function's ``gains`` input
# (a rational controller's: Nc padded to deg Dc + 1 coefficients, then Dc, descending)
GAINS: dict[str, tuple[str, ...]] = {
    "p": ("kp",),
    "pi": ("kp", "ki"),
    "pd": ("kp", "kd", "Tf"),
    "pid": ("kp", "ki", "kd", "Tf"),
    "piw": ("kp", "ki", "b"),
    "pidw": ("kp", "ki", "kd", "Tf", "b", "c"),
}
OBJECTIVES: tuple[ObjectiveName, ...] = ("iae", "ise", "itae", "ie")

# (w0, h·w0', w1, h·w1') -> (c0, c1, 2·c2, 6·c3) of the cubic c0 + c1·τ + c2·τ² + c3·τ³ on
# τ in [0, 1]: the initial state of its generator v0' = v1, v1' = v2, v2' = v3
HERMITE = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [-6, -4, 6, -2], [12, 6, -12, 6]], dtype=float)
NEWTON_STEPS = 4
PADE_ORDER = 6
# the symbolic exponential: the [6/6] Padé approximant of G/2^10, squared 10 times, is exact
# to rounding for |G|₁ <= 512 (G is the step's generator, in units of the step)
SQUARINGS = 10
BLOCK = 256  # numeric steps summed at once (at most one delay)
AUGMENTED = 32  # a delay of at most this many steps is simulated as states
CHUNK_STEPS = 4096  # ... that many steps at a time
CHUNK = 64  # steps unrolled into one SX function, which mapaccum maps over the horizon
CHUNK_PART = 512  # ... at most this many steps of a longer delay
TAIL = 0.1  # the last tenth of the horizon, where the error should have died out

# the step and horizon chooser
STEP_FRACTION = 1.0  # the first step: the fastest time scale (then halved until accurate)
MIN_DELAY_STEPS = 4  # and at least this many steps to a delay (a power of 2)
SETTLED = 1e-6  # settled: |e - e(∞)| over the last tenth <= SETTLED·max|e|
GROWING = 10.0  # unstable: the last tenth peaks this many times above the first half
MAX_DOUBLINGS = 10
MAX_HALVINGS = 8
MAX_STEPS = 2**19
# a delay loop whose uniform grid would need more steps than this is refined where the
# objectives move (a graded grid: a stiff loop's fast transients follow the first delays)
GRADED_STEPS = 2**13
MAX_REFINEMENTS = 24


class OutOfTimeError(Exception):
    """A grid's search reached its deadline."""


class Response(NamedTuple):
    """Samples of a step response. ``t`` is non-decreasing: a time appears twice at a
    breakpoint (a multiple of the delay), first with the values just before it and then
    just after, since e, u or de/dt may jump there; elsewhere the samples are one step
    apart. At t = 0 the values are those just after the step."""

    t: np.ndarray
    e: np.ndarray  # the error
    u: np.ndarray  # the controller output
    de: np.ndarray  # de/dt


@dataclass(frozen=True)
class Grid:
    """A time grid: ``steps`` steps of ``step``, the delay ``delay_steps`` of them (0: no
    delay); with a delay, ``steps`` is a multiple of ``delay_steps``. The first ``head`` of
    them (whole delays, at most half the steps; only with a delay) are each cut into
    ``refine`` steps: a stiff loop's fast transients (a derivative filter's, a fast pole's)
    follow the breakpoints of the first delays, and die out after a few."""

    step: float
    steps: int
    delay_steps: int
    head: int = 0
    refine: int = 1

    @property
    def horizon(self) -> float:
        return self.step * self.steps

    @property
    def count(self) -> int:
        """The steps simulated."""
        return self.steps + self.head * (self.refine - 1)


@dataclass(frozen=True)
class Structure:
    """What a CasADi objective function is built for (its cache key): the plant's order
    (deg D), the controller's form, the input, the objective and the time grid's step
    counts. Everything numeric (gains, plant coefficients, step) is an input of the function."""

    order: int
    form: Form
    input: Input
    objective: ObjectiveName
    steps: int
    delay_steps: int
    head: int = 0
    refine: int = 1

    @classmethod
    def of(
        cls, plant: Plant, form: Form, input: Input, objective: ObjectiveName, on: Grid
    ) -> Structure:
        return cls(
            len(plant.den) - 1,
            form,
            input,
            objective,
            on.steps,
            on.delay_steps,
            on.head,
            on.refine,
        )


def form_of(controller: AnyController) -> Form:
    """The controller's form: from a PID's nonzero gains "p", "pi", "pd" or "pid" (with "w"
    when its set point is weighted), "tf<deg Dc>" for a rational controller."""
    if isinstance(controller, Rational):
        return f"tf{len(controller.den) - 1}"
    form = "p" + ("i" if controller.ki else "") + ("d" if controller.kd else "")
    return form + "w" if controller.weighted else form


def _gain_count(form: Form) -> int:
    return 2 * int(form[2:]) + 2 if form.startswith("tf") else len(GAINS[form])


def gain_vector(controller: AnyController, form: Form) -> list[float]:
    """The ``gains`` input of :func:`objective_function`'s function for a controller."""
    if isinstance(controller, Rational):
        order = int(form[2:])
        return [0.0] * (order + 1 - len(controller.num)) + [*controller.num, *controller.den]
    return [float(getattr(controller, g)) for g in GAINS[form]]


def _check(plant: Plant, controller: AnyController) -> None:
    if len(plant.den) < 2:
        raise ValueError("plant: the rational part needs at least one pole (deg D >= 1)")
    if len(plant.num) > len(plant.den):
        raise ValueError("plant: improper (deg N > deg D)")
    if plant.delay < 0:
        raise ValueError(f"plant: delay {plant.delay} < 0")
    if isinstance(controller, Controller) and controller.kd and not controller.Tf > 0:
        raise ValueError(
            f"controller: Tf = {controller.Tf}: kd·s/(Tf·s + 1) with Tf <= 0 is improper "
            "(or unstable); a derivative term needs a filter Tf > 0"
        )
    if isinstance(controller, Rational) and len(controller.num) > len(controller.den):
        raise ValueError("controller: improper (deg Nc > deg Dc)")
    if plant.delay == 0 and len(plant.num) == len(plant.den):
        if isinstance(controller, Rational):
            at_infinity = (
                controller.num[0] / controller.den[0] * (len(controller.num) == len(controller.den))
            )
        else:
            at_infinity = controller.kp + (controller.kd / controller.Tf if controller.kd else 0.0)
        feedthrough = at_infinity * (plant.num[0] / plant.den[0])
        if abs(1.0 + feedthrough) < 1e-12:
            raise ValueError(
                "the algebraic loop is ill-posed: 1 + C(∞)·P(∞) = 0 (a direct feedthrough "
                "of the plant and of the controller, no delay)"
            )


def _delay_steps(delay: float, step: float) -> int:
    m = round(delay / step)
    if abs(m * step - delay) > 1e-9 * delay:
        raise ValueError(f"step {step}: the delay {delay} is not a whole number of steps")
    if delay > 0 and m < 1:
        raise ValueError(f"step {step}: longer than the delay {delay}")
    return m


def _padded(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """N and D as coefficient vectors of the same length."""
    num = np.zeros(len(plant.den))
    num[len(plant.den) - len(plant.num) :] = plant.num
    return num, np.array(plant.den, dtype=float)


def _sx(rows: list[list[Any]]) -> ca.SX:
    return ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in rows]))


def _step_matrices(
    form: str, input: str, delayed: bool, gains: ca.SX, num: ca.SX, den: ca.SX, h: ca.SX
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The generator G of one step and the output rows Oe and Ou, in units of the step.

    The loop's states x are the plant's, then the integrator's and the filter's (or a
    rational controller's, in its controllable canonical form). With a delay, ξ = (x, v, 1)
    adds the generator v of the plant input's cubic: ξ(h) = e^G·ξ(0), and Oe maps
    (x, w, h·w', 1) to (e, h·e'). Without a delay, ξ = (x, 1) and Oe maps it. Ou maps
    (e, h·e', x, 1) to (u, h·u'), the controller's own equations; its last column is what
    set-point weights take from u after the step of r.
    """
    n = den.numel() - 1
    lead = den[0]
    # N(λ/h)/D(λ/h), time in steps; Dd = P(∞), the rest strictly proper
    a = [den[i] * h**i / lead for i in range(1, n + 1)]
    b = [num[i] * h**i / lead for i in range(n + 1)]
    Dd = b[0]
    A, C = companion([b[i] - Dd * a[i - 1] for i in range(1, n + 1)], [1.0, *a])
    rational = form.startswith("tf")
    nc = int(form[2:]) if rational else ("i" in form) + ("d" in form)
    nx = n + nc
    M = ca.SX(nx, nx)
    bw = ca.SX(nx, 1)
    br = ca.SX(nx, 1)
    ce = ca.SX(1, nx)  # e = ce·x - Dd·w + r
    q = ca.SX(1, nx)  # u = q·x + Ke·e + u_r·r
    q_slope = ca.SX(1, nx + 2)  # q·x' = q_slope·(e, h·e', x) + slope_r·r
    M[:n, :n] = _sx(A)
    bw[n - 1] = 1.0
    ce[:n] = -_sx([C])
    r = 1.0 if input == "setpoint" else 0.0
    u_r: Any = 0.0
    slope_r: Any = 0.0
    if rational:  # x_c' = A_c·x_c + B_c·e, u = C_c·x_c + D_c·e, time in steps
        Nc, Dc = gains[: nc + 1], gains[nc + 1 :]
        ac = [Dc[j] * h**j / Dc[0] for j in range(1, nc + 1)]
        bc = [Nc[j] * h**j / Dc[0] for j in range(nc + 1)]
        Ke = bc[0]
        Ac, Cc = companion([bc[j] - Ke * ac[j - 1] for j in range(1, nc + 1)], [1.0, *ac])
        M[n:, n:] = _sx(Ac)
        M[nx - 1, :] += ce
        bw[nx - 1], br[nx - 1] = -Dd, 1.0
        q[n:] = _sx([Cc])
        q_slope[0] = Cc[-1]
        q_slope[2 + n :] = _sx([Cc]) @ _sx(Ac)
    else:
        k = {name: gains[j] for j, name in enumerate(GAINS[form])}
        Ke, i = k["kp"], n
        u_r = -k["kp"] * (1.0 - k["b"]) * r if "b" in k else 0.0  # kp·(b·r - y) = kp·e - ...
        if "i" in form:  # z' = e
            M[i, :] = ce
            bw[i], br[i], q[i] = -Dd, 1.0, k["ki"] * h
            q_slope[0] = q[i]
            i += 1
        if "d" in form:  # the filter x_f' = (c·r - y - x_f)/Tf; the D term (kd/Tf)·(c·r - y - x_f)
            g, tf = k["kd"] / k["Tf"], k["Tf"] / h
            lost = (1.0 - k["c"]) * r if "c" in k else 0.0  # c·r - y = e - (1 - c)·r
            M[i, :] = ce / tf
            M[i, i] = -1.0 / tf
            bw[i], br[i], q[i] = -Dd / tf, k.get("c", 1.0) / tf, -g
            q_slope[0] += -g / tf
            q_slope[2 + i] = g / tf
            Ke += g
            u_r, slope_r = u_r - g * lost, g * lost / tf
    Ou = ca.vertcat(
        ca.horzcat(Ke, 0.0, q, u_r),
        ca.horzcat(q_slope + ca.horzcat(0.0, Ke, ca.SX(1, nx)), slope_r),
    )
    if delayed:
        G = ca.SX(nx + 5, nx + 5)
        G[:nx, :nx] = M
        G[:nx, nx] = bw
        G[:nx, nx + 4] = br * r
        for j in range(3):
            G[nx + j, nx + j + 1] = 1.0
        # e = ce·x - Dd·w + r, and its slope ce·x' - Dd·w'
        Oe = _sx([[ce, -Dd, 0.0, r], [ce @ M, ce @ bw, -Dd, r * (ce @ br)]])
        return G, Oe, Ou
    # the loop closed, w = u + d, solved for w: w = s·(qe·x + Ke·r + u_r + d)
    d = 1.0 - r
    s = 1.0 / (1.0 + Ke * Dd)
    wx, w0 = s * (q + Ke * ce), s * (Ke * r + u_r + d)
    Acl, bcl = M + bw @ wx, bw * w0 + br * r
    G = _sx([[Acl, bcl], [ca.SX(1, nx), 0.0]])
    c, c0 = ce - Dd * wx, r - Dd * w0
    Oe = _sx([[c, c0], [c @ Acl, c @ bcl]])
    return G, Oe, Ou


@functools.cache
def _matrices(form: str, input: str, delayed: bool, order: int) -> ca.Function:
    """(gains, num, den, step) -> (G, Oe, Ou) of :func:`_step_matrices`."""
    gains = ca.SX.sym("gains", _gain_count(form))
    num, den = ca.SX.sym("num", order + 1), ca.SX.sym("den", order + 1)
    h = ca.SX.sym("step")
    return ca.Function(
        "step_matrices",
        [gains, num, den, h],
        _step_matrices(form, input, delayed, gains, num, den, h),
    )


class _Ops(NamedTuple):
    """The elementwise operations of the integrals: CasADi's (symbolic) or numpy's."""

    where: Any
    abs: Any
    min: Any
    max: Any


SYMBOLIC = _Ops(ca.if_else, ca.fabs, ca.fmin, ca.fmax)
NUMERIC = _Ops(np.where, np.abs, np.minimum, np.maximum)


def _pieces(
    t0: Any, h: Any, e0: Any, d0: Any, e1: Any, d1: Any, ops: _Ops = SYMBOLIC
) -> dict[str, Any]:
    """∫e, ∫e², ∫|e|, ∫t·|e| over [t0, t0 + h] of the cubic with e0, d0 = h·de/dt at the
    start and e1, d1 at the end (CasADi ops: DM vectors of pieces, or SX scalars)."""
    c0, c1 = e0, d0
    c2 = -3.0 * e0 - 2.0 * d0 + 3.0 * e1 - d1
    c3 = 2.0 * e0 + d0 - 2.0 * e1 + d1

    def Q0(x: Any) -> Any:  # ∫_0^x p
        return x * (c0 + x * (c1 / 2 + x * (c2 / 3 + x * c3 / 4)))

    def Q1(x: Any) -> Any:  # ∫_0^x τ·p(τ) dτ
        return x * x * (c0 / 2 + x * (c1 / 3 + x * (c2 / 4 + x * c3 / 5)))

    def W(x: Any) -> Any:  # ∫ t·e over the first x of the step, per h
        return t0 * Q0(x) + h * Q1(x)

    square = (
        c0 * c0
        + c0 * c1
        + (2 * c0 * c2 + c1 * c1) / 3
        + (c0 * c3 + c1 * c2) / 2
        + (2 * c1 * c3 + c2 * c2) / 5
        + c2 * c3 / 3
        + c3 * c3 / 7
    )
    cross = e0 * e1 < 0
    secant = ops.where(cross, e1 - e0, 1.0)  # never 0
    x = ops.where(cross, e0, 0.5) / ops.where(cross, e0 - e1, 1.0)
    for _ in range(NEWTON_STEPS):
        slope = c1 + x * (2 * c2 + 3 * x * c3)
        slope = ops.where(slope * secant > 0, slope, secant)  # downhill towards the root
        x = ops.min(ops.max(x - (c0 + x * (c1 + x * (c2 + x * c3))) / slope, 0.0), 1.0)
    one = ops.where(cross, ops.abs(Q0(x)) + ops.abs(Q0(1.0) - Q0(x)), ops.abs(Q0(1.0)))
    t_one = ops.where(cross, ops.abs(W(x)) + ops.abs(W(1.0) - W(x)), ops.abs(W(1.0)))
    return {"ie": h * Q0(1.0), "ise": h * square, "iae": h * one, "itae": h * t_one}


def objectives(t: np.ndarray, e: np.ndarray, de: np.ndarray | None = None) -> dict[str, float]:
    """The integral criteria of sampled errors over [t[0], t[-1]].

    Parameters
    ----------
    t : array
        Non-decreasing sample times; a repeated time is a jump (its two samples are the
        values before and after it).
    e : array
        The error at the samples.
    de : array, optional
        de/dt at the samples: each interval is then the cubic Hermite interpolant (fourth
        order, as :func:`response` gives them); without it, the straight line (second order).

    Returns
    -------
    dict
        ``iae`` = ∫|e|, ``ise`` = ∫e², ``itae`` = ∫t·|e| (each exact for the interpolant, a
        sign change located within its interval) and ``ie`` = |∫e|.
    """
    t, e = np.asarray(t, dtype=float), np.asarray(e, dtype=float)
    h = np.diff(t)
    if np.any(h < 0):
        raise ValueError("t must be non-decreasing")
    if de is None:
        d0 = d1 = np.diff(e)
    else:
        de = np.asarray(de, dtype=float)
        d0, d1 = h * de[:-1], h * de[1:]
    pieces = _pieces(t[:-1], h, e[:-1], d0, e[1:], d1, NUMERIC)
    out = {name: float(np.sum(value)) for name, value in pieces.items()}
    out["ie"] = abs(out["ie"])
    return out


def _rescaled(form: Form, order: int, ratio: float) -> np.ndarray:
    """The factors that take the loop's states from a step h to a step ratio·h. Time runs
    in units of the step, so state i of a controllable canonical form of order n scales as
    h^(i - n) (it is the i-th derivative in that time of the solution of D(d/dτ)ξ = w, D
    monic), the integrator's (of e) as 1/h, the filter's (of e) not at all."""
    powers = list(range(-order, 0))
    if form.startswith("tf"):
        powers += range(-int(form[2:]), 0)
    else:
        powers += [-1] * ("i" in form) + [0] * ("d" in form)
    return float(ratio) ** np.array(powers, dtype=float)


def _run(
    plant: Plant,
    controller: AnyController,
    input: Input,
    step: float,
    steps: int,
    history: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(e, h·e', u, h·u') at the start and at the end of every step, the delay's steps and
    the loop's state at the end. From rest by default; with a delay, a continuation from the
    state x0 with ``history`` the plant input (w, h·w' at both ends) of the first delay's
    steps (rows)."""
    _check(plant, controller)
    form = form_of(controller)
    m = _delay_steps(plant.delay, step)
    num, den = _padded(plant)
    gains = gain_vector(controller, form)
    G, Oe, Ou = (
        np.array(v) for v in _matrices(form, input, m > 0, len(den) - 1)(gains, num, den, step)
    )
    E = expm(G)
    nx = len(G) - (5 if m else 1)

    def outputs(x: np.ndarray, w: np.ndarray | None) -> np.ndarray:
        """Rows (e, h·e', u, h·u') of states x (rows) and plant inputs w (w, h·w')."""
        ones = np.ones((len(x), 1))
        e = np.hstack([x, w, ones] if w is not None else [x, ones]) @ Oe.T
        return np.hstack([e, np.hstack([e, x, ones]) @ Ou.T])

    if not m:  # x_k = x∞ + Φ^k (x_0 - x∞), x_0 = 0
        Phi, offset = E[:nx, :nx], E[:nx, nx]
        x_inf = np.linalg.solve(np.eye(nx) - Phi, offset)
        states = x_inf - powers_applied(Phi, x_inf, steps + 1).T
        values = outputs(states, None)
        return values[:-1], values[1:], m, states[-1]

    Phi, Gam, offset = E[:nx, :nx], E[:nx, nx : nx + 4] @ HERMITE, E[:nx, nx + 4]
    load = np.array([1.0, 0.0, 1.0, 0.0]) if input == "load" else np.zeros(4)
    if history is None:  # nothing reaches the plant before t = L
        history = np.zeros((m, 4))
    if x0 is None:
        x0 = np.zeros(nx)
    if m <= AUGMENTED:
        X, W = _augmented(Phi, Gam, offset, Oe, Ou, load, m, steps, history, x0)
        return outputs(X[:-1], W[:, :2]), outputs(X[1:], W[:, 2:]), m, X[-1]
    # Within one delay the plant input is known (the controller's output one delay earlier):
    # the steps of a block of at most m are x_(j+1) = Φ x_j + Γ w_j + offset, summed at once
    block = min(m, BLOCK)
    powers = _powers(Phi, block + 1)  # Φ^0 ... Φ^block
    start, end = np.empty((steps, 4)), np.empty((steps, 4))
    x = x0
    for k0 in range(0, steps, block):
        k1 = min(k0 + block, steps)
        n = k1 - k0
        late = np.arange(k0, k1) >= m  # the first delay's plant input is the history
        w = np.zeros((n, 4))
        w[~late] = history[k0 : min(k1, m)]
        if late.any():
            earlier = np.arange(k0, k1)[late] - m
            w[late] = np.hstack([start[earlier, 2:], end[earlier, 2:]]) + load
        driven = w @ Gam.T + offset
        # X_j = Φ^j x + Σ_(i<j) Φ^(j-1-i) driven_i, j = 0 .. n
        forced = fftconvolve(powers[:n], driven[:, None, :], axes=0)[:n].sum(axis=2)
        X = powers[: n + 1] @ x
        X[1:] += forced
        start[k0:k1] = outputs(X[:-1], w[:, :2])
        end[k0:k1] = outputs(X[1:], w[:, 2:])
        x = X[-1]
    return start, end, m, x


def _augmented(
    Phi: np.ndarray,
    Gam: np.ndarray,
    offset: np.ndarray,
    Oe: np.ndarray,
    Ou: np.ndarray,
    load: np.ndarray,
    m: int,
    steps: int,
    history: np.ndarray,
    x0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """A short delay (m steps) as states: (x_k for k = 0 .. steps, w_k for each step).

    The step records q_j = (u, h·u' at the start of step j, the same at its end) + load are
    linear in (x_j, w_j), and w_k = q_(k-m) (the history for k < m); with the last m
    records in the state, z = (x, q_(k-1), ..., q_(k-m), 1) follows z_(k+1) = A z_k, which
    sampled powers of A give in about 2·sqrt(steps) matrix products."""
    nx = len(Phi)
    # the outputs (e, h·e', u, h·u') = Mx·x + Mw·(w, h·w') + Mc
    Oe_x, Oe_w, Oe_c = Oe[:, :nx], Oe[:, nx : nx + 2], Oe[:, nx + 2]
    Ou_e, Ou_x, Ou_c = Ou[:, :2], Ou[:, 2:-1], Ou[:, -1]
    Mx, Mw, Mc = Ou_e @ Oe_x + Ou_x, Ou_e @ Oe_w, Ou_e @ Oe_c + Ou_c  # their u rows
    zero = np.zeros((2, 2))
    Ax = np.vstack([Mx, Mx @ Phi])
    Aw = np.vstack([np.hstack([Mw, zero]), Mx @ Gam + np.hstack([zero, Mw])])
    ac = np.r_[Mc, Mx @ offset + Mc] + load
    dim = nx + 4 * m + 1
    last = slice(nx + 4 * (m - 1), nx + 4 * m)
    A = np.zeros((dim, dim))
    A[:nx, :nx], A[:nx, last], A[:nx, -1] = Phi, Gam, offset
    A[nx : nx + 4, :nx], A[nx : nx + 4, last], A[nx : nx + 4, -1] = Ax, Aw, ac
    for j in range(1, m):  # the records shift by one slot a step
        A[nx + 4 * j : nx + 4 * (j + 1), nx + 4 * (j - 1) : nx + 4 * j] = np.eye(4)
    A[-1, -1] = 1.0
    z = np.r_[x0, history[::-1].ravel(), 1.0]  # slot j holds q_(-j) = w_(m-j)
    X, W = np.empty((steps + 1, nx)), np.empty((steps + 1, 4))
    for k0 in range(0, steps + 1, CHUNK_STEPS):  # a chunk at a time: dim × CHUNK_STEPS
        n = min(CHUNK_STEPS, steps + 1 - k0)
        trajectory = powers_applied(A, z, n + 1)
        X[k0 : k0 + n], W[k0 : k0 + n] = trajectory[:nx, :n].T, trajectory[last, :n].T
        z = trajectory[:, n]
    return X, W[:-1]


def _powers(Phi: np.ndarray, n: int) -> np.ndarray:
    """Φ^0 ... Φ^(n-1), shape (n, nx, nx), by doubling."""
    out = np.empty((n, len(Phi), len(Phi)))
    out[0] = np.eye(len(Phi))
    done = 1
    while done < n:
        jump = out[done - 1] @ Phi  # Φ^done
        take = min(done, n - done)
        out[done : done + take] = out[:take] @ jump
        done += take
    return out


def response(
    plant: Plant, controller: AnyController, input: Input, horizon: float, step: float | None = None
) -> Response:
    """The step response of the loop, simulated with the delay exact.

    Parameters
    ----------
    plant, controller : Plant, Controller
        The loop (a derivative term needs its filter, Tf > 0).
    input : {"load", "setpoint"}
        The unit step: of the load at the plant input, or of the set point.
    horizon : float
        The end of the simulation, rounded up to a whole number of steps.
    step : float, optional
        The step; with a delay it must divide it. Default: :func:`grid`'s for this horizon.

    Returns
    -------
    Response
        (t, e, u, de): the error, the controller output and de/dt at the samples.
    """
    if step is None:
        on = grid(plant, controller, input, horizon)
        if on.head:
            return response_on(plant, controller, input, on)
        step = on.step
    steps = math.ceil(horizon / step - 1e-9)
    start, end, m, _ = _run(plant, controller, input, step, steps)
    return _samples(start, end, m, step, 0.0)


def response_on(plant: Plant, controller: AnyController, input: Input, on: Grid) -> Response:
    """The step response on a grid: its refined head, then the rest continued from there."""
    if not on.head:
        return response(plant, controller, input, on.horizon, on.step)
    R, m = on.refine, on.delay_steps
    start, end, _, x = _run(plant, controller, input, on.step / R, on.head * R)
    # the plant input over the first delay after the head: the controller's output over the
    # head's last delay, at the ends of its steps of the rest (slopes per step of the rest)
    first = (on.head - m + np.arange(m)) * R
    load = np.array([1.0, 0.0, 1.0, 0.0]) if input == "load" else np.zeros(4)
    records = np.hstack([start[first, 2:], end[first + R - 1, 2:]])
    history = records * np.array([1.0, R, 1.0, R]) + load
    x = x * _rescaled(form_of(controller), len(plant.den) - 1, R)
    rest = _run(plant, controller, input, on.step, on.steps - on.head, history, x)
    head = _samples(start, end, m * R, on.step / R, 0.0)
    tail = _samples(rest[0], rest[1], m, on.step, on.head * on.step)
    return Response(*(np.concatenate(pair) for pair in zip(head, tail, strict=True)))


def _samples(start: np.ndarray, end: np.ndarray, m: int, step: float, t0: float) -> Response:
    """The samples of steps of ``step`` from t0 (their records from :func:`_run`)."""
    steps = len(start)
    t = t0 + step * np.arange(steps + 1)
    values = np.vstack([start, end[-1:]])
    if m:  # at a breakpoint, the value before it too
        jumps = np.arange(m, steps, m)
        values = np.insert(values, jumps, end[jumps - 1], axis=0)
        t = np.insert(t, jumps, t[jumps])
    return Response(t, values[:, 0], values[:, 2], values[:, 1] / step)


def _final_error(plant: Plant, controller: AnyController, input: Input) -> float:
    """e(∞) by the final value theorem (nan if the loop has a pole at 0, so is not stable)."""
    characteristic = np.polyadd(
        np.polymul(plant.den, controller.den), np.polymul(plant.num, controller.num)
    )
    if input == "load":
        error = -np.polymul(plant.num, controller.den)
    else:
        error = np.polymul(plant.den, controller.den)
    at_0 = float(characteristic[-1])
    return float(error[-1]) / at_0 if at_0 != 0 else math.nan


def _nice(x: float) -> int:
    """The least of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... that is >= x (few distinct grids)."""
    k = 1
    while True:
        for n in (k, 3 * k // 2):
            if n >= x:
                return n
        k *= 2


def grid(
    plant: Plant,
    controller: AnyController,
    input: Input,
    horizon: float | None = None,
    rtol: float = 1e-4,
    accurate: tuple[str, ...] = OBJECTIVES,
    deadline: float = math.inf,
    unit: float | None = None,
) -> Grid:
    """A step and a horizon for the loop: the error settled by the end, the objectives
    ``accurate`` (all four by default) to about ``rtol``, the delay a whole number of steps.

    The first step is the fastest time scale (the delay, the plant's poles, and without a
    delay the closed loop's poles), and at least four steps to a delay. Unless given, the
    horizon starts at 10 time units of the plant and doubles until |e - e(∞)| over its last
    tenth is below 1e-6 of max|e| (e(∞) by the final value theorem: nonzero for a loop
    without integral action). Then the step halves until the objectives ``accurate`` at the
    step and at half of it differ by at most ``rtol`` (of ∫e² for ISE, of ∫t|e| for ITAE, of
    ∫|e| for IAE and IE; ISE and ITAE usually ask for the finest step); fourth order makes
    the error at the step about a fifteenth of that difference. The counts come from a short
    ladder (1, 2, 3, 4, 6, 8, 12, ...; the delay's a power of 2), so that loops alike share a
    CasADi structure.

    Parameters
    ----------
    plant, controller : Plant, Controller
        The loop, which must be stable.
    input : {"load", "setpoint"}
        The step.
    horizon : float, optional
        The caller's horizon, not extended (with a delay, rounded up to a whole number of
        delays on the ladder).
    rtol : float
        The accuracy asked of the objectives.
    accurate : tuple of str
        Which of "iae", "ise", "itae", "ie" must meet ``rtol``.
    deadline : float
        A ``time.monotonic()`` instant: no simulation of the search starts after it.
    unit : float, optional
        The time unit the first horizon is ten of (the plant's by default): shorter for a
        loop whose controller cancels the plant's slow pole, which then never shows.

    Returns
    -------
    Grid
        The step, the number of steps and the delay's number of steps.

    Raises
    ------
    ValueError
        The loop is unstable, or its error has not settled by 2^9 times the first horizon,
        or the objectives have not converged after 8 halvings of the step or by 2^19 steps.
    OutOfTimeError
        The deadline came first.
    """
    _check(plant, controller)
    L = plant.delay
    # not the derivative filter's Tf: it is usually far faster than the loop, and the
    # halving below refines the step where its transient matters
    scales = [1.0 / abs(p) for p in plant.poles if abs(p) > 0]
    if L > 0:
        scales.append(L)
    else:
        form = form_of(controller)
        gains = gain_vector(controller, form)
        G = _matrices(form, input, False, len(plant.den) - 1)(gains, *_padded(plant), 1.0)[0]
        poles = np.linalg.eigvals(np.array(G)[:-1, :-1])
        if np.any(poles.real >= 0):
            raise ValueError("the closed loop is unstable (a pole with Re >= 0)")
        scales += [1.0 / abs(p) for p in poles]
    fast = STEP_FRACTION * min(scales, default=plant.time_unit)

    def on(length: float, step: float) -> Grid:
        if L > 0:
            m = max(MIN_DELAY_STEPS, 2 ** math.ceil(math.log2(L / step - 1e-9)))
            return Grid(L / m, _nice(length / L) * m, m)
        steps = _nice(length / step)
        return Grid(length / steps, steps, 0)

    def simulate(g: Grid) -> Response:
        if time.monotonic() >= deadline:
            raise OutOfTimeError(f"the grid's search reached its deadline at {g.count} steps")
        if g.count > MAX_STEPS:
            raise ValueError(f"the loop needs more than {MAX_STEPS} steps")
        with np.errstate(over="ignore", invalid="ignore"):
            return response_on(plant, controller, input, g)

    def criteria(g: Grid) -> dict[str, float]:
        r = simulate(g)
        return objectives(r.t, r.e, r.de)

    def moved(coarse: dict[str, float], fine: dict[str, float]) -> float:
        """The largest change of the objectives ``accurate``, relative."""
        scale = {"iae": fine["iae"], "ise": fine["ise"], "itae": fine["itae"], "ie": fine["iae"]}
        return max(abs(coarse[k] - fine[k]) / scale[k] for k in accurate)

    def graded(g: Grid, coarse: dict[str, float]) -> Grid:
        """The grid refined where the objectives move most for the steps it adds: the
        head's step halved (a head of two delays to begin with: a transient in the first is
        felt by the plant in the second), the head doubled, or the
        rest's step halved (the head's kept), until none of them moves the objectives by
        more than a quarter of rtol (the three errors add up, and the first steps of the
        rest are not yet where a change is fifteen times the error)."""
        for _ in range(MAX_REFINEMENTS):
            m = g.delay_steps
            options = [replace(g, head=g.head or 2 * m, refine=2 * g.refine)]
            if g.head and 4 * g.head <= g.steps:
                options.append(replace(g, head=2 * g.head))
            finer = g.refine > 2
            options.append(
                Grid(g.step / 2, 2 * g.steps, 2 * m, 2 * g.head * finer, max(g.refine // 2, 1))
            )
            found = [(moved(coarse, J), o, J) for o in options for J in [criteria(o)]]
            if max(change for change, _, _ in found) <= rtol / 4:
                return g
            _, g, coarse = max(found, key=lambda f: f[0] / (f[1].count - g.count))
        raise ValueError(f"the objectives did not converge to rtol = {rtol} on a graded grid")

    length = horizon if horizon is not None else 10.0 * (unit or plant.time_unit)
    final = _final_error(plant, controller, input)
    for _ in range(MAX_DOUBLINGS if horizon is None else 1):
        g = on(length, fast)
        r = simulate(g)
        last = r.t >= (1 - TAIL) * r.t[-1]
        tail = float(np.max(np.abs(r.e[last] - final)))
        first = float(np.max(np.abs(r.e[r.t <= r.t[-1] / 2])))
        if not np.isfinite(tail) or tail > GROWING * first:
            raise ValueError("the closed loop is unstable (its error grows)")
        if horizon is not None or tail <= SETTLED * float(np.max(np.abs(r.e))):
            break
        length *= 2
    else:
        raise ValueError(f"the error has not settled within {g.horizon:g} (a slow loop?)")
    length = g.horizon
    coarse = objectives(r.t, r.e, r.de)
    for _ in range(MAX_HALVINGS):
        fine_grid = on(length, g.step / 2)
        if L > 0 and fine_grid.steps > GRADED_STEPS:  # from a step of one delay
            coarsest = Grid(L, g.steps // g.delay_steps, 1)
            return graded(coarsest, criteria(coarsest))
        fine = criteria(fine_grid)
        if moved(coarse, fine) <= rtol:
            return g
        g, coarse = fine_grid, fine
    raise ValueError(f"the objectives did not converge to rtol = {rtol} by step {g.step:g}")


def arguments(plant: Plant, controller: AnyController, form: Form, on: Grid) -> dict[str, Any]:
    """The numeric inputs of :func:`objective_function`'s function for this loop and grid
    (the optimiser puts its own symbols in place of ``gains``)."""
    if _delay_steps(plant.delay, on.step) != on.delay_steps:
        raise ValueError(f"the grid's delay is {on.delay_steps} steps, not the plant's")
    num, den = _padded(plant)
    gains = np.array(gain_vector(controller, form))
    return {"gains": gains, "num": num, "den": den, "step": on.step}


def _sx_expm(G: ca.SX) -> ca.SX:
    """e^G by scaling and squaring of the [6/6] Padé approximant (symbolic)."""
    n = G.shape[0]
    X = G / 2.0**SQUARINGS
    c, power = 1.0, ca.SX.eye(n)
    N, D = ca.SX.eye(n), ca.SX.eye(n)
    for k in range(1, PADE_ORDER + 1):
        c *= (PADE_ORDER - k + 1) / (k * (2 * PADE_ORDER - k + 1))
        power = power @ X
        N += c * power
        D += (-1) ** k * c * power
    E = ca.solve(D, N)
    for _ in range(SQUARINGS):
        E = E @ E
    return E


def _chunk(steps: int, delay_steps: int) -> int:
    """Steps unrolled into one SX function: whole delays, dividing the steps, near CHUNK;
    of a delay longer than CHUNK_PART steps, the largest part of it up to CHUNK_PART that
    divides it (a refined head's delay of thousands of steps, unrolled whole, took seconds
    to build and to differentiate)."""
    unit = max(delay_steps, 1)
    if unit > CHUNK_PART:
        return max(d for d in range(1, CHUNK_PART + 1) if unit % d == 0)
    blocks = steps // unit
    size = max(CHUNK // unit, 1)
    return unit * max(d for d in range(1, size + 1) if blocks % d == 0)


@functools.cache
def objective_function(structure: Structure) -> ca.Function:
    """The objective of a step response as a CasADi function of the gains, built once per
    structure (cached).

    Parameters
    ----------
    structure : Structure
        The plant's order, the form, the input, the objective and the grid's step counts.

    Returns
    -------
    casadi.Function
        Inputs ``gains`` (in the order of ``GAINS[form]``, or a rational controller's Nc
        and Dc: :func:`gain_vector`), ``num`` and ``den`` (N and D,
        descending, of length order + 1: N padded with leading zeros) and ``step`` (the
        delay is ``delay_steps`` of them; the horizon ``steps``). Outputs ``value`` (the
        objective over the horizon, as :func:`objectives` gives it from :func:`response`),
        ``e_final`` (|e| at the horizon) and ``e_tail`` (the largest |e| at the step ends
        of the last tenth): when they are not small, the horizon was too short.
    """
    s = structure
    n, m, N = s.order, s.delay_steps, s.steps
    if m and N % m:
        raise ValueError(f"{N} steps are not a whole number of delays of {m} steps")
    if s.head and (not m or s.head % m or 2 * s.head > N):
        raise ValueError(f"a head of {s.head} steps: not whole delays within half of {N}")
    gains = ca.SX.sym("gains", _gain_count(s.form))
    num, den, h = ca.SX.sym("num", n + 1), ca.SX.sym("den", n + 1), ca.SX.sym("step")
    G, Oe, Ou = _step_matrices(s.form, s.input, m > 0, gains, num, den, h)
    E = _sx_expm(G)
    nx = Ou.shape[1] - 3
    if m:
        data = [E[:nx, :nx], E[:nx, nx : nx + 4] @ ca.DM(HERMITE), E[:nx, nx + 4], Oe, Ou, h]
    else:
        data = [E[:nx, :nx], ca.SX(nx, 4), E[:nx, nx], Oe, Ou, h]
    prepare = ca.Function("prepare", [gains, num, den, h], data)

    # one step, as SX functions (called on symbols, they are inlined); the data's symbols
    # have its sparsity, so that Oe's and Ou's structural zeros cost nothing
    params = [ca.SX.sym(f"p{i}", v.sparsity()) for i, v in enumerate(data)]
    Phi, Gam, off, Oe_, Ou_, h_ = params
    x, w = ca.SX.sym("x", nx), ca.SX.sym("w", 4)
    load = ca.DM([1.0, 0.0, 1.0, 0.0] if s.input == "load" else [0.0] * 4)

    def ends(x: ca.SX, w: ca.SX) -> list[ca.SX]:
        """(e, h·e') and (u, h·u') from the states and the plant input (w, h·w')."""
        e = Oe_ @ (ca.vertcat(x, w, 1.0) if m else ca.vertcat(x, 1.0))
        return [e, Ou_ @ ca.vertcat(e, x, 1.0)]

    start = ca.Function("start", [x, w, *params], ends(x, w[:2]))

    def stage(m: int, steps: int, tail_from: float) -> tuple[ca.Function, int]:
        """The steps of one step length (m to a delay), mapped a chunk at a time, and the
        chunk's size. Carried: the states, the objective's integral, the tail's largest |e|,
        the last e and (with a delay) the controller's output over the last delay; the
        chunks' first step numbers an input (the time of a step is its number times h)."""
        x, w, e0, k = ca.SX.sym("x", nx), ca.SX.sym("w", 4), ca.SX.sym("e0", 2), ca.SX.sym("k")
        x1 = Phi @ x + Gam @ w + off
        e1, u1 = ends(x1, w[2:])
        piece = _pieces(k * h_, h_, e0[0], e0[1], e1[0], e1[1])[s.objective]
        in_tail = ca.if_else(k + 1 >= tail_from, ca.fabs(e1[0]), 0.0)
        step = ca.Function("step", [x, w, e0, k, *params], [x1, e1, u1, piece, in_tail])
        size = _chunk(steps, m)
        part = size < m  # a part of a long delay: the delay's parts mapped in turn (below)
        # carried: the states, the integral, the tail's largest |e|, the last (e, h·e') and
        # (u, h·u'): a part that starts inside a delay goes on from them
        acc, first = ca.SX.sym("acc", nx + 6), ca.SX.sym("first")
        U = ca.SX.sym("U", 4, size if part else m)
        x, J, tail = acc[:nx], acc[nx], acc[nx + 1]
        e1, u1 = acc[nx + 2 : nx + 4], acc[nx + 4 :]
        history = [U[:, j] for j in range(U.shape[1])]
        w = ca.SX.zeros(4)
        for j in range(size):
            k = first + j
            if m:  # the controller's output one delay earlier (0 before t = 0), and the load
                w = (history[j] if part else history[-m]) + load * (k >= m)
            if j % (m or size) == 0:  # the chunk's first step, or one after a breakpoint
                e0, u0 = start(x, w, *params)
                if part:  # (a breakpoint only where the part starts a delay)
                    at_break = ca.fmod(first, m) == 0
                    e0, u0 = ca.if_else(at_break, e0, e1), ca.if_else(at_break, u0, u1)
            x, e1, u1, piece, in_tail = step(x, w, e0, k, *params)
            J += piece
            tail = ca.fmax(tail, in_tail)
            history.append(ca.vertcat(u0, u1))
            e0, u0 = e1, u1
        outputs = history[size:] if part else history[len(history) - m :]
        carried = [ca.vertcat(x, J, tail, e1, u1), ca.horzcat(*outputs)]
        chunk = ca.Function("chunk", [acc, U, first, *params], carried)
        if part:  # one delay: its parts in turn, each on its own columns of the last delay's u
            a, u_last, f = ca.MX.sym("acc", nx + 6), ca.MX.sym("U", 4, m), ca.MX.sym("first")
            p = [ca.MX.sym(f"p{i}", v.sparsity()) for i, v in enumerate(params)]
            parts = chunk.mapaccum("parts", m // size, 1)
            accs, u_next = parts(a, u_last, f + ca.DM(range(0, m, size)).T, *p)
            chunk, size = ca.Function("delay", [a, u_last, f, *p], [accs[:, -1], u_next]), m
        return chunk.mapaccum("loop", steps // size, 2), size

    inputs = [ca.MX.sym("gains", gains.shape), ca.MX.sym("num", n + 1), ca.MX.sym("den", n + 1)]
    inputs.append(ca.MX.sym("step"))
    acc, U = ca.MX(ca.DM.zeros(nx + 6)), ca.MX(ca.DM.zeros(4, m))
    head, R = s.head, s.refine
    if head:  # the head on steps of h/R, then the rest from its end (states rescaled)
        fine, size = stage(m * R, head * R, math.inf)
        chunks = ca.DM(range(0, head * R, size)).T
        acc, U = fine(acc, ca.DM.zeros(4, m * R), chunks, *prepare(*inputs[:3], inputs[3] / R))
        acc, U = acc[:, -1], U[:, -m * R :]
        scale = ca.DM(_rescaled(s.form, n, R))
        acc = ca.vertcat(scale * acc[:nx], acc[nx:])
        firsts, lasts = [i * R for i in range(m)], [i * R + R - 1 for i in range(m)]
        U = ca.vertcat(U[0, firsts], R * U[1, firsts], U[2, lasts], R * U[3, lasts])
    rest, size = stage(m, N - head, math.ceil((1 - TAIL) * N))
    chunks = ca.DM(range(head, N, size)).T
    final = rest(acc, U, chunks, *prepare(*inputs))[0][:, -1]
    value = ca.fabs(final[nx]) if s.objective == "ie" else final[nx]
    return ca.Function(
        f"loop_{s.objective}",
        inputs,
        [value, ca.fabs(final[nx + 2]), final[nx + 1]],
        ["gains", "num", "den", "step"],
        ["value", "e_final", "e_tail"],
    )
