"""The optimised feed-forward's convex solver against scipy's SLSQP on random problems of its
form (a quadratic or linear objective, linear rows and ellipse rows), and its least-violation
form on rows that cannot all hold."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from tuner.systems.tracking import convex


def random_problem(rng: np.random.Generator, epigraph: bool) -> tuple[np.ndarray, ...]:
    """(P, q, G, h, A, phi2, M2, x_feasible): rows that hold, with room, at x_feasible."""
    n = 3 if epigraph else 2
    x_feasible = rng.normal(size=n)
    if epigraph:  # minimise t subject to |b_i - a_i.c| <= t
        P, q = np.zeros((3, 3)), np.array([0.0, 0.0, 1.0])
        a, b = rng.normal(size=(6, 2)), rng.normal(size=6)
        ones = -np.ones((6, 1))
        G, h = np.r_[np.c_[-a, ones], np.c_[a, ones]], np.r_[-b, b]
        x_feasible[2] = np.max(np.abs(b - a @ x_feasible[:2])) + 1.0
    else:
        B = rng.normal(size=(2, 2))
        P, q = B @ B.T + 0.1 * np.eye(2), rng.normal(size=2) * 5
        G = rng.normal(size=(4, 2))
        h = G @ x_feasible + rng.uniform(0.0, 0.5, 4)
    A = rng.normal(size=(3, 2, 2))
    phi2 = rng.uniform(0.5, 2.0, 3)
    u = A @ x_feasible[:2] + np.array([1.0, 0.0])
    M2 = float(np.max(phi2 * np.sum(u**2, axis=1))) + rng.uniform(0.1, 1.0)
    return P, q, G, h, A, phi2, M2, x_feasible


def rows(x: np.ndarray, G: np.ndarray, h: np.ndarray, A: np.ndarray, phi2: np.ndarray, M2: float):
    u = A @ x[:2] + np.array([1.0, 0.0])
    return np.r_[G @ x - h, phi2 * np.sum(u**2, axis=1) - M2]


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("epigraph", [False, True])
def test_the_interior_point_method_is_at_least_as_good_as_slsqp(epigraph: bool, seed: int) -> None:
    P, q, G, h, A, phi2, M2, x_feasible = random_problem(np.random.default_rng(seed), epigraph)

    def f(x: np.ndarray) -> float:
        return float(0.5 * x @ P @ x + q @ x)

    x = convex.solve(P, q, G, h, A, phi2, M2)
    assert x is not None
    assert np.max(rows(x, G, h, A, phi2, M2)) <= 1e-9
    reference = minimize(
        f,
        x_feasible,
        jac=lambda x: P @ x + q,
        constraints=[{"type": "ineq", "fun": lambda x: -rows(x, G, h, A, phi2, M2)}],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 500},
    )
    # SLSQP may stop at its line search short of its tolerance, a hair outside a row (which
    # can gain it ~1e-8 of objective): its point counts if it holds to 1e-7
    assert np.max(rows(reference.x, G, h, A, phi2, M2)) <= 1e-7, reference.message
    assert f(x) <= f(reference.x) + 1e-6 * (1.0 + abs(f(reference.x)))


def test_rows_that_cannot_all_hold_have_a_positive_least_violation() -> None:
    """c1 <= -1 and c1 >= 1: no c meets both; min tau over a.c - b <= tau is 1 (at c1 = 0)."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])
    A, phi2 = np.zeros((1, 2, 2)), np.ones(1)  # |e1|^2 = 1 <= 4: holds everywhere
    assert convex.solve(np.eye(2), np.zeros(2), G, h, A, phi2, 4.0) is None
    tau = np.array([[0.0, 0.0, -1.0]])
    least = convex.solve(
        np.zeros((3, 3)),
        np.array([0.0, 0.0, 1.0]),
        np.r_[np.c_[G, -np.ones(2)], [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]],
        np.r_[h, 1.0, 1.0],
        A,
        phi2,
        4.0,
        L=tau,
    )
    assert least is not None and abs(least[2] - 1.0) <= 1e-9
