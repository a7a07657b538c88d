// The console page's wiring: the socket, the pad input every frame, telemetry to the
// panels, and the safety buttons (SPEC §5, §6); each panel is a module of its own.
import { drawStick, installKeyboard, mapping, readInput } from "./input.js";
import { reason } from "./api.js";
import { setText } from "./dom.js";
import { Haptics } from "./haptics.js";
import { RecordingsPanel } from "./recordings.js";
import { TrainingPanel } from "./training.js";
import { LinkPanel } from "./link.js";
import { CalibrationPanel } from "./calibration.js";
import { PlanPanel } from "./plan.js";
import { $, joints, links3, pct, pushWindow, roundTrip, send, state } from "./state.js";
import { overlayAt, plots, strip } from "./charts.js";
import { fetchEvents, onPong, overrunRate, setConn, showJoints } from "./status.js";
import { showView, topView, watchFrames, watchInput } from "./view.js";
import { alertsFor, showAlerts, showArming, showInFlight, stopLanded } from "./alerts.js";
import { loadPresets, showModes } from "./modes.js";
import { POSTURES } from "./protocol.js";

const haptics = new Haptics($("haptics-on"));

// ---- websocket -------------------------------------------------------------------
let backoff = 250;
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  let opened = false;
  ws.onopen = () => {
    opened = true; backoff = 250; setConn(true, "connected");
    const name = localStorage.getItem("trep.name");
    if (name) ws.send(JSON.stringify({ type: "name", name }));
  };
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
    if (msg.type === "pong") { onPong(msg); return; }
    if (msg.type === "hello") onHello(msg);
    else if (msg.type === "telemetry") onTelemetry(msg);
    else if (msg.type === "lease" && msg.event === "taken") {
      state.leaseNotice = { by: msg.by_name || `page ${msg.by}`, at: new Date(msg.at * 1000), until: performance.now() + 15000 };
    }
    else if (msg.type === "error") console.warn("server refused a message:", msg.message);
  };
}

// Which singularity the 3-link arm is near (SPEC §4.5): the chip and the 3D view's
// colour say the same (sing_u: 1 kinematic, 2 algorithmic).
const SING = { 1: ["kinematic singularity near", "links aligned: J loses rank"],
               2: ["algorithmic singularity near", "det J_e = 0: one tip direction only with reaction"] };
// A 2-link arm (SPEC §4.1) is near its singularity when |det J| falls under NEAR_FRAC of
// its largest (l1·l2, the elbow at 90°); the margin says how far, on both models.
const NEAR_FRAC = 0.1;
function showSingularity(s) {
  const el = $("sing"), h = state.hello;
  if (!h) return;
  el.classList.remove("hidden");
  let kind, margin;
  if (links3()) {
    kind = SING[s.sing_u];
    margin = `det J_e ${(100 * Math.abs(s.det_je_u) / h.det_e_max).toFixed(0)} %`;
    el.dataset.kind = String(s.sing_u ?? 0);
  } else {
    const m = Math.abs(s.det_j_u) / h.det_max;
    kind = m < NEAR_FRAC ? ["singularity near", "the upper arm's links nearly aligned: det J → 0 (SC passes through it; J⁻¹ stalls)"] : null;
    margin = `det J ${(100 * m).toFixed(0)} % of its largest`;
    el.dataset.kind = kind ? "1" : "0";
  }
  setText(el, kind ? kind[0] : "no singularity near");
  el.title = kind ? kind[1] : "";
  setText($("sing-margin"), margin);
}

function onHello(msg) {
  state.me = msg.you;
  state.hello = msg;
  for (const el of document.querySelectorAll("[data-links]")) {
    el.classList.toggle("hidden", Number(el.dataset.links) !== msg.links_u);
  }
  // SC's b of a 3-link arm is its own setting (det J_e is in kg m³, not m²)
  if (msg.links_u === 3) for (const el of document.querySelectorAll("[data-key3]")) el.dataset.key = el.dataset.key3;
  $("logout").classList.toggle("hidden", !msg.auth);
  $("insecure").classList.toggle("hidden", !msg.insecure);
  if (state.viserPort !== msg.viser_port) {
    state.viserPort = msg.viser_port;
    showView();
  }
  plots.dq.showSeries("u3", msg.links_u === 3);
  if (msg.link_lengths) topView.lengths = msg.link_lengths;
  if (msg.link_estop === "delayed") $("estop-help").textContent = "Training: the stop travels the uplink (--link-estop delayed), and lands after its delay; only Reset resumes.";
  plots.det.showSeries("det J_e (norm.)", msg.links_u === 3);
  plots.defl.showSeries("recorded x_b", !!state.overlay); // (none until one is chosen)
  for (const label of ["x_b foretold", "band high", "band low"]) {
    plots.defl.showSeries(label, false); // (until a link delays anything)
  }
  plots.det.showSeries("recorded upper", !!state.overlay);
  showModes(msg.modes);
  if (state.plan && msg.modes) state.plan.presets(msg.modes.presets || []);
}

