"""The loop family's independent verification: the claims of the optimiser checked on the
loop rebuilt from its blocks with python-control (tuner.systems.loop.blocks).

- Stability: the Nyquist criterion (the winding of 1 + L, the open loop's unstable poles
  counted; tuner.systems.loop.roots.unstable_count), not the optimiser's rightmost roots;
  the stability degree bracketed by it on two lines either side of the claimed one.
- The peaks of |S|, |T|, |C·S|, |T|/|T(0)| and the margins on a dense grid of the blocks'
  frequency response, refined.
- The load and set-point steps simulated (exact zero-order hold, the delay a buffer of
  samples), their metrics, and the objective from them within 1 %.
- Optimality: the verifier's own simulation (Richardson over the steps 2h, h, h/2, kept
  fixed; a stiff loop's coarsened after its first delays, ``blocks.coarsened``; where the
  rightmost roots are far slower than the rest, cut when the rest have decayed and
  continued by the slow roots' modes in closed form), the clusters of roots
  near the stability-degree line from contour integrals, the peaks followed from their
  frequencies, the margins from their crossovers.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from tuner.optimality import Piece, Problem, check_optimality
from tuner.systems.loop import blocks as bl
from tuner.systems.loop.frequency import Margins, crossovers
from tuner.systems.loop.models import LoopConstraints, LoopSystem
from tuner.systems.loop.plant import AnyController, Plant
from tuner.systems.loop.roots import unstable_count
from tuner.verification import (
    PIECE_RTOL,
    peak_pieces,
    pole_pieces,
    sampled,
    simulated_check,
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

__all__ = ["LoopClaims", "verify_loop"]

PEAK_RTOL = 1e-3  # measured peaks and margins against the claimed ones
BRACKETS = (1e-6, 1e-5, 1e-4)  # the brackets of the stability degree tried (relative)
SETTLED = 1e-6  # the horizon: the slowest root decayed to this
CUT_GAP = 10.0  # slow roots this many times slower than the rest: their modes in closed form
CUT_GAIN = 4.0  # ... where that shortens the simulations at least this many times
CUT_HALVINGS = 4  # ... and their step is halved up to this often
CUT_STEPS = 2**15  # ... while the finest simulation has at most this many steps
KINDS = ("S", "T", "CS", "Md")
NAMES = {"S": "Ms", "T": "Mt", "CS": "Mks", "Md": "oscillation index M"}
WHAT = {"S": "|S(jω)|", "T": "|T(jω)|", "CS": "|C(jω)·S(jω)|", "Md": "|T(jω)|/|T(0)|"}


@dataclass(frozen=True)
class LoopClaims:
    """What the optimiser says about a design: its objective (None: none asked), rightmost
    roots, peaks (kind -> (value, ω)), margins, the constraints it was held to (None: an
    analysis), and for a tuned optimum the box it is optimal in, the steps of the
    optimality check and the stability margin it was held with beyond η."""

    objective: StepErrorObjective | None
    value: float
    roots: tuple[complex, ...]
    peaks: dict[str, tuple[float, float]]
    margins: Margins
    constraints: LoopConstraints | None
    optimal_within: dict[str, tuple[float, float]] | None
    sizes: dict[str, float]
    margin: float


def _limits(c: LoopConstraints | None) -> dict[str, float | None]:
    if c is None:
        return dict.fromkeys(KINDS)
    return {"S": c.Ms, "T": c.Mt, "CS": c.Mks, "Md": c.M_d}


def _same(measured: float, claimed: float, rtol: float) -> bool:
    if math.isinf(measured) or math.isinf(claimed):
        return measured == claimed
    return abs(measured - claimed) <= rtol * abs(claimed)


def _stability_checks(
    plant: Plant, c: AnyController, claims: LoopClaims, eta: float
) -> tuple[list[Check], float | None]:
    """The Nyquist count right of the imaginary axis, and the stability degree bracketed
    by the counts on two lines either side of the claimed one: (checks, measured degree)."""
    try:
        count = unstable_count(plant, c, 0.0)
    except ValueError as exc:
        return [Check(name="stability (Nyquist)", passed=False, detail=str(exc))], None
    checks = [
        Check(
            name="stability (Nyquist)",
            passed=count == 0,
            claimed=0.0,
            measured=float(count),
            detail="roots of D·Dc + N·Nc·e^{-sL} right of the imaginary axis, by the "
            "argument principle on 1 + L(jω) with the open loop's unstable poles counted",
        )
    ]
    if count or not claims.roots:
        return checks, None
    degree = -claims.roots[0].real
    # a multiple root leaves |1 + L| of the square of the distance on a line beside it: the
    # bracket widens until the criterion decides
    bracketed, detail, rtol = False, "", BRACKETS[0]
    for rtol in BRACKETS:
        tol = rtol * max(degree, 1e-3 / plant.time_unit)
        try:
            right = unstable_count(plant, c, -degree + tol)
            left = unstable_count(plant, c, -degree - tol)
        except ValueError as exc:
            bracketed, detail = False, str(exc)
            continue
        bracketed = right == 0 and left >= 1
        detail = (
            f"{right} roots right of Re s = -(degree - {tol:.2g}), {left} right of "
            f"-(degree + {tol:.2g}) (Nyquist)"
        )
        break
    checks.append(
        Check(
            name="stability degree",
            passed=bracketed and degree > eta - tol,
            claimed=degree,
            measured=degree if bracketed else None,
            tolerance=rtol,
            detail=detail + (f"; required > η = {eta:g}" if eta else ""),
        )
    )
    return checks, degree if bracketed else None


def _frequency_checks(
    b: bl.Blocks, claims: LoopClaims
) -> tuple[list[Check], dict[str, tuple[float, float]]]:
    """Each peak and margin measured on the blocks against its claim (and its limit)."""
    limits = _limits(claims.constraints)
    checks = []
    measured = {}
    for kind in KINDS:
        value, w = bl.peaks(b, kind)[0]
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
                detail=f"largest {WHAT[kind]} on a dense grid of the blocks' response, refined"
                + ("" if limit is None else f"; required <= {limit:g}"),
            )
        )
    m = bl.margins(b)
    c = claims.constraints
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
                detail="the least over the crossovers of the blocks' L(jω), located by Brent's "
                "method" + ("" if limit is None else f"; required >= {limit:g}"),
            )
        )
    return checks, measured


def horizon_of(b: bl.Blocks, objective: StepErrorObjective | None, degree: float) -> float:
    """The objective's horizon, or until the slowest root has decayed to SETTLED."""
    if objective is not None and objective.horizon is not None:
        return objective.horizon
    return b.delay + math.log(1 / SETTLED) / max(degree, 1e-3 / b.time_unit) + 2 * b.time_unit


