"""The loop family's NLP for the exchange method, in the plant's own time unit.

Variables: the gains in their natural sizes (kp, ki·τ, kd/τ over 1/|P(j/τ)|; log(Tf/τ) when
Tf is tuned; a lead-lag's k, log(T/τ), log(alpha), ki·τ; a fixed-order controller's
coefficients in units of τ, the numerator's over 1/|P(j/τ)|; set-point weights as they are),
then variables the problem follows itself, re-picked each round:

- the rightmost roots of the characteristic quasi-polynomial χ(s) = D·Dc + N·Nc·e^{-sL}
  near the line Re s = -η - margin: (σ, ω >= 0) with χ(σ + jω) = 0 and σ <= -η - margin
  (a real root too has both, so that two real roots may merge into a pair);
- the peaks of |S|, |T|, |C·S| and |T|/|T(0)| near their limits (log-frequencies held at a
  local maximum: local reduction), beside each limit's fixed frequencies;
- the phase crossovers (Im L = 0, Re L < 0: Re L >= -1/g_min) and the gain crossovers
  (|L| = 1: |1 + L| >= 2 sin(φ_min/2)) for the margins.

The objective is the simulation's CasADi function (tuner.systems.loop.simulation) of the
IAE, ISE or ITAE, or, for the IE of a load step, 1/ki exactly. With ``zero_on``, the
controller's numerator is held at zero on that real pole of the plant (a cancellation,
where a set-point objective has a kink: on it the problem is smooth). After each solve the true
peaks (dense grid, refined), the crossovers and the rightmost roots are found again; a
violated peak adds its frequency, a violated root or margin, or a followed peak that has
vanished (no local maximum at its frequency any more), re-picks the followed ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from tuner.criteria import poly_mul
from tuner.solver import RESOLVE_OPTIONS, NlpSpec, peak_rows
from tuner.systems.loop import frequency as fr
from tuner.systems.loop import simulation as sim
from tuner.systems.loop.models import ControllerModel
from tuner.systems.loop.plant import AnyController, Plant
from tuner.systems.loop.roots import certified_roots, characteristic

__all__ = ["KINDS", "Limits", "LoopFormulation", "Scaled", "scaled", "simulation_gains", "variable"]

KINDS = ("S", "T", "CS", "Md")  # the peak constraints, in the order of the fixed sets
EXCHANGE_TOL = 1e-7  # relative
MAX_ITER = 100  # IPOPT's iterations of one solve
NO_CAP = 1e20  # IPOPT's own default max_wall_time: none
TRACK_FRACTION = 0.9  # follow peaks at least this fraction of their limit
MAX_TRACKED = 2  # peaks of each kind, crossovers of each kind
FOLLOWED_RTOL = 1e-3  # a followed peak this far (relative) from every local maximum ...
VANISHED_RATIO = 1e3  # ... within this ratio of the largest has vanished
ROOTS_FOLLOWED = 3  # the rightmost roots (a pair counts once) followed as variables
ROOTS_NEAR = 0.5  # ... those within this (in units of 1/τ) of the constraint's line
INITIAL_DECADES = (-2.0, 1.5)  # the fixed frequencies to start with, around 1/τ, and up
INITIAL_BEYOND = 30.0  # ... to this over the fastest time scale (delay, poles, zeros, Tf)
INITIAL_PER_DECADE = 12  # ... this many a decade: a second peak rising as the gains move


@dataclass(frozen=True)
class Scaled:
    """The loop in the plant's time unit τ: s̃ = s·τ, the gains kp, ki·τ, kd/τ, Tf/τ (each
    gain times τ to its structure's power, ``ControllerModel.time_power``)."""

    plant: Plant  # in units of τ
    unit: float  # τ, s
    gain: float  # 1/|P(j/τ)|: the natural size of kp (and of ki·τ, kd/τ)

    def gains_of(self, physical: dict[str, float], model: ControllerModel) -> dict[str, float]:
        """Physical gains -> scaled ones."""
        return {n: v * self.unit ** model.time_power(n) for n, v in physical.items()}

    def physical(self, gains: dict[str, float], model: ControllerModel) -> dict[str, float]:
        """Scaled gains -> physical ones."""
        return {n: v * self.unit ** -model.time_power(n) for n, v in gains.items()}


