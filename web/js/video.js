// A recording's video (SPEC §7), asked from anywhere on the page: the render runs in
// the background on the server; `el` shows its progress, then the link to the MP4.
import { api } from "./api.js";

export async function renderVideo(recId, el) {
  const show = (v) => {
    if (v.state === "running") el.textContent = `rendering ${Math.round(100 * v.progress)} %…`;
    else if (v.state === "done") el.innerHTML = `<a class="video-link" href="${v.video}" target="_blank" rel="noopener">video</a>`;
    else el.textContent = `video failed: ${v.error || ""}`;
  };
  let v;
  try { v = await api("POST", `/api/recordings/${recId}/video`); } catch (e) { el.textContent = e.message; return; }
  show(v);
  while (v.state === "running") {
    await new Promise((ok) => setTimeout(ok, 1000));
    try { v = await api("GET", `/api/recordings/${recId}/video`); } catch (e) { el.textContent = e.message; return; }
    show(v);
  }
}
