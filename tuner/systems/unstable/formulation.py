"""The unstable object's NLP for the exchange method (the ISE of the step error under
stability degree, M, gain bounds and a control-effort limit), the multi-start search built
on it, and the ITAE descent under the same constraints.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from tuner import timedomain as td
from tuner.criteria import (
    lienard_chipart,
    max_real_part,
    peak_gain,
    poly_shift,
)
from tuner.solver import (
    MAX_TRACKED,
    SLSQP_OPTIONS,
    TRACK_FRACTION,
    NlpSpec,
    exchange,
    peak_rows,
    rational_log_gain2,
    reduced_solve,
    resonances,
    stability_margins,
)
from tuner.systems.unstable.loops import (
    GAINS_THREE_LOOP,
    GAINS_TWO_LOOP,
    TIMED_GAINS,
    Design,
    Limits,
    Loop,
    Object,
    closed_loop,
    control_deviation,
    design_poles,
    error_transform,
    evaluate,
    gain_scales,
    ise,
    rings_past_sampling,
)

EXCHANGE_TOL = 1e-7


TINY = 1e-30  # relative to a gain's natural size: stands for 0 in its logarithm


TIME_SLOTS = 4


class UnstableFormulation:
    """min log ISE over x = log(k_nd, k_n, T_nd, k_dif[, T_u]) in the object's time scale;
    every pole left of -eta, |W(jw)|/|W(0)| <= M_d at fixed and tracked frequencies and,
    with u_max, |u(t)| <= u_max at fixed times."""

    def __init__(self, obj: Object, loops: int, limits: Limits) -> None:
        if limits.u_max is not None and loops == 2 and obj.T_f == 0:
            raise ValueError("u_max needs T_f > 0 in the two-loop system (u has an impulse)")
        self.obj, self.loops, self.limits = obj, loops, limits
        self.t0 = obj.time_scale
        self.scaled = obj.in_time_scale()
        self.eta = limits.eta * self.t0 + stability_margins(limits.eta * self.t0)[0]
        self.names = GAINS_THREE_LOOP if loops == 3 else GAINS_TWO_LOOP
        self.lo = np.array([self._to_scaled(n, limits.lo[n]) for n in self.names])
        self.hi = np.array([self._to_scaled(n, limits.hi[n]) for n in self.names])
        # 0 in log-space: far below the gain's natural size (an absolute floor would cut off
        # the gains of an object whose natural sizes are tiny)
        scales = gain_scales(obj.a0, obj.k_oy, obj.k_oc)
        self.floor = TINY * np.array([self._to_scaled(n, scales[n]) for n in self.names])
        self.u_peaks: list[float] = []  # u_max: times of the peaks of |u| the NLP follows

    def _to_scaled(self, name: str, value: float) -> float:
        """T_nd, T_u and k_dif (a gain on a derivative) carry time: divide by time_scale."""
        return value / self.t0 if name in TIMED_GAINS else value

    @property
    def n_base(self) -> int:
        """The gains, then the tracked peak times of u."""
        return len(self.names) + len(self.u_peaks)

    def gains(self, x: np.ndarray) -> dict[str, float]:
        """Physical gains of an NLP point, within the bounds (exp(log(b)) can round past b,
        where a solve ends on a bound)."""
        lo, hi = self.limits.lo, self.limits.hi
        values = {
            n: float(math.exp(v)) * (self.t0 if n in TIMED_GAINS else 1.0)
            for n, v in zip(self.names, x[: len(self.names)], strict=True)
        }
        return {n: min(max(v, lo[n]), hi[n]) for n, v in values.items()}

    def initial_x(self, gains: dict[str, float]) -> np.ndarray:
        """The NLP point of the gains."""
        scaled = np.array([self._to_scaled(n, gains[n]) for n in self.names])
        return self.refresh(np.log(np.maximum(np.clip(scaled, self.lo, self.hi), self.floor)))

    def refresh(self, x: np.ndarray) -> np.ndarray:
        """x with the peaks of |u| near u_max at its gains as the tracked peak times."""
        self.u_peaks = []
        if self.limits.u_max is None:  # nothing to track: no loop to build each round
            return x[: len(self.names)]
        loop = self.numeric_loop(x)
        deviation = control_deviation(loop)
        stable = max_real_part(np.asarray(loop.den, dtype=float)) < 0
        if deviation is not None and stable:
            num, u_inf = deviation
            peaks = td.local_peaks(td.Motion.of(num, loop.den), u_inf)
            near = [(v, t) for t, v in peaks if v >= TRACK_FRACTION * self.limits.u_max]
            self.u_peaks = [t for _, t in sorted(near, reverse=True)[:MAX_TRACKED]]
        return np.concatenate([x[: len(self.names)], self.u_peaks])

    def _loop(self, values: Any, obj: Object) -> Loop:
        T_u = values[4] if self.loops == 3 else None
        return closed_loop(obj, values[0], values[1], values[2], values[3], T_u)

    @staticmethod
    def _slots(n_u: int) -> int:
        """Constraint times come in slots of TIME_SLOTS (the last repeated): an NLP with the
        matrix exponentials takes about a second to build, so fewer sizes are built."""
        return -(-n_u // TIME_SLOTS) * TIME_SLOTS

    def key(self, sizes: tuple[int, ...]) -> Hashable:
        sizes = (sizes[0], self._slots(sizes[1]), *sizes[2:])
        limited = self.limits.u_max is not None
        structure = (self.loops, self.obj.T_f > 0, len(self.u_peaks), limited)
        return ("unstable_object", *structure, sizes)

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        n_m, n_u, n_t = sizes[0], self._slots(sizes[1]), sizes[2]
        n_g = len(self.names)
        x = ca.SX.sym("x", self.n_base + n_t)
        head = ca.SX.sym("head", 8)
        k_oy, k_oc, eta, log_md2, u_max = (head[i] for i in (2, 3, 5, 6, 7))
        w_m, t_u = ca.SX.sym("w_m", n_m), ca.SX.sym("t_u", n_u)
        loop = self._loop([ca.exp(x[i]) for i in range(n_g)], self.symbolic_object(head))
        rows = [
            (c, 0.0, ca.inf)
            for c in lienard_chipart(
                _frequency_scaled(poly_shift(loop.den, eta), ca.exp(x[0] + x[1]) * k_oy * k_oc, eta)
            )
            if ca.depends_on(c, x)
        ]
        w0 = loop.num[-1] / loop.den[-1]
        z = [x[self.n_base + j] for j in range(n_t)]
        rows += peak_rows(rational_log_gain2(loop.num, loop.den), log_md2 + ca.log(w0**2), w_m, z)
        deviation = control_deviation(loop)
        if self.limits.u_max is not None and deviation is not None:
            num, u_inf = deviation
            rows += [
                ((u_inf + td.sx_impulse(num, loop.den, t_u[i])) / u_max, -1.0, 1.0)
                for i in range(n_u)
            ]
            # a tracked peak: its time is a variable held where du/dt = 0 (local reduction)
            for k in range(len(self.u_peaks)):
                t = x[n_g + k]
                value = (u_inf + td.sx_impulse(num, loop.den, t)) / u_max
                rows += [(ca.jacobian(value, t), 0.0, 0.0), (value, -1.0, 1.0)]
        g, lbg, ubg = zip(*rows, strict=True)
        p = ca.vertcat(head, w_m, t_u)
        return NlpSpec(x, p, ca.log(ise(loop)), ca.vertcat(*g), np.array(lbg), np.array(ubg))

    def symbolic_object(self, head: Any) -> Object:
        """The object in its time scale, from the first five parameters (a1, a2, k_oy,
        k_oc, T_f)."""
        a1, a2, k_oy, k_oc, T_f = (head[i] for i in range(5))
        return Object(1.0, a1, a2, k_oy, k_oc, T_f if self.obj.T_f > 0 else 0.0)

    def params(self, sets: tuple[list[float], ...]) -> np.ndarray:
        o = self.scaled
        head = [
            o.a1,
            o.a2,
            o.k_oy,
            o.k_oc,
            o.T_f,
            self.eta,
            2.0 * math.log(self.limits.M_d),
            self.limits.u_max or 1.0,
        ]
        times = list(sets[1])
        times += times[-1:] * (self._slots(len(times)) - len(times))
        return np.array(head + list(sets[0]) + times, dtype=float)

    def x_bounds(self, n_t: int) -> tuple[np.ndarray, np.ndarray]:
        grid = self.m_grid()
        lo = np.log(np.maximum(self.lo, self.floor))
        hi = np.log(np.maximum(self.hi, self.floor))
        n_p = len(self.u_peaks)
        lo, hi = np.append(lo, [0.0] * n_p), np.append(hi, [ca.inf] * n_p)
        return (np.append(lo, [math.log(grid[0])] * n_t), np.append(hi, [ca.inf] * n_t))

    def m_grid(self) -> list[float]:
        return [float(w) for w in np.logspace(-3, 3, 37)]

    def numeric_loop(self, x: np.ndarray) -> Loop:
        """The loop at x, in the object's time scale."""
        return self._loop([math.exp(v) for v in x[: len(self.names)]], self.scaled)

    def _effort_peak(self, loop: Loop) -> tuple[float, float]:
        """(peak |u|, its time) for a unit set-point step."""
        deviation = control_deviation(loop)
        if deviation is None:
            return math.inf, 0.0
        num, u_inf = deviation
        return td.peak_abs(td.Motion.of(num, loop.den), u_inf)

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        loop = self.numeric_loop(x0)
        stable = max_real_part(np.asarray(loop.den, dtype=float)) < 0
        times = [self._effort_peak(loop)[1] if stable else 0.0] if self.limits.u_max else []
        return (self.m_grid(), times, self.tracked(x0))

    def tracked(self, x: np.ndarray) -> list[float]:
        """The sharp peaks followed as variables, wherever they lie above the grid's start:
        with gains up to 1e9 the inner loop's fast pair resonates far above the fixed grid
        (7e7 in the object's time unit, damping 7e-6), where frequencies added round by
        round chase the moving peak until IPOPT finds their rows inconsistent."""
        loop = self.numeric_loop(x)
        w0 = abs(loop.num[-1] / loop.den[-1])
        return resonances(loop.num, loop.den, self.limits.M_d * w0, (self.m_grid()[0], math.inf))

    def worst(self, x: np.ndarray) -> tuple[float | None, ...]:
        loop = self.numeric_loop(x)
        w0 = abs(loop.num[-1] / loop.den[-1])
        m, w = peak_gain(loop.num, loop.den)
        too_high = m > self.limits.M_d * w0 * (1 + EXCHANGE_TOL) and math.isfinite(w)
        t_worst = None
        if self.limits.u_max is not None:
            u_peak, t = self._effort_peak(loop)
            t_worst = t if u_peak > self.limits.u_max * (1 + EXCHANGE_TOL) else None
        return (w if too_high else None, t_worst)


