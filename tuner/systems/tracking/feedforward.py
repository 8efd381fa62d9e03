"""The optimised feed-forward filter of the digital tracking system (beyond seed 003).

For a given K the loop is linear in its input v = r + c1*(1 - z^-1) r + c2*(1 - z^-1)^2 r,
so the tracking error is e0 - c1*y1 - c2*y2 (y1, y2 the responses to the differenced
reference), the step response is s0 + c1*s1 + c2*s2, and Phi^k = (1 + c1*d + c2*d^2)*Phi on
the unit circle (d = 1 - e^{-j theta}). Minimising the ISE (a quadratic) or the largest error
(an epigraph) under a step-overshoot limit (linear rows) and M <= M_d (convex quadratic rows)
is a convex problem in (c1, c2), solved exactly by an interior-point method (`convex`) on the
rows an exchange has chosen: the rows that bind join, the rest are checked after each solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from tuner.systems.tracking import convex
from tuner.systems.tracking import plant as tr

__all__ = ["FilterProblem", "build_problem", "optimal_filter"]

ADD_PER_ROUND = 4
ROUNDS = 40
VIOLATION_TOL = 1e-9
NEAR = 1e-2  # a row within 1 % of its limit is carried to the next K
KINDS = ("step", "peak", "circle")
# |scaled c1|, |scaled c2| <= BOX: the few rows of an early round may leave a largest error's
# optimum unbounded; the unit circle's rows bound c far inside it (the article's filters are
# (1, 0) and (1, (tau + T + q1 - r1)/T) in these units)
BOX = 1e6
PROXIMAL = 1e-6  # the weight of |c - c_start|^2/2 in a first round that stalls


@dataclass(frozen=True)
class FilterProblem:
    """The data of the convex problem at one K, with (c1, c2) scaled by (1/(K*T), 1/(K*T))
    so that the article's filters are (1, 0) and (1, (tau + T + q1 - r1)/T), for the
    reference that moves by 1 in a period (a step of 1, a ramp of 1/T, a parabola of
    1/T^2): the loop is linear, so the optimal filter does not depend on the reference's
    size, and the solver's tolerances are then relative to it."""

    measure: Literal["ise", "max"]
    size: float  # the reference's size in those units: the errors below are per unit of it
    weights: np.ndarray  # trapezoidal weights of the fine grid
    e0: np.ndarray  # the error without the filter
    y: np.ndarray  # 2 x n: the responses to the scaled differences of the reference
    step: np.ndarray | None  # 3 x n: s0, s1, s2 (None: no overshoot limit)
    step_limit: float
    d: np.ndarray  # 2 x m complex: the scaled d and d^2 on the unit circle
    phi2: np.ndarray  # |Phi|^2 there
    M_d: float
    scale: tuple[float, float]
    plant: tr.Plant
    K: float

    def with_circle_point(self, theta: float) -> FilterProblem:
        """The problem with one more M row, at the unit-circle angle theta."""
        W = self.K * tr.open_loop(self.plant, np.array([theta]))
        d = 1.0 - np.exp(-1j * theta)
        column = np.array([[self.scale[0] * d], [self.scale[1] * d**2]])
        return replace(
            self,
            d=np.hstack([self.d, column]),
            phi2=np.append(self.phi2, np.abs(W / (1.0 + W)) ** 2),
        )


