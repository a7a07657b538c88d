"""Browser tests: a real `trep serve` and Debian's headless Chromium via Playwright."""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import urllib.error
from pathlib import Path

import psutil
import pytest
from playwright.sync_api import Browser, Page, Playwright, sync_playwright
from playwright.sync_api import Error as PlaywrightError

from tests.conftest import ARTIFACTS
from tests.serve_util import ServerProcess

log = logging.getLogger(__name__)
CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
FAKE_PAD = (Path(__file__).with_name("fake_pad.js")).read_text()
# The page's "3D view" switch, off: tests that are not about the view keep software
# WebGL (no GPU here) from starving the page's input loop on a 2-core machine.
# (Init scripts run in every frame: only the console's own window sets it.)
VIEW_OFF = "if (window === window.top) localStorage.setItem('trep.view', 'off');"
VIEW_ON = ("if (window === window.top) { localStorage.setItem('trep.view', 'on'); "
           "localStorage.setItem('trep.viewkind', '3d'); }")  # fmt: skip
# How long the 3D view's first frame may take: software WebGL (no GPU here) loading
# viser's scene, seconds on an idle host, most of a minute on a slow, loaded one.
CANVAS_MS = 90_000
# The light 2D top view (the default where WebGL is drawn in software, as here)
VIEW_2D = ("if (window === window.top) { localStorage.setItem('trep.view', 'on'); "
           "localStorage.setItem('trep.viewkind', '2d'); }")  # fmt: skip

# The input-stall probe (#24), sampled on a timer, not on frames (the frames are what
# stall): stale episodes and the arming state every 20 ms; the frames' gaps from
# requestAnimationFrame.
STALL_PROBE = """() => {
  const p = window.__probe = { stale: 0, was: false, states: {}, samples: 0, frames: 0,
                               late: 0, maxGap: 0, last: performance.now(), run: true };
  const raf = () => {
    const now = performance.now(), gap = now - p.last;
    p.last = now; p.frames++; p.maxGap = Math.max(p.maxGap, gap); if (gap > 80) p.late++;
    if (p.run) requestAnimationFrame(raf);
  };
  requestAnimationFrame(raf);
  p.timer = setInterval(() => {
    const m = window.trep && window.trep.last;
    if (!m || !m.status) return;
    p.samples++;
    const stale = m.status.stale === 1;
    if (stale && !p.was) p.stale++;
    p.was = stale;
    const a = document.getElementById("arming-state").textContent;
    p.states[a] = (p.states[a] || 0) + 1;
  }, 20);
}"""
STALL_PROBE_END = (
    "() => { const p = window.__probe; p.run = false; clearInterval(p.timer); return p; }"
)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerProcess(tmp_path_factory.mktemp("serve") / "serve.log", lifetime_s=900)
    srv.wait_healthy()
    yield srv
    srv.stop()


WEDGED_S = 150.0  # no browser test takes this long: its Chromium no longer answers
FRAME_S = 5.0  # a healthy blank page draws a frame within this


