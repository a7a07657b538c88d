// The console page: websocket, telemetry, plots, alerts, modes, safety (SPEC §5, §6).
import { buttonName, drawStick, installKeyboard, mapping, readInput, setMapping } from "./input.js";
import { LivePlot } from "./plots.js";
import { RecordingsPanel } from "./recordings.js";

const $ = (id) => document.getElementById(id);
const state = { ws: null, seq: 0, sent: new Map(), rtt: null, me: null, hello: null,
                last: null, presets: {}, viserPort: null, driver: null };
window.trep = state; // for the browser tests and for curious operators

// ---- plots -----------------------------------------------------------------------
const plots = {
  defl: new LivePlot($("plot-defl"), [{ label: "x_b", color: "#111" }, { label: "gauge", color: "#9ca3af" }], { span: 0.2 }),
  det: new LivePlot($("plot-det"), [{ label: "upper", color: "#2563eb" }, { label: "lower", color: "#16a34a" }], { range: [-1.05, 1.05] }),
  dq: new LivePlot($("plot-dq"), [{ label: "u1", color: "#2563eb" }, { label: "u2", color: "#f59e0b" },
                                   { label: "l1", color: "#16a34a" }, { label: "l2", color: "#dc2626" }], { span: 0.5 }),
  sigma: new LivePlot($("plot-sigma"), [{ label: "σ", color: "#111" }, { label: "latch", color: "#2563eb" },
                                        { label: "mismatch", color: "#dc2626" }], { range: [-1.2, 1.2] }),
};
setInterval(() => Object.values(plots).forEach((p) => p.redraw()), 33);

// ---- websocket -------------------------------------------------------------------
let backoff = 250;
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  let opened = false;
  ws.onopen = () => { opened = true; backoff = 250; setConn(true, "connected"); };
  ws.onclose = () => {
    setConn(false, "disconnected: reconnecting…");
    if (!opened) { // refused: a console with a token sends a page without one to log in
      fetch("/api/health").then((r) => { if (r.status === 401) location.href = "/login"; }, () => {});
    }
    state.ws = null;
    setTimeout(connect, backoff);
    backoff = Math.min(backoff * 2, 4000);
  };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") onHello(msg);
    else if (msg.type === "telemetry") onTelemetry(msg);
    else if (msg.type === "lease" && msg.event === "taken") {
      state.leaseNotice = { by: msg.by, at: new Date(msg.at * 1000), until: performance.now() + 15000 };
    }
    else if (msg.type === "error") console.warn("server refused a message:", msg.message);
  };
}

function send(obj) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) { state.ws.send(JSON.stringify(obj)); return true; }
  return false;
}

function setConn(ok, text) {
  $("conn").classList.toggle("ok", ok);
  $("conn").classList.toggle("bad", !ok);
  $("conn-text").textContent = text;
}

function viewUrl(msg) {
  // Relayed through this port, behind the token, when the page may be remote.
  if (msg.viser_path) return msg.viser_path;
  // The other loopback name makes the 3D view a different site, which the browser
  // renders in its own process: its WebGL then never stalls this page's input loop.
  const host = { "127.0.0.1": "localhost", localhost: "127.0.0.1" }[location.hostname] ?? location.hostname;
  return `${location.protocol}//${host}:${msg.viser_port}/`;
}

function showView() {
  const on = $("view-on").checked;
  localStorage.setItem("trep.view", on ? "on" : "off");
  const want = on && state.hello ? viewUrl(state.hello) : "about:blank";
  if ($("view").getAttribute("src") !== want) $("view").src = want;
}
$("view-on").checked = localStorage.getItem("trep.view") !== "off";
$("view-on").addEventListener("change", showView);

function onHello(msg) {
  state.me = msg.you;
  state.hello = msg;
  $("logout").classList.toggle("hidden", !msg.auth);
  $("insecure").classList.toggle("hidden", !msg.insecure);
  if (state.viserPort !== msg.viser_port) {
    state.viserPort = msg.viser_port;
    showView();
  }
  showModes(msg.modes);
}

// ---- input: every animation frame ------------------------------------------------
function frame() {
  const inp = readInput();
  const dead = inp.buttons[mapping.deadman] >= mapping.threshold;
  drawStick($("stick-left"), inp.axes[0], inp.axes[1], dead);
  drawStick($("stick-right"), inp.axes[2], inp.axes[3], dead);
  $("deadman").classList.toggle("on", dead);
  $("pad-status").textContent = inp.pad
    ? `Gamepad: ${inp.pad.id}${inp.pad.mapping === "standard" ? "" : " (not a standard mapping: check the axes)"}`
    : "No gamepad: press a button on the pad, or use the keyboard.";
  // (the pad's e-stop is the server's to act on, from any page: the button's look
  // comes from telemetry only, never from a press the server may not have seen)
  const seq = ++state.seq;
  const t = performance.now();
  if (send({ type: "input", seq, t, axes: inp.axes, buttons: inp.buttons, source: inp.source })) {
    state.sent.set(seq, t);
    if (state.sent.size > 600) state.sent.delete(state.sent.keys().next().value);
  }
  requestAnimationFrame(frame);
}
window.addEventListener("gamepadconnected", (e) => console.info("gamepad connected:", e.gamepad.id));
window.addEventListener("gamepaddisconnected", () => console.info("gamepad disconnected"));

