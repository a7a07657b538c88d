"""The OpenAPI document is the contract (SPEC §6): every route's real answers, good
and bad, have a status code the document lists for that route, and a body that
validates against the schema it gives; 405s name what is allowed; presets, modes
and replay actions are enums."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.control.modes import PRESETS_2, PRESETS_3
from tests.serve_util import console_app, guard_of

UNKNOWN_ID = "20990101-000000-0000"  # well formed, never there
BAD_ID = "not-an-id"


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with TestClient(console_app(tmp_path_factory.mktemp("rec"))) as c:
        doc = c.get("/openapi.json").json()
        yield c, doc


def _resolve(doc: dict, schema: dict) -> dict:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        schema = doc["components"]["schemas"][name]
    return schema


def conforms(doc: dict, schema: dict, value: Any, where: str = "$") -> list[str]:
    """The JSON-schema subset FastAPI writes: $ref, type, properties, required,
    additionalProperties, items, anyOf/oneOf, enum, const."""
    s = _resolve(doc, schema)
    if "anyOf" in s or "oneOf" in s:
        options = s.get("anyOf", s.get("oneOf"))
        if any(not conforms(doc, o, value, where) for o in options):
            return []
        return [f"{where}: {json.dumps(value)[:80]} matches none of {len(options)} options"]
    if "enum" in s and value not in s["enum"]:
        return [f"{where}: {value!r} not in {s['enum']}"]
    if "const" in s and value != s["const"]:
        return [f"{where}: {value!r} != {s['const']!r}"]
    t = s.get("type")
    kinds = {"string": str, "boolean": bool, "object": dict, "array": list, "null": type(None)}
    if t == "integer" and not (isinstance(value, int) and not isinstance(value, bool)):
        return [f"{where}: {value!r} is not an integer"]
    if t == "number" and not (isinstance(value, int | float) and not isinstance(value, bool)):
        return [f"{where}: {value!r} is not a number"]
    if t in kinds and not isinstance(value, kinds[t]):
        return [f"{where}: {type(value).__name__} where the document says {t}"]
    out: list[str] = []
    if isinstance(value, dict):
        props = s.get("properties", {})
        out += [f"{where}: lacks required '{k}'" for k in s.get("required", []) if k not in value]
        extra = s.get("additionalProperties", True)
        for k, v in value.items():
            if k in props:
                out += conforms(doc, props[k], v, f"{where}.{k}")
            elif extra is False:
                out.append(f"{where}: '{k}' is not in the document")
            elif isinstance(extra, dict):
                out += conforms(doc, extra, v, f"{where}.{k}")
    if isinstance(value, list) and "items" in s:
        for i, v in enumerate(value[:50]):
            out += conforms(doc, s["items"], v, f"{where}[{i}]")
    return out


def _requests(path: str, method: str, op: dict) -> list[tuple[str, dict]]:
    """Good and bad calls of one operation: (url, request kwargs)."""
    urls = []
    if "{rec_id}" in path:
        for rid in (UNKNOWN_ID, BAD_ID):
            urls.append(path.replace("{rec_id}", rid).replace("{name}", "report.html"))
    elif "{action}" in path:
        urls += [path.replace("{action}", a) for a in ("pause", "stop", "jump")]
    else:
        urls.append(path)
    calls = []
    for url in urls:
        if "requestBody" in op:
            calls += [
                (url, {"json": {}}),
                (url, {"json": {"bogus": 1}}),
                (url, {"content": b"\x80\xff", "headers": {"content-type": "text/plain"}}),
            ]
        else:
            calls.append((url, {}))
            if any(p["in"] == "query" for p in op.get("parameters", [])):
                calls.append((url + "?after=-3", {}))
    return calls


def test_every_answer_has_a_documented_code_and_body(api):
    client, doc = api
    seen, wrong = 0, []
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            if path == "/api/control/restart":
                continue  # restarts the control process the other calls are checked against
            for url, kw in _requests(path, method, op):
                guard_of(client.app)._changes.clear()  # a 429 is documented, but not the aim
                r = client.request(method.upper(), url, **kw)
                seen += 1
                documented = op["responses"].get(str(r.status_code))
                if documented is None:
                    wrong.append(f"{method.upper()} {url}: {r.status_code} not documented "
                                 f"({sorted(op['responses'])}): {r.text[:120]}")  # fmt: skip
                    continue
                content = documented.get("content", {})
                if "application/json" in content and r.headers.get("content-type", "").startswith(
                    "application/json"
                ):
                    schema = content["application/json"].get("schema", {})
                    problems = conforms(doc, schema, r.json())
                    wrong += [f"{method.upper()} {url} {r.status_code}: {p}" for p in problems]
    assert seen > 45
    assert wrong == [], "\n".join(wrong)


def test_a_wrong_method_is_a_documented_405_that_says_what_is_allowed(api):
    client, doc = api
    for path, ops in doc["paths"].items():
        if "{" in path:
            continue
        allowed = {m.upper() for m in ops}
        # (a path another template also matches: /api/recordings/status is an id there)
        also = {m.upper() for other, o in doc["paths"].items()
                if re.fullmatch(re.sub(r"\{[^}]+\}", "[^/]+", other), path) for m in o}  # fmt: skip
        method = next((m for m in ("DELETE", "PATCH", "PUT", "POST") if m not in also), None)
        if method is None:
            continue
        guard_of(client.app)._changes.clear()  # (the change-rate limit is not under test)
        r = client.request(method, path)
        assert r.status_code == 405, (method, path, r.status_code)
        got = {m.strip() for m in r.headers["allow"].split(",")}
        assert allowed <= got, (path, got)
        for op in ops.values():
            assert "405" in op["responses"] and "Allow" in op["responses"]["405"]["headers"]


def test_presets_modes_and_actions_are_enums_and_422_is_the_body_sent(api):
    client, doc = api
    s = doc["components"]["schemas"]
    # the presets this server's model offers, not the other model's it would refuse
    assert s["ModesUpdate"]["properties"]["preset"]["anyOf"][0]["enum"] == list(PRESETS_2)
    assert s["ReplayStart"]["properties"]["preset"]["enum"] == list(PRESETS_2)
    assert not [p for p in PRESETS_3 if p in json.dumps(doc)]
    action = next(p for p in doc["paths"]["/api/replay/{action}"]["post"]["parameters"])
    assert set(_resolve(doc, action["schema"])["enum"]) == {"pause", "resume", "stop"}
    arm = _resolve(doc, s["ArmMode"])["properties"]
    assert "enum" in _resolve(doc, arm["role"]) and "enum" in _resolve(doc, arm["ik"])
    assert "additionalProp1" not in json.dumps(doc)
    # the 422 the server sends is the one documented
    r = client.put("/api/modes", json={"set": "x"})
    assert r.status_code == 422 and conforms(doc, s["Invalid"], r.json()) == []
    r = client.put("/api/modes", json={"preset": "warp"})  # refused by the server, in words
    assert r.status_code == 422 and re.search("known presets: sc", r.json()["detail"])
    assert conforms(doc, s["Invalid"], r.json()) == []
    assert "HTTPValidationError" not in s


def test_a_recording_id_is_declared_and_a_malformed_one_is_no_such_path(api):
    client, doc = api
    op = doc["paths"]["/api/recordings/{rec_id}"]["get"]
    (param,) = [p for p in op["parameters"] if p["name"] == "rec_id"]
    assert re.fullmatch(param["schema"]["pattern"], UNKNOWN_ID)
    assert not re.fullmatch(param["schema"]["pattern"], BAD_ID)
    for url in (f"/api/recordings/{BAD_ID}", f"/api/recordings/{BAD_ID}.mcap"):
        r = client.get(url)
        assert r.status_code == 404 and "detail" in r.json(), (url, r.status_code)


def test_allow_on_a_download_names_the_download_s_methods_only(api):
    client, _doc = api
    guard_of(client.app)._changes.clear()
    r = client.put(f"/api/recordings/{UNKNOWN_ID}.mcap")
    assert r.status_code == 405 and r.headers["allow"] == "GET"


def test_a_patch_body_is_strict_and_the_document_says_what_it_needs(api):
    client, doc = api
    upd = doc["components"]["schemas"]["RecordingUpdate"]
    assert upd["minProperties"] == 1  # {} is refused, and the document says so
    listed = client.get("/api/recordings").json()
    rec_id = listed[0]["id"] if listed else UNKNOWN_ID
    for body in ({"keep": 0}, {"keep": "yes"}, {"name": 3}, {}):
        guard_of(client.app)._changes.clear()
        r = client.patch(f"/api/recordings/{rec_id}", json=body)
        assert r.status_code == 422, (body, r.status_code, r.text)


def test_what_the_document_allows_of_modes_grids_and_series_the_server_takes(api):
    """#36 item 7: a peer's fuzzing found requests the document allowed and the server
    refused: a modes `set` of any key and value, a sweep grid of any key, any series
    columns.  Now each is derived from what the server validates: every settable key with
    its type and bounds (links_u, the model's, is none of them), the grid's keys, the
    log columns."""
    import re as re_

    from server.control.config import ControlConfig
    from server.overrides import known_keys
    from server.recording.series import MAX_COLUMNS

    client, doc = api
    s = doc["components"]["schemas"]
    sets = s["ModesUpdate"]["properties"]["set"]
    keys = set(known_keys(ControlConfig)) - {"links_u"}
    assert set(sets["propertyNames"]["enum"]) == keys == set(sets["properties"])
    assert sets["additionalProperties"] is False
    dz = sets["properties"]["input.deadzone"]
    assert dz["type"] == "number" and "maximum" in dz  # its bounds, as declared
    assert client.put("/api/modes", json={"set": {"links_u": 3}}).status_code == 422
    bound = dz["maximum"]  # the document's bound is the server's
    assert (
        client.put("/api/modes", json={"set": {"input.deadzone": bound + 0.01}}).status_code == 422
    )
    assert client.put("/api/modes", json={"set": {"input.deadzone": bound}}).status_code == 200
    assert client.put("/api/modes", json={"preset": "sc", "set": {}}).status_code == 200
    client.put("/api/modes", json={"set": {"input.deadzone": ControlConfig().input.deadzone}})
    grid = _resolve(doc, s["SweepStart"])["properties"]["grid"]
    assert set(grid["propertyNames"]["enum"]) == keys
    series = next(p for p in doc["paths"]["/api/recordings/{rec_id}/series"]["get"]["parameters"]
                  if p["name"] == "columns")  # fmt: skip
    pattern = re_.compile(series["schema"]["pattern"])
    assert pattern.match("x_b") and pattern.match("x_b,det_j_u,q_u3")
    for bad in ("t", "nope", "x_b,", ",x_b", "x_b,t", ",".join(["x_b"] * (MAX_COLUMNS + 1))):
        assert not pattern.match(bad), bad