// ---- input: every animation frame, and from a timer when a frame is late -----------
// The pad is read and sent every animation frame (SPEC §5), and from a timer whenever
// no frame has sent it for INPUT_MS·1.5: with the 3D view drawn in software, the
// compositor held this page's frames back for seconds (measured: up to 2.6-8.3 s in a
// 10 s drive at 1600x1000) while its timers ran on.  A hidden page sends nothing:
// nobody is looking, and the loop's staleness stop acts.
const INPUT_MS = 1000 / 60;
function sendInput() {
  if (document.hidden) return;
  const inp = readInput();
  state.lastInput = inp;
  const last = state.last;
  haptics.update(inp.pad, last && last.state, !!last && last.driver === state.me,
                 state.hello ? state.hello.det_max : undefined);
  const dead = inp.buttons[mapping.deadman] >= mapping.threshold;
  if (dead) state.heldAt = performance.now();
  // (the pad's e-stop is the server's to act on, from any page: the button's look
  // comes from telemetry only, never from a press the server may not have seen)
  const seq = ++state.seq;
  const t = performance.now();
  if (send({ type: "input", seq, t, axes: inp.axes, buttons: inp.buttons, source: inp.source })) {
    state.sent.set(seq, t);
    if (state.sent.size > 600) state.sent.delete(state.sent.keys().next().value);
  }
  watchInput(t, dead);
}
setInterval(() => { if (!(performance.now() - state.lastSent < 1.5 * INPUT_MS)) sendInput(); }, INPUT_MS);

function frame() {
  sendInput();
  const inp = state.lastInput;
  if (!inp) { requestAnimationFrame(frame); return; }
  const last = state.last;
  const dead = inp.buttons[mapping.deadman] >= mapping.threshold;
  const sticks = `${inp.axes.slice(0, 4).join()} ${dead}`;
  if (sticks !== state.sticksDrawn) {  // (a redrawn canvas is repainted and composited)
    state.sticksDrawn = sticks;
    drawStick($("stick-left"), inp.axes[0], inp.axes[1], dead);
    drawStick($("stick-right"), inp.axes[2], inp.axes[3], dead);
    $("deadman").classList.toggle("on", dead);
  }
  setText($("pad-status"), inp.pad
    ? `Gamepad: ${inp.pad.id}${inp.pad.mapping === "standard" ? "" : " (not a standard mapping: check the axes)"}`
    : "No gamepad: press a button on the pad, or use the keyboard.");
  const t = performance.now();
  watchFrames(t, dead);  // then the 2D view, if it is the one on (≤ 30 frames/s)
  if ($("view-on").checked && $("view-kind").value === "2d" && last && last.state) {
    topView.magnification = state.mag;
    topView.targets = state.training ? state.training.drawn() : null;
    topView.draw(last.state, state.hello ? state.hello.links_u : 2, t, last.predicted || null);
  }
  requestAnimationFrame(frame);
}
window.addEventListener("gamepadconnected", (e) => console.info("gamepad connected:", e.gamepad.id));
window.addEventListener("gamepaddisconnected", () => console.info("gamepad disconnected"));

// ---- telemetry -------------------------------------------------------------------

// Every message feeds the plots and the page's own checks; the readouts, which a person
// reads, are written at most every SHOW_MS, and only where they changed: at 60 messages
// a second they kept a software-drawn page repainting (measured with page_cpu.py:
// Chromium at 1.27 cores for an idle console, 0.58 since).
const SHOW_MS = 50;
function onTelemetry(msg) {
  state.last = msg;
  state.driver = msg.driver;
  const st = msg.status || {};
  // (watchFrames: this page's deadman held and the loop's input stale; a lease lost to a
  // stall counts too, the page then holding a deadman the loop no longer hears)
  if (st.stale === 1 || (msg.driver !== state.me && state.lastInput
      && state.lastInput.buttons[mapping.deadman] >= mapping.threshold)) state.staleSeen = true;
  if (st.modes_version !== undefined && st.modes_version !== state.modesVersion) {
    // modes changed (here, on another page or through the API): show what is in force
    state.modesVersion = st.modes_version;
    fetch("/api/modes").then((r) => r.json()).then(showModes);
  }
  if (msg.driver === state.me && st.input_age_ms !== undefined && st.input_age_ms !== null) {
    pushWindow(state.ages, st.input_age_ms, 600);
  }
  if ((msg.events_seq ?? 0) > state.eventsSeen && !state.eventsBusy) fetchEvents();
  const s = msg.state;
  if (s) {
    const t = s.t;
    const [recX, recDet] = overlayAt(t, msg.replay);
    plots.defl.push(t, [s.x_b * 1e3, s.defl_meas * 1e3, recX, null]);
    if (state.link) state.link.ahead(plots.defl, msg.predicted, t);
    const three = links3();
    plots.det.push(t, [s.det_j_u * 100, s.det_j_l * 100,
                       three ? s.det_je_u / state.hello.det_e_max : null, recDet]);
    plots.dq.push(t, [s.dq_u1, s.dq_u2, s.dq_l1, s.dq_l2, three ? s.dq_u3 : null]);
    strip.push(s);
  }
  if (state.showTimer === undefined) {
    const wait = Math.max(0, (state.shownAt ?? -Infinity) + SHOW_MS - performance.now());
    state.showTimer = setTimeout(() => {
      state.showTimer = undefined;
      state.shownAt = performance.now();
      showTelemetry(state.last);
    }, wait);
  }
}

