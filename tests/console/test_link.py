"""The emulated space link (SPEC §12): what crosses it, when, in what order, and what
never waits for it."""

from __future__ import annotations

import itertools

import pytest
from pydantic import ValidationError

from server.ground.link import Link, LinkConfig


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_no_link_passes_everything_at_once():
    got: list[int] = []
    link = Link(clock=Clock())
    link.up(lambda: got.append(1))
    assert got == [1] and link.pending() == 0
    link.down("snap")
    assert link.received() == "snap"


def test_the_uplink_delivers_after_its_delay_in_order_even_with_jitter():
    clock = Clock()
    link = Link(LinkConfig(up_s=3.0, jitter_s=0.5), seed=1, clock=clock)
    got: list[int] = []
    dues = []
    for i in range(50):
        dues.append(link.up(lambda i=i: got.append(i)))
        clock.t += 0.01
    assert all(b >= a for a, b in itertools.pairwise(dues))  # order kept
    assert all(100.0 + 3.0 <= d <= 100.5 + 3.5 for d in dues)
    clock.t = 102.99
    link.deliver()
    assert got == []  # nothing before its delay
    clock.t = 110.0
    link.deliver()
    assert got == list(range(50))


def test_the_downlink_shows_the_newest_frame_that_has_arrived():
    clock = Clock()
    link = Link(LinkConfig(down_s=2.0), clock=clock)
    for i in range(10):
        link.down(i)
        clock.t += 0.5
    # frames left at 100.0, 100.5, … 104.5; now 105.0: those sent by 103.0 have arrived
    assert link.received() == 6
    assert link.received() == 6  # (a second reader sees the same)
    clock.t = 200.0
    assert link.received() == 9


def test_loss_drops_its_share_of_frames_but_no_command():
    clock = Clock()
    link = Link(LinkConfig(up_s=0.1, loss=0.3), seed=3, clock=clock)
    got: list[str] = []
    for _ in range(2000):
        link.up(lambda: got.append("frame"))
    for _ in range(100):
        link.up(lambda: got.append("command"), droppable=False)
    clock.t += 1.0
    link.deliver()
    assert got.count("command") == 100
    assert 0.25 < 1 - got.count("frame") / 2000 < 0.35
    assert link.dropped_up == 2000 - got.count("frame")


@pytest.mark.parametrize(
    "bad",
    [{"up_s": -1.0}, {"up_s": 30.5}, {"down_s": float("nan")}, {"loss": 1.5}, {"loss": -0.1},
     {"jitter_s": 6.0}, {"up_s": "3"}, {"up_s": True}, {"delay": 3.0}],
)  # fmt: skip
def test_a_bad_link_is_refused(bad):
    with pytest.raises(ValidationError):
        LinkConfig.model_validate(bad)


# -- the console through the link -------------------------------------------------------

PULL = (0.0, -0.8, 0.0, 0.0)  # the upper stick inward (−y)


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    import time

    from fastapi.testclient import TestClient

    from tests.serve_util import console_app

    app = console_app(tmp_path_factory.mktemp("recordings"), uplink_delay=0.6,
                      downlink_delay=0.4)  # fmt: skip
    with TestClient(app) as client:
        t_end = time.monotonic() + 10.0  # the ground has seen the robot (the downlink)
        while client.get("/api/state").status_code != 200:
            assert time.monotonic() < t_end, "no state came down the link"
            time.sleep(0.05)
        yield client, app.state.console


def _onboard(console) -> dict:
    """The loop's state as it is now, onboard (not through the link)."""
    return console.control.inner.snapshot()["state"]


def _home(client, console) -> None:
    import time

    client.post("/api/reset")
    t_end = time.monotonic() + 20.0
    time.sleep(0.8)  # (the reset crosses the uplink)
    while _onboard(console)["homing"]:
        assert time.monotonic() < t_end, "the arms did not reach home"
        time.sleep(0.05)


@pytest.mark.wallclock("the link's delays measured in wall-clock seconds")
def test_input_lands_after_the_uplink_delay_and_is_seen_after_the_downlink(linked):
    import time

    from tests.serve_util import pad_frame

    client, console = linked
    _home(client, console)
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        seq = 1
        for _ in range(30):  # the deadman let go (arms the loop), 0.3 s
            ws.send_text(pad_frame(seq))
            seq += 1
            time.sleep(0.01)
        t0 = time.monotonic()
        landed = seen = None
        while time.monotonic() - t0 < 3.0 and seen is None:
            ws.send_text(pad_frame(seq, PULL, deadman=True))
            seq += 1
            if landed is None and _onboard(console)["dq_cmd_u2"] != 0.0:
                landed = time.monotonic() - t0
            st = client.get("/api/state").json()
            if st["dq_cmd_u2"] != 0.0:
                seen = time.monotonic() - t0
            time.sleep(0.01)
    assert landed is not None and 0.55 < landed < 0.85, landed  # up 0.6 s
    assert seen is not None and 0.95 < seen - 0.0 < 1.35, seen  # up 0.6 s + down 0.4 s
    tel = console.telemetry()
    assert tel.link == LinkConfig(up_s=0.6, down_s=0.4)
    lag = _onboard(console)["t"] - tel.t_onboard
    assert 0.3 < lag < 0.55, lag
    assert tel.state["t"] == tel.t_onboard


