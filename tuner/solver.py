"""CasADi NLPs built once per structure, solved by IPOPT (or SLSQP, under an objective
computed from numbers) with an exchange method.

A system describes its problem as a :class:`SemiInfinite` formulation: an NLP whose
frequency-domain constraints hold on finite sets of frequencies. After each IPOPT solve the
system finds the true worst frequency (exactly, not on a grid); if a constraint is violated
there, that frequency joins the set and the NLP is solved again from the last point. Sharp
resonances, which slip between fixed frequencies, are also tracked as variables of the NLP
held at their peak (local reduction). The NLP of each set size is built once per process and
cached: numeric data are parameters.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol

import casadi as ca
import numpy as np
from scipy.optimize import Bounds, minimize

from tuner.criteria import eval_jw, local_maxima

__all__ = [
    "ExchangeOutcome",
    "NlpSpec",
    "SemiInfinite",
    "exchange",
    "log_gain2",
    "nlp_cache_size",
    "peak_rows",
    "rational_log_gain2",
    "reduced_solve",
    "resonances",
    "solve",
    "stability_margins",
]

IPOPT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    # a trial point where a logarithm goes NaN is IPOPT's to reject (it backtracks); the
    # warning per evaluation would only flood the service's log
    "show_eval_warnings": False,
    "ipopt.tol": 1e-10,
    "ipopt.acceptable_tol": 1e-7,
    "ipopt.max_iter": 300,
    "ipopt.mu_strategy": "adaptive",
    # no relaxation of the constraint bounds: near a multiple pole on the stability limit a
    # violation of 1e-8 moves the poles by its cube root
    "ipopt.bound_relax_factor": 0.0,
    # A cached solver keeps its options, so this is a per-solve safety cap; the request's
    # own deadline stops a solve through the iteration callback (_DeadlineStop).
    "ipopt.max_wall_time": 5.0,
}
# A re-solve starts at the last solve's end, near the optimum of a problem that changed
# little (a frequency added). IPOPT's default start there (the barrier from ~1, the bound
# multipliers at 1) takes big first steps that can leave for another local optimum (the
# loop's PIDs: rounds to and fro between a peak's optimum and one where it has vanished);
# a small barrier with multipliers to match, its later values from the complementarity
# (LOQO's rule), stays near.
RESOLVE_OPTIONS: dict[str, Any] = {
    "ipopt.mu_init": 1e-5,
    "ipopt.bound_mult_init_method": "mu-based",
    "ipopt.mu_oracle": "loqo",
}
MAX_ROUNDS = 30  # exchange rounds before a start is given up


def stability_margins(eta: float) -> tuple[float, ...]:
    """The extra stability degree an NLP holds beyond a requested eta (both in units of 1/the
    system's time unit), tried in turn: the solver's tolerance can leave a pole on the limit
    (a double one by ~sqrt(tol)), so a point that misses the exact check by a hair is solved
    again with the next, larger margin.

    At eta = 0 they keep the poles 1e-5 (or more) off the imaginary axis, and the result
    states it. A requested eta > 0 beyond that is already off the stability edge: the
    margins are then hairs of eta itself, so the result meets eta rather than exceeding it
    by a fixed amount. (A smaller eta is the edge itself and gets what eta = 0 gets.)
    """
    hairs, edge = (1e-9, 1e-6, 1e-3), (1e-5, 1e-4, 1e-3)
    return tuple(max(eta * h, e - eta) for h, e in zip(hairs, edge, strict=True))


TRACK_FRACTION = 0.9  # track resonances whose peak is at least this fraction of the limit
MAX_TRACKED = 2


def log_gain2(poly: list[Any], w: Any) -> Any:
    """log |poly(jw)|^2 (symbolic)."""
    re, im = eval_jw(poly, w)
    return ca.log(re**2 + im**2)


def rational_log_gain2(num: list[Any], den: list[Any]) -> Callable[[Any], Any]:
    """w -> log|num(jw)/den(jw)|^2 (symbolic)."""
    return lambda w: log_gain2(num, w) - log_gain2(den, w)


def peak_rows(
    log_gain: Callable[[Any], Any], log_limit: Any, w_fixed: Any, z_tracked: list[Any]
) -> list[tuple[Any, float, float]]:
    """Constraint rows (expression, lower, upper) for log_gain(w) <= log_limit, log_gain a
    log squared magnitude of the frequency (say :func:`rational_log_gain2`).

    At each fixed frequency, and at each tracked resonance (local reduction): its
    log-frequency z is a variable of the NLP held at a local maximum by the first- and
    second-order conditions, so the constraint follows a sharp peak that a fixed set of
    frequencies would miss.
    """
    rows = []
    for i in range(w_fixed.numel()):
        rows.append((log_gain(w_fixed[i]) - log_limit, -ca.inf, 0.0))
    for z in z_tracked:
        gain = log_gain(ca.exp(z))
        slope = ca.jacobian(gain, z)
        rows += [
            (slope, 0.0, 0.0),
            (ca.jacobian(slope, z), -ca.inf, 0.0),
            (gain - log_limit, -ca.inf, 0.0),
        ]
    return rows


def resonances(num: Any, den: Any, limit: float, band: tuple[float, float]) -> list[float]:
    """The resonances worth tracking: local maxima of |num/den| near or above the limit."""
    peaks = [
        (m, w)
        for w, m in local_maxima(num, den)
        if m >= TRACK_FRACTION * limit and band[0] < w < band[1]
    ]
    return [w for _, w in sorted(peaks, reverse=True)[:MAX_TRACKED]]


@dataclass(frozen=True)
class NlpSpec:
    """A symbolic NLP: minimise f(x, p) subject to lbg <= g(x, p) <= ubg (SX, or MX where
    it calls a function of its own), with IPOPT options beyond IPOPT_OPTIONS."""

    x: Any
    p: Any
    f: Any
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    options: dict[str, Any] = field(default_factory=dict)
    # beyond ``options``, for a re-solve: a solve from the end of a solve of the same
    # problem (the exchange's later rounds), where IPOPT's own barrier start would throw
    # that end away (RESOLVE_OPTIONS; empty: re-solves as any other)
    resolve_options: dict[str, Any] = field(default_factory=dict)


class SemiInfinite(Protocol):
    """What a system provides to be solved by the exchange method.

    The frequency sets are (fixed constraint frequencies, ..., tracked peaks): the last set
    holds starting frequencies of peaks that the NLP follows as variables of its own, after
    the ``n_base`` variables of the problem itself.
    """

    @property
    def n_base(self) -> int:
        """Variables of the problem itself (the tracked peaks come after them)."""

    def key(self, sizes: tuple[int, ...]) -> Hashable:
        """Identifies the NLP structure for these frequency-set sizes (cache key)."""

    def build(self, sizes: tuple[int, ...]) -> NlpSpec:
        """The symbolic NLP for these frequency-set sizes (called once per key)."""

    def params(self, sets: tuple[list[float], ...]) -> np.ndarray:
        """The numeric parameter vector for the given frequency sets."""

    def x_bounds(self, n_tracked: int) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds on the NLP variables, with this many tracked peaks."""

    def initial_sets(self, x0: np.ndarray) -> tuple[list[float], ...]:
        """Frequency sets to start from at x0."""

    def tracked(self, x: np.ndarray) -> list[float]:
        """The peaks worth tracking at x."""

    def refresh(self, x: np.ndarray) -> np.ndarray:
        """The point to solve from at the start of a round: x itself, or x with variables of
        the problem's own re-picked (``n_base`` may change with them)."""

    def worst(self, x: np.ndarray) -> tuple[float | bool | None, ...]:
        """Per fixed set, a frequency where its constraint is violated at x (None: holds),
        or True: a constraint that the problem follows with variables of its own (re-picked
        by ``refresh``) is violated, so solve again without a new frequency."""


@dataclass
class _Compiled:
    spec: NlpSpec
    solver: ca.Function
    resolver: ca.Function | None = None  # with the spec's resolve_options, built when needed

    def for_resolve(self) -> ca.Function:
        if not self.spec.resolve_options:
            return self.solver
        if self.resolver is None:
            self.resolver = _nlpsol(self.spec, self.spec.resolve_options)
        return self.resolver


def _nlpsol(spec: NlpSpec, extra: dict[str, Any]) -> ca.Function:
    nlp = {"x": spec.x, "p": spec.p, "f": spec.f, "g": spec.g}
    options = IPOPT_OPTIONS | {"iteration_callback": _STOP} | spec.options | extra
    return ca.nlpsol("nlp", "ipopt", nlp, options)


class _DeadlineStop(ca.Callback):
    """IPOPT's iteration callback: asks for a stop once the running solve's deadline (a
    ``time.monotonic()`` instant, set by :func:`solve` under the lock) has passed. A cached
    solver keeps its options, so the deadline is read here rather than given as one. Its
    inputs are empty: CasADi then passes it none of the iterate (nothing to convert)."""

    def __init__(self) -> None:
        ca.Callback.__init__(self)
        self.deadline = math.inf
        self.construct("deadline_stop", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity(0, 0)

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: Any, res: Any) -> int:
        # (the buffer protocol: a third of the cost of ``eval``'s conversions, ~16 µs a call)
        memoryview(res[0]).cast("d")[0] = float(time.monotonic() >= self.deadline)
        return 0


_CACHE: dict[Hashable, _Compiled] = {}
# IPOPT's linear solver (MUMPS) is not thread-safe: within a process, solves take turns.
# Parallel solves belong in separate processes.
_LOCK = threading.Lock()
_STOP = _DeadlineStop()
STOPPED = ("Maximum_WallTime_Exceeded", "User_Requested_Stop")  # IPOPT ran out of time


def nlp_cache_size() -> int:
    """How many NLP structures this process has built."""
    return len(_CACHE)


def solve(
    key: Hashable,
    build: Callable[[], NlpSpec],
    x0: np.ndarray,
    p: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    deadline: float = math.inf,
    resolve: bool = False,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Solve the NLP of ``key`` (built by ``build`` the first time) from x0: (x, stats).
    IPOPT stops at its next iteration past ``deadline`` (a ``time.monotonic()`` instant):
    its return status is then one of STOPPED, its x the iterate reached. A ``resolve``
    starts from the end of a solve of the same problem (NlpSpec.resolve_options)."""
    with _LOCK:
        if key not in _CACHE:
            spec = build()
            _CACHE[key] = _Compiled(spec, _nlpsol(spec, {}))
        compiled = _CACHE[key]
        solver = compiled.for_resolve() if resolve else compiled.solver
        lbg, ubg = compiled.spec.lbg, compiled.spec.ubg
        _STOP.deadline = deadline
        try:
            sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        finally:
            _STOP.deadline = math.inf
        return np.asarray(sol["x"], dtype=float).ravel(), dict(solver.stats())


Solve = Callable[
    [Hashable, Callable[[], NlpSpec], np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, bool],
    tuple[np.ndarray, dict[str, Any]],
]
Objective = Callable[[np.ndarray], tuple[float, np.ndarray]]

_CONSTRAINTS: dict[Hashable, tuple[NlpSpec, ca.Function]] = {}
# ftol: SLSQP stops when a step changes f by less; the ITAE's rounding noise, where a slow
# pole nearly cancels (problem 18 of bench.unstable_properties), is 3e-8 of its value, and
# at 1e-12 its solves ran to the iteration limit (at 1e-9 they ended at the same ITAE, in
# a seventh of the iterations)
SLSQP_OPTIONS = {"maxiter": 300, "ftol": 1e-9}
# ... and a solve ends once this many evaluations in a row have not lowered the objective
# by ftol at a point that meets the constraints (to FEASIBLE_ATOL): with the ITAE exact to
# 5e-11 (the error's numerator formed without cancellation), SLSQP sat at problem 18's
# optimum for 238 iterations and 2181 evaluations, its line searches on rounding
STALL_EVALUATIONS, FEASIBLE_ATOL = 100, 1e-8


class _OutOfTimeError(Exception):
    pass


class _StalledError(Exception):
    pass


def _at_last_x(f: Callable[[np.ndarray], Any]) -> Callable[[np.ndarray], Any]:
    """f, kept for its last x: SLSQP asks for a function's value and its derivative apart,
    at the same x."""
    last: list[Any] = []

    def at(x: np.ndarray) -> Any:
        if not last or last[0] != x.tobytes():
            last[:] = [x.tobytes(), f(x)]
        return last[1]

    return at


def reduced_solve(objective: Objective) -> Solve:
    """A :func:`solve` for :func:`exchange` under an objective of the caller's, a function
    of x giving its value and gradient from numbers (the NlpSpec's own f is not used): for
    an objective whose exact expression changes with x, such as an ITAE between sign
    changes that move. The NLP's constraints, with their exact Jacobian, are compiled once
    per key; SLSQP (dense, quasi-Newton: a few variables) solves, and stops at its next
    evaluation past the deadline (the return status is then one of STOPPED)."""

    def solve_reduced(
        key: Hashable,
        build: Callable[[], NlpSpec],
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        deadline: float = math.inf,
        resolve: bool = False,  # (SLSQP keeps nothing from one solve to the next)
    ) -> tuple[np.ndarray, dict[str, Any]]:
        with _LOCK:
            if key not in _CONSTRAINTS:
                spec = _CACHE[key].spec if key in _CACHE else build()  # (IPOPT's, if built)
                rows = ca.Function("g", [spec.x, spec.p], [spec.g, ca.jacobian(spec.g, spec.x)])
                _CONSTRAINTS[key] = (spec, rows)
        spec, rows = _CONSTRAINTS[key]
        lbg, ubg = spec.lbg, spec.ubg
        equal = lbg == ubg
        below, above = np.isfinite(lbg) & ~equal, np.isfinite(ubg) & ~equal

        @_at_last_x
        def constraints(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(g, dg/dx) at x."""
            g, jac = rows(x, p)
            return np.asarray(g, float).ravel(), np.asarray(jac, float)

        def slack(x: np.ndarray) -> np.ndarray:  # every inequality row as >= 0
            g = constraints(x)[0]
            return np.concatenate([g[below] - lbg[below], ubg[above] - g[above]])

        def slack_jacobian(x: np.ndarray) -> np.ndarray:
            jac = constraints(x)[1]
            return np.vstack([jac[below], -jac[above]])

        def feasible(x: np.ndarray) -> bool:
            g = constraints(x)[0]
            return bool(
                np.all(slack(x) >= -FEASIBLE_ATOL)
                and np.all(np.abs(g[equal] - lbg[equal]) <= FEASIBLE_ATOL)
                and np.all((lbx <= x) & (x <= ubx))
            )

        best = [math.inf, np.clip(x0, lbx, ubx)]  # the least objective that met the rows
        since, gradients = [0], [0]  # evaluations since it was lowered by ftol; gradients

        def counted_gradient(x: np.ndarray) -> np.ndarray:  # (one a major iteration)
            gradients[0] += 1
            return np.asarray(timed(x)[1], dtype=float)

        @_at_last_x
        def timed(x: np.ndarray) -> tuple[float, np.ndarray]:
            if time.monotonic() >= deadline:
                raise _OutOfTimeError
            value, gradient = objective(x)
            since[0] += 1
            if value < best[0] and feasible(x):
                lower = best[0] - SLSQP_OPTIONS["ftol"] * abs(best[0])
                if not math.isfinite(best[0]) or value < lower:
                    since[0] = 0
                best[:] = [value, np.array(x, dtype=float)]
            if since[0] >= STALL_EVALUATIONS:
                raise _StalledError
            return value, gradient

        rules = [{"type": "ineq", "fun": slack, "jac": slack_jacobian}]
        if equal.any():
            rules.append(
                {
                    "type": "eq",
                    "fun": lambda x: constraints(x)[0][equal] - lbg[equal],
                    "jac": lambda x: constraints(x)[1][equal],
                }
            )
        try:
            out = minimize(
                lambda x: timed(x)[0],
                np.clip(x0, lbx, ubx),
                jac=counted_gradient,
                method="SLSQP",
                bounds=Bounds(lbx, ubx),
                constraints=rules,
                options=SLSQP_OPTIONS,
            )
        except _OutOfTimeError:  # (the best point that met the rows, or the start)
            return best[1], {"success": False, "return_status": STOPPED[0]}
        except _StalledError:  # (a success only where some point met the rows)
            return best[1], {
                "iter_count": gradients[0],
                "success": math.isfinite(best[0]),
                "return_status": f"no lower objective in {STALL_EVALUATIONS} evaluations",
            }
        except ArithmeticError as e:  # the objective has no value at a trial point
            return np.asarray(x0, dtype=float), {"success": False, "return_status": str(e)}
        status = {"iter_count": int(out.nit), "success": bool(out.success)}
        return np.asarray(out.x, dtype=float), status | {"return_status": str(out.message)}

    return solve_reduced


@dataclass
class ExchangeOutcome:
    """The end of one exchange run from one start."""

    x: np.ndarray
    converged: bool  # IPOPT succeeded and the semi-infinite constraints hold at x
    timed_out: bool
    rounds: int
    iterations: int


def exchange(
    problem: SemiInfinite,
    x0: Sequence[float] | np.ndarray,
    deadline: float,
    solve_nlp: Solve = solve,
) -> ExchangeOutcome:
    """Solve from x0, adding the worst frequency after each solve until the constraints hold
    (each solve by ``solve_nlp``: IPOPT, or a :func:`reduced_solve`).

    ``deadline`` is a ``time.monotonic()`` instant: checked between the solves, and a solve
    still running at it stops at its next iteration (the outcome then timed out). Each
    round after the first is a re-solve from the last one's end (:func:`solve`).
    """
    n = problem.n_base
    lbx, ubx = problem.x_bounds(0)
    x = np.clip(np.asarray(x0, dtype=float), lbx[:n], ubx[:n])
    sets = problem.initial_sets(x)
    iterations = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        if time.monotonic() >= deadline:
            return ExchangeOutcome(x, False, True, rounds - 1, iterations)
        x = problem.refresh(x)
        n = problem.n_base
        sizes = tuple(len(s) for s in sets)
        lbx, ubx = problem.x_bounds(sizes[-1])
        start = np.concatenate([x, np.log(sets[-1])]) if sets[-1] else x
        x_sol, stats = solve_nlp(
            problem.key(sizes),
            partial(problem.build, sizes),
            start,
            problem.params(sets),
            lbx,
            ubx,
            deadline,
            rounds > 1,  # a re-solve
        )
        iterations += int(stats.get("iter_count", 0))
        success = bool(stats.get("success", False))
        timed_out = stats.get("return_status") in STOPPED
        x_new = np.clip(x_sol, lbx, ubx)[:n]
        if not success and sets[-1] and not timed_out:
            # a tracked peak can vanish as the gains move: hold its frequency fixed instead
            sets = ([*sets[0], *sets[-1]], *sets[1:-1], [])
            continue
        if not np.all(np.isfinite(x_new)):
            return ExchangeOutcome(x, False, False, rounds, iterations)
        x = x_new
        additions = problem.worst(x)
        if all(a is None for a in additions):
            return ExchangeOutcome(x, success, timed_out, rounds, iterations)
        if timed_out or not success:  # more frequencies cannot rescue a failed solve
            return ExchangeOutcome(x, False, timed_out, rounds, iterations)
        fixed = tuple(
            s if a is None or a is True else [*s, a]
            for s, a in zip(sets[:-1], additions, strict=True)
        )
        sets = (*fixed, problem.tracked(x))
    return ExchangeOutcome(x, False, False, MAX_ROUNDS, iterations)
