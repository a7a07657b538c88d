"""Every websocket message is one of the typed classes of server/console/messages.py,
and docs/protocol.md (what the page's side is written from) names them all."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel, TypeAdapter

from server.console import messages as m
from tests.serve_util import console_app

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
OUT = {"hello": m.HelloMsg, "telemetry": m.TelemetryMsg, "lease": m.LeaseMsg, "error": m.ErrorMsg}
NESTED = (m.LeaseStatus, m.RecordingStatus, m.ReplayStatus)


def _fields(cls: type[BaseModel]) -> set[str]:
    return set(cls.model_fields) - {"type"}


def _doc_row(kind: str) -> str:
    row = re.search(rf"^\| `{kind}` \|.*$", DOC, re.M)
    assert row, f"docs/protocol.md has no row for message type '{kind}'"
    return row.group(0)


@pytest.mark.parametrize("kind", ["input", "estop", "reset", "take", *OUT])
def test_the_protocol_document_names_every_message_and_field(kind):
    row = _doc_row(kind)
    cls = OUT.get(kind) or (m.InputMsg if kind == "input" else None)
    for field in _fields(cls) if cls else ():
        assert f"`{field}`" in row, f"docs/protocol.md: '{kind}' does not name `{field}`"


def test_the_document_names_the_nested_fields():
    telemetry = _doc_row("telemetry")
    for cls in NESTED:
        for field in _fields(cls):
            assert f"`{field}`" in telemetry, (cls.__name__, field)


def test_what_the_server_sends_parses_as_its_type(tmp_path):
    out = TypeAdapter(m.HelloMsg | m.TelemetryMsg | m.LeaseMsg | m.ErrorMsg)
    seen: dict[str, dict] = {}
    with TestClient(console_app(tmp_path)) as client:
        with client.websocket_connect("/ws") as ws:
            ws.send_text(json.dumps({"type": "input", "seq": 1}))  # refused: an error
            while set(seen) != {"hello", "telemetry", "error"}:
                raw = json.loads(ws.receive_text())
                parsed = out.validate_python(raw)
                assert parsed.type == raw["type"]
                assert set(raw) == set(type(parsed).model_fields), raw["type"]
                seen.setdefault(raw["type"], raw)
    tel = seen["telemetry"]
    assert tel["state"] is not None and "x_b" in tel["state"]
    assert tel["you"] == seen["hello"]["you"]
    assert "axes" in seen["error"]["message"] or "buttons" in seen["error"]["message"]


def test_a_non_finite_state_value_goes_out_as_null():
    msg = m.TelemetryMsg(
        state={"x_b": 0.0, "dx_b": float("nan")},
        status={"running": True},
        recording=m.RecordingStatus(
            recording=None, name=None, ticks=0, duration_s=0.0, lost_ticks=0, lag_ms=0.0,
            max_lag_ms=0.0, error=None, folder="r", used_bytes=0, free_bytes=None, keep_bytes=1.0,
        ),
        replay=None,
    )  # fmt: skip
    assert json.loads(msg.model_dump_json())["state"]["dx_b"] is None