@pytest.mark.wallclock("a steady link and an outage, timed in wall-clock seconds")
def test_a_steady_link_drives_and_an_outage_stops_the_arm(linked):
    """The staleness stop counts arrival gaps onboard: frames 0.6 s old but arriving
    every 10 ms drive; when they stop arriving the arm stops."""
    import time

    from tests.serve_util import pad_frame

    client, console = linked
    _home(client, console)
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        seq = 1
        for _ in range(30):
            ws.send_text(pad_frame(seq))
            seq += 1
            time.sleep(0.01)
        t0 = time.monotonic()
        stale = []
        while time.monotonic() - t0 < 2.0:
            ws.send_text(pad_frame(seq, PULL, deadman=True))
            seq += 1
            if time.monotonic() - t0 > 0.8:
                stale.append(console.control.inner.snapshot()["status"]["stale"])
            time.sleep(0.01)
        assert sum(stale) <= 0.05 * len(stale), stale  # a steady 0.6 s link drives
        assert _onboard(console)["dq_cmd_u2"] != 0.0
        time.sleep(0.6 + 0.3)  # the last frame lands, then nothing: an outage
        st = console.control.inner.snapshot()
        assert st["status"]["stale"] == 1.0
        assert [st["state"][f"dq_cmd_{j}"] for j in ("u1", "u2")] == [0.0, 0.0]


def test_the_estop_does_not_wait_for_the_link(linked):
    import time

    client, console = linked
    t0 = time.monotonic()
    assert client.post("/api/estop").status_code == 200
    while not _onboard(console)["estop"]:
        assert time.monotonic() - t0 < 0.3, "the e-stop waited for the 0.6 s uplink"
        time.sleep(0.005)


def test_the_link_changes_only_while_nobody_drives_and_is_an_event(linked):
    import time

    from tests.serve_util import pad_frame

    client, console = linked
    assert client.get("/api/link").json() == {"up_s": 0.6, "down_s": 0.4, "jitter_s": 0.0,
                                              "loss": 0.0}  # fmt: skip
    for bad in ({"up_s": 31.0}, {"loss": 2.0}, {"up_s": "3"}, {"down_s": -1.0}, {"x": 1}):
        r = client.put("/api/link", json={"up_s": 0.6, "down_s": 0.4, **bad})
        assert r.status_code == 422, (bad, r.text)
    assert console.link.cfg == LinkConfig(up_s=0.6, down_s=0.4)  # nothing changed
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        ws.send_text(pad_frame(1, PULL, deadman=True))  # takes the lease
        t_end = time.monotonic() + 2.0
        while console.lease.holder is None:
            assert time.monotonic() < t_end
            time.sleep(0.01)
        r = client.put("/api/link", json={"up_s": 3.0, "down_s": 3.0})
        assert r.status_code == 409 and "only while nobody drives" in r.json()["detail"]
    # the page gone (its release crosses the uplink), the arm seen at rest on the ground
    t_end = time.monotonic() + 5.0

    def moving() -> bool:
        r = client.get("/api/state")
        assert r.status_code == 200, (r.status_code, r.text)
        return any(r.json()[f"dq_cmd_{j}"] for j in ("u1", "u2", "l1", "l2"))

    while console.lease.holder is not None or moving():
        assert time.monotonic() < t_end, "the arm did not come to rest"
        time.sleep(0.05)
    after = client.get("/api/events").json()[-1]["seq"] if client.get("/api/events").json() else 0
    r = client.put("/api/link", json={"up_s": 0.6, "down_s": 0.4, "jitter_s": 0.1})
    assert r.status_code == 200 and r.json()["jitter_s"] == 0.1
    ev = client.get(f"/api/events?after={after}").json()
    assert any(e["kind"] == "link" and "jitter 0.1 s" in e["text"] for e in ev), ev
    client.put("/api/link", json={"up_s": 0.6, "down_s": 0.4})


BAD_FLAGS = [("--link-delay", "61"), ("--link-loss", "1.5"), ("--uplink-delay", "nan"),
             ("--link-jitter", "-1")]  # fmt: skip


@pytest.mark.parametrize(("flag", "value"), BAD_FLAGS)
def test_serve_refuses_a_bad_link_at_start(tmp_path, flag, value):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "server.cli", "serve", flag, value, "--port",
                           "8793", "--recordings", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "bad configuration" in proc.stderr and flag[2:].replace("-", "_") in proc.stderr
    assert "console ready" not in proc.stderr


def test_the_link_at_start_is_half_the_round_trip_each_way_unless_a_way_is_given():
    from server.console.settings import Settings

    assert Settings(link_delay=6.0).link == LinkConfig(up_s=3.0, down_s=3.0)
    assert Settings(link_delay=6.0, uplink_delay=2.5).link == LinkConfig(up_s=2.5, down_s=3.0)
    assert Settings().link.direct


