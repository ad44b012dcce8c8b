"""The web dashboard of `dojo serve`: headless Chromium driven by Selenium against a real
server (start a job through the form, watch it, compare curves, pause, stop; the token), and
gRPC-Web by hand over plain HTTP/1.1, as curl would send it."""

from __future__ import annotations

import http.client
import json
import os
import struct
from pathlib import Path
from typing import Callable, Iterator, TypeVar

import pytest
from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException
from selenium.webdriver.common.by import By
from selenium.webdriver.remote.webdriver import WebDriver
from selenium.webdriver.support.ui import Select, WebDriverWait

from dojo_client import Client, JobState
from dojo_client._proto.dojo.v1 import dojo_pb2 as pb

from browser import (
    CHROMEDRIVER,
    CHROMIUM,
    FIRST,
    SECOND,
    colour_pixels,
    have_browser,
    start_browser,
)
from dojo_server import REPO, DojoServer, copy_server_log
from helpers import MEMORY_LIMIT_MB, TINY_SAC, long_job

TOKEN = "dash-s3cret"

T = TypeVar("T")

if not have_browser():
    if os.environ.get("DOJO_REQUIRE_BROWSER"):
        raise RuntimeError(
            f"{CHROMIUM} or {CHROMEDRIVER} is missing: apt-get install chromium chromium-driver"
        )
    pytest.skip(
        "the dashboard tests need Debian's chromium and chromium-driver "
        "(scripts/test.sh installs them)",
        allow_module_level=True,
    )


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[WebDriver]:
    """A browser for one test."""
    driver = start_browser(tmp_path / "chromium-profile")
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def dash_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DojoServer]:
    """A server without a token, two job slots."""
    data = tmp_path_factory.mktemp("dashboard") / "data"
    srv = DojoServer(data, "--max-jobs", "2", "--memory-limit-mb", str(MEMORY_LIMIT_MB)).start()
    yield srv
    srv.stop()
    copy_server_log(srv, data.parent / "server.log")


@pytest.fixture(scope="module")
def token_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DojoServer]:
    """A server started with --token."""
    data = tmp_path_factory.mktemp("dashboard-token") / "data"
    srv = DojoServer(data, "--token", TOKEN, "--memory-limit-mb", str(MEMORY_LIMIT_MB)).start()
    yield srv
    srv.stop()


def wait_for(driver: WebDriver, what: str, check: Callable[[], T | None], timeout: float = 60) -> T:
    """Polls `check` until it returns something truthy; fails naming `what` and the page's
    error line."""

    def attempt(_: WebDriver) -> T | None:
        try:
            return check()
        except (NoSuchElementException, StaleElementReferenceException):
            return None  # the table is rebuilt every refresh

    try:
        return WebDriverWait(driver, timeout, poll_frequency=0.2).until(attempt)
    except Exception as e:
        error = driver.find_element(By.ID, "error").text
        raise AssertionError(f"timed out waiting for {what}; the page's error: {error!r}") from e


def cell(driver: WebDriver, job_id: str, css: str) -> str:
    """The text of a cell of the job's row."""
    return driver.find_element(By.CSS_SELECTOR, f'tr[data-job="{job_id}"] {css}').text


def click(driver: WebDriver, job_id: str, css: str) -> None:
    """Clicks an element of the job's row (found afresh: rows are rebuilt every refresh)."""
    driver.find_element(By.CSS_SELECTOR, f'tr[data-job="{job_id}"] {css}').click()


def row_ids(driver: WebDriver) -> list[str]:
    """The jobs in the table, in order."""
    rows = driver.find_elements(By.CSS_SELECTOR, "#jobs tbody tr")
    return [r.get_attribute("data-job") or "" for r in rows]


def steps_done(driver: WebDriver, job_id: str) -> int:
    """The steps the job's progress bar shows ("1234 / 40000")."""
    return int(cell(driver, job_id, ".steps").split("/")[0])


