// The console page: websocket, telemetry, plots, alerts, modes, safety (SPEC §5, §6).
import { buttonName, drawStick, installKeyboard, mapping, readInput, setMapping } from "./input.js";
import { reason } from "./api.js";
import { FAULT_JOINTS, LIMITS, PLANT_FAULTS } from "./protocol.js";
import { setText } from "./dom.js";
import { Haptics } from "./haptics.js";
import { LivePlot, StateStrip, freeze, setFrozen, setWindow, view } from "./plots.js";
import { RecordingsPanel } from "./recordings.js";
import { TrainingPanel } from "./training.js";
import { LinkPanel } from "./link.js";
import { CalibrationPanel } from "./calibration.js";
import { PlanPanel } from "./plan.js";
import { TopView, softwareWebGL } from "./topview.js";

const $ = (id) => document.getElementById(id);
const state = { ws: null, seq: 0, sent: new Map(), rtt: [], ages: [], me: null, hello: null,
                last: null, presets: {}, viserPort: null, driver: null, eventsSeen: 0,
                overruns: [], modes: null };
window.trep = state; // for the browser tests and for curious operators

const haptics = new Haptics($("haptics-on"));

// ---- plots ---------------------------------------------------------------------
const plots = {
  defl: new LivePlot($("plot-defl"), [{ label: "x_b [mm]", color: "#111827" }, { label: "gauge [mm]", color: "#6b7280" },
                                      { label: "recorded x_b", color: "#d97706", dash: [6, 4] },
                                      { label: "x_b foretold", color: "#111827", dash: [2, 3] },
                                      { label: "band high", color: "rgba(100,116,139,.5)" },
                                      { label: "band low", color: "rgba(100,116,139,.5)" }],
                     { span: 0.2, bands: [["band high", "band low", "rgba(100,116,139,.18)"]] }),
  // (det J_e and u3: a 3-link upper arm's, SPEC §4.5; empty on a 2-link model)
  det: new LivePlot($("plot-det"), [{ label: "upper", color: "#2563eb" }, { label: "lower", color: "#16a34a" },
                                    { label: "det J_e (norm.)", color: "#7c3aed" },
                                    { label: "recorded upper", color: "#d97706", dash: [6, 4] }], { range: [-1.05, 1.05] }),
  dq: new LivePlot($("plot-dq"), [{ label: "u1", color: "#2563eb" }, { label: "u2", color: "#b45309" },
                                   { label: "l1", color: "#16a34a" }, { label: "l2", color: "#dc2626" },
                                   { label: "u3", color: "#7c3aed" }], { span: 0.5 }),
};
const strip = new StateStrip($("state-strip"));
state.plots = plots; state.strip = strip; // (for the browser tests)
setInterval(() => { Object.values(plots).forEach((p) => p.redraw()); strip.redraw(); }, 33);

