"""The unstable object's independent verification: Fig. 1 (or Fig. 2 with T_u) interconnected
from its blocks with python-control, its poles, M, static gain, a simulation of the set-point
step, and the optimality check on the simulated model's own state-space form.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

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


def _blocks(obj: Object, gains: dict[str, float], exact: bool = False) -> list[Realisation]:
    """The matrices of Fig. 1's blocks (and Fig. 2's integral regulator with T_u): the
    object, the PD regulator and the integral regulator, as :func:`unstable_loops` names
    and wires them; ``exact``: arrays of Fractions of the floats given, every entry exact.

    The object a0*x^(3) + a1*x'' + a2*x' - x = k_oy*u has x, x', x'' as outputs, so the PD
    regulator k_nd*(v + T_nd*v') on v = k_n*(x_set - k_oc*x) - k_dif*k_oc*x' is a static
    block (with the filter: T_f*u' + u = k_nd*(v + T_nd*v')). With three loops,
    T_u*q' = x_set - k_oc*x feeds the two-loop system with q and q'.
    """
    number = Fraction if exact else float
    zero, one = number(0), number(1)

    def array(rows: list[list[Any]], columns: int = 0) -> np.ndarray:
        return np.array(rows, dtype=object if exact else float).reshape(
            len(rows), -1 if rows else columns
        )

    a0, a1, a2, k_oy, k_oc, T_f = (
        number(v) for v in (obj.a0, obj.a1, obj.a2, obj.k_oy, obj.k_oc, obj.T_f)
    )
    plant = (
        array([[zero, one, zero], [zero, zero, one], [one / a0, -a2 / a0, -a1 / a0]]),
        array([[zero], [zero], [k_oy / a0]]),
        array([[one if i == j else zero for j in range(3)] for i in range(3)]),
        array([[zero]] * 3),
    )
    k_nd, k_n, T_nd, k_dif = (number(gains[n]) for n in ("k_nd", "k_n", "T_nd", "k_dif"))
    # v and v' as rows over the regulator's inputs (r, rd, x, xd, xdd)
    v = [k_n, zero, -k_n * k_oc, -k_dif * k_oc, zero]
    vd = [zero, k_n, zero, -k_n * k_oc, -k_dif * k_oc]
    row = [k_nd * (a + T_nd * b) for a, b in zip(v, vd, strict=True)]
    if T_f > 0:
        pd = (
            array([[-one / T_f]]),
            array([[c / T_f for c in row]]),
            array([[one]]),
            array([[zero] * 5]),
        )
    else:
        pd = (array([], 0), array([], 5), array([[]]), array([row]))
    if "T_u" not in gains:
        return [plant, pd]
    T_u = number(gains["T_u"])
    integral = (
        array([[zero]]),
        array([[one / T_u, -k_oc / T_u]]),
        array([[one], [zero]]),
        array([[zero, zero], [one / T_u, -k_oc / T_u]]),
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
    shape = (sum(m.shape[0] for m in matrices), sum(m.shape[1] for m in matrices))
    out = np.zeros(shape, dtype=matrices[0].dtype)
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
        return ct.ss(*self.matrices(blocks))

    @functools.cached_property
    def exact_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """K, N and P as arrays of ints (their entries are 0 and 1), for exact arithmetic."""
        K, N, P = (m.astype(int).astype(object) for m in (self.K, self.N, self.P))
        return K, N, P

    def matrices(self, blocks: list[Realisation]) -> Realisation:
        """(A, B, C, D) of the loop; in exact arithmetic for blocks of Fractions."""
        exact = blocks[0][0].dtype == object
        A, B, C, D = (_diagonal([m[i] for m in blocks]) for i in range(4))
        K, N, P = self.exact_maps if exact else (self.K, self.N, self.P)
        n, n_y = len(A), len(C)
        # y = C x + D u with u = K y + N r: y = (I - D K)^-1 (C x + D N r)
        solve, mul = (_exact_solve, _exact_product) if exact else (np.linalg.solve, np.matmul)
        Y = solve(np.eye(n_y, dtype=A.dtype) - mul(D, K), np.hstack([C, mul(D, N)]))
        U = mul(K, Y) + np.hstack([np.zeros((len(N), n), dtype=A.dtype), N])
        out = mul(P, np.vstack([Y, U]))
        BU = mul(B, U)
        return A + BU[:, :n], BU[:, n:], out[:, :n], out[:, n:]


def _exact_product(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X Y for arrays of Fractions, skipping zero terms: the wiring's matrices are mostly 0
    and 1, and a Fraction's every operation costs a gcd."""
    out = np.zeros((X.shape[0], Y.shape[1]), dtype=object)
    columns = [[(k, y) for k, y in enumerate(Y[:, j]) if y] for j in range(Y.shape[1])]
    for i in range(X.shape[0]):
        row = X[i]
        for j, column in enumerate(columns):
            out[i, j] = sum((row[k] * y for k, y in column if row[k]), Fraction(0))
    return out


