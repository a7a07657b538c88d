// Operator input: the Gamepad API ("standard" mapping) or, with no pad, the keyboard.
// Polled once per animation frame by main.js; a hidden tab stops the frames, so the
// input goes stale and the control loop stops the arms (SPEC §5).

import { N_AXES, N_BUTTONS } from "./protocol.js";

export { N_AXES, N_BUTTONS };
// Which buttons are the deadman and the e-stop, and the press threshold: the
// server's input mapping (modes.config.input), so a remapped pad works here too.
export const mapping = { deadman: 4, estop: 1, threshold: 0.5 }; // LB, B until told
const NAMES = ["A", "B", "X", "Y", "LB", "RB", "LT", "RT", "Back", "Start", "L3", "R3",
               "D-pad up", "D-pad down", "D-pad left", "D-pad right", "Home"];
export const buttonName = (i) => NAMES[i] ?? `button ${i}`;
export function setMapping(input) {
  if (!input) return;
  mapping.deadman = input.deadman_button;
  mapping.estop = input.estop_button;
  mapping.threshold = input.press_threshold;
}

const keys = new Set();
const KEYMAP = {
  // [axis, value] in the standard mapping: +y is down
  KeyA: [0, -1], ArrowLeft: [0, -1], KeyD: [0, 1], ArrowRight: [0, 1],
  KeyW: [1, -1], ArrowUp: [1, -1], KeyS: [1, 1], ArrowDown: [1, 1],
  KeyJ: [2, -1], KeyL: [2, 1], KeyI: [3, -1], KeyK: [3, 1],
};

function typing(ev) {
  const t = ev.target;
  return t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA");
}

// While nothing can move, an Escape this soon after one of the page's own menus, fields
// or panels was dismissed is the same reflex (closing it), not a stop: it once e-stopped
// an arm at rest four times.  While anything can move, Escape always stops.
const DISMISS_MS = 700;
let dismissedAt = -Infinity;

export function installKeyboard(onEscape, canMove) {
  const dismissed = () => { dismissedAt = performance.now(); };
  window.addEventListener("change", (ev) => { if (ev.target.tagName === "SELECT") dismissed(); }, true);
  window.addEventListener("toggle", (ev) => { if (!ev.target.open) dismissed(); }, true); // <details>
  window.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape") {
      ev.preventDefault();
      if (canMove()) { onEscape(); return; }
      // nothing can move: Escape in a field cancels the edit; pressed again, with no
      // field focused (and not just after a menu closed), it is the e-stop
      if (typing(ev)) { ev.target.blur(); dismissed(); return; }
      if (performance.now() - dismissedAt < DISMISS_MS) return;
      onEscape();
      return;
    }
    if (typing(ev)) return;
    if (ev.code in KEYMAP || ev.code === "Space") { keys.add(ev.code); ev.preventDefault(); }
  });
  window.addEventListener("keyup", (ev) => { keys.delete(ev.code); });
  window.addEventListener("blur", () => keys.clear()); // a lost focus releases everything
}

export function firstPad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected) return p;
  return null;
}

// The state to send: {axes[4], buttons[17], source, pad}.
export function readInput() {
  const pad = firstPad();
  if (pad) {
    const axes = Array.from({ length: N_AXES }, (_, i) => clamp(pad.axes[i] ?? 0, -1, 1));
    const buttons = Array.from({ length: N_BUTTONS }, (_, i) => {
      const b = pad.buttons[i];
      return clamp(b ? (typeof b === "number" ? b : b.value) : 0, 0, 1);
    });
    return { axes, buttons, source: "gamepad", pad };
  }
  const axes = [0, 0, 0, 0];
  for (const k of keys) if (k in KEYMAP) axes[KEYMAP[k][0]] += KEYMAP[k][1];
  for (let i = 0; i < N_AXES; i++) axes[i] = clamp(axes[i], -1, 1);
  const buttons = new Array(N_BUTTONS).fill(0);
  if (keys.has("Space")) buttons[mapping.deadman] = 1;
  return { axes, buttons, source: keys.size ? "keyboard" : "none", pad: null };
}

function clamp(x, lo, hi) {
  return Number.isFinite(x) ? Math.min(hi, Math.max(lo, x)) : 0;
}

export function drawStick(canvas, x, y, active) {
  const g = canvas.getContext("2d");
  const r = canvas.width / 2;
  g.clearRect(0, 0, canvas.width, canvas.height);
  g.strokeStyle = "#9ca3af";
  g.beginPath(); g.arc(r, r, r - 4, 0, 2 * Math.PI); g.stroke();
  g.beginPath(); g.moveTo(r, 8); g.lineTo(r, 2 * r - 8); g.moveTo(8, r); g.lineTo(2 * r - 8, r); g.stroke();
  g.fillStyle = active ? "#16a34a" : "#6b7280";
  g.beginPath(); g.arc(r + x * (r - 12), r + y * (r - 12), 9, 0, 2 * Math.PI); g.fill();
}