// The plots' window and y scale (every plot together), and a recording overlaid on the
// live x_b and det J: from the moment it is chosen (t = 0 of the recording now), or at
// the replay's position while that recording is replayed (the original beside its
// replay through another preset).
$("plot-window").addEventListener("change", () => setWindow(Number($("plot-window").value)));
$("plot-y").addEventListener("change", () => {
  view.lockY = $("plot-y").value === "locked";
  Object.values(plots).forEach((p) => p.lock(view.lockY));
});
async function fillOverlays() {
  const items = await (await fetch("/api/recordings")).json().catch(() => []);
  const keep = $("plot-overlay").value;
  $("plot-overlay").innerHTML = '<option value="">none</option>' + (Array.isArray(items) ? items : [])
    .map((r) => `<option value="${r.id}">${r.name.replace(/[&<>"']/g, "")}${r.active ? " (live, so far)" : ""}</option>`).join("");
  $("plot-overlay").value = keep;
}
$("plot-overlay").addEventListener("focus", fillOverlays);
$("plot-overlay").addEventListener("change", async () => {
  const id = $("plot-overlay").value;
  state.overlay = null;
  $("plot-overlay-note").textContent = "";
  if (id) {
    const r = await fetch(`/api/recordings/${id}/series?columns=x_b,det_j_u&hz=50`);
    const d = await r.json().catch(() => ({}));
    if (!r.ok) { $("plot-overlay-note").textContent = `cannot overlay it: ${reason(r, d)}`; return; }
    state.overlay = { id, t0: state.last && state.last.state ? state.last.state.t : 0, ...d };
    $("plot-overlay-note").textContent = `${(d.t.length / d.hz).toFixed(1)} s, from now`;
  }
  plots.defl.showSeries("recorded x_b", !!state.overlay);
  plots.det.showSeries("recorded upper", !!state.overlay);
});
function overlayAt(t, replay) {
  const o = state.overlay;
  if (!o || !o.t.length) return [null, null];
  const tr = replay && replay.recording === o.id && replay.state !== "done" ? replay.position_s : t - o.t0;
  const i = Math.round((tr - o.t[0]) * o.hz);
  if (i < 0 || i >= o.t.length) return [null, null];
  return [o.columns.x_b[i] * 1e3, o.columns.det_j_u[i] * 100];
}
freeze.listeners.push((on) => {
  $("plots-frozen").classList.toggle("hidden", !on);
  document.querySelector(".plots").classList.toggle("frozen", on);
});
$("plots-live").addEventListener("click", () => setFrozen(false));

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

function send(obj) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) { state.ws.send(JSON.stringify(obj)); return true; }
  return false;
}

// ---- latency (every page, by ping), input age, overrun rate ------------------------
const LAT_WARN_MS = 50, LAT_BAD_MS = 150;
function pushWindow(arr, v, n) { arr.push(v); if (arr.length > n) arr.shift(); }
function pct(arr, q) {
  if (!arr.length) return NaN;
  const a = [...arr].sort((x, y) => x - y);
  return a[Math.min(a.length - 1, Math.floor(q * a.length))];
}
function onPong(msg) {
  pushWindow(state.rtt, performance.now() - msg.t, 60);
  showLatency();
}
function showLatency() {
  const med = pct(state.rtt, 0.5), p95 = pct(state.rtt, 0.95);
  const waiting = state.pingOut && performance.now() - state.pingOut > LAT_BAD_MS;
  $("latency").textContent = state.rtt.length ? `${med.toFixed(0)} / p95 ${p95.toFixed(0)}` : "–";
  const chip = $("latency-chip");
  chip.classList.toggle("warn", p95 > LAT_WARN_MS && p95 <= LAT_BAD_MS);
  chip.classList.toggle("bad", p95 > LAT_BAD_MS || !!waiting);
}
setInterval(() => {
  const t = performance.now();
  if (send({ type: "ping", t })) state.pingOut = t;
  showLatency();
}, 500);

state.overrunRate = (st) => overrunRate(st); // (for the browser tests)
function overrunRate(st) { // per minute, over the last minute
  const now = performance.now();
  const count = st.overruns ?? 0;
  const last = state.overruns[state.overruns.length - 1];
  if (last && count < last[1]) state.overruns.length = 0; // a restarted loop counts from 0
  pushWindow(state.overruns, [now, count], 3600);
  while (state.overruns.length > 2 && now - state.overruns[0][0] > 60000) state.overruns.shift();
  const [t0, o0] = state.overruns[0];
  const dt = (now - t0) / 60000;
  return dt > 0.02 ? ((st.overruns ?? 0) - o0) / dt : 0;
}

