"""The unstable object's NLP for the exchange method (ISE or ITAE of the step error under
stability degree, M, gain bounds and a control-effort limit), and the multi-start and ITAE
trust-region searches built on it.
"""

from __future__ import annotations

import math
import time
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
    TRACK_FRACTION,
    NlpSpec,
    exchange,
    peak_rows,
    rational_log_gain2,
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


# sign changes of e followed by the ITAE objective: the first DESCENT_CROSSINGS while such
# rounds descend (cheaper rounds, and the count falls as the descent damps e), up to
# MAX_CROSSINGS once one does not (problem 4 of bench.unstable_properties: its optimum's e
# changes sign 15 times, so no round that followed 12 was exact, and each was rejected)
DESCENT_CROSSINGS, MAX_CROSSINGS = 12, 40


ITAE_ROUNDS = 30


ITAE_TRUST_RADIUS = 0.25  # initial half-width of the trust box, in log-gains


ITAE_TAIL = 1e-6  # lobes of t*|e| adding up to less than this (relative) are merged
# ... until a round converges, which then certifies only with the lobes above this followed:
# at 1e-6 problem 18 of bench.unstable_properties converged where the merged lobes (6e-7 of
# the ITAE) made the NLP's relative gradient 1.6e-2 off the exact one (the verification's KKT
# residual); at 1e-9 all along the rounds took 3x as long
CERTIFIED_TAIL = 1e-9


