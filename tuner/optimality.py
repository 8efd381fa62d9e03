"""Evidence that returned gains are the optimum, from the verifier's own functions.

A family's verification describes its problem at the gains with functions built on its own
block diagram (never the optimiser's formulas): the objective, the smooth pieces that attain
it (one for a smooth objective; for a largest-of objective, each piece at its frozen
frequency or time), each constraint as smooth pieces (a peak over frequency or time enters as
its value at the frozen peak: by Danskin's theorem its gradient is the peak's), the gain box,
and a test that a point meets every constraint. From these alone:

- first order (KKT): gradients by finite differences in relative coordinates of the gains;
  the objective's gradient must be a non-negative combination of the gradients of the active
  pieces and bounds (non-negative least squares), with a residual below ``KKT_TOL``; the
  multipliers, mapped to objective units per unit of each limit, are reported. Where the
  objective has a kink beside the gains (the gradient at them does not pass), it is sampled
  too ``SAMPLE_RADIUS`` either way along the Lagrangian's gradient, across the kink, and
  again along what the hull of the gradients still misses (``SAMPLE_ROUNDS`` times at
  most): 0 in the convex hull of the gradients plus the constraints' cone is Goldstein's
  first-order condition, optimality to within that distance of the gains;
- a local probe (at most ``PROBE_GAINS`` free gains): points a step ``PROBE_STEP`` along the
  active boundary (brought back onto it by Newton steps) and into the interior; no point that
  meets every constraint may be better than the gains by more than ``PROBE_TOL``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import nnls

from tuner.vocabulary import Check, Optimality

__all__ = ["KKT_TOL", "PROBE_TOL", "Piece", "Problem", "check_optimality"]

Function = Callable[[np.ndarray], float]

# finite-difference step, relative to each gain's size: a double pole split by the step bends
# its cluster's coefficients on the scale of the square root of it (1e-5 was 7 % off there)
STEP = 1e-6
KKT_TOL = 1e-3  # residual of the relative gradients: a first-order gain below 0.1 % per unit
PROBE_GAINS = 3
PROBE_STEP = 1e-3  # relative
PROBE_TOL = 1e-7  # relative improvement that counts as better (far above rounding)
MINIMAX_WEIGHT = 1e3  # the row that makes the weights of a largest-of objective add up to 1
# where the objective has a kink beside the gains, its gradients are sampled this far from
# them (relative): the first-order condition is then Goldstein's, 0 in the convex hull of the
# gradients within that distance
SAMPLE_RADIUS = 1e-4
SAMPLE_ROUNDS = 3  # ... at most this many times, each across what the hull still misses


@dataclass(frozen=True)
class Piece:
    """A smooth function of the gains with its limit: ``value <= limit`` (``upper``) or
    ``value >= limit``. Several pieces may belong to one constraint (``name``): the peaks of
    |Φ| that reach M_d, the poles on the stability-degree line."""

    name: str
    value: Function
    limit: float
    upper: bool
    scale: float  # the natural size of the value: gradients are of value/scale
    gap: float  # |value - limit| up to which the piece counts as active
    # d(normalised)/d(the named constraint's limit) when the piece is not simply value
    # against that limit (a cluster of poles against eta); None: 1/scale
    limit_slope: float | None = None

    def normalised(self, x: np.ndarray) -> float:
        """<= 0 where it holds, in units of ``scale``."""
        v = self.value(x)
        return (v - self.limit) / self.scale if self.upper else (self.limit - v) / self.scale


@dataclass(frozen=True)
class Problem:
    """The problem at the gains ``x`` (ordered as ``names``), in the verifier's functions."""

    names: tuple[str, ...]
    x: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    # the family's natural size of each gain: the relative coordinates are (gain - x)/sizes,
    # so a gain that matters on a small scale of its own (its distance to a stability limit,
    # say) is stepped on that scale
    sizes: np.ndarray
    objective: Function
    pieces: tuple[Function, ...]  # of the objective at x
    constraints: tuple[Piece, ...]
    admissible: Callable[[np.ndarray], bool]  # every constraint (and the box) holds

    def size(self) -> np.ndarray:
        return np.asarray(self.sizes, dtype=float)

    def at(self, u: np.ndarray) -> np.ndarray:
        """The gains at relative coordinates u of the free gains."""
        x = self.x.copy()
        x[self.free] += u * self.size()[self.free]
        return x

    @property
    def free(self) -> np.ndarray:
        return np.flatnonzero(self.upper > self.lower)


