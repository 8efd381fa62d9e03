"""The optimised feed-forward filter of the digital tracking system (beyond seed 003).

For a given K the loop is linear in its input v = r + c1*(1 - z^-1) r + c2*(1 - z^-1)^2 r,
so the tracking error is e0 - c1*y1 - c2*y2 (y1, y2 the responses to the differenced
reference), the step response is s0 + c1*s1 + c2*s2, and Phi^k = (1 + c1*d + c2*d^2)*Phi on
the unit circle (d = 1 - e^{-j theta}). Minimising the ISE (a quadratic) or the largest error
(an epigraph) under a step-overshoot limit (linear rows) and M <= M_d (convex quadratic rows)
is a convex problem in (c1, c2): IPOPT solves it exactly, with an exchange of the rows — a
fixed number of slots holds the rows that bind, the rest are checked after each solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import partial
from typing import Literal

import casadi as ca
import numpy as np

from tuner.solver import NlpSpec, solve
from tuner.systems.tracking import plant as tr

__all__ = ["FilterProblem", "build_problem", "optimal_filter"]

SLOTS = 16  # least rows of each kind in the NLP (more when more bind)
ADD_PER_ROUND = 4
ROUNDS = 40
VIOLATION_TOL = 1e-9
NEAR_OPTIMAL = ("Solved_To_Acceptable_Level", "Search_Direction_Becomes_Too_Small")
NEAR = 1e-2  # a row within 1 % of its limit is carried to the next K


@dataclass(frozen=True)
class FilterProblem:
    """The data of the convex problem at one K, with (c1, c2) scaled by (1/(K*T), 1/(K*T))
    so that the article's filters are (1, 0) and (1, (tau + T + q1 - r1)/T), for the
    reference that moves by 1 in a period (a step of 1, a ramp of 1/T, a parabola of
    1/T^2): the loop is linear, so the optimal filter does not depend on the reference's
    size, and the NLP's tolerances are then relative to it."""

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
    # into the NLP's variable, and its tolerances would then depend on T
    scale = (1.0 / (K * plant.T), 1.0 / (K * plant.T))
    t_k, t = tr.sample_times(plant, horizon)

    def responses(r_k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d1, d2 = tr.differences(r_k)
        return (
            tr.loop_output(plant, K, r_k),
            tr.loop_output(plant, K, scale[0] * d1),
            tr.loop_output(plant, K, scale[1] * d2),
        )

    unit = plant.T ** -{"step": 0, "ramp": 1, "parabola": 2}[kind]
    y0, y1, y2 = responses(tr.reference(kind, unit, t_k))
    step = None
    if overshoot_max is not None:
        step = np.vstack(responses(np.ones_like(t_k)))
    weights = np.full(len(t), t[1] - t[0])
    weights[[0, -1]] *= 0.5
    theta, W1 = tr.open_loop_on_circle(plant)
    W = K * W1
    d = 1.0 - np.exp(-1j * theta)
    return FilterProblem(
        measure=measure,
        size=abs(size) / unit,
        weights=weights,
        e0=tr.reference(kind, unit, t) - y0,
        y=np.vstack([y1, y2]),
        step=step,
        step_limit=1.0 + (overshoot_max or 0.0) / 100.0,
        d=np.vstack([scale[0] * d, scale[1] * d**2]),
        phi2=np.abs(W / (1.0 + W)) ** 2,
        M_d=M_d,
        scale=scale,
        plant=plant,
        K=K,
    )


def _build(measure: str, slots: int) -> NlpSpec:
    x = ca.SX.sym("x", 3)  # scaled c1, c2 and the epigraph variable of "max"
    c = x[:2]
    quad = ca.SX.sym("quad", 6)  # H11, H12, H22, g1, g2, constant
    step = ca.SX.sym("step", slots, 3)  # a . c <= b
    peak = ca.SX.sym("peak", slots, 3)  # |b - a . c| <= t
    circle = ca.SX.sym("circle", slots, 5)  # phi2 |1 + c1 d + c2 d^2|^2 <= M_d^2 (d: re, im)
    m_d2 = ca.SX.sym("m_d2")
    if measure == "ise":
        f = (
            quad[0] * c[0] ** 2
            + 2 * quad[1] * c[0] * c[1]
            + quad[2] * c[1] ** 2
            - 2 * (quad[3] * c[0] + quad[4] * c[1])
            + quad[5]
        ) / quad[5]
    else:
        f = x[2]
    rows = []
    for i in range(slots):
        rows.append((step[i, 0] * c[0] + step[i, 1] * c[1] - step[i, 2], -ca.inf, 0.0))
        residual = peak[i, 2] - peak[i, 0] * c[0] - peak[i, 1] * c[1]
        rows += [(residual - x[2], -ca.inf, 0.0), (-residual - x[2], -ca.inf, 0.0)]
        re = 1.0 + c[0] * circle[i, 0] + c[1] * circle[i, 2]
        im = c[0] * circle[i, 1] + c[1] * circle[i, 3]
        rows.append((circle[i, 4] * (re**2 + im**2) - m_d2, -ca.inf, 0.0))
    g, lbg, ubg = zip(*rows, strict=True)
    p = ca.vertcat(quad, ca.vec(step), ca.vec(peak), ca.vec(circle), m_d2)
    return NlpSpec(x, p, f, ca.vertcat(*g), np.array(lbg), np.array(ubg))


def _row_data(problem: FilterProblem) -> dict[str, np.ndarray]:
    """Every row of each kind as NLP data (width 3 or 5): the same in every round."""
    out = {}
    if problem.step is not None:
        s = problem.step
        out["step"] = np.column_stack([s[1], s[2], problem.step_limit - s[0]])
    if problem.measure == "max":
        out["peak"] = np.column_stack([problem.y[0], problem.y[1], problem.e0])
    d = problem.d
    out["circle"] = np.column_stack([d[0].real, d[0].imag, d[1].real, d[1].imag, problem.phi2])
    return out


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
        out["step"] = data["step"][:, :2] @ c - data["step"][:, 2]
    if "peak" in data:
        out["peak"] = np.abs(data["peak"][:, 2] - data["peak"][:, :2] @ c) - t
    d = problem.d
    gain = np.abs(1.0 + c[0] * d[0] + c[1] * d[1]) ** 2 * problem.phi2
    out["circle"] = gain - problem.M_d**2
    return out


# rows that bind nothing: 0·c <= 1, |0 - 0·c| <= t, 0·|1 + ...|^2 <= M_d^2
FILLERS = {"step": [0.0, 0.0, 1.0], "peak": [0.0, 0.0, 0.0], "circle": [0.0, 0.0, 0.0, 0.0, 0.0]}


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
    # reference's size and the loop's gain, and IPOPT's tolerances relative to it
    t0 = max(float(np.max(np.abs(problem.e0 - problem.y.T @ c))), 1e-300)
    t = 1.0
    data = _row_data(problem)
    if "peak" in data:
        data["peak"] = data["peak"] / t0
    base = problem.phi2.size  # the circle rows beyond it are this K's own peaks
    carried = dict(warm.rows)
    chosen = {kind: list(carried.get(kind, ())) if kind in data else [] for kind in FILLERS}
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
            data["circle"] = _row_data(problem)["circle"]
            chosen["circle"].append(problem.phi2.size - 1)
        slots = max(SLOTS, 2 ** math.ceil(math.log2(max(len(v) for v in chosen.values()) or 1)))
        blocks = []
        for kind, filler in FILLERS.items():
            picked = np.tile(filler, (slots, 1))
            if chosen[kind]:
                picked[: len(chosen[kind])] = data[kind][chosen[kind]]
            blocks.append(np.ravel(picked, order="F"))
        p = np.concatenate([quad, *blocks, [problem.M_d**2]])
        x, stats = solve(
            ("feedforward", problem.measure, slots),
            partial(_build, problem.measure, slots),
            np.r_[c, t],
            p,
            np.full(3, -ca.inf),
            np.full(3, ca.inf),
        )
        if not stats.get("success", False):
            # at a tiny step IPOPT may stop short of its tolerance on a convex problem:
            # the point stands if it keeps every row it was given
            held = stats.get("return_status") in NEAR_OPTIMAL and all(
                np.all(v[chosen[kind]] <= VIOLATION_TOL * (1.0 + np.abs(v).max()))
                for kind, v in _violations(problem, data, x[:2], float(x[2])).items()
                if chosen[kind]
            )
            if not held:
                return Filter(None, math.inf, math.inf, warm)
        c, t = x[:2], float(x[2])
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
