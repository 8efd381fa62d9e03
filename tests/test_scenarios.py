"""Robust tuning over scenarios: the issue's example returns a verified optimum with a report
per system; FOTD PIs over uncertain gains and delays and the drive with τ_M varied are
optimal against brute forces of the aggregate on independent formulas (every aggregate for
the drive); the tracking system's optimised filter for its largest error (a largest-of,
solved on its peaks' samples) against independent simulations and the family's own search;
shadow prices against re-solves; an infeasible scenario is named; bad scenarios are 422s.
(A sweep of robust requests as a batch job: tests/api/test_jobs.py.)"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

import tuner
from api.app import create_app
from tests.independent import (
    drive_scenarios_grid,
    fotd_iae,
    fotd_ms,
    tracking_brute_force,
)
from tuner import scenarios
from tuner.systems import FAMILIES


def _fotd(K: float, L: float) -> dict[str, Any]:
    return {
        "type": "loop",
        "plant": {"num": [K], "den": [1.0, 1.0], "delay": L},
        "controller": {"form": "pi"},
    }


ISSUE_EXAMPLE: dict[str, Any] = {
    "system": _fotd(1.0, 1.0),
    "scenarios": [_fotd(0.8, 1.2)],
    "objective": {"name": "iae", "input": "load", "aggregate": "worst"},
    "constraints": {"Ms": 1.4},
    "bounds": {"kp": [0, 1], "ki": [0, 1]},
}
# the gain 25 % higher binds Ms; (K, L) of the system and the scenarios
PLANTS = [(1.0, 1.0), (1.25, 1.0), (0.8, 1.2)]
THREE_PLANTS: dict[str, Any] = {
    "system": _fotd(*PLANTS[0]),
    "scenarios": [_fotd(*p) for p in PLANTS[1:]],
    "objective": {"name": "iae", "input": "load"},
    "constraints": {"Ms": 1.4},
    "options": {"series": False},
}


def _verified_robust(result: tuner.TuneResult, systems: int) -> None:
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    assert result.verification.optimality is not None and result.verification.optimality.passed
    assert [s.scenario for s in result.scenarios] == [
        "system",
        *(f"scenarios[{i}]" for i in range(systems - 1)),
    ]
    for s in result.scenarios:
        assert s.verification is not None and s.verification.passed, s.scenario
        assert all(c.satisfied for c in s.constraints), s.scenario
    assert result.binding == [s.scenario for s in result.scenarios if s.binding]
    assert result.binding


def test_the_issue_example_is_a_verified_robust_optimum() -> None:
    result = tuner.tune(ISSUE_EXAMPLE)
    _verified_robust(result, 2)
    values = [s.objective.value for s in result.scenarios if s.objective]
    assert result.objective is not None and result.objective.value == pytest.approx(max(values))
    assert "worst of 2 systems" in result.objective.name


@pytest.mark.parametrize(
    ("plants", "binding"),
    [
        (PLANTS, ["scenarios[0]"]),  # Ms on the higher gain
        # the delay uncertain: Ms binds on the longest, and every IAE is 1/ki (no overshoot)
        ([(1.0, 1.0), (1.0, 1.5), (1.0, 2.0)], ["system", "scenarios[0]", "scenarios[1]"]),
        ([(1.0, 1.0), (0.8, 1.2)], ["system"]),  # the issue's: the nominal binds
    ],
)
def test_worst_case_pi_over_fotd_plants_against_a_brute_force(
    plants: list[tuple[float, float]], binding: list[str]
) -> None:
    request = copy.deepcopy(THREE_PLANTS)
    request["system"] = _fotd(*plants[0])
    request["scenarios"] = [_fotd(*p) for p in plants[1:]]
    result = tuner.tune(request)
    _verified_robust(result, len(plants))
    assert result.binding == binding
    assert result.gains is not None and result.objective and result.objective.value
    kp0, ki0 = result.gains["kp"], result.gains["ki"]
    # the optimum re-simulated independently
    mine = max(float(fotd_iae(K, 1.0, L, kp0, ki0, 0.01, 80.0)) for K, L in plants)
    assert mine == pytest.approx(result.objective.value, rel=1e-4)
    assert max(float(fotd_ms(K, 1.0, L, kp0, ki0)) for K, L in plants) <= 1.4 * (1 + 1e-6)
    # no admissible point of a grid around it does better
    kp, ki = np.meshgrid(kp0 * np.linspace(0.9, 1.1, 31), ki0 * np.linspace(0.97, 1.03, 31))
    worst = np.max([fotd_iae(K, 1.0, L, kp, ki, 0.01, 80.0) for K, L in plants], axis=0)
    ms = np.max([fotd_ms(K, 1.0, L, kp, ki) for K, L in plants], axis=0)
    best = float(np.min(worst[ms <= 1.4]))
    assert best >= mine * (1 - 1e-4)
    assert best <= mine * (1 + 5e-3)  # and the grid reaches near it


DRIVE_TAU_M = [0.2, 0.16, 0.24]


def _drive(aggregate: str) -> dict[str, Any]:
    request = FAMILIES["drive"].example()
    request["scenarios"] = [dict(request["system"], tau_m=t) for t in DRIVE_TAU_M[1:]]
    request["objective"]["aggregate"] = aggregate
    request["options"] = {"series": False}
    return request


@pytest.mark.parametrize("aggregate", ["worst", "mean", "nominal"])
def test_the_drive_with_tau_m_varied_against_a_brute_force(aggregate: str) -> None:
    request = _drive(aggregate)
    result = tuner.tune(request)
    _verified_robust(result, 3)
    assert result.gains is not None and result.objective and result.objective.value
    per_system = [s.objective.value for s in result.scenarios if s.objective]
    expected = {"worst": max, "mean": np.mean, "nominal": lambda v: v[0]}[aggregate](per_system)
    assert result.objective.value == pytest.approx(expected, rel=1e-12)
    a0, b0 = result.gains["k"], result.gains["k1"]  # r/s = 1: alpha = k, beta = k1
    system, c = request["system"], request["constraints"]
    kes, ok = drive_scenarios_grid(
        system["tau"],
        DRIVE_TAU_M,
        request["objective"]["omega"],
        c["M_d"],
        c["eta"],
        a0 * np.linspace(0.8, 1.2, 161),
        b0 * np.linspace(0.8, 1.2, 161),
    )
    aggregated = {"worst": kes.max(axis=0), "mean": kes.mean(axis=0), "nominal": kes[0]}
    best = float(np.min(aggregated[aggregate][ok]))
    assert best >= result.objective.value * (1 - 1e-6)
    assert best <= result.objective.value * (1 + 1e-2)


# issue 17's: the optimised filter's largest error, with the overshoot allowance of eq. 17
FILTER: dict[str, Any] = {
    "system": {
        "type": "digital_tracking",
        "T1": 0.1,
        "T2": 0.02,
        "T": 0.02,
        "l": 30,
        "feedforward": "optimised",
    },
    "objective": {
        "name": "tracking_error",
        "reference": {"type": "parabola", "acceleration": 30.0},
        "measure": "max",
        "horizon": 20.0,
    },
    "constraints": {"sigma_d": 0.2, "overshoot_max": 20.0},
    "options": {"series": False},
}


def test_the_optimised_filter_over_a_near_copy_is_the_familys_own_optimum() -> None:
    """The largest error has a kink wherever two of its peaks cross (at the optimum they
    do): the robust solve bounds each peak, followed in time. Over the system and a copy
    moved by 1e-9 it must reach the optimum of the family's own search (a scan of K with
    the filter's convex problem solved exactly at each)."""
    own = tuner.tune(FILTER)
    assert own.status == "optimal" and own.objective and own.objective.value
    request = copy.deepcopy(FILTER)
    request["scenarios"] = [dict(FILTER["system"], T1=0.1 * (1 + 1e-9))]
    result = tuner.tune(request)
    _verified_robust(result, 2)
    assert result.objective is not None
    assert result.objective.value == pytest.approx(own.objective.value, rel=1e-5)
    assert result.gains == pytest.approx(own.gains, rel=1e-3)