def _gradient(problem: Problem, f: Function, f0: float, central: bool = True) -> np.ndarray:
    """df/du over the free gains: central differences (or forward ones), one-sided at a bound
    or where the other side cannot be evaluated."""
    free = problem.free
    out = np.full(len(free), math.nan)

    def moved(k: int, sign: float) -> float:
        u = np.zeros(len(free))
        u[k] = sign * STEP
        x = problem.at(u)
        inside = problem.lower[free[k]] <= x[free[k]] <= problem.upper[free[k]]
        return f(x) if inside else math.nan

    for k in range(len(free)):
        up = moved(k, 1.0)
        down = moved(k, -1.0) if central or not math.isfinite(up) else math.nan
        if math.isfinite(up) and math.isfinite(down):
            out[k] = (up - down) / (2 * STEP)
        elif math.isfinite(up):
            out[k] = (up - f0) / STEP
        elif math.isfinite(down):
            out[k] = (f0 - down) / STEP
    return out


@dataclass(frozen=True)
class _Active:
    """The active constraints at x: names, normalised gradients (rows) and scales."""

    names: list[str]
    rows: np.ndarray
    slopes: list[float]  # d(normalised)/d(limit): multipliers to shadow prices
    functions: list[Function]  # normalised values (for the probe's restoration)


def _active(problem: Problem) -> _Active:
    names: list[str] = []
    rows: list[np.ndarray] = []
    slopes: list[float] = []
    functions: list[Function] = []
    size = problem.size()
    for k, i in enumerate(problem.free):
        for side, bound in (("lower", problem.lower[i]), ("upper", problem.upper[i])):
            if abs(problem.x[i] - bound) <= 1e-7 * size[i]:
                row = np.zeros(len(problem.free))
                row[k] = -1.0 if side == "lower" else 1.0
                names.append(f"{problem.names[i]} {side} bound")
                rows.append(row)
                slopes.append(1.0 / float(size[i]))
                functions.append(
                    functools.partial(_bound_gap, i=int(i), sign=float(row[k]), problem=problem)
                )
    for piece in problem.constraints:
        if abs(piece.value(problem.x) - piece.limit) > piece.gap:
            continue
        c0 = piece.normalised(problem.x)
        names.append(piece.name)
        rows.append(_gradient(problem, piece.normalised, c0))
        slopes.append(1.0 / piece.scale if piece.limit_slope is None else piece.limit_slope)
        functions.append(piece.normalised)
    width = len(problem.free)
    return _Active(names, np.array(rows).reshape(-1, width), slopes, functions)


def _bound_gap(x: np.ndarray, i: int, sign: float, problem: Problem) -> float:
    """How far gain i has moved towards its bound (+) or away from it (-), relative."""
    return sign * float(x[i] - problem.x[i]) / float(problem.size()[i])


