"""The dashboard in a real browser: headless Debian Chromium driven by Selenium through
the OS's chromedriver (no driver or browser download), against real ``cef-api`` and
``cef-worker`` processes on the embedded default (SQLite database and broker).

Enter the key, see a bad spec refused field by field, submit a campaign and cancel
another, watch the first finish in the list, open its page (summary table, figures,
plans), download a placement CSV and a bundle file and compare them with the API's.

``scripts/ensure-test-tools.sh`` (run by ``make test``) installs chromium and
chromium-driver; without them the test is skipped, except under CI (``CI=true``), where a
skip fails the run (tests/conftest.py). ``CEF_SCREENSHOT=1`` saves ``docs/dashboard.png`` (the list) and
``docs/dashboard-campaign.png`` (a campaign's page)."""

from __future__ import annotations

import base64
import copy
import json
import os
import time
from pathlib import Path

import httpx
import pytest

from services.launcher import ROOT, LocalService

from .conftest import SHARD_MOTIONS, TINY_SPEC

pytestmark = pytest.mark.integration

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
_missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
if _missing:
    pytest.skip(f"no {' and '.join(_missing)} (scripts/ensure-test-tools.sh installs chromium and chromium-driver)",
                allow_module_level=True)
from selenium import webdriver  # noqa: E402  (the test extra, locked: a hard dependency)
from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support import expected_conditions as EC  # noqa: E402
from selenium.webdriver.support.ui import Select, WebDriverWait  # noqa: E402

LAUNCH_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", "--window-size=1440,1000"]
CAMPAIGN_TIMEOUT = 120


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    data = tmp_path_factory.mktemp("dashboard")
    env = {"CEF_DATA_DIR": str(data), "CEF_DATABASE_URL": "", "CEF_BROKER_URL": "",
           "CEF_SHARD_MOTIONS": SHARD_MOTIONS, "CEF_BROKER_POLL_INTERVAL": "0.1"}
    with LocalService(env, workers=1, log_dir=data / "logs") as svc:
        svc.key = (data / "api-key").read_text().strip()
        yield svc


@pytest.fixture(scope="module")
def downloads(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="module")
def browser(tmp_path_factory, downloads):
    assert not _missing, f"{', '.join(_missing)} missing: run scripts/ensure-test-tools.sh (make test does)"
    mp = pytest.MonkeyPatch()
    # The driver path is given, so Selenium Manager is skipped; if it ever ran, this makes it fail loudly.
    mp.setenv("SE_MANAGER_PATH", "/nonexistent/selenium-manager")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in [*LAUNCH_FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"]:
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    options.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                              "download.prompt_for_download": False})
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    try:
        yield driver
    finally:
        driver.quit()
        mp.undo()


def _downloaded(folder: Path, name: str, timeout: float = 20) -> bytes:
    path = folder / name
    deadline = time.monotonic() + timeout
    while not path.exists() or any(folder.glob("*.crdownload")):
        assert time.monotonic() < deadline, f"{name} not downloaded; have {sorted(p.name for p in folder.iterdir())}"
        time.sleep(0.1)
    return path.read_bytes()


def _row(driver, campaign_id: str):
    return driver.find_element(By.CSS_SELECTOR, f'#campaigns tr[data-id="{campaign_id}"]')


def _status(driver, campaign_id: str) -> str | None:
    """The status a campaign's row shows, read in one step (the list is redrawn as it polls)."""
    return driver.execute_script("const row = document.querySelector(`#campaigns tr[data-id='${arguments[0]}']`);"
                                 "return row && row.dataset.status;", campaign_id)


def _submit(driver, wait, spec) -> None:
    text = driver.find_element(By.ID, "spec")
    text.clear()
    # As the page's own default is laid out: a top-level field a line.
    text.send_keys("{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in spec.items()) + "\n}")
    driver.find_element(By.ID, "submit").click()


def _screenshot(driver, name: str) -> None:
    """The whole page at 1440 px wide (at least 800 high) into docs/NAME."""
    def size(height: int) -> None:
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                               {"width": 1440, "height": height, "deviceScaleFactor": 1, "mobile": False})

    size(800)
    size(min(driver.execute_script("return document.documentElement.scrollHeight"), 4000))
    driver.execute_script("window.scrollTo(0, 0)")
    time.sleep(0.3)  # re-layout at the new size
    png = driver.execute_cdp_cmd("Page.captureScreenshot", {"format": "png"})["data"]
    (ROOT / "docs" / name).write_bytes(base64.b64decode(png))
    driver.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})


