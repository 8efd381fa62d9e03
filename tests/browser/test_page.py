"""The web page at / in a real browser: the worked example tunes and shows its gains and
plots, a bad field shows the service's message beside it, a sweep plots its curve, the jobs
list follows a job to its results, the API key goes with each request, and no request leaves
the service's origin. The numbers on the page are checked against the API's own answer to
the same request (the page must show what the service computed), and the sweep against a
property no rendering can fake: a looser limit never gives a worse optimum."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
from selenium import webdriver
from selenium.webdriver.common.by import By
from selenium.webdriver.remote.webelement import WebElement
from selenium.webdriver.support.ui import Select, WebDriverWait

from tests.browser.conftest import KEY
from tuner.systems import FAMILIES

DRIVE = FAMILIES["drive"].example()


def open_page(browser: webdriver.Chrome, url: str) -> None:
    browser.get(url + "/")
    WebDriverWait(browser, 10).until(lambda b: b.find_elements(By.NAME, "system.tau"))


def field(browser: webdriver.Chrome, name: str) -> WebElement:
    return browser.find_element(By.CSS_SELECTOR, f'[name="{name}"]')


def type_into(browser: webdriver.Chrome, name: str, text: str) -> None:
    box = field(browser, name)
    box.clear()
    box.send_keys(text)


def press_and_wait(browser: webdriver.Chrome, button: str, until: str, timeout: float = 60) -> None:
    """Press a button and wait for a CSS selector to appear in #result."""
    browser.find_element(By.ID, button).click()
    WebDriverWait(browser, timeout).until(
        lambda b: (
            b.find_elements(By.CSS_SELECTOR, f"#result {until}")
            or b.find_elements(By.CSS_SELECTOR, "#result .problem")
        )
    )


def status(browser: webdriver.Chrome) -> str:
    return str(browser.find_element(By.CSS_SELECTOR, "#result h2 .status").text)


def table_after(browser: webdriver.Chrome, heading: str) -> list[list[str]]:
    """The rows (cells' text) of the table after the #result heading ``heading``."""
    rows = browser.execute_script(
        """const h = [...document.querySelectorAll('#result h3')]
             .find((e) => e.textContent.startsWith(arguments[0]));
           return [...h.nextElementSibling.querySelectorAll('tr')].slice(1)
             .map((r) => [...r.cells].map((c) => c.textContent));""",
        heading,
    )
    return [list(map(str, row)) for row in rows]


def test_the_drive_example_tunes_and_shows_its_optimum_and_plots(
    site: str, browser: webdriver.Chrome
) -> None:
    open_page(browser, site)
    # the first family's worked example is in the fields on first load
    assert field(browser, "system.type").get_attribute("value") == "drive"
    assert float(field(browser, "system.tau").get_attribute("value")) == DRIVE["system"]["tau"]
    assert float(field(browser, "constraints.M_d").get_attribute("value")) == 1.3
    press_and_wait(browser, "tune", "h2 .status")
    assert status(browser) == "optimal"

    answer = httpx.post(f"{site}/v1/tune", json=DRIVE, timeout=60).json()
    shown = {name: float(value) for name, value in table_after(browser, "Gains")}
    assert shown.keys() == answer["gains"].keys()
    for name, value in answer["gains"].items():  # the page prints 7 significant digits
        assert shown[name] == pytest.approx(value, rel=1e-6)
    constraints = {row[0]: row for row in table_after(browser, "Constraints")}
    assert constraints["oscillation index M"][4] == "yes"  # active
    price = {c["name"]: c["shadow_price"] for c in answer["constraints"]}
    assert float(constraints["oscillation index M"][6]) == pytest.approx(
        price["oscillation index M"], rel=1e-6
    )
    checks = {row[0]: row[1] for row in table_after(browser, "Verification")}
    assert checks["optimality"] == "yes" and len(checks) == len(answer["verification"]["checks"])

    # a plot per series (the sine program and the step with their control signals, the
    # frequency response), each drawn from the series' points, and the stability region
    WebDriverWait(browser, 10).until(
        lambda b: "Stability region" in b.find_element(By.ID, "result").text
    )
    captions = [e.text for e in browser.find_elements(By.CSS_SELECTOR, "#result figcaption")]
    assert captions[:2] == ["Sine program", "Sine program: psi"]
    assert "Frequency response" in captions and "Stability region and the tuned point" in captions
    series = answer["verification"]["series"]
    first = browser.find_element(By.CSS_SELECTOR, "#result svg polyline")
    assert len(first.get_attribute("points").split()) == len(series["sine"]["t"])
    limit = browser.find_elements(By.XPATH, "//*[local-name()='text'][.='oscillation index M']")
    assert limit, "the frequency response draws the M_d line"
    if os.environ.get("TUNER_SCREENSHOT"):  # the README's picture: TUNER_SCREENSHOT=docs/page.png
        browser.set_window_size(1400, 2400)
        browser.save_screenshot(os.environ["TUNER_SCREENSHOT"])
        browser.set_window_size(1400, 3400)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_each_worked_example_fills_the_form_and_reads_back_unchanged(
    site: str, browser: webdriver.Chrome, family: str
) -> None:
    """The form is built from the schema alone: every family's example, put in its fields,
    is the request the page would send."""
    open_page(browser, site)
    Select(browser.find_element(By.ID, "example")).select_by_value(family)
    assert field(browser, "system.type").get_attribute("value") == family
    assert browser.execute_script("return tuneRequest();") == FAMILIES[family].example()


