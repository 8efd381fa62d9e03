"""The general loop on Åström & Hägglund's benchmark batch: every answer a verified optimum
(or an infeasible with its reason), never worse than a rule-based design that meets the
limits; a few PI optima against a brute force on the verifier's own functions; bad plants
and impossible limits refused with their cause."""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.optimize import brentq, minimize_scalar

import tuner
from api.app import app
from tests import independent as ref
from tests.examples import AH_BATCH, MS, loop_request
from tuner.systems.loop import blocks
from tuner.systems.loop import frequency as fr
from tuner.systems.loop import tuning as loop_tuning
from tuner.systems.loop.plant import Controller, Plant


def _tune(request: dict[str, Any]) -> tuner.TuneResult:
    # the budget of the whole optimum (these tests are about the answer, the speed is
    # bench/'s): the default 10 s is machine-dependent for the slowest plants here
    options = {"max_wall_time": 60.0, **request.get("options", {})}
    return tuner.tune(tuner.TuneRequest.model_validate({**request, "options": options}))


def _assert_verified_optimum_beating_the_rules(result: tuner.TuneResult) -> None:
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    optimality = result.verification.optimality
    assert optimality is not None and optimality.passed, optimality
    assert result.objective is not None and result.objective.value is not None
    assert {b.name for b in result.baselines} == {"AMIGO", "SIMC"}
    for b in result.baselines:
        meets = all(c.satisfied for c in b.constraints)
        if meets and b.objective is not None and b.objective.value is not None:
            assert result.objective.value <= b.objective.value * (1 + 1e-6), b.name


@pytest.mark.parametrize("name", sorted(AH_BATCH))
def test_pi_on_the_batch_is_a_verified_optimum(name: str) -> None:
    plant, Ms = AH_BATCH[name]
    _assert_verified_optimum_beating_the_rules(_tune(loop_request(plant, {"form": "pi"}, Ms)))


@pytest.mark.parametrize("name", sorted(AH_BATCH))
def test_pid_on_the_batch_is_a_verified_optimum(name: str) -> None:
    plant, Ms = AH_BATCH[name]
    request = loop_request(plant, {"form": "pid", "Tf": 0.05}, Ms)
    _assert_verified_optimum_beating_the_rules(_tune(request))


@pytest.mark.parametrize("name", ["e^-s/(1+3s)", "(1-1s)/(s+1)^3", "1/(s+1)^6"])
def test_a_pids_exchange_rounds_stay_near_its_optimum(name: str) -> None:
    """Each exchange round after the first is a re-solve from the last one's end. From
    IPOPT's default start there (the barrier from ~1), these PIDs' rounds went to and fro
    between the optimum and a point where a followed peak of |S| had vanished (kd near 0):
    8 or 9 rounds for the two starts, where 2 each reach the optimum."""
    plant, Ms = AH_BATCH[name]
    result = _tune(loop_request(plant, {"form": "pid", "Tf": 0.05}, Ms))
    assert result.status == "optimal", result.message
    assert result.solver.starts == 2
    assert result.solver.exchange_rounds <= 5


def _first_crossing(f: Callable[[float], float], x: float) -> float:
    """Where f (negative at x, growing to infinity at a stability limit) first crosses 0: a
    ladder of 10 % steps from x brackets it (max|S| passes MS well inside the stable range,
    before the limit where an unstable loop's max|S| means nothing), then Brent's method."""
    while f(x * 1.1) < 0:
        x *= 1.1
    return float(brentq(f, x, 1.1 * x, xtol=1e-14, rtol=1e-12))