def _frequency_scaled(shifted: list[Any], k_p2: Any, eta: Any) -> list[Any]:
    """The shifted characteristic polynomial monic, in units of a frequency rho of its
    roots' size: the same Hurwitz conditions, but each near 1 where the gains make the
    roots large (unscaled, a Hurwitz minor of the three-loop D3 at k_p2 ~ 1e11 is ~1e20
    and IPOPT's steps in its slack as large).

    rho = (k_p2/lead)^(1/n) + eta: the constant of D2 is k_p2 - 1, of D3 k_p2 (so the
    geometric mean of the roots' moduli is near rho), and k_p2 is positive at every point
    of the NLP, where k_p2 - 1 need not be."""
    n, lead = len(shifted) - 1, shifted[0]
    rho = (k_p2 / lead) ** (1.0 / n) + eta
    return [c / (lead * rho**k) for k, c in enumerate(shifted)]


_ITAE_TERMS: dict[Hashable, tuple[int, ca.Function, ca.Function]] = {}
ITAE_DESCENTS = 10  # exchanges in turn, each from the last one's end
ITAE_RTOL = SLSQP_OPTIONS["ftol"]  # an exchange that lowers the ITAE by less ended where it began


def _itae_terms(form: UnstableFormulation) -> tuple[int, ca.Function, ca.Function]:
    """For the form's structure, made once: the length of E's numerator, (x's gains, the
    object's a1..T_f) -> (E's coefficients c, dc/dx), and (c, t) -> (F(t), dF/dc), F the
    antiderivative of t*e(t) that vanishes at infinity."""
    key = (form.loops, form.obj.T_f > 0)
    if key not in _ITAE_TERMS:
        n_g = len(form.names)
        x, head = ca.SX.sym("x", n_g), ca.SX.sym("head", 5)
        loop = form._loop([ca.exp(x[i]) for i in range(n_g)], form.symbolic_object(head))
        num, den = error_transform(loop)
        c = ca.vertcat(*num, *den)
        coefficients = ca.Function("coefficients", [x, head], [c, ca.jacobian(c, x)])
        cs, t = ca.SX.sym("c", c.numel()), ca.SX.sym("t")
        split = [cs[i] for i in range(len(num))], [cs[len(num) + i] for i in range(len(den))]
        F = td.sx_impulse_and_moment(*split, t)[1]
        moment = ca.Function("moment", [cs, t], [F, ca.jacobian(F, cs)])
        _ITAE_TERMS[key] = (len(num), coefficients, moment)
    return _ITAE_TERMS[key]