function showTelemetry(msg) {
  state.shown = msg;  // (what the readouts show: the newest message when they were written)
  if (state.link) state.link.telemetry(msg);
  if (state.plan) state.plan.telemetry(msg);
  const st = msg.status || {};
  const s = msg.state;
  setText($("input-age"), msg.driver === state.me && state.ages.length
    ? `· input ${pct(state.ages, 0.5).toFixed(1)} / p95 ${pct(state.ages, 0.95).toFixed(1)} ms` : "");
  showJoints(s);
  const running = !!st.running;
  $("loop").classList.toggle("bad", !running);
  setText($("loop-text"), running
    ? `${(st.loop_hz || 0).toFixed(0)} Hz · overruns ${overrunRate(st).toFixed(1)}/min (${st.overruns ?? 0} in all) · tick p99 ${(st.tick_p99_us || 0).toFixed(0)} µs`
    : (st.process_alive ? `stopped (${st.stopped || "?"})` : "CONTROL PROCESS DOWN"));
  $("restart").classList.toggle("hidden", running);
  const hw = state.hello && state.hello.plant === "hardware";
  setText($("plant"), !state.hello ? "–" : hw
    ? `hardware · lost ${st.io_lost ?? 0} · late ${st.io_late ?? 0} · bad ${st.io_bad ?? 0}`
      + (st.io_dup ? ` · dup ${st.io_dup}` : "") + (st.io_ooo ? ` · out of order ${st.io_ooo}` : "")
    : state.hello.plant);
  $("plant").parentElement.classList.toggle("bad", !!st.plant_fault);
  const driving = msg.driver === state.me;
  const replaying = msg.replay && (msg.replay.state === "playing" || msg.replay.state === "paused");
  const since = msg.lease && msg.lease.since ? new Date(msg.lease.since * 1000).toLocaleTimeString() : "";
  const holder = msg.lease && msg.lease.holder_name ? msg.lease.holder_name : `page ${msg.driver}`;
  setText($("role"), replaying ? "replay drives" : driving ? `you drive (since ${since})`
    : (msg.driver ? `watching: ${holder} drives since ${since}` : "nobody drives"));
  $("take").classList.toggle("hidden", driving || !msg.driver || replaying);
  $("role").className = "chip " + (driving ? "driving" : "watching");
  if (state.recordings) state.recordings.update(msg.recording, msg.replay);
  showArming(msg);
  if (!s) { showAlerts([["bad", "control process is not running: press Restart"]]); return; }
  $("estop").classList.toggle("active", s.estop === 1 || !!stopLanded(msg));
  showInFlight(msg);
  setText($("xb-mm"), s.x_b === null || s.x_b === undefined ? "–" : (s.x_b * 1e3).toFixed(3));
  showSingularity(s);
  const band = msg.predicted && msg.predicted.band;
  showAlerts(alertsFor(msg, running, band && band.why));
}

