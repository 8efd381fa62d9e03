"""The reduced solve (SLSQP under a numeric objective, the NLP's constraints compiled by
CasADi) against a problem solved by hand."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from tuner import solver
from tuner.solver import STOPPED, NlpSpec, reduced_solve


def _spec() -> NlpSpec:
    """x0 + x1 <= p and x0 - x1 = 1 (f is the caller's: not in the spec)."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    g = ca.vertcat(x[0] + x[1] - p, x[0] - x[1])
    return NlpSpec(x, p, ca.DM(0.0), g, np.array([-np.inf, 1.0]), np.array([0.0, 1.0]))


def _objective(x: np.ndarray) -> tuple[float, np.ndarray]:
    """(x0 - 3)^2 + (x1 - 1)^2."""
    return float((x[0] - 3) ** 2 + (x[1] - 1) ** 2), np.array([2 * (x[0] - 3), 2 * (x[1] - 1)])


def test_the_constrained_minimum_of_a_numeric_objective() -> None:
    # on x0 = x1 + 1 the minimum is at x1 = 1.5, where x0 + x1 = 4 > 2: both rows hold as
    # equalities, at x0 + x1 = 2, x0 - x1 = 1
    solve = reduced_solve(_objective)
    lbx, ubx = np.full(2, -np.inf), np.full(2, np.inf)
    x, stats = solve("test-reduced", _spec, np.zeros(2), np.array([2.0]), lbx, ubx, np.inf, False)
    assert stats["success"], stats
    assert_allclose(x, [1.5, 0.5], atol=1e-8)
    # a bound takes the place of the inequality: x0 <= 1 puts the point at (1, 0)
    x, stats = solve("test-reduced", _spec, np.zeros(2), np.array([5.0]), lbx, [1.0, np.inf])
    assert stats["success"], stats
    assert_allclose(x, [1.0, 0.0], atol=1e-8)


def test_a_solve_past_its_deadline_stops_where_it_started() -> None:
    solve = reduced_solve(_objective)
    start = np.array([0.25, -0.75])
    lbx, ubx = np.full(2, -np.inf), np.full(2, np.inf)
    x, stats = solve("test-reduced", _spec, start, np.array([2.0]), lbx, ubx, time.monotonic())
    assert stats["return_status"] in STOPPED and not stats["success"]
    assert_allclose(x, start)


def test_a_stalled_solve_ends_at_its_least_value_on_the_rows(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a solve ends once STALL_EVALUATIONS evaluations in a row have not lowered the
    # objective (SLSQP's line searches had sat on the ITAE's rounding for hundreds of
    # iterations). Every value after the first is raised by 100 here: with one evaluation
    # allowed, the solve ends at its second, at the best point that met the rows, the start
    # (1, 0) on both of them, not where SLSQP was; from an infeasible start it ends there
    # too, and says that it did not succeed
    monkeypatch.setattr(solver, "STALL_EVALUATIONS", 1)
    evaluated: list[np.ndarray] = []

    def counted(x: np.ndarray) -> tuple[float, np.ndarray]:
        evaluated.append(np.array(x))
        value, gradient = _objective(x)
        return value + 100 * (len(evaluated) > 1), gradient

    solve = reduced_solve(counted)
    lbx, ubx = np.full(2, -np.inf), np.full(2, np.inf)
    start = np.array([1.0, 0.0])
    x, stats = solve("test-reduced", _spec, start, np.array([2.0]), lbx, ubx, np.inf)
    assert stats["success"] and "no lower objective" in stats["return_status"], stats
    assert len(evaluated) == 2
    assert_allclose(x, start)
    evaluated.clear()
    x, stats = solve("test-reduced", _spec, np.zeros(2), np.array([2.0]), lbx, ubx, np.inf)
    assert not stats["success"] and "no lower objective" in stats["return_status"], stats
    assert_allclose(x, np.zeros(2))
