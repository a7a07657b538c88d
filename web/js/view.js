// The robot's view: the 3D view (viser, relayed) or the light 2D one, on or off, kept
// by the browser; and the pad input kept first (a slow 3D view gives way to the 2D).
import { TopView, softwareWebGL } from "./topview.js";
import { $, state } from "./state.js";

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

export function showView() {
  const on = $("view-on").checked;
  const kind = $("view-kind").value;
  localStorage.setItem("trep.view", on ? "on" : "off");
  localStorage.setItem("trep.viewkind", kind);
  const three = on && kind === "3d";
  const want = three && state.hello ? viewUrl(state.hello) : "about:blank";
  if ($("view").getAttribute("src") !== want) $("view").src = want;
  $("view").classList.toggle("hidden", !three);
  $("top-view").classList.toggle("hidden", !(on && kind === "2d"));
  // off: no blank block, the plots share the column's height (#35: ~40 % of it was blank)
  document.querySelector(".view-wrap").classList.toggle("off", !on);
  document.querySelector(".plots").classList.toggle("fill", !on);
}
$("view-on").checked = localStorage.getItem("trep.view") !== "off";
// 3D where the machine draws WebGL on a GPU; the light 2D view where it draws it in
// software (SwiftShader, llvmpipe), which starves the page's pad loop (a newcomer saw
// the deadman "released" twice in 4 s with the 3D view on)
$("view-kind").value = localStorage.getItem("trep.viewkind") || (softwareWebGL() ? "2d" : "3d");
$("view-on").addEventListener("change", showView);
$("view-kind").addEventListener("change", () => { state.viewSlow = 0; $("view-note").textContent = ""; showView(); });
export const topView = new TopView($("top-view"));
state.topView = topView;

// The pad input kept first, measured in the page: the 3D view on and this page driving
// (the deadman held), when its frames are late (on average over SLOW_MS apart for
// SLOW_S: what it shows lags) or its input is late twice in LATE_WINDOW_S (the input
// timer later than 80 % of the staleness limit, or the loop reporting the input stale:
// the software-drawn view also starves the server on a small machine), the view goes
// 2D and says why.
const SLOW_MS = 50, SLOW_S = 2.0, LATE_WINDOW_S = 5.0;
const threeOn = () => $("view-on").checked && $("view-kind").value === "3d";
export function watchInput(now, driving) {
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

export function watchFrames(now, driving) {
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