def test_dashboard_in_chromium(service, browser, downloads):
    wait = WebDriverWait(browser, 15, ignored_exceptions=(NoSuchElementException, StaleElementReferenceException))
    api = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {service.key}"}, timeout=30)

    browser.get(service.url + "/")
    # No key yet: the page loads, its first data call is refused and it asks for one.
    wait.until(EC.visibility_of_element_located((By.ID, "banner")))
    assert "API key" in browser.find_element(By.ID, "banner").text
    assert browser.find_element(By.ID, "key-state").text == "no key"

    browser.find_element(By.ID, "api-key").send_keys(service.key)
    browser.find_element(By.ID, "save-key").click()
    assert browser.find_element(By.ID, "key-state").text == f"key …{service.key[-4:]}"
    wait.until(EC.text_to_be_present_in_element((By.ID, "campaigns-count"), "No campaigns yet"))
    assert browser.execute_script("return localStorage.getItem('cef-api-key')") == service.key
    assert not browser.find_element(By.ID, "banner").is_displayed()
    browser.execute_script("window.notReloaded = true")  # gone if anything reloads the page

    # A bad spec: the API's 422 shown field by field, nothing queued.
    bad = copy.deepcopy(TINY_SPEC)
    bad["motion_set"]["grid"] = 17
    _submit(browser, wait, bad)
    error = wait.until(EC.visibility_of_element_located((By.CSS_SELECTOR, "#submit-result .error-row")))
    assert "HTTP 422" in browser.find_element(By.CSS_SELECTOR, "#submit-result .errors p").text
    assert error.find_element(By.CSS_SELECTOR, ".error-field").text == "motion_set.grid"
    assert "power of two" in error.find_element(By.CSS_SELECTOR, ".error-allowed").text
    assert api.get("/v1/campaigns").json()["total"] == 0

    _submit(browser, wait, TINY_SPEC)
    first = wait.until(EC.visibility_of_element_located((By.ID, "submitted-link"))).get_attribute("href").rsplit("/", 1)[1]
    seen = {wait.until(lambda d: _status(d, first))}  # the list shows it at once, in flight

    # A second one (queued behind the first on the one worker) is cancelled from the list.
    other = copy.deepcopy(TINY_SPEC)
    other["seed"] = 4
    _submit(browser, wait, other)
    wait.until(lambda d: d.find_element(By.ID, "submitted-link").get_attribute("href").rsplit("/", 1)[1] != first)
    second = browser.find_element(By.ID, "submitted-link").get_attribute("href").rsplit("/", 1)[1]
    wait.until(lambda d: _row(d, second).find_element(By.CSS_SELECTOR, "button.cancel").click() or True)
    wait.until(lambda d: _status(d, second) == "cancelled")
    assert api.get(f"/v1/campaigns/{second}").json()["status"] == "cancelled"

    # The list follows the first campaign to the end by itself (no reload).
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT
    while (status := _status(browser, first)) != "succeeded":
        seen.add(status)
        assert status in ("queued", "running"), api.get(f"/v1/campaigns/{first}").json()
        assert time.monotonic() < deadline, f"campaign still {status} after {CAMPAIGN_TIMEOUT} s"
        time.sleep(0.2)
    assert seen & {"queued", "running"}, "the list never showed the campaign in flight"
    assert browser.execute_script("return window.notReloaded") is True
    wait.until(lambda d: _row(d, first).find_element(By.CSS_SELECTOR, ".bar-caption").text == "done")
    if os.environ.get("CEF_SCREENSHOT") == "1":
        browser.find_element(By.ID, "example").click()
        _screenshot(browser, "dashboard.png")

    # Its page: summary per density from /sdc, /fit, /sil; the report's figures.
    wait.until(lambda d: _row(d, first).find_element(By.CSS_SELECTOR, "a.id-link").click() or True)
    rows = WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#summary-table tbody tr"))
    sil, sdc = api.get(f"/v1/campaigns/{first}/sil").json(), api.get(f"/v1/campaigns/{first}/sdc").json()
    assert [r.get_attribute("data-density") for r in rows] == list(sil["densities"]) == TINY_SPEC["environments"]["densities"]
    for r in rows:
        label = r.get_attribute("data-density")
        cells = r.find_elements(By.TAG_NAME, "td")
        assert cells[2].text == f"SIL {sil['densities'][label]}"
        assert cells[3].text == f"{sdc['densities'][label]['fi_runs']:,}"
        assert "[" in cells[0].text and "[" in cells[1].text  # estimate [ci_low, ci_high]
    report_html = api.get(f"/v1/campaigns/{first}/report.html").text
    figures = WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#figures .figure img"))
    assert len(figures) == report_html.count("<figure>") >= 3
    wait.until(lambda d: all(d.execute_script("return arguments[0].complete && arguments[0].naturalWidth", img) for img in figures))
    captions = [f.text for f in browser.find_elements(By.CSS_SELECTOR, "#figures figcaption")]
    assert any(c.startswith("CEF distribution") for c in captions) and "Selective mitigation, D2" in captions
    assert browser.find_elements(By.CSS_SELECTOR, "#plans tbody tr")

    # Placement: heuristic + budget → the API's CSV, saved by the browser.
    Select(wait.until(EC.element_to_be_clickable((By.ID, "placement-density")))).select_by_value("D2")
    Select(browser.find_element(By.ID, "placement-heuristic")).select_by_value("cef")
    budget = browser.find_element(By.ID, "placement-budget")
    budget.clear()
    budget.send_keys("0.2")
    browser.find_element(By.ID, "placement-download").click()
    csv = _downloaded(downloads, "placement-D2-cef.csv")
    expected = api.get(f"/v1/campaigns/{first}/placement", params={"budget": 0.2, "heuristic": "cef", "density": "D2", "format": "csv"})
    assert csv == expected.content
    lines = csv.decode().splitlines()
    assert lines[0] == "motion,address,bits,fit" and len(lines) > 1
    assert sum(int(line.split(",")[2]) for line in lines[1:]) == int(expected.headers["X-Protected-Bits"])
    summary = wait.until(EC.visibility_of_element_located((By.ID, "placement-summary"))).text
    assert f"{len(lines) - 1:,} structures" in summary and f"{int(expected.headers['X-Protected-Bits']):,} protected bits" in summary

    # The bundle: every file listed, one downloaded byte for byte.
    listed = [li.get_attribute("data-name") for li in browser.find_elements(By.CSS_SELECTOR, "#file-list li")]
    assert listed == api.get(f"/v1/campaigns/{first}").json()["files"]
    browser.find_element(By.CSS_SELECTOR, '#file-list li[data-name="report.json"] button').click()
    assert _downloaded(downloads, "report.json") == api.get(f"/v1/campaigns/{first}/files/report.json").content
    if os.environ.get("CEF_SCREENSHOT") == "1":
        _screenshot(browser, "dashboard-campaign.png")

    # Forgetting the key: the next data call is refused again and the page asks for it.
    browser.find_element(By.ID, "forget-key").click()
    wait.until(EC.visibility_of_element_located((By.ID, "banner")))
    assert browser.execute_script("return localStorage.getItem('cef-api-key')") is None
    # No script error on the way (refused calls, 4xx, are expected and logged by Chromium too).
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "status of 4" not in e["message"]]
    assert not errors, errors


