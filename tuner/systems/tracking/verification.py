"""The digital tracking system's independent verification: python-control's ZOH sampling of the
continuous part, an exact delay z^-l and the filter, the roots at K_cr, M on a dense grid of
the unit circle, a simulation like the article's digital model, and the optimality check on
them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy.optimize import minimize_scalar

from tuner.optimality import Piece, Problem, check_optimality
from tuner.systems.tracking.models import Reference
from tuner.systems.tracking.plant import Plant, feedforward, per_period, periods
from tuner.systems.tracking.roots import delay_roots
from tuner.verification import (
    M_RTOL,
    OBJECTIVE_PIECE_RTOL,
    PIECE_RTOL,
    SERIES_POINTS,
    followed,
    peak_pieces,
    pole_pieces,
    refined_peaks,
    sample_pieces,
    sampled,
    step_metrics,
)
from tuner.vocabulary import (
    Check,
    Optimality,
    Options,
    Pole,
    Verification,
)

SUBSTEPS_VERIFY = 25  # plant steps a period in the verification's simulation


TRACKING_RTOL = 1e-2


@dataclass(frozen=True)
class TrackingClaims:
    """What the analysis says about K (and the filter)."""

    K_cr: float
    M: float
    M_d: float | None = None
    objective: float | None = None  # the tracking error of ``reference``, by ``measure``
    reference: Reference | None = None
    measure: str = "ise"
    overshoot_max: float | None = None
    feedforward: str = "none"  # the filter: the article's at each K, or tuned (c1, c2)
    gain_margin_min: float | None = None
    optimal_within: dict[str, tuple[float, float]] | None = None  # a tuned optimum: its box


# The plant's python-control models are made once per plant (a few per process): the
# verification of one tune asked for G(z) 14 times, 2 ms each.


@functools.lru_cache(maxsize=16)
def _substep_model(plant: Plant, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of python-control's ZOH sampling over h of R(p)/(p*Q(p)), from the plant's
    well-scaled realisation of it per period (a transfer function would pass through
    scipy's tf2ss, which drops coefficients below 1e-14)."""
    A, B, C = plant.continuous()
    Gh = ct.sample_system(ct.ss(A, B[:, None], plant.T * C[None, :], [[0.0]]), h)
    out = np.asarray(Gh.A), np.asarray(Gh.B).ravel(), np.asarray(Gh.C).ravel()
    for m in out:
        m.setflags(write=False)
    return out


@functools.lru_cache(maxsize=16)
def _sampled_part(plant: Plant) -> ct.TransferFunction:
    """G(z): python-control's ZOH sampling of the continuous part, per period and then
    times T (its conversion to a transfer function would lose a small output gain)."""
    A, B, C = plant.continuous()
    model = ct.ss(A, B[:, None], C[None, :], [[0.0]])
    return plant.T * ct.tf(ct.sample_system(model, plant.T))


def tracking_loop(plant: Plant, K: float, c: tuple[float, float]) -> ct.TransferFunction:
    """Phi^k(z) = (1 + phi)*K*z^-l*G(z)/(1 + K*z^-l*G(z)) from python-control's ZOH sampling
    of the continuous part, an exact delay z^-l and the filter."""
    G = _sampled_part(plant)
    z = ct.tf([1.0, 0.0], [1.0], dt=plant.T)
    delay = ct.tf([1.0], [1.0] + [0.0] * plant.l, dt=plant.T)
    d = 1 - 1 / z
    return ct.feedback(K * delay * G, 1) * (1 + c[0] * d + c[1] * d * d)