def _exact_solve(M: np.ndarray, R: np.ndarray) -> np.ndarray:
    """M^-1 R by Gauss–Jordan elimination on arrays of Fractions (exact)."""
    n = len(M)
    work = np.hstack([M, R])
    for k in range(n):
        pivot = next(i for i in range(k, n) if work[i, k] != 0)
        work[[k, pivot]] = work[[pivot, k]]
        if work[k, k] != 1:
            work[k] = work[k] / work[k, k]
        nonzero = [j for j in range(work.shape[1]) if work[k, j]]
        for i in range(n):
            if i != k and work[i, k] != 0:
                factor = work[i, k]
                for j in nonzero:
                    work[i, j] -= factor * work[k, j]
    return work[:, n:]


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
    obj: Object, gains: dict[str, float], loop: ct.InputOutputSystem, poles: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """t, the normalised error 1 - x/x(inf), x(t) and u(t) for a unit step of x_set (None
    for u when it is an impulse), until the slowest mode has decayed by e^-20:
    exact state transitions (the matrix exponential of each piece's step, the state carried
    from piece to piece) over uniform pieces whose step grows as the fast modes die out.
    (python-control's forced_response makes the same transitions one sample at a time in
    Python: a third of a verification's time.)

    The error is the impulse response of its exact transform (:func:`_error_motion`), u
    the free motion of the state's deviation from its equilibrium (x(inf) solved from
    A, B), which decays to 0 as the error does. A simulation of the loop's own state
    settles at a fixed point that the rounding of its transition matrices shifts by ~1e-13
    of x(inf): weighted by t over a slow mode's horizon, that offset alone added 7 % to the
    ITAE of a near-cancelled slow pole.
    """
    motion = _set_point_motion(loop)
    error, unit = _error_motion(obj, gains)
    signals = [(error, unit)] + ([(motion.u, 1.0)] if motion.u is not None else [])
    states = [m.b for m, _ in signals]
    t_parts, y_parts = [], []
    for start, step in time_pieces(poles, 20.0 / float(-np.max(poles.real))):
        t_parts.append(start + np.arange(PIECE_STEPS) * step)
        piece = []
        for k, (m, scale) in enumerate(signals):
            run = powers_applied(expm(m.A * (step / scale)), states[k], PIECE_STEPS + 1)
            piece.append(m.c @ run[:, :-1])
            states[k] = run[:, -1]
        y_parts.append(piece)
    e = np.concatenate([p[0] for p in y_parts])
    u = motion.u_inf + np.concatenate([p[1] for p in y_parts]) if motion.u is not None else None
    return np.concatenate(t_parts), e, motion.x_inf * (1.0 - e), u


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
            simulated = _set_point_step(obj, gains, loop, poles)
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
    loops the impulse of x_set' leaves the state B[:, 1] behind), so the regulator output
    u - u(inf) is a free motion from z0."""

    u: Motion | None  # None: an impulse in u (ideal PD, two loops)
    u_inf: float
    x_inf: float


def _set_point_motion(loop: ct.StateSpace) -> _SetPointMotion:
    A, B, C, D = matrices(loop)
    x_ss = -np.linalg.solve(A, B[:, 0])
    start = B[:, 1] if B.shape[1] == 2 else np.zeros(len(A))
    impulsive = B.shape[1] == 2 and D[1, 1] != 0.0
    return _SetPointMotion(
        None if impulsive else Motion(A, start - x_ss, C[1]),
        float(C[1] @ x_ss + D[1, 0]),
        float(C[0] @ x_ss + D[0, 0]),
    )


def _error_motion(obj: Object, gains: dict[str, float]) -> tuple[Motion, float]:
    """The normalised set-point error 1 - x/x(inf) as the impulse response of its transform
    E(s) = (1 - W(s)/W(0))/s, and its time unit (s): W from the blocks and their wiring in
    exact rational arithmetic on the floats given (Faddeev–LeVerrier: det(sI - A) and
    adj(sI - A) = sum_k M_k s^(n-1-k)), E's coefficients rounded once at the end, with s in
    units of rho, the geometric mean of the poles' moduli.

    Not from the loop's float matrices: beside a slow pole that the PD zero nearly cancels
    the error's slow residue is a small difference, and the rounding of the wiring's sums
    and products (one T_nd·k_n·k_nd in the set point's path, another in the feedback's)
    moved it past its own size (the ITAE of problem 49 of bench.unstable_properties' 60
    came out 20 times its exact value, with the simulation's equilibrium solved in floats
    or with E exact on the float matrices)."""
    wiring = _structure_wiring("T_u" in gains, obj.T_f > 0)
    A, B, C, D = wiring.matrices(_blocks(obj, gains, exact=True))
    n = len(A)
    M = np.eye(n, dtype=int).astype(object)  # (ints: exact with Fractions)
    det = [Fraction(1)]  # descending
    rows = []  # C[0]·M_k
    for k in range(1, n + 1):
        rows.append(_exact_product(C[:1], M)[0])
        AM = _exact_product(A, M)
        det.append(-sum(AM[i, i] for i in range(n)) / k)
        M = AM
        for i in range(n):
            M[i, i] += det[-1]
    zero = Fraction(0)
    # W(s)·det = C adj B0 + s·C adj B1 + (D00 + s·D01)·det, descending, degree n + 1
    W = [zero, zero, *(r @ B[:, 0] for r in rows)]
    W = [w + D[0, 0] * c for w, c in zip(W, [zero, *det], strict=True)]
    if B.shape[1] == 2:
        W = [w + c for w, c in zip(W, [zero, *(r @ B[:, 1] for r in rows), zero], strict=True)]
        W = [w + D[0, 1] * c for w, c in zip(W, [*det, zero], strict=True)]
    w0 = W[-1] / det[-1]
    # s·E·det, of degree n (W[0] = D01 = 0: x_set' does not reach x directly)
    error = [c - w / w0 for c, w in zip([zero, *det], W, strict=True)]
    rho = Fraction(abs(float(det[-1])) ** (1.0 / n))
    # E'(s') = rho·E(rho·s'), numerator and denominator divided by rho^n: the descending
    # coefficient i of det (of s^(n - i)) times rho^-i, of error (s^(n + 1 - i), E's
    # numerator's s^(n - i)) times rho^(1 - i)
    den = [float(c / rho**i) for i, c in enumerate(det)]
    num = [float(c * rho ** (1 - i)) for i, c in enumerate(error[1:-1], start=1)]
    return Motion.of(num, den), float(1 / rho)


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
        here: dict[str, float] = dict(zip(names, (float(v) for v in x), strict=True))
        error, unit = _error_motion(obj, here)
        if claims.objective == "itae":
            return td.itae(error) * unit**2
        return _lyapunov_ise(error) * unit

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