def test_study_in_chromium(service, browser, downloads):
    """A study (SPEC §14) of the campaign above and a uniform one, submitted with the form:
    listed with its progress, followed to the end, its comparison table and figures."""
    api = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {service.key}"}, timeout=30)
    assert api.get("/v1/studies").status_code == 200
    wait = WebDriverWait(browser, 15, ignored_exceptions=(NoSuchElementException, StaleElementReferenceException))
    browser.get(service.url + "/#/")
    browser.execute_script("localStorage.setItem('cef-api-key', arguments[0]); location.reload()", service.key)
    # The form offers studies once the API has them; its example is the study we want.
    wait.until(EC.visibility_of_element_located((By.CSS_SELECTOR, '#kind-switch button[data-kind="study"]'))).click()
    wait.until(EC.text_to_be_present_in_element((By.ID, "submit"), "Submit study"))
    base = copy.deepcopy(TINY_SPEC)
    base.pop("mode")
    example = json.loads(browser.find_element(By.ID, "spec").get_attribute("value"))
    assert example == {"name": "modes", "base": base, "axes": {"mode": ["cef-aware", "uniform"]}}
    browser.find_element(By.ID, "submit").click()
    link = wait.until(EC.visibility_of_element_located((By.ID, "submitted-link"))).get_attribute("href")
    assert "#/studies/" in link
    study = link.rsplit("/", 1)[1]
    row = f'#studies tr[data-id="{study}"]'
    wait.until(lambda d: d.find_element(By.CSS_SELECTOR, row))
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT
    read = "const row = document.querySelector(arguments[0]); return row && row.dataset.status;"
    while (status := browser.execute_script(read, row)) != "succeeded":
        assert status in ("queued", "running"), api.get(f"/v1/studies/{study}").json()
        assert time.monotonic() < deadline, f"study still {status} after {CAMPAIGN_TIMEOUT} s"
        time.sleep(0.2)
    if os.environ.get("CEF_SCREENSHOT") == "1":
        wait.until(lambda d: all(_status(d, c["campaign_id"]) == "succeeded"
                                 for c in api.get(f"/v1/studies/{study}").json()["campaigns"]))
        _screenshot(browser, "dashboard.png")

    wait.until(lambda d: d.find_element(By.CSS_SELECTOR, f"{row} a.id-link").click() or True)
    report = api.get(f"/v1/studies/{study}/report.json").json()
    rows = WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#comparison-table tbody tr"))
    # The table names campaigns by content id; the page links each row to the service's campaign.
    by_axes = {json.dumps(c["axis_values"], sort_keys=True): c["campaign_id"]
               for c in api.get(f"/v1/studies/{study}").json()["campaigns"]}
    assert [(r.get_attribute("data-campaign"), r.get_attribute("data-density")) for r in rows] == [
        (by_axes[json.dumps(t["axes"], sort_keys=True)], t["density"]) for t in report["table"]]
    for r, t in zip(rows, report["table"]):
        assert r.find_elements(By.TAG_NAME, "td")[1].text == t["axes"]["mode"]
    members = browser.find_elements(By.CSS_SELECTOR, "#study-campaigns tbody tr")
    assert [m.get_attribute("data-id") for m in members] == [c["campaign_id"] for c in api.get(f"/v1/studies/{study}").json()["campaigns"]]
    report_html = api.get(f"/v1/studies/{study}/report.html").text
    figures = WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#study-figures .figure img"))
    assert len(figures) == report_html.count("<svg") > 0
    wait.until(lambda d: all(d.execute_script("return arguments[0].complete && arguments[0].naturalWidth", img) for img in figures))
    browser.find_element(By.CSS_SELECTOR, '#study-files li[data-name="table.csv"] button').click()
    assert _downloaded(downloads, "table.csv") == api.get(f"/v1/studies/{study}/table.csv").content
    if os.environ.get("CEF_SCREENSHOT") == "1":
        _screenshot(browser, "dashboard-study.png")
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "status of 4" not in e["message"]]
    assert not errors, errors


