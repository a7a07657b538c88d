"""The OpenAPI document drives a property-based suite (schemathesis): for every
operation, requests generated from the document itself, valid and not, get an answer
the document allows (a listed status code, its body schema, its headers, its content
type) and never a server error.  A client generated from the document can trust it."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis import GenerationMode, checks

from tests.serve_util import console_app, guard_of

# The document of an app built for it (nothing started); the one served is below.
# Restarting the control process is tested in tests/console/test_app.py: here it would
# pull the loop from under every other call.
SCHEMA = schemathesis.openapi.from_dict(
    console_app(Path(tempfile.mkdtemp(prefix="trep-doc-"))).openapi()
).exclude(path="/api/control/restart")
SCHEMA.config.generation.update(modes=list(GenerationMode))  # valid requests and invalid
CHECKS = [
    checks.not_a_server_error,
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_schema_conformance,
    checks.response_headers_conformance,
    checks.negative_data_rejection,  # what the document forbids is refused
    checks.positive_data_acceptance,  # what it allows is not refused as invalid
]


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(
        console_app(tmp_path_factory.mktemp("rec")), raise_server_exceptions=False
    ) as c:
        yield c


# A mode document valid by its schema may still be refused: its values and their
# combinations are the controllers' to judge (a 422 with the reason, documented); so
# are a sweep's grid keys and values.
JUDGED = {"PUT /api/modes", "POST /api/recordings/{rec_id}/sweep"}


@SCHEMA.parametrize()
@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))  # fmt: skip
def test_every_operation_answers_as_its_document_says(client, case):
    guard_of(client.app)._changes.clear()  # the change-rate limit (a documented 429) aside
    kw = case.as_transport_kwargs(base_url="http://testserver")
    response = client.request(**{k: v for k, v in kw.items() if k != "timeout"})
    judged = f"{case.method.upper()} {case.path}" in JUDGED
    case.validate_response(response, checks=[c for c in CHECKS if not (
        judged and c is checks.positive_data_acceptance)])  # fmt: skip