// ---- joints, tips, event log -----------------------------------------------------
const links3 = () => !!state.hello && state.hello.links_u === 3;
const joints = () => (links3() ? ["u1", "u2", "u3", "l1", "l2"] : ["u1", "u2", "l1", "l2"]);
function showJoints(s) {
  const lim = state.modes ? state.modes.config.limits : null;
  if (!lim || !s) return; // (no state while the control process is down)
  const JOINTS = joints();
  const box = $("joint-bars");
  if (box.childElementCount !== JOINTS.length) {
    box.innerHTML = JOINTS.map((j) => `<div class="jbar"><span class="jname">${j}</span>
      <span class="jtrack" role="meter" aria-label="joint ${j}" id="jt-${j}"><span class="jmark" id="jm-${j}"></span></span>
      <span class="jval" id="jv-${j}">–</span></div>`).join("");
  }
  for (const j of JOINTS) {
    const [lo, hi] = j.endsWith("1") ? [lim.q1_min_deg, lim.q1_max_deg] : [lim.q2_min_deg, lim.q2_max_deg];
    const deg = (s[`q_${j}`] ?? 0) * 180 / Math.PI;
    const f = Math.min(1, Math.max(0, (deg - lo) / (hi - lo)));
    const left = `${(100 * f).toFixed(1)}%`, track = $(`jt-${j}`);
    if ($(`jm-${j}`).style.left !== left) $(`jm-${j}`).style.left = left;
    track.classList.toggle("near", f < 0.05 || f > 0.95);
    if (track.getAttribute("aria-valuenow") !== deg.toFixed(1)) track.setAttribute("aria-valuenow", deg.toFixed(1));
    track.title = `${lo}° … ${hi}°`;
    setText($(`jv-${j}`), `${deg.toFixed(1)}°`);
  }
  const mm = (v) => (v === null || v === undefined ? "–" : (v * 1e3).toFixed(0));
  setText($("tips"), `tips [mm]: upper (${mm(s.ee_u_x)}, ${mm(s.ee_u_y)}) · lower (${mm(s.ee_l_x)}, ${mm(s.ee_l_y)})`);
}

async function fetchEvents() {
  state.eventsBusy = true;
  try {
    const items = await (await fetch(`/api/events?after=${state.eventsSeen}`)).json();
    const log = $("event-log");
    for (const e of items) {
      const li = document.createElement("li");
      li.className = `ev ${e.level}`;
      li.dataset.kind = e.kind;
      const t = new Date(e.t_wall * 1000).toLocaleTimeString();
      li.innerHTML = `<time>${t}</time> `;
      li.append(document.createTextNode(e.text));
      log.prepend(li);
      if (e.kind === "mark" && state.last && state.last.state) strip.mark(state.last.state.t);
      if (e.kind === "mark" && e.level === "warn") $("mark-error").textContent = e.text;
      state.eventsSeen = Math.max(state.eventsSeen, e.seq);
    }
    while (log.childElementCount > 200) log.lastElementChild.remove();
  } catch (err) { /* the next telemetry asks again */ }
  state.eventsBusy = false;
}

function setConn(ok, text) {
  $("conn").classList.toggle("ok", ok);
  $("conn").classList.toggle("bad", !ok);
  $("conn-text").textContent = text;
}

function viewUrl(msg) {
  // Relayed through this port (the operator's view: viser's panel and keys off).
  // Without a token, the other loopback name makes it a different site, which the
  // browser renders in its own process: its WebGL then never stalls this page's
  // input loop.  With a token the cookie belongs to this name only.
  const other = { "127.0.0.1": "localhost", localhost: "127.0.0.1" }[location.hostname];
  if (msg.auth || !other) return msg.viser_path;
  return `${location.protocol}//${other}:${location.port}${msg.viser_path}`;
}

// Keys pressed while the view has the focus come here (the view forwards them).
window.addEventListener("message", (ev) => {
  const d = ev.data;
  if (!d || d.trep !== "key" || ev.source !== $("view").contentWindow) return;
  window.dispatchEvent(new KeyboardEvent(d.kind, { code: d.code, key: d.key }));
});