def test_a_bad_field_shows_the_services_message_beside_it(
    site: str, browser: webdriver.Chrome
) -> None:
    open_page(browser, site)
    type_into(browser, "system.tau", "-0.05")
    type_into(browser, "constraints.M_d", "high")
    press_and_wait(browser, "tune", ".problem")
    body = {**DRIVE, "system": {**DRIVE["system"], "tau": -0.05}}
    body["constraints"] = {**DRIVE["constraints"], "M_d": "high"}
    problem = httpx.post(f"{site}/v1/tune", json=body, timeout=60).json()
    expected = {e["path"].removeprefix("body."): e["message"] for e in problem["errors"]}
    assert set(expected) == {"system.tau", "constraints.M_d"}
    for name, message in expected.items():
        box = field(browser, name)
        assert box.get_attribute("aria-invalid") == "true"
        beside = box.find_element(By.XPATH, "./ancestor::label[1]//*[@class='field-error']")
        assert beside.text == message
    # a sweep of that request names the same field: in its base, at each value
    type_into(browser, "constraints.M_d", "1.3")
    type_into(browser, "path", "constraints.M_d")
    type_into(browser, "values", "1.2, 1.4")
    press_and_wait(browser, "sweep", ".problem")
    beside = field(browser, "system.tau").find_element(
        By.XPATH, "./ancestor::label[1]//*[@class='field-error']"
    )
    assert beside.text == "Input should be greater than 0 (at {'constraints.M_d': 1.2})"
    # mended, the same request tunes: the messages go
    type_into(browser, "system.tau", "0.05")
    type_into(browser, "constraints.M_d", "1.3")
    press_and_wait(browser, "tune", "h2 .status")
    assert status(browser) == "optimal"
    assert not browser.find_elements(By.CSS_SELECTOR, ".field-error")


def test_the_loops_gains_analyze_with_nyquist_and_the_ms_circle(
    site: str, browser: webdriver.Chrome
) -> None:
    open_page(browser, site)
    Select(browser.find_element(By.ID, "example")).select_by_value("loop")
    gains = {"kp": 0.6, "ki": 0.65, "kd": 0.2}  # near the example's optimum (Ms 1.4)
    for name, value in gains.items():
        type_into(browser, f"gains.{name}", str(value))
    press_and_wait(browser, "analyze", "h2 .status")
    assert status(browser) == "stable"
    example = FAMILIES["loop"].example()
    body = {k: example[k] for k in ("system", "objective", "constraints")} | {"gains": gains}
    answer = httpx.post(f"{site}/v1/analyze", json=body, timeout=60).json()
    shown = {row[0]: float(row[1]) for row in table_after(browser, "Constraints")}
    measured = {c["name"]: c["value"] for c in answer["constraints"]}
    assert shown["Ms"] == pytest.approx(measured["Ms"], rel=1e-6)
    nyquist = browser.find_element(
        By.XPATH, "//figure[starts-with(figcaption, 'Nyquist')]//*[local-name()='svg']"
    )
    (circle,) = nyquist.find_elements(By.CSS_SELECTOR, "ellipse")
    rx, ry = (float(circle.get_attribute(a)) for a in ("rx", "ry"))
    assert rx == pytest.approx(ry, rel=1e-9)  # a circle: the axes are to the same scale
    # its radius is 1/Ms in the plot's units: the Re axis spans 4 over the axes' width
    frame = nyquist.find_element(By.CSS_SELECTOR, "rect.axis")
    assert rx / float(frame.get_attribute("width")) * 4 == pytest.approx(1 / 1.4, rel=1e-9)


def test_a_sweep_plots_the_optimum_against_a_limit(site: str, browser: webdriver.Chrome) -> None:
    open_page(browser, site)
    type_into(browser, "path", "constraints.M_d")
    type_into(browser, "values", "1.1, 1.3, 1.6")
    press_and_wait(browser, "sweep", "svg")
    rows = browser.execute_script(
        "return [...document.querySelectorAll('#result table tr')].slice(1)"
        ".map((r) => [...r.cells].map((c) => c.textContent));"
    )
    assert [float(r[0]) for r in rows] == [1.1, 1.3, 1.6]
    assert [r[1] for r in rows] == ["optimal"] * 3
    objective = [float(r[2]) for r in rows]
    # a looser oscillation limit leaves more designs: the optimum can only fall
    assert objective[0] > objective[1] > objective[2]
    markers = browser.find_elements(By.CSS_SELECTOR, "#result svg circle")
    assert len(markers) == 3
    heights = [float(m.get_attribute("cy")) for m in markers]  # SVG y grows downwards
    assert heights == sorted(heights)


