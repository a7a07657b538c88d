// The space link panel (SPEC §12): the emulated link in force, how old the confirmed
// state is, and a form to change it while nobody drives. The fields and their bounds
// come from the server's declaration (GET /api/link/schema): nothing is copied here.
import { reason } from "./api.js";
import { setText } from "./dom.js";
const $ = (id) => document.getElementById(id);
const LABELS = { up_s: "uplink s", down_s: "downlink s", jitter_s: "jitter s", loss: "loss 0–1" };

export class LinkPanel {
  constructor() {
    this.fields = {};
    this.inForce = null;
    this.ready = this.build();
    $("link-apply").addEventListener("click", () => this.apply());
  }

  async build() {
    const schema = await (await fetch("/api/link/schema")).json();
    const form = $("link-form");
    for (const [key, p] of Object.entries(schema.properties)) {
      const label = document.createElement("label");
      label.textContent = LABELS[key] || key;
      const input = document.createElement("input");
      // (text, read as typed: a number field repairs "0.5.5" into another number unsaid)
      input.type = "text";
      input.inputMode = "decimal";
      input.size = 5;
      input.id = `link-${key}`;
      input.setAttribute("aria-label", `link ${LABELS[key] || key}`);
      if (p.minimum !== undefined) input.min = p.minimum;
      if (p.maximum !== undefined) input.max = p.maximum;
      input.title = `${p.minimum ?? ""} to ${p.maximum ?? ""}`;
      label.append(" ", input);
      form.append(label);
      this.fields[key] = input;
    }
    this.show(await (await fetch("/api/link")).json());
  }

  show(cfg) {
    // the link in force, in the fields unless the operator is typing in one
    this.inForce = cfg;
    for (const [key, input] of Object.entries(this.fields)) {
      if (document.activeElement !== input) input.value = cfg[key];
    }
    const off = !cfg.up_s && !cfg.down_s && !cfg.jitter_s && !cfg.loss;
    $("link-summary").textContent = off ? "none (the console is in the room)"
      : `round trip ${(cfg.up_s + cfg.down_s).toFixed(1)} s (up ${cfg.up_s} s, down ${cfg.down_s} s)`
        + (cfg.jitter_s ? `, jitter ${cfg.jitter_s} s` : "") + (cfg.loss ? `, loss ${(100 * cfg.loss).toFixed(0)} %` : "");
  }

  async apply() {
    const body = {};
    $("link-error").textContent = "";
    for (const [key, input] of Object.entries(this.fields)) {
      const v = Number(input.value);
      if (input.value.trim() === "" || !Number.isFinite(v)) {
        $("link-error").textContent = `${LABELS[key] || key}: a number, please (${input.title})`;
        input.value = this.inForce ? this.inForce[key] : "";
        return;
      }
      const [lo, hi] = [Number(input.min), Number(input.max)];
      if ((input.min !== "" && v < lo) || (input.max !== "" && v > hi)) {
        $("link-error").textContent = `${LABELS[key] || key}: from ${lo} to ${hi}, not ${v}`;
        input.value = this.inForce ? this.inForce[key] : "";
        return;
      }
      body[key] = v;
    }
    const r = await fetch("/api/link", { method: "PUT", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
    const data = await r.json().catch(() => ({}));
    if (!r.ok) {
      $("link-error").textContent = reason(r, data, (field) => LABELS[field] || field);
      if (this.inForce) this.show(this.inForce); // the value in force stays, and is shown
      return;
    }
    this.show(data);
  }

  telemetry(msg) {
    // the confirmed state's age: how far behind onboard the ground sees
    if (msg.link && JSON.stringify(msg.link) !== JSON.stringify(this.inForce)) this.show(msg.link);
    const age = msg.link ? msg.link.down_s : 0;
    setText($("link-age"), msg.t_onboard == null ? "" : age ? `the state shown is ${age.toFixed(1)} s old (onboard t ${msg.t_onboard.toFixed(1)} s)` : "");
    // the phantom: how far ahead it is, and how well it foretold what came down
    const p = msg.predicted, e = msg.predict_err;
    // (in a plan's preview the phantom is the plan, which nothing onboard follows: its
    // foretelling is not held against what comes down meanwhile, so say the figure's time)
    const previewing = msg.plan && msg.plan.state === "preview";
    const held = !e ? "" : previewing
      ? `; not held against what comes down while you preview (before it: tip p95 ${e.tip_p95_mm.toFixed(2)} mm)`
      : `; it foretold the tip within ${e.tip_mm.toFixed(2)} mm (p95 ${e.tip_p95_mm.toFixed(2)} mm), x_b within ${(1e3 * e.x_b_mm).toFixed(1)} µm`;
    setText($("link-phantom"), !p || msg.t_onboard == null ? ""
      : `phantom (translucent): ${previewing ? "the plan you preview, " : ""}${(p.t_onboard - msg.t_onboard).toFixed(1)} s ahead of the state shown` + held);
    // its band (SPEC §12): what the ground cannot know, and how often it held the robot
    const b = p && p.band;
    setText($("link-band"), !b || b.tip_mm == null ? ""
      : `band: tip ±${b.tip_mm.toFixed(2)} mm, x_b ±${(1e3 * b.x_b_mm).toFixed(1)} µm`
        + (e && e.band_coverage != null ? `; it held ${(100 * e.band_coverage).toFixed(0)} % of what came down` : ""));
  }

  // The x_b plot ahead of "now" through a delayed link (SPEC §12): what the phantom
  // foretold for each moment not yet confirmed (the newest foretelling wins), dotted,
  // up to where the operator's input lands, inside its band (filled).
  ahead(plot, p, t) {
    const a = this.foretold || (this.foretold = { x: [], hi: [], lo: [] });
    const labels = { x: "x_b foretold", hi: "band high", lo: "band low" };
    if (!p || p.t_onboard == null) {
      if (a.x.length) {
        for (const k in a) { a[k].length = 0; plot.setAhead(labels[k], [], k === "x" ? 0 : null); }
      }
      for (const k in labels) plot.showSeries(labels[k], false);
      return;
    }
    const w = p.band && p.band.x_b_mm != null ? p.band.x_b_mm : null;
    const x = p.x_b * 1e3;
    const add = { x, hi: w == null ? null : x + w, lo: w == null ? null : x - w };
    for (const k in a) {
      const pts = a[k];
      while (pts.length && pts[pts.length - 1][0] >= p.t_onboard) pts.pop();
      if (add[k] !== null) pts.push([p.t_onboard, add[k]]);
      while (pts.length && pts[0][0] <= t) pts.shift();
      plot.setAhead(labels[k], pts, k === "x" ? 0 : null);
      plot.showSeries(labels[k], k === "x" || w != null);
    }
  }
}
