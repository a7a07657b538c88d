"""What the console tells its pages: the telemetry message of each loop snapshot at
telemetry_hz (latest value wins: a slow page skips values), the hello of a new page,
and the edges of the loop's state the event log tells."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

from server.console.clients import Client
from server.console.messages import HelloMsg, LeaseStatus, TelemetryMsg
from server.control.model import det_e_max
from server.plant.base import fault_text

log = logging.getLogger(__name__)


def _finite(obj: Any) -> Any:
    """JSON has no NaN/∞: send null instead."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    return obj


class Broadcasting:
    """The Console's telemetry side (its state is the Console's)."""

    def telemetry(self, snap: dict[str, Any] | None = None) -> TelemetryMsg | None:
        """The telemetry message of a loop snapshot (the latest one if none is given)."""
        snap = self.control.snapshot() if snap is None else snap
        if snap is None:
            return None
        snap = _finite(snap)
        snap["status"]["process_alive"] = self.control.process_alive()
        return TelemetryMsg(
            state=snap["state"],
            status=snap["status"],
            driver=self.driver,
            lease=self._lease_status(),
            events_seq=self.notices.last,
            clients=len(self.clients),
            t_server=time.time(),
            link=self.link.cfg,
            t_onboard=snap["state"].get("t"),
            input_from=snap.get("input_from"),
            predicted=self.phantom.phantom.latest,
            predict_err=self.phantom.phantom.error if self.phantom.phantom.latest else None,
            estop_lands_in_s=self.control.estop_lands_in,
            in_flight=self.control.in_flight(),
            plan=self.plan.status(),
            fit=self.fit_text,
            **self._sessions(),
        )

    def _lease_status(self) -> LeaseStatus:
        names = {i: c.name for i, c in self.clients.items() if c.name}
        holder = self.lease.holder
        return LeaseStatus(
            **self.lease.status(), holder_name=names.get(holder) if holder else None, names=names
        )

    def hello(self, c: Client) -> HelloMsg:
        s = self.settings
        arms = s.arms
        return HelloMsg(
            you=c.id,
            columns=list(self.control.columns),
            viser_port=s.viser_port,
            # always through this port: the operator's view (its panel and keys off)
            viser_path="/viser/",
            auth=s.token is not None,
            plant=s.plant,
            modes=self.modes(),
            staleness_ms=s.staleness_ms,
            insecure=s.insecure,
            det_max=float(arms.upper.lengths[0] * arms.upper.lengths[1]),
            links_u=self.links_u,
            det_e_max=det_e_max(arms.upper) if arms.links_u == 3 else 1.0,
            link_lengths={"u": list(arms.upper.lengths), "l": list(arms.lower.lengths)},
            link_estop=s.link_estop,
        )

    async def broadcast(self) -> None:
        """Latest telemetry to every page at telemetry_hz; a slow page skips values."""
        period = 1.0 / self.settings.telemetry_hz
        next_t = time.monotonic()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            try:
                snap = self.control.snapshot()  # one read of the loop's state per beat
                self._watch_faults(snap)
                self.plan.follow(snap["status"] if snap else None)
                self._expire_lease()
                if not self.clients:
                    continue
                self._publish(snap)
            except Exception:  # one bad snapshot must not end the telemetry for good
                log.exception("telemetry broadcast failed; continuing")

    def _sessions(self) -> dict[str, Any]:
        return {"recording": self.recorder.status(), "replay": self.replay_status()}

    def _watch_faults(self, snap: dict[str, Any] | None) -> None:
        """Plant faults (raised and cleared), and the edges of the loop's state the
        event log tells (re-takes, stalls, limits, input stalls), as events."""
        if snap is None:
            return
        try:  # (the event log must never cost the telemetry)
            self.watch.see(
                snap["state"], snap["status"], self.lease.holder is not None, self.config.limits
            )
        except Exception:
            log.exception("event log: reading the loop's state failed; continuing")
        code = int(snap["status"].get("plant_fault") or 0)
        if code != self._plant_fault:
            self._plant_fault = code
            name = fault_text(code, int(snap["status"].get("fault_joint") or 0))
            self.event(
                "fault",
                f"plant fault: {name}" if code else "plant fault cleared",
                "bad" if code else "info",
                what="plant",
                code=code,
                name=name,
            )
            log.warning("plant fault: %s", name)

    def _publish(self, snap: dict[str, Any] | None) -> None:
        msg = self.telemetry(snap)
        if msg is None:
            status = {"running": False, "process_alive": self.control.process_alive()}
            msg = TelemetryMsg(state=None, status=status, **self._sessions())
        for c in list(self.clients.values()):
            msg.you = c.id
            c.latest = msg.model_dump_json()
            c.wake.set()