function showView() {
  const on = $("view-on").checked;
  const kind = $("view-kind").value;
  localStorage.setItem("trep.view", on ? "on" : "off");
  localStorage.setItem("trep.viewkind", kind);
  const three = on && kind === "3d";
  const want = three && state.hello ? viewUrl(state.hello) : "about:blank";
  if ($("view").getAttribute("src") !== want) $("view").src = want;
  $("view").classList.toggle("hidden", !three);
  $("top-view").classList.toggle("hidden", !(on && kind === "2d"));
  // off: no blank block, the plots take the room
  document.querySelector(".view-wrap").classList.toggle("off", !on);
}
$("view-on").checked = localStorage.getItem("trep.view") !== "off";
// 3D where the machine draws WebGL on a GPU; the light 2D view where it draws it in
// software (SwiftShader, llvmpipe), which starves the page's pad loop (a newcomer saw
// the deadman "released" twice in 4 s with the 3D view on)
$("view-kind").value = localStorage.getItem("trep.viewkind") || (softwareWebGL() ? "2d" : "3d");
$("view-on").addEventListener("change", showView);
$("view-kind").addEventListener("change", () => { state.viewSlow = 0; $("view-note").textContent = ""; showView(); });
const topView = new TopView($("top-view"));
state.topView = topView;

// The pad input kept first, measured in the page: the 3D view on and this page driving
// (the deadman held), when its frames are late (on average over SLOW_MS apart for
// SLOW_S: what it shows lags) or its input is late twice in LATE_WINDOW_S (the input
// timer later than 80 % of the staleness limit, or the loop reporting the input stale:
// the software-drawn view also starves the server on a small machine), the view goes
// 2D and says why.
const SLOW_MS = 50, SLOW_S = 2.0, LATE_WINDOW_S = 5.0;
const threeOn = () => $("view-on").checked && $("view-kind").value === "3d";
function watchInput(now, driving) {
  const gap = state.lastSent ? now - state.lastSent : 0;
  state.lastSent = now;
  const late = 0.8 * (state.hello ? state.hello.staleness_ms : 100);
  state.lateInputs = (state.lateInputs || []).filter((t) => now - t < LATE_WINDOW_S * 1e3);
  if (threeOn() && driving && (gap > late || state.staleSeen)) state.lateInputs.push(now);
  state.staleSeen = false;
  if (state.lateInputs.length >= 2) {
    viewTo2d(`the 3D view slowed the pad input (the input late ${state.lateInputs.length} times in ${LATE_WINDOW_S} s)`);
  }
  // (frames that stop altogether, as the compositor does with a software-drawn view on a
  // loaded machine, leave watchFrames uncalled: the input's timer sees it instead)
  const still = state.lastFrame ? now - state.lastFrame : 0;
  if (threeOn() && driving && still > SLOW_S * 1e3) {
    viewTo2d(`the 3D view drew no frame for ${(still / 1e3).toFixed(1)} s`);
  }
}

function watchFrames(now, driving) {
  const gap = state.lastFrame ? now - state.lastFrame : 0;
  state.lastFrame = now;
  state.frameGap = state.frameGap === undefined ? gap : 0.9 * state.frameGap + 0.1 * gap;
  state.viewSlow = threeOn() && driving && state.frameGap > SLOW_MS ? (state.viewSlow || 0) + gap : 0;
  if (state.viewSlow > SLOW_S * 1e3) viewTo2d(`the 3D view lagged (frames ${Math.round(state.frameGap)} ms apart)`);
}

function viewTo2d(why) {
  state.viewSlow = 0;
  state.lateInputs = [];
  $("view-kind").value = "2d";
  showView();
  $("view-note").textContent = `${why}: switched to 2D`;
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
  showAlerts(alertsFor(s, st, running, msg.recording, msg.replay, msg.fit, band && band.why));
}