def test_start_watch_compare_pause_and_stop(
    dash_server: DojoServer, browser: WebDriver, tmp_path: Path
) -> None:
    with Client(dash_server.address, timeout=60) as client:
        # Another client's job, to compare with the one the form starts.
        other = long_job(client, kind="other")
        sac = next(a for a in client.algorithms() if a.name == "sac")
    browser.get(f"http://{dash_server.address}/")
    wait_for(browser, "the other job's row", lambda: other.job_id in row_ids(browser))
    assert cell(browser, other.job_id, ".state") in ("PENDING", "RUNNING")
    assert browser.find_element(By.ID, "error").is_displayed() is False

    # The form offers what the server lists, and shows the preset of the pair.
    options = "#env option"
    wait_for(browser, "the environments", lambda: browser.find_elements(By.CSS_SELECTOR, options))
    Select(browser.find_element(By.ID, "env")).select_by_value("Pendulum-v1")
    Select(browser.find_element(By.ID, "algo")).select_by_value("sac")
    preset_text = browser.find_element(By.ID, "preset").text
    if "Pendulum-v1" in sac.presets:
        assert preset_text.startswith("Preset of sac for Pendulum-v1")
        shown = json.loads(browser.find_element(By.ID, "hyperparams").get_attribute("value"))
        assert shown == sac.presets["Pendulum-v1"]
    else:
        assert "no preset" in preset_text
    assert '"gamma"' in browser.find_element(By.ID, "defaults").get_attribute("textContent")
    # The environment's parameters are listed from ListEnvironments, with ranges and defaults.
    env_help = browser.find_element(By.ID, "env-params-help").text
    assert "g: " in env_help and "(default 10)" in env_help, env_help

    def fill(field: str, value: str) -> None:
        element = browser.find_element(By.ID, field)
        element.clear()
        element.send_keys(value)

    fill("hyperparams", json.dumps({**TINY_SAC, "learning_starts": 200}))
    fill("total-steps", "500000")
    fill("seed", "7")
    fill("name", "dash-sac")
    fill("labels", "via=dashboard, team=rl")
    fill("env-params", '{"g": 9.81}')
    fill("eval-every", "1000")
    fill("eval-episodes", "2")
    browser.find_element(By.ID, "start").click()

    def started() -> str | None:
        ids = [i for i in row_ids(browser) if i != other.job_id]
        return ids[0] if ids and cell(browser, ids[0], "td:nth-child(3)") == "dash-sac" else None

    job_id = wait_for(browser, "the started job's row", started)
    assert "Started " + job_id in browser.find_element(By.ID, "notice").text
    with Client(dash_server.address) as client:
        spec = client.get_job(job_id).spec
    assert (spec.algo, spec.env, spec.total_steps, spec.seed) == ("sac", "Pendulum-v1", 500000, 7)
    assert spec.hyperparams["net_arch"] == [32, 32]
    assert spec.labels == {"via": "dashboard", "team": "rl"}
    assert spec.env_params == {"g": 9.81}
    assert (spec.eval_every_steps, spec.eval_episodes) == (1000, 2)
    assert cell(browser, job_id, ".labels") == "team=rl, via=dashboard"  # sorted by key

    # Progress advances while the table refreshes.
    first = wait_for(browser, "progress", lambda: steps_done(browser, job_id))
    wait_for(browser, "more progress", lambda: steps_done(browser, job_id) > first)
    assert cell(browser, job_id, ".steps").endswith(" / 500000")
    assert cell(browser, job_id, ".state") == "RUNNING"

    # No curve before ticking; one colour a job after.
    assert colour_pixels(browser, FIRST) == 0 and colour_pixels(browser, SECOND) == 0
    click(browser, job_id, ".pick")
    click(browser, other.job_id, ".pick")
    wait_for(
        browser,
        "both curves",
        lambda: colour_pixels(browser, FIRST) > 300 and colour_pixels(browser, SECOND) > 300,
    )
    legend = browser.find_element(By.ID, "legend").text
    assert f"{job_id} dash-sac (sac on Pendulum-v1)" in legend and other.job_id in legend
    (tmp_path / "curves.png").write_bytes(browser.find_element(By.ID, "curves").screenshot_as_png)
    # Unticking removes a job's curve.
    click(browser, other.job_id, ".pick")
    wait_for(browser, "the second curve gone", lambda: colour_pixels(browser, SECOND) == 0)
    assert colour_pixels(browser, FIRST) > 300

    # Pause and resume the other job, stop the form's job, with the buttons.
    click(browser, other.job_id, ".pause")
    wait_for(browser, "PAUSED", lambda: cell(browser, other.job_id, ".state") == "PAUSED")
    click(browser, other.job_id, ".resume")
    wait_for(browser, "RUNNING again", lambda: cell(browser, other.job_id, ".state") == "RUNNING")
    click(browser, job_id, ".stop")
    wait_for(browser, "STOPPED", lambda: cell(browser, job_id, ".state") == "STOPPED")
    assert browser.find_elements(By.CSS_SELECTOR, f'tr[data-job="{job_id}"] .stop') == []
    with Client(dash_server.address) as client:
        assert client.get_job(job_id).state is JobState.STOPPED
        assert client.get_job(other.job_id).state is JobState.RUNNING
        client.stop_job(other.job_id)


