"""The predictive display (SPEC §12): the phantom's command track, its twin run by
the compiled tick from a confirmed state, and its error on both models under every
preset at a 6 s round trip (the SPEC's 0.5 mm p95)."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.config import ControlConfig, InputConfig
from server.control.modes import PRESETS_2, PRESETS_3, preset
from server.ground.predict import in_process
from server.ground.twin import SHOWN
from server.ground.uplink import Sent, command_of, track
from server.plant.sim import SHIPPED_MODELS
from server.signals import N_AXES, N_BUTTONS, ROW_COLUMNS
from server.tools.phantom_errors import before_tick, operator_track, phantom_errors
from tests.conftest import report

C = {n: i for i, n in enumerate(ROW_COLUMNS)}
DEADMAN = 4


def _pad(x: float, deadman: bool) -> tuple[list[float], list[float]]:
    axes = [x] + [0.0] * (N_AXES - 1)
    buttons = [0.0] * N_BUTTONS
    buttons[DEADMAN] = 1.0 if deadman else 0.0
    return axes, buttons


def _sent(lands: float, x: float, deadman: bool = True, connected: bool = True) -> Sent:
    return Sent(lands, *command_of(InputConfig(), *_pad(x, deadman), connected))


def test_the_track_starts_with_the_input_in_force_and_takes_each_from_where_it_lands():
    sent = [_sent(0.5, 0.2), _sent(1.0, 0.4), _sent(2.0, 0.6), _sent(3.0, 0.8)]
    times, cmds, halts = track(sent, lambda m: m + 10.0, 11.5, armed=True)
    assert times.tolist() == [11.5, 12.0, 13.0]  # the one of 11.0 is in force at 11.5
    assert cmds[:, 0].tolist() == pytest.approx(
        [command_of(InputConfig(), *_pad(x, True), True)[0][0] for x in (0.4, 0.6, 0.8)]
    )
    assert cmds[0, 4] == 1.0 and not halts.any()
    # nothing sent yet: neutral
    t, c, h = track([], lambda m: m, 5.0, armed=True)
    assert t.tolist() == [5.0] and not c.any() and not h.any()


def test_an_unarmed_loop_ignores_a_held_deadman_until_it_is_let_go_and_a_lost_page_halts():
    sent = [_sent(1.0, 0.5), _sent(2.0, 0.5, deadman=False), _sent(3.0, 0.5)]
    _, cmds, _ = track(sent, lambda m: m, 0.0, armed=False)
    assert not cmds[0].any()  # nothing in force at the start: neutral
    assert cmds[1, 0] == 0.0 and cmds[1, 4] == 0.0  # held, but the loop is not armed
    assert cmds[3, 0] != 0.0 and cmds[3, 4] == 1.0  # let go once, then it drives
    _, cmds, halts = track([_sent(1.0, 0.5, connected=False)], lambda m: m, 0.0, armed=True)
    assert halts.tolist() == [False, True] and not cmds.any()


def test_a_committed_plan_replaces_what_was_to_land_in_one_step_the_phantom_never_sees_half():
    """The plan desk rewrites the inputs to come (a preview dropped, a commit's frames)
    while the phantom's thread steps: at every release of the lock (where that thread
    could copy them) they are the old ones or the new, never a mix."""
    from server.ground.predict import Phantom

    ph = Phantom(lambda *a: None, InputConfig)
    seen: list[list[float]] = []

    class Watched:  # the phantom's lock, looked through at every release
        def __init__(self) -> None:
            self.inner = ph.lock

        def __enter__(self) -> None:
            self.inner.acquire()

        def __exit__(self, *exc: object) -> None:
            seen.append([s.lands for s in ph.sent])
            self.inner.release()

    before = [_sent(t, 0.3) for t in (1.0, 2.0, 3.0, 4.0)]
    for s in before:
        ph.note_sent(s)
    ph.lock = Watched()  # type: ignore[assignment]
    plan = [_sent(5.0 + 0.01 * i, 0.5) for i in range(50)]
    ph.rewrite(2.5, plan)
    old, new = [1.0, 2.0, 3.0, 4.0], [1.0, 2.0] + [s.lands for s in plan]
    assert seen and all(s in (old, new) for s in seen), seen
    assert [s.lands for s in ph.sent] == new
    assert ph._noted[0] == 4 + 50  # what the twin ran with stands no more
    assert ph._synced_k is None  # and the next step re-syncs


def _planned(lands: float, x: float, deadman: bool = True) -> Sent:
    return Sent(lands, *command_of(InputConfig(), *_pad(x, deadman), True), planned=True)


def test_a_plan_drives_the_track_alone_until_its_end_then_the_deadman_is_let_go_first():
    """Onboard a committed plan drives from its first frame to its path's end: the
    page's inputs landing meanwhile are ignored, and after it the held deadman is not
    a command until let go (control/loop.py `operator`)."""
    plan = [_planned(2.0, 0.5), _planned(2.5, 0.7), _planned(3.0, 0.0, deadman=False),
            _planned(4.0, 0.0, deadman=False)]  # (its end: the stop, held)  # fmt: skip
    after = [_sent(2.2, 0.9), _sent(3.5, 0.9), _sent(4.5, 0.9),  # (sent after the commit)
             _sent(5.0, 0.0, deadman=False), _sent(5.5, 0.2)]  # fmt: skip
    times, cmds, halts = track([_sent(1.0, 0.3), *plan, *after], lambda m: m, 0.5, armed=True)
    assert times.tolist() == [0.5, 1.0, 2.0, 2.5, 3.0, 4.0, 4.5, 5.0, 5.5]
    x = [command_of(InputConfig(), *_pad(v, True), True)[0][0] for v in (0.3, 0.5, 0.7, 0.2)]
    assert cmds[:, 0].tolist() == pytest.approx([0.0, x[0], x[1], x[2], 0, 0, 0, 0, x[3]])
    assert cmds[6, 4] == 0.0 and cmds[8, 4] == 1.0  # held after the plan: not armed
    assert not halts.any()


def test_the_track_takes_the_loops_own_arbiter_a_plan_drives_unarmed_a_lost_pad_does_not_arm():
    """The twin's track and the loop decide by one rule (control/gamepad.py `Arbiter`),
    where they had differed: a plan's frame drives though the loop was not armed (the
    loop's `operator` drives every frame), and a lost page's input with the deadman
    held does not arm (the loop reads the pad's deadman whether or not it is connected)."""
    plan = [_planned(1.0, 0.5), _planned(2.0, 0.5)]
    _, cmds, _ = track(plan, lambda m: m, 0.0, armed=False)
    x = command_of(InputConfig(), *_pad(0.5, True), True)[0][0]
    assert cmds[1:, 0].tolist() == pytest.approx([x, x])  # (zeroed before: the old track)
    lost = [_sent(1.0, 0.5, connected=False), _sent(2.0, 0.5)]
    _, cmds, halts = track(lost, lambda m: m, 0.0, armed=False)
    assert halts.tolist() == [False, True, False]
    assert not cmds.any()  # held throughout, never seen let go: the loop does not act


def test_the_arbiter_arms_on_a_let_go_and_disarms_at_a_plans_end_a_reset_or_a_stall():
    from server.control.gamepad import Arbiter

    a = Arbiter()
    a.landed(deadman=True)
    assert not a.acts(stale=False)
    a.landed(deadman=False)
    assert a.acts(stale=False) and not a.acts(stale=True)
    a.plan_frame()
    assert a.acts(stale=False)  # (a plan drives)
    assert a.operator_frame() and not a.acts(stale=False)  # it ended: let go again
    assert not a.operator_frame()  # (it ends once)
    a.landed(deadman=False)
    a.disarm()
    assert not a.armed


def test_a_cancel_that_lands_mid_plan_ends_the_phantoms_plan_there():
    from server.ground.predict import Phantom

    ph = Phantom(lambda *a: None, InputConfig)
    plan = [_planned(2.0, 0.5), _planned(2.5, 0.7), _planned(3.0, 0.7), _planned(3.5, 0.7),
            _planned(4.0, 0.0, deadman=False), _planned(5.0, 0.0, deadman=False)]  # fmt: skip
    ph.rewrite(1.5, plan)
    for s in (_sent(2.2, 0.9), _sent(3.4, 0.9)):
        ph.note_sent(s)
    ph.end_plan(3.6)  # (it lands after what was sent before it: the link keeps the order)
    for s in (_sent(3.8, 0.9), _sent(4.0, 0.0, deadman=False), _sent(4.5, 0.9)):
        ph.note_sent(s)
    assert ph._synced_k is None  # (the twin's rows stand no more)
    times, cmds, _ = track(list(ph.sent), lambda m: m, 1.5, armed=True)
    assert times.tolist() == [1.5, 2.0, 2.5, 3.0, 3.5, 3.6, 3.8, 4.0, 4.5]
    assert cmds[4, 0] != 0.0 and cmds[5:8, 0].tolist() == [0.0, 0.0, 0.0]  # stopped there
    assert cmds[8, 0] != 0.0  # let go, then held: it drives again
    ph.end_plan(9.0)  # a cancel landing after the plan's end changes nothing
    assert [s.lands for s in ph.sent][-1] == 4.5
    # what a run from a later confirmed state still needs: the input in force, on
    with ph.lock:
        ph._prune(3.0)
    assert [s.lands for s in ph.sent] == [3.0, 3.5, 3.6, 3.8, 4.0, 4.5]
    with ph.lock:
        ph._prune(4.2)
    assert [s.lands for s in ph.sent] == [4.0, 4.5]


def test_where_no_input_lands_for_the_staleness_limit_the_track_halts_until_the_next():
    """The loop's staleness stop (control/loop.py `operator`) in the twin's track: an
    outage of the input (a page that stalls, a lost stretch of the uplink) stops the
    phantom as it stops the robot; a committed plan's frames never go stale."""
    sent = [_sent(1.0, 0.2), _sent(1.05, 0.4), _sent(1.5, 0.6)]
    times, cmds, halts = track(sent, lambda m: m, 1.0, armed=True, stale_s=0.1)
    assert times == pytest.approx([1.0, 1.05, 1.15, 1.5, 1.6])
    assert halts.tolist() == [False, False, True, False, True]
    assert (cmds[2, :5] == 0.0).all() and (cmds[4, :5] == 0.0).all() and cmds[3, 0] > 0
    # already stale where the run starts: halted from its first tick
    times, _, halts = track(sent[:2], lambda m: m, 1.3, armed=True, stale_s=0.1)
    assert times.tolist() == [1.3] and halts.tolist() == [True]
    planned = [Sent(s.lands, s.cmd, s.halt, s.deadman, planned=True) for s in sent]
    _, _, halts = track(planned, lambda m: m, 1.0, armed=True, stale_s=0.1)
    assert not halts.any()
    _, _, halts = track(sent, lambda m: m, 1.0, armed=True)  # (a robot with no such stop)
    assert not halts.any()


CASES = [("trep", p) for p in PRESETS_2] + [("redundant", p) for p in PRESETS_3]


@pytest.mark.parametrize(("model", "preset_name"), CASES)
def test_the_phantom_is_within_its_target_at_a_6_s_round_trip(model, preset_name):
    """SPEC §12: the predicted tip one round trip ahead, p95 ≤ 0.5 mm, on the sim with
    its defaults (noise on), where the onboard law feeds no sensor noise into motion;
    ≤ 1.0 mm where it does (the redundant arm's suppression walks its posture by the
    gauge's noise: the twin cannot know it), with the band covering the robot."""
    from server.ground.twin import feeds_back
    from server.plant.sim import links_of, load_model

    links = links_of(load_model(SHIPPED_MODELS[model]))
    noisy = feeds_back(ControlConfig(links_u=links, **preset(preset_name, links)))
    # (a band's coverage is a share of windows: a noisy law is given 27 of them)
    r = phantom_errors(model, preset_name, 6.0, seconds=20.0 if noisy else 12.0, resync_s=0.5,
                       band_every=1 if noisy else 2)  # fmt: skip
    report(f"phantom_{model}_{preset_name}", r)
    assert r["resyncs"] >= 10 and r["tip_travel_m"] > 0.1  # it was driven, and re-synced
    assert r["tip_err_p95_mm"] <= (1.0 if r["feeds_noise"] else 0.5), r
    assert r["x_b_err_p95_mm"] <= 0.05, r
    assert r["band_coverage"] >= 0.9, r
    if preset_name == "sc":  # (nothing is uncertain: the band is only as wide as needed)
        assert r["band_tip_p95_mm"] <= 0.1, r


@pytest.mark.parametrize(("preset_name", "seed"), [("redundant-vs", 3), ("redundant-dual", 2)])
def test_the_band_covers_the_redundant_presets_on_other_seeds(preset_name, seed):
    """The band is calibrated, not fitted to one seed: other operators, other noise,
    ≥ 90 % of the confirmed tips inside it; and it is not a blanket (its median under
    2 mm)."""
    r = phantom_errors("redundant", preset_name, 6.0, seconds=20.0, resync_s=0.5,
                       band_every=1, seed=seed)  # fmt: skip
    report(f"band_{preset_name}_{seed}", r)
    assert r["band_coverage"] >= 0.9, r
    assert r["band_tip_p50_mm"] < 2.0, r


def test_without_members_there_is_no_band():
    r = phantom_errors("trep", "sc", 6.0, seconds=8.0, resync_s=0.5, members=0)
    assert r["band_coverage"] is None and r["band_members"] == 0


def _onboard(preset_name: str, change: bool) -> dict:
    """The robot through a 1 s + 1 s link, 8 s of a seeded operator (its SPEC noise on),
    published every 20 ticks; with `change`, dls sent at 2 s lands at 3 s (tick 3000)."""
    from server.control.controller import Controller
    from server.control.modelcheck import analytic_model
    from server.control.modes import preset
    from server.control.tick import N_COLUMNS, run_ticks
    from server.plant.sim import SimConfig, SimPlant

    cfg = ControlConfig(**preset(preset_name))
    plant = SimPlant(SimConfig(seed=5))
    plant.activate()
    dt = plant.control_dt
    ctrl = Controller(cfg, dt, analytic_model(plant.model))
    up = 1.0
    # onboard: session time = monotonic time here; inputs land `up` after being sent
    pad_times, pad_cmds, pad_halts = operator_track(cfg, 8.0, seed=5)
    rows = np.zeros((8000, N_COLUMNS))
    ctls, versions = {}, {}
    new = ControlConfig(**preset("dls"))
    for k in range(0, 8000, 20):
        if change and k == 3000:  # (the loop takes them before the tick they land at)
            ctrl.reconfigure(new)
        versions[k] = 2 if change and k >= 3000 else 1
        ctls[k] = before_tick(ctrl, plant)
        run_ticks(plant, ctrl, pad_times + up, pad_cmds, pad_halts, rows[k : k + 20], k)
    return {"cfg": cfg, "new": new, "change": change, "dt": dt, "rows": rows, "ctls": ctls,
            "versions": versions, "pad": (pad_times, pad_cmds)}  # fmt: skip


def _ground(onboard: dict, foretells: bool = True):
    """The Phantom on a fake clock and an in-process twin, stepped at 30 Hz for 6.6 s
    on what comes down; `foretells` False: a twin that never says it foretold a state
    (every re-sync runs).  Returns it and what it showed at each step."""
    cfg, dt, rows = onboard["cfg"], onboard["dt"], onboard["rows"]
    pad_times, pad_cmds = onboard["pad"]
    ph, now = in_process(SHIPPED_MODELS["trep"], dt, cfg)
    if not foretells:
        ask = ph.ask
        ph.ask = lambda kind, *a: False if kind == "confirms" else ask(kind, *a)
    up = down = 1.0
    ph.note_modes(-1.0, 1, cfg.model_dump(mode="json"))
    sent_i, shown = 0, []
    for step in range(1, 200):  # 30 Hz, 6.6 s
        now[0] = step / 30.0
        if onboard["change"] and step == 60:  # sent at 2 s: it lands at 3 s, at tick 3000
            ph.note_modes(now[0] + up, 2, onboard["new"].model_dump(mode="json"))
        while sent_i < len(pad_times) and pad_times[sent_i] <= now[0]:
            c = pad_cmds[sent_i]
            ph.note_sent(Sent(pad_times[sent_i] + up, tuple(c), False, bool(c[4])))
            sent_i += 1
        k = int((now[0] - down) / dt) // 20 * 20  # the newest state that came down
        if k < 0:
            continue
        status = {"heartbeat_ns": rows[k, 0] * 1e9, "armed": 1.0,
                  "modes_version": onboard["versions"][k]}  # fmt: skip
        ph.step({"row": rows[k], "pre": onboard["ctls"][k], "status": status}, up, dt)
        assert ph.latest["t_onboard"] == pytest.approx(now[0] + up, abs=2 * dt)
        shown.append(ph.latest)
    return ph, shown


@pytest.mark.parametrize("change", [False, True], ids=["same-modes", "modes-changed"])
def test_the_phantom_runs_ahead_of_the_confirmed_state_and_is_held_against_it(change):
    """The Phantom on a fake clock and an in-process twin: the phantom is at the time
    the newest input lands (now + up), and each confirmed state that comes down later
    is checked against what it showed.  Modes changed on the ground at 2 s land at
    3 s: the robot acts on the old ones until then, and so does the phantom."""
    onboard = _onboard("sc", change)
    ph, _ = _ground(onboard)
    err = ph.error
    assert err is not None and err["checked"] > 100
    # sc: nothing depends on the noise; what is left is reading the shown path (kept
    # every 5 ms) between its points
    assert err["tip_p95_mm"] < 0.02, err
    assert ph.resyncs >= 60  # re-synced at ~15 Hz (of 30 steps a second)
    # a new link: what is held against what comes down from then on is the new link's
    ph.new_link()
    assert ph.error == err  # (the phantom's own thread starts them afresh at its step)
    dt, rows = onboard["dt"], onboard["rows"]
    k = int((199 / 30.0 - 1.0) / dt) // 20 * 20 + 20  # the state after the last shown
    status = {
        "heartbeat_ns": rows[k, 0] * 1e9,
        "armed": 1.0,
        "modes_version": onboard["versions"][k],
    }
    ph.step({"row": rows[k], "pre": onboard["ctls"][k], "status": status}, 1.0, dt)
    assert ph.error is not None and ph.error["checked"] == 1, ph.error


@pytest.mark.parametrize(("preset_name", "change"),
                         [("sc", False), ("sc", True), ("vs-upper", False)])  # fmt: skip
def test_a_re_sync_to_a_state_the_twin_foretold_keeps_its_rows_and_shows_the_same(
    preset_name, change
):
    """Where the twin had the confirmed state to the last bit (sc: the gauge's noise
    reaches nothing the arm does), a re-sync would run again what it ran: it keeps its
    rows.  The phantom shown is the one every re-sync running gives, to the last bit;
    where the noise is fed back (vs-upper) no state is foretold and every one runs."""
    onboard = _onboard(preset_name, change)
    ph, shown = _ground(onboard)
    ref, ref_shown = _ground(onboard, foretells=False)
    assert shown == ref_shown
    assert ph.error == ref.error and ph.resyncs == ref.resyncs >= 60
    assert ref.confirmed == 0
    if preset_name == "sc":
        # (the first ran; the rest were foretold, across the modes' change too)
        assert ph.confirmed == ph.resyncs - 1, (ph.confirmed, ph.resyncs)
    else:
        assert ph.confirmed == 0


@pytest.mark.parametrize(("us_per_tick", "jitter"),
                         [(3.3, 0.0), (5.6, 0.0), (5.6, 0.16), (10.0, 0.16)])  # fmt: skip
def test_through_an_8_s_round_trip_it_re_syncs_at_10_hz_within_half_a_core(us_per_tick, jitter):
    """The cap on the worker's CPU (SPEC §12: re-sync ≥ 10 Hz, ≤ half a core at 8 s
    round trip). A fake twin that foretells nothing costs `us_per_tick` CPU µs a tick,
    ± `jitter` from one run to the next.  At 3.3 (a re-sync of 8000 ticks, 26 ms) the
    15 Hz due fit in half a core.  At 5.6 (45 ms) they do not: the cap thins them to
    ≥ 10 Hz, also when some runs cost 52 ms (the cap is on the share over a second,
    not on the last run).  At 10 even 10 Hz does not fit, and the share is kept."""
    from server.ground.predict import Phantom

    dt, up, down = 0.001, 4.0, 4.0
    state = {"k": 0}
    spent: list[tuple[float, float]] = []
    now = [0.0]

    def ask(kind, *args):
        if kind == "confirms":  # (a twin that foretells nothing: every re-sync runs)
            return False
        if kind == "sync":
            state["k"] = round(args[0][C["t"]] / dt)
            return state["k"]
        n = args[3]
        t = (state["k"] + np.arange(1, n + 1)) * dt
        state["k"] += n
        rows = np.zeros((n, 1 + len(SHOWN)))
        rows[:, 0] = t
        spent.append((now[0], n * us_per_tick * 1e-6 * (1 + jitter * (-1) ** len(spent))))
        return rows, spent[-1][1], 0.0

    ph = Phantom(ask, InputConfig, clock=lambda: now[0])
    row = np.zeros(len(ROW_COLUMNS))
    for step in range(1, 30 * 14):  # 30 Hz for 14 s; the first state comes down at 4 s
        now[0] = step / 30.0
        if now[0] < down:
            continue
        row[C["t"]] = round((now[0] - down) / dt) * dt  # onboard: session = monotonic
        status = {"heartbeat_ns": row[C["t"]] * 1e9}
        snap = {"row": row.copy(), "pre": np.zeros(1), "status": status}
        ph.step(snap, up, dt)
        if step == 30 * 6:
            first = ph.resyncs
    window = [c for t, c in spent if t > 6.0]
    share = sum(window) / (now[0] - 6.0)
    rate = (ph.resyncs - first) / (now[0] - 6.0)
    report(f"phantom_cap_{us_per_tick:g}_{jitter:g}", {"resyncs_per_s": rate, "cpu_share": share})
    assert share <= 0.5 + 0.02, share  # (the carry-on cycles: ~0.2 ms each)
    assert ph.held["no_newer_state"] == 0  # (a newer state every cycle here)
    # and said why: where 15 Hz does not fit, due cycles wait for the cap
    assert (ph.held["cpu_share"] > 30) == (us_per_tick * 8000e-6 * 15 > 0.5), ph.held
    if us_per_tick * 8000e-6 * 15 <= 0.5:
        assert rate >= 14.5, rate
    elif us_per_tick * 8000e-6 * 10 <= 0.5:
        assert 10.0 <= rate < 14.5 and share > 0.4, (rate, share)
    else:
        assert 4.0 <= rate < 9.0 and share > 0.35, (rate, share)  # (whole cycles of 33 ms)


def test_a_payload_the_file_does_not_know_is_reported_and_re_synced_never_drifting():
    """The hardware's case: the upper arm's tip payload is 20 % heavier than the file
    says.  The twin (the file) is wrong, the error says so, and each re-sync pulls it
    back to the measured state: the error does not grow over the run."""
    from server.plant.sim import load_model

    exact = phantom_errors("trep", "sc", 6.0, seconds=16.0, resync_s=0.5)
    heavy = load_model(SHIPPED_MODELS["trep"])
    body = heavy.body("u_tip_payload").id
    heavy.body_mass[body] *= 1.2
    heavy.body_inertia[body] *= 1.2
    r = phantom_errors("trep", "sc", 6.0, seconds=16.0, resync_s=0.5, onboard=heavy)
    report("phantom_payload_mismatch", r)
    assert exact["tip_err_p95_mm"] < 1e-6 < r["tip_err_p95_mm"]  # told, not hidden
    assert r["resync_tip_err_max_mm"] < 1e-6  # each re-sync starts where the arm was
    first, second = r["tip_err_p95_halves_mm"]
    assert second < 2.0 * first + 0.05, r  # no drift: later re-syncs as good as earlier


def test_members_out_of_the_band_are_re_synced_every_cycle_the_share_allows():
    """The band's members re-synced one each MEMBER_RESYNC_S once the band is whole; while
    some are out of it (at the start, after a plan's preview ran them all on the plan)
    one each cycle the ensemble's half core allows: a fake member of 40 ms CPU (an 8 s
    round trip's re-sync) makes the 8 whole within a second, where one each 0.25 s took 1.6 s."""
    from server.ground.predict import ENSEMBLE_SHARE, MEMBER_RESYNC_S, Phantom

    dt, up, down, cost = 0.001, 4.0, 4.0, 0.040
    state = {"k": 0}
    synced = [False] * 8
    spent: list[tuple[float, float]] = []
    now = [0.0]

    def ask(kind, *args):
        if kind == "confirms":
            return False
        if kind == "sync":
            state["k"] = round(args[0][C["t"]] / dt)
            return state["k"]
        if kind == "member":
            synced[synced.index(False) if False in synced else 0] = True
            spent.append((now[0], cost))
            return cost, synced.count(False)
        n = args[3]
        rows = np.zeros((n, 1 + len(SHOWN) + 2))
        rows[:, 0] = (state["k"] + np.arange(1, n + 1)) * dt
        state["k"] += n
        return rows, 0.001, 0.0

    ph = Phantom(ask, InputConfig, clock=lambda: now[0], members=8)
    row = np.zeros(len(ROW_COLUMNS))
    whole_at: list[float] = []
    for step in range(1, 30 * 16):  # 30 Hz for 16 s; the first state comes down at 4 s
        now[0] = step / 30.0
        if now[0] < down:
            continue
        if step == 30 * 10:  # a plan's preview ran every member on the plan
            synced[:] = [False] * 8
            ph.members_behind = 8  # (as the worker says at the next member's re-sync)
        row[C["t"]] = round((now[0] - down) / dt) * dt
        snap = {
            "row": row.copy(),
            "pre": np.zeros(1),
            "status": {"heartbeat_ns": row[C["t"]] * 1e9},
        }
        ph.step(snap, up, dt)
        if all(synced) and (not whole_at or whole_at[-1] < 10.0 <= now[0]):
            whole_at.append(now[0])
    assert whole_at[0] - down <= 1.0, whole_at  # from the start
    assert whole_at[1] - 10.0 <= 1.0, whole_at  # after the preview
    # once whole, one each MEMBER_RESYNC_S; and never past the ensemble's share
    calm = [t for t, _ in spent if 6.0 < t < 10.0]
    assert len(calm) == pytest.approx(4.0 / MEMBER_RESYNC_S, abs=1.5), len(calm)
    for t0 in np.arange(4.0, 15.0, 0.5):
        used = sum(c for t, c in spent if t0 < t <= t0 + 1.0)
        assert used <= ENSEMBLE_SHARE + 1e-9, (t0, used)