def test_the_optimised_filter_over_a_slower_lag_against_independent_simulations() -> None:
    request = copy.deepcopy(FILTER)
    request["scenarios"] = [dict(FILTER["system"], T1=0.12)]
    result = tuner.tune(request)
    _verified_robust(result, 2)
    assert result.gains is not None and result.objective and result.objective.value
    K, c = result.gains["K"], (result.gains["c1"], result.gains["c2"])
    # each system's largest error at the gains, simulated independently (no M filter)
    errors = [
        tracking_brute_force(
            T1,
            0.02,
            0.02,
            30,
            {"tuned": lambda _: c},
            "parabola",
            30.0,
            "max",
            20.0,
            math.inf,
            (K, K * (1 + 1e-12)),  # one K: the tuned one
            points=1,
        )[0]
        for T1 in (0.1, 0.12)
    ]
    assert max(errors) == pytest.approx(result.objective.value, rel=1e-6)
    # no better than either system alone, each tuned by the family's own search
    for system in (FILTER["system"], request["scenarios"][0]):
        alone = tuner.tune(dict(FILTER, system=system))
        assert alone.objective and alone.objective.value
        assert result.objective.value >= alone.objective.value * (1 - 1e-9)


def test_an_overshoot_limit_binds_over_a_longer_delay() -> None:
    """The step's overshoot is a largest-of too (its samples are its pieces): over the
    system and a delay 3 periods longer, with 5 % allowed, it binds (on both)."""
    request = copy.deepcopy(FILTER)
    request["system"]["l"] = 10
    request["constraints"]["overshoot_max"] = 5.0
    request["scenarios"] = [dict(request["system"], l=13)]
    result = tuner.tune(request)
    _verified_robust(result, 2)
    optimality = result.verification and result.verification.optimality
    assert optimality and optimality.active == ["step overshoot"]
    for scenario in result.scenarios:
        overshoot = next(c for c in scenario.constraints if c.name == "step overshoot")
        assert overshoot.value == pytest.approx(5.0, rel=1e-6)
    assert result.objective and result.objective.value
    for system in (request["system"], request["scenarios"][0]):
        alone = tuner.tune(dict(request, system=system, scenarios=[]))
        assert alone.objective and alone.objective.value
        assert result.objective.value >= alone.objective.value * (1 - 1e-9)


