"""The block-diagram loop against the article's polynomials, and the simulated K_E."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from tests import independent as ref
from tuner.systems.drive.models import DriveSystem
from tuner.systems.drive.verification import Claims, drive_loop, verify_drive
from tuner.verification import degree_check, frequency_response, matrices, powers_applied


@pytest.mark.parametrize("tau_p", [0.0, 0.002])
def test_block_diagram_poles_are_the_article_roots(tau_p: float) -> None:
    system = DriveSystem(tau=0.05, tau_m=0.2, r_over_s=2.0, tau_p=tau_p)
    k, k1 = 20.0, 1.5
    poles = np.sort_complex(np.asarray(ct.poles(drive_loop(system, k, k1))))
    roots = np.sort_complex(np.roots(ref.characteristic(0.05, 0.2, tau_p, 2 * k, 2 * k1)))
    assert_allclose(poles, roots, rtol=1e-8)


def test_block_diagram_program_response_is_phi() -> None:
    system = DriveSystem(tau=0.05, tau_m=0.2, r_over_s=2.0)
    loop = drive_loop(system, 20.0, 1.5)
    w = np.array([0.5, 5.0, 50.0])
    h = loop(1j * w)
    measured = h[0, 0] + 1j * w * h[0, 1]
    expected = np.polyval(ref.phi_numerator(0, 40, 3), 1j * w) / np.polyval(
        ref.characteristic(0.05, 0.2, 0, 40, 3), 1j * w
    )
    assert_allclose(measured, expected, rtol=1e-9)


def test_batched_frequency_response_is_python_controls() -> None:
    loop = drive_loop(DriveSystem(tau=0.05, tau_m=0.2, r_over_s=2.0, tau_p=0.002), 20.0, 1.5)
    s = 1j * np.logspace(-2, 3, 7)
    batched = frequency_response(loop, s).transpose(1, 2, 0)
    # the same numbers as python-control's on the balanced realisation it solves
    assert_allclose(batched, ct.ss(*matrices(loop))(s), rtol=1e-12)
    # the same system as the loop itself: python-control's on the unbalanced one rounds
    # its smallest entries to ~5e-11 (the balanced one is exact to 2e-16 there)
    assert_allclose(batched, loop(s), rtol=1e-9)


def test_one_frequency_is_the_batch_at_that_frequency() -> None:
    """The single-frequency path (LAPACK's gesv called directly) gives the batch's numbers,
    also for a real s and for a loop without states."""
    loop = matrices(drive_loop(DriveSystem(tau=0.05, tau_m=0.2, r_over_s=2.0), 20.0, 1.5))
    s = np.r_[0.0, 1j * np.logspace(-2, 3, 7)]
    batched = frequency_response(loop, s)
    for k, point in enumerate(s):
        assert_allclose(frequency_response(loop, np.array([point]))[0], batched[k], rtol=1e-14)
    static = (np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.array([[2.0, -1.0]]))
    assert_allclose(frequency_response(static, np.array([1j]))[0], [[2.0, -1.0]])
    with pytest.raises(np.linalg.LinAlgError):  # s on a pole: an integrator's s = 0
        frequency_response(
            matrices(drive_loop(DriveSystem(tau=0.05, tau_m=0.2, r_over_s=2.0), 0.0, 0.0)),
            np.zeros(1),
        )


def test_powers_applied_are_the_matrix_exponential_at_each_sample() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4)) - 3 * np.eye(4)
    x0, dt = rng.normal(size=4), 0.01
    for n in (1, 2, 17, 300):
        expected = np.column_stack([expm(A * k * dt) @ x0 for k in range(n)])
        assert_allclose(powers_applied(expm(A * dt), x0, n), expected, rtol=1e-9, atol=1e-12)


def test_simulated_efficiency_matches_eq15() -> None:
    system = DriveSystem(tau=0.05, tau_m=0.2, r_over_s=1.0)
    k, k1, w = 50.0, 3.0, 10.0
    ke = ref.efficiency_eq15(0.05, 0.2, k, k1, w)
    claims = Claims(
        ke, w, ref.dense_M(0.05, 0.2, 0, k, k1), ref.degree(0.05, 0.2, 0, k, k1), None, None
    )
    v = verify_drive(system, {"k": k, "k1": k1}, claims)
    assert v.passed, v.checks
    assert v.efficiency is not None
    assert_allclose(v.efficiency, ke, rtol=1e-2)
    assert {"sine", "step"} <= set(v.series)
    assert set(v.series["sine"]) == {"t", "q_P", "q", "psi"}


def test_a_wrong_claim_fails_verification() -> None:
    system = DriveSystem(tau=0.05, tau_m=0.2, r_over_s=1.0)
    k, k1, w = 50.0, 3.0, 10.0
    ke = ref.efficiency_eq15(0.05, 0.2, k, k1, w)
    claims = Claims(
        ke * 1.05, w, ref.dense_M(0.05, 0.2, 0, k, k1), ref.degree(0.05, 0.2, 0, k, k1), None, None
    )
    v = verify_drive(system, {"k": k, "k1": k1}, claims)
    assert not v.passed
    assert [c.name for c in v.checks if not c.passed] == ["efficiency coefficient K_E"]


def test_step_metrics_of_a_known_loop() -> None:
    # tau -> small: the loop is nearly 2nd order; compare with python-control's own step_info
    system = DriveSystem(tau=0.005, tau_m=0.2, r_over_s=1.0)
    k, k1 = 20.0, 1.0
    claims = Claims(
        None, None, ref.dense_M(0.005, 0.2, 0, k, k1), ref.degree(0.005, 0.2, 0, k, k1), None, None
    )
    v = verify_drive(system, {"k": k, "k1": k1}, claims)
    assert v.step is not None
    num = ref.phi_numerator(0, k, k1)
    den = ref.characteristic(0.005, 0.2, 0, k, k1)
    t = np.linspace(0, 12 / ref.degree(0.005, 0.2, 0, k, k1), 40001)
    info = ct.step_info(ct.tf(num, den), T=t, SettlingTimeThreshold=0.05)
    assert_allclose(v.step.overshoot_pct, info["Overshoot"], rtol=1e-2, atol=0.05)
    assert v.step.settling_time is not None
    assert math.isclose(v.step.settling_time, info["SettlingTime"], rel_tol=2e-2)


def test_a_triple_pole_on_the_line_passes_the_degree_check_and_a_wrong_claim_fails() -> None:
    # a triple pole at -2 as a stiff solver sees it: the companion matrix's eigenvalues
    # scatter by about the cube root of rounding around their (accurate) centroid
    poles = np.linalg.eigvals(np.diag(np.ones(2), -1) - np.outer([1, 0, 0], [6e4, 1.2e9, 8e12]))
    poles = np.concatenate([poles / 1e4, [-50.0]])
    assert abs(float(-np.max(poles.real)) - 2.0) > 1e-6 * 2.0  # a naive check would fail
    assert degree_check(poles, 2.0, 2.0 - 1e-9, 1.0).passed
    assert not degree_check(poles, 2.0 * (1 + 1e-3), None, 1.0).passed
    # distinct poles close together are each accurate: the tolerance stays 1e-6
    distinct = np.array([-2.0, -2.001, -50.0])
    assert degree_check(distinct, 2.0 * (1 + 5e-7), None, 1.0).passed
    assert not degree_check(distinct, 2.0 * (1 + 5e-6), None, 1.0).passed
