"""Independent verification: the loop rebuilt from its blocks with python-control.

Nothing here uses the optimiser's closed-loop polynomials. The drive is assembled from the
article's physical equations — motor tau*Q' + Q = r*u - s*q' (eq. 3), mechanism J*q'' = Q
(eq. 2), program feed-forward u_P = (s/r)*q_P', regulator tau_p*du' + du = -k*psi - k1*psi'
(eqs. 1, 22) — then its poles, its frequency response on a dense grid (refined locally at the
peak) and time simulations give the values that the optimiser claimed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.optimize import minimize_scalar

from tuner.models import Check, DriveSystem, Options, Pole, StepMetrics, Verification
from tuner.systems import drive
from tuner.systems.unstable import Object

__all__ = [
    "Claims",
    "UnstableClaims",
    "drive_loop",
    "step_metrics",
    "unstable_loop",
    "verify_drive",
    "verify_unstable",
]

M_RTOL = 1e-3  # measured M against claimed M and M_d (0.1 %)
KE_RTOL = 1e-2  # simulated efficiency against claimed (1 %)
GRID_POINTS = 4000
SINE_POINTS_PER_PERIOD = 64  # the simulation is exact at the samples; these serve the fit
MAX_PERIODS = 2000  # a slower transient than that is left to the fit's drift term
SERIES_POINTS = 400


@dataclass(frozen=True)
class Claims:
    """What the optimiser (or the analysis formulas) says about the gains."""

    efficiency: float | None  # K_E at omega
    omega: float | None  # program frequency of the claim, rad/s
    M: float
    stability_degree: float
    M_d: float | None  # limits to check, when tuning
    eta: float | None


def drive_loop(system: DriveSystem, k: float, k1: float) -> ct.InputOutputSystem:
    """The closed loop from the program (q_P, q_P') to (q, q', psi), block by block.

    r/s is all the article's equations need of r and s, so s = 1 and J = tau_m.
    """
    r, s = system.r_over_s, 1.0
    motor = ct.tf([1.0], [system.tau, 1.0], inputs="v", outputs="Q", name="motor")
    inertia = ct.tf([1.0], [system.tau_m * s, 0.0], inputs="Q", outputs="qd", name="inertia")
    shaft = ct.tf([1.0], [1.0, 0.0], inputs="qd", outputs="q", name="shaft")
    lag_den = [system.tau_p, 1.0] if system.tau_p > 0 else [1.0]
    regulator = ct.tf([1.0], lag_den, inputs="e", outputs="du", name="regulator")
    blocks = [
        ct.ss(motor),
        ct.ss(inertia),
        ct.ss(shaft),
        ct.ss(regulator),
        ct.summing_junction(["q", "-q_P"], "psi", name="position_error"),
        ct.summing_junction(["qd", "-qd_P"], "psid", name="velocity_error"),
        ct.ss([], [], [], [[-k, -k1]], inputs=["psi", "psid"], outputs="e", name="pd"),
        ct.ss([], [], [], [[s / r]], inputs="qd_P", outputs="u_P", name="feedforward"),
        ct.summing_junction(["u_P", "du"], "u", name="control"),
        ct.ss([], [], [], [[r, -s]], inputs=["u", "qd"], outputs="v", name="emf"),
    ]
    return ct.interconnect(blocks, inputs=["q_P", "qd_P"], outputs=["q", "qd", "psi"])


def _program_response(loop: ct.InputOutputSystem, w: np.ndarray) -> np.ndarray:
    """q/q_P at s = jw: the program enters as q_P and as its derivative q_P' = s*q_P."""
    h = loop(1j * w)
    return np.asarray(h[0, 0] + 1j * w * h[0, 1])