#: Pendulum's rod, as dojo-envs draws it (Gymnasium's colour).
ROD = "#cc4d4d"


def test_watch_plays_the_jobs_episode_in_real_time(
    dash_server: DojoServer, browser: WebDriver
) -> None:
    with Client(dash_server.address, timeout=60) as client:
        job = client.start_job("sac", "Pendulum-v1", 1200, seed=5, hyperparams=TINY_SAC)
        job = client.wait(job.job_id, timeout=120)
        assert job.state is JobState.SUCCEEDED
        # What the page must show: seed 0 of the job's latest policy, as any client gets it.
        expected = client.render(job.job_id, seed=0)
    browser.get(f"http://{dash_server.address}/")
    wait_for(browser, "the job's row", lambda: job.job_id in row_ids(browser))
    caption = browser.find_element(By.ID, "episode-caption")
    assert caption.text == "No episode yet."
    click(browser, job.job_id, ".watch")
    wait_for(browser, "the episode's caption", lambda: "frame" in caption.text)
    assert caption.text.startswith(
        f"{job.job_id} on Pendulum-v1, the policy of step {expected.policy_step}, seed 0: "
        f"return {expected.episode_return:.1f} in 200 steps (truncated)"
    ), caption.text
    canvas = browser.find_element(By.ID, "episode")
    assert canvas.get_attribute("data-job") == job.job_id

    def frame() -> int:
        return int(canvas.get_attribute("data-frame") or -1)

    # Real time: 200 steps of 0.05 s play in 10 s, so a second moves it about 20 frames.
    first = frame()
    picture = canvas.screenshot_as_png
    wait_for(browser, "later frames", lambda: frame() >= first + 10, timeout=10)
    assert canvas.screenshot_as_png != picture  # the rod moved
    assert colour_pixels(browser, ROD, canvas="episode") > 500
    # A finished job's episode plays again: the frame index comes back to the start.
    wait_for(browser, "the replay", lambda: frame() < first + 10, timeout=20)
    assert "seed 0:" in caption.text  # the same episode, since the policy did not change


