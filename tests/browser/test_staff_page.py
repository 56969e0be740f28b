"""The staff page against the lab REST API of the live server."""

from __future__ import annotations

import time
from typing import Any

import httpx
import pytest

from tests.browser.harness import STAFF_TOKEN, block_remote_requests, save_screenshot

pytestmark = pytest.mark.timeout(90)


def test_staff_page_lists_experiments_and_creates_a_working_operator_link(live: Any, context: Any) -> None:
    headers = {"Authorization": f"Bearer {STAFF_TOKEN}"}
    created = httpx.post(
        f"{live.base_url}/api/experiments",
        json={
            "name": "browser-test study",
            "task": "lift",
            "methods": [{"mode": "blendagger"}, {"mode": "hg_dagger"}],
        },
        headers=headers,
        timeout=30.0,
    )
    assert created.status_code == 201, created.text
    attempted = block_remote_requests(context)
    page = context.new_page()
    page.goto(f"{live.base_url}/staff.html")
    page.fill("#staff-token", STAFF_TOKEN)
    page.click("#btn-token")
    page.wait_for_selector('#api-status[data-state="ok"]', state="attached", timeout=20_000)
    page.wait_for_selector(f'#experiments tr[data-id="{created.json()["id"]}"]', timeout=10_000)
    assert "blendagger, hg_dagger" in (page.text_content("#experiments") or "")

    page.fill("#session-label", "participant P01")
    page.click("#btn-session")
    page.wait_for_selector("#session-created[data-link]", state="attached", timeout=10_000)
    link = page.get_attribute("#session-created", "data-link")
    assert link is not None and link.startswith(f"{live.base_url}/?token=")
    page.wait_for_function("document.querySelector('#sessions').textContent.includes('participant P01')")

    operator = context.new_page()
    operator.goto(f"{link}&scene=off")  # no 3D view: software WebGL is slow here
    operator.wait_for_selector('#conn-status[data-state="open"]', timeout=10_000)
    assert attempted == []


def test_staff_page_plots_an_episodes_alpha(live: Any, context: Any, artifacts: Any) -> None:
    headers = {"Authorization": f"Bearer {STAFF_TOKEN}"}
    started = httpx.post(f"{live.base_url}/api/station/episode/start", json={}, headers=headers, timeout=60.0)
    assert started.status_code == 200, started.text
    episode_id = started.json()["episode_id"]
    deadline = time.monotonic() + 10.0
    while live.station.snapshot().episode_tick < 30 and time.monotonic() < deadline:
        time.sleep(0.1)
    stopped = httpx.post(f"{live.base_url}/api/station/episode/stop", json={}, headers=headers, timeout=60.0)
    assert stopped.status_code == 200, stopped.text
    page = context.new_page()
    page.goto(f"{live.base_url}/staff.html")
    page.fill("#staff-token", STAFF_TOKEN)
    page.click("#btn-token")
    row = f'#episodes tr[data-episode="{episode_id}"]'
    page.wait_for_selector(f"{row} button", timeout=20_000)
    page.click(f"{row} button")
    page.wait_for_selector(f'#episode-chart[data-episode="{episode_id}"]', state="attached", timeout=10_000)
    title = page.text_content("#episode-title") or ""
    n_ticks = int(title.split("(")[1].split(" ")[0])
    assert n_ticks >= 30, title
    save_screenshot(page, artifacts / "staff_page.png", full_page=True)


def test_staff_page_reports_a_wrong_token(live: Any, context: Any) -> None:
    page = context.new_page()
    page.goto(f"{live.base_url}/staff.html")
    page.fill("#staff-token", "wrong")
    page.click("#btn-token")
    page.wait_for_selector('#api-status[data-state="error"]', state="attached", timeout=10_000)
    assert "401" in (page.text_content("#api-error") or "") or "403" in (
        page.text_content("#api-error") or ""
    )