def build_problem(
    plant: tr.Plant,
    K: float,
    kind: str,
    size: float,
    horizon: float,
    measure: Literal["ise", "max"],
    M_d: float,
    overshoot_max: float | None,
) -> FilterProblem:
    # K*T is dimensionless (as are c1, c2): a scale of 1/(K*T^2) would carry a time unit
    # into the solver's variables, and its tolerances would then depend on T
    scale = (1.0 / (K * plant.T), 1.0 / (K * plant.T))
    unit = plant.T ** -{"step": 0, "ramp": 1, "parabola": 2}[kind]
    t, r, r_k, d1, d2 = tr.reference_samples(plant, kind, unit, horizon)  # every K's
    inputs = [r_k, scale[0] * d1, scale[1] * d2]
    if overshoot_max is not None:
        inputs.append(np.ones_like(r_k))  # the step
    outputs = tr.loop_output(plant, K, np.stack(inputs))
    y0, y = outputs[0], outputs[1:3]
    step = None
    if overshoot_max is not None:
        # the loop is time-invariant from rest: the responses to the step's differences (an
        # impulse and a doublet) are its own response differenced over the periods
        step = np.empty((3, len(t)))
        s0 = step[0].reshape(-1, tr.SUBSTEPS)
        s0[:] = outputs[3].reshape(-1, tr.SUBSTEPS)
        s1, s2 = step[1].reshape(s0.shape), step[2].reshape(s0.shape)
        s1[:] = np.diff(s0, axis=0, prepend=0.0)
        s2[:] = scale[1] * np.diff(s1, axis=0, prepend=0.0)
        s1 *= scale[0]
    theta, W1 = tr.open_loop_on_circle(plant)
    W = K * W1
    d = 1.0 - np.exp(-1j * theta)
    return FilterProblem(
        measure=measure,
        size=abs(size) / unit,
        weights=_weights(t),
        e0=r - y0,
        y=y,
        step=step,
        step_limit=1.0 + (overshoot_max or 0.0) / 100.0,
        d=np.vstack([scale[0] * d, scale[1] * d**2]),
        phi2=np.abs(W / (1.0 + W)) ** 2,
        M_d=M_d,
        scale=scale,
        plant=plant,
        K=K,
    )


def _weights(t: np.ndarray) -> np.ndarray:
    """The trapezoidal weights of the uniform grid t."""
    weights = np.full(len(t), t[1] - t[0])
    weights[[0, -1]] *= 0.5
    return weights


def _row_data(problem: FilterProblem) -> dict[str, np.ndarray]:
    """Every row of each kind as the solver's data, a column per row (3 or 5 entries each:
    the rounds' violations then run over contiguous arrays of hundreds of thousands of time
    points): the same in every round."""
    out = {}
    if problem.step is not None:
        s = problem.step
        out["step"] = np.stack([s[1], s[2], problem.step_limit - s[0]])
    if problem.measure == "max":
        out["peak"] = np.vstack([problem.y, problem.e0])
    out["circle"] = _circle_rows(problem)
    return out


def _circle_rows(problem: FilterProblem) -> np.ndarray:
    d = problem.d
    return np.stack([d[0].real, d[0].imag, d[1].real, d[1].imag, problem.phi2])


def _worst(v: np.ndarray, tol: float) -> list[int]:
    """The rows of the ADD_PER_ROUND largest violations beyond tol, each the largest of its
    own local peak of v (not its neighbours on the same peak)."""
    padded = np.r_[-np.inf, v, -np.inf]
    peaks = np.flatnonzero((v > tol) & (v >= padded[:-2]) & (v >= padded[2:]))
    if peaks.size > ADD_PER_ROUND:
        peaks = peaks[np.argpartition(v[peaks], -ADD_PER_ROUND)[-ADD_PER_ROUND:]]
    return [int(i) for i in peaks[np.argsort(v[peaks])[::-1]]]


def _violations(
    problem: FilterProblem, data: dict[str, np.ndarray], c: np.ndarray, t: float
) -> dict[str, np.ndarray]:
    """Each row's violation at (c, t)."""
    out = {}
    if "step" in data:
        step = data["step"]
        out["step"] = c[0] * step[0] + c[1] * step[1] - step[2]
    if "peak" in data:
        peak = data["peak"]
        out["peak"] = np.abs(peak[2] - (c[0] * peak[0] + c[1] * peak[1])) - t
    d = problem.d
    gain = np.abs(1.0 + c[0] * d[0] + c[1] * d[1]) ** 2 * problem.phi2
    out["circle"] = gain - problem.M_d**2
    return out