def _brute_force_pi(plant: Plant, horizon: float) -> float:
    """The least IAE of the load step over PI gains on the boundary Ms = MS, by a different
    algorithm on the verifier's functions: for each kp the ki where max|S| reaches MS
    (Brent's root finder; max|S| grows with ki), and golden-section search over kp up to
    where kp alone reaches MS."""

    def excess(kp: float, ki: float) -> float:
        return blocks.peaks(blocks.blocks(plant, Controller(kp, ki, 0.0, 0.0)), "S")[0][0] - MS

    def ki_on_boundary(kp: float) -> float:
        return _first_crossing(lambda ki: excess(kp, ki), 1e-6 * kp)

    def iae(kp: float) -> float:
        b = blocks.blocks(plant, Controller(kp, ki_on_boundary(kp), 0.0, 0.0))
        return blocks.extrapolated(b, True, horizon, horizon / 8000, "iae")

    kp_max = _first_crossing(lambda kp: excess(kp, 1e-6 * kp), 1e-3)
    best = minimize_scalar(
        iae, bounds=(1e-2 * kp_max, 0.999 * kp_max), method="bounded", options={"xatol": 1e-5}
    )
    return float(best.fun)


@pytest.mark.parametrize(("name", "horizon"), [("e^-s/(1+1s)", 60.0), ("1/(s+1)^4", 120.0)])
def test_pi_optimum_agrees_with_a_brute_force_on_the_ms_boundary(name: str, horizon: float) -> None:
    plant_json, Ms = AH_BATCH[name]
    result = _tune(loop_request(plant_json, {"form": "pi"}, Ms))
    assert result.status == "optimal", result.message
    assert any(c.name == "Ms" and c.active for c in result.constraints)
    plant = Plant(tuple(plant_json["num"]), tuple(plant_json["den"]), plant_json.get("delay", 0.0))
    brute = _brute_force_pi(plant, horizon)
    assert result.objective is not None and result.objective.value is not None
    # measured: 8e-5 (FOTD, the brute force's own step and golden-section tolerance) and 1e-7
    assert result.objective.value <= brute * (1 + 1e-6)
    assert result.objective.value == pytest.approx(brute, rel=5e-4)


@pytest.mark.parametrize(
    ("K", "T", "L", "Ms", "form"), [(1.0, 5.0, 0.2, 1.6, "pid"), (1.77, 10.8, 0.149, 2.0, "pi")]
)
def test_a_set_point_optimum_that_cancels_the_plant_pole_is_a_verified_optimum(
    K: float, T: float, L: float, Ms: float, form: str
) -> None:
    """The set-point IAE on K/(Ts + 1)·e^{-Ls} puts the controller's zero on the plant's
    pole: off it the slow mode's residue, whose sign flips the error's tail, makes a kink
    where no start meets IPOPT's tolerance (the PID answered "failed", the PI "timeout").
    The zero is on the pole; the IAE is re-simulated by the independent simulator
    (Richardson's rule), and no admissible gains within 1 % (their Ms on a dense grid) do
    better on it. Closer in, that simulator's own step moves the cancellation (its held
    error shifts the zero by O(h)): differences below ~1e-4 are its, not the gains'."""
    request = {
        "system": {
            "type": "loop",
            "plant": {"num": [K], "den": [T, 1.0], "delay": L},
            "controller": {"form": form},
        },
        "objective": {"name": "iae", "input": "setpoint"},
        "constraints": {"Ms": Ms},
        "options": {"series": False},
    }
    result = _tune(request)
    assert result.status == "optimal", result.message
    assert result.verification is not None and result.verification.passed
    g = {"kd": 0.0, "Tf": 1.0} | dict(result.gains or {})  # (a PI's filter is inert)
    assert result.objective is not None and result.objective.value
    numerator = (
        [g["kp"] * g["Tf"] + g["kd"], g["kp"] + g["ki"] * g["Tf"], g["ki"]]
        if form == "pid"
        else [g["kp"], g["ki"]]
    )
    assert np.min(np.abs(np.roots(numerator) + 1 / T)) < 1e-5 / T  # the cancellation

    def iae(kp: Any, ki: Any, kd: Any, h: float, horizon: float) -> np.ndarray:
        return ref.fotd_iae(K, T, L, kp, ki, h, horizon, kd, g["Tf"], load=False)

    # the simulator is first order in h with a large constant (its held input under the
    # proportional kick): Richardson's rule twice over h, h/2, h/4; on the cancellation
    # the error has settled by 2T
    runs = [float(iae(g["kp"], g["ki"], g["kd"], h, 2 * T)) for h in (5e-4, 2.5e-4, 1.25e-4)]
    once = [2 * fine - coarse for coarse, fine in itertools.pairwise(runs)]
    assert result.objective.value == pytest.approx((4 * once[1] - once[0]) / 3, rel=1e-5)
    rng = np.random.default_rng(0)
    names = ("kp", "ki", "kd") if form == "pid" else ("kp", "ki")
    moved = {n: g[n] * (1 + 1e-2 * rng.uniform(-1, 1, 30)) for n in names}
    kp, ki, kd = (np.r_[g[n], moved.get(n, np.zeros(30))] for n in ("kp", "ki", "kd"))
    admissible = ref.fotd_ms(K, T, L, kp, ki, kd, g["Tf"]) <= Ms
    assert admissible.sum() >= 10
    horizon = 5 * (T + L)  # off the cancellation the slow mode's tail counts
    coarse, fine = (iae(kp, ki, kd, h, horizon) for h in (5e-4, 2.5e-4))
    probed = 2 * fine - coarse  # the tuned gains first
    assert np.all(probed[1:][admissible[1:]] >= probed[0] * (1 - 1e-6))