def _measured_peak(
    response: Callable[[np.ndarray], np.ndarray], poles: np.ndarray
) -> tuple[float, float]:
    """M = max |H(jw)|/|H(0)|: a dense log grid around the poles, then a local refinement."""
    scale = np.abs(poles[np.abs(poles) > 0]) if np.any(np.abs(poles) > 0) else np.array([1.0])
    w = np.logspace(math.log10(scale.min()) - 3, math.log10(scale.max()) + 2, GRID_POINTS)
    mag = np.abs(response(w))
    i = int(np.argmax(mag))
    lo, hi = math.log(w[max(i - 1, 0)]), math.log(w[min(i + 1, len(w) - 1)])
    best, where = float(mag[i]), float(w[i])
    if hi > lo:
        res = minimize_scalar(
            lambda lw: -float(np.abs(response(np.array([math.exp(lw)]))[0])),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-12},
        )
        if -float(res.fun) > best:
            best, where = -float(res.fun), math.exp(float(res.x))
    dc = abs(response(np.array([1e-9 * scale.min()]))[0])
    return best / dc, where


def _degree_check(degree: float, claimed: float, eta: float | None) -> Check:
    return Check(
        name="stability degree",
        passed=bool(abs(degree - claimed) <= 1e-6 * max(1.0, abs(degree)))
        and (eta is None or degree > eta),
        claimed=claimed,
        measured=degree,
        tolerance=1e-6,
        detail="-max Re(pole) of the block diagram"
        + ("" if eta is None else f"; required > η = {eta:g}"),
    )


def _peak_check(
    response: Callable[[np.ndarray], np.ndarray],
    poles: np.ndarray,
    claimed: float,
    M_d: float | None,
    what: str,
) -> tuple[Check, float, float]:
    """The measured M against the claim (and M_d), with the peak and where it is."""
    stable = bool(np.max(poles.real) < 0)
    M, w_M = _measured_peak(response, poles) if stable else (math.inf, math.nan)
    check = Check(
        name="oscillation index M",
        passed=stable
        and abs(M - claimed) <= M_RTOL * claimed
        and (M_d is None or M <= M_d * (1 + M_RTOL)),
        claimed=claimed,
        measured=M if math.isfinite(M) else None,
        tolerance=M_RTOL,
        detail=f"peak of {what} on a dense grid, refined locally"
        + ("" if M_d is None else f"; required <= M_d = {M_d:g}"),
    )
    return check, M, w_M


def _with_program(loop: ct.InputOutputSystem, omega: float, q_p0: float) -> ct.InputOutputSystem:
    """The loop driven by q_P = q_p0*sin(omega*t) from a generator inside the model.

    The program is the output of the oscillator w' = omega*[[0, 1], [-1, 0]]*w started at
    w = (0, 1); the whole is then an autonomous linear system whose simulation by the state
    transition matrix is exact whatever the step, so even K_E ~ 1e-8 is resolved.
    """
    generator = ct.ss(
        [[0.0, omega], [-omega, 0.0]],
        np.zeros((2, 0)),
        [[q_p0, 0.0], [0.0, q_p0 * omega]],
        np.zeros((2, 0)),
        outputs=["q_P", "qd_P"],
        name="program",
    )
    return ct.interconnect(
        [generator, loop], inputs=[], outputs=["q_P", "q", "psi"], check_unused=False
    )


def _simulate_program(
    loop: ct.InputOutputSystem, omega: float, q_p0: float, t: np.ndarray
) -> np.ndarray:
    """Rows q_P, q, psi over t, from rest, for the sine program."""
    driven = _with_program(loop, omega, q_p0)
    x0 = np.zeros(driven.nstates)
    x0[1] = 1.0  # the generator's states come first
    return np.asarray(ct.initial_response(driven, T=t, X0=x0).outputs)


