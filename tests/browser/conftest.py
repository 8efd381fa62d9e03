"""The web page in a real headless Chromium: Debian's ``chromium`` and ``chromium-driver``
(``.ci/run`` installs them when missing), driven by selenium, against the app served on
loopback with a local worker process for the jobs."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service

from api.app import create_app
from api.settings import Settings
from tests.api.servers import serving

KEY = "page-test-key"


def _binary(*names: str) -> str:
    for name in names:
        if found := shutil.which(name):
            return found
    raise RuntimeError(
        f"no {' or '.join(names)} on PATH: install Debian's chromium and chromium-driver "
        "(apt-get install chromium chromium-driver; .ci/run does it)"
    )


@pytest.fixture(scope="session")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """An open service, as the README's first command serves it (one worker process)."""
    app = create_app(tmp_path_factory.mktemp("page"), workers=1, settings=Settings(sync_workers=1))
    with serving(app) as url:
        yield url


@pytest.fixture(scope="session")
def keyed_site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A service with an API key."""
    settings = Settings(api_keys=frozenset({KEY}), sync_workers=1)
    with serving(create_app(tmp_path_factory.mktemp("keyed"), workers=0, settings=settings)) as url:
        yield url


@pytest.fixture(scope="session")
def downloads(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="session")
def chrome(downloads: Path) -> Iterator[webdriver.Chrome]:
    options = webdriver.ChromeOptions()
    options.binary_location = _binary("chromium", "chromium-browser")
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage"):
        options.add_argument(argument)
    options.add_argument("--window-size=1400,3400")
    options.add_experimental_option("prefs", {"download.default_directory": str(downloads)})
    options.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(_binary("chromedriver")))
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture()
def browser(chrome: webdriver.Chrome) -> webdriver.Chrome:
    """The session's browser with no page or logs of an earlier test (its storage is the
    origin's: a test that relies on it clears it)."""
    chrome.get("about:blank")
    chrome.get_log("performance")
    chrome.get_log("browser")
    return chrome