def scaled(plant: Plant) -> Scaled:
    """The plant in its own time unit, its polynomials scaled to a largest coefficient 1."""
    tau = plant.time_unit
    num = np.array(plant.num) * tau ** -np.arange(len(plant.num) - 1, -1, -1.0)
    den = np.array(plant.den) * tau ** -np.arange(len(plant.den) - 1, -1, -1.0)
    size = float(np.max(np.abs(den)))
    unit_plant = Plant(tuple(num / size), tuple(den / size), plant.delay / tau)
    return Scaled(unit_plant, tau, 1.0 / abs(complex(unit_plant.response(1j))))


@dataclass(frozen=True)
class Limits:
    """What must hold, in the scaled loop: the stability degree (with the margin), and each
    limit that is given."""

    degree: float
    Ms: float | None = None
    Mt: float | None = None
    Mks: float | None = None  # scaled: of C in units of the natural gain
    M_d: float | None = None
    gain_margin: float | None = None
    phase_margin: float | None = None  # degrees

    def peak_limit(self, kind: str) -> float | None:
        return {"S": self.Ms, "T": self.Mt, "CS": self.Mks, "Md": self.M_d}[kind]


def _complex_polyval(p: list[Any], re: Any, im: Any) -> tuple[Any, Any]:
    """Re and Im of p(re + j·im) (generic: Horner's scheme on pairs)."""
    a: Any = 0.0
    b: Any = 0.0
    for c in p:
        a, b = a * re - b * im + c, a * im + b * re
    return a, b


def variable(model: ControllerModel, loop: Scaled, name: str, value: float) -> float:
    """The optimiser's variable of a scaled gain: its log, its ratio to the natural gain, or
    itself (``ControllerModel.kind``)."""
    kind = model.kind(name)
    if kind == "log":
        return math.log(max(value, 1e-300))
    return value / loop.gain if kind == "gain" else value


def simulation_gains(model: ControllerModel, g: dict[str, Any]) -> tuple[str, list[Any]]:
    """The simulation's form and ``gains`` input for the structure at the gains ``g`` (with
    the fixed values; generic): a PID's gains (and weights), or a rational controller's Nc
    (padded) and Dc."""
    if model.pid:
        form = model.form + ("w" if model.weights else "")
        return form, [g[n] for n in sim.GAINS[form]]
    num, den = model.polynomials(g)
    return f"tf{len(den) - 1}", [*([0.0] * (len(den) - len(num))), *num, *den]


