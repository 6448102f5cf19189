"""The annotators' workbench at /ui in a real headless Chromium (Debian's, driven by
Playwright), against the service over real HTTP with a real worker and Redis.

Set ``PANOPLAN_SCREENSHOTS=DIR`` to keep a screenshot of each view.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from tests.service.conftest import (
    KEY_A,
    Service,
    auth,
    tour_files,
)

pytestmark = pytest.mark.integration

CHROMIUM = os.environ.get("PANOPLAN_CHROMIUM", shutil.which("chromium") or "/usr/bin/chromium")


def _browser_or_skip():  # noqa: ANN202
    """Playwright and Chromium; CI (PANOPLAN_REQUIRE_BROWSER=1) fails instead of skipping."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not Path(CHROMIUM).is_file():
        if os.environ.get("PANOPLAN_REQUIRE_BROWSER"):
            pytest.fail(f"the workbench test needs playwright and Chromium at {CHROMIUM}")
        pytest.skip("playwright or chromium missing (apt-get install chromium)")
    return sync_playwright


def _shot(page, name: str) -> None:  # noqa: ANN001
    folder = os.environ.get("PANOPLAN_SCREENSHOTS")
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(folder) / f"{name}.png"), full_page=True)


def test_review_reject_and_re_solve_in_the_browser(stack: Service, synth_tour: Path) -> None:
    sync_playwright = _browser_or_skip()
    answer = stack.client.post(
        "/v1/jobs",
        files=tour_files(synth_tour),
        data={"options": json.dumps({"layouts": "gt", "verifier": "oracle"})},
        headers=auth(),
    )
    assert answer.status_code == 202, answer.text
    job_id = answer.json()["id"]
    job = stack.wait_state(job_id, ("succeeded", "failed"), 120)
    assert job["state"] == "succeeded", job
    used = stack.client.get(
        f"/v1/jobs/{job_id}/alignments", params={"accepted": True, "limit": 1000}, headers=auth()
    ).json()["items"]
    assert used, "the floor used no alignment; nothing to review"

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(f"{stack.base}/ui/")
        page.fill("#key", KEY_A)
        page.click("#key-form button")
        # the jobs of this key, with state and progress
        row = page.locator(f"tr[data-job='{job_id}']")
        row.wait_for()
        assert "succeeded" in row.locator(".state").inner_text()
        _shot(page, "jobs")
        row.click()

        # the floorplan (SVG) and the alignments in review order, the first one selected
        page.locator("#plan svg").wait_for()
        before = page.locator("#plan svg").inner_html()
        assert "1 part" in before  # a one-component floor
        page.locator("#alignments li").first.wait_for()
        first = page.locator("#alignments li").first
        assert first.get_attribute("data-id") == used[0]["id"] or "used" in first.inner_text()
        page.wait_for_function("document.getElementById('preview').naturalWidth > 0")
        page.wait_for_function("document.getElementById('thumb-a').naturalWidth > 0")
        assert page.locator("#name-a").inner_text() in {used[0]["pano_a"], used[0]["pano_b"]}
        _shot(page, "review")

        # reject one with the mouse, then every other used one with the keyboard
        page.click("#reject")
        for _ in range(len(used) - 1):
            page.keyboard.press("x")
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            items = stack.client.get(f"/v1/jobs/{job_id}/alignments.json", headers=auth()).json()
            if sum(a["decision"] == "reject" for a in items) >= len(used):
                break
            time.sleep(0.2)
        rejected = {a["id"] for a in items if a["decision"] == "reject"}
        assert {a["id"] for a in used} <= rejected

        # re-solve: the job restarts with the decisions and the new floorplan is shown
        generation = page.locator("#plan svg").get_attribute("data-generation")
        page.click("#resolve")
        page.wait_for_function(
            f"document.querySelector('#plan svg') && "
            f"document.querySelector('#plan svg').dataset.generation !== '{generation}'",
            timeout=120_000,
        )
        after = page.locator("#plan svg").inner_html()
        assert after != before and "1 part" not in after  # every pano on its own now
        assert "Re-solved" in page.locator("#message").inner_text()
        _shot(page, "re-solved")
        browser.close()
    assert not errors, errors