class UnstableFormulation:
    """min log ISE, or the ITAE between the sign changes of e found at the start, over
    x = log(k_nd, k_n, T_nd, k_dif[, T_u]) in the object's time scale; every pole left of
    -eta, |W(jw)|/|W(0)| <= M_d at fixed and tracked frequencies and, with u_max,
    |u(t)| <= u_max at fixed times.

    With the sign changes held fixed the ITAE expression has the true value and gradient at
    the start (e vanishes at each of them), so repeated solves from each new point converge
    to a stationary point of the ITAE itself.
    """

    def __init__(self, obj: Object, loops: int, limits: Limits, objective: str = "ise") -> None:
        if limits.u_max is not None and loops == 2 and obj.T_f == 0:
            raise ValueError("u_max needs T_f > 0 in the two-loop system (u has an impulse)")
        self.obj, self.loops, self.limits, self.objective = obj, loops, limits, objective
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
        self.crossings: list[float] = []  # ITAE: sign changes of e at the start, scaled time
        self.slopes: list[float] = []  # ITAE: |de/dt| there, so that e(tau)/slope is in time
        self.itae_scale = 1.0  # ITAE: the objective is divided by this
        self.trust: tuple[np.ndarray, np.ndarray] | None = None  # ITAE: box on the log-gains
        self.u_peaks: list[float] = []  # u_max: times of the peaks of |u| the NLP follows

    def _to_scaled(self, name: str, value: float) -> float:
        """T_nd, T_u and k_dif (a gain on a derivative) carry time: divide by time_scale."""
        return value / self.t0 if name in TIMED_GAINS else value

    @property
    def n_crossings(self) -> int:
        return len(self.crossings) if self.objective == "itae" else 0

    @property
    def n_base(self) -> int:
        """The gains, then (ITAE) the sign-change times, then the tracked peak times of u."""
        return len(self.names) + self.n_crossings + len(self.u_peaks)

    def gains(self, x: np.ndarray) -> dict[str, float]:
        """Physical gains of an NLP point."""
        return {
            n: float(math.exp(v)) * (self.t0 if n in TIMED_GAINS else 1.0)
            for n, v in zip(self.names, x[: len(self.names)], strict=True)
        }

    def initial_x(self, gains: dict[str, float]) -> np.ndarray:
        """The NLP point of the gains (with the start's sign changes of e, for ITAE)."""
        scaled = np.array([self._to_scaled(n, gains[n]) for n in self.names])
        log_gains = np.log(np.maximum(np.clip(scaled, self.lo, self.hi), self.floor))
        return self.refresh(np.concatenate([log_gains, self.crossings[: self.n_crossings]]))

    def refresh(self, x: np.ndarray) -> np.ndarray:
        """x with the peaks of |u| near u_max at its gains as the tracked peak times."""
        self.u_peaks = []
        if self.limits.u_max is None:  # nothing to track: no loop to build each round
            return x[: len(self.names) + self.n_crossings]
        loop = self.numeric_loop(x)
        deviation = control_deviation(loop)
        stable = max_real_part(np.asarray(loop.den, dtype=float)) < 0
        if deviation is not None and stable:
            num, u_inf = deviation
            peaks = td.local_peaks(td.Motion.of(num, loop.den), u_inf)
            near = [(v, t) for t, v in peaks if v >= TRACK_FRACTION * self.limits.u_max]
            self.u_peaks = [t for _, t in sorted(near, reverse=True)[:MAX_TRACKED]]
        return np.concatenate([x[: len(self.names) + self.n_crossings], self.u_peaks])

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
        structure = (
            self.loops,
            self.obj.T_f > 0,
            self.objective,
            self.n_crossings,
            len(self.u_peaks),
            limited,
        )
        return ("unstable_object", *structure, sizes)

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        n_m, n_u, n_t = sizes[0], self._slots(sizes[1]), sizes[2]
        n_g, n_c = len(self.names), self.n_crossings
        x = ca.SX.sym("x", self.n_base + n_t)
        head = ca.SX.sym("head", 9)
        # (the last, the ITAE scale, is read by _itae_nlp)
        a1, a2, k_oy, k_oc, T_f, eta, log_md2, u_max, _ = (head[i] for i in range(9))
        w_m, t_u = ca.SX.sym("w_m", n_m), ca.SX.sym("t_u", n_u)
        slopes = ca.SX.sym("slopes", n_c)
        obj = Object(1.0, a1, a2, k_oy, k_oc, T_f if self.obj.T_f > 0 else 0.0)
        loop = self._loop([ca.exp(x[i]) for i in range(n_g)], obj)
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
                t = x[n_g + n_c + k]
                value = (u_inf + td.sx_impulse(num, loop.den, t)) / u_max
                rows += [(ca.jacobian(value, t), 0.0, 0.0), (value, -1.0, 1.0)]
        if self.objective == "itae":
            return self._itae_nlp(x, ca.vertcat(head, w_m, t_u, slopes), rows, loop)
        g, lbg, ubg = zip(*rows, strict=True)
        p = ca.vertcat(head, w_m, t_u, slopes)
        return NlpSpec(x, p, ca.log(ise(loop)), ca.vertcat(*g), np.array(lbg), np.array(ubg))

    def _itae_nlp(self, x: Any, p: Any, rows: list[Any], loop: Loop) -> NlpSpec:
        """The ITAE NLP: the sign changes of e are variables held at its zeros, in order
        (local reduction), so the sum below is the exact ITAE while their number holds; each
        zero condition divided by the slope of e there, so that the solver's tolerance is in
        time: in the tail, where e is tiny, it would let a sign change drift.

        e and its moment at each sign change are calls of one function of the error's
        coefficients (:func:`_error_pieces`) in an MX graph: its derivatives are made once
        per process, where an SX expression per sign change took seconds to differentiate
        for each number of them (a build the time budget cannot interrupt)."""
        n_g, n_c = len(self.names), self.n_crossings
        e_num, e_den = error_transform(loop)
        base = ca.Function(
            "base", [x, p], [ca.vertcat(*(r[0] for r in rows)), ca.vertcat(*e_num, *e_den)]
        )
        xm, pm = ca.MX.sym("x", x.numel()), ca.MX.sym("p", p.numel())
        g_base, coefficients = base(xm, pm)
        pieces = _error_pieces(len(e_num), len(e_den))
        slopes, scale = pm[p.numel() - n_c :], pm[8]
        tau = [xm[n_g + k] for k in range(n_c)]
        g: list[Any] = [g_base]
        lbg, ubg = [r[1] for r in rows], [r[2] for r in rows]
        F: list[Any] = [pieces(coefficients, 0.0)[1]]
        for k, t in enumerate(tau):
            e, moment = pieces(coefficients, t)
            g.append(e / slopes[k])
            lbg.append(0.0)
            ubg.append(0.0)
            F.append(moment)
        for k in range(n_c - 1):
            g.append(tau[k + 1] - tau[k])
            lbg.append(0.0)
            ubg.append(ca.inf)
        F.append(0.0)  # F(inf)
        f = sum((-1) ** k * (F[k + 1] - F[k]) for k in range(n_c + 1)) / scale
        return NlpSpec(xm, pm, f, ca.vertcat(*g), np.array(lbg), np.array(ubg))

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
            self.itae_scale,
        ]
        times = list(sets[1])
        times += times[-1:] * (self._slots(len(times)) - len(times))
        slopes = self.slopes[: self.n_crossings]
        return np.array(head + list(sets[0]) + times + slopes, dtype=float)

    def x_bounds(self, n_t: int) -> tuple[np.ndarray, np.ndarray]:
        grid = self.m_grid()
        lo = np.log(np.maximum(self.lo, self.floor))
        hi = np.log(np.maximum(self.hi, self.floor))
        if self.trust is not None:
            lo, hi = np.maximum(lo, self.trust[0]), np.minimum(hi, self.trust[1])
        c_lo, c_hi = self.crossing_brackets()
        lo, hi = np.concatenate([lo, c_lo]), np.concatenate([hi, c_hi])
        n_p = len(self.u_peaks)
        lo, hi = np.append(lo, [0.0] * n_p), np.append(hi, [ca.inf] * n_p)
        return (np.append(lo, [math.log(grid[0])] * n_t), np.append(hi, [ca.inf] * n_t))

    def crossing_brackets(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds that keep each sign-change variable between the midpoints to its
        neighbours at the start: e also vanishes far in its tail, where a variable must not
        wander."""
        times = np.array(self.crossings[: self.n_crossings])
        if not len(times):
            return np.zeros(0), np.zeros(0)
        edges = np.concatenate(
            [[0.0], times, [2 * times[-1] - (times[-2] if len(times) > 1 else 0.0)]]
        )
        return 0.5 * (edges[:-2] + edges[1:-1]), 0.5 * (edges[1:-1] + edges[2:])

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


_PIECES: dict[tuple[int, int], ca.Function] = {}


def _error_pieces(n_num: int, n_den: int) -> ca.Function:
    """(coefficients of E's numerator and denominator, t) -> (e(t), F(t)), F the
    antiderivative of t*e(t) that vanishes at infinity; one per size, made once."""
    if (n_num, n_den) not in _PIECES:
        c, t = ca.SX.sym("c", n_num + n_den), ca.SX.sym("t")
        num, den = [c[i] for i in range(n_num)], [c[n_num + i] for i in range(n_den)]
        outputs = td.sx_impulse_and_moment(num, den, t)
        _PIECES[n_num, n_den] = ca.Function("error_pieces", [c, t], list(outputs))
    return _PIECES[n_num, n_den]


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
    and the IPOPT iterations spent.

    A trust-region method. Each round solves the ITAE NLP with as many sign-change variables
    as e has sign changes at the round's start, within a box on the log-gains around it;
    that NLP is the exact ITAE only while the number of sign changes holds, so its end point
    is taken only if its exact ITAE is lower (and the box grows when the step reached it),
    otherwise the box shrinks. ``converged``: a converged solve ended inside its box with
    the same number of sign changes, a KKT point of the exact ITAE problem.
    """
    form = UnstableFormulation(obj, loops, limits, objective="itae")
    effort = limits.u_max is not None
    n_g = len(form.names)
    current = replace(
        evaluate(obj, start.gains, with_itae=True, with_effort=effort), origin=start.origin
    )
    radius = ITAE_TRUST_RADIUS
    iterations = 0
    if not math.isfinite(current.itae):  # its error rings on: no descent from there
        return current, iterations
    tail, followed = ITAE_TAIL, DESCENT_CROSSINGS
    for _ in range(ITAE_ROUNDS):
        if time.monotonic() >= deadline:
            break
        x0 = form.initial_x(current.gains)  # its gains and tracked peaks; crossings anew:
        error = td.Motion.of(*error_transform(form.numeric_loop(x0)))
        found = td.itae_crossings(error, tail)
        # beyond the followed ones the NLP's ITAE is approximate: such a round only descends
        form.crossings = found[:followed]
        form.slopes = [abs(td.slope(error, t)) for t in form.crossings]
        x0 = np.concatenate([x0[:n_g], form.crossings, form.u_peaks])
        form.trust = (x0[:n_g] - radius, x0[:n_g] + radius)
        form.itae_scale = current.itae / form.t0**2
        out = exchange(form, x0, deadline)
        iterations += out.iterations
        end = evaluate(obj, form.gains(out.x), with_itae=True, with_effort=effort)
        step = float(np.max(np.abs(out.x[:n_g] - x0[:n_g])))
        if limits.met_by(end) and end.itae <= current.itae * (1 + 1e-12):
            end_error = td.Motion.of(*error_transform(form.numeric_loop(out.x)))
            end_found = td.itae_crossings(end_error, tail)
            c_lo, c_hi = form.crossing_brackets()
            tau = out.x[n_g : n_g + form.n_crossings]
            # the NLP's sign changes are the end point's own: its ITAE is the exact one
            exact = len(found) == len(end_found) == form.n_crossings and bool(
                np.all(np.abs(tau - end_found) <= 1e-6 * max(end_found, default=1.0))
            )
            # a sign change pressed against its bracket (the solver keeps ~1e-8 off a bound)
            # would carry the bracket's multiplier: not a KKT point of the exact ITAE
            width = c_hi - c_lo
            free = np.all((tau - c_lo > 1e-6 * width) & (c_hi - tau > 1e-6 * width))
            inside = step < radius * (1 - 1e-6) and bool(free)
            current = replace(
                end,
                converged=out.converged and exact and inside,
                origin=f"where the ITAE descent from {start.origin} stopped (time budget, or "
                "no further decrease)",
            )
            if current.converged and len(td.itae_crossings(end_error, CERTIFIED_TAIL)) > len(
                end_found
            ):
                # merged lobes move the ITAE by little but its gradient by much near a
                # near-cancelled slow pole: certified only with them followed
                tail, current = CERTIFIED_TAIL, replace(current, converged=False)
                continue
            if current.converged:
                break
            radius = 2.0 * radius if not inside else radius
        else:
            if form.n_crossings < len(found):
                followed = MAX_CROSSINGS
            radius = 0.25 * min(radius, step)
            if radius <= 1e-9:
                break
    return current, iterations
