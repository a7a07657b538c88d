// Preview, then commit (SPEC §12). In preview the stick drives only the phantom and
// what it drives is the plan; the planned tip path is drawn in the 2D view, with what
// the plan meets (singularities, stalls, limits, stretches where the phantom's band is
// wide) listed and the wide stretches marked on the path, under the modes in force or
// another preset. Commit sends it up the link: onboard it runs, and aborts itself if
// the tip leaves its path by more than the tolerance. The tolerance's bounds come from
// the server's declaration (GET /api/plan/schema).
import { api } from "./api.js";
import { setText } from "./dom.js";
const $ = (id) => document.getElementById(id);
const POLL_MS = 500;
const stateText = (st) => `${st.state}${st.reason ? ": " + st.reason : ""}`;

export class PlanPanel {
  constructor(topView) {
    this.topView = topView;
    this.state = "idle";
    this.polling = null;
    this.ready = this.build();
    this.show({ state: "idle", reason: "" });
    $("plan-preview").addEventListener("click", () => this.act("preview"));
    $("plan-commit").addEventListener("click", () => this.act("commit"));
    $("plan-cancel").addEventListener("click", () => this.act("cancel"));
    $("plan-preset").addEventListener("change", () => { this.refresh(); this.mark(); });
    $("plan-compare").addEventListener("click", () => this.compare());
  }

  // The plan under every preset side by side (GET /api/plan/compare), the quietest
  // base marked; a row picks its preset for the path drawn.
  async compare() {
    $("plan-error").textContent = "";
    let rows;
    try { rows = await api("GET", "/api/plan/compare"); } catch (err) { $("plan-error").textContent = err.message; return; }
    // (the quietest among the presets that followed the stick: a stalled one's base is
    // quiet because its arm did not move)
    const best = Math.min(...rows.filter((x) => x.followed).map((x) => x.x_b_peak_mm));
    const head = document.createElement("thead");
    head.innerHTML = "<tr><th>preset</th><th>base peak mm</th><th>sing.</th><th>stalls</th><th>limits</th><th>tip ends at mm</th></tr>";
    const body = document.createElement("tbody");
    for (const x of rows) {
      const tr = body.insertRow();
      tr.dataset.preset = x.preset;
      const quietest = x.followed && x.x_b_peak_mm === best;
      tr.classList.toggle("quietest", quietest);
      tr.classList.toggle("stalled", !x.followed);
      const end = x.tip_end.length ? `${(1e3 * x.tip_end[0]).toFixed(1)}, ${(1e3 * x.tip_end[1]).toFixed(1)}` : "–";
      for (const v of [x.preset + (quietest ? " (quietest)" : x.followed ? "" : " (did not follow)"), x.x_b_peak_mm.toFixed(3),
                       x.events.singularity, x.events.stall, x.events.limit, end]) tr.insertCell().textContent = v;
      tr.addEventListener("click", () => { $("plan-preset").value = x.preset; this.refresh(); this.mark(); });
    }
    $("plan-table").replaceChildren(head, body);
    $("plan-table").classList.remove("hidden");
    this.mark();
  }

  mark() {
    for (const tr of $("plan-table").querySelectorAll("tbody tr")) tr.classList.toggle("chosen", tr.dataset.preset === $("plan-preset").value);
  }

  async build() {
    const schema = await (await fetch("/api/plan/schema")).json();
    const tol = schema.properties.tolerance_mm, input = $("plan-tol");
    input.min = tol.minimum; input.max = tol.maximum; input.value = tol.default;
    input.title = `${tol.minimum} to ${tol.maximum} mm`;
  }

  presets(names) {
    const sel = $("plan-preset");
    sel.replaceChildren(new Option("the modes in force", ""), ...names.map((n) => new Option(n, n)));
  }

  async act(action) {
    $("plan-error").textContent = "";
    if (action === "commit" && !(await this.sureThroughUncertainty())) return;
    const body = { action };
    if (action === "preview") {
      const v = Number($("plan-tol").value), input = $("plan-tol");
      if (!Number.isFinite(v) || v < Number(input.min) || v > Number(input.max)) {
        $("plan-error").textContent = `tolerance: from ${input.min} to ${input.max} mm, not ${input.value}`;
        return;
      }
      body.tolerance_mm = v;
    }
    let data;
    try { data = await api("POST", "/api/plan", body); } catch (err) { $("plan-error").textContent = err.message; return; }
    this.show(data);
    this.refresh();
  }

  // A plan that passes where the phantom's band is wide (SPEC §12): the commit asks once
  // more, naming the stretch (under the modes in force: those it will run under).
  async sureThroughUncertainty() {
    let p;
    try { p = await api("GET", "/api/plan"); } catch { return true; } // (the commit says why)
    const wide = (p.events || []).filter((e) => e.kind === "uncertain");
    if (!wide.length) return true;
    const e = wide.reduce((a, b) => (b.band_mm > a.band_mm ? b : a));
    return window.confirm(`The plan passes where the phantom is uncertain: ±${e.band_mm.toFixed(1)} mm `
      + `from ${e.t.toFixed(1)} to ${e.until.toFixed(1)} s${wide.length > 1 ? ` (and ${wide.length - 1} more)` : ""}. Commit anyway?`);
  }

  show(st) {
    this.state = st.state;
    setText($("plan-state"), stateText(st));
    $("plan-state").dataset.state = st.state;
    const live = ["preview", "sent", "running"].includes(st.state);
    // what can be asked now (the server refuses the rest, with its reason)
    $("plan-commit").disabled = st.state !== "preview";
    $("plan-cancel").disabled = !live;
    $("plan-preview").disabled = st.state === "sent" || st.state === "running";
    if (live && !this.polling) this.polling = setInterval(() => this.refresh(), POLL_MS);
    if (!live && this.polling) { clearInterval(this.polling); this.polling = null; }
  }

  async refresh() {
    const preset = $("plan-preset").value;
    const r = await fetch("/api/plan" + (preset ? `?preset=${encodeURIComponent(preset)}` : ""));
    if (!r.ok) return;
    const p = await r.json();
    this.topView.plan = p.path.length && this.state !== "idle" ? p.path : null;
    this.topView.planWide = p.events.filter((e) => e.kind === "uncertain").map((e) => [e.t, e.until]);
    $("plan-summary").textContent = p.frames
      ? `${p.duration_s.toFixed(1)} s, ${p.frames} frames${p.preset ? ` under ${p.preset}` : ""}; base peak ${p.x_b_peak_mm.toFixed(3)} mm; aborts beyond ${p.tolerance_mm} mm`
      : "";
    $("plan-events").replaceChildren(...p.events.slice(0, 12).map((e) => {
      const li = document.createElement("li");
      li.textContent = e.kind === "uncertain"
        ? `${e.t.toFixed(2)}–${e.until.toFixed(2)} s: uncertain (the phantom's band ±${e.band_mm.toFixed(1)} mm)`
        : `${e.t.toFixed(2)} s: ${e.kind}${e.arm ? ` (${e.arm === "u" ? "upper" : "lower"} arm)` : ""}${e.what ? ` (${e.what})` : ""}`;
      li.classList.toggle("uncertain", e.kind === "uncertain");
      return li;
    }));
  }

  telemetry(msg) {
    if (msg.plan && msg.plan.state !== this.state) this.show(msg.plan);
    else if (msg.plan) setText($("plan-state"), stateText(msg.plan));
  }
}
