"""The drive's independent verification: the loop rebuilt from the article's physical blocks
with python-control — motor tau*Q' + Q = r*u - s*q' (eq. 3), mechanism J*q'' = Q (eq. 2),
program feed-forward u_P = (s/r)*q_P', regulator tau_p*du' + du = -k*psi - k1*psi' (eqs. 1,
22) — then its poles, its frequency response on a dense grid (refined locally at the peak)
and time simulations give the values that the optimiser claimed, and the optimality check
runs on them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.linalg import expm

from tuner.optimality import Problem, check_optimality
from tuner.systems.drive.loop import article_conditions, gain_scales
from tuner.systems.drive.models import DriveSystem
from tuner.verification import (
    PIECE_RTOL,
    SERIES_POINTS,
    STEP_POINTS,
    Realisation,
    balanced,
    degree_check,
    frequency_response,
    frequency_series,
    local_max,
    matrices,
    measured_peak,
    measured_peaks,
    peak_check,
    peak_pieces,
    pole_pieces,
    powers_applied,
    refined_peaks,
    sampled,
    state_scaling,
    step_metrics,
)
from tuner.vocabulary import (
    Check,
    Optimality,
    Options,
    Pole,
    StepMetrics,
    Verification,
)

KE_RTOL = 1e-2  # simulated efficiency against claimed (1 %)

PEAKS_RATIO = 1.05  # peaks of |q/q_P| this close to the largest may be pieces of M <= M_d


SINE_POINTS_PER_PERIOD = 64  # the simulation is exact at the samples; these serve the fit


MAX_PERIODS = 2000  # a slower transient than that is left to the fit's drift term


@dataclass(frozen=True)
class Claims:
    """What the optimiser (or the analysis formulas) says about the gains."""

    efficiency: float | None  # K_E at omega
    omega: float | None  # program frequency of the claim, rad/s
    M: float
    stability_degree: float
    M_d: float | None  # limits to check, when tuning
    eta: float | None
    optimal_within: dict[str, tuple[float, float]] | None = None  # a tuned optimum: its box
    band: tuple[float, float] | None = None  # of a band objective (K_E is its largest)
    margin: float = 0.0  # how far beyond eta the optimiser held the poles, 1/s


@functools.lru_cache(maxsize=16)
def _drive_opened(system: DriveSystem) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the drive's blocks connected with the PD regulator left out: from
    (q_P, q_P', e) to (q, q', psi, psi'), e being the regulator's input -k*psi - k1*psi'.

    r/s is all the article's equations need of r and s, so s = 1 and J = tau_m. The blocks
    are joined by python-control's series, feedback, append and parallel algebra (its
    ``interconnect`` gives the same matrices to rounding but took 4-5 ms a drive, 3.4x as
    long, and a batch's drives are new ones).
    """
    r, s = system.r_over_s, 1.0
    # each block as a state-space model of its equation: a transfer function would pass
    # through scipy's tf2ss, which drops numerator coefficients below 1e-14 (a slow drive's)
    tau, J = system.tau, system.tau_m * s
    motor = ct.ss([[-1.0 / tau]], [[1.0 / tau]], [[1.0]], [[0.0]])  # v -> Q
    inertia = ct.ss([[0.0]], [[1.0 / J]], [[1.0]], [[0.0]])  # Q -> q'
    shaft = ct.ss([[0.0]], [[1.0]], [[1.0], [0.0]], [[0.0], [1.0]])  # q' -> (q, q')
    emf = ct.ss([], [], [], [[0.0, s]])  # (q, q') -> s*q'
    drive = ct.feedback(shaft * inertia * motor, emf) * r  # u -> (q, q'): v = r*u - s*q'
    if system.tau_p > 0:
        lag = -1.0 / system.tau_p
        regulator = ct.ss([[lag]], [[-lag]], [[1.0]], [[0.0]])  # e -> du
    else:
        regulator = ct.ss([], [], [], [[1.0]])
    feedforward = ct.ss([], [], [], [[0.0, s / r]])  # (q_P, q_P') -> u_P
    control = ct.ss([], [], [], [[1.0, 1.0]]) * ct.append(feedforward, regulator)  # u_P + du
    measured = ct.ss([], [], [], [[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    program = ct.ss([], [], [], [[0, 0, 0], [0, 0, 0], [-1.0, 0, 0], [0, -1.0, 0]])
    # (q, q', q - q_P, q' - q_P') from (q_P, q_P', e)
    out = matrices(measured * drive * control + program)
    for m in out:
        m.setflags(write=False)
    return out


def drive_loop(system: DriveSystem, k: float, k1: float) -> ct.StateSpace:
    """The closed loop from the program (q_P, q_P') to (q, q', psi), block by block: the
    blocks of :func:`_drive_opened` closed by the PD regulator e = -k*psi - k1*psi'."""
    return ct.ss(*_closed(system, k, k1))


def _closed(system: DriveSystem, k: float, k1: float) -> Realisation:
    """(A, B, C, D) of :func:`drive_loop`, for the verification and the optimality check's
    many probe points (a python-control model of each cost a sixth of the check).

    psi and psi' come from states (no feedthrough from e), so closing the loop is
    A + B_e G C_psi with G = [-k, -k1].
    """
    A, B, C, D = _drive_opened(system)
    G = np.array([[-k, -k1]])
    B_e, C_psi, D_psi = B[:, 2:], C[2:], D[2:, :2]
    return A + B_e @ G @ C_psi, B[:, :2] + B_e @ G @ D_psi, C[:3], D[:3, :2]


def _program_response(loop: Realisation, w: np.ndarray) -> np.ndarray:
    """q/q_P at s = jw: the program enters as q_P and as its derivative q_P' = s*q_P."""
    h = frequency_response(loop, 1j * w)
    return np.asarray(h[:, 0, 0] + 1j * w * h[:, 0, 1])


def _with_program(
    loop: Realisation, omega: float, q_p0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop driven by q_P = q_p0*sin(omega*t) from a generator inside the model:
    (A, C, x0) of the autonomous whole, outputs (q_P, q, q', psi).

    The program is the output of the oscillator w' = omega*[[0, 1], [-1, 0]]*w started at
    w = (0, 1), wired into the loop's inputs (q_P, q_P'); sampled through its state
    transition matrix the simulation is exact whatever the step, so even K_E ~ 1e-8 is
    resolved.
    """
    A, B, C, D = loop
    generator = np.array([[0.0, omega], [-omega, 0.0]])
    program = np.array([[q_p0, 0.0], [0.0, q_p0 * omega]])  # (q_P, q_P') from w
    n = len(A)
    whole = np.block([[generator, np.zeros((2, n))], [B @ program, A]])
    outputs = np.block([[program[:1], np.zeros((1, n))], [D @ program, C]])
    x0 = np.zeros(n + 2)
    x0[1] = 1.0
    return whole, outputs, x0


def _simulate_program(
    loop: Realisation, omega: float, q_p0: float, t0: float, dt: float, n: int
) -> np.ndarray:
    """Rows q_P, q, q', psi at t0 + k*dt (k < n), from rest at t = 0, for the sine program."""
    whole, outputs, x0 = _with_program(loop, omega, q_p0)
    start = expm(whole * t0) @ x0
    return np.asarray(outputs @ powers_applied(expm(whole * dt), start, n))


def _steady_amplitude(loop: Realisation, omega: float, settle: float) -> float:
    """Amplitude of psi for q_P = sin(omega*t), once the transients have died out."""
    period = 2 * math.pi / omega
    periods = min(max(math.ceil(settle / period), 4), MAX_PERIODS) + 3
    # the state transition matrix jumps straight to the last two periods, which are sampled
    t0, dt, n = (periods - 2) * period, period / SINE_POINTS_PER_PERIOD, 2 * SINE_POINTS_PER_PERIOD
    tw = t0 + dt * np.arange(n + 1)
    psi = _simulate_program(loop, omega, 1.0, t0, dt, n + 1)[3]
    # a slowly decaying mode looks like a drift over two periods: fit it away with the offset
    # (the drift in periods: in seconds its column would dwarf or vanish beside the others,
    # and lstsq would cut it or the sine as rank-deficient)
    drift = (tw - tw[0]) / period
    basis = np.vstack([np.ones_like(tw), drift, np.sin(omega * tw), np.cos(omega * tw)]).T
    coef, *_ = np.linalg.lstsq(basis, psi, rcond=None)
    return float(math.hypot(coef[2], coef[3]))


def _sine_series(loop: Realisation, omega: float, q_p0: float) -> dict[str, list[float]]:
    t = np.linspace(0.0, 3 * 2 * math.pi / omega, SERIES_POINTS)
    y = _simulate_program(loop, omega, q_p0, 0.0, t[1], SERIES_POINTS)
    return {"t": t.tolist(), "q_P": y[0].tolist(), "q": y[1].tolist(), "psi": y[3].tolist()}


def _step(
    loop: Realisation, decay: float, band: float, tau: float
) -> tuple[StepMetrics, dict[str, list[float]]]:
    """q for a unit step of the program: q_P = 1(t), so q_P' is a unit impulse; for 12 time
    constants of the slowest mode, at most 1e7*tau (a pole at the margin would take ages)."""
    t = np.linspace(0.0, min(12.0 / decay, 1e7 * tau), STEP_POINTS)
    A, B, C, D = loop
    # the impulse in q_P' puts the state at B[:, 1]; from there the constant q_P = 1 drives
    # it towards its rest point x_ss, so x(t) = e^(At) (x(0+) - x_ss) + x_ss exactly
    x_ss = -np.linalg.solve(A, B[:, 0])
    x = powers_applied(expm(A * t[1]), B[:, 1] - x_ss, len(t)) + x_ss[:, None]
    q = C[0] @ x + D[0, 0]
    return step_metrics(t, q, 1.0, band), sampled(t, q=q, psi=q - 1.0)


def verify_drive(
    system: DriveSystem, gains: dict[str, float], claims: Claims, options: Options | None = None
) -> Verification:
    """Check the claims about the gains on the loop rebuilt from its blocks."""
    options = options or Options()
    k, k1 = gains["k"], gains["k1"]
    loop = balanced(*_closed(system, k, k1))
    poles = np.linalg.eigvals(loop[0])
    degree = float(-np.max(poles.real))
    stable = degree > 0
    tuned = stable and claims.optimal_within is not None

    def response(w: np.ndarray) -> np.ndarray:
        return _program_response(loop, w)

    # of a tuned optimum the optimality check needs every peak that may reach M_d, too
    peaks = measured_peaks(response, poles, PEAKS_RATIO) if tuned else None
    m_check, M, w_M = peak_check(
        response, poles, claims.M, claims.M_d, "|q/q_P|", peaks[0] if peaks else None
    )
    checks = [
        degree_check(poles, claims.stability_degree, claims.eta, 1.0 / system.tau),
        m_check,
    ]
    series: dict[str, dict[str, list[float]]] = {}
    measured_ke = None
    step = None
    if stable and claims.omega is not None and claims.efficiency is not None:
        open_loop = balanced(*_closed(system, 0.0, 0.0))
        open_poles = np.linalg.eigvals(open_loop[0]).real
        open_decay = float(-np.max(open_poles[open_poles < -1e-12 * np.max(np.abs(poles))]))
        settle = 12.0 / min(degree, open_decay)
        psi1 = _steady_amplitude(loop, claims.omega, settle)
        psi0 = _steady_amplitude(open_loop, claims.omega, settle)
        measured_ke = psi1 / psi0
        checks.append(
            Check(
                name="efficiency coefficient K_E",
                passed=abs(measured_ke - claims.efficiency) <= KE_RTOL * claims.efficiency,
                claimed=claims.efficiency,
                measured=measured_ke,
                tolerance=KE_RTOL,
                detail="ratio of simulated steady-state error amplitudes with and without "
                f"feedback for q_P = sin({claims.omega:g}·t)",
            )
        )
        if options.series:
            series["sine"] = _sine_series(loop, claims.omega, system.q_p0)
    if stable:
        step, series["step"] = _step(loop, degree, options.settling_band, system.tau)
        if options.series:
            series["frequency"] = frequency_series(response, poles)
    optimality = None
    if tuned:
        check, optimality = drive_optimality(system, gains, claims, peaks)
        checks.append(check)
    omega = claims.omega
    return Verification(
        passed=all(c.passed for c in checks),
        checks=checks,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in poles],
        stability_degree=degree,
        M=M if math.isfinite(M) else None,
        M_frequency=w_M if math.isfinite(w_M) else None,
        efficiency=measured_ke,
        step=step,
        optimality=optimality,
        article_conditions=article_conditions(system, k, k1, omega) if omega else [],
        series=series if options.series else {},  # the step metrics need their series
    )


def drive_optimality(
    system: DriveSystem,
    gains: dict[str, float],
    claims: Claims,
    peaks: list[tuple[float, float]] | None = None,
) -> tuple[Check, Optimality]:
    """The optimality check of tuned drive gains, on the block diagram: K_E (at omega, or
    its peaks over the band) against the poles near -eta, the peaks of |q/q_P| at M_d and
    the gain box. ``peaks``: :func:`measured_peaks` of |q/q_P| at the gains (within
    PEAKS_RATIO), when the caller has them."""
    assert claims.optimal_within is not None and claims.M_d is not None
    eta = claims.eta or 0.0
    names = ("k", "k1")
    x0 = np.array([gains[n] for n in names])
    box = claims.optimal_within
    # natural coordinates: k and k1 + s/r (log tau*alpha and log(1 + beta) of the NLP), where
    # a slow pole set by a small alpha or 1 + beta lives
    scales = gain_scales(system)
    sizes = np.array([abs(x0[0]) or scales["k"], abs(x0[1] + scales["k1"]) or scales["k1"]])

    # each function of the gains builds their loop once, not at every frequency it probes
    def loop(x: np.ndarray) -> Realisation:
        return _closed(system, float(x[0]), float(x[1]))

    states = state_scaling(*loop(x0)[:3])

    def realised(x: np.ndarray) -> Realisation:
        return balanced(*loop(x), scale=states)

    def poles_at(x: np.ndarray) -> np.ndarray:
        return np.linalg.eigvals(loop(x)[0])

    def program(x: np.ndarray) -> Callable[[float], float]:
        here = realised(x)
        return lambda w: float(np.abs(_program_response(here, np.array([w]))[0]))

    def error(here: Realisation) -> Callable[[np.ndarray], np.ndarray]:
        def at(w: np.ndarray) -> np.ndarray:
            h = frequency_response(here, 1j * w)
            return np.asarray(np.abs(h[:, 2, 0] + 1j * w * h[:, 2, 1]))

        return at

    open_loop_error = error(balanced(*loop(np.zeros(2))))

    def efficiency(x: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        closed = error(realised(x))
        return lambda w: np.asarray(closed(w) / open_loop_error(w))

    band = claims.band or (claims.omega or 1.0, claims.omega or 1.0)
    band_grid = np.geomspace(band[0], band[1], 400 if band[1] > band[0] else 1)

    def band_peaks(x: np.ndarray) -> list[tuple[float, float]]:
        return refined_peaks(efficiency(x), band_grid, 1.0 / (1.0 - PIECE_RTOL))

    def objective(x: np.ndarray) -> float:
        return band_peaks(x)[0][0] if claims.band else float(efficiency(x)(band_grid)[0])

    def piece(x: np.ndarray, where: float) -> float:
        ke = efficiency(x)
        return local_max(lambda w: float(ke(np.array([w]))[0]), where, band[0], band[1])

    objective_pieces = tuple(
        functools.partial(piece, where=w)
        for _, w in (band_peaks(x0) if claims.band else [(0.0, band[0])])
    )

    def peak(x: np.ndarray) -> float:
        here = realised(x)
        M, _ = measured_peak(functools.partial(_program_response, here), poles_at(x))
        return M

    poles = poles_at(x0)
    if peaks is None:
        peaks = measured_peaks(
            functools.partial(_program_response, realised(x0)), poles, PEAKS_RATIO
        )
    # a probe point may use no more of M_d than the gains do
    M_limit = max(claims.M_d, peaks[0][0]) * (1 + 1e-12)

    def admissible(x: np.ndarray) -> bool:
        return bool(np.max(poles_at(x).real) < -eta) and peak(x) <= M_limit

    constraints = [
        *pole_pieces(poles_at, poles, eta, 2 * claims.margin + 1e-4 * eta, 1.0 / system.tau),
        *peak_pieces("oscillation index M", peaks, program, claims.M_d),
    ]
    problem = Problem(
        names=names,
        x=x0,
        lower=np.array([box[n][0] for n in names]),
        upper=np.array([box[n][1] for n in names]),
        sizes=sizes,
        objective=objective,
        pieces=objective_pieces,
        constraints=tuple(constraints),
        admissible=admissible,
    )
    return check_optimality(problem, ("stability degree", "oscillation index M"))