def test_the_issue_request_over_http_is_a_verified_optimal_pid() -> None:
    client = TestClient(app)
    request = tuner.systems.loop.FAMILY.example()
    response = client.post("/v1/tune", json=request)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["status"] == "optimal", body["message"]
    assert body["verification"]["passed"]
    gains = body["gains"]
    assert set(gains) == {"kp", "ki", "kd"}  # Tf is the request's
    assert body["forms"]["standard"] == pytest.approx(
        {
            "K": gains["kp"],
            "Ti": gains["kp"] / gains["ki"],
            "Td": gains["kd"] / gains["kp"],
            "Tf": 0.05,
        }
    )
    assert [b["name"] for b in body["baselines"]] == ["AMIGO", "SIMC"]
    ms = next(c for c in body["constraints"] if c["name"] == "Ms")
    assert ms["value"] <= 1.4 * (1 + 1e-6)
    analyzed = client.post(
        "/v1/analyze",
        json={
            "system": request["system"],
            "gains": body["gains"],
            "objective": request["objective"],
            "constraints": request["constraints"],
        },
    )
    assert analyzed.status_code == 200, analyzed.text
    assert analyzed.json()["objective"]["value"] == pytest.approx(
        body["objective"]["value"], rel=1e-4
    )


@pytest.mark.parametrize(
    ("plant", "field"),
    [
        ({"num": [1.0, 0.0, 1.0], "den": [1.0, 1.0]}, "improper"),
        ({"num": [1.0], "den": [0.0, 1.0]}, "plant.den"),
        ({"num": [float("nan")], "den": [1.0, 1.0]}, "num"),
        ({"num": [1.0], "den": [1.0, float("inf")]}, "den"),
        ({"num": [1.0], "den": [1.0, 1.0], "delay": -1.0}, "delay"),
        ({"num": [0.0], "den": [1.0, 1.0]}, "plant.num"),
        ({"zeros": [], "poles": [-1.0]}, "plant.gain"),
        ({"zeros": [-1e100] * 3, "poles": [-1.0] * 3, "gain": 1e100}, "overflow"),
    ],
)
def test_bad_plants_get_a_422_naming_the_field(plant: dict[str, Any], field: str) -> None:
    request = loop_request(plant, {"form": "pi"}, MS)
    # NaN and inf are not JSON: the body is sent as Python's json writes them
    response = TestClient(app).post(
        "/v1/tune",
        content=json.dumps(request),
        headers={"content-type": "application/json"},
    )
    assert response.status_code == 422, response.text
    assert field in response.text