def test_mcu_campaign_page_in_chromium(service, browser):
    """An mcu campaign's page (SPEC §15): its fault model and the multi-cell upset section,
    a row per density with the report's single-bit and MCU SIL, a row per density × size."""
    api = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {service.key}"}, timeout=30)
    spec = {**copy.deepcopy(TINY_SPEC), "seed": 9,
            "fault_model": {"kind": "mcu", "sizes": {"1": 0.9, "2": 0.08, "3": 0.02}, "interleave": 2}}
    created = api.post("/v1/campaigns", json=spec)
    assert created.status_code == 202, created.text
    campaign = created.json()["id"]
    deadline = time.monotonic() + CAMPAIGN_TIMEOUT
    while (status := api.get(f"/v1/campaigns/{campaign}").json()["status"]) != "succeeded":
        assert status in ("queued", "running") and time.monotonic() < deadline, status
        time.sleep(0.5)
    browser.get(service.url + "/")
    if browser.execute_script("return localStorage.getItem('cef-api-key')") is None:
        browser.find_element(By.ID, "api-key").send_keys(service.key)
        browser.find_element(By.ID, "save-key").click()
    browser.get(f"{service.url}/#/campaigns/{campaign}")
    rows = WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#mcu-comparison tbody tr"))
    report = api.get(f"/v1/campaigns/{campaign}/files/report.json").json()
    assert "sizes 1: 90 %, 2: 8 %, 3: 2 % · interleave 2" in browser.find_element(By.ID, "mcu-fault-model").text
    assert [r.get_attribute("data-density") for r in rows] == TINY_SPEC["environments"]["densities"]
    for r in rows:
        m = report["densities"][r.get_attribute("data-density")]["mcu"]
        cells = r.find_elements(By.TAG_NAME, "td")
        assert (cells[2].text, cells[3].text) == (f"{m['single_bit']['sil']:,}", f"{m['sil']:,}")
        assert cells[9].text == f"{m['fi_runs_phase1']:,}"
    sizes = browser.find_elements(By.CSS_SELECTOR, "#mcu-by-size tbody tr")
    assert len(sizes) == 3 * len(rows)
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "status of 4" not in e["message"]]
    assert not errors, errors
