"""The training panel in Chromium (SPEC §13): a trainee picks a task, counts down, is
scored while driving with the pad, sees the result card, the history with its progress
plot and the leaderboard, abandons an attempt, and watches one."""

from __future__ import annotations

import time

import pytest

from server.training.tasks import load_tasks
from tests.browser.conftest import open_page, reset_home
from tests.conftest import SCREENSHOTS as DOCS
from tests.training_util import operate


@pytest.mark.wallclock("a scripted trainee drives a browser in real time, on the task.s clock")
def test_a_trainee_completes_a_task_sees_the_score_history_and_leaderboard(browser, server):
    reset_home(server)
    c = open_page(browser, server)
    try:
        _train(c, server)
    finally:
        c.page.context.close()  # (an open page draws its plots for the rest of the run)


def _train(c, server) -> None:
    page = c.page
    # the tasks of this console's model are offered; the other model's are not choosable
    page.wait_for_function("document.querySelectorAll('#train-task option').length >= 5")
    assert page.locator("#train-task option[value=redundant-reach]").is_disabled()
    page.fill("#train-operator", "Ada")
    page.select_option("#train-task", "reach-basics")
    assert "Three targets" in page.inner_text("#train-desc")
    page.click("#train-start")
    page.wait_for_selector("#train-status .count", timeout=5_000)  # the countdown
    assert "for Ada" in page.inner_text("#train-status")
    task = load_tasks()["reach-basics"]

    def push(axes, deadman):
        c.pad(axes, [4] if deadman else [])

    end = operate(task, c.state, lambda: server.get("/api/training/attempts/current"), push)
    push([0.0] * 4, False)
    assert end["state"] == "done", end
    page.wait_for_selector("#train-result .result.ok", timeout=5_000)
    card = page.inner_text("#train-result")
    assert "Completed" in card and f"{end['result']['total']:.1f}" in card
    for label in ("path efficiency", "base peak", "joint-limit hits", "e-stops", "jerk"):
        assert label in card, (label, card)
    # the card offers the attempt's video (SPEC §7), rendered in the background
    page.click("#train-result button[data-video]")
    page.wait_for_selector("#train-result a.video-link", timeout=120_000)
    href = page.get_attribute("#train-result a.video-link", "href")
    assert href == f"/api/recordings/{end['recording']}/video.mp4", (href, end)
    page.click("#train-lists summary")
    page.wait_for_selector("#train-history button[data-watch]", timeout=5_000)
    page.wait_for_function("document.querySelector('#train-board').innerText.includes('Ada')")
    DOCS.mkdir(parents=True, exist_ok=True)
    page.locator("#training").screenshot(path=str(DOCS / "training-panel.png"))

    # a second attempt, abandoned: kept as not completed, and in the history
    reset_home(server)
    page.click("#train-start")
    page.wait_for_selector("#train-abandon:not(.hidden)", timeout=5_000)
    page.click("#train-abandon")
    page.wait_for_selector("#train-result .result.bad", timeout=10_000)
    assert "abandoned" in page.inner_text("#train-result")
    page.wait_for_function("document.querySelectorAll('#train-history tr').length >= 3",
                           timeout=10_000)  # fmt: skip
    page.locator("#train-lists").screenshot(path=str(DOCS / "training-leaderboard.png"))

    # watch: Ada's best attempt's recording replays in the console (this one, unless a
    # rerun of this test on the same console left a better one)
    best = server.get("/api/training/leaderboard?task=reach-basics")[0]
    assert best["operator"] == "Ada" and best["best"] >= end["result"]["total"], best
    if best["attempts"] == 2:  # this attempt and the abandoned one: this run's only score
        assert best["recording"] == end["recording"], (best, end)
    page.locator("#train-board button[data-watch]").first.click()
    t_end = time.monotonic() + 10.0
    while (server.get("/api/replay") or {}).get("state") != "playing":
        assert time.monotonic() < t_end, page.inner_text("#train-error")
        time.sleep(0.1)
    rep = server.get("/api/replay")
    assert rep["recording"] == best["recording"]
    server.post("/api/replay/stop")
    assert not c.errors(), c.errors()
