"""MCAP and CSV made from a recording; the operator input taken back out of them."""

from __future__ import annotations

import io
import json

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader

from server.control.exchange import EV_ESTOP, RING_FIELDS, RING_ROW, Exchange
from server.errors import InputFileError
from server.inputfile import SessionEvent
from server.recording.as_csv import csv_chunks
from server.recording.as_mcap import mcap_chunks
from server.recording.store import RecordingStore
from server.recording.track import applied_input, track_from_mcap, track_from_recording
from server.recording.writer import Recorder
from server.signals import INT_COLUMNS, LOG_COLUMNS, N_AXES, N_BUTTONS, ROW_COLUMNS

NL = len(ROW_COLUMNS)
N = 2500


def _fields(name: str) -> int:
    return NL + RING_FIELDS.index(name)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 2.5 s recording of synthetic ticks: the stick pushed from 0.5 s to 1.5 s, the
    input stale for 100 ticks, one e-stop and one modes event."""
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(N, RING_ROW))
    for c in INT_COLUMNS:
        rows[:, ROW_COLUMNS.index(c)] = rng.integers(0, 2, N)
    rows[:, 0] = np.arange(N) * 0.001
    rows[:, _fields("input_seq")] = np.arange(N) // 16
    rows[:, _fields("connected")] = 1.0
    rows[:, _fields("armed")] = (np.arange(N) >= 100).astype(float)
    rows[:, _fields("stale")] = ((np.arange(N) >= 2000) & (np.arange(N) < 2100)).astype(float)
    ax0, b0 = _fields("ax0"), _fields("b0")
    rows[:, ax0 : ax0 + N_AXES] = 0.0
    rows[:, b0 : b0 + N_BUTTONS] = 0.0
    push = (np.arange(N) >= 500) & (np.arange(N) < 1500)
    rows[push, ax0 + 1] = -0.8
    rows[push, b0 + 4] = 1.0
    # what the loop applied: an e-stop before tick 700, mode set 2 from tick 2200 on
    rows[:, _fields("events")] = 0.0
    rows[700, _fields("events")] = EV_ESTOP
    rows[:, _fields("modes_version")] = np.where(np.arange(N) >= 2200, 2.0, 1.0)
    root = tmp_path_factory.mktemp("rec")
    store = RecordingStore(root)
    ex = Exchange.create()
    try:
        rec = Recorder(store, ex, 0.001, lambda: True)
        rec_id = rec.begin("sc", {"upper": {"role": "teleop"}}, version=1)
        for k in range(N):
            ex.ring_push(k, rows[k])
            if k == 700:
                rec.event("estop", source="test")
                rec.event(
                    "input",
                    seq=44,
                    t_browser_ms=1.5,
                    axes=[0, -0.8, 0, 0],
                    buttons=[0.0] * N_BUTTONS,
                    client=1,
                    source="gamepad",
                )
        rec.event("modes", preset="dls", config={"upper": {"ik": "dls"}}, version=2)
        rec.end("test")
    finally:
        ex.close()
    return store, rec_id, rows


def test_csv_has_every_tick_and_the_spec_columns(recorded):
    store, rec_id, rows = recorded
    frame = pl.read_csv(io.BytesIO(b"".join(csv_chunks(store, rec_id))))
    assert frame.columns == list(LOG_COLUMNS)
    assert frame.height == N
    np.testing.assert_allclose(frame["t"].to_numpy(), np.arange(N) * 0.001)
    np.testing.assert_array_equal(frame["x_b"].to_numpy(), rows[:, 1])  # lossless floats
    assert frame["sigma_u"].dtype == pl.Int64


def test_mcap_has_json_schemas_channels_and_one_state_message_per_tick(recorded, tmp_path):
    store, rec_id, rows = recorded
    path = tmp_path / "r.mcap"
    path.write_bytes(b"".join(mcap_chunks(store, rec_id)))
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/state", "/input", "/modes", "/events", "/tf", "/scene"}
        for name in ("/state", "/input", "/modes", "/events"):
            ch = topics[name]
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
            json.loads(summary.schemas[ch.schema_id].data)  # a real JSON schema document
        # the robot in 3D, as Foxglove's own well-known schemas, at 50 Hz
        for name, schema in (
            ("/tf", "foxglove.FrameTransforms"),
            ("/scene", "foxglove.SceneUpdate"),
        ):
            ch = topics[name]
            assert ch.message_encoding == "protobuf"
            assert summary.schemas[ch.schema_id].name == schema
        counts = summary.statistics.channel_message_counts
        assert counts[topics["/tf"].id] == counts[topics["/scene"].id] == -(-N // 20)
        assert counts[topics["/state"].id] == N
        assert counts[topics["/input"].id] == 1
        assert counts[topics["/modes"].id] == 2  # the start configuration and the change
        states = []
        times = []
        for _s, ch, msg in reader.iter_messages(topics=["/state", "/events"]):
            if ch.topic == "/state":
                states.append(json.loads(msg.data))
                times.append(msg.log_time)
            elif json.loads(msg.data)["type"] == "estop":
                estop_time = msg.log_time
    assert [s["t"] for s in states[:3]] == [0.0, 0.001, 0.002]
    assert states[1234]["x_b"] == rows[1234, 1]
    assert set(LOG_COLUMNS) <= set(states[0])
    assert len(states[0]["input"]["buttons"]) == N_BUTTONS
    assert np.all(np.diff(times) == 1_000_000)  # 1 ms apart in log time
    assert times[690] <= estop_time <= times[710]  # events sit at the tick they happened


def test_the_input_taken_back_is_what_the_loop_applied(recorded, tmp_path):
    store, rec_id, rows = recorded
    axes, buttons, halt = applied_input(rows)
    assert np.all(axes[:100] == 0) and np.all(buttons[:100] == 0)  # not armed yet
    assert np.all(axes[2000:2100] == 0)  # stale: the loop applied nothing
    assert np.flatnonzero(halt).tolist() == list(range(2000, 2100))  # and zeroed at once
    assert axes[600, 1] == -0.8 and buttons[600, 4] == 1.0
    track = track_from_recording(store, rec_id)
    assert track.t[0] == 0.0 and track.duration == pytest.approx((N - 1) * 0.001)
    assert len(track.t) < 10  # change-compressed
    path = tmp_path / "r.mcap"
    path.write_bytes(b"".join(mcap_chunks(store, rec_id)))
    from_mcap, dt = track_from_mcap(path)
    assert dt == 0.001
    np.testing.assert_array_equal(from_mcap.t, track.t)
    np.testing.assert_array_equal(from_mcap.axes, track.axes)
    np.testing.assert_array_equal(from_mcap.buttons, track.buttons)
    np.testing.assert_array_equal(from_mcap.halt, track.halt)
    assert track.halt.any()
    # the session's own events, at the ticks the loop applied them (SPEC §7)
    assert track.start_config == {"upper": {"role": "teleop"}}
    assert track.events == (
        SessionEvent(700, estop=True),
        SessionEvent(2200, config={"upper": {"ik": "dls"}}),
    )
    assert from_mcap.events == track.events and from_mcap.start_config == track.start_config


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n" + b"x" * 40])
def test_a_bad_mcap_is_a_clear_error(tmp_path, content):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=r"bad\.mcap"):
        track_from_mcap(path)


def test_a_hardware_tick_without_truth_is_valid_json_with_nulls():
    from server.recording.as_mcap import _state_json

    row = [0.25] * RING_ROW
    row[LOG_COLUMNS.index("dx_b")] = float("nan")  # a hardware plant has no true base speed
    row[LOG_COLUMNS.index("xb_est")] = float("-inf")
    msg = json.loads(_state_json(row))
    assert msg["dx_b"] is None and msg["xb_est"] is None
    assert msg["x_b"] == 0.25 and len(msg["input"]["axes"]) == N_AXES


def test_a_recording_through_the_box_carries_its_word_on_each_step_in_the_csv(tmp_path):
    """Made through the I/O box (command_lag_ticks 1), the CSV has io_cmd_lag after the
    §8.2 columns (NaN where no fresh status came), for a fit from the file; a sim's
    CSV keeps the §8.2 columns only (test_csv_has_every_tick_and_the_spec_columns)."""
    rows = np.zeros((300, RING_ROW))
    rows[:, 0] = np.arange(300) * 0.001
    lag = np.where(np.arange(300) % 7 == 3, np.nan, 1.0)
    lag[50] = 2.0
    rows[:, _fields("io_cmd_lag")] = lag
    store = RecordingStore(tmp_path)
    ex = Exchange.create()
    try:
        rec = Recorder(store, ex, 0.001, lambda: True, command_lag_ticks=1)
        rec_id = rec.begin("sc", {}, version=1)
        for k in range(300):
            ex.ring_push(k, rows[k])
        rec.end("test")
    finally:
        ex.close()
    frame = pl.read_csv(io.BytesIO(b"".join(csv_chunks(store, rec_id))))
    assert frame.columns == [*LOG_COLUMNS, "io_cmd_lag"] and frame.height == 300
    np.testing.assert_array_equal(frame["io_cmd_lag"].to_numpy(), lag)