def verify_loop(
    system: LoopSystem, gains: dict[str, float], claims: LoopClaims, options: Options
) -> Verification:
    """Check the claims about a design on the loop rebuilt from its blocks, and simulate
    its load and set-point steps."""
    plant = system.plant.plant()
    c = system.controller_of(gains)
    b = bl.blocks(plant, c)
    eta = claims.constraints.eta if claims.constraints else 0.0
    checks, degree = _stability_checks(plant, c, claims, eta)
    roots = bl.refined_roots(b, claims.roots) if claims.roots else np.zeros(0, dtype=complex)
    series: dict[str, dict[str, list[float]]] = {}
    step = load = None
    u_peak = None
    optimality = None
    measured: dict[str, tuple[float, float]] = {}
    if degree is not None:
        frequency_checks, measured = _frequency_checks(b, claims)
        checks += frequency_checks
        horizon = horizon_of(b, claims.objective, degree)
        responses = {name: bl.simulate(b, name == "load", horizon) for name in ("load", "setpoint")}
        simulated = math.nan
        if claims.objective is not None:
            name = claims.objective.name
            which = claims.objective.input or "load"
            h = responses[which][0].step
            simulated = bl.extrapolated(b, which == "load", horizon, h, name, responses[which])
            checks.append(
                simulated_check(
                    f"{name.upper()} of the {which} step",
                    claims.value,
                    simulated,
                    f"the blocks simulated at a fixed step h = {h:.3g} s (exact zero-order "
                    "hold, the delay a buffer of samples, h halved until the IAE moved < "
                    f"{bl.REFINE_RTOL:.1%}), integrated by the trapezoid rule; Richardson's "
                    "rule over 2h, h and h/2",
                )
            )
        load_step, _ = responses["load"]
        set_point, _ = responses["setpoint"]
        final = abs(complex(bl.frequency(b, np.array([1e-9 / b.time_unit]))["T"][0]))
        step = step_metrics(set_point.t, set_point.y, final, options.settling_band)
        u_peak = float(np.max(np.abs(set_point.u)))
        load = _load_metrics(load_step, options.settling_band)
        if options.series:
            series = _series(b, responses)
        if claims.optimal_within is not None and claims.objective is not None:
            check, optimality = loop_optimality(system, gains, claims, horizon, h, roots, simulated)
            checks.append(check)
    M = measured.get("Md")
    return Verification(
        passed=all(check.passed for check in checks),
        checks=checks,
        poles=[Pole(re=float(r.real), im=float(r.imag)) for r in roots],
        stability_degree=degree if degree is not None else -float(np.max(roots.real, initial=0.0)),
        M=M[0] if M else None,
        M_frequency=M[1] if M else None,
        control_peak=u_peak,
        step=step,
        load=load,
        optimality=optimality,
        series=series,
    )


