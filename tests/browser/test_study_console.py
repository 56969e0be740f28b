"""The staff study console on the staff page (issue 15, item 4), against the live server.

Create a study in the console's form, add a participant and hand out the link it shows, watch an
operator page's link quality, see a trial (driven through the participant API) appear, discard it
with a reason, pause and resume the study, and export it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.harness import STAFF_TOKEN, block_remote_requests, save_screenshot

pytestmark = pytest.mark.timeout(300)


def participant(live: Any, token: str, method: str, path: str, **kwargs: Any) -> Any:
    headers = {"Authorization": f"Bearer {token}"}
    response = httpx.request(
        method, f"{live.base_url}/api/participant{path}", headers=headers, timeout=30, **kwargs
    )
    assert response.is_success, (path, response.status_code, response.text)
    return response.json()


def test_the_console_runs_a_study(live: Any, context: Any, artifacts: Path) -> None:
    block_remote_requests(context)
    console = context.new_page()
    errors: list[str] = []
    console.on("pageerror", lambda exc: errors.append(str(exc)))
    console.goto(f"{live.base_url}/staff.html")
    console.fill("#staff-token", STAFF_TOKEN)
    console.click("#btn-token")

    # An operator page connected: its link quality shows up, with a measured round trip.
    operator = context.new_page()
    operator.goto(live.operator_url())
    operator.wait_for_selector('#conn-status[data-state="open"]', timeout=30_000)
    row = console.locator("#link-quality tbody tr", has_text="playwright").first
    row.wait_for(timeout=30_000)
    console.wait_for_function(
        "() => [...document.querySelectorAll('#link-quality tbody tr')].some("
        "tr => tr.textContent.includes('playwright') && tr.dataset.quality !== 'unknown')",
        timeout=30_000,
    )
    assert " ms" in (row.text_content() or "")
    operator.close()

    # A study from the form (no practice, one trial per set: the first set is a trial set).
    console.click("#study-create summary")
    form = console.locator("#study-form")
    form.locator('input[name="name"]').fill("console-study")
    form.locator('input[name="policies"]').fill("base")
    form.locator('input[name="trialsPerSet"]').fill("1")
    form.locator('input[name="devicePractice"]').uncheck()
    form.locator('input[name="teleopTrials"]').fill("0")
    form.locator('input[name="practicePerMethod"]').fill("0")
    form.locator('textarea[name="consentText"]').fill("I agree.")
    console.click("#btn-study-create")
    console.wait_for_selector("#study-detail:not([hidden])", timeout=10_000)
    console.wait_for_selector("#studies tbody tr:has-text('console-study')")

    console.fill("#participant-pseudonym", "P02")
    console.click("#btn-participant-add")
    console.wait_for_selector("#participant-link[data-link]", state="attached", timeout=10_000)
    link = console.get_attribute("#participant-link", "data-link") or ""
    assert "/study/" in link
    console.wait_for_selector('#participants tr[data-pseudonym="P02"][data-step="consent"]', timeout=10_000)
    token = link.rsplit("/", 1)[-1]

    # The participant consents and runs one trial through the API; the console shows each step.
    participant(
        live,
        token,
        "POST",
        "/consent",
        json={
            "consent_version": "v1",
            "agree": True,
            "demographics": {
                "age": 40,
                "gender": "other",
                "robotics_experience": 1,
                "arm_control_experience": 0,
            },
        },
    )
    participant(live, token, "POST", "/device", json={"device": "keyboard"})
    trial = participant(live, token, "POST", "/trials")
    console.wait_for_selector('#study-live[data-participant="P02"]', state="attached", timeout=15_000)
    participant(live, token, "POST", f"/trials/{trial['id']}/stop", json={"outcome": "done"})
    console.wait_for_selector('#study-trials tbody tr[data-status="complete"]', timeout=15_000)

    console.once("dialog", lambda dialog: dialog.accept("the arm was knocked"))
    console.click('#study-trials tbody tr[data-status="complete"] button:has-text("Discard")')
    console.wait_for_selector('#study-trials tbody tr[data-status="discarded"]', timeout=15_000)
    assert "the arm was knocked" in (console.text_content("#study-trials") or "")

    console.click("#btn-study-pause")
    console.wait_for_selector(
        "#studies tbody tr:has-text('console-study'):has-text('paused')", timeout=10_000
    )
    console.wait_for_selector("#study-live:has-text('study paused')", timeout=10_000)
    console.click("#btn-study-resume")
    console.wait_for_selector(
        "#studies tbody tr:has-text('console-study'):has-text('active')", timeout=10_000
    )

    console.click("#btn-study-export")
    console.wait_for_selector("#study-export[data-directory]", state="attached", timeout=30_000)
    folder = Path(console.get_attribute("#study-export", "data-directory") or "")
    assert (folder / "trials.csv").is_file() and "discarded" in (folder / "trials.csv").read_text()
    save_screenshot(console, artifacts / "study_console_run.png", full_page=True)
    assert errors == []