@pytest.mark.parametrize(
    ("controller", "objective", "said"),
    [
        ({"form": "pd", "Tf": 0.1}, {"name": "ie", "input": "load"}, "no ki"),
        ({"form": "pi"}, {"name": "ie", "input": "setpoint"}, "load step"),
        ({"form": "p"}, {"name": "iae", "input": "load"}, "integral action"),
        ({"form": "pi", "Tf": 0.1}, {"name": "iae"}, "no derivative filter"),
    ],
)
def test_objectives_that_cannot_settle_get_a_422(
    controller: dict[str, Any], objective: dict[str, Any], said: str
) -> None:
    request = loop_request({"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}, controller, MS)
    request["objective"] = objective
    response = TestClient(app).post("/v1/tune", json=request)
    assert response.status_code == 422, response.text
    assert said in response.text


def test_ms_below_one_is_infeasible_for_a_strictly_proper_loop() -> None:
    result = _tune(
        loop_request({"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}, {"form": "pi"}, 0.9)
    )
    assert result.status == "infeasible" and result.gains is None
    assert "Ms < 1 can never hold" in result.message


def test_mt_below_the_interpolation_bound_of_an_unstable_pole_is_infeasible() -> None:
    # a pole at s = 1 behind a delay of 0.5: every stabilising loop has max|T| >= e^{0.5}
    request = loop_request({"num": [1.0], "den": [1.0, -1.0], "delay": 0.5}, {"form": "pid"}, 10.0)
    request["constraints"] = {"Mt": 1.6}
    result = _tune(request)
    assert result.status == "infeasible", result.message
    assert f"Mt < {math.exp(0.5):.6g}" in result.message


def test_a_tuned_filter_does_at_least_as_well_as_a_fixed_one_inside_its_bounds() -> None:
    # Tf free in its default bounds [1e-2, 1]·τ = [0.02, 2] contains the fixed Tf = 0.05: the
    # tuned optimum can only be lower (a superset of the fixed problem's gains)
    plant = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}
    fixed = _tune(loop_request(plant, {"form": "pid", "Tf": 0.05}, MS))
    free = _tune(loop_request(plant, {"form": "pid"}, MS))
    _assert_verified_optimum_beating_the_rules(free)
    assert free.gains is not None and 0.02 * (1 - 1e-9) <= free.gains["Tf"] <= 2.0
    assert fixed.objective is not None and free.objective is not None
    assert fixed.objective.value is not None and free.objective.value is not None
    assert free.objective.value <= fixed.objective.value * (1 + 1e-6)


def test_a_delay_loops_noise_gain_peak_is_found_between_its_ripples() -> None:
    # e^{-4s}·0.6/(1 + s) under a PID with Tf = 0.05: |C·S| ripples with period 2π/4 in ω
    # near 1/Tf, where the log grid's steps were a third of that and its best sample
    # 0.5 % below the true peak (a bench.loop_properties tune failed its verification)
    plant = Plant((0.6011956960136833,), (1.0, 1.0), 3.992047461825105)
    c = Controller(kp=0.9011550651051946, ki=0.34841184223337135, kd=0.772374147890051, Tf=0.05)
    w = np.linspace(1e-3, 400.0, 400_001)  # a brute force: 250 samples a ripple
    brute = float(np.max(fr.closed_loop(plant, c, w)["CS"]))
    value, where = fr.peaks(plant, c, "CS")[0]
    assert brute <= value <= brute * (1 + 1e-6), (value, brute, where)


def test_a_delay_loops_sensitivity_peak_is_found_among_its_ripples() -> None:
    # 2.16·e^{-15.8s}/(1 + s) under a PID with Tf = 0.05 at a former tune's gains (Ms 1.2
    # claimed): dozens of ripples of |S| near 4 rad/s, each within 0.03 % of 1.2, the highest
    # 1.20017; the samples ranked them by where the grid hit each one, so both the
    # optimiser's and the verifier's peaks were a lower ripple (1.2000019), and the tune
    # stood at a point beyond its Ms
    plant = Plant((2.1590623505879543,), (1.0, 1.0), 15.848931924611133)
    c = Controller(kp=0.05358225589827111, ki=0.008236014365038628, kd=0.07790170475610769, Tf=0.05)
    w = np.linspace(1e-3, 20.0, 2_000_001)  # a brute force: 800 samples a ripple
    brute = float(np.max(fr.closed_loop(plant, c, w)["S"]))
    for value, _ in (fr.peaks(plant, c, "S")[0], blocks.peaks(blocks.blocks(plant, c), "S")[0]):
        assert brute <= value <= brute * (1 + 1e-9), (value, brute)


def _first_order_pi_tuned() -> tuner.TuneResult:
    """The family's own tune (no rescue) of a PI on e^{-s}/(s + 1), Ms 1.4."""
    plant = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}
    return loop_tuning.tune(
        tuner.TuneRequest.model_validate(loop_request(plant, {"form": "pi"}, MS))
    )


def test_a_failed_verification_after_the_budget_ran_out_is_a_timeout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the budget spent by the first start (its solve converged, no second one to agree with)
    # and the verification of its end point failing: more time would have tried the other
    # starts, so the answer is "timeout", not "failed" (what it was before)
    real_solve, real_verify = loop_tuning._Tuning.solve_from, loop_tuning.verify_loop

    def solve_spending_the_budget(
        self: Any, name: str, start: dict[str, float], **options: Any
    ) -> Any:
        end = real_solve(self, name, start, **options)
        self.deadline = time.monotonic()
        return end

    def verify_failing(*args: Any, **kwargs: Any) -> Any:
        v = real_verify(*args, **kwargs)
        failed = v.checks[0].model_copy(update={"passed": False})
        return v.model_copy(update={"passed": False, "checks": [failed, *v.checks[1:]]})

    monkeypatch.setattr(loop_tuning._Tuning, "solve_from", solve_spending_the_budget)
    monkeypatch.setattr(loop_tuning, "verify_loop", verify_failing)
    result = _first_order_pi_tuned()
    assert result.status == "timeout", result.message
    assert result.solver.starts == 1 and result.solver.starts_converged == 1
    assert "the independent verification failed" in result.message, result.message


def test_a_converged_search_leaves_the_verification_its_share_of_the_budget(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the first start converged with less than VERIFY_RESERVE of the budget left: no other
    # start is tried (each would run to the deadline, and the answer's verification after
    # it, past the budget), and that end, verified, is the answer
    real_solve = loop_tuning._Tuning.solve_from

    def solve_leaving_little(self: Any, name: str, start: dict[str, float], **options: Any) -> Any:
        end = real_solve(self, name, start, **options)
        budget = self.request.options.max_wall_time
        self.deadline = time.monotonic() + 0.5 * loop_tuning.VERIFY_RESERVE * budget
        return end

    monkeypatch.setattr(loop_tuning._Tuning, "solve_from", solve_leaving_little)
    result = _first_order_pi_tuned()
    assert result.status == "optimal", result.message
    assert result.solver.starts == 1 and result.solver.starts_converged >= 1
    assert result.verification is not None and result.verification.passed


class _Clock:
    """time.monotonic() for the solver and the loop's tuning: the real one until the solver
    has read it ``reads`` times (its check before each solve, IPOPT's iteration callback),
    and from then on a day later, past every deadline."""

    def __init__(self, reads: int) -> None:
        self.reads, self.offset = reads, 0.0

    def solver(self) -> float:
        self.reads -= 1
        if self.reads < 0:
            self.offset = 86400.0
        return self.tuning()

    def tuning(self) -> float:
        return time.monotonic() + self.offset


def test_a_solve_running_at_the_deadline_stops_there(monkeypatch: pytest.MonkeyPatch) -> None:
    # the deadline passes at IPOPT's 5th iteration of the first start's first solve (the
    # exchange's check before it, then the callback at iterations 0 ... 5): the solve stops
    # there (it ran to its end before, its deadline checked only between the solves) and
    # no other start is tried; the answer is a timeout, never an unfinished "optimal". The
    # end point's objective is taken on the solve's grid: its own grid's search stops at
    # its first simulation
    from tuner import solver
    from tuner.systems.loop import simulation as sim

    clock = _Clock(reads=6)
    monkeypatch.setattr(solver, "time", SimpleNamespace(monotonic=clock.solver))
    fake = SimpleNamespace(monotonic=clock.tuning, perf_counter=time.perf_counter)
    monkeypatch.setattr(loop_tuning, "time", fake)
    monkeypatch.setattr(sim, "time", fake)
    searches: list[str] = []
    real_grid = sim.grid

    def grid(*args: Any, **kwargs: Any) -> sim.Grid:
        try:
            found = real_grid(*args, **kwargs)
        except sim.OutOfTimeError:
            searches.append("out of time")
            raise
        searches.append("found")
        return found

    monkeypatch.setattr(sim, "grid", grid)
    result = _first_order_pi_tuned()
    assert result.status == "timeout", result.message
    assert result.solver.starts == 1 and result.solver.starts_converged == 0
    assert result.solver.exchange_rounds == 1 and result.solver.iterations == 5
    # AMIGO's and SIMC's grids (the first start is AMIGO's design: its grid is reused)
    assert searches == ["found", "found", "out of time"]


def test_no_stabilising_search_after_the_deadline(monkeypatch: pytest.MonkeyPatch) -> None:
    # 1.4·e^{-0.049s}/(s - 1): no rule covers an unstable plant, so the gains' sign is
    # searched for (Nelder–Mead on the rightmost root, up to 1200 evaluations a sign); with
    # the deadline passed, none
    plant = {"num": [1.4], "den": [1.0, -1.0], "delay": 0.04916072360248807}
    request = loop_request(plant, {"form": "pid", "Tf": 0.0024580361801244035}, 1.4)
    system = tuner.TuneRequest.model_validate(request).system
    evaluations: list[dict[str, float]] = []
    real = loop_tuning._abscissa

    def counted(system: Any, gains: dict[str, float]) -> float:
        evaluations.append(gains)
        return real(system, gains)

    monkeypatch.setattr(loop_tuning, "_abscissa", counted)
    _, found = loop_tuning.side(system, deadline=time.monotonic())
    assert found is None and not evaluations
    _, found = loop_tuning.side(system)
    assert found is not None and evaluations


def test_a_loop_solve_is_capped_by_the_request_s_budget_alone() -> None:
    # a stiff PID's solve on its optimum's fine grid takes longer than IPOPT's 5 s
    # per-solve cap of the other families (1.22·e^{-16.6s}/s, PID Tf 0.05: 22 iterations of
    # ~0.5-0.8 s); cut there, every start was abandoned. Its NLP asks for no cap below the
    # largest budget: the request's deadline stops it (tuner.solver's iteration callback)
    from tuner.solver import IPOPT_OPTIONS
    from tuner.vocabulary import Options

    plant = {"num": [1.0], "den": [1.0, 1.0], "delay": 1.0}
    request = tuner.TuneRequest.model_validate(loop_request(plant, {"form": "pi"}, MS))
    tuning = loop_tuning._Tuning(request)
    start = {"kp": 0.3, "ki": 0.3}
    form = tuning.formulation(start, tuning.grid_for(start))
    x0 = form.x_of_gains(tuning.loop.gains_of(start, tuning.system.controller))
    spec = form.build(tuple(len(s) for s in form.initial_sets(x0)))
    largest = max(m.le for m in Options.model_fields["max_wall_time"].metadata if hasattr(m, "le"))
    assert (IPOPT_OPTIONS | spec.options)["ipopt.max_wall_time"] > largest