def _steady_amplitude(loop: ct.InputOutputSystem, omega: float, settle: float) -> float:
    """Amplitude of psi for q_P = sin(omega*t), once the transients have died out."""
    period = 2 * math.pi / omega
    periods = min(max(math.ceil(settle / period), 4), MAX_PERIODS) + 3
    t = np.linspace(0.0, periods * period, periods * SINE_POINTS_PER_PERIOD + 1)
    psi = _simulate_program(loop, omega, 1.0, t)[2]
    window = t >= t[-1] - 2 * period
    tw = t[window]
    # a slowly decaying mode looks like a drift over two periods: fit it away with the offset
    basis = np.vstack([np.ones_like(tw), tw - tw[0], np.sin(omega * tw), np.cos(omega * tw)]).T
    coef, *_ = np.linalg.lstsq(basis, psi[window], rcond=None)
    return float(math.hypot(coef[2], coef[3]))


def _sine_series(loop: ct.InputOutputSystem, omega: float, q_p0: float) -> dict[str, list[float]]:
    t = np.linspace(0.0, 3 * 2 * math.pi / omega, SERIES_POINTS)
    y = _simulate_program(loop, omega, q_p0, t)
    return {"t": t.tolist(), "q_P": y[0].tolist(), "q": y[1].tolist(), "psi": y[2].tolist()}


def step_metrics(t: np.ndarray, y: np.ndarray, final: float, band: float) -> StepMetrics:
    """Overshoot over ``final``, the last exit from the band around it, and the peak time."""
    outside = np.nonzero(np.abs(y - final) > band * abs(final))[0]
    if not len(outside):
        settled: float | None = 0.0
    elif outside[-1] == len(t) - 1:
        settled = None  # not settled within the simulated time
    else:
        settled = float(t[outside[-1] + 1])
    i = int(np.argmax(y * np.sign(final)))
    return StepMetrics(
        overshoot_pct=max(0.0, float((y[i] - final) / final) * 100.0),
        settling_time=settled,
        settling_band=band,
        peak_time=float(t[i]),
    )


def _sampled(t: np.ndarray, **columns: np.ndarray) -> dict[str, list[float]]:
    idx = np.linspace(0, len(t) - 1, SERIES_POINTS).astype(int)
    return {"t": t[idx].tolist(), **{name: v[idx].tolist() for name, v in columns.items()}}


def _step(
    loop: ct.InputOutputSystem, decay: float, band: float
) -> tuple[StepMetrics, dict[str, list[float]]]:
    """q for a unit step of the program: q_P = 1(t), so q_P' is a unit impulse."""
    t = np.linspace(0.0, min(12.0 / decay, 1e6), 4001)
    from_position = np.asarray(ct.step_response(loop[0, 0], t).outputs).ravel()
    from_velocity = np.asarray(ct.impulse_response(loop[0, 1], t).outputs).ravel()
    q = from_position + from_velocity
    return step_metrics(t, q, 1.0, band), _sampled(t, q=q, psi=q - 1.0)


def verify_drive(
    system: DriveSystem, gains: dict[str, float], claims: Claims, options: Options | None = None
) -> Verification:
    """Check the claims about the gains on the loop rebuilt from its blocks."""
    options = options or Options()
    k, k1 = gains["k"], gains["k1"]
    loop = drive_loop(system, k, k1)
    poles = np.asarray(ct.poles(loop))
    degree = float(-np.max(poles.real))
    stable = degree > 0
    peak_check, M, w_M = _peak_check(
        lambda w: _program_response(loop, w), poles, claims.M, claims.M_d, "|q/q_P|"
    )
    checks = [_degree_check(degree, claims.stability_degree, claims.eta), peak_check]
    series: dict[str, dict[str, list[float]]] = {}
    measured_ke = None
    step = None
    if stable and claims.omega is not None and claims.efficiency is not None:
        open_loop = drive_loop(system, 0.0, 0.0)
        open_poles = np.asarray(ct.poles(open_loop)).real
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
        step, series["step"] = _step(loop, degree, options.settling_band)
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
        article_conditions=drive.article_conditions(system, k, k1, omega) if omega else [],
        series=series if options.series else {},  # the step metrics need their series
    )


# --- seed 001: the unstable object (work in progress, issue 3) --------------------------------

