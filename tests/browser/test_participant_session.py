"""A participant's whole session in headless Chromium, from one link (issue 15, items 2 and 4).

Staff create a study (two methods x one policy, one teleop practice trial, one trial per set)
through the REST API and watch it in the staff console; the participant opens their link,
consents, checks the keyboard, practises, drives two trial sets with held keys and answers two
questionnaires (NASA-TLX sliders and the 15 pairs, one Likert scale). The trials and answers are
then in the database, and the export has them with the episode files.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.harness import STAFF_TOKEN, block_remote_requests, save_screenshot
from tests.browser.test_operator_page import wait_until

pytestmark = pytest.mark.timeout(420)
STAFF = {"Authorization": f"Bearer {STAFF_TOKEN}"}

STUDY = {
    "name": "playwright-study",
    "task": "lift",
    "methods": ["blendagger", "hg_dagger"],
    "policies": [{"label": "base", "checkpoint_id": None}],
    "trials_per_set": 1,
    "practice": {"device_practice": False, "teleop_trials": 1, "trials_per_method": 0},
    "questionnaire": {"tlx": True, "likert_scales": ["helped"], "items": []},
    "blinded": True,
    "seed": 0,
    "trial_timeout_s": 120.0,
    "consent_text": "I agree to take part in this test study.",
    "consent_version": "v1",
}


def staff(live: Any, method: str, path: str, **kwargs: Any) -> Any:
    response = httpx.request(method, f"{live.base_url}{path}", headers=STAFF, timeout=30, **kwargs)
    assert response.is_success, (path, response.status_code, response.text)
    return response.json() if "json" in response.headers.get("content-type", "") else response


def step_is(page: Any, step: str, timeout_ms: int = 30_000) -> None:
    page.wait_for_selector(f'body[data-step="{step}"]', state="attached", timeout=timeout_ms)


def drive_one_trial(page: Any, live: Any, console: Any) -> None:
    """Start a trial, steer +y with a held key until the station applies it, press Done; the
    staff console shows the running trial live meanwhile."""
    page.wait_for_selector("#btn-trial-start:enabled", timeout=30_000)
    page.click("#btn-trial-start")
    page.wait_for_selector('body[data-trial="running"]', state="attached", timeout=30_000)
    console.wait_for_selector(
        '#study-live[data-participant="P01"][data-trial]:not([data-trial=""])', timeout=30_000
    )
    assert "running" in (console.text_content("#study-live") or "")
    page.wait_for_selector('body[data-you-control="true"]', state="attached", timeout=30_000)
    page.keyboard.down("KeyD")
    try:
        wait_until(
            lambda: live.station.snapshot().human_command[1:2] == (1.0,), 20, "the held key applied", page
        )
    finally:
        page.keyboard.up("KeyD")
    page.wait_for_selector("#btn-trial-done:enabled", timeout=10_000)
    page.click("#btn-trial-done")
    page.wait_for_function(
        "() => document.body.dataset.trial !== 'running' || document.body.dataset.step !== 'drive'",
        timeout=30_000,
    )


def answer_questionnaire(page: Any) -> None:
    step_is(page, "questionnaire")
    page.wait_for_selector("#btn-questionnaire-submit")
    # Sliders count only once moved: set each and fire its input event, as a drag does.
    page.eval_on_selector_all(
        ".tlx-scale input[type=range]",
        "els => els.forEach((el, i) => {"
        " el.value = String(10 * (i + 1)); el.dispatchEvent(new Event('input')); })",
    )
    page.eval_on_selector_all(".tlx-pair", "rows => rows.forEach(r => r.querySelector('input').click())")
    page.eval_on_selector_all(
        ".likert-row", "rows => rows.forEach(r => r.querySelectorAll('input')[4].click())"
    )
    page.click("#btn-questionnaire-submit")
    page.wait_for_function("() => document.body.dataset.step !== 'questionnaire'", timeout=30_000)


def test_a_participant_takes_a_study_from_one_link(live: Any, browser: Any, artifacts: Path) -> None:
    study = staff(live, "POST", "/api/studies", json=STUDY)
    created = staff(live, "POST", f"/api/studies/{study['id']}/participants", json={"pseudonym": "P01"})
    link = f"{live.base_url}{created['link']}?scene=off"

    console_ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    participant_ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        attempted = block_remote_requests(participant_ctx)
        console = console_ctx.new_page()
        console.goto(f"{live.base_url}/staff.html")
        console.fill("#staff-token", STAFF_TOKEN)
        console.click("#btn-token")
        console.click(f"#studies tbody tr:has-text('{STUDY['name']}')")
        console.wait_for_selector("#study-detail:not([hidden])")

        page = participant_ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(link)
        step_is(page, "consent")
        assert "test study" in (page.text_content("#consent-text") or "")
        page.fill("#demo-age", "31")
        page.select_option("#demo-gender", "prefer_not_to_say")
        page.select_option("#demo-robotics", "2")
        page.select_option("#demo-arm", "1")
        page.check("#consent-agree")
        page.click("#btn-consent")

        step_is(page, "device")
        page.check('input[name="device"][value="keyboard"]')
        page.keyboard.down("KeyW")
        page.wait_for_selector('#device-live[data-active="true"]', state="attached", timeout=10_000)
        page.keyboard.up("KeyW")
        page.click("#btn-device")

        step_is(page, "drive")  # practice: full teleoperation
        assert "teleoperation" in (page.text_content("#set-label") or "").lower()
        drive_one_trial(page, live, console)
        labels = []
        for _ in range(2):  # two trial sets, a questionnaire after each
            step_is(page, "drive")
            page.wait_for_function(
                "() => document.getElementById('val-kind').textContent === ''", timeout=30_000
            )
            labels.append(page.text_content("#set-label") or "")
            drive_one_trial(page, live, console)
            console.wait_for_selector(
                '#participants tr[data-pseudonym="P01"][data-step="questionnaire"]', timeout=30_000
            )
            answer_questionnaire(page)
        step_is(page, "done")
        # Blinded: the participant saw "Method A/B", never a method's name.
        assert all("blendagger" not in label and "hg_dagger" not in label for label in labels), labels
        assert len(set(labels)) == 2, labels
        console.wait_for_selector('#participants tr[data-pseudonym="P01"][data-step="done"]', timeout=30_000)
        save_screenshot(console, artifacts / "study_console.png", full_page=True)
        assert errors == [] and attempted == []
    finally:
        participant_ctx.close()
        console_ctx.close()

    trials = staff(live, "GET", f"/api/studies/{study['id']}/trials")
    complete = [t for t in trials if t["status"] == "complete"]
    assert {t["method"] for t in complete} >= {"teleop", "blendagger", "hg_dagger"}, trials
    assert all(t["episode_id"] for t in complete)
    export = staff(live, "POST", f"/api/studies/{study['id']}/export")
    folder = Path(export["directory"])
    assert folder.is_dir(), export
    rows = list(csv.DictReader(io.StringIO((folder / "trials.csv").read_text())))
    assert len([r for r in rows if r["status"] == "complete"]) == len(complete)
    for row in rows:
        if row["episode_file"]:
            assert (folder / row["episode_file"]).is_file(), row
    answers = list(csv.DictReader(io.StringIO((folder / "answers.csv").read_text())))
    sets = {r["study_set"] for r in answers}
    assert len(sets) == 2, sets
    assert len([r for r in answers if r["questionnaire"] == "tlx_pairwise"]) == 2 * 15
    scores = list(csv.DictReader(io.StringIO((folder / "scores.csv").read_text())))
    assert len([r for r in scores if r["measure"] == "tlx_weighted"]) == 2