def _on_rows(
    problem: FilterProblem,
    data: dict[str, np.ndarray],
    chosen: dict[str, list[int]],
    quad: np.ndarray,
    epigraph: bool,
    start_c: np.ndarray,
    first: bool,
) -> np.ndarray | None:
    """The optimum on the chosen rows — (scaled c1, c2), and t for the largest error — or
    None when no filter meets them (proved: their least common violation is positive).
    ``first``: the exchange's first round, from (scaled) ``start_c``."""
    n = 3 if epigraph else 2
    if epigraph:
        P, q = np.zeros((3, 3)), np.array([0.0, 0.0, 1.0])
    else:  # the ISE per unit of the unfiltered one's
        P = 2.0 / quad[5] * np.array([[quad[0], quad[1]], [quad[1], quad[2]]])
        q = -2.0 / quad[5] * quad[3:5]
    box = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    step = data["step"][:, chosen["step"]].T if chosen["step"] else np.zeros((0, 3))
    peak = data["peak"][:, chosen["peak"]].T if chosen["peak"] else np.zeros((0, 3))
    ones = np.ones((len(peak), 1))
    G = np.vstack(  # the box, the steps' a.c <= b and |e0 - y.c| <= t
        [_padded(box, n), _padded(step[:, :2], n)]
        + ([np.c_[-peak[:, :2], -ones], np.c_[peak[:, :2], -ones]] if epigraph else [])
    )
    h = np.r_[np.full(4, BOX), step[:, 2], -peak[:, 2], peak[:, 2]]
    circle = data["circle"][:, chosen["circle"]].T
    A = np.stack([circle[:, [0, 2]], circle[:, [1, 3]]], axis=1)  # (re, im) x (c1, c2)
    ellipses = (A, circle[:, 4], problem.M_d**2)
    x = convex.solve(P, q, G, h, *ellipses)
    if x is not None:
        return x
    # the least common violation tau of the step and circle rows (the largest error's rows
    # hold for some t whatever c): tau > 0 proves them inconsistent
    least = convex.solve(
        np.zeros((3, 3)),
        np.array([0.0, 0.0, 1.0]),
        np.vstack([_padded(box, 3), np.c_[step[:, :2], -np.ones(len(step))], [0.0, 0.0, -1.0]]),
        np.r_[np.full(4, BOX), step[:, 2], 1.0],  # tau >= -1: bounded below
        *ellipses,
        L=np.tile([0.0, 0.0, -1.0], (len(circle), 1)),
    )
    if least is None or least[2] > VIOLATION_TOL:
        return None
    # feasible: the full steps cycled (where the ellipse rows curve), so backtrack, from the
    # origin and from that feasible point
    c = least[:2]
    feasible = np.r_[c, np.max(np.abs(peak[:, 2] - peak[:, :2] @ c), initial=0.0)][:n]
    for x0 in (None, feasible):
        x = convex.solve(P, q, G, h, *ellipses, x0=x0, backtrack=True)
        if x is not None:
            return x
    if not first:
        return None
    # a first round's largest error may bind at a single row, optimal along a whole line of
    # c (to the box), where the method stalls: any point of it starts the exchange, so a
    # proximal term picks the one nearest the start
    return convex.solve(
        P + PROXIMAL * np.diag([1.0, 1.0, 0.0][:n]), q - PROXIMAL * start_c[:n], G, h, *ellipses
    )


def _padded(a: np.ndarray, n: int) -> np.ndarray:
    """The columns of a, then zeros up to n."""
    return np.hstack([a, np.zeros((len(a), n - a.shape[1]))])


@dataclass(frozen=True)
class Warm:
    """Where a neighbouring K's exchange ended: its scaled (c1, c2) and the rows it chose
    (indices into the time grid and the unit-circle grid, the same at every K)."""

    c: tuple[float, float] = (1.0, 0.0)
    rows: tuple[tuple[str, tuple[int, ...]], ...] = ()