def _load_metrics(r: bl.Response, band: float) -> LoadStep:
    """The largest output deviation of a load step, and when it stays within the band."""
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


def _series(
    b: bl.Blocks, responses: dict[str, tuple[bl.Response, bl.Response]]
) -> dict[str, dict[str, list[float]]]:
    """The responses, |S|, |T|, |C·S| and the Nyquist curve, sampled for the plots."""
    out = {name: sampled(r.t, y=r.y, u=r.u, e=r.e) for name, (r, _) in responses.items()}
    w = np.logspace(-3, 2, 400) / b.time_unit
    f = bl.frequency(b, w)
    out["sensitivity"] = {
        "w": w.tolist(),
        "S": np.abs(f["S"]).tolist(),
        "T": np.abs(f["T"]).tolist(),
        "CS": np.abs(f["CS"]).tolist(),
    }
    out["nyquist"] = {"re": f["L"].real.tolist(), "im": f["L"].imag.tolist()}
    return out


# --- optimality --------------------------------------------------------------------------


def loop_optimality(
    system: LoopSystem,
    gains: dict[str, float],
    claims: LoopClaims,
    horizon: float,
    h: float,
    roots: np.ndarray,
    simulated: float = math.nan,
) -> tuple[Check, Optimality]:
    """The optimality check of a tuned design on the blocks: the objective from the
    simulation (Richardson over the steps 2h, h and h/2, h that of the design's own refined
    simulation, kept fixed; a stiff loop's coarsened alike after its first delays where that
    agrees with ``simulated``, the uniform step's value at the design), against the root
    clusters near -η, the peaks at their limits, the margins at theirs and the box."""
    assert claims.optimal_within is not None and claims.objective is not None
    constraints = claims.constraints
    assert constraints is not None
    plant = system.plant.plant()
    names = system.gains()
    x0 = np.array([gains[n] for n in names])
    box = claims.optimal_within
    eta = constraints.eta
    objective_name = claims.objective.name
    load = (claims.objective.input or "load") == "load"
    rate = 1.0 / plant.time_unit

    def controller(x: np.ndarray) -> AnyController:
        return system.controller_of(dict(zip(names, (float(v) for v in x), strict=True)))

    @functools.lru_cache(maxsize=256)
    def blocks_at(key: tuple[float, ...]) -> bl.Blocks:
        return bl.blocks(plant, controller(np.array(key)))

    def at(x: np.ndarray) -> bl.Blocks:
        return blocks_at(tuple(float(v) for v in x))

    cut = _cut(plant, controller(x0), roots, claims.objective, horizon, h)

    @functools.lru_cache(maxsize=256)
    def continued(key: tuple[float, ...]) -> float:
        assert cut is not None
        x = np.array(key)
        return cut.integral(plant, controller(x), at(x), load, objective_name)

    if cut is not None and not math.isfinite(continued(tuple(float(v) for v in x0))):
        cut = None  # no tail at the design (a steady error, a near double root)
    coarse = (
        None
        if cut is not None
        else bl.coarsened(at(x0), load, horizon, h, objective_name, simulated)
    )

    def objective(x: np.ndarray) -> float:
        if cut is None:
            return bl.extrapolated(at(x), load, horizon, h, objective_name, coarse=coarse)
        return continued(tuple(float(v) for v in x))

    near = roots[-roots.real - eta <= 2 * claims.margin + 1e-4 * eta + 1e-9 * rate]
    circles = bl.circles(near, roots[~np.isin(roots, near)], rate)

    def poles_at(x: np.ndarray) -> np.ndarray:
        chi = bl.chi_of(at(x))
        found = [bl.roots_in(chi, circle) for circle in circles]
        return np.concatenate(found) if found else np.zeros(0, dtype=complex)

    pieces = pole_pieces(poles_at, poles_at(x0), eta, math.inf, rate) if circles else []
    b0 = at(x0)
    peak_limits: dict[str, float] = {}
    for kind, limit in _limits(constraints).items():
        if limit is None:
            continue
        found = bl.peaks(b0, kind, ratio=1.05)
        peak_limits[kind] = max(limit, found[0][0])
        response_at = functools.partial(_response_at, at=at, kind=kind)
        pieces += peak_pieces(NAMES[kind], found, response_at, limit)
    phase_crossings, gain_crossings = crossovers(bl.open_loop(b0), bl.dense_grid(b0))
    for name, limit, crossings, margin_at, condition in (
        ("gain margin", constraints.gain_margin_min, phase_crossings, bl.gain_margin_at, _im_L),
        ("phase margin", constraints.phase_margin_min, gain_crossings, bl.phase_margin_at, _abs_L),
    ):
        if limit is None:
            continue
        for w in crossings:
            if abs(margin_at(b0, w) - limit) <= PIECE_RTOL * limit:
                value = functools.partial(
                    _followed_margin, at=at, where=w, margin_at=margin_at, condition=condition
                )
                pieces.append(Piece(name, value, limit, False, limit, PIECE_RTOL * limit))
    m0 = bl.margins(b0)
    gain_floor = min(constraints.gain_margin_min or 0.0, m0.gain) * (1 - 1e-12)
    phase_floor = min(constraints.phase_margin_min or 0.0, m0.phase) * (1 - 1e-12)

    def admissible(x: np.ndarray) -> bool:
        b = at(x)
        try:
            if unstable_count(plant, controller(x), -eta) != 0:
                return False
        except ValueError:
            return False
        for kind, limit in peak_limits.items():
            if bl.peaks(b, kind)[0][0] > limit * (1 + 1e-12):
                return False
        m = bl.margins(b)
        return m.gain >= gain_floor and m.phase >= phase_floor

    problem = Problem(
        names=names,
        x=x0,
        lower=np.array([box[n][0] for n in names]),
        upper=np.array([box[n][1] for n in names]),
        sizes=np.array([claims.sizes[n] for n in names]),
        objective=objective,
        pieces=(objective,),
        constraints=tuple(pieces),
        admissible=admissible,
    )
    margins_limited = [
        name
        for name, limit in (
            ("gain margin", constraints.gain_margin_min),
            ("phase margin", constraints.phase_margin_min),
        )
        if limit is not None
    ]
    reported = ["stability degree", *(NAMES[k] for k in peak_limits), *margins_limited]
    return check_optimality(problem, reported)