def _multipliers(
    objective_rows: np.ndarray, active: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Weights mu >= 0 of the objective's pieces (summing to 1) and multipliers >= 0 of the
    active constraints that make the Lagrangian's gradient smallest, and its norm."""
    n_pieces = len(objective_rows)
    A = np.vstack([objective_rows, active]).T  # columns: the gradients
    A = np.vstack([A, np.r_[np.full(n_pieces, MINIMAX_WEIGHT), np.zeros(len(active))]])
    b = np.r_[np.zeros(A.shape[0] - 1), MINIMAX_WEIGHT]
    weights, _ = nnls(A, b)
    mu, lam = weights[:n_pieces], weights[n_pieces:]
    residual = float(np.linalg.norm(objective_rows.T @ mu + active.T @ lam))
    return mu, lam, residual


def _sampled_gradients(problem: Problem, direction: np.ndarray) -> np.ndarray:
    """The objective's gradients (forward differences: the kink is far from the samples on
    the scale of a step) at the points SAMPLE_RADIUS either way along ``direction`` (the
    Lagrangian's gradient at the gains: where the first-order condition fails, a kink it
    misses lies across that way), brought back into the box (rows)."""
    rows = []
    for sign in (1.0, -1.0):
        x = np.clip(problem.at(sign * SAMPLE_RADIUS * direction), problem.lower, problem.upper)
        f0 = problem.objective(x)
        rows.append(_gradient(replace(problem, x=x), problem.objective, f0, False))
    return np.array(rows)


def _probe(problem: Problem, active: _Active, f0: float) -> tuple[int, float]:
    """(admissible probe points, the largest relative improvement among them)."""
    width = len(problem.free)
    rows = active.rows
    if len(rows):
        _, sv, vt = np.linalg.svd(rows)
        rank = int(np.sum(sv > 1e-9 * max(sv.max(), 1e-300)))
        tangent = list(vt[rank:])
        pinv = np.linalg.pinv(rows)
        inward = [-pinv[:, j] for j in range(len(rows))]
    else:
        tangent, pinv, inward = list(np.eye(width)), np.zeros((width, 0)), []
    targets = np.array([f(problem.x) for f in active.functions])
    # along the boundary (both ways), and off each active constraint alone
    directions = [(s * t, -1) for t in tangent for s in (1.0, -1.0)]
    directions += [(d, j) for j, d in enumerate(inward)]
    count, best = 0, -math.inf
    for d, leaves in directions:
        norm = float(np.linalg.norm(d))
        if norm == 0 or not np.all(np.isfinite(d)):
            continue
        u = PROBE_STEP * d / norm
        for _ in range(3):  # Newton steps back onto the constraints that stay active
            if not len(rows):
                break
            miss = np.array([f(problem.at(u)) for f in active.functions]) - targets
            if leaves >= 0:
                miss[leaves] = 0.0
            if not np.all(np.isfinite(miss)):
                break
            u = u - pinv @ miss
        x = problem.at(u)
        if not (np.all(x >= problem.lower) and np.all(x <= problem.upper)):
            continue
        if not problem.admissible(x):
            continue
        f = problem.objective(x)
        if math.isfinite(f):
            count += 1
            best = max(best, (f0 - f) / abs(f0))
    return count, best


def check_optimality(problem: Problem, limits: Sequence[str] = ()) -> tuple[Check, Optimality]:
    """The optimality check of ``problem`` at its gains, and its full report.

    ``limits`` names the constraints whose multipliers are reported even when inactive (0).
    """
    f0 = problem.objective(problem.x)
    if len(problem.free) == 0 or not math.isfinite(f0) or f0 == 0:
        report = Optimality(
            passed=len(problem.free) == 0,
            kkt_residual=None,
            tolerance=KKT_TOL,
            active=[],
            multipliers={name: 0.0 for name in limits},
            probe_points=0,
            probe_improvement=None,
            probe_tolerance=PROBE_TOL,
            detail="no free gain" if len(problem.free) == 0 else "the objective is not finite",
        )
        return _as_check(report), report
    scale = abs(f0)
    pieces = np.array(
        [_gradient(problem, p, p(problem.x)) / scale for p in problem.pieces]
    ).reshape(-1, len(problem.free))
    active = _active(problem)
    if not np.all(np.isfinite(pieces)) or not np.all(np.isfinite(active.rows)):
        report = Optimality(
            passed=False,
            kkt_residual=None,
            tolerance=KKT_TOL,
            active=active.names,
            multipliers={},
            probe_points=0,
            probe_improvement=None,
            probe_tolerance=PROBE_TOL,
            detail="a gradient could not be evaluated on either side of the gains",
        )
        return _as_check(report), report
    mu, lam, residual = _multipliers(pieces, active.rows)
    hull, rounds = pieces, 0
    while residual > KKT_TOL and rounds < SAMPLE_ROUNDS:
        # a kink the gradients miss lies across the Lagrangian's gradient: sample there
        rounds += 1
        lagrangian = hull.T @ mu + active.rows.T @ lam
        near = _sampled_gradients(problem, lagrangian / np.linalg.norm(lagrangian)) / scale
        if not np.all(np.isfinite(near)):
            break
        hull = np.vstack([hull, near])
        mu, lam, residual = _multipliers(hull, active.rows)
    sampled = rounds > 0
    multipliers = {name: 0.0 for name in limits}
    for name, value, slope in zip(active.names, lam, active.slopes, strict=True):
        multipliers[name] = multipliers.get(name, 0.0) + float(value) * scale * abs(slope)
    first_order = residual <= KKT_TOL
    probe_points, improvement = 0, None
    probed = len(problem.free) <= PROBE_GAINS
    if probed:
        probe_points, best = _probe(problem, active, f0)
        improvement = best if probe_points else None
    probe_ok = improvement is None or improvement <= PROBE_TOL
    said = [f"KKT residual {residual:.2e} (≤ {KKT_TOL:g})"]
    if sampled:
        said.append(
            f"Goldstein's: the objective's gradients sampled {SAMPLE_RADIUS:g} either way "
            f"along the Lagrangian's gradient, {rounds} times (a kink of it within that "
            "distance)"
        )
    if active.names:
        said.append(f"active: {', '.join(dict.fromkeys(active.names))}")
    if probed:
        said.append(
            f"{probe_points} admissible probe points"
            + ("" if improvement is None else f", best relative improvement {improvement:.2e}")
            + f" (≤ {PROBE_TOL:g})"
        )
    report = Optimality(
        passed=first_order and probe_ok,
        kkt_residual=residual,
        tolerance=KKT_TOL,
        active=list(dict.fromkeys(active.names)),
        multipliers=multipliers,
        probe_points=probe_points,
        probe_improvement=improvement,
        probe_tolerance=PROBE_TOL,
        detail="; ".join(said),
    )
    return _as_check(report), report


def _as_check(report: Optimality) -> Check:
    return Check(
        name="optimality",
        passed=report.passed,
        measured=report.kkt_residual,
        tolerance=report.tolerance,
        detail="first-order conditions and a local probe on the verifier's own functions: "
        + report.detail,
    )