// What the ground has sent and not yet seen done through a delaying link (SPEC §12):
// the e-stop lands onboard at once (or travels, training with --link-estop delayed), a
// reset travels the uplink; the state that shows either comes down a downlink later.
function inFlightText(f) {
  const name = f.what === "estop" ? "E-STOP" : "Reset";
  const lands = f.lands_in_s > 0 ? `on its way up the link, it lands in ${f.lands_in_s.toFixed(1)} s`
    : "landed onboard now";
  return `${name} sent: ${lands}, confirmed in ${Math.max(0, f.confirmed_in_s).toFixed(1)} s`;
}
function showInFlight(msg) {
  // a stop first: it is what the operator must see whatever else is on its way
  const flying = [...(msg.in_flight || [])].sort((a, b) => (b.what === "estop") - (a.what === "estop"));
  const lines = flying.map(inFlightText);
  const travels = (msg.in_flight || []).some((f) => f.what === "estop" && f.lands_in_s > 0);
  if (travels && state.hello && state.hello.link_estop === "delayed") lines.push("(training: --link-estop delayed)");
  $("estop-countdown").classList.toggle("hidden", !lines.length);
  setText($("estop-countdown"), lines.join(" · "));
}
// An e-stop that has landed onboard and is not yet shown by what came down.
const stopLanded = (msg) => (msg.in_flight || []).find((f) => f.what === "estop" && f.lands_in_s === 0);
const stopTravels = (msg) => (msg.in_flight || []).find((f) => f.what === "estop" && f.lands_in_s > 0);

function alertsFor(s, st, running, rec, replay, fit, wideBand) {
  const a = [];
  if (fit) a.push(["warn", fit]);
  if (wideBand) a.push(["warn", `the phantom is uncertain here: ${wideBand}`]);
  const n = state.leaseNotice;
  if (n && performance.now() < n.until) a.push(["warn", `${n.by} took control at ${n.at.toLocaleTimeString()}: you are watching now`]);
  if (rec && rec.error) a.push(["bad", `NOT RECORDING: ${rec.error}`]);
  else if (rec && rec.lost_ticks) a.push(["warn", `recording lost ${rec.lost_ticks} ticks (the writer fell behind)`]);
  if (!running) a.push(["bad", st.process_alive ? "control loop stopped" : "control process down: press Restart"]);
  if (st.plant_fault) {
    const joint = st.fault_joint ? `: joint q_${FAULT_JOINTS[st.fault_joint - 1]}` : "";
    const silent = st.plant_fault <= 3 ? ` (silent ${Math.round(st.io_silent_ms ?? 0)} ms)` : "";
    a.push(["bad", `PLANT FAULT: ${PLANT_FAULTS[st.plant_fault] ?? "fault " + st.plant_fault}${joint}${silent}: arms stopped; press Reset once it answers`]);
  }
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
    a.push(["warn", `limit: ${which}${limitJoint(s)} (command scaled ×${(s.limit_scale ?? 0).toFixed(2)})`]);
  }
  if (s.rns_singular) a.push(["warn", "reactionless/suppressing arm at its algorithmic singularity (H_bm ≈ 0)"]);
  const m = state.modes && state.modes.config;
  for (const [arm, name] of [["upper", "upper"], ["lower", "lower"]]) {
    if (m && m[arm].vs === "released" && m[arm].role === "teleop" && !s.estop && !s[`vs_${arm[0]}`]) {
      a.push(["info", `${name} arm damps the base only while the deadman is held with its stick released (vs "released"): ${s.deadman ? "let go of the stick" : `hold ${buttonName(mapping.deadman)} with the stick centred`} to let it suppress`]);
    }
  }
  if (replay && (replay.state === "playing" || replay.state === "paused")) a.push(["info", `replaying a recording (${replay.state}): the pad is ignored until it ends or is stopped`]);
  else if (s.deadman && !st.armed && !s.estop) a.push(["warn", `let go of the deadman (${buttonName(mapping.deadman)} or Space) once to arm: nothing moves until then`]);
  else if (!s.deadman && !s.estop && !st.stale) a.push(["info", `deadman released: hold ${buttonName(mapping.deadman)} (or Space) to move; ${buttonName(mapping.estop)} stops`]);
  return a;
}