@dataclass(frozen=True)
class Filter:
    c: tuple[float, float] | None  # None when the rows cannot all hold
    value: float  # the ISE over the horizon or the largest |error| (inf without c)
    M: float  # the oscillation index at (K, c), checked at its true peak
    warm: Warm


def optimal_filter(problem: FilterProblem, warm: Warm = Warm()) -> Filter:
    """The optimal (c1, c2) and the objective value, by an exchange from ``warm``: its rows
    (a neighbouring K's binding rows) and the worst violators at its c join from the start,
    so that a search over K mostly needs a single solve at each."""
    c = np.array(warm.c, dtype=float)
    Hy = problem.y * problem.weights
    quad = np.array(
        [
            Hy[0] @ problem.y[0],
            Hy[0] @ problem.y[1],
            Hy[1] @ problem.y[1],
            Hy[0] @ problem.e0,
            Hy[1] @ problem.e0,
            max(float(problem.weights @ problem.e0**2), 1e-300),
        ]
    )
    # the peak rows per unit of the start's largest error: t is then ~1 whatever the
    # reference's size and the loop's gain, and the solver's tolerances relative to it
    t0 = max(float(np.max(np.abs(problem.e0 - problem.y.T @ c))), 1e-300)
    t = 1.0
    data = _row_data(problem)
    if "peak" in data:
        data["peak"] = data["peak"] / t0
    base = problem.phi2.size  # the circle rows beyond it are this K's own peaks
    carried = dict(warm.rows)
    chosen = {kind: list(carried.get(kind, ())) if kind in data else [] for kind in KINDS}
    solved = False
    M = math.inf
    for _ in range(ROUNDS):
        violations = _violations(problem, data, c, t)
        # a cutting-plane exchange: rows only join (the problem is convex, so it settles)
        added = 0
        for kind, v in violations.items():
            tol = VIOLATION_TOL * (1.0 + float(np.abs(v).max()))
            if kind == "peak" and not solved:  # t is the largest error: its peaks bind
                tol = -NEAR * t
            worst = _worst(v, tol)
            new = [i for i in worst if i not in chosen[kind]]
            chosen[kind] += new
            added += len(new)
        if not added and solved:
            # the grid holds; the M rows must hold at the true peak too, not only on it
            filt = (float(c[0] * problem.scale[0]), float(c[1] * problem.scale[1]))
            M, w_M = tr.oscillation_index(problem.plant, problem.K, filt)
            if M <= problem.M_d * (1 + VIOLATION_TOL):
                break
            problem = problem.with_circle_point(w_M * problem.plant.T)
            data["circle"] = _circle_rows(problem)
            chosen["circle"].append(problem.phi2.size - 1)
        x = _on_rows(
            problem, data, chosen, quad, problem.measure == "max", np.r_[c, 0.0], not solved
        )
        if x is None:
            return Filter(None, math.inf, math.inf, warm)  # no filter meets these rows
        c, t = x[:2], float(x[2]) if len(x) > 2 else t
        solved = True
    else:
        return Filter(None, math.inf, math.inf, warm)  # the exchange did not settle
    error = problem.e0 - problem.y.T @ c
    value = (
        float(problem.weights @ error**2) * problem.size**2
        if problem.measure == "ise"
        else float(np.max(np.abs(error))) * problem.size
    )
    # the rows that (nearly) bind here, for the next K; the circle's own peaks are this K's
    final = _violations(problem, data, c, t)
    scale = {"step": problem.step_limit, "peak": t, "circle": problem.M_d**2}
    binding = tuple(
        (
            kind,
            tuple(
                i
                for i in rows
                if i < len(final[kind])
                and final[kind][i] > -NEAR * scale[kind]
                and (kind != "circle" or i < base)
            ),
        )
        for kind, rows in chosen.items()
        if kind in final
    )
    filt = (float(c[0] * problem.scale[0]), float(c[1] * problem.scale[1]))
    return Filter(filt, value, M, Warm((float(c[0]), float(c[1])), binding))