ISE_RTOL = 1e-2  # simulated ISE against claimed (1 %)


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


def unstable_loop(obj: Object, gains: dict[str, float]) -> ct.TransferFunction:
    """x/x_set of Fig. 1 (or Fig. 2 with T_u) by transfer-function algebra of its blocks."""
    s = ct.tf("s")
    plant = ct.tf([obj.k_oy], [obj.a0, obj.a1, obj.a2, -1.0])
    pd = gains["k_nd"] * (gains["T_nd"] * s + 1)
    inner = ct.feedback(pd * plant, obj.k_oc * gains["k_dif"] * s)  # derivative feedback of k_oc*x
    loop = ct.feedback(gains["k_n"] * inner, obj.k_oc)  # P regulator on x_set - k_oc*x
    if "T_u" in gains:  # the integral regulator in front, on x_set - k_oc*x again
        loop = ct.feedback(loop / (gains["T_u"] * s), obj.k_oc)
    return loop  # no minreal: a pole that the PD zero cancels is still a pole of the loop


def verify_unstable(
    obj: Object, gains: dict[str, float], claims: UnstableClaims, options: Options | None = None
) -> Verification:
    """Check the claims about a design on the loop rebuilt from its blocks, and simulate it."""
    options = options or Options()
    loop = unstable_loop(obj, gains)
    poles = np.asarray(loop.poles())
    degree = float(-np.max(poles.real))
    stable = degree > 0
    peak_check, M, w_M = _peak_check(
        lambda w: np.asarray(loop(1j * w)), poles, claims.M, claims.M_d, "|W(jw)|/|W(0)|"
    )
    static = float(np.real(loop(0)))
    checks = [
        _degree_check(degree, claims.stability_degree, claims.eta),
        Check(
            name="static gain x(inf)/x_set",
            passed=abs(static - claims.static_gain) <= 1e-9 * abs(claims.static_gain),
            claimed=claims.static_gain,
            measured=static,
            tolerance=1e-9,
            detail=f"1/k_oc = {1 / obj.k_oc:g} would be no static error",
        ),
        peak_check,
    ]
    step = None
    series: dict[str, dict[str, list[float]]] = {}
    if stable:
        # the step response is exact at the samples; the grid serves the ISE quadrature
        fastest = float(np.max(np.abs(poles)))
        horizon = 20.0 / degree
        n = int(min(max(20 * horizon * fastest, 20_000), 400_000))
        t = np.linspace(0.0, horizon, n + 1)
        x = np.asarray(ct.step_response(loop, t).outputs).ravel()
        error = 1.0 - x / static
        measured_ise = float(np.trapezoid(error**2, t))
        checks.append(
            Check(
                name="ISE of the normalised step error",
                passed=abs(measured_ise - claims.ise) <= ISE_RTOL * claims.ise,
                claimed=claims.ise,
                measured=measured_ise,
                tolerance=ISE_RTOL,
                detail="trapezoidal integral of (1 - x/x(inf))^2 over the simulated step",
            )
        )
        if claims.itae is not None:
            measured_itae = float(np.trapezoid(t * np.abs(error), t))
            checks.append(
                Check(
                    name="ITAE of the normalised step error",
                    passed=abs(measured_itae - claims.itae) <= ISE_RTOL * claims.itae,
                    claimed=claims.itae,
                    measured=measured_itae,
                    tolerance=ISE_RTOL,
                    detail="trapezoidal integral of t·|1 - x/x(inf)| over the simulated step",
                )
            )
        step = step_metrics(t, x, static, options.settling_band)
        if options.series:
            series["step"] = _sampled(t, x=x, error=error)
    return Verification(
        passed=all(c.passed for c in checks),
        checks=checks,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in poles],
        stability_degree=degree,
        M=M if math.isfinite(M) else None,
        M_frequency=w_M if math.isfinite(w_M) else None,
        step=step,
        series=series,
    )