// ---- arming: one answer to "will the arm move if I push the stick?" ----------------
function typingInField() {
  const el = document.activeElement;
  return !!el && ["INPUT", "SELECT", "TEXTAREA"].includes(el.tagName);
}

function armingState(msg, me, inp) {
  const s = msg.state, st = msg.status || {};
  if (!s || !st.running) return ["DOWN", "the control process is not running"];
  if (s.estop) return ["E-STOP", "stopped; Reset to home (twice) lifts it"];
  const landed = stopLanded(msg), travels = stopTravels(msg);
  if (landed) return ["E-STOP", `landed onboard now: the arms are stopped; the ground sees it in ${Math.max(0, landed.confirmed_in_s).toFixed(1)} s`];
  if (travels) return ["E-STOP ON ITS WAY", `it lands onboard in ${travels.lands_in_s.toFixed(1)} s: the arms move until then`];
  if (s.homing) return ["HOMING", "the arms travel home; the pad is ignored until they are there"];
  const replaying = msg.replay && (msg.replay.state === "playing" || msg.replay.state === "paused");
  if (replaying) return ["WATCHING", "a replay drives; your input is ignored (E-STOP still works)"];
  const lease = msg.lease || {};
  if (msg.driver !== null && msg.driver !== undefined && msg.driver !== me) {
    const who = lease.holder_name || `page ${msg.driver}`;
    return ["WATCHING", `${who} drives; your input is ignored (E-STOP still works; Take control to drive)`];
  }
  if (!inp.pad && typingInField()) return ["KEYS GO TO A FIELD", "the keyboard types into a field: click the page (Escape) to drive"];
  if (st.stale && msg.driver === me) return ["STALE", `no fresh input for ${state.hello ? state.hello.staleness_ms : 100} ms`];
  const held = inp.buttons[mapping.deadman] >= mapping.threshold;
  const dm = `${buttonName(mapping.deadman)} or Space`;
  if (held && (msg.driver !== me || !lease.armed || !st.armed)) return ["RELEASE ONCE TO ARM", `let go of the deadman (${dm}) once: nothing moves until then`];
  if (!held) return ["HOLD DEADMAN", `hold ${dm} to move`];
  return ["READY", "the arm follows the stick"];
}

function showArming(msg) {
  const [name, why] = armingState(msg, state.me, state.lastInput || { buttons: [], pad: null });
  if ($("arming-state").textContent !== name) {
    $("arming-state").textContent = name;
    $("arming").dataset.state = name.toLowerCase().replace(/[^a-z]+/g, "-");
  }
  setText($("arming-why"), why);
}

