"""A small convex program, solved exactly by a primal-dual interior-point method.

    minimise 1/2 x'Px + q'x  subject to  G x <= h  and  phi2_k |e1 + A_k c|^2 - M2 + L_k x <= 0

for x of 2 or 3 variables, c = x[:2] (e1 = (1, 0), A_k a real 2 x 2 matrix): the optimised
feed-forward filter's problem at one K, on the rows its exchange has chosen (a few dozen). For
so few variables and rows a dense Newton step is a handful of array operations, so Mehrotra's
predictor-corrector on the slack form (which starts anywhere) converges in 10-20 steps,
with none of an NLP solver's set-up per call.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

__all__ = ["solve"]

ITERATIONS = 80
TOL = 1e-11  # residuals, relative to the data, and the complementarity: the data are O(1)
TO_BOUNDARY = 0.99  # the fraction of the step to the boundary of s, lambda >= 0 taken
BACKTRACKS = 30  # halvings of a step that does not reduce the KKT residual


def solve(
    P: np.ndarray,
    q: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    A: np.ndarray,
    phi2: np.ndarray,
    M2: float,
    L: np.ndarray | None = None,
    x0: np.ndarray | None = None,
    backtrack: bool = False,
) -> np.ndarray | None:
    """The minimiser x (from x0, else 0; at least one row), or None if the method does not
    converge (an empty feasible set, say: the caller tells it apart)."""
    n, m_lin, m = len(q), len(h), len(h) + len(phi2)
    L = np.zeros((len(phi2), n)) if L is None else L
    curvature = 2.0 * np.einsum("k,kij,kil->kjl", phi2, A, A)  # each ellipse row's, in c

    def rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = A @ x[:2] + np.array([1.0, 0.0])
        J = np.empty((m, n))
        J[:m_lin] = G
        J[m_lin:] = L
        J[m_lin:, :2] += 2.0 * phi2[:, None] * np.einsum("kij,ki->kj", A, u)
        g = np.concatenate([G @ x - h, phi2 * np.einsum("ki,ki->k", u, u) - M2 + L @ x])
        return g, J

    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    g, J = rows(x)
    s = np.maximum(-g, 1.0)
    lam = 1.0 / s  # s*lam = 1: a far row (a loose box, say) starts as central as a near one
    dual_scale = 1.0 + float(np.max(np.abs(q)))
    primal_scale = TOL * (1.0 + np.r_[np.abs(h), np.full(len(phi2), M2)])  # each row's
    with np.errstate(all="ignore"):  # a diverging run ends below, on its non-finite x
        for _ in range(ITERATIONS):
            r_d = P @ x + q + J.T @ lam
            r_p = g + s
            mu = float(s @ lam) / m
            if (
                # the dual residual relative to the terms it sums: near a degenerate optimum
                # (two rows binding together) their cancellation limits it to ~1e-10 of them
                mu <= TOL
                and np.all(np.abs(r_p) <= primal_scale)
                and np.max(np.abs(r_d)) <= TOL * (dual_scale + float(np.max(np.abs(J).T @ lam)))
            ):
                return x
            H = P.copy()
            H[:2, :2] += np.einsum("k,kjl->jl", lam[m_lin:], curvature)
            # one LU factorisation (LAPACK's getrf, as numpy's solve) for both steps
            *lu, singular = lapack.dgetrf(H + J.T @ ((lam / s)[:, None] * J))
            if singular:
                return None
            dx, ds, dl = _direction(lu, J, r_d, r_p, s, lam, s * lam)  # predictor
            a = _to_boundary(s, lam, ds, dl, 1.0)
            sigma = (float((s + a * ds) @ (lam + a * dl)) / m / mu) ** 3
            r_c = s * lam + ds * dl - sigma * mu  # the corrector
            dx, ds, dl = _direction(lu, J, r_d, r_p, s, lam, r_c)
            a = _to_boundary(s, lam, ds, dl, TO_BOUNDARY)
            if backtrack:
                # the full step can cycle where the ellipse rows curve: halve it until the
                # KKT residual for the step's own centring target falls (but backtracking
                # can stall where the full steps converge: the caller tries both)
                target = sigma * mu
                before = _norm(r_d, r_p, s * lam - target)
                for _ in range(BACKTRACKS):
                    x_a, s_a, lam_a = x + a * dx, s + a * ds, lam + a * dl
                    g, J = rows(x_a)
                    after = _norm(P @ x_a + q + J.T @ lam_a, g + s_a, s_a * lam_a - target)
                    if after <= (1.0 - 1e-4 * a) * before:
                        break
                    a *= 0.5
                x, s, lam = x_a, s_a, lam_a
            else:
                x, s, lam = x + a * dx, s + a * ds, lam + a * dl
                g, J = rows(x)
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(lam))):
                return None
    return None


def _norm(*residuals: np.ndarray) -> float:
    return float(np.sqrt(sum(float(r @ r) for r in residuals)))


def _direction(
    lu: list[np.ndarray],
    J: np.ndarray,
    r_d: np.ndarray,
    r_p: np.ndarray,
    s: np.ndarray,
    lam: np.ndarray,
    r_c: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Newton step (dx, ds, dlambda) of the KKT conditions for the residuals r_d
    (stationarity), r_p (g + s = 0) and r_c (s*lambda = the target), ds and dlambda
    eliminated: (H + J' diag(lambda/s) J) dx = -r_d - J' (lambda*r_p - r_c)/s, the matrix
    given as its LU factors and pivots."""
    dx = lapack.dgetrs(*lu, -r_d - J.T @ ((lam * r_p - r_c) / s))[0]
    ds = -r_p - J @ dx
    return dx, ds, (-r_c - lam * ds) / s


def _to_boundary(
    s: np.ndarray, lam: np.ndarray, ds: np.ndarray, dl: np.ndarray, fraction: float
) -> float:
    """The step in (0, 1] along (ds, dl): ``fraction`` of the way to where s or lam reaches 0."""
    v, dv = np.concatenate([s, lam]), np.concatenate([ds, dl])
    falling = dv < 0
    if not falling.any():
        return 1.0
    return min(1.0, fraction * float(np.min(-v[falling] / dv[falling])))