// ---- telemetry -------------------------------------------------------------------
const PLANT_FAULTS = { 1: "I/O box silent", 2: "I/O box watchdog tripped", 3: "I/O box reports a fault" };
const LIMITS = { 1: "speed", 2: "acceleration", 4: "position", 8: "direction" };

function onTelemetry(msg) {
  state.last = msg;
  state.driver = msg.driver;
  const st = msg.status || {};
  if (st.modes_version !== undefined && st.modes_version !== state.modesVersion) {
    // modes changed (here, on another page or through the API): show what is in force
    state.modesVersion = st.modes_version;
    fetch("/api/modes").then((r) => r.json()).then(showModes);
  }
  const s = msg.state;
  const sentAt = state.sent.get(st.input_seq);
  if (sentAt !== undefined) {
    const rtt = performance.now() - sentAt;
    state.rtt = state.rtt === null ? rtt : 0.8 * state.rtt + 0.2 * rtt;
    $("latency").textContent = state.rtt.toFixed(1);
  }
  const running = !!st.running;
  $("loop").classList.toggle("bad", !running);
  $("loop-text").textContent = running
    ? `${(st.loop_hz || 0).toFixed(0)} Hz · overruns ${st.overruns ?? 0} · tick p99 ${(st.tick_p99_us || 0).toFixed(0)} µs`
    : (st.process_alive ? `stopped (${st.stopped || "?"})` : "CONTROL PROCESS DOWN");
  $("restart").classList.toggle("hidden", running);
  const hw = state.hello && state.hello.plant === "hardware";
  $("plant").textContent = !state.hello ? "–" : hw
    ? `hardware · lost ${st.io_lost ?? 0} · late ${st.io_late ?? 0} · bad ${st.io_bad ?? 0}`
      + (st.io_dup ? ` · dup ${st.io_dup}` : "") + (st.io_ooo ? ` · out of order ${st.io_ooo}` : "")
    : state.hello.plant;
  $("plant").parentElement.classList.toggle("bad", !!st.plant_fault);
  const driving = msg.driver === state.me;
  const replaying = msg.replay && (msg.replay.state === "playing" || msg.replay.state === "paused");
  const since = msg.lease && msg.lease.since ? new Date(msg.lease.since * 1000).toLocaleTimeString() : "";
  $("role").textContent = replaying ? "replay drives" : driving ? `you drive (since ${since})`
    : (msg.driver ? `watching: page ${msg.driver} drives since ${since}` : "nobody drives");
  $("take").classList.toggle("hidden", driving || !msg.driver || replaying);
  $("role").className = "chip " + (driving ? "driving" : "watching");
  if (state.recordings) state.recordings.update(msg.recording, msg.replay);
  if (!s) { showAlerts([["bad", "control process is not running: press Restart"]]); return; }
  $("estop").classList.toggle("active", s.estop === 1);
  const t = s.t;
  plots.defl.push(t, [s.x_b * 1e3, s.defl_meas * 1e3]);
  plots.det.push(t, [s.det_j_u * 100, s.det_j_l * 100]);
  plots.dq.push(t, [s.dq_u1, s.dq_u2, s.dq_l1, s.dq_l2]);
  plots.sigma.push(t, [s.sigma_u, s.latch_u, s.mismatch_u]);
  showAlerts(alertsFor(s, st, running, msg.recording, msg.replay));
}

