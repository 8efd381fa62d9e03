"""delay_roots (Aberth-Ehrlich on z^l*D + K*N) against np.roots' companion eigenvalues, each
judged by its Newton correction |p/p'| evaluated in extended precision: every root is found,
none is less accurate than np.roots', and the largest |z| (the stability verdict) agrees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tuner.systems.tracking.plant import Plant, critical_gain
from tuner.systems.tracking.roots import delay_roots


def dense(D: np.ndarray, N: np.ndarray, l: int, K: float) -> np.ndarray:
    return np.polyadd(np.polymul(D, np.r_[1.0, np.zeros(l)]), K * N)


def newton_corrections(c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """|p(z)/p'(z)| in long double: how far each z is from a root of c, to first order."""
    wide, coefficients = z.astype(np.clongdouble), c.astype(np.longdouble)
    p = np.polyval(coefficients, wide)
    return np.abs(p / np.polyval(np.polyder(coefficients), wide)).astype(float)


def random_plants(seed: int, count: int) -> list[tuple[Plant, float]]:
    """Tracking plants over the property tests' ranges, l >= 100 (below, delay_roots is
    np.roots): lags from stiff to slow, so that the plant's poles crowd z = 1, each with a K
    from 1e-6 K_cr to 3 K_cr."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        Q = np.array([1.0])
        for lag in (10 ** rng.uniform(-3, 1), 10 ** rng.uniform(-4, 0)):
            if rng.random() < 0.7:
                Q = np.polymul(Q, [lag, 1.0])
        plant = Plant(
            R=(1.0,), Q=tuple(Q), T=10 ** rng.uniform(-4, 0), l=int(rng.choice([100, 150, 250]))
        )
        out.append((plant, critical_gain(plant)[0] * 10 ** rng.uniform(-6, 0.5)))
    return out


@pytest.mark.parametrize(("plant", "K"), random_plants(seed=7, count=30))
def test_every_root_is_found_at_least_as_accurately_as_by_the_companion_matrix(
    plant: Plant, K: float
) -> None:
    N, D = plant.pulse_transfer()
    c = dense(D, N, plant.l, K)
    ours, reference = delay_roots(D, N, plant.l, K), np.roots(c)
    assert ours.dtype == complex and len(ours) == len(reference) == len(c) - 1
    ours_off, reference_off = newton_corrections(c, ours), newton_corrections(c, reference)
    assert ours_off.max() <= max(1e-9, reference_off.max())
    # each companion root has one of ours within its own error (and ours are distinct)
    partner = np.abs(reference[:, None] - ours[None, :]).min(axis=1)
    assert np.all(partner <= 10 * reference_off + 1e-12)
    apart = np.abs(ours[:, None] - ours[None, :])
    assert np.all(apart[~np.eye(len(ours), dtype=bool)] > 0)
    radius, reference_radius = np.abs(ours).max(), np.abs(reference).max()
    assert abs(radius - reference_radius) <= 10 * reference_off[np.argmax(np.abs(reference))]


def test_a_root_in_the_cluster_at_one_keeps_the_loop_stable() -> None:
    """Two slow lags at T = 3.3e-4 s put three poles within 3e-4 of z = 1; at l = 150 and
    K = 1e-4 K_cr the largest closed-loop |z| is inside by 4e-8, and the double-precision
    iteration alone left it 1.3e-7 outside (the extended-precision polish brings it in)."""
    plant = Plant(R=(1.0,), Q=tuple(np.polymul([6.0, 1.0], [0.93, 1.0])), T=3.3e-4, l=150)
    N, D = plant.pulse_transfer()
    K = 1e-4 * critical_gain(plant)[0]
    z = delay_roots(D, N, plant.l, K)
    top = int(np.argmax(np.abs(z)))
    assert newton_corrections(dense(D, N, plant.l, K), z)[top] < 1e-9
    assert np.abs(z[top]) < 1.0


def test_roots_at_zero_and_a_long_delay() -> None:
    """K = 0; N without a constant term: a root at z = 0, the rest from the same iteration;
    and l = 1000, where the companion matrix is a 1002 x 1002 eigenproblem."""
    D, N = np.array([1.0, -1.5, 0.56]), np.array([0.3, 0.0])
    z = delay_roots(D, N, 100, 0.0)  # K = 0: z^100 and D's roots 0.7 and 0.8
    assert np.sum(z == 0) == 100 and np.allclose(np.sort(z[z != 0].real), [0.7, 0.8])
    z = delay_roots(D, N, 100, 2.0)
    assert np.sum(z == 0) == 1
    c = dense(D, N, 100, 2.0)
    assert newton_corrections(c, z).max() < 1e-12
    plant = Plant(R=(1.0,), Q=(0.5, 1.0), T=0.01, l=1000)
    N, D = plant.pulse_transfer()
    K = 0.5 * critical_gain(plant)[0]
    z, reference = delay_roots(D, N, 1000, K), np.roots(dense(D, N, 1000, K))
    assert math.isclose(np.abs(z).max(), np.abs(reference).max(), rel_tol=0, abs_tol=1e-11)
    assert newton_corrections(dense(D, N, 1000, K), z).max() < 1e-12
