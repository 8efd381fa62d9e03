"""The independent verification of the loop under a digital controller: the sampled loop
rebuilt from python-control blocks, none of the optimiser's formulas
(tuner.systems.loop.sampled) used.

- The plant: python-control's realisation of N/D, sampled by ``control.c2d`` with a
  zero-order hold; a delay of l whole periods as the block z^-l; a fraction θ of a period
  by the modified z-transform, z^-1 times the c2d model read out T - θ into the period
  (its output matrices from ``c2d`` over T - θ).
- The controller: C(z) = kp + ki·T·z/(z - 1) + kd·(z - 1)/((Tf + T)·z - Tf) as
  python-control transfer-function arithmetic; the loop closed by ``control.feedback``.
- Stability: the poles of python-control's closed loop against the circle of radius
  e^{-ηT}; the peaks of |S|, |T|, |C·S|, |T|/|T(1)| and the margins on a dense grid of the
  unit circle up to the Nyquist frequency, refined.
- The steps: the held input v_k of the discrete loop by ``control.forced_response``; the
  continuous plant between the samples by a fine-step simulation of it with that input
  held and delayed (python-control's c2d over T/SUBSTEPS, the step in which the delayed
  input switches split at the switch), checked against the discrete loop at the samples.
- The objective from that simulation (the same definition as the optimiser's: the
  integral of the interpolant through SUBSTEPS points a period), and its difference from
  the same on four times as many points (how far it is from the exact integral).
- Optimality: the check of tuner.optimality on these functions.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import control as ct
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from tuner.optimality import Piece, Problem, check_optimality
from tuner.systems.loop import tuning as continuous
from tuner.systems.loop.frequency import Margins, crossovers, margins_of
from tuner.systems.loop.models import LoopConstraints, LoopSystem
from tuner.systems.loop.plant import Controller
from tuner.systems.loop.sampled import SUBSTEPS
from tuner.verification import (
    PIECE_RTOL,
    frequency_response,
    peak_pieces,
    pole_pieces,
    sampled,
    step_metrics,
)
from tuner.vocabulary import (
    Check,
    LoadStep,
    Optimality,
    Options,
    Pole,
    StepErrorObjective,
    Verification,
)

if TYPE_CHECKING:
    from tuner.systems.loop.digital import DigitalDesign

__all__ = ["DigitalBlocks", "DigitalClaims", "digital_blocks", "verify_digital"]

PEAK_RTOL = 1e-6  # measured peaks, margins and degree against the claimed (both exact)
OBJECTIVE_RTOL = 1e-6  # the objective against the claimed (the same definition)
SAMPLES_RTOL = 1e-8  # the fine simulation at the samples against the discrete loop
INTERSAMPLE_RTOL = 1e-2  # the objective on SUBSTEPS against 4·SUBSTEPS points a period
DECAYED = 1e-6  # the error at the horizon's end against its largest
GRID_PER_TURN = 48
KINDS = ("S", "T", "CS", "Md")
NAMES = {"S": "Ms", "T": "Mt", "CS": "Mks", "Md": "oscillation index M"}
WHAT = {
    "S": "|S(e^{jωT})|",
    "T": "|T(e^{jωT})|",
    "CS": "|C·S(e^{jωT})|",
    "Md": "|T(e^{jωT})|/|T(1)|",
}


@dataclass(frozen=True)
class DigitalClaims:
    """What the optimiser says about a digital design (see tuner.systems.loop.digital)."""

    objective: StepErrorObjective | None
    value: float
    horizon: float
    poles: tuple[complex, ...]
    degree: float
    peaks: dict[str, tuple[float, float]]
    margins: Margins
    constraints: LoopConstraints | None
    optimal_within: dict[str, tuple[float, float]] | None
    margin: float

    @classmethod
    def of(
        cls,
        d: DigitalDesign,
        objective: StepErrorObjective | None,
        constraints: LoopConstraints | None,
        optimal_within: dict[str, tuple[float, float]] | None,
        margin: float,
    ) -> DigitalClaims:
        return cls(
            objective,
            d.objective,
            d.horizon,
            d.poles,
            d.degree,
            d.peaks,
            d.margins,
            constraints,
            optimal_within,
            margin,
        )


@dataclass(frozen=True)
class DigitalBlocks:
    """The sampled loop's python-control blocks: the continuous plant P (undelayed), its
    sampled model ``plant`` (c2d with ZOH; with a fraction θ of a period, the modified
    z-transform's model, whose state is x((k - 1)T + θ)), the delay z^-``shift`` before it,
    the controller, and the loop closed by ``control.interconnect`` (inputs r and d at the
    plant input; outputs y, v, u)."""

    P: ct.StateSpace
    plant: ct.StateSpace
    shift: int
    theta: float
    C: ct.TransferFunction
    loop: ct.StateSpace
    T: float
    delay: float
    time_unit: float

    def closed(self) -> ct.StateSpace:
        """The closed loop from the set point to the output."""
        return self.loop[0, 0]


def _controller(kp: float, ki: float, kd: float, Tf: float, T: float) -> ct.TransferFunction:
    z = ct.tf([1.0, 0.0], [1.0], dt=T)
    C = ct.tf([kp], [1.0], dt=T)
    if ki:
        C = C + ki * T * z / (z - 1)
    if kd:
        C = C + kd * (z - 1) / ((Tf + T) * z - Tf)
    return C


def _shift(count: int, T: float) -> ct.StateSpace:
    """z^-count."""
    if not count:
        return ct.ss([], [], [], [[1.0]], dt=T)
    return ct.ss(ct.tf([1.0], [1.0] + [0.0] * count, dt=T))


def split_delay(delay: float, T: float) -> tuple[int, float]:
    """(l, θ): L = l·T + θ, 0 <= θ < T (θ = 0 within 1e-9 of a period)."""
    l = math.floor(delay / T + 1e-9)
    theta = delay - l * T
    return l, theta if theta > 1e-9 * T else 0.0


def sampled_plant(P: ct.StateSpace, delay: float, T: float) -> tuple[ct.StateSpace, int, float]:
    """The plant under the hold: (its c2d model, the whole periods of delay before it, θ).
    With a fraction θ the model reads its output T - θ into the period before (the
    modified z-transform): y_k = C x((k - 1)T + θ + (T - θ)), from ``c2d`` over T - θ."""
    l, theta = split_delay(delay, T)
    whole = ct.c2d(P, T, method="zoh")
    if not theta:
        return ct.ss(whole), l, 0.0
    part = ct.c2d(P, T - theta, method="zoh")
    C = np.asarray(P.C) @ np.asarray(part.A)
    D = np.asarray(P.C) @ np.asarray(part.B)
    return ct.ss(whole.A, whole.B, C, D, T), l + 1, theta


def sampled_with_delay(P: ct.StateSpace, delay: float, T: float) -> ct.StateSpace:
    """The sampled plant with its delay as one python-control system."""
    model, shift, _ = sampled_plant(P, delay, T)
    return model * _shift(shift, T) if shift else model


def digital_blocks(system: LoopSystem, gains: dict[str, float]) -> DigitalBlocks:
    plant = system.plant.plant()
    T = system.controller.T
    assert T is not None
    c = system.controller_of(gains)
    assert isinstance(c, Controller)  # the PID family (the request's model says so)
    P = _continuous(plant.num, plant.den)
    model, shift, theta = sampled_plant(P, plant.delay, T)
    C = _controller(c.kp, c.ki, c.kd, c.Tf, T)
    blocks = [
        ct.ss(model, inputs="vd", outputs="y", name="plant"),
        ct.ss(_shift(shift, T), inputs="v", outputs="vd", name="delay"),
        ct.ss(C, inputs="e", outputs="u", name="controller"),
        ct.summing_junction(inputs=["r", "-y"], output="e", dt=T),
        ct.summing_junction(inputs=["u", "d"], output="v", dt=T),
    ]
    loop = ct.interconnect(blocks, inplist=["r", "d"], outlist=["y", "v", "u"])
    return DigitalBlocks(P, model, shift, theta, C, loop, T, plant.delay, plant.time_unit)


@functools.lru_cache(maxsize=32)
def _continuous(num: tuple[float, ...], den: tuple[float, ...]) -> ct.StateSpace:
    return ct.ss(ct.tf(list(num), list(den)))


def _z(w: np.ndarray, T: float) -> np.ndarray:
    return np.exp(1j * np.asarray(w, dtype=float) * T)


def responses(b: DigitalBlocks, w: np.ndarray) -> dict[str, np.ndarray]:
    """L, S, T and C·S at z = e^{jωT}, from each block's response: the sampled plant's
    state-space model, z^-shift, and the controller's transfer function."""
    z = _z(w, b.T)
    G = frequency_response(b.plant, z)[:, 0, 0] * z ** (-b.shift)
    C = np.asarray(b.C(z), dtype=complex)
    L = C * G
    S = 1.0 / (1.0 + L)
    return {"L": L, "S": S, "T": L * S, "CS": C * S}


def grid(b: DigitalBlocks) -> np.ndarray:
    """The verifier's own dense grid of (0, π/T]: evenly spaced, GRID_PER_TURN points per
    period of delay and state, and log-spaced below."""
    nyquist = math.pi / b.T
    turns = b.shift + 2 + b.plant.nstates + 2
    even = np.linspace(0.0, nyquist, GRID_PER_TURN * turns + 1)[1:]
    lo = min(1e-4 / b.time_unit, 1e-4 * nyquist)
    log = np.logspace(math.log10(lo), math.log10(nyquist), 600)
    return np.unique(np.r_[1e-9 / b.time_unit, log, even])  # and ω -> 0


def magnitude(b: DigitalBlocks, kind: str) -> Callable[[np.ndarray], np.ndarray]:
    key = "T" if kind == "Md" else kind
    dc = 1.0
    if kind == "Md":
        dc = abs(complex(responses(b, np.array([1e-9 / b.time_unit]))["T"][0]))
    return lambda w: np.asarray(np.abs(responses(b, w)[key]) / dc)


def peaks(b: DigitalBlocks, kind: str, ratio: float = 1.0) -> list[tuple[float, float]]:
    """The local maxima of one magnitude on the grid within ``ratio`` of the largest (and
    within 1 % where the grid may favour the lower of two), refined; the largest first."""
    f = magnitude(b, kind)
    w = grid(b)
    mag = f(w)
    padded = np.r_[-np.inf, mag, -np.inf]
    at = np.flatnonzero((mag >= padded[:-2]) & (mag >= padded[2:]))
    at = at[mag[at] * max(ratio, 1.01) >= mag.max()]
    out = []
    for i in at[np.argsort(-mag[at])[:8]]:
        lo, hi = float(w[max(i - 1, 0)]), float(w[min(i + 1, len(w) - 1)])
        best, where = float(mag[i]), float(w[i])
        res = minimize_scalar(
            lambda x: -float(f(np.array([x]))[0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 1e-13 * hi},
        )
        if -float(res.fun) > best:
            best, where = -float(res.fun), float(res.x)
        out.append((best, where))
    largest = max(v for v, _ in out)
    return sorted(((v, x) for v, x in out if v * ratio >= largest), reverse=True)


def open_loop(b: DigitalBlocks) -> Callable[[np.ndarray], np.ndarray]:
    return lambda w: responses(b, w)["L"]


def margins(b: DigitalBlocks) -> Margins:
    return margins_of(open_loop(b), grid(b))


def poles(b: DigitalBlocks) -> np.ndarray:
    """The closed loop's poles in z (python-control's interconnection), largest first."""
    p = np.asarray(ct.poles(b.loop), dtype=complex)
    return p[np.argsort(-np.abs(p))]


def degree_of(p: np.ndarray, T: float) -> float:
    r = float(np.max(np.abs(p), initial=0.0))
    return math.inf if r == 0 else -math.log(r) / T


# --- time ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Response:
    t: np.ndarray  # points between the samples
    y: np.ndarray
    e: np.ndarray
    u: np.ndarray  # the controller's output, held
    y_samples: np.ndarray  # the discrete loop's output at the samples


@functools.lru_cache(maxsize=64)
def _fine(
    P: ct.StateSpace, T: float, theta: float, substeps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point j·T/substeps of a period: (from which sampled state, 0: the plant
    model's state at k, 1: at k + 1; the c2d transition A and input B from it)."""
    h = T / substeps
    which, As, Bs = [], [], []
    n = P.nstates
    for j in range(substeps):
        t = j * h
        if theta and t < theta:  # from x((k - 1)T + θ), over T - θ + t, input v_(k-l-1)
            length, source = T - theta + t, 0
        elif theta:  # from x(kT + θ), the state at k + 1, over t - θ, input v_(k-l)
            length, source = t - theta, 1
        else:  # from x(kT) over t
            length, source = t, 0
        if length > 0:
            d = ct.c2d(P, length, method="zoh")
            A, B = np.asarray(d.A), np.asarray(d.B).ravel()
        else:
            A, B = np.eye(n), np.zeros(n)
        which.append(source)
        As.append(A)
        Bs.append(B)
    return np.array(which), np.array(As), np.array(Bs)


def simulate(b: DigitalBlocks, load: bool, horizon: float, substeps: int = SUBSTEPS) -> Response:
    """A unit step of the load (at the plant input) or the set point: python-control's
    discrete loop, its plant model's state at the samples, and from it the continuous
    plant between the samples with the held, delayed input (c2d over each point's time
    since that state; the state is the closed loop's, so an unstable plant's own mode is
    never integrated open-loop)."""
    T = b.T
    N = max(math.ceil(horizon / T * (1 - 1e-12)), 2)
    t_k = T * np.arange(N + 1)
    U = np.zeros((2, N + 1))
    U[1 if load else 0] = 1.0
    r = ct.forced_response(b.loop, T=t_k, U=U, return_x=True)
    y_k, v = np.asarray(r.outputs[0]), np.asarray(r.outputs[1])
    u_k = np.asarray(r.outputs[2])
    states = [i for i, name in enumerate(b.loop.state_labels) if name.startswith("plant_")]
    X = np.asarray(r.states)[states].T  # (N + 1, n): the plant model's state at each k
    padded = np.r_[np.zeros(b.shift), v]  # the delayed input: v_(k - shift) is padded[k]
    held = padded[: N + 1]
    which, As, Bs = _fine(b.P, T, b.theta, substeps)
    C = np.asarray(b.P.C).ravel()
    y = np.empty((N, substeps))
    for j in range(substeps):
        k = np.arange(N) + which[j]
        y[:, j] = X[k] @ (C @ As[j]) + held[k] * float(C @ Bs[j])
    h = T / substeps
    t = (t_k[:N, None] + h * np.arange(substeps)[None, :]).ravel()
    y_flat = y.ravel()
    e = (0.0 if load else 1.0) - y_flat
    return Response(t, y_flat, e, np.repeat(u_k[:N], substeps), y_k[:N])


def integral(t: np.ndarray, e: np.ndarray, name: str) -> float:
    """The integral of |ê|, ê² or t·|ê| for the piecewise-linear ê through (t, e): each
    interval exactly, one where ê changes sign as its two triangles."""
    total = 0.0
    t0, t1, e0, e1 = t[:-1], t[1:], e[:-1], e[1:]
    if name == "ise":
        return float(np.sum((t1 - t0) * (e0**2 + e0 * e1 + e1**2) / 3.0))
    weight = name == "itae"
    cross = np.sign(e0) * np.sign(e1) < 0
    # where the sign changes: the zero of the line
    tz = np.where(cross, t0 + (t1 - t0) * np.abs(e0) / np.where(cross, np.abs(e0 - e1), 1.0), t1)

    def piece(ta: np.ndarray, tb: np.ndarray, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
        """∫ w(t)·|line| over [ta, tb] where the line keeps one sign (Simpson's rule is
        exact for the quadratic t·line)."""
        mid_e = np.abs(ea + eb) / 2.0
        if not weight:
            return np.asarray((tb - ta) * mid_e)
        mid_t = (ta + tb) / 2.0
        return np.asarray(
            (tb - ta) * (ta * np.abs(ea) + 4.0 * mid_t * mid_e + tb * np.abs(eb)) / 6.0
        )

    zero = np.zeros_like(e0)
    total += float(np.sum(np.where(cross, piece(t0, tz, e0, zero) + piece(tz, t1, zero, e1), 0.0)))
    total += float(np.sum(np.where(cross, 0.0, piece(t0, t1, e0, e1))))
    return total


# --- checks -------------------------------------------------------------------------------


def _same(measured: float, claimed: float, rtol: float) -> bool:
    if math.isinf(measured) or math.isinf(claimed):
        return measured == claimed
    return abs(measured - claimed) <= rtol * abs(claimed)


def _limits(c: LoopConstraints | None) -> dict[str, float | None]:
    if c is None:
        return dict.fromkeys(KINDS)
    return {"S": c.Ms, "T": c.Mt, "CS": c.Mks, "Md": c.M_d}


def verify_digital(
    system: LoopSystem, gains: dict[str, float], claims: DigitalClaims, options: Options
) -> Verification:
    """Check the claims about a digital design on the loop rebuilt from python-control
    blocks, and simulate its load and set-point steps."""
    b = digital_blocks(system, gains)
    T = b.T
    c = claims.constraints
    eta = c.eta if c else 0.0
    p = poles(b)
    degree = degree_of(p, T)
    checks = [
        Check(
            name="stability degree",
            passed=degree > eta and _same(degree, claims.degree, PEAK_RTOL),
            claimed=claims.degree,
            measured=degree,
            tolerance=PEAK_RTOL,
            detail="-ln(max|z|)/T of the poles of python-control's closed loop (ZOH c2d, "
            "z^-l, feedback); every pole inside the circle of radius e^{-ηT}"
            + (f", η = {eta:g}" if eta else ""),
        )
    ]
    measured: dict[str, tuple[float, float]] = {}
    series: dict[str, dict[str, list[float]]] = {}
    step = load = None
    u_peak = None
    optimality = None
    if degree > 0:
        limits = _limits(c)
        for kind in KINDS:
            value, w = peaks(b, kind)[0]
            measured[kind] = (value, w)
            claimed = claims.peaks[kind][0]
            limit = limits[kind]
            checks.append(
                Check(
                    name=NAMES[kind],
                    passed=_same(value, claimed, PEAK_RTOL)
                    and (limit is None or value <= limit * (1 + PEAK_RTOL)),
                    claimed=claimed,
                    measured=value,
                    tolerance=PEAK_RTOL,
                    detail=f"largest {WHAT[kind]} on a dense grid of the unit circle up to "
                    f"π/T = {math.pi / T:.4g} rad/s, refined"
                    + ("" if limit is None else f"; required <= {limit:g}"),
                )
            )
        m = margins(b)
        for name, value, claimed, limit in (
            ("gain margin", m.gain, claims.margins.gain, c.gain_margin_min if c else None),
            ("phase margin", m.phase, claims.margins.phase, c.phase_margin_min if c else None),
        ):
            checks.append(
                Check(
                    name=name,
                    passed=_same(value, claimed, PEAK_RTOL)
                    and (limit is None or value >= limit * (1 - PEAK_RTOL)),
                    claimed=claimed if math.isfinite(claimed) else None,
                    measured=value if math.isfinite(value) else None,
                    tolerance=PEAK_RTOL,
                    detail="the least over the crossovers of L(e^{jωT}) on the unit circle"
                    + ("" if limit is None else f"; required >= {limit:g}"),
                )
            )
        horizon = claims.horizon
        steps = {name: simulate(b, name == "load", horizon) for name in ("load", "setpoint")}
        for name, r in steps.items():
            at_samples = r.y[::SUBSTEPS]
            scale = max(float(np.max(np.abs(r.y_samples))), 1e-300)
            gap = float(np.max(np.abs(at_samples - r.y_samples))) / scale
            checks.append(
                Check(
                    name=f"samples of the {name} step",
                    passed=gap <= SAMPLES_RTOL,
                    measured=gap,
                    tolerance=SAMPLES_RTOL,
                    detail="the fine-step simulation of the continuous plant at the sampling "
                    "instants against python-control's discrete loop (relative to max|y|)",
                )
            )
        if claims.objective is not None:
            checks += _objective_checks(b, claims, steps)
        set_point, load_step = steps["setpoint"], steps["load"]
        final = abs(complex(responses(b, np.array([1e-9 / b.time_unit]))["T"][0]))
        step = step_metrics(set_point.t, set_point.y, final, options.settling_band)
        u_peak = float(np.max(np.abs(set_point.u)))
        load = _load_metrics(load_step, options.settling_band)
        if options.series:
            series = _series(b, steps)
        if claims.optimal_within is not None and claims.objective is not None:
            check, optimality = digital_optimality(system, gains, claims)
            checks.append(check)
    s_poles = p[np.abs(p) > 0]
    M = measured.get("Md")
    return Verification(
        passed=all(check.passed for check in checks),
        checks=checks,
        poles=[Pole(re=float(z.real), im=float(z.imag)) for z in s_poles[:8]],
        stability_degree=degree,
        M=M[0] if M else None,
        M_frequency=M[1] if M else None,
        control_peak=u_peak,
        step=step,
        load=load,
        optimality=optimality,
        series=series,
    )


def _objective_value(
    b: DigitalBlocks, objective: StepErrorObjective, horizon: float, substeps: int = SUBSTEPS
) -> float:
    if objective.name == "ie":  # |T·Σ e_k| of the load step, at the samples
        r = simulate(b, True, horizon, substeps)
        return abs(b.T * float(np.sum(r.y_samples)))
    load = (objective.input or "load") == "load"
    r = simulate(b, load, horizon, substeps)
    return integral(r.t, r.e, objective.name)


def _objective_checks(
    b: DigitalBlocks, claims: DigitalClaims, steps: dict[str, Response]
) -> list[Check]:
    o = claims.objective
    assert o is not None
    which = o.input or "load"
    name = f"{o.name.upper()} of the {which} step"
    r = steps[which]
    if o.name == "ie":
        value = abs(b.T * float(np.sum(r.y_samples)))
        return [
            Check(
                name=name,
                passed=abs(value - claims.value) <= OBJECTIVE_RTOL * claims.value,
                claimed=claims.value,
                measured=value,
                tolerance=OBJECTIVE_RTOL,
                detail="|T·Σ e_k| at the samples of python-control's discrete loop (the "
                "load step) against 1/ki",
            )
        ]
    value = integral(r.t, r.e, o.name)
    finer = _objective_value(b, o, claims.horizon, 4 * SUBSTEPS)
    end = float(np.max(np.abs(r.e[-SUBSTEPS:])))
    biggest = float(np.max(np.abs(r.e)))
    return [
        Check(
            name=name,
            passed=abs(value - claims.value) <= OBJECTIVE_RTOL * abs(claims.value),
            claimed=claims.value,
            measured=value,
            tolerance=OBJECTIVE_RTOL,
            detail=f"the continuous error between the samples ({SUBSTEPS} points a period of "
            "the fine-step simulation), integrated exactly for its piecewise-linear "
            f"interpolant over {claims.horizon:.4g} s",
        ),
        Check(
            name=f"{name} between the samples",
            passed=abs(finer - value) <= INTERSAMPLE_RTOL * abs(value),
            claimed=value,
            measured=finer,
            tolerance=INTERSAMPLE_RTOL,
            detail=f"the same on {4 * SUBSTEPS} points a period: the interpolant's distance "
            "from the exact integral of the continuous error",
        ),
        Check(
            name="settled by the horizon",
            passed=end <= DECAYED * biggest,
            measured=end / biggest if biggest else 0.0,
            tolerance=DECAYED,
            detail=f"|e| over the last period against its largest, at {claims.horizon:.4g} s",
        ),
    ]


def _load_metrics(r: Response, band: float) -> LoadStep:
    i = int(np.argmax(np.abs(r.y)))
    peak = float(abs(r.y[i]))
    outside = np.flatnonzero(np.abs(r.y) > band * peak)
    settled = None if outside[-1] == len(r.t) - 1 else float(r.t[outside[-1] + 1])
    return LoadStep(
        peak_error=peak,
        peak_time=float(r.t[i]),
        settling_time=settled,
        settling_band=band,
        control_peak=float(np.max(np.abs(r.u))),
    )


def _series(b: DigitalBlocks, steps: dict[str, Response]) -> dict[str, dict[str, list[float]]]:
    out = {name: sampled(r.t, y=r.y, u=r.u, e=r.e) for name, r in steps.items()}
    nyquist = math.pi / b.T
    w = np.logspace(math.log10(1e-3 * nyquist), math.log10(nyquist), 400)
    out["sensitivity"] = {
        "w": w.tolist(),
        "S": magnitude(b, "S")(w).tolist(),
        "T": magnitude(b, "T")(w).tolist(),
        "CS": magnitude(b, "CS")(w).tolist(),
    }
    L = responses(b, w)["L"]
    out["nyquist"] = {"re": L.real.tolist(), "im": L.imag.tolist()}
    return out


# --- optimality ---------------------------------------------------------------------------


def digital_optimality(
    system: LoopSystem, gains: dict[str, float], claims: DigitalClaims
) -> tuple[Check, Optimality]:
    """The optimality check on the verifier's functions: the objective from its simulation,
    the poles near the circle e^{-ηT} (as s = ln z/T against Re s = -η), the peaks at their
    limits, the margins at theirs, and the box."""
    assert claims.optimal_within is not None and claims.objective is not None
    c = claims.constraints
    assert c is not None
    T = system.controller.T
    assert T is not None
    names = system.gains()
    x0 = np.array([gains[n] for n in names])
    box = claims.optimal_within
    eta = c.eta
    rate = 1.0 / system.plant.plant().time_unit
    objective_spec = claims.objective
    horizon = claims.horizon

    @functools.lru_cache(maxsize=256)
    def blocks_at(key: tuple[float, ...]) -> DigitalBlocks:
        return digital_blocks(system, dict(zip(names, key, strict=True)))

    def at(x: np.ndarray) -> DigitalBlocks:
        return blocks_at(tuple(float(v) for v in x))

    def objective(x: np.ndarray) -> float:
        b = at(x)
        if degree_of(poles(b), T) <= 0:
            return math.nan
        return _objective_value(b, objective_spec, horizon)

    def s_poles(x: np.ndarray) -> np.ndarray:
        p = poles(at(x))
        p = p[np.abs(p) > 1e-300]
        return np.asarray(np.log(p.astype(complex)) / T)

    gap = 2 * claims.margin + 1e-4 * eta + 1e-9 * rate
    pieces = pole_pieces(s_poles, s_poles(x0), eta, gap, rate)
    b0 = at(x0)
    nyquist = math.pi / T
    peak_limits: dict[str, float] = {}
    for kind, limit in _limits(c).items():
        if limit is None:
            continue
        found = peaks(b0, kind, ratio=1.05)
        peak_limits[kind] = max(limit, found[0][0])
        response_at = functools.partial(_response_at, at=at, kind=kind)
        pieces += peak_pieces(NAMES[kind], found, response_at, limit, span=(1e-300, nyquist))
    phase_crossings, gain_crossings = crossovers(open_loop(b0), grid(b0))
    for name, limit, crossings, margin_at, condition in (
        ("gain margin", c.gain_margin_min, phase_crossings, _gain_margin_at, _im_L),
        ("phase margin", c.phase_margin_min, gain_crossings, _phase_margin_at, _abs_L),
    ):
        if limit is None:
            continue
        for w in crossings:
            if abs(margin_at(b0, w) - limit) <= PIECE_RTOL * limit:
                value = functools.partial(
                    _followed_margin, at=at, where=w, margin_at=margin_at, condition=condition
                )
                pieces.append(Piece(name, value, limit, False, limit, PIECE_RTOL * limit))
    m0 = margins(b0)
    gain_floor = min(c.gain_margin_min or 0.0, m0.gain) * (1 - 1e-12)
    phase_floor = min(c.phase_margin_min or 0.0, m0.phase) * (1 - 1e-12)

    def admissible(x: np.ndarray) -> bool:
        b = at(x)
        if degree_of(poles(b), T) <= eta:
            return False
        for kind, limit in peak_limits.items():
            if peaks(b, kind)[0][0] > limit * (1 + 1e-12):
                return False
        m = margins(b)
        return m.gain >= gain_floor and m.phase >= phase_floor

    problem = Problem(
        names=names,
        x=x0,
        lower=np.array([box[n][0] for n in names]),
        upper=np.array([box[n][1] for n in names]),
        sizes=np.array([continuous.optimality_sizes(system, gains)[n] for n in names]),
        objective=objective,
        pieces=(objective,),
        constraints=tuple(pieces),
        admissible=admissible,
    )
    margins_limited = [
        name
        for name, limit in (
            ("gain margin", c.gain_margin_min),
            ("phase margin", c.phase_margin_min),
        )
        if limit is not None
    ]
    reported = ["stability degree", *(NAMES[k] for k in peak_limits), *margins_limited]
    return check_optimality(problem, reported)


def _response_at(
    x: np.ndarray, at: Callable[[np.ndarray], DigitalBlocks], kind: str
) -> Callable[[float], float]:
    f = magnitude(at(x), kind)
    return lambda w: float(f(np.array([w]))[0])


def _L(b: DigitalBlocks, w: float) -> complex:
    return complex(open_loop(b)(np.array([w]))[0])


def _im_L(b: DigitalBlocks, w: float) -> float:
    return _L(b, w).imag


def _abs_L(b: DigitalBlocks, w: float) -> float:
    return abs(_L(b, w)) - 1.0


def _gain_margin_at(b: DigitalBlocks, w: float) -> float:
    return -1.0 / _L(b, w).real


def _phase_margin_at(b: DigitalBlocks, w: float) -> float:
    return math.degrees(2.0 * math.asin(min(abs(1.0 + _L(b, w)) / 2.0, 1.0)))


def _followed_margin(
    x: np.ndarray,
    at: Callable[[np.ndarray], DigitalBlocks],
    where: float,
    margin_at: Callable[[DigitalBlocks, float], float],
    condition: Callable[[DigitalBlocks, float], float],
) -> float:
    b = at(x)
    f = functools.partial(condition, b)
    lo, hi = where / 1.02, min(where * 1.02, math.pi / b.T)
    if f(lo) * f(hi) > 0:
        return math.nan
    return margin_at(b, float(brentq(f, lo, hi, xtol=1e-15 * where)))