@dataclass(frozen=True)
class _Cut:
    """A simulation cut short of its slow roots' decay: it runs until the other roots of χ
    (left of Re s = -line) have decayed, and the slow roots' modes (found in their circles)
    continue it in closed form (``blocks.tail``). A slow pole the controller's zero nearly
    cancels takes hundreds of time constants of the fast loop to decay, at the fast loop's
    step: the optimality check's dozens of simulations would otherwise all run that long."""

    horizon: float
    line: float
    circles: list[bl.Circle]
    count: int
    step: float

    def integral(
        self, plant: Plant, c: AnyController, b: bl.Blocks, load: bool, name: str
    ) -> float:
        """The objective: Richardson's rule over the simulations at 2h, h and h/2 (all
        ending at a whole number of 2h), and the tail from there; NaN where the slow roots
        have left their circles or other roots have crossed the line (no consistent value:
        the check leaves that point out)."""
        h = self.step
        end = 2 * h * math.ceil(self.horizon / (2 * h))
        tail = self.tail(plant, c, b, load, end)
        if tail is None:
            return math.nan
        return bl.extrapolated(b, load, end - h / 4, h, name) + tail[name]

    def tail(
        self, plant: Plant, c: AnyController, b: bl.Blocks, load: bool, start: float
    ) -> dict[str, float] | None:
        """The tail's integrals after ``start`` (at least ``horizon``) at gains near the
        design's, where the slow roots are still the only ones right of the line (the
        Nyquist count) and all in the circles; else None."""
        chi = bl.chi_of(b)
        slow = np.concatenate([bl.roots_in(chi, circle) for circle in self.circles])
        if len(slow) != self.count or np.any(slow.real <= -self.line):
            return None
        if not _counted(plant, c, -self.line, self.count):
            return None
        return bl.tail(b, slow, load, start)


