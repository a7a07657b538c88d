// The calibration run (SPEC §14): a scripted excitation through the loop, then the model
// fitted to it; each value shown with its 95 % interval beside the nominal one, and
// "Use" restarts the control process on the fitted files (only at rest).
import { api } from "./api.js";
import { setText } from "./dom.js";
const $ = (id) => document.getElementById(id);
const POLL_MS = 500;
const WORDS = { idle: "not run yet", running: "exciting the robot", fitting: "fitting the model",
                done: "fitted", failed: "failed" };

function fmt(v) { return v === null || v === undefined ? "—" : Number(v).toPrecision(4); }

export class CalibrationPanel {
  constructor() {
    $("cal-start").addEventListener("click", () => this.post("start"));
    $("cal-abort").addEventListener("click", () => this.post("abort"));
    $("cal-use").addEventListener("click", () => this.post("use"));
    this.timer = null;
    this.shownResult = null;
    this.refresh();
  }

  async post(action) {
    setText($("cal-error"), "");
    let st;
    try { st = await api("POST", "/api/calibration", { action }); } catch (e) { setText($("cal-error"), e.message); return; }
    if (action === "use") setText($("cal-used"), "in use: the control process restarted on the fitted model");
    this.show(st);
  }

  async refresh() {
    try { this.show(await (await fetch("/api/calibration")).json()); } catch { /* the server restarts */ }
  }

  show(st) {
    const pct = Math.round(100 * st.progress);
    setText($("cal-state"), `${WORDS[st.state] || st.state}` + (st.state === "running" || st.state === "fitting" ? ` (${pct} %)` : "")
      + (st.recording ? ` — recording ${st.recording}` : "") + (st.reason ? `: ${st.reason}` : ""));
    $("cal-progress").value = st.progress;
    const busy = st.state === "running" || st.state === "fitting";
    $("cal-start").disabled = busy;
    $("cal-abort").disabled = !busy;
    $("cal-use").disabled = st.state !== "done";
    if (st.result && st.result !== this.shownResult) this.table(st.result);
    clearTimeout(this.timer);
    if (busy) this.timer = setTimeout(() => this.refresh(), POLL_MS);
  }

  table(res) {
    this.shownResult = res;
    const body = $("cal-table").querySelector("tbody");
    body.replaceChildren();
    for (const [name, p] of Object.entries(res)) {
      if (!p || typeof p !== "object" || !("value" in p)) continue;
      const tr = document.createElement("tr");
      tr.dataset.param = name;
      const cells = [name, fmt(p.value), `${fmt(p.lo)} … ${fmt(p.hi)}`, fmt(p.nominal), p.unit || "",
                     p.identifiable ? "yes" : `no — kept nominal; needs ${p.needs}`];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
      if (!p.identifiable) tr.classList.add("unidentified");
      body.append(tr);
    }
    setText($("cal-scale"), res.scale ? `scale fixed by ${res.scale}` : "");
  }
}