// ---- safety ----------------------------------------------------------------------
function estop() {
  // One request, one e-stop event: the socket, or HTTP when the socket is down.
  if (!send({ type: "estop" })) fetch("/api/estop", { method: "POST" });
}
$("estop").addEventListener("click", estop);
$("take").addEventListener("click", () => send({ type: "take" }));
// Reset drives the arms home, or to the bent "ready" posture (chosen here, kept by the
// browser), through the loop.  One that also lifts an e-stop asks once more (a second
// click within 3 s): lifting a stop is a deliberate act.
const POSTURE_TEXT = { home: "home (stretched)", ready: "ready (bent)" };
const posture = () => $("reset-posture").value;
const resetText = () => `Reset to ${posture()}`;
for (const p of POSTURES) $("reset-posture").add(new Option(POSTURE_TEXT[p] || p, p));
$("reset-posture").value = POSTURES.includes(localStorage.getItem("trep.posture")) ? localStorage.getItem("trep.posture") : POSTURES[0];
$("reset").textContent = resetText();
$("reset-posture").addEventListener("change", () => {
  localStorage.setItem("trep.posture", posture());
  $("reset").textContent = resetText();
});
let resetArmed = 0;
$("reset").addEventListener("click", () => {
  const stopped = state.last && state.last.state && state.last.state.estop === 1;
  if (stopped && performance.now() > resetArmed) {
    resetArmed = performance.now() + 3000;
    $("reset").textContent = `Lift E-STOP, go to ${posture()}? Click again`;
    $("reset").classList.add("confirm");
    setTimeout(() => { $("reset").textContent = resetText(); $("reset").classList.remove("confirm"); }, 3000);
    return;
  }
  resetArmed = 0;
  $("reset").textContent = resetText();
  $("reset").classList.remove("confirm");
  // over the page's socket, so the event log names its operator (as an e-stop does)
  if (!send({ type: "reset", posture: posture() })) fetch(`/api/reset?posture=${posture()}`, { method: "POST" });
});
$("restart").addEventListener("click", () => fetch("/api/control/restart", { method: "POST" }));
// A mark (SPEC §7): over the page's socket, so the event log names its operator.
function mark() {
  const note = $("mark-note").value.trim();
  if (!note || /[\u0000-\u001f\u007f<>]/.test(note)) {
    $("mark-error").textContent = "a mark needs a note: up to 200 characters, no control characters or < >";
    return;
  }
  $("mark-error").textContent = "";
  if (!send({ type: "mark", note })) {
    fetch("/api/recordings/mark", { method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify({ note }) });
  }
  $("mark-note").value = "";
}
$("mark").addEventListener("click", mark);
$("mark-note").addEventListener("keydown", (ev) => { if (ev.key === "Enter") mark(); });
// Whether anything can move now: the deadman held (or let go less than a round trip of
// the link ago: what was sent is still landing), an arm moving, homing, a plan or a
// replay running.  Then Escape stops wherever the focus is (a false stop is cheap, a
// missed one is not); only while nothing can move may it close a menu or end an edit.
function canMove() {
  const inp = state.lastInput;
  if (inp && inp.buttons[mapping.deadman] >= mapping.threshold) return true;
  const trip = 1e3 * roundTrip(state.last, true);
  if (state.heldAt !== undefined && performance.now() - state.heldAt < trip) return true;
  const msg = state.last;
  if (!msg) return true;  // nothing known of the loop: stop rather than guess
  const s = msg.state;
  if (!s || s.estop) return false;
  if (s.homing) return true;
  if (msg.replay && msg.replay.state === "playing") return true;
  if (msg.plan && ["sent", "running"].includes(msg.plan.state)) return true;
  return joints().some((j) => Math.abs(s[`dq_${j}`] ?? 0) > 0.01 || Math.abs(s[`dq_cmd_${j}`] ?? 0) > 0);
}
state.canMove = canMove; // (for the browser tests)
installKeyboard(estop, canMove);

// The magnification: refused in place with the server's reason, the value in force kept.
state.mag = Number($("mag").value);
$("mag").addEventListener("change", async () => {
  const raw = $("mag").value.trim(), v = Number(raw);
  const r = await fetch("/api/view", { method: "PUT", headers: { "content-type": "application/json" },
    body: JSON.stringify({ magnification: raw === "" || !Number.isFinite(v) ? raw : v }) });
  if (r.ok) { state.mag = v; $("mag-error").textContent = ""; return; }
  const d = await r.json().catch(() => ({}));
  const why = reason(r, d, () => "");
  $("mag-error").textContent = `×${raw || "(not a number)"} refused: ${why}; still ×${state.mag}`;
  $("mag").value = String(state.mag);
});

// The operator's name, typed once and kept by this browser.
$("op-name").value = localStorage.getItem("trep.name") || "";
$("op-name").addEventListener("change", () => {
  const name = $("op-name").value.trim().replace(/[<>\u0000-\u001f]/g, "").slice(0, 40);
  if (name) { localStorage.setItem("trep.name", name); send({ type: "name", name }); }
  $("op-name").blur();
});

await loadPresets();
state.schema = await (await fetch("/api/modes/schema")).json();
state.recordings = new RecordingsPanel(state.presets);
const modesNow = await (await fetch("/api/modes")).json();
state.training = new TrainingPanel(modesNow.links_u, () => $("op-name").value.trim());
state.link = new LinkPanel();
state.calibration = new CalibrationPanel();
state.plan = new PlanPanel(topView);
connect();
requestAnimationFrame(frame);