def test_token_is_required_and_the_page_says_why(
    token_server: DojoServer, browser: WebDriver
) -> None:
    with Client(token_server.address, token=TOKEN, timeout=60) as client:
        job = client.start_job("sac", "Pendulum-v1", 1000, seed=3, hyperparams=TINY_SAC)
        client.wait(job.job_id, timeout=120)
    browser.get(f"http://{token_server.address}/")
    error = browser.find_element(By.ID, "error")
    wait_for(browser, "the missing-token error", lambda: "UNAUTHENTICATED" in error.text)
    assert "requires the header `authorization: Bearer <token>`" in error.text
    assert row_ids(browser) == []

    def use_token(token: str) -> None:
        field = browser.find_element(By.ID, "token")
        field.clear()
        field.send_keys(token)
        browser.find_element(By.ID, "token-apply").click()

    use_token("wrong")
    wait_for(browser, "the wrong-token error", lambda: "invalid bearer token" in error.text)
    assert row_ids(browser) == []
    use_token(TOKEN)
    wait_for(browser, "the job listed", lambda: row_ids(browser) == [job.job_id])
    assert not error.is_displayed()
    assert cell(browser, job.job_id, ".state") == "SUCCEEDED"
    # StreamMetrics carries the token too: the finished job's history is drawn.
    wait_for(browser, "the choices", lambda: browser.find_elements(By.CSS_SELECTOR, "#algo option"))
    click(browser, job.job_id, ".pick")
    wait_for(browser, "the curve", lambda: colour_pixels(browser, FIRST) > 300)
    assert "5 episodes" in browser.find_element(By.ID, "legend").text


def grpc_web(
    address: str, method: str, request: bytes, token: str | None = None
) -> tuple[int, dict[str, str], list[tuple[int, bytes]]]:
    """POSTs one gRPC-Web call over HTTP/1.1: HTTP status, headers, frames (flag, payload)."""
    host, port = address.split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=30)
    headers = {"content-type": "application/grpc-web+proto", "x-grpc-web": "1"}
    if token:
        headers["authorization"] = f"Bearer {token}"
    connection.request(
        "POST", f"/dojo.v1.DojoService/{method}", struct.pack(">BI", 0, len(request)) + request,
        headers,
    )
    response = connection.getresponse()
    body = response.read()
    connection.close()
    frames = []
    while body:
        flag, length = struct.unpack(">BI", body[:5])
        frames.append((flag, body[5 : 5 + length]))
        body = body[5 + length :]
    return response.status, {k.lower(): v for k, v in response.getheaders()}, frames


def test_grpc_web_and_files_over_http1(dash_server: DojoServer, token_server: DojoServer) -> None:
    status, headers, frames = grpc_web(
        dash_server.address, "ListEnvironments", pb.ListEnvironmentsRequest().SerializeToString()
    )
    assert status == 200 and headers["content-type"] == "application/grpc-web+proto"
    assert [flag for flag, _ in frames] == [0, 0x80]
    reply = pb.ListEnvironmentsResponse.FromString(frames[0][1])
    assert "Pendulum-v1" in [e.id for e in reply.environments]
    assert b"grpc-status:0" in frames[1][1].replace(b" ", b"")

    # The token is checked as for gRPC: trailers-only refusals, the reason in grpc-message.
    request = pb.ListJobsRequest().SerializeToString()
    status, headers, frames = grpc_web(token_server.address, "ListJobs", request)
    assert (status, headers["grpc-status"], frames) == (200, "16", [])
    assert "authorization" in headers["grpc-message"]
    status, headers, frames = grpc_web(token_server.address, "ListJobs", request, "wrong")
    assert headers["grpc-status"] == "16" and "invalid" in headers["grpc-message"]
    status, headers, frames = grpc_web(token_server.address, "ListJobs", request, TOKEN)
    assert status == 200 and [flag for flag, _ in frames] == [0, 0x80]

    # The page's files, embedded in the binary; the proto is the API's own.
    host, port = dash_server.address.split(":")
    for path, status_code, needle in [
        ("/", 200, b"<title>dojo dashboard</title>"),
        ("/dojo/v1/dojo.proto", 200, (REPO / "proto/dojo/v1/dojo.proto").read_bytes()),
        ("/vendor/protobufjs-LICENSE", 200, b"Redistribution and use in source and binary"),
        ("/no-such-file", 404, b"not found"),
    ]:
        connection = http.client.HTTPConnection(host, int(port), timeout=30)
        connection.request("GET", path)
        response = connection.getresponse()
        body = response.read()
        connection.close()
        assert response.status == status_code, path
        assert needle in body, path
        assert "frame-ancestors 'none'" in response.getheader("content-security-policy", "")
