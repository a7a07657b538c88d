// Haptics (SPEC §6): the driving page's pad rumbles as a cue the operator feels
// without looking.  Gamepad API vibrationActuator, "dual-rumble":
//   weak motor   rises as the driven arm nears a singularity (while driving), and
//                pulses while the sign is latched against sgn det J (mismatch);
//   strong motor scales with the base deflection; one hard pulse on an e-stop.
// A pad without an actuator is simply not rumbled.

export const PERIOD_MS = 100; // one effect per period, a little longer than it
const DET_NEAR = 0.3; // |det J| / (l1 l2) below this counts as near a singularity
const DEFL_FULL_M = 0.002; // base deflection for the full strong rumble
const DEFL_FLOOR_M = 0.0002; // below this the base is quiet: nothing
const MISMATCH_ON_MS = 150; // pulses: on for this long every 400 ms
const ESTOP_MS = 300;

const clamp01 = (x) => Math.min(1, Math.max(0, x));

// The effect for one period from the latest state (pure: the browser tests call it).
// `detMax` is l1·l2; `now` in ms; `estopEdge` true on the first period of an e-stop.
export function hapticEffect(s, { detMax = 0.0625, now = 0, driving = false, estopEdge = false } = {}) {
  if (!s) return null;
  if (estopEdge) return { duration: ESTOP_MS, weakMagnitude: 1.0, strongMagnitude: 1.0, cue: "estop" };
  if (s.estop || !driving) return null;
  let weak = 0;
  let cue = [];
  if (s.deadman) {
    const near = clamp01(1 - Math.abs(s.det_j_u ?? 1) / (DET_NEAR * detMax));
    if (near > 0) { weak = 0.15 + 0.5 * near * near; cue.push("singularity"); }
  }
  if (s.mismatch_u || s.mismatch_l) {
    if (now % 400 < MISMATCH_ON_MS) weak = Math.max(weak, 0.8);
    cue.push("mismatch");
  }
  const x = Math.abs(s.x_b ?? 0);
  const strong = x > DEFL_FLOOR_M ? clamp01((x - DEFL_FLOOR_M) / (DEFL_FULL_M - DEFL_FLOOR_M)) : 0;
  if (strong > 0) cue.push("deflection");
  if (weak === 0 && strong === 0) return null;
  return { duration: PERIOD_MS + 20, weakMagnitude: weak, strongMagnitude: strong, cue: cue.join("+") };
}

export class Haptics {
  constructor(toggle) {
    this.toggle = toggle;
    this.toggle.checked = localStorage.getItem("trep.haptics") !== "off";
    this.toggle.addEventListener("change", () => {
      localStorage.setItem("trep.haptics", this.toggle.checked ? "on" : "off");
    });
    this.last = 0;
    this.estop = false;
  }

  // Every animation frame: at most one effect a period.
  update(pad, s, driving, detMax) {
    const edge = !!(s && s.estop && !this.estop);
    if (s) this.estop = !!s.estop;
    const act = pad && pad.vibrationActuator;
    if (!act || !this.toggle.checked) return;
    const now = performance.now();
    if (!edge && now - this.last < PERIOD_MS) return;
    const e = hapticEffect(s, { detMax, now, driving, estopEdge: edge && driving });
    if (!e) return;
    this.last = now;
    const { cue, ...params } = e;
    try {
      act.playEffect("dual-rumble", { startDelay: 0, ...params }).catch(() => {});
    } catch (err) { /* a pad that refuses: no rumble, nothing else */ }
  }
}
