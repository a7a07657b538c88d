// The live plots (x_b with what is foretold and its band, det J, the joints' speeds)
// and the state strip; their window, y scale and freeze; a recording overlaid.
import { reason } from "./api.js";
import { LivePlot, StateStrip, freeze, setFrozen, setWindow, view } from "./plots.js";
import { $, state } from "./state.js";

export const plots = {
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
export const strip = new StateStrip($("state-strip"));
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
export function overlayAt(t, replay) {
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