class ExactItae:
    """The ITAE at an NLP point x (the object's time scale, over ``scale``) and its gradient
    in x, for :func:`reduced_solve`: exact between the sign changes of e located at x, the
    gradient with those held fixed, which is the true one (e vanishes at each, so their
    motion moves the ITAE only to second order). Every sign change counts: a lobe dropped
    from the sum moves the ITAE by little but its gradient by much near a near-cancelled
    slow pole. Raises ArithmeticError where e rings past sampling."""

    def __init__(self, form: UnstableFormulation, scale: float) -> None:
        self.n_g, self.scale = len(form.names), scale
        self.n_num, self.coefficients, self.moment = _itae_terms(form)
        o = form.scaled
        self.head = [o.a1, o.a2, o.k_oy, o.k_oc, o.T_f]

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(value, gradient)."""
        c, dc = (np.asarray(v, dtype=float) for v in self.coefficients(x[: self.n_g], self.head))
        c = c.ravel()
        times = td.crossings(td.Motion.of(c[: self.n_num].tolist(), c[self.n_num :].tolist()))
        terms = [self.moment(c, t) for t in [0.0, *times]]
        F = [float(f) for f, _ in terms] + [0.0]  # F(inf) = 0
        dF = [np.asarray(d, dtype=float).ravel() for _, d in terms] + [np.zeros(len(c))]
        value, gradient = 0.0, np.zeros(len(c))
        for k in range(len(terms)):  # the lobe of t*|e| after the k-th sign change
            lobe = F[k + 1] - F[k]
            value += abs(lobe)
            gradient += math.copysign(1.0, lobe) * (dF[k + 1] - dF[k])
        full = np.zeros(len(x))
        full[: self.n_g] = gradient @ dc
        return value / self.scale, full / self.scale


@dataclass(frozen=True)
class ExchangeTotals:
    solved: int  # starts solved from
    converged: int  # starts whose solves and exchange converged
    agreed: int  # of those, the ones that ended at the returned ISE (1e-5)
    rounds: int
    iterations: int


def optimise(
    obj: Object,
    loops: int,
    limits: Limits,
    starts: dict[str, dict[str, float]],
    deadline: float,
) -> tuple[Design | None, ExchangeTotals]:
    """The least-ISE design that meets every limit (or None), and the solver's totals.

    ``starts`` maps a description of each start (for the result's message) to its gains,
    solved in turn until two converged solves end at the same ISE (to 1e-5): on the 30
    problems of bench.run and bench.unstable_properties' ISE objects the later starts never
    ended better. The starts inside the limits count as candidates too, so the result is
    never worse than the best of them (the article's design, when it is a start);
    ``converged`` says whether the returned design is the end of a converged local solve,
    ``origin`` where it is from.
    """
    form = UnstableFormulation(obj, loops, limits)
    effort = limits.u_max is not None
    best = None

    def consider(design: Design, converged: bool, origin: str) -> None:
        """The better design, or a converged one as good as an unconverged best (a solve
        from a start that is already the optimum ends where it began)."""
        nonlocal best
        if not limits.met_by(design):
            return
        certifies = converged and best is not None and not best.converged
        if (
            best is None
            or design.ise < best.ise
            or (certifies and design.ise <= best.ise * (1 + 1e-9))
        ):
            best = replace(design, converged=converged, origin=origin)

    ends: list[float] = []  # the ISE where each converged solve ended
    rounds = iterations = solved = 0
    for name, start in starts.items():
        solved += 1
        consider(evaluate(obj, start, with_effort=effort), False, name)
        out = exchange(form, form.initial_x(start), deadline)
        rounds, iterations = rounds + out.rounds, iterations + out.iterations
        end = evaluate(obj, form.gains(out.x), with_effort=effort)
        if out.converged:
            end = _damped(obj, end, limits)
        stopped = "" if out.converged else " before it converged"
        consider(end, out.converged, f"where a local solve from {name} stopped{stopped}")
        if out.converged:
            ends.append(end.ise)
            if any(_same_ise(end.ise, e) for e in ends[:-1]):
                break  # two converged solves ended at the same ISE
    agreed = sum(best is not None and _same_ise(e, best.ise) for e in ends)
    return best, ExchangeTotals(solved, len(ends), agreed, rounds, iterations)


DAMPING_RTOL = 2e-5  # the ISE a damped end may give up (relative)
DAMPING_STEPS = 40
DAMPED_PIECES = td.MAX_PIECES // 8  # a damped end's response: 2.5e5 samples, verified in seconds
# the gains that damp the inner loop's fast pair, and by what factor a step moves them
DAMPING_MOVES = (("k_dif", 2.0), ("k_n", 0.5), ("T_nd", 2.0))


def _damped(obj: Object, end: Design, limits: Limits) -> Design:
    """A converged end whose step response rings past sampling, moved by steps until it
    does not, if the ISE stays within DAMPING_RTOL of the end's; otherwise the end.

    With gains near 1e9 the inner loop closes a fast pair p^2 + k_p1·T_nd·p + k_p2·T_nd
    (damping ~ k_p1·sqrt(T_nd/k_p2)/2) whose weight in the ISE is ~1e-9: the ISE falls, by
    that much, as the pair's damping falls towards 1e-6, so a solve ends where its ringing
    outlasts any simulation (2e6 samples) and no verification can pass. Each step, until
    it is sampled in DAMPED_PIECES (so verified in seconds), takes the
    least-ISE of the moves that damp the pair (k_dif, the derivative feedback in k_p1, up;
    k_n, so k_p2, down; T_nd up), within the limits."""
    if not rings_past_sampling(obj, end.gains):
        return end
    effort = limits.u_max is not None
    current = end
    for _ in range(DAMPING_STEPS):
        trials = []
        for name, factor in DAMPING_MOVES:
            value = min(max(current.gains[name] * factor, limits.lo[name]), limits.hi[name])
            if value != current.gains[name]:
                trials.append(evaluate(obj, current.gains | {name: value}, with_effort=effort))
        trials = [t for t in trials if limits.met_by(t)]
        if not trials:
            break
        current = min(trials, key=lambda t: t.ise)
        if current.ise > end.ise * (1 + DAMPING_RTOL):
            break
        if not rings_past_sampling(obj, current.gains, DAMPED_PIECES):
            note = (
                f"moved from a local optimum whose fast pair (damping "
                f"{_fast_damping(obj, end.gains):.2g}) rang past any simulation, to the "
                f"damping {_fast_damping(obj, current.gains):.2g}: ISE "
                f"{current.ise / end.ise - 1:+.2g} relative to it"
            )
            return replace(current, note=note)
    return end


def _fast_damping(obj: Object, gains: dict[str, float]) -> float:
    """The damping ratio of the design's least damped pole."""
    poles = design_poles(obj, gains)
    return float(np.min(-poles.real / np.abs(poles)))


def _same_ise(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-5 * b


def optimise_itae(
    obj: Object, loops: int, limits: Limits, start: Design, deadline: float
) -> tuple[Design, int]:
    """The least-ITAE design reached from a design that meets the limits (the ISE optimum),
    and the SLSQP iterations spent.

    The exchange method on the ISE's constraints, each solve a reduced one under the exact
    ITAE (:class:`ExactItae`): no variables for the sign changes of e, whose number changes
    along the way (a trust-region method with them as NLP variables, held at e's zeros,
    crawled along three-loop valleys by ~1 % a round and ran out of the time budget).
    ``converged``: an exchange from the end of the last one (its tracked peaks picked anew)
    converged where it began, a KKT point of the exact ITAE problem. (A tracked resonance
    that vanishes as the gains move stays a constraint of the solve that follows it, held
    at a stationary point of |W|: the bearing's two-loop ITAE ended there 1.8 % above its
    optimum, with M = 1.) An end is taken only if it meets the limits and is no worse.
    """
    form = UnstableFormulation(obj, loops, limits)
    effort = limits.u_max is not None
    current = replace(
        evaluate(obj, start.gains, with_itae=True, with_effort=effort), origin=start.origin
    )
    iterations = 0
    if not math.isfinite(current.itae):  # its error rings on: no descent from there
        return current, iterations
    for _ in range(ITAE_DESCENTS):
        objective = ExactItae(form, current.itae / form.t0**2)
        out = exchange(form, form.initial_x(current.gains), deadline, reduced_solve(objective))
        iterations += out.iterations
        end = evaluate(obj, form.gains(out.x), with_itae=True, with_effort=effort)
        if not (limits.met_by(end) and end.itae <= current.itae):
            return replace(current, converged=False), iterations
        lower = end.itae < current.itae * (1 - ITAE_RTOL)
        stopped = "" if out.converged else " before it converged"
        origin = f"where the ITAE descent from {start.origin} stopped{stopped}"
        current = replace(end, converged=out.converged and not lower, origin=origin)
        if not lower or not out.converged:
            break
    return current, iterations