function alertsFor(s, st, running, rec, replay) {
  const a = [];
  const n = state.leaseNotice;
  if (n && performance.now() < n.until) a.push(["warn", `page ${n.by} took control at ${n.at.toLocaleTimeString()}: you are watching now`]);
  if (rec && rec.error) a.push(["bad", `NOT RECORDING: ${rec.error}`]);
  else if (rec && rec.lost_ticks) a.push(["warn", `recording lost ${rec.lost_ticks} ticks (the writer fell behind)`]);
  if (!running) a.push(["bad", st.process_alive ? "control loop stopped" : "control process down: press Restart"]);
  if (st.plant_fault) a.push(["bad", `PLANT FAULT: ${PLANT_FAULTS[st.plant_fault] ?? "fault " + st.plant_fault} (silent ${Math.round(st.io_silent_ms ?? 0)} ms): arms stopped; press Reset once it answers`]);
  else if (s.estop) a.push(["bad", "EMERGENCY STOP: press Reset to resume"]);
  if (s.homing) a.push(["info", `homing: the arms travel home (${Math.round(100 * Math.max(st.home_progress ?? 0, 0))} %); the pad is ignored; E-STOP stops it`]);
  const staleMs = state.hello ? state.hello.staleness_ms : 100;
  if (st.stale && !s.estop) a.push(["warn", `stopped: no fresh input for ${staleMs} ms (tab hidden, socket dropped or pad unplugged)`]);
  for (const arm of ["u", "l"]) {
    const name = arm === "u" ? "upper" : "lower";
    if (s[`stall_${arm}`]) a.push(["warn", `${name} arm stalled at a singularity: push another direction`]);
    if (s[`mismatch_${arm}`]) a.push(["warn", `${name} arm: latched sign mismatch, the tip moves against the stick (release to re-take the sign)`]);
    else if (s[`latch_${arm}`]) a.push(["info", `${name} arm: sign latched (σ = ${s[`sigma_${arm}`]})`]);
    if (s[`vs_${arm}`]) a.push(["ok", `${name} arm suppressing vibration`]);
  }
  if (s.limit_flags) {
    const which = Object.entries(LIMITS).filter(([b]) => s.limit_flags & b).map(([, n]) => n).join(", ");
    a.push(["warn", `limit: ${which} (command scaled ×${(s.limit_scale ?? 0).toFixed(2)})`]);
  }
  if (s.rns_singular) a.push(["warn", "reactionless/suppressing arm at its algorithmic singularity (H_bm ≈ 0)"]);
  if (replay && (replay.state === "playing" || replay.state === "paused")) a.push(["info", `replaying a recording (${replay.state}): the pad is ignored until it ends or is stopped`]);
  else if (s.deadman && !st.armed && !s.estop) a.push(["warn", `let go of the deadman (${buttonName(mapping.deadman)} or Space) once to arm: nothing moves until then`]);
  else if (!s.deadman && !s.estop && !st.stale) a.push(["info", `deadman released: hold ${buttonName(mapping.deadman)} (or Space) to move; ${buttonName(mapping.estop)} stops`]);
  return a;
}

function showAlerts(list) {
  const html = list.map(([k, t]) => `<div class="alert ${k}">${t}</div>`).join("");
  if ($("alerts").innerHTML !== html) $("alerts").innerHTML = html;
}

// ---- safety ----------------------------------------------------------------------
function estop() {
  // One request, one e-stop event: the socket, or HTTP when the socket is down.
  if (!send({ type: "estop" })) fetch("/api/estop", { method: "POST" });
}
$("estop").addEventListener("click", estop);
$("take").addEventListener("click", () => send({ type: "take" }));
// Reset drives the arms home through the loop.  One that also lifts an e-stop asks
// once more (a second click within 3 s): lifting a stop is a deliberate act.
let resetArmed = 0;
$("reset").addEventListener("click", () => {
  const stopped = state.last && state.last.state && state.last.state.estop === 1;
  if (stopped && performance.now() > resetArmed) {
    resetArmed = performance.now() + 3000;
    $("reset").textContent = "Lift E-STOP and home? Click again";
    $("reset").classList.add("confirm");
    setTimeout(() => { $("reset").textContent = "Reset to home"; $("reset").classList.remove("confirm"); }, 3000);
    return;
  }
  resetArmed = 0;
  $("reset").textContent = "Reset to home";
  $("reset").classList.remove("confirm");
  fetch("/api/reset", { method: "POST" });
});
$("restart").addEventListener("click", () => fetch("/api/control/restart", { method: "POST" }));
installKeyboard(estop);

// ---- modes -----------------------------------------------------------------------
async function loadPresets() {
  state.presets = await (await fetch("/api/presets")).json();
  $("preset").innerHTML = Object.keys(state.presets).map((p) => `<option>${p}</option>`).join("")
    + `<option value="">(custom)</option>`;
}

function get(obj, key) { return key.split(".").reduce((o, k) => (o ? o[k] : undefined), obj); }

function showModes(modes) {
  setMapping(modes.config.input);
  $("deadman").querySelector(".small").textContent = `${buttonName(mapping.deadman)} / hold Space`;
  $("preset").value = modes.preset ?? "";
  $("preset-help").textContent = modes.preset ? state.presets[modes.preset] ?? "" : "custom settings";
  for (const el of document.querySelectorAll("[data-key]")) {
    const v = get(modes.config, el.dataset.key);
    el.value = String(v);
  }
}

async function putModes(body) {
  const r = await fetch("/api/modes", { method: "PUT", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json();
  if (r.ok) { $("modes-error").textContent = ""; showModes(data); }
  else {
    $("modes-error").textContent = typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail);
    showModes((await (await fetch("/api/modes")).json()));
  }
}

$("preset").addEventListener("change", () => { if ($("preset").value) putModes({ preset: $("preset").value }); });
for (const el of document.querySelectorAll("[data-key]")) {
  el.addEventListener("change", () => {
    let v = el.value;
    if (el.dataset.type === "bool") v = v === "true";
    if (el.dataset.type === "number") v = Number(v);
    putModes({ set: { [el.dataset.key]: v } });
  });
}
$("mag").addEventListener("change", () => fetch("/api/view", {
  method: "PUT", headers: { "content-type": "application/json" }, body: JSON.stringify({ magnification: Number($("mag").value) }) }));

await loadPresets();
state.recordings = new RecordingsPanel(state.presets);
connect();
requestAnimationFrame(frame);