// The joint nearest its position limit, or the fastest one: which joint the limit is on.
function limitJoint(s) {
  const lim = state.modes && state.modes.config.limits;
  if (!lim) return "";
  if (s.limit_flags & 4) {
    let best = null, gap = Infinity;
    for (const j of joints()) {
      const [lo, hi] = j.endsWith("1") ? [lim.q1_min_deg, lim.q1_max_deg] : [lim.q2_min_deg, lim.q2_max_deg];
      const deg = (s[`q_${j}`] ?? 0) * 180 / Math.PI;
      const d = Math.min(deg - lo, hi - deg);
      if (d < gap) { gap = d; best = `${j} at ${deg.toFixed(1)}° (${deg - lo < hi - deg ? lo : hi}° stop)`; }
    }
    return best ? ` on joint ${best}` : "";
  }
  const fast = joints().reduce((a, b) => (Math.abs(s[`dq_cmd_${b}`] ?? 0) > Math.abs(s[`dq_cmd_${a}`] ?? 0) ? b : a));
  return ` (fastest joint ${fast})`;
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
  // over the page's socket, so the event log names its operator (as an e-stop does)
  if (!send({ type: "reset" })) fetch("/api/reset", { method: "POST" });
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
  const link = state.last && state.last.link;
  const trip = link ? 1e3 * (link.up_s + link.down_s + link.jitter_s) : 0;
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

// ---- modes -----------------------------------------------------------------------
async function loadPresets() {
  state.presets = await (await fetch("/api/presets")).json();
  $("preset").innerHTML = Object.keys(state.presets).map((p) => `<option>${p}</option>`).join("")
    + `<option value="">(custom)</option>`;
}

function get(obj, key) { return key.split(".").reduce((o, k) => (o ? o[k] : undefined), obj); }

function showModes(modes) {
  state.modes = modes;
  setMapping(modes.config.input);
  $("deadman").querySelector(".small").textContent = `${buttonName(mapping.deadman)} / hold Space`;
  $("preset").value = modes.preset ?? "";
  // (modified from a preset: which settings, from what, so "custom" never hides it)
  const changes = Object.entries(modes.modified || {}).map(([k, [a, b]]) => `${k} ${a} → ${b}`);
  $("preset-help").textContent = modes.preset ? state.presets[modes.preset] ?? ""
    : modes.based_on ? `${modes.based_on}, modified: ${changes.join(", ")}` : "custom settings";
  const custom = $("preset").querySelector('option[value=""]');
  if (custom) custom.textContent = !modes.preset && modes.based_on ? `${modes.based_on}, modified` : "(custom)";
  for (const el of document.querySelectorAll("[data-key]")) {
    const v = get(modes.config, el.dataset.key);
    el.value = v === null ? "" : String(v);  // null: derived from the model ("auto")
    if (el.dataset.type === "number") setBounds(el, fieldSchema(el.dataset.key));
  }
}

// A setting's bounds come from the controllers' own declaration (GET /api/modes/schema),
// never copied into the page.
function fieldSchema(key) {
  let node = state.schema;
  for (const part of key.split(".")) {
    if (!node) return null;
    if (node.$ref) node = state.schema.$defs[node.$ref.split("/").pop()];
    node = node.properties?.[part];
  }
  return node?.$ref ? state.schema.$defs[node.$ref.split("/").pop()] : node;
}

function setBounds(el, f) {
  if (!f) return;
  if (f.anyOf) {  // `number | null`: null is the model's own value
    el.placeholder = "auto";
    f = f.anyOf.find((x) => x.type === "number") ?? f;
  }
  const lo = f.minimum ?? f.exclusiveMinimum, hi = f.maximum ?? f.exclusiveMaximum;
  if (lo !== undefined) el.min = String(lo); else el.removeAttribute("min");
  if (hi !== undefined) el.max = String(hi); else el.removeAttribute("max");
}

async function putModes(body) {
  const r = await fetch("/api/modes", { method: "PUT", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json();
  if (r.ok) { $("modes-error").textContent = ""; showModes(data); }
  else {  // (the modes in force shown again, and the reason with them: one update)
    const inForce = await (await fetch("/api/modes")).json();
    showModes(inForce);
    $("modes-error").textContent = reason(r, data);
  }
}

$("preset").addEventListener("change", () => { if ($("preset").value) putModes({ preset: $("preset").value }); });
// A number field holding what is not a number ("1e", "--2") reads as "", which is not
// the operator clearing it: refused in place, the value in force shown again.  (An
// empty field left holding such text fires no change: its blur is caught too.)
function notANumber(el) {
  const v = el.value;
  if (!el.validity.badInput && (v.trim() === "" || Number.isFinite(Number(v)))) return false;
  $("modes-error").textContent = `${el.dataset.key}: ${v ? `"${v}" ` : ""}is not a number; the value in force is kept`;
  showModes(state.modes);
  return true;
}

for (const el of document.querySelectorAll("[data-key]")) {
  el.addEventListener("change", () => {
    let v = el.value;
    if (el.dataset.type === "bool") v = v === "true";
    if (el.dataset.type === "number") {
      if (notANumber(el)) return;
      v = v.trim() === "" ? null : Number(v);  // "": back to the model's own value, if any
    }
    putModes({ set: { [el.dataset.key]: v } });
  });
  if (el.dataset.type === "number") el.addEventListener("blur", () => notANumber(el));
}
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