def requested_urls(browser: webdriver.Chrome) -> list[str]:
    """The URLs the browser has asked for since the last call (its network log)."""
    urls = []
    for entry in browser.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(str(message["params"]["request"]["url"]))
    return urls


def test_the_api_docs_load_from_the_service_alone(site: str, browser: webdriver.Chrome) -> None:
    open_page(browser, site)
    browser.find_element(By.LINK_TEXT, "API docs").click()
    WebDriverWait(browser, 10).until(
        lambda b: b.find_elements(By.XPATH, "//*[contains(@class, 'opblock-summary-path')]")
    )
    paths = {e.text for e in browser.find_elements(By.CSS_SELECTOR, ".opblock-summary-path")}
    assert {"/v1/tune", "/v1/jobs", "/v1/tradeoff"} <= paths
    origin = urlsplit(site).netloc
    urls = requested_urls(browser)
    assert any("/static/swagger/" in u for u in urls)
    assert all(urlsplit(u).scheme == "data" or urlsplit(u).netloc == origin for u in urls), urls


def test_no_request_leaves_the_services_origin(site: str, browser: webdriver.Chrome) -> None:
    open_page(browser, site)
    press_and_wait(browser, "tune", "h2 .status")
    WebDriverWait(browser, 10).until(lambda b: "Stability region" in b.page_source)
    requested = requested_urls(browser)
    origin = urlsplit(site)
    assert any(u.endswith("/v1/tune") for u in requested)
    assert any("/static/" in u for u in requested)
    for url in requested:
        parts = urlsplit(url)
        assert parts.scheme in ("data", "blob") or parts.netloc == origin.netloc, url
    policy = httpx.get(site + "/").headers["content-security-policy"]
    assert "default-src 'self'" in policy
    refused = [e for e in browser.get_log("browser") if "Refused to" in e["message"]]
    assert not refused, refused  # nor one the policy stopped


def test_a_job_runs_to_its_results_and_downloads_as_ndjson(
    site: str, browser: webdriver.Chrome, downloads: Path
) -> None:
    open_page(browser, site)
    type_into(browser, "objective.omega", "5")
    browser.find_element(By.ID, "submit-job").click()
    WebDriverWait(browser, 10).until(lambda b: "queued" in b.find_element(By.ID, "result").text)
    job = browser.find_element(By.ID, "result").text.split()[1]
    row = f'#job-list tr[data-job="{job}"]'
    WebDriverWait(browser, 60).until(  # the list polls while a job runs
        lambda b: b.find_elements(By.CSS_SELECTOR, f"{row} .status-done")
    )
    assert browser.find_element(By.CSS_SELECTOR, f"{row} progress").get_attribute("value") == "1"
    browser.find_element(By.XPATH, f"//tr[@data-job='{job}']//button[.='results']").click()
    WebDriverWait(browser, 10).until(lambda b: "open" in b.find_element(By.ID, "result").text)
    item = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "#result tr:nth-child(2) td")]
    assert item[:2] == ["0", "optimal"]
    stored = httpx.get(f"{site}/v1/jobs/{job}/results").json()["items"][0]["result"]
    assert float(item[2]) == pytest.approx(stored["objective"]["value"], rel=1e-6)
    # the item opens as a whole result
    browser.find_element(By.XPATH, "//*[@id='result']//button[.='open']").click()
    WebDriverWait(browser, 10).until(lambda b: b.find_elements(By.CSS_SELECTOR, "#result svg"))
    assert status(browser) == "optimal"

    browser.find_element(By.XPATH, f"//tr[@data-job='{job}']//button[.='NDJSON']").click()
    saved = downloads / f"job-{job}.ndjson"
    for _ in range(100):
        if saved.exists():
            break
        time.sleep(0.1)
    lines = [json.loads(line) for line in saved.read_text().splitlines()]
    assert [line["index"] for line in lines] == [0]
    assert lines[0]["result"]["objective"]["value"] == stored["objective"]["value"]


def test_the_api_key_goes_with_each_request_and_stays_in_the_session(
    keyed_site: str, browser: webdriver.Chrome
) -> None:
    open_page(browser, keyed_site)
    browser.execute_script("sessionStorage.clear(); localStorage.clear();")
    press_and_wait(browser, "tune", ".problem")
    assert "needs an API key" in browser.find_element(By.ID, "result").text
    key = browser.find_element(By.ID, "api-key")
    key.send_keys(KEY + "\t")  # leaving the field commits it
    press_and_wait(browser, "tune", "h2 .status")
    assert status(browser) == "optimal"
    stored: dict[str, Any] = browser.execute_script(
        "return {session: sessionStorage.getItem('tuner.api-key'), local: localStorage.length};"
    )
    assert stored == {"session": KEY, "local": 0}
    open_page(browser, keyed_site)  # a reload in the same session keeps it
    assert browser.find_element(By.ID, "api-key").get_attribute("value") == KEY