def loop_on_circle(
    plant: Plant, K: float, c: tuple[float, float]
) -> Callable[[np.ndarray], np.ndarray]:
    """theta -> Phi^k(e^{j theta}) of :func:`tracking_loop`'s loop, evaluated where its
    transfer function's coefficients cannot be: near z = 1, where a stiff loop's slow poles
    crowd, that form rounds to ~4e-5 of |Phi^k| (T1 = 1e6 T, theta ~ 6e-7), and a narrow
    resonance needs far less. The numerator is python-control's ZOH sampling's; the
    denominator the product over the continuous part's poles s (python-control's, of 1/Q per
    period, and the integrator's 0) of z - e^{sT} = expm1(j theta) - expm1(sT)."""
    G = _sampled_part(plant)
    num = np.asarray(G.num[0][0], dtype=float) / float(G.den[0][0][0])
    poles = np.r_[0.0, ct.tf([1.0], per_period(plant.Q, plant.T)).poles()].astype(complex)

    def response(theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        z = np.exp(1j * theta)
        den = np.prod(np.expm1(1j * theta)[..., None] - np.expm1(poles), axis=-1)
        W = K * np.polyval(num, z) / den * z ** (-plant.l)
        d = 1.0 - 1.0 / z
        return np.asarray((1.0 + c[0] * d + c[1] * d * d) * W / (1.0 + W))

    return response


# A pole whose resonance on the unit circle (half-width -ln|z|) is narrower than this many
# steps of the uniform grid is searched about its own angle: the grid may sample it far below
# its top (at l = 1, K -> K_cr one 5e-13 wide and 1e5 high fell between samples near 1).
NARROW_STEPS = 16
RESONANCE_SPAN = 3.0  # half-widths either side of the pole's angle


def unit_circle(plant: Plant) -> np.ndarray:
    """Angles in (0, pi]: 64 a loop order."""
    return np.linspace(1e-9, math.pi, 64 * (plant.l + len(plant.Q) + 1) + 1)


def narrow_poles(plant: Plant, poles: np.ndarray) -> np.ndarray:
    """The poles (in z, upper half-plane) whose resonance is narrower than NARROW_STEPS
    steps of :func:`unit_circle`."""
    theta = unit_circle(plant)
    z = poles[(np.abs(poles) > 0) & (np.abs(poles) < 1) & (poles.imag >= 0)]
    return np.asarray(z[-np.log(np.abs(z)) < NARROW_STEPS * (theta[1] - theta[0])])


def resonance(response: Callable[[np.ndarray], np.ndarray], pole: complex) -> tuple[float, float]:
    """(|response|, theta) at the largest within RESONANCE_SPAN half-widths of the pole's
    angle: the angle itself (a lone pole's peak is there), refined by Brent's method in
    half-widths from it (in theta its tolerance, ~1e-8 of theta, could exceed the width)."""
    width, angle = -math.log(abs(pole)), min(max(float(np.angle(pole)), 1e-9), math.pi)
    lo = max(-RESONANCE_SPAN, (1e-9 - angle) / width)
    hi = min(RESONANCE_SPAN, (math.pi - angle) / width)

    def at(u: float) -> float:
        return float(np.abs(response(np.array([angle + u * width])))[0])

    res = minimize_scalar(lambda u: -at(u), bounds=(lo, hi), method="bounded")
    return max((at(0.0), angle), (-float(res.fun), angle + float(res.x) * width))


def oscillation_peaks(
    plant: Plant, response: Callable[[np.ndarray], np.ndarray], poles: np.ndarray, ratio: float
) -> tuple[list[tuple[float, float]], list[tuple[float, float, complex]]]:
    """The peaks of |Phi^k| within ``ratio`` of the largest: (value, theta) of the grid's
    local maxima refined, except those within a narrow pole's resonance, and (value, theta,
    pole) of each narrow pole's resonance."""
    narrow = narrow_poles(plant, poles)
    resonances = [(*resonance(response, p), complex(p)) for p in narrow]
    grid = refined_peaks(response, unit_circle(plant), ratio)
    width, angle = -np.log(np.abs(narrow)), np.angle(narrow)
    grid = [(v, t) for v, t in grid if not np.any(np.abs(t - angle) <= RESONANCE_SPAN * width)]
    largest = max([v for v, _ in grid] + [r[0] for r in resonances])
    return (
        [(v, t) for v, t in grid if v * ratio >= largest],
        [r for r in resonances if r[0] * ratio >= largest],
    )


def _powers(A: np.ndarray, count: int) -> np.ndarray:
    """A^0, A^1, ..., A^count, stacked."""
    powers = [np.eye(len(A))]
    for _ in range(count):
        powers.append(A @ powers[-1])
    return np.array(powers)


def tracking_step(
    plant: Plant, K: float, c: tuple[float, float], ref: Reference, horizon: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, reference, output) like the article's digital model: the continuous part stepped
    SUBSTEPS_VERIFY times a period (python-control's ZOH sampling of it), the filter and the
    delayed error at the samples."""
    h = plant.T / SUBSTEPS_VERIFY
    A, B, C = _substep_model(plant, h)
    n = periods(plant, horizon)
    t_k = plant.T * np.arange(n)
    size = ref.size
    r_k = {"step": size * np.ones(n), "ramp": size * t_k, "parabola": 0.5 * size * t_k**2}[ref.type]
    d1 = np.diff(r_k, prepend=0.0)
    v = r_k + c[0] * d1 + c[1] * np.diff(d1, prepend=0.0)
    # the SUBSTEPS_VERIFY plant steps of a period at once: x_j = A^j x + (A^(j-1) + ... + I) B u
    powers = _powers(A, SUBSTEPS_VERIFY)
    P = C @ powers[:-1]  # rows C A^j
    gains = np.cumsum(np.r_[0.0, P[:-1] @ B])
    A_T, B_T = powers[-1], np.sum(powers[:-1] @ B, axis=0)
    # The held input u_k = K*e_(k-l) of a block of l periods depends only on errors before the
    # block, so a block's states follow at once: x_(s+i) = A_T^i x_s + sum_j A_T^(i-1-j) B_T u_j.
    m = max(plant.l, 1)  # with no delay, blocks of one period (its own error comes first)
    A_pows = _powers(A_T, m)
    impulse = A_pows[:m] @ B_T  # (m, states): A_T^i B_T
    x = np.zeros(len(B))
    X, u, errors = np.empty((n, len(B))), np.zeros(n), np.empty(n)
    for s in range(0, n, m):
        width = min(m, n - s)
        errors[s] = v[s] - C @ x
        if s >= plant.l:  # u = 0 for the first l periods
            u[s : s + width] = K * errors[s - plant.l : s - plant.l + width]
        forced = np.column_stack(  # forced[i]: the inputs u_s ... u_(s+i) carried to x_(s+i+1)
            [np.convolve(u[s : s + width], impulse[:width, j])[:width] for j in range(len(B))]
        )
        X[s] = x
        X[s + 1 : s + width] = A_pows[1:width] @ x + forced[: width - 1]
        x = A_pows[width] @ x + forced[width - 1]
        errors[s : s + width] = v[s : s + width] - X[s : s + width] @ C
    y = X @ P.T + np.outer(u, gains)
    t_arr = (t_k[:, None] + h * np.arange(SUBSTEPS_VERIFY)[None, :]).ravel()
    r = {
        "step": size * np.ones_like(t_arr),
        "ramp": size * t_arr,
        "parabola": 0.5 * size * t_arr**2,
    }[ref.type]
    return t_arr, r, y.ravel()


def tracking_optimality(
    plant: Plant,
    K: float,
    c: tuple[float, float],
    claims: TrackingClaims,
    horizon: float,
    poles: np.ndarray,
) -> tuple[Check, Optimality]:
    """The optimality check of a tuned K (with the optimised filter: K, c1, c2) on
    python-control's loop and the simulation of the article's digital model: the tracking
    error against the peaks of |Φ^k| at M_d, the step's overshoot peaks, the gain margin,
    the unit circle and the box of K. ``poles``: the loop's at K, in z."""
    assert claims.optimal_within is not None and claims.reference is not None
    reference = claims.reference
    optimised = claims.feedforward == "optimised"
    names = ("K", "c1", "c2") if optimised else ("K",)
    x0 = np.array([K, *c]) if optimised else np.array([K])
    lo, hi = claims.optimal_within["K"]

    def filt(x: np.ndarray) -> tuple[float, float]:
        if optimised:
            return float(x[1]), float(x[2])
        return feedforward(claims.feedforward, plant, float(x[0]))

    @functools.lru_cache(maxsize=64)
    def simulated(key: tuple[float, ...], step: bool) -> tuple[np.ndarray, np.ndarray]:
        """(t, error) of the objective's reference, or (t, output) of the unit step."""
        x = np.array(key)
        ref = Reference(type="step") if step else reference
        t, r, y = tracking_step(plant, float(x[0]), filt(x), ref, horizon)
        return t, (y if step else r - y)

    G = _sampled_part(plant)
    num, den = np.asarray(G.num[0][0], dtype=float), np.asarray(G.den[0][0], dtype=float)

    def in_s(z: np.ndarray) -> np.ndarray:
        # z is complex (delay_roots'): a negative real z is the pole ln|z|/T + jπ/T, not
        # the NaN of a real logarithm
        return np.asarray(np.log(z[np.abs(z) > 0]) / plant.T)

    @functools.lru_cache(maxsize=64)  # every pole piece asks at the same probe points
    def roots(gain: float) -> np.ndarray:
        return delay_roots(den, num, plant.l, gain)

    def poles_at(x: np.ndarray) -> np.ndarray:
        """The closed-loop poles as s = ln(z)/T (the filter adds poles at 0 only)."""
        return in_s(roots(float(x[0])))

    s_poles = in_s(poles)

    def stable(x: np.ndarray) -> bool:
        """Below the critical gain (checked above on the roots at K_cr)."""
        return bool(0 < x[0] < claims.K_cr)

    def objective(x: np.ndarray) -> float:
        if not stable(x):
            return math.inf
        t, e = simulated(tuple(x), False)
        return float(np.max(np.abs(e))) if claims.measure == "max" else float(np.trapezoid(e**2, t))

    def magnitude(x: np.ndarray) -> Callable[[float], float]:
        here = loop_on_circle(plant, float(x[0]), filt(x))
        return lambda theta: float(np.abs(here(np.array([theta])))[0])

    def peaks(
        x: np.ndarray, ratio: float = 1.0
    ) -> tuple[list[tuple[float, float]], list[tuple[float, float, complex]]]:
        here = loop_on_circle(plant, float(x[0]), filt(x))
        return oscillation_peaks(plant, here, roots(float(x[0])), ratio)

    def largest(x: np.ndarray) -> float:
        grid, resonances = peaks(x)
        return max([v for v, _ in grid] + [r[0] for r in resonances])

    def resonance_at(x: np.ndarray, pole: complex) -> float:
        """A narrow pole's resonance followed as the gains move: about the pole of x
        nearest to ``pole``."""
        z = roots(float(x[0]))
        here = loop_on_circle(plant, float(x[0]), filt(x))
        return resonance(here, complex(z[np.argmin(np.abs(z - pole))]))[0]

    M0 = largest(x0)
    pieces: tuple[Callable[[np.ndarray], float], ...] = (objective,)
    if claims.measure == "max":
        e0 = np.abs(simulated(tuple(x0), False)[1])
        pieces = tuple(
            functools.partial(lambda x, i: followed(np.abs(simulated(tuple(x), False)[1]), i), i=i)
            for i in sample_pieces(e0, OBJECTIVE_PIECE_RTOL)
        )
    constraints = [
        *pole_pieces(poles_at, s_poles, 0.0, 2e-6 / plant.T, 1.0 / plant.T),
    ]
    if claims.M_d is not None:
        M_d = claims.M_d
        grid0, resonances0 = peaks(x0, 1.05)
        constraints += peak_pieces("oscillation index M", grid0, magnitude, M_d, (1e-9, math.pi))
        constraints += [
            Piece(
                "oscillation index M",
                functools.partial(resonance_at, pole=p),
                M_d,
                True,
                M_d,
                PIECE_RTOL * M_d,
            )
            for v, _, p in resonances0
            if abs(v - M_d) <= PIECE_RTOL * M_d
        ]
    over0 = -math.inf
    if claims.overshoot_max is not None:
        y0 = simulated(tuple(x0), True)[1]
        over0 = (float(np.max(y0)) - 1.0) * 100.0
        # every sampled peak within the check's tolerance (1e-2 % points) of the largest
        for i in sample_pieces(y0 - 1.0, 1e-4 / max(float(np.max(y0)) - 1.0, 1e-300)):
            value = functools.partial(
                lambda x, i: (followed(simulated(tuple(x), True)[1], i) - 1.0) * 100.0, i=i
            )
            constraints.append(
                Piece(
                    "step overshoot",
                    value,
                    claims.overshoot_max,
                    True,
                    max(claims.overshoot_max, 1.0),
                    1e-2,
                )
            )
    if claims.gain_margin_min is not None:
        margin_min = claims.gain_margin_min
        constraints.append(
            Piece(
                "gain margin ΔA",
                lambda x: claims.K_cr / float(x[0]),
                margin_min,
                False,
                margin_min,
                1e-6 * margin_min,
            )
        )
    M_limit = max(claims.M_d or math.inf, M0) * (1 + 1e-12)

    def admissible(x: np.ndarray) -> bool:
        if not stable(x) or largest(x) > M_limit:
            return False
        if claims.gain_margin_min is not None and claims.K_cr / x[0] < claims.gain_margin_min * (
            1 - 1e-12
        ):
            return False
        if claims.overshoot_max is None:
            return True
        over = (float(np.max(simulated(tuple(x), True)[1])) - 1.0) * 100.0
        return over <= max(claims.overshoot_max, over0) + 1e-12

    size = np.array([1.0 / K, 1.0 / (K * plant.T), 1.0 / (K * plant.T**2)])[: len(names)]
    problem = Problem(
        names=names,
        x=x0,
        lower=np.r_[lo, np.full(len(names) - 1, -np.inf)],
        upper=np.r_[min(hi, claims.K_cr), np.full(len(names) - 1, np.inf)],
        sizes=np.r_[K, np.where(x0[1:] != 0, np.abs(x0[1:]), size[1:])],
        objective=objective,
        pieces=pieces,
        constraints=tuple(constraints),
        admissible=admissible,
    )
    limits = ["stability degree", "oscillation index M"]
    limits += ["step overshoot"] if claims.overshoot_max is not None else []
    limits += ["gain margin ΔA"] if claims.gain_margin_min is not None else []
    return check_optimality(problem, limits)


def verify_tracking(
    plant: Plant,
    K: float,
    c: tuple[float, float],
    claims: TrackingClaims,
    horizon: float,
    options: Options | None = None,
) -> Verification:
    """Check K_cr, M and the tracking error on models built independently with python-control."""
    options = options or Options()
    G = _sampled_part(plant)
    num, den = np.asarray(G.num[0][0], dtype=float), np.asarray(G.den[0][0], dtype=float)

    def poles_at(gain: float) -> np.ndarray:
        return delay_roots(den, num, plant.l, gain)

    # at K_cr a pole is on the unit circle and none outside: |z|max = 1 to 1e-8 (the roots
    # come to ~1e-14; a change of K by 1e-4 moves that pole by 6e-8 or more at l <= 1000)
    finite = math.isfinite(claims.K_cr)
    radius_cr = float(np.max(np.abs(poles_at(claims.K_cr)))) if finite else math.nan
    checks = [
        Check(
            name="critical gain K_cr",
            passed=abs(radius_cr - 1.0) <= 1e-8,
            claimed=claims.K_cr,
            measured=None,
            tolerance=1e-8,
            detail="roots of z^l·den + K_cr·num from python-control's ZOH sampling: the "
            f"largest |z| is 1 (measured 1 {radius_cr - 1.0:+.1e})",
        )
    ]
    loop = loop_on_circle(plant, K, c)
    poles = poles_at(K)  # of the characteristic polynomial: the filter adds poles at 0 only
    stable = bool(np.max(np.abs(poles)) < 1.0)
    grid, resonances = oscillation_peaks(plant, loop, poles, 1.0)
    M, theta_M = max([*grid, *((v, t) for v, t, _ in resonances)])
    series: dict[str, dict[str, list[float]]] = {}
    if options.series:
        theta = unit_circle(plant)
        theta = theta[np.linspace(0, len(theta) - 1, SERIES_POINTS).astype(int)]
        gain = np.abs(loop(theta))
        series["frequency"] = {"w": (theta / plant.T).tolist(), "gain": gain.tolist()}
    checks.append(
        Check(
            name="oscillation index M",
            passed=stable
            and abs(M - claims.M) <= M_RTOL * claims.M
            and (claims.M_d is None or M <= claims.M_d * (1 + M_RTOL)),
            claimed=claims.M,
            measured=M,
            tolerance=M_RTOL,
            detail="peak of |Φ^k(e^{jωT})| of python-control's loop on a dense grid, refined, "
            "and about the angle of each pole narrower than the grid"
            + ("" if claims.M_d is None else f"; required <= M_d = {claims.M_d:g}"),
        )
    )
    step = None
    if stable:
        t, r, y = tracking_step(plant, K, c, Reference(type="step"), horizon)
        step = step_metrics(t, y, 1.0, options.settling_band)
        if claims.overshoot_max is not None:
            checks.append(
                Check(
                    name="step overshoot",
                    passed=step.overshoot_pct <= claims.overshoot_max + 1e-2,
                    claimed=claims.overshoot_max,
                    measured=step.overshoot_pct,
                    tolerance=1e-2,
                    detail="simulated step overshoot, % <= overshoot_max",
                )
            )
        if claims.objective is not None and claims.reference is not None:
            t, r, y = tracking_step(plant, K, c, claims.reference, horizon)
            e = r - y
            value = (
                float(np.max(np.abs(e)))
                if claims.measure == "max"
                else float(np.trapezoid(e**2, t))
            )
            checks.append(
                Check(
                    name=f"tracking error ({claims.measure})",
                    passed=abs(value - claims.objective) <= TRACKING_RTOL * abs(claims.objective),
                    claimed=claims.objective,
                    measured=value,
                    tolerance=TRACKING_RTOL,
                    detail=f"from the simulation with {SUBSTEPS_VERIFY} plant steps a period",
                )
            )
            if options.series:
                series["reference"] = sampled(t, reference=r, output=y, error=e)
    optimality = None
    if stable and claims.optimal_within is not None:
        check, optimality = tracking_optimality(plant, K, c, claims, horizon, poles)
        checks.append(check)
    radius_K = float(np.max(np.abs(poles)))
    return Verification(
        passed=all(ch.passed for ch in checks),
        checks=checks,
        poles=[Pole(re=float(p.real), im=float(p.imag)) for p in poles],
        stability_degree=-math.log(radius_K) / plant.T if radius_K > 0 else math.inf,
        M=M if stable else None,
        M_frequency=theta_M / plant.T if stable else None,
        step=step,
        optimality=optimality,
        series=series,
    )
