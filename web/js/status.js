// The header's status: the latency (every page pings), the loop's overrun rate, the
// joints' bars and the tips, the event log and the connection.
import { setText } from "./dom.js";
import { strip } from "./charts.js";
import { $, joints, pct, pushWindow, send, state } from "./state.js";

const LAT_WARN_MS = 50, LAT_BAD_MS = 150;
export function onPong(msg) {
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
export function overrunRate(st) { // per minute, over the last minute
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

export function showJoints(s) {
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

export async function fetchEvents() {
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

export function setConn(ok, text) {
  $("conn").classList.toggle("ok", ok);
  $("conn").classList.toggle("bad", !ok);
  $("conn-text").textContent = text;
}
