"""One validated settings object for `trep serve` (pydantic-settings; TREP_* env)."""

from __future__ import annotations

import functools
import ipaddress
import ssl
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from server.control.model import AnalyticModel
from server.control.modelcheck import analytic_model, check_model
from server.errors import PlantError
from server.ground.link import LinkConfig
from server.plant.calibration import DEFAULT_CALIBRATION, load_calibration
from server.plant.hardware import parse_hostport
from server.plant.sim import (
    DEFAULT_MODEL,
    PLANT_MODELS,
    SHIPPED_MODELS,
    check_truth,
    load_model,
    model_links,
)

Port = Annotated[int, Field(ge=1, le=65535)]
MIN_TOKEN = 12


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TREP_", extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: Port = 8000
    plant: Literal["sim", "hardware"] = "sim"
    io: str | None = None  # HOST:PORT of the I/O box, for the hardware plant
    token: SecretStr | None = None  # env TREP_TOKEN
    recordings: Path = Path("recordings")
    calibration: Path = DEFAULT_CALIBRATION  # the testbed's, for the hardware plant
    model: Path = DEFAULT_MODEL  # MJCF of the sim plant, or a shipped model's name
    # what the sim plant really runs, when it differs from `model` (SPEC §14)
    plant_model: Path | None = None
    # the calibration run's length (SPEC §14: 60-120 s; shorter runs only fit less)
    calibration_s: Annotated[float, Field(ge=20.0, le=120.0, allow_inf_nan=False)] = 90.0
    viser_port: Port = 8081
    viser_host: str = "127.0.0.1"
    preset: str | None = None  # at start; None: the model's default (sc, or SC-e)
    staleness_ms: Annotated[float, Field(ge=20.0, le=1000.0)] = 100.0
    telemetry_hz: Annotated[float, Field(ge=10.0, le=200.0)] = 60.0
    max_message_bytes: Annotated[int, Field(ge=256, le=1_000_000)] = 4096
    # Stop by itself after this long (tests and demos; 0 = run until stopped).
    max_lifetime_s: Annotated[float, Field(ge=0.0)] = 0.0
    # HTTPS and WSS on the same port (SPEC §10); off loopback, required unless
    # insecure_http says the operator knows what that gives away.
    # retention (SPEC §7): finished recordings beyond this many GB, oldest first, go
    keep_gb: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 20.0
    # below this much free disk the recording stops (control goes on)
    min_free_gb: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 1.0
    tls_cert: Path | None = None
    tls_key: Path | None = None
    insecure_http: bool = False
    # [HOST:]PORT of the live Foxglove server (SPEC §6.1); loopback unless a token and
    # TLS are in force (it publishes only: it takes no commands)
    foxglove: str | None = None
    # training (SPEC §13): an instructor's folder of task files beside the shipped ones;
    # the database URL (None: a SQLite file in the recordings folder)
    tasks: Path | None = None
    db: Annotated[str, Field(min_length=1, max_length=500)] | None = None
    # the emulated space link at start (SPEC §12): the round trip, half each way unless
    # a way is given; jitter (order kept) and loss; changeable from the page
    link_delay: Annotated[float, Field(ge=0.0, le=60.0, allow_inf_nan=False)] = 0.0
    uplink_delay: Annotated[float, Field(ge=0.0, le=30.0, allow_inf_nan=False)] | None = None
    downlink_delay: Annotated[float, Field(ge=0.0, le=30.0, allow_inf_nan=False)] | None = None
    link_jitter: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.0
    link_loss: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    # the e-stop never waits for an emulated link; "delayed" trains with a stop that
    # travels the uplink (the sim plant only: a real stop is immediate)
    link_estop: Literal["immediate", "delayed"] = "immediate"
    # the phantom's band (SPEC §12): its ensemble's twins; 0: no band
    band_members: Annotated[int, Field(ge=0, le=32)] = 8
    # past this tip radius (mm) the page says why the band is wide, and a plan's preview
    # marks the stretch (its commit asks once more)
    band_wide_mm: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 2.0

    @property
    def foxglove_address(self) -> tuple[str, int]:
        assert self.foxglove is not None
        host, sep, port = self.foxglove.rpartition(":")
        return (host.strip("[]") if sep and host else "127.0.0.1"), int(port)

    @property
    def tls(self) -> bool:
        return self.tls_cert is not None

    @property
    def insecure(self) -> bool:
        """Served off loopback over plain HTTP (the page says why that matters)."""
        return not self.tls and not is_loopback(self.host)

    @property
    def scheme(self) -> str:
        return "https" if self.tls else "http"

    @field_validator("model", mode="before")
    @classmethod
    def _shipped(cls, v: object) -> object:
        return SHIPPED_MODELS.get(v, v) if isinstance(v, str) else v

    @field_validator("plant_model", mode="before")
    @classmethod
    def _truth(cls, v: object) -> object:
        return PLANT_MODELS.get(v, v) if isinstance(v, str) else v

    @property
    def link(self) -> LinkConfig:
        half = self.link_delay / 2
        return LinkConfig(
            up_s=half if self.uplink_delay is None else self.uplink_delay,
            down_s=half if self.downlink_delay is None else self.downlink_delay,
            jitter_s=self.link_jitter,
            loss=self.link_loss,
        )

    @property
    def arms(self) -> AnalyticModel:
        """The controllers' model of the model file (both arms' chains, the base)."""
        return _arms(self.model)

    @property
    def links_u(self) -> int:
        """The model's upper arm: 2 links, or 3 (`redundant`, SPEC §2.6)."""
        return model_links(self.model)

    @property
    def start_preset(self) -> str:
        from server.control.modes import DEFAULT_PRESET

        return self.preset or DEFAULT_PRESET[self.links_u]

    @model_validator(mode="after")
    def _safe(self) -> Settings:
        if self.link_estop == "delayed" and self.plant != "sim":
            raise ValueError(
                "--link-estop delayed trains on the sim plant only: on the hardware "
                "the e-stop is immediate (the arms are in the room)"
            )
        if not is_loopback(self.host) and self.token is None:
            raise ValueError(
                f"host {self.host} is not loopback: an operator token is required "
                "(--token or TREP_TOKEN)"
            )
        _check_tls(self.tls_cert, self.tls_key)
        if self.insecure and not self.insecure_http:
            raise ValueError(
                f"host {self.host} is not loopback: serve over TLS (--tls-cert FILE "
                "--tls-key FILE), or pass --insecure-http to send the token in clear "
                "(and browsers give no gamepad to a page on plain HTTP)"
            )
        if self.foxglove is not None:
            host, sep, port = self.foxglove.rpartition(":")
            if not port.isdigit() or not 0 <= int(port) <= 65535:
                raise ValueError(f"foxglove: '{self.foxglove}' is not [HOST:]PORT (e.g. 8765)")
            host = host.strip("[]") if sep and host else "127.0.0.1"
            if not is_loopback(host) and (self.token is None or not self.tls):
                raise ValueError(
                    f"foxglove: host {host} is not loopback: that needs a token and TLS "
                    "(--token, --tls-cert/--tls-key)"
                )
            if int(port) in (self.port, self.viser_port):
                raise ValueError("foxglove: its port must differ from --port and the 3D view's")
        if not is_loopback(self.viser_host):
            # Remote pages get the view through the console's port, behind the token.
            raise ValueError("viser_host must be a loopback address (the 3D view is relayed)")
        if self.token is not None and len(self.token.get_secret_value()) < MIN_TOKEN:
            raise ValueError(
                f"the token is shorter than {MIN_TOKEN} characters; make one with: "
                "python -c 'import secrets; print(secrets.token_urlsafe())'"
            )
        try:
            links = self.links_u
        except PlantError as exc:
            raise ValueError(str(exc)) from None
        if self.preset is not None:
            from server.control.modes import preset
            from server.errors import ConfigError

            try:
                preset(self.preset, links)
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
        if self.plant == "hardware":
            if links != 2:
                raise ValueError(
                    f"plant 'hardware' drives the testbed's two 2-link arms; the model "
                    f"{self.model.name} has a 3-link upper arm, which the I/O box protocol "
                    "(docs/hardware-protocol.md) does not carry: use --plant sim with it"
                )
            if not self.io:
                raise ValueError("plant 'hardware' needs --io HOST:PORT of the I/O box")
            parse_hostport(self.io)
            try:
                load_calibration(self.calibration)
            except PlantError as exc:
                raise ValueError(str(exc)) from None
        elif self.io:
            raise ValueError("--io is for --plant hardware; the sim plant has no I/O box")
        else:
            # Checked here, not in the control process, so a bad file is named at start.
            try:
                check_model(self.model)
                if self.plant_model is not None:
                    check_truth(self.model, self.plant_model)
            except PlantError as exc:
                raise ValueError(str(exc)) from None
        if self.plant_model is not None and self.plant == "hardware":
            raise ValueError(
                "--plant-model is for --plant sim; the emulated I/O box takes "
                "`trep emulator --model FILE`"
            )
        if self.viser_port == self.port:
            raise ValueError("viser_port must differ from port")
        return self


def _check_tls(cert: Path | None, key: Path | None) -> None:
    """Both or neither; readable files that belong together (named if not)."""
    if (cert is None) != (key is None):
        raise ValueError("tls: --tls-cert and --tls-key go together: give both")
    if cert is None or key is None:
        return
    for what, path, marker in (
        ("tls_cert", cert, b"CERTIFICATE-----"),
        ("tls_key", key, b"PRIVATE KEY-----"),
    ):
        if path.is_dir():
            raise ValueError(f"{what}: {path} is a folder, not a PEM file")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"{what}: cannot read {path}: {exc.strerror}") from None
        if marker not in data:
            kind = "certificate" if what == "tls_cert" else "private key"
            raise ValueError(f"{what}: {path} holds no PEM {kind}")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        ctx.load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        why = exc.reason or str(exc)
        if "KEY_VALUES_MISMATCH" in str(exc) or "key values mismatch" in str(exc).lower():
            raise ValueError(f"tls_key: {key} does not belong to the certificate {cert}") from None
        raise ValueError(f"tls: {cert} / {key} is not a PEM certificate and key ({why})") from None


@functools.lru_cache(maxsize=4)
def _arms(path: Path) -> AnalyticModel:
    return analytic_model(load_model(path))