def test_the_robust_shadow_price_of_ms_is_the_slope_of_re_solves() -> None:
    result = tuner.tune(THREE_PLANTS)
    price = next(c.shadow_price for c in result.constraints if c.name == "Ms")
    assert price is not None and price < 0
    h = 0.01
    moved = []
    for Ms in (1.4 + h, 1.4 - h):
        request = copy.deepcopy(THREE_PLANTS)
        request["constraints"]["Ms"] = Ms
        r = tuner.tune(request)
        assert r.status == "optimal" and r.objective and r.objective.value
        moved.append(r.objective.value)
    assert price == pytest.approx((moved[0] - moved[1]) / (2 * h), rel=0.05)


def test_a_solve_short_of_its_tolerance_is_optimal_only_if_certified(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """SLSQP can stop at an optimum on its own finite differences' noise (this happened to
    the re-solve at Ms = 1.39 above on one machine): the optimality check then decides; an
    unverified request has nothing to decide by."""
    solve = scenarios._Robust.solve

    def short(
        self: Any, start: np.ndarray, evaluators: Any, reach: float = math.inf
    ) -> tuple[np.ndarray, bool, bool]:
        x, _, reached = solve(self, start, evaluators, reach)
        return x, False, reached

    monkeypatch.setattr(scenarios._Robust, "solve", short)
    certified = tuner.tune(ISSUE_EXAMPLE)
    assert certified.status == "optimal" and certified.verification
    assert certified.verification.optimality and certified.verification.optimality.passed
    assert "certifies the point" in certified.message
    unverified = tuner.tune(ISSUE_EXAMPLE | {"options": {"verify": False}})
    assert unverified.status == "failed"
    assert unverified.message == "the robust solve did not converge"
    assert unverified.gains == pytest.approx(certified.gains)


def test_a_scenario_that_is_infeasible_alone_makes_the_request_infeasible() -> None:
    request = _drive("worst")
    # the poles' mean is -1/(3τ): eta = 4 is out of reach for τ = 0.1, not for τ = 0.05
    request["constraints"]["eta"] = 4.0
    request["scenarios"] = [dict(request["system"], tau=0.1)]
    result = tuner.tune(request)
    assert result.status == "infeasible"
    assert result.message.startswith("scenarios[0] alone: ")
    assert tuner.tune(dict(request, scenarios=[])).status == "optimal"


@pytest.mark.parametrize(
    ("scenarios", "message"),
    [
        ([{"type": "drive", "tau": 0.05, "tau_m": 0.2, "r_over_s": 1.0}], "scenarios[0]: a drive"),
        (
            [dict(_fotd(1.0, 1.0), controller={"form": "pid", "Tf": 0.1})],
            "scenarios[0]: its gains",
        ),
        ([_fotd(1.0, 1.0)] * 33, "at most 32"),
        (
            [dict(_fotd(1.0, 1.0), plant={"num": [1.0], "den": [1.0, 1.0], "delay": -1.0})],
            "body.scenarios.0.plant.delay",
        ),
    ],
)
def test_bad_scenarios_are_422s_naming_them(scenarios: list[Any], message: str) -> None:
    client = TestClient(create_app())
    body = dict(ISSUE_EXAMPLE, scenarios=scenarios)
    response = client.post("/v1/tune", json=body)
    assert response.status_code == 422
    assert message in response.text