def _counted(plant: Plant, c: AnyController, sigma: float, count: int) -> bool:
    """Exactly ``count`` roots right of Re s = sigma, by the Nyquist criterion."""
    try:
        return unstable_count(plant, c, sigma) == count
    except ValueError:
        return False


def _cut(
    plant: Plant,
    c: AnyController,
    roots: np.ndarray,
    objective: StepErrorObjective,
    horizon: float,
    h: float,
) -> _Cut | None:
    """The cut where the rightmost roots are at least CUT_GAP times slower than the next
    (counted right of a line at half the next one's rate, by the Nyquist criterion), and it
    shortens the horizon at least CUT_GAIN times; None: no such gap, a given horizon (the
    integral ends there) or the IE (a signed integral, no tail to add). The shorter
    simulations afford a finer step: h halved up to CUT_HALVINGS times while the finest of
    the three has at most CUT_STEPS steps (the step of the design's refined simulation
    resolves its IAE to 0.1 %; the check's differences need more, and a stiff PID's
    Richardson value at h can be 3e-4 off), and no more than the uncut simulations would
    have."""
    if objective.horizon is not None or objective.name == "ie" or len(roots) < 2:
        return None
    ordered = roots[np.argsort(-roots.real, kind="stable")]
    rates = -ordered.real
    gaps = [k for k in range(1, len(rates)) if rates[k] >= CUT_GAP * rates[k - 1] > 0]
    if not gaps:
        return None
    k = gaps[0]
    line = 0.5 * float(rates[k])
    short = plant.delay + (math.log(1 / SETTLED) + 2) / line
    if short * CUT_GAIN > horizon:
        return None
    if not _counted(plant, c, -line, k):
        return None
    circles = bl.circles(ordered[:k], ordered[k:], 0.0, least=0.1)
    step = h
    for _ in range(CUT_HALVINGS):
        if short / (step / 4) > min(CUT_STEPS, 2 * horizon / h):  # (the uncut ones' steps)
            break
        step /= 2
    return _Cut(short, line, circles, k, step)


def _response_at(
    x: np.ndarray, at: Callable[[np.ndarray], bl.Blocks], kind: str
) -> Callable[[float], float]:
    """ω -> the magnitude of one kind at the gains x."""
    magnitude = bl.magnitude(at(x), kind)
    return lambda w: float(magnitude(np.array([w]))[0])


def _im_L(b: bl.Blocks, w: float) -> float:
    return complex(bl.frequency(b, np.array([w]))["L"][0]).imag


def _abs_L(b: bl.Blocks, w: float) -> float:
    return abs(complex(bl.frequency(b, np.array([w]))["L"][0])) - 1.0


def _followed_margin(
    x: np.ndarray,
    at: Callable[[np.ndarray], bl.Blocks],
    where: float,
    margin_at: Callable[[bl.Blocks, float], float],
    condition: Callable[[bl.Blocks, float], float],
) -> float:
    """A margin at its crossover followed as the gains move (within 2 % of its frequency)."""
    b = at(x)
    f = functools.partial(condition, b)
    lo, hi = where / 1.02, where * 1.02
    if f(lo) * f(hi) > 0:
        return math.nan
    return margin_at(b, float(brentq(f, lo, hi, xtol=1e-15 * where)))
