"""TLS (SPEC §10, §8.1): HTTPS and WSS on the same port with a self-signed
certificate, the relayed 3D view too, a Secure cookie; bad certificates and plain
HTTP off loopback are refused at start, naming what to fix."""

from __future__ import annotations

import asyncio
import datetime
import http.client
import ipaddress
import json
import ssl
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from fastapi.testclient import TestClient
from pydantic import ValidationError

from server.console.settings import Settings
from tests.serve_util import ServerProcess, console_app

TOKEN = "tls-test-operator-token"


def make_cert(folder: Path, name: str = "console") -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 and localhost, and its key (PEM)."""
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "trep test console")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            ),
            critical=False,
        )
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = folder / f"{name}.crt", folder / f"{name}.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return cert_path, key_path


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> tuple[Path, Path]:
    return make_cert(tmp_path_factory.mktemp("tls"))


@pytest.fixture(scope="module")
def tls_server(tmp_path_factory, certs):
    cert, key = certs
    log = tmp_path_factory.mktemp("tls-serve") / "serve.log"
    srv = ServerProcess(log, 300, "--tls-cert", str(cert), "--tls-key", str(key),
                        "--token", TOKEN)  # fmt: skip
    srv.url = srv.url.replace("http://", "https://")
    srv.ctx = ssl.create_default_context(cafile=str(cert))
    t_end = time.monotonic() + 60
    while True:
        try:
            req = urllib.request.Request(
                srv.url + "/api/health", headers={"authorization": f"Bearer {TOKEN}"}
            )
            with urllib.request.urlopen(req, context=srv.ctx, timeout=2) as r:
                if json.load(r)["status"] == "ok":
                    break
        except OSError:
            pass
        assert srv.proc.poll() is None, srv.log()
        assert time.monotonic() < t_end, srv.log()
        time.sleep(0.2)
    yield srv
    srv.stop()


def _login_cookie(srv) -> str:
    req = urllib.request.Request(
        srv.url + "/login", data=f"token={TOKEN}".encode(), method="POST",
        headers={"content-type": "application/x-www-form-urlencoded"},
    )  # fmt: skip

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(urllib.request.HTTPSHandler(context=srv.ctx), NoRedirect())
    try:
        opener.open(req, timeout=5)
    except urllib.error.HTTPError as exc:  # the 303 to the console
        assert exc.code == 303
        return exc.headers["set-cookie"]
    raise AssertionError("the login did not redirect")


def test_https_and_wss_on_the_same_port_with_a_secure_cookie(tls_server):
    srv = tls_server
    with pytest.raises((urllib.error.URLError, http.client.HTTPException, ConnectionError)):
        # plain HTTP is not served on that port
        urllib.request.urlopen(srv.url.replace("https://", "http://") + "/api/health", timeout=3)
    cookie = _login_cookie(srv)
    assert "Secure" in cookie and "HttpOnly" in cookie
    session = cookie.split(";")[0]
    wss = srv.url.replace("https://", "wss://")
    # websockets' asyncio client: its sync one reads in a thread of its own while the
    # caller writes, and Python's SSL sockets are not safe for that (an "[SSL] internal
    # error" on a loaded run). (open_timeout: a TLS handshake on a loaded 2-core machine
    # took over 10 s once.)
    hello, first = asyncio.run(_wss_first(wss + "/ws", srv.ctx, session, 2))
    assert hello["type"] == "hello" and hello["viser_path"] == "/viser/"
    assert hello["insecure"] is False
    assert first["type"] == "telemetry"
    # the 3D view, relayed through the same port (viser itself serves plain HTTP on
    # loopback): its page and its socket over TLS
    req = urllib.request.Request(srv.url + "/viser/", headers={"cookie": session})
    with urllib.request.urlopen(req, context=srv.ctx, timeout=5) as r:
        assert r.status == 200 and b"<html" in r.read().lower()
    (view,) = asyncio.run(_wss_first(wss + "/viser", srv.ctx, session, 1, ["viser-v1.1.1"]))
    assert view  # viser's first message, relayed


async def _wss_first(url: str, ctx: ssl.SSLContext, session: str, n: int,
                     subprotocols: list[str] | None = None) -> list:  # fmt: skip
    """The first n messages of a WSS socket (JSON decoded where they are text)."""
    from websockets.asyncio.client import connect as aconnect

    async with aconnect(url, ssl=ctx, additional_headers={"cookie": session},
                        subprotocols=subprotocols, open_timeout=30) as ws:  # fmt: skip
        out = []
        for _ in range(n):
            m = await asyncio.wait_for(ws.recv(), 10)
            out.append(json.loads(m) if isinstance(m, str) else m)
        return out


@pytest.mark.parametrize(
    ("which", "pattern"),
    [
        ("folder", r"tls_cert: .* is a folder, not a PEM file"),
        ("missing", r"tls_key: cannot read .*nothere.key"),
        ("mismatch", r"tls_key: .*other.key does not belong to the certificate"),
        ("garbage", r"tls_cert: .*garbage.crt holds no PEM certificate"),
        ("one", r"--tls-cert and --tls-key go together"),
    ],
)
def test_a_bad_certificate_or_key_stops_the_server_at_start_naming_the_file(
    tmp_path, certs, which, pattern
):
    cert, key = certs
    _, other_key = make_cert(tmp_path, "other")
    garbage = tmp_path / "garbage.crt"
    garbage.write_text("not a certificate\n")
    kw = {
        "folder": {"tls_cert": tmp_path, "tls_key": key},
        "missing": {"tls_cert": cert, "tls_key": tmp_path / "nothere.key"},
        "mismatch": {"tls_cert": cert, "tls_key": other_key},
        "garbage": {"tls_cert": garbage, "tls_key": key},
        "one": {"tls_cert": cert},
    }[which]
    with pytest.raises(ValidationError, match=pattern):
        Settings(**kw)


def test_trep_serve_with_a_folder_for_a_certificate_exits_naming_it(tmp_path, certs):
    _, key = certs
    trep = Path(sys.executable).with_name("trep")
    r = subprocess.run(
        [str(trep), "serve", "--tls-cert", str(tmp_path), "--tls-key", str(key)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert f"{tmp_path} is a folder" in r.stderr


def test_plain_http_off_loopback_is_refused_unless_asked_for_and_then_the_page_is_told(
    tmp_path, certs
):
    with pytest.raises(ValidationError, match=r"serve over TLS .*--insecure-http"):
        Settings(host="0.0.0.0", token=TOKEN)
    cert, key = certs
    assert Settings(host="0.0.0.0", token=TOKEN, tls_cert=cert, tls_key=key).insecure is False
    # (the app under TestClient binds nothing: the host is only what it was told)
    app = console_app(tmp_path, host="0.0.0.0", token=TOKEN, insecure_http=True)
    with TestClient(app) as client:
        client.headers["authorization"] = f"Bearer {TOKEN}"
        with client.websocket_connect("/ws") as ws:
            assert json.loads(ws.receive_text())["insecure"] is True
