"""The unstable object's independent verification: Fig. 1 (or Fig. 2 with T_u) interconnected
from its blocks with python-control, its poles, M, static gain, a simulation of the set-point
step, and the optimality check on the simulated model's own state-space form.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from tuner import timedomain as td
from tuner.optimality import Problem, check_optimality
from tuner.systems.unstable.loops import Object
from tuner.timedomain import PIECE_STEPS, Motion, time_pieces
from tuner.verification import (
    GRID_POINTS,
    SIMULATION_RTOL,
    Realisation,
    degree_check,
    frequency_grid,
    frequency_response,
    frequency_series,
    matrices,
    peak_check,
    peak_pieces,
    pole_pieces,
    powers_applied,
    refined_peaks,
    sampled,
    simulated_check,
    step_metrics,
)
from tuner.vocabulary import (
    Check,
    Optimality,
    Options,
    Pole,
    Verification,
)


@dataclass(frozen=True)
class UnstableClaims:
    """What the formulas say about a two- or three-loop design."""

    ise: float  # of the normalised step error 1 - x(t)/x(inf)
    M: float
    stability_degree: float
    static_gain: float  # x(inf)/x_set
    M_d: float | None = None
    eta: float | None = None
    itae: float | None = None  # of the same error, when it is the objective
    u_peak: float | None = None  # peak |u| for a unit set-point step (None: not finite)
    u_max: float | None = None
    objective: str | None = None  # a tuned optimum: "ise" or "itae" ...
    optimal_within: dict[str, tuple[float, float]] | None = None  # ... within this box
    margin: float = 0.0  # how far beyond eta the optimiser held the poles, 1/s


def _blocks(obj: Object, gains: dict[str, float]) -> list[Realisation]:
    """The matrices of Fig. 1's blocks (and Fig. 2's integral regulator with T_u): the
    object, the PD regulator and the integral regulator, as :func:`unstable_loops` names
    and wires them.

    The object a0*x^(3) + a1*x'' + a2*x' - x = k_oy*u has x, x', x'' as outputs, so the PD
    regulator k_nd*(v + T_nd*v') on v = k_n*(x_set - k_oc*x) - k_dif*k_oc*x' is a static
    block (with the filter: T_f*u' + u = k_nd*(v + T_nd*v')). With three loops,
    T_u*q' = x_set - k_oc*x feeds the two-loop system with q and q'.
    """
    a0, a1, a2 = obj.a0, obj.a1, obj.a2
    plant = (
        np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0 / a0, -a2 / a0, -a1 / a0]]),
        np.array([[0.0], [0.0], [obj.k_oy / a0]]),
        np.eye(3),
        np.zeros((3, 1)),
    )
    k_nd, k_n, T_nd, k_dif = gains["k_nd"], gains["k_n"], gains["T_nd"], gains["k_dif"]
    # v and v' as rows over the regulator's inputs (r, rd, x, xd, xdd)
    v = np.array([k_n, 0.0, -k_n * obj.k_oc, -k_dif * obj.k_oc, 0.0])
    vd = np.array([0.0, k_n, 0.0, -k_n * obj.k_oc, -k_dif * obj.k_oc])
    row = k_nd * (v + T_nd * vd)
    if obj.T_f > 0:
        pd = (
            np.array([[-1.0 / obj.T_f]]),
            row[None, :] / obj.T_f,
            np.ones((1, 1)),
            np.zeros((1, 5)),
        )
    else:
        pd = (np.zeros((0, 0)), np.zeros((0, 5)), np.zeros((1, 0)), row[None, :])
    if "T_u" not in gains:
        return [plant, pd]
    T_u = gains["T_u"]
    integral = (
        np.zeros((1, 1)),
        np.array([[1.0 / T_u, -obj.k_oc / T_u]]),
        np.array([[1.0], [0.0]]),
        np.array([[0.0, 0.0], [1.0 / T_u, -obj.k_oc / T_u]]),
    )
    return [plant, pd, integral]


_SIGNALS = (  # each block's name, inputs and outputs
    ("object", ["u"], ["x", "xd", "xdd"]),
    ("pd", ["r", "rd", "x", "xd", "xdd"], ["u"]),
    ("integral", ["x_set", "x"], ["r", "rd"]),
)


def unstable_loops(obj: Object, gains: dict[str, float]) -> ct.LinearICSystem:
    """Fig. 1 (or Fig. 2 with T_u) interconnected from its blocks by python-control;
    outputs x and u (the PD regulator's output), inputs x_set and, with two loops, its
    derivative x_set': with two loops the set point's derivative is an input of its own,
    so an ideal PD needs no improper block (a step of x_set comes with a unit impulse of
    x_set')."""
    blocks = [
        ct.ss(*m, inputs=inputs, outputs=outputs, name=name)
        for m, (name, inputs, outputs) in zip(_blocks(obj, gains), _SIGNALS, strict=False)
    ]
    inputs = ["x_set"] if "T_u" in gains else ["r", "rd"]
    return ct.interconnect(blocks, inputs=inputs, outputs=["x", "u"])


def _diagonal(matrices: list[np.ndarray]) -> np.ndarray:
    """The block-diagonal matrix of these (a tenth of scipy's block_diag's time)."""
    out = np.zeros((sum(m.shape[0] for m in matrices), sum(m.shape[1] for m in matrices)))
    row = column = 0
    for m in matrices:
        out[row : row + m.shape[0], column : column + m.shape[1]] = m
        row, column = row + m.shape[0], column + m.shape[1]
    return out


@dataclass(frozen=True)
class _Wiring:
    """How python-control wired the blocks of a loop from :func:`unstable_loops`: the
    blocks' inputs are K y + N r of their outputs y and the loop's inputs r, the loop's
    outputs P [y; inputs]. The loop at other gains is then the same algebra on the blocks'
    new matrices, without building the diagram again (its signals matched by name, its
    linearisation by finite differences: ten times the time)."""

    K: np.ndarray
    N: np.ndarray
    P: np.ndarray

    @classmethod
    def of(cls, loop: ct.LinearICSystem) -> _Wiring:
        return cls(loop.connect_map, loop.input_map, loop.output_map)

    def loop(self, blocks: list[Realisation]) -> ct.StateSpace:
        A, B, C, D = (_diagonal([m[i] for m in blocks]) for i in range(4))
        n, n_y = len(A), len(C)
        # y = C x + D u with u = K y + N r: y = (I - D K)^-1 (C x + D N r)
        Y = np.linalg.solve(np.eye(n_y) - D @ self.K, np.hstack([C, D @ self.N]))
        U = self.K @ Y + np.hstack([np.zeros((len(self.N), n)), self.N])
        out = self.P @ np.vstack([Y, U])
        return ct.ss(A + B @ U[:, :n], B @ U[:, n:], out[:, :n], out[:, n:])


@functools.cache
def _structure_wiring(three_loops: bool, filtered: bool) -> _Wiring:
    """python-control's wiring of Fig. 1 (Fig. 2 with three loops), the PD filtered or not:
    it follows from the blocks' signals alone, so one interconnection serves every object
    and gains of the structure (2.3 ms each; a tune made three)."""
    obj = Object(1.0, 0.0, 0.0, 1.0, 1.0, 1.0 if filtered else 0.0)
    gains = {"k_nd": 1.0, "k_n": 1.0, "T_nd": 1.0, "k_dif": 1.0}
    return _Wiring.of(unstable_loops(obj, gains | ({"T_u": 1.0} if three_loops else {})))


def rewired_loop(obj: Object, gains: dict[str, float]) -> ct.StateSpace:
    """The loop of :func:`unstable_loops`, its blocks at these gains on its structure's
    wiring."""
    return _structure_wiring("T_u" in gains, obj.T_f > 0).loop(_blocks(obj, gains))


def _set_point_step(
    loop: ct.InputOutputSystem, poles: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """t, the normalised error 1 - x/x(inf), x(t) and u(t) for a unit step of x_set (None
    for u when it is an impulse), until the slowest mode has decayed by e^-20:
    exact state transitions (the matrix exponential of each piece's step, the state carried
    from piece to piece) over uniform pieces whose step grows as the fast modes die out.
    (python-control's forced_response makes the same transitions one sample at a time in
    Python: a third of a verification's time.)

    What is simulated is the state's deviation from its equilibrium (x(inf) solved from
    A, B), a free motion that decays to 0 as the error does. A simulation of x itself
    settles at a fixed point that the rounding of its transition matrices shifts by ~1e-13
    of x(inf): weighted by t over a slow mode's horizon, that offset alone added 7 % to the
    ITAE of a near-cancelled slow pole.
    """
    motion = _set_point_motion(loop)
    outputs = np.vstack([motion.error.c] + ([motion.u.c] if motion.u is not None else []))
    state = motion.error.b
    t_parts, y_parts = [], []
    for start, step in time_pieces(poles, 20.0 / float(-np.max(poles.real))):
        states = powers_applied(expm(motion.error.A * step), state, PIECE_STEPS + 1)
        t_parts.append(start + np.arange(PIECE_STEPS) * step)
        y_parts.append(outputs @ states[:, :-1])
        state = states[:, -1]
    y = np.concatenate(y_parts, axis=1)
    error = y[0]
    u = motion.u_inf + y[1] if motion.u is not None else None
    return np.concatenate(t_parts), error, motion.x_inf * (1.0 - error), u


def verify_unstable(
    obj: Object, gains: dict[str, float], claims: UnstableClaims, options: Options | None = None
) -> Verification:
    """Check the claims about a design on the loop rebuilt from its blocks, and simulate it."""
    options = options or Options()
    loop = rewired_loop(obj, gains)
    poles = np.asarray(loop.poles())
    degree = float(-np.max(poles.real))
    stable = degree > 0

    realised = matrices(loop)  # once: the peak's refinement asks for one frequency at a time

    def response(w: np.ndarray) -> np.ndarray:
        """(x/x_set, u/x_set) at jw: with two loops x_set' enters as jw*x_set."""
        h = frequency_response(realised, 1j * w).transpose(1, 2, 0)
        return h[:, 0] + (1j * w * h[:, 1] if loop.ninputs == 2 else 0.0)

    m_check, M, w_M = peak_check(
        lambda w: response(w)[0], poles, claims.M, claims.M_d, "|W(jw)|/|W(0)|"
    )
    static = float(np.real(response(np.array([0.0]))[0][0]))
    checks = [
        degree_check(poles, claims.stability_degree, claims.eta, 1.0 / obj.time_scale),
        Check(
            name="static gain x(inf)/x_set",
            passed=abs(static - claims.static_gain) <= 1e-9 * abs(claims.static_gain),
            claimed=claims.static_gain,
            measured=static,
            tolerance=1e-9,
            detail=f"1/k_oc = {1 / obj.k_oc:g} would be no static error",
        ),
        m_check,
    ]
    step = None
    u_peak = None
    series: dict[str, dict[str, list[float]]] = {}
    simulated = None
    if stable:
        try:
            simulated = _set_point_step(loop, poles)
        except ArithmeticError as e:  # a fast mode rings on past any sampling
            checks.append(
                Check(name="simulated set-point step", passed=False, detail=f"not simulated: {e}")
            )
    if simulated is not None:
        t, error, x, u = simulated
        checks.append(
            simulated_check(
                "ISE of the normalised step error",
                claims.ise,
                float(np.trapezoid(error**2, t)),
                "trapezoidal integral of (1 - x/x(inf))^2 over the simulated step",
            )
        )
        if claims.itae is not None:
            checks.append(
                simulated_check(
                    "ITAE of the normalised step error",
                    claims.itae,
                    float(np.trapezoid(t * np.abs(error), t)),
                    "trapezoidal integral of t·|1 - x/x(inf)| over the simulated step",
                )
            )
        columns = {"x": x, "error": error}
        if u is not None:
            u_peak = float(np.max(np.abs(u)))
            columns["u"] = u
            if claims.u_peak is not None:
                checks.append(
                    simulated_check(
                        "peak |u| of the regulator output",
                        claims.u_peak,
                        u_peak,
                        "largest |u| over the simulated set-point step",
                    )
                )
            if claims.u_max is not None:
                checks.append(
                    Check(
                        name="control effort limit",
                        passed=u_peak <= claims.u_max * (1 + SIMULATION_RTOL),
                        claimed=claims.u_max,
                        measured=u_peak,
                        tolerance=SIMULATION_RTOL,
                        detail="simulated peak |u| <= u_max",
                    )
                )
        step = step_metrics(t, x, static, options.settling_band)
        if options.series:
            series["step"] = sampled(t, **columns)
            series["frequency"] = frequency_series(lambda w: response(w)[0], poles)
    optimality = None
    if simulated is not None and claims.optimal_within is not None:
        check, optimality = unstable_optimality(obj, gains, claims)
        checks.append(check)
    return Verification(
        passed=all(c.passed for c in checks),
        checks=checks,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in poles],
        stability_degree=degree,
        M=M if math.isfinite(M) else None,
        M_frequency=w_M if math.isfinite(w_M) else None,
        step=step,
        control_peak=u_peak,
        optimality=optimality,
        series=series,
    )


@dataclass(frozen=True)
class _SetPointMotion:
    """A unit set-point step of a loop from :func:`unstable_loops`, exactly: in the
    balanced realisation of matrices, x(t) = x_ss + e^{At} z0 with z0 = x(0+) - x_ss (with two
    loops the impulse of x_set' leaves the state B[:, 1] behind), so the normalised error
    1 - x/x(inf) and the regulator output u - u(inf) are free motions from z0."""

    error: Motion
    u: Motion | None  # None: an impulse in u (ideal PD, two loops)
    u_inf: float
    x_inf: float


def _set_point_motion(loop: ct.StateSpace) -> _SetPointMotion:
    A, B, C, D = matrices(loop)
    x_ss = -np.linalg.solve(A, B[:, 0])
    start = B[:, 1] if B.shape[1] == 2 else np.zeros(len(A))
    z0 = start - x_ss
    x_inf = float(C[0] @ x_ss + D[0, 0])
    impulsive = B.shape[1] == 2 and D[1, 1] != 0.0
    u_inf = float(C[1] @ x_ss + D[1, 0])
    return _SetPointMotion(
        Motion(A, z0, -C[0] / x_inf),
        None if impulsive else Motion(A, z0, C[1]),
        u_inf,
        x_inf,
    )


def _lyapunov_ise(motion: Motion) -> float:
    """The integral of (c e^{At} b)^2: b' P b with A' P + P A + c' c = 0 (Bartels–Stewart)."""
    P = solve_continuous_lyapunov(motion.A.T, -np.outer(motion.c, motion.c))
    return float(motion.b @ P @ motion.b)


def unstable_optimality(
    obj: Object, gains: dict[str, float], claims: UnstableClaims
) -> tuple[Check, Optimality]:
    """The optimality check of a tuned two- or three-loop design, on the block diagram: the
    ISE (Lyapunov) or ITAE (exact between the sign changes) of the simulated loop's own
    state-space model, against its poles near -eta, its peaks of |W| at M_d, its peaks of
    |u| at u_max and the gain box."""
    assert claims.optimal_within is not None and claims.M_d is not None
    eta = claims.eta or 0.0
    box = claims.optimal_within
    names = tuple(n for n in ("k_nd", "k_n", "T_nd", "k_dif", "T_u") if n in gains)
    x0 = np.array([gains[n] for n in names])
    t0 = obj.time_scale

    wiring = _structure_wiring("T_u" in gains, obj.T_f > 0)
    loops: dict[bytes, tuple[ct.StateSpace, Realisation]] = {}  # the probe asks often

    def loop_and_matrices(x: np.ndarray) -> tuple[ct.StateSpace, Realisation]:
        """The loop at x and its balanced matrices, made once per point (a peak's search
        asks for one frequency at a time)."""
        key = np.asarray(x, dtype=float).tobytes()
        if key not in loops:
            here: dict[str, float] = dict(zip(names, (float(v) for v in x), strict=True))
            model = wiring.loop(_blocks(obj, here))
            loops[key] = model, matrices(model)
        return loops[key]

    def loop(x: np.ndarray) -> ct.StateSpace:
        return loop_and_matrices(x)[0]

    def poles_at(x: np.ndarray) -> np.ndarray:
        return np.linalg.eigvals(np.asarray(loop(x).A, dtype=float))

    def stable(x: np.ndarray) -> bool:
        return bool(np.max(poles_at(x).real) < 0)

    def objective(x: np.ndarray) -> float:
        if not stable(x):
            return math.inf
        error = _set_point_motion(loop(x)).error
        return td.itae(error) if claims.objective == "itae" else _lyapunov_ise(error)

    def gain(x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """|x/x_set|/|x(inf)/x_set| at jw."""
        here, realised = loop_and_matrices(x)
        h = frequency_response(realised, 1j * np.r_[0.0, w]).transpose(1, 2, 0)
        W = h[0, 0] + (1j * np.r_[0.0, w] * h[0, 1] if here.ninputs == 2 else 0.0)
        return np.asarray(np.abs(W[1:]) / abs(W[0]))

    def gain_at(x: np.ndarray) -> Callable[[float], float]:
        here, realised = loop_and_matrices(x)
        dc = abs(frequency_response(realised, np.zeros(1))[0, 0, 0])
        derivative_input = here.ninputs == 2

        def at(w: float) -> float:
            h = frequency_response(realised, 1j * np.array([w]))
            W = h[0, 0, 0] + (1j * w * h[0, 0, 1] if derivative_input else 0.0)
            return float(abs(W) / dc)

        return at

    def effort(x: np.ndarray) -> Callable[[float], float]:
        motion = _set_point_motion(loop(x))
        u = motion.u
        assert u is not None
        return lambda t: abs(motion.u_inf + td.impulse(u, t))

    poles = poles_at(x0)
    peaks = refined_peaks(lambda w: gain(x0, w), frequency_grid(poles, GRID_POINTS), 1.05)
    constraints = [
        *pole_pieces(poles_at, poles, eta, 2 * claims.margin + 1e-4 * eta, 1.0 / t0),
        *peak_pieces("oscillation index M", peaks, gain_at, claims.M_d),
    ]
    motion = _set_point_motion(loop(x0))
    u_limit = claims.u_max
    if u_limit is not None and motion.u is not None:
        u_peaks = [(v, t) for t, v in td.local_peaks(motion.u, motion.u_inf)]
        constraints += peak_pieces("control effort |u|", u_peaks, effort, u_limit)
    M_limit = max(claims.M_d, peaks[0][0]) * (1 + 1e-12)

    def admissible(x: np.ndarray) -> bool:
        if not stable(x):
            return False
        here = poles_at(x)
        M = refined_peaks(lambda w: gain(x, w), frequency_grid(here, GRID_POINTS))[0][0]
        if -float(np.max(here.real)) <= eta or M > M_limit:
            return False
        m = _set_point_motion(loop(x))
        return u_limit is None or m.u is None or td.peak_abs(m.u, m.u_inf)[0] <= u_limit

    k_scale = 1.0 / math.sqrt(obj.k_oy * obj.k_oc)  # k_p2 = 1 at k_nd = k_n = this
    scales = {
        "k_nd": k_scale,
        "k_n": k_scale,
        "T_nd": t0,
        "T_u": t0,
        "k_dif": t0 / (max(gains["k_nd"], 1e-300) * obj.k_oy * obj.k_oc),
    }
    problem = Problem(
        names=names,
        x=x0,
        lower=np.array([box[n][0] for n in names]),
        upper=np.array([box[n][1] for n in names]),
        sizes=np.array([abs(gains[n]) or scales[n] for n in names]),
        objective=objective,
        pieces=(objective,),
        constraints=tuple(constraints),
        admissible=admissible,
    )
    limits = ("stability degree", "oscillation index M")
    return check_optimality(problem, (*limits, *(("control effort |u|",) if u_limit else ())))