class _Onboard:
    """The Supervisor's side of an e-stop, counted."""

    def __init__(self) -> None:
        self.stops = 0

    def estop(self) -> None:
        self.stops += 1


def test_a_travelling_estop_lands_after_the_uplink_and_counts_down_else_it_is_immediate():
    from server.ground.link import LinkedControl

    clock = Clock()
    link = Link(LinkConfig(up_s=3.0, down_s=3.0), clock=clock)
    inner = _Onboard()
    immediate = LinkedControl(inner, link)
    assert immediate.estop() is None and inner.stops == 1  # the default: at once
    assert immediate.estop_lands_in is None
    training = LinkedControl(inner, link, estop_delayed=True)
    due = training.estop()
    assert due == pytest.approx(103.0) and inner.stops == 1  # on its way up
    clock.t += 1.0
    assert training.estop_lands_in == pytest.approx(2.0)
    clock.t += 1.0
    assert training.estop() == pytest.approx(105.0)  # a second press: the first lands first
    assert training.estop_lands_in == pytest.approx(1.0)
    clock.t = 103.0
    link.deliver()
    assert inner.stops == 2 and training.estop_lands_in is None
    clock.t = 105.0
    link.deliver()
    assert inner.stops == 3
    # through a direct link nothing travels
    link.configure(LinkConfig())
    assert training.estop() is None and inner.stops == 4


class _Loop:
    """The Supervisor's input side: the loop takes what landed at its next tick, and
    its state says which input (by seq) it took last."""

    def __init__(self) -> None:
        self.seq: float | None = None
        self.waiting: float | None = None

    def send_input(self, seq, t_browser, axes, buttons, connected) -> None:
        self.waiting = float(seq)

    def release_input(self) -> None:
        self.waiting = -1.0

    def tick(self) -> None:
        if self.waiting is not None:
            self.seq, self.waiting = self.waiting, None

    def snapshot(self) -> dict:
        return {"state": {}, "status": {"input_seq": self.seq}}


def test_the_state_shown_says_whose_input_it_was_made_with_a_round_trip_after_it_began():
    """#35 item 7: a page's input is in the state it is shown a round trip after it
    began; until then the stale flag shown is another's (or nobody's), not its own."""
    from server.ground.link import LinkedControl

    clock = Clock()
    link = Link(LinkConfig(up_s=1.5, down_s=1.5), clock=clock)
    loop = _Loop()
    control = LinkedControl(loop, link)
    control.send_input(7, 0.0, [0.0] * 4, [0.0] * 17, True, page=2)
    assert control.snapshot() is None  # nothing has come down yet
    step = 0.125  # (exact in binary: a landing and an arrival fall on a step)

    def beat(tick: bool = True) -> dict:
        clock.t += step
        link.deliver()
        if tick:
            loop.tick()
        return control.snapshot()

    for _ in range(23):  # up to 1/8 s short of the round trip
        shown = beat()
    assert shown["status"]["input_seq"] is None and shown["input_from"] is None
    shown = beat()  # the state made as it landed (1.5 s up) has come down (1.5 s)
    assert shown["input_from"] == 2 and shown["status"]["input_seq"] == 7
    # landed but not yet taken by the loop: the state made then is not the page's yet
    control.send_input(8, 0.0, [0.0] * 4, [0.0] * 17, True, page=3)
    for _ in range(11):
        beat()
    beat(tick=False)  # page 3's input lands; the loop's state still holds page 2's
    for _ in range(11):
        shown = beat()
    assert shown["input_from"] == 2
    assert beat()["input_from"] == 2  # the state made before the loop took it
    shown = beat()
    assert shown["input_from"] == 3 and shown["status"]["input_seq"] == 8
    control.release_input()  # the page left: once that lands and comes down, nobody's
    for _ in range(23):
        shown = beat()
    assert shown["input_from"] == 3
    assert beat()["input_from"] is None


def test_a_travelling_estop_is_for_the_sim_only(tmp_path):
    import subprocess
    import sys

    from server.console.settings import Settings

    assert Settings(link_estop="delayed").link_estop == "delayed"
    with pytest.raises(ValidationError, match="sim plant only"):
        Settings(link_estop="delayed", plant="hardware")
    proc = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--plant", "hardware",
                           "--link-estop", "delayed", "--port", "8794", "--recordings",
                           str(tmp_path)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "sim plant only" in proc.stderr, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--link-estop", "later"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


@pytest.mark.wallclock("the link's delays measured in wall-clock seconds")
def test_a_reset_to_ready_travels_the_uplink_with_its_posture(linked):
    import time

    from server.control.config import READY_SLOTS

    client, console = linked
    assert client.post("/api/reset?posture=ready").is_success
    time.sleep(0.3)
    assert not _onboard(console)["homing"]  # still on its way up (0.6 s)
    t_end = time.monotonic() + 20.0
    time.sleep(0.5)
    while _onboard(console)["homing"] or abs(_onboard(console)["q_u2"] - READY_SLOTS[2][1]) > 2e-3:
        assert time.monotonic() < t_end, _onboard(console)
        time.sleep(0.05)
    _home(client, console)
    assert abs(_onboard(console)["q_u2"]) < 2e-3
