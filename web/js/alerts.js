// The alerts and the arming card: what stops the arm or should, said at once, and one
// answer to "will the arm move if I push the stick?"; what is in flight through a link.
import { buttonName, mapping } from "./input.js";
import { FAULT_JOINTS, LIMITS, PLANT_FAULTS } from "./protocol.js";
import { setText } from "./dom.js";
import { $, joints, links3, roundTrip, state } from "./state.js";

// What the ground has sent and not yet seen done through a delaying link (SPEC §12):
// the e-stop lands onboard at once (or travels, training with --link-estop delayed), a
// reset travels the uplink; the state that shows either comes down a downlink later.
function inFlightText(f) {
  const name = f.what === "estop" ? "E-STOP" : "Reset";
  const lands = f.lands_in_s > 0 ? `on its way up the link, it lands in ${f.lands_in_s.toFixed(1)} s`
    : "landed onboard now";
  return `${name} sent: ${lands}, confirmed in ${Math.max(0, f.confirmed_in_s).toFixed(1)} s`;
}
export function showInFlight(msg) {
  // a stop first: it is what the operator must see whatever else is on its way
  const flying = [...(msg.in_flight || [])].sort((a, b) => (b.what === "estop") - (a.what === "estop"));
  const lines = flying.map(inFlightText);
  const travels = (msg.in_flight || []).some((f) => f.what === "estop" && f.lands_in_s > 0);
  if (travels && state.hello && state.hello.link_estop === "delayed") lines.push("(training: --link-estop delayed)");
  $("estop-countdown").classList.toggle("hidden", !lines.length);
  setText($("estop-countdown"), lines.join(" · "));
}
// An e-stop that has landed onboard and is not yet shown by what came down.
export const stopLanded = (msg) => (msg.in_flight || []).find((f) => f.what === "estop" && f.lands_in_s === 0);
const stopTravels = (msg) => (msg.in_flight || []).find((f) => f.what === "estop" && f.lands_in_s > 0);

// Through a delaying link the state shown is down_s old and reflects input sent a round
// trip ago: what the ground knows of the operator's own input is what it sends now
// (the pad, the lease), and an onboard flag is said with its time (#35 item 7).

// Whether the shown state is from before this page's input landed onboard: the ground
// says whose input the loop had taken when the state was made (`input_from`).  A page
// whose input is on its way before the lease it takes has come back in the telemetry
// (no driver yet) counts as this page's too.
export function notYetLanded(msg) {
  const mine = msg.driver === state.me || (msg.driver == null && !!state.lastInput);
  return roundTrip(msg) > 0 && mine && msg.input_from !== state.me;
}
const agoText = (msg) => `onboard ${msg.link.down_s.toFixed(1)} s ago`;

export function alertsFor(msg, running, wideBand) {
  const s = msg.state, st = msg.status || {}, rec = msg.recording, replay = msg.replay, fit = msg.fit;
  const linked = roundTrip(msg) > 0;
  const inp = state.lastInput || { buttons: [], pad: null };
  // (through a link: the deadman and the arming as the ground sends them now)
  const deadman = linked ? inp.buttons[mapping.deadman] >= mapping.threshold : !!s.deadman;
  const armed = linked ? !!(msg.lease && msg.lease.armed) && msg.driver === state.me : st.armed;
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
  if (st.stale && !s.estop && linked && notYetLanded(msg)) {
    a.push(["info", `${agoText(msg)} no input of yours had landed yet: what you send lands in ${msg.link.up_s.toFixed(1)} s`]);
  } else if (st.stale && !s.estop) {
    a.push(["warn", `${linked ? agoText(msg) + ": " : ""}stopped: no fresh input for ${staleMs} ms (tab hidden, socket dropped or pad unplugged)`]);
  }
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
      a.push(["info", `${name} arm damps the base only while the deadman is held with its stick released (vs "released"): ${deadman ? "let go of the stick" : `hold ${buttonName(mapping.deadman)} with the stick centred`} to let it suppress`]);
    }
  }
  if (replay && (replay.state === "playing" || replay.state === "paused")) a.push(["info", `replaying a recording (${replay.state}): the pad is ignored until it ends or is stopped`]);
  else if (deadman && !armed && !s.estop) a.push(["warn", `let go of the deadman (${buttonName(mapping.deadman)} or Space) once to arm: nothing moves until then`]);
  else if (!deadman && !s.estop && (linked || !st.stale)) a.push(["info", `deadman released: hold ${buttonName(mapping.deadman)} (or Space) to move; ${buttonName(mapping.estop)} stops`]);
  return a;
}

// ---- arming: one answer to "will the arm move if I push the stick?" ----------------
// Home is exactly singular (both arms stretched: the paper starts there): a sideways
// push stalls and an outward one folds the elbow.  Said before the first push (#35).
const STRETCHED_RAD = 0.1;
const stretched = (s) => Math.abs(s.q_u2 ?? 1) < STRETCHED_RAD && (!links3() || Math.abs(s.q_u3 ?? 1) < STRETCHED_RAD);
const STRETCHED = "the upper arm is stretched (singular, as at home): pull the stick back, toward the base, first; or Reset to ready (bent)";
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
  const staleMs = state.hello ? state.hello.staleness_ms : 100;
  const linked = roundTrip(msg) > 0;
  if (st.stale && msg.driver === me && !notYetLanded(msg)) {
    return ["STALE", `${linked ? agoText(msg) + ": " : ""}no fresh input for ${staleMs} ms`];
  }
  const held = inp.buttons[mapping.deadman] >= mapping.threshold;
  const dm = `${buttonName(mapping.deadman)} or Space`;
  // (through a link the onboard arming is a round trip old: the lease's is the ground's)
  if (held && (msg.driver !== me || !lease.armed || (!linked && !st.armed))) return ["RELEASE ONCE TO ARM", `let go of the deadman (${dm}) once: nothing moves until then`];
  const hint = stretched(s) ? `; ${STRETCHED}` : "";
  if (!held) return ["HOLD DEADMAN", `hold ${dm} to move${hint}`];
  const lands = linked ? `: what you send lands onboard in ${msg.link.up_s.toFixed(1)} s (the phantom shows it now)` : "";
  return ["READY", `the arm follows the stick${lands}${hint}`];
}

export function showArming(msg) {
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

export function showAlerts(list) {
  const html = list.map(([k, t]) => `<div class="alert ${k}">${t}</div>`).join("");
  if ($("alerts").innerHTML !== html) $("alerts").innerHTML = html;
}