class _Chromium:
    """This worker's Chromium, launched again when one has wedged.

    Software WebGL (the 3D view) on a loaded 2-core machine has wedged Chromium's
    frames: requestAnimationFrame stopped in every page of that browser, and a
    Playwright call with no timeout of its own (an evaluate, a key press) waited for
    ever (a suite hung 8 minutes; in CI every later browser test failed).  So each
    test gets a browser that has just drawn a frame, and a watchdog kills Chromium
    when a test outlives WEDGED_S: the stuck call then fails at once, and the test
    fails (or reruns, if it is marked wallclock) instead of hanging the suite."""

    def __init__(self, driver: _Driver) -> None:
        self._driver = driver
        self.browser: Browser | None = None
        self.pids: list[int] = []

    def _launch(self) -> None:
        me = psutil.Process()
        before = {c.pid for c in me.children(recursive=True)}
        if self._driver.process() is None:
            # (Playwright's node driver itself died: an internal assertion of its own,
            # FrameManager.frameAttached, once took every later browser test with it)
            log.warning("Playwright's driver is gone: starting it again")
            self._driver.restart()
        self.browser = self._driver.pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        self.pids = [c.pid for c in me.children(recursive=True)
                     if c.pid not in before and _is_chromium(c)]  # fmt: skip

    def healthy(self) -> Browser:
        """The browser, launched (again) unless it is connected and draws frames."""
        b = self.browser
        if b is not None and b.is_connected():
            try:  # (a blank page of its own, kept open: a frame costs milliseconds)
                self._blank.wait_for_function("true", polling="raf", timeout=FRAME_S * 1e3)
                return b
            except PlaywrightError as exc:
                log.warning("Chromium drew no frame in %s s (%s): launching it again",
                            FRAME_S, exc)  # fmt: skip
            self.kill()
        self._launch()
        assert self.browser is not None
        self._blank = self.browser.new_page()
        return self.browser

    def kill(self) -> None:
        """Chromium's processes ended now (from any thread)."""
        for pid in self.pids:
            with contextlib.suppress(psutil.Error):
                psutil.Process(pid).kill()
        self.pids = []

    def close(self) -> None:
        if self.browser is not None and self.browser.is_connected():
            with contextlib.suppress(PlaywrightError):
                self.browser.close()
        self.kill()


def _is_chromium(p: psutil.Process) -> bool:
    with contextlib.suppress(psutil.Error):
        cmd = p.cmdline()
        return bool(cmd) and cmd[0].startswith(("/usr/lib/chromium", CHROMIUM)) \
            and not any(a.startswith("--type=") for a in cmd)  # fmt: skip
    return False


class _Driver:
    """This worker's one Playwright (its sync API runs one per thread), started again
    when its node process has died."""

    def __init__(self) -> None:
        self.pw: Playwright = sync_playwright().start()

    def process(self) -> psutil.Process | None:
        """The node process Playwright talks to."""
        for c in psutil.Process().children():
            with contextlib.suppress(psutil.Error):
                if "run-driver" in c.cmdline():
                    return c
        return None

    def restart(self) -> None:
        with contextlib.suppress(Exception):  # (a dead driver's pipe may not close cleanly)
            self.pw.stop()
        self.pw = sync_playwright().start()

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self.pw.stop()


@pytest.fixture(scope="session")
def _playwright():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs Debian's chromium package")
    driver = _Driver()
    yield driver
    driver.stop()


@pytest.fixture(scope="session")
def _chromium(_playwright):
    c = _Chromium(_playwright)
    yield c
    c.close()


@pytest.fixture
def browser(_chromium, request):
    b = _chromium.healthy()
    done = threading.Event()

    # (a module whose test waits on the server that long says so: its WEDGED_S)
    limit = getattr(request.module, "WEDGED_S", WEDGED_S)

    def watch() -> None:
        if not done.wait(limit):
            log.error("%s: still running after %s s: Chromium is killed so that it ends",
                      request.node.nodeid, limit)  # fmt: skip
            _chromium.kill()

    threading.Thread(target=watch, name="chromium-watchdog", daemon=True).start()
    yield b
    done.set()