@dataclass
class LoopFormulation:
    """The NLP of one request (see the module's docstring); a SemiInfinite for
    tuner.solver.exchange."""

    loop: Scaled
    model: ControllerModel  # the controller's structure
    tuned: tuple[str, ...]  # the gains of x, in order (Tf included when tuned)
    fixed: dict[str, float]  # the structure's fixed values (Tf scaled, weights)
    objective: str  # "iae", "ise", "itae" or "ie"
    input: str
    limits: Limits
    lo: np.ndarray  # the scaled box of x
    hi: np.ndarray
    grid: sim.Grid | None  # the simulation's (scaled); None for the IE
    J0: float = 1.0  # the objective's value at the start, for scaling
    roots: list[complex] = field(default_factory=list)  # followed: Im >= 0
    peaks: dict[str, list[float]] = field(default_factory=dict)  # followed log-frequencies
    phase_crossings: list[float] = field(default_factory=list)  # log-frequencies
    gain_crossings: list[float] = field(default_factory=list)
    # a real pole of the (scaled) plant that the controller's zero is held on: Nc there = 0
    zero_on: float | None = None

    # --- the variables -----------------------------------------------------------------

    @property
    def n_gains(self) -> int:
        return len(self.tuned)

    @property
    def n_base(self) -> int:
        return (
            self.n_gains
            + 2 * len(self.roots)
            + sum(len(self.peaks.get(k, [])) for k in KINDS)
            + len(self.phase_crossings)
            + len(self.gain_crossings)
        )

    def gains_of_x(
        self, x: Any, gain: Any = None, fixed: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """The scaled gains (generic) of the first variables, with the fixed values; in the
        NLP the natural gain and the fixed values are its parameters (one NLP serves every
        plant of a structure)."""
        gain = self.loop.gain if gain is None else gain
        g: dict[str, Any] = dict(self.fixed if fixed is None else fixed)
        for i, name in enumerate(self.tuned):
            kind = self.model.kind(name)
            g[name] = _exp(x[i]) if kind == "log" else gain * x[i] if kind == "gain" else x[i]
        return g

    def x_of_gains(self, gains: dict[str, float]) -> np.ndarray:
        out = [variable(self.model, self.loop, n, gains[n]) for n in self.tuned]
        return np.asarray(np.clip(np.array(out), self.lo, self.hi))

    def controller(self, x: np.ndarray) -> AnyController:
        g = {n: float(v) for n, v in self.gains_of_x(x).items()}
        return self.model.controller(g)

    def _controller_at(self, g: dict[str, Any], w: Any) -> tuple[Any, Any]:
        """Re and Im of C(jω) (generic)."""
        if self.model.pid:
            return fr.sx_controller(g, w)
        return fr.sx_rational(*self.model.polynomials(g), w)

    # --- the exchange ------------------------------------------------------------------

    def key(self, sizes: tuple[int, ...]) -> Hashable:
        p = self.loop.plant
        structure = (
            len(p.num),
            len(p.den),
            p.delay > 0,
            self.model.form,
            self.model.weights,
            self.model.integral_action,
            self.model.degrees,
            self.tuned,
            self.objective,
            self.input,
            None
            if self.grid is None
            else (self.grid.steps, self.grid.delay_steps, self.grid.head, self.grid.refine),
            len(self.roots),
            tuple(len(self.peaks.get(k, [])) for k in KINDS),
            len(self.phase_crossings),
            len(self.gain_crossings),
            tuple(v is not None for v in _limit_values(self.limits)),
            p.integrators,
            self.zero_on is not None,
        )
        return ("loop", *structure, sizes[: len(KINDS)])

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        p = self.loop.plant
        # one symbol per variable: a followed peak's conditions differentiate by its own
        xs = [ca.MX.sym(f"x{i}") for i in range(self.n_base)]
        x = ca.vertcat(*xs)
        # delay, degree, log limits (6), J0, the natural gain, a fixed Tf, b and c, the pole
        # the controller's zero is held on
        head = ca.MX.sym("head", 14)
        delay, degree = head[0], head[1]
        num = ca.MX.sym("num", len(p.num))
        den = ca.MX.sym("den", len(p.den))
        sets = [ca.MX.sym(f"w_{k}", sizes[i]) for i, k in enumerate(KINDS)]
        step = ca.MX.sym("step")
        n_list, d_list = [num[i] for i in range(len(p.num))], [den[i] for i in range(len(p.den))]
        fixed = {n: head[10 + ["Tf", "b", "c"].index(n)] for n in self.fixed}
        g = self.gains_of_x(xs, head[9], fixed)
        rows: list[tuple[Any, float, float]] = []

        def L_at(w: Any) -> tuple[Any, Any]:
            return fr.sx_open_loop(n_list, d_list, delay, self._controller_at(g, w), w)

        Nc, Dc = self.model.polynomials(g)
        if self.zero_on is not None:
            # C = Nc/Dc, not Nc: a PID's Nc = (Tf·s + 1)(kp·s + ki) + kd·s² also vanishes
            # with the filter's pole on the plant's as kd goes to 0, where the row of Nc
            # loses its rank (IPOPT: Error_In_Step_Computation); C's row keeps ∂/∂ki = 1/p
            zero = _complex_polyval(Nc, head[13], 0.0)[0]
            rows.append((zero / _complex_polyval(Dc, head[13], 0.0)[0], 0.0, 0.0))
        # the rightmost roots: chi = 0 there, and left of the line
        P_, Q_ = poly_mul(d_list, Dc), poly_mul(n_list, Nc)
        i = self.n_gains
        for _ in self.roots:
            # (σ, ω >= 0) even for a real root: two real roots that merge go on as a pair
            sigma, omega = xs[i], xs[i + 1]
            i += 2
            pr, pi = _complex_polyval(P_, sigma, omega)
            qr, qi = _complex_polyval(Q_, sigma, omega)
            decay = ca.exp(-sigma * delay)
            c, s = decay * ca.cos(omega * delay), -decay * ca.sin(omega * delay)
            size = ca.sqrt(pr**2 + pi**2) + ca.sqrt(qr**2 + qi**2) * decay
            rows.append(((pr + qr * c - qi * s) / size, 0.0, 0.0))
            rows.append(((pi + qr * s + qi * c) / size, 0.0, 0.0))
            rows.append((sigma + degree, -ca.inf, 0.0))

        # the peaks at the fixed frequencies and the followed ones
        for k, kind in enumerate(KINDS):
            if self.limits.peak_limit(kind) is None:
                i += len(self.peaks.get(kind, []))
                continue
            log_gain = self._log_gain(kind, g, L_at, n_list, d_list)
            followed = xs[i : i + len(self.peaks.get(kind, []))]
            i += len(followed)
            rows += peak_rows(log_gain, head[2 + k], sets[k], followed)

        # the margins at their crossovers
        for _ in self.phase_crossings:
            re, im = L_at(ca.exp(xs[i]))
            i += 1
            rows.append((im / ca.sqrt(re**2 + im**2), 0.0, 0.0))
            rows.append((-re * ca.exp(head[6]), -ca.inf, 1.0))  # head[6]: log g_min
        for _ in self.gain_crossings:
            re, im = L_at(ca.exp(xs[i]))
            i += 1
            rows.append((ca.log(re**2 + im**2), 0.0, 0.0))
            rows.append((ca.log((1 + re) ** 2 + im**2) - head[7], 0.0, ca.inf))

        if self.objective == "ie":  # |∫e| of a load step is 1/ki exactly
            f = -ca.log(ca.fabs(self.model.integral_gain(g)))
        else:
            assert self.grid is not None
            form, vector = simulation_gains(self.model, g)
            function = sim.objective_function(
                sim.Structure(
                    len(p.den) - 1,
                    form,
                    self.input,  # type: ignore[arg-type]
                    self.objective,  # type: ignore[arg-type]
                    self.grid.steps,
                    self.grid.delay_steps,
                    self.grid.head,
                    self.grid.refine,
                )
            )
            gains = ca.vertcat(*vector)
            padded_num = ca.vertcat(ca.MX.zeros(len(p.den) - len(p.num)), num)
            value = function(gains, padded_num, den, step)[0]
            f = ca.log(value / head[8])
        expressions, lbg, ubg = zip(*rows, strict=True) if rows else ((), (), ())
        params = ca.vertcat(head, num, den, *sets, step)
        return NlpSpec(
            x,
            params,
            f,
            ca.vertcat(*expressions) if expressions else ca.MX(0, 1),
            np.array(lbg, dtype=float),
            np.array(ubg, dtype=float),
            # a start far from the optimum spends its iterations on its own grid, which
            # does not resolve the loop there: it is cut short and goes on from where it
            # got to, on that point's grid (tuning.solve_from). No per-solve time cap: the
            # request's deadline stops a solve (tuner.solver), and a stiff loop's solve on
            # its optimum's fine grid takes its time (1.22·e^{-16.6s}/s, PID Tf 0.05: 24576
            # steps, ~0.8 s an iteration, 22 iterations; the cap of 5 s cut every start's)
            {
                "ipopt.hessian_approximation": "limited-memory",
                "ipopt.max_iter": MAX_ITER,
                "ipopt.max_wall_time": NO_CAP,
            },
            # (the drive's point objective took the same iterations with them, and its band
            # uses them: it kept to its optimum only with them; the unstable object's solves
            # moved, some to other optima: there they are not used)
            resolve_options=RESOLVE_OPTIONS,
        )

    def _log_gain(
        self,
        kind: str,
        g: dict[str, Any],
        L_at: Callable[[Any], tuple[Any, Any]],
        num: list[Any],
        den: list[Any],
    ) -> Callable[[Any], Any]:
        """w -> log of |S|², |T|², |C·S|² or |T|²/|T(0)|² (generic)."""

        def value(w: Any) -> Any:
            re, im = L_at(w)
            one_plus = ca.log((1 + re) ** 2 + im**2)
            if kind == "S":
                return -one_plus
            if kind == "CS":
                c_re, c_im = self._controller_at(g, w)
                return ca.log(c_re**2 + c_im**2) - one_plus
            out = ca.log(re**2 + im**2) - one_plus
            if kind == "Md" and not self.model.integral_action and not self.loop.plant.integrators:
                # T(0) = L(0)/(1 + L(0)), L(0) = C(0)·N(0)/D(0) without integral action
                Nc, Dc = self.model.polynomials(g)
                L0 = Nc[-1] / Dc[-1] * num[-1] / den[-1]
                out = out - 2 * ca.log(ca.fabs(L0 / (1 + L0)))
            return out

        return value

    def params(self, sets: tuple[list[float], ...]) -> np.ndarray:
        p = self.loop.plant
        lim = self.limits
        logs = [
            2 * math.log(v) if v is not None else 0.0 for v in (lim.Ms, lim.Mt, lim.Mks, lim.M_d)
        ]
        head = [
            p.delay,
            lim.degree,
            *logs,
            math.log(lim.gain_margin) if lim.gain_margin else 0.0,  # -Re L·g_min <= 1
            math.log(4 * math.sin(math.radians(lim.phase_margin) / 2) ** 2)
            if lim.phase_margin
            else 0.0,  # |1 + L|² >= 4 sin²(φ_min/2)
            self.J0,
            self.loop.gain,
            *(self.fixed.get(n, 0.0) for n in ("Tf", "b", "c")),
            0.0 if self.zero_on is None else self.zero_on,
        ]
        fixed = [w for s in sets[: len(KINDS)] for w in s]
        step = self.grid.step if self.grid is not None else 1.0
        return np.array([*head, *p.num, *p.den, *fixed, step], dtype=float)

    def x_bounds(self, n_tracked: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = list(self.lo), list(self.hi)
        lo += [-ca.inf, 0.0] * len(self.roots)
        hi += [ca.inf, ca.inf] * len(self.roots)
        z_lo, z_hi = (math.log(w) for w in _band())
        followed = sum(len(self.peaks.get(k, [])) for k in KINDS)
        followed += len(self.phase_crossings) + len(self.gain_crossings)
        return np.array(lo + [z_lo] * followed), np.array(hi + [z_hi] * followed)

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        """Fixed frequencies from INITIAL_DECADES around 1/τ up to INITIAL_BEYOND over the
        fastest time scale: a lag-dominant plant's peaks sit near 1/L, far above 1/τ."""
        p = self.loop.plant
        times = [1.0 / abs(r) for r in (*p.poles, *p.zeros) if abs(r) > 0]
        times += [p.delay] if p.delay else []
        poles = np.roots(self.controller(x0).den)  # a filter's or a lead-lag's
        times += [1.0 / abs(r) for r in poles if abs(r) > 0]
        lo, hi = INITIAL_DECADES
        hi = max(hi, math.log10(INITIAL_BEYOND / min(times, default=1.0)))
        w = np.logspace(lo, hi, round((hi - lo) * INITIAL_PER_DECADE) + 1)
        return (
            *[list(w) if self.limits.peak_limit(k) is not None else [] for k in KINDS],
            [],  # the re-solve signal of the followed constraints (never grows)
            [],  # (the exchange's own tracked peaks: the problem follows its own)
        )

    def tracked(self, x: np.ndarray) -> list[float]:
        return []

    def refresh(self, x: np.ndarray) -> np.ndarray:
        """x's gains with the roots, peaks and crossovers to follow at them picked anew."""
        gains = x[: self.n_gains]
        c = self.controller(gains)
        p = self.loop.plant
        self.roots = self._near_roots(c)
        self.peaks = {}
        for kind in KINDS:
            limit = self.limits.peak_limit(kind)
            if limit is None:
                continue
            near = [(v, w) for v, w in self._peaks(kind, c) if v >= TRACK_FRACTION * limit]
            self.peaks[kind] = [math.log(w) for _, w in near[:MAX_TRACKED]]
        margins = _crossings(p, c)
        self.phase_crossings = (
            [math.log(w) for w in margins[0][:MAX_TRACKED]] if self.limits.gain_margin else []
        )
        self.gain_crossings = (
            [math.log(w) for w in margins[1][:MAX_TRACKED]] if self.limits.phase_margin else []
        )
        root_values = [v for r in self.roots for v in (r.real, r.imag)]
        followed = [z for k in KINDS for z in self.peaks.get(k, [])]
        return np.concatenate(
            [gains, root_values, followed, self.phase_crossings, self.gain_crossings]
        )

    def _near_roots(self, c: AnyController) -> list[complex]:
        """The rightmost roots (Im >= 0) near the stability-degree line: those the NLP
        follows. Farther ones are left to the exact check after each solve."""
        P, Q, L = characteristic(self.loop.plant, c)
        roots = certified_roots(P, Q, L, 2 * ROOTS_FOLLOWED, time_unit=1.0)[0]
        near = [r for r in roots if r.imag >= 0 and r.real >= -self.limits.degree - ROOTS_NEAR]
        return [complex(r) for r in near[:ROOTS_FOLLOWED]]

    def _peaks(
        self, kind: str, c: AnyController, ratio: float = 1.0 / TRACK_FRACTION
    ) -> list[tuple[float, float]]:
        p = self.loop.plant
        if kind != "Md":
            return fr.peaks(p, c, kind, ratio=ratio)
        found = fr.peaks(p, c, "T", ratio=ratio)
        dc = abs(complex(fr.closed_loop(p, c, np.array([1e-9]))["T"][0]))
        return [(v / dc, w) for v, w in found]

    def worst(self, x: np.ndarray) -> tuple[float | bool | None, ...]:
        """Each limited peak's frequency where it is violated, and the re-solve signal: a
        root right of its line, a margin short, or a followed peak that has vanished (its
        frequency at no local maximum any more: a maximum flattening out holds the NLP back
        with its curvature condition, at a point no better than its neighbours)."""
        c = self.controller(x[: self.n_gains])
        out: list[float | bool | None] = []
        vanished = False
        i = self.n_gains + 2 * len(self.roots)
        for kind in KINDS:
            followed = np.exp(x[i : i + len(self.peaks.get(kind, []))])
            i += len(followed)
            limit = self.limits.peak_limit(kind)
            if limit is None:
                out.append(None)
                continue
            maxima = self._peaks(kind, c, ratio=VANISHED_RATIO)  # the largest first
            value, w = maxima[0]
            out.append(w if value > limit * (1 + EXCHANGE_TOL) else None)
            at = np.array([m for _, m in maxima])
            vanished |= any(np.min(np.abs(np.log(at / f))) > FOLLOWED_RTOL for f in followed)
        stale = vanished or self._followed_violated(c)
        out.append(True if stale else None)
        return tuple(out)

    def _followed_violated(self, c: AnyController) -> bool:
        """A root right of its line, or a margin short of its limit, at the true values."""
        P, Q, L = characteristic(self.loop.plant, c)
        abscissa = certified_roots(P, Q, L, 1, time_unit=1.0)[1]
        if abscissa > -self.limits.degree + EXCHANGE_TOL * max(self.limits.degree, 1.0):
            return True
        m = fr.margins(self.loop.plant, c)
        if self.limits.gain_margin and m.gain < self.limits.gain_margin * (1 - EXCHANGE_TOL):
            return True
        return bool(
            self.limits.phase_margin and m.phase < self.limits.phase_margin * (1 - EXCHANGE_TOL)
        )


def _exp(v: Any) -> Any:
    return ca.exp(v) if isinstance(v, ca.MX | ca.SX) else math.exp(float(v))


def _band() -> tuple[float, float]:
    w = fr.grid(1.0, 2)
    return float(w[0]), float(w[-1])


def _limit_values(lim: Limits) -> tuple[float | None, ...]:
    return (lim.Ms, lim.Mt, lim.Mks, lim.M_d, lim.gain_margin, lim.phase_margin)


def _crossings(p: Plant, c: AnyController) -> tuple[list[float], list[float]]:
    """(phase crossovers with Re L < 0, gain crossovers), each sorted worst first."""
    return fr.crossovers(lambda w: fr.open_loop(p, c, w), fr.grid(1.0, delay=p.delay))