class Console:
    """A console page with a fake pad, and its console messages."""

    def __init__(self, page: Page, server: ServerProcess) -> None:
        self.page, self.server = page, server
        self.messages: list[tuple[str, str]] = []
        page.on("console", lambda m: self.messages.append((m.type, m.text)))
        page.on("pageerror", lambda e: self.messages.append(("pageerror", str(e))))

    def open(self) -> Console:
        self.page.goto(self.server.url + "/")
        self.page.wait_for_selector("#conn.ok", timeout=20_000)
        self.page.wait_for_function(
            "window.trep && window.trep.last && window.trep.last.state", timeout=20_000
        )
        return self

    def pad(self, axes=(0.0, 0.0, 0.0, 0.0), pressed=()) -> None:
        self.page.evaluate("([a, p]) => window.__setPad(a, p)", [list(axes), list(pressed)])

    def let_go(self, timeout: float = 10.0) -> None:
        """The pad let go, until the loop has had a frame saying so: the deadman must be
        let go once before it drives (after a start, a reset, or a new holder), and a
        slow host's page can take more than a few frames' time to send it."""
        self.pad((0.0, 0.0, 0.0, 0.0), [])
        first = self.page.evaluate("window.trep.seq") + 1  # (the next frame the page sends)
        self.wait_state(
            lambda s: s["status"]["input_seq"] >= first and s["deadman"] == 0, timeout=timeout
        )

    def state(self) -> dict:
        return self.server.get("/api/state")

    def wait_state(self, pred, timeout: float = 3.0, poll: float = 0.01) -> tuple[dict, float]:
        t0 = time.monotonic()
        while True:
            s = self.state()
            if pred(s):
                return s, time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"state condition not met in {timeout} s: {s}")
            time.sleep(poll)

    def errors(self) -> list[tuple[str, str]]:
        return [m for m in self.messages if m[0] in ("error", "pageerror")]

    def shot(self, name: str) -> None:
        ARTIFACTS.mkdir(exist_ok=True)
        self.page.screenshot(path=str(ARTIFACTS / f"browser-{name}.png"))


def open_page(browser, server: ServerProcess) -> Console:
    """Another page of its own (own context, fake pad, 3D view off), opened."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_OFF)
    return Console(page, server).open()


def reset_home(server: ServerProcess, timeout: float = 20.0) -> None:
    """A reset, and its travel home through the loop, finished; a replay that an
    earlier test or attempt left running stopped first (it would keep the pads of the
    test that follows from driving)."""
    if (server.get("/api/replay") or {}).get("state") in ("playing", "paused"):
        server.post("/api/replay/stop")
    tick0 = server.get("/api/state")["status"]["loop_tick"]
    server.post("/api/reset")
    t_end = time.monotonic() + timeout
    # (the homing seen to start, or half a second of ticks after the reset: the server's
    # copy of the state can be frames old on a loaded machine, and one from before the
    # reset said "not homing" while the travel was about to begin)
    while not (s := server.get("/api/state"))["homing"] and s["status"]["loop_tick"] < tick0 + 500:
        assert time.monotonic() < t_end, "the loop did not take the reset"
        time.sleep(0.02)
    while server.get("/api/state")["homing"]:
        assert time.monotonic() < t_end, "the arms did not reach home"
        time.sleep(0.05)


@pytest.fixture
def console(browser, server):
    reset_home(server)
    server.get("/api/health")
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_OFF)  # a test of the view turns it on again (VIEW_ON)
    c = Console(page, server)
    yield c
    ctx.close()
    time.sleep(0.1)  # the page's socket closes; the next page can drive


def moving(s: dict) -> bool:
    return abs(s["dq_cmd_u1"]) + abs(s["dq_cmd_u2"]) > 0.1


def stopped(s: dict) -> bool:
    return all(s[f"dq_cmd_{j}"] == 0.0 for j in ("u1", "u2", "l1", "l2"))


def put_link(server: ServerProcess, up_s: float, down_s: float, timeout: float = 10.0) -> dict:
    """The link set once nobody drives: refused (409) while the arm still moves, as it
    may a moment after a release or a homing (a page's release on its way up)."""
    t_end = time.monotonic() + timeout
    while True:
        try:
            return server.send("PUT", "/api/link", {"up_s": up_s, "down_s": down_s})
        except urllib.error.HTTPError as exc:
            if exc.code != 409 or time.monotonic() > t_end:
                raise
            time.sleep(0.2)


def linked_page(browser, server: ServerProcess, up_s: float, down_s: float) -> Console:
    """A console page in the 2D view with a fake pad, the arms home and a link of
    up_s/down_s in force, opened."""
    reset_home(server)
    assert put_link(server, up_s, down_s)["up_s"] == up_s
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    page.add_init_script(FAKE_PAD)
    page.add_init_script(VIEW_2D)
    return Console(page, server).open()


@pytest.fixture
def no_link_left(server):
    """After the test, the link direct again."""
    yield
    put_link(server, 0.0, 0.0)
