// The recordings panel (SPEC §7): the list with rename / delete / download, the
// recording being written now, and replay through a preset with pause/stop/progress.
import { api } from "./api.js";
import { setText } from "./dom.js";
const $ = (id) => document.getElementById(id);

const fmtSize = (n) => (n >= 1e9 ? `${(n / 1e9).toFixed(1)} GB` : n >= 1e6 ? `${(n / 1e6).toFixed(1)} MB` : `${Math.ceil(n / 1e3)} kB`);
const fmtDur = (s) => {
  const m = Math.floor(s / 60);
  return m ? `${m}:${String(Math.floor(s % 60)).padStart(2, "0")}` : `${s.toFixed(1)} s`;
};
const fmtDate = (iso) => new Date(iso).toLocaleString([], { dateStyle: "short", timeStyle: "medium" });
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);

// The background jobs on a recording (trep compare, trep sweep): how each is shown.
const JOBS = {
  compare: { running: "comparing", report: "report", reportTitle: "the presets side by side: figures and plots",
             what: "replay its input under the presets named below (all, or a list), side by side" },
  sweep: { running: "sweeping", report: "sweep report", reportTitle: "the sweep's heat maps and best cells",
           what: "replay its input at each point of the sweep grid" },
};
// The settings a recording started with beside its preset's defaults: the first two
// shown, every one in the tooltip.
function settingsHtml(settings) {
  const pairs = Object.entries(settings || {}).map(([k, v]) => `${k} ${typeof v === "object" ? JSON.stringify(v) : v}`);
  if (!pairs.length) return "";
  const shown = pairs.slice(0, 2).join(", ") + (pairs.length > 2 ? `, +${pairs.length - 2}` : "");
  return ` <span class="rec-settings" title="${esc("settings beside the preset's: " + pairs.join("; "))}">(${esc(shown)})</span>`;
}

const presetList = (p) => (p === "all" ? "all" : p.split(",").map((v) => v.trim()).filter(Boolean));

export class RecordingsPanel {
  constructor(presets) {
    this.items = [];
    this.editing = null;
    this.armed = null; // the id whose delete button waits for its second click
    this.gen = 0;
    this.jobs = { compare: {}, sweep: {} }; // kind → id → the status of that job on it
    this.videos = {}; // id → its video's render (SPEC §7)
    // the grid's keys: the numeric settings of the modes form (the controllers' own)
    $("sweep-keys").innerHTML = [...document.querySelectorAll("[data-key][data-type=number]")]
      .map((el) => `<option value="${esc(el.dataset.key)}"></option>`).join("");
    $("replay-preset").innerHTML = Object.keys(presets).map((p) => `<option>${p}</option>`).join("");
    $("rec-list").addEventListener("click", (ev) => this.onClick(ev));
    $("rec-list").addEventListener("keydown", (ev) => this.onKey(ev));
    $("replay-pause").addEventListener("click", () => {
      const paused = $("replay-pause").dataset.state === "paused";
      this.act(() => api("POST", `/api/replay/${paused ? "resume" : "pause"}`));
    });
    $("replay-stop").addEventListener("click", () => this.act(() => api("POST", "/api/replay/stop")));
    this.refresh();
    setInterval(() => this.refresh(), 2000);
  }

  async act(fn) {
    try { await fn(); this.error(""); } catch (e) { this.error(e.message); }
    this.refresh();
  }

  error(text) { $("rec-error").textContent = text; }

  async refresh() {
    const gen = ++this.gen; // only the newest answer is shown: an older one may arrive later
    let items;
    try { items = await api("GET", "/api/recordings"); } catch (e) { this.error(e.message); return; }
    if (gen !== this.gen) return;
    this.items = items;
    this.render();
  }

  // An item's three parts, each rebuilt only when its own content changes: the live
  // recording's duration and size change every refresh, and rebuilding its buttons
  // with them would take a button from under the mouse (or the keyboard's focus).
  itemParts(r) {
    const armed = this.armed === r.id;
    return {
      name: `${r.active ? '<span class="rec-dot" title="recording now"></span>' : ""}${esc(r.name)}${r.interrupted ? ' <span class="tag" title="the server stopped without closing it (crash); the data up to then is kept">interrupted</span>' : ""}`,
      "rec-info": `${fmtDate(r.started)} · ${fmtDur(r.duration_s)} · ${fmtSize(r.size)} · <span class="rec-model" title="the model it was made on: it replays on that model only">${r.links_u === 3 ? "redundant 3-link" : "2-link"}</span> · <span class="rec-preset" title="the modes it started with (its later changes are in its events)">${r.preset ? esc(r.preset) : "custom modes"}</span>${settingsHtml(r.settings)}`,
      acts: `
            <button data-act="replay" title="replay its operator input through the chosen preset${r.active ? " (the live recording: up to now)" : ""}">▶ replay</button>
            ${this.jobHtml(r, "compare")}
            ${this.jobHtml(r, "sweep")}
            ${this.videoHtml(r)}
            <a href="/api/recordings/${esc(r.id)}.mcap" download title="download as MCAP (Foxglove)">MCAP</a>
            <a href="/api/recordings/${esc(r.id)}.csv" download title="download as CSV (SPEC §8.2 columns)">CSV</a>
            <label class="keep" title="kept: the retention limit (--keep-gb) never deletes it"><input type="checkbox" data-act="keep" ${r.keep ? "checked" : ""}> keep</label>
            <button data-act="rename" title="rename this recording" aria-label="rename ${esc(r.name)}">Rename</button>
            <button data-act="delete" aria-label="delete ${esc(r.name)}" class="${armed ? "danger" : ""}" title="${r.active ? "being recorded: it can be deleted after the session" : "delete (click twice)"}" ${r.active ? "disabled" : ""}>${armed ? "Delete? click again" : "Delete"}</button>
          `,
    };
  }

  jobHtml(r, kind) {
    const c = this.jobs[kind][r.id], j = JOBS[kind];
    if (c && c.state === "running") return `<span class="cmp">${j.running} ${c.done}/${c.total}…</span>`;
    if (c && c.state === "done") return `<a class="cmp" href="${esc(c.report)}" target="_blank" rel="noopener" title="${j.reportTitle}">${j.report}</a>`;
    const failed = c && c.state === "failed" ? ` (failed: ${esc(c.error || "")})` : "";
    // (the live recording: what it holds up to now, SPEC §7)
    return `<button data-act="${kind}" title="${j.what}${r.active ? ", up to now" : ""}${failed}">${kind}</button>`;
  }

  videoHtml(r) {
    const v = this.videos[r.id];
    if (v && v.state === "running") return `<span class="cmp">rendering ${Math.round(100 * v.progress)} %…</span>`;
    if (v && v.state === "done") return `<a class="cmp video-link" href="${esc(v.video)}" target="_blank" rel="noopener" title="its video (MP4)">video</a>`;
    const failed = v && v.state === "failed" ? ` (failed: ${esc(v.error || "")})` : "";
    return `<button data-act="video" title="render its video (MP4), in the background${r.active ? ", up to now" : ""}${failed}">video</button>`;
  }

  async pollVideo(id) {
    try { this.videos[id] = await api("GET", `/api/recordings/${id}/video`); } catch (e) { this.error(e.message); return; }
    this.render();
    if (this.videos[id].state === "running") setTimeout(() => this.pollVideo(id), 1000);
    else if (this.videos[id].state === "failed") this.error(`video: ${this.videos[id].error}`);
  }

  sweepBody() {
    const grid = {};
    for (const k of [1, 2]) {
      const key = $(`sweep-k${k}`).value.trim(), vals = $(`sweep-v${k}`).value.trim();
      if (!key && !vals) continue;
      if (!key || !vals) throw new Error(`sweep grid: give key ${k} and its values (comma-separated)`);
      grid[key] = vals.split(",").map((v) => v.trim());
    }
    if (!Object.keys(grid).length) throw new Error("sweep grid: give at least one key and its values");
    return { presets: presetList($("sweep-presets").value.trim()), grid };
  }

  async poll(kind, id) {
    const jobs = this.jobs[kind];
    try {
      jobs[id] = await api("GET", `/api/recordings/${id}/${kind}`);
    } catch (e) { this.error(e.message); return; }
    this.render();
    if (jobs[id].state === "running") setTimeout(() => this.poll(kind, id), 1000);
    else if (jobs[id].state === "failed") this.error(`${kind}: ${jobs[id].error}`);
  }

  // Keyed: only items whose content changed are rebuilt, and never the one being
  // renamed, so a refresh never eats a click or the operator's typing.
  render() {
    const list = $("rec-list");
    const old = new Map([...list.querySelectorAll(".rec-item")].map((el) => [el.dataset.id, el]));
    const els = this.items.map((r) => {
      let el = old.get(r.id);
      if (!el) {
        el = document.createElement("div");
        el.dataset.id = r.id;
        el.innerHTML = `<div class="name" title="${esc(r.id)}"></div>
          <div class="rec-meta"><span class="rec-info"></span><span class="acts"></span></div>`;
      }
      el.className = "rec-item" + (r.active ? " live" : "");
      for (const [part, html] of Object.entries(this.itemParts(r))) {
        if (part === "name" && r.id === this.editing) continue; // the rename box
        const cell = el.querySelector(`.${part}`);
        if (cell.dataset.html !== html) { cell.innerHTML = html; cell.dataset.html = html; }
      }
      return el;
    });
    const same = els.length === list.children.length && els.every((el, i) => list.children[i] === el);
    if (!same) list.replaceChildren(...els); // (moving nodes would blur a rename box)
    if (!els.length) list.innerHTML = `<div class="small">No recordings yet.</div>`;
  }

  onClick(ev) {
    const btn = ev.target.closest("button[data-act], input[data-act]");
    if (!btn) return;
    const id = btn.closest(".rec-item").dataset.id;
    const act = btn.dataset.act;
    if (act === "replay") {
      // One start per click, not a restart per click of a double or triple click: the
      // replay already playing this recording is stopped first (Stop replay) to restart.
      const now = performance.now();
      if (now < (this.replayLock ?? 0) || this.replaying === id) {
        if (this.replaying === id) this.error("this recording is replaying: Stop replay first to start it again");
        return;
      }
      this.replayLock = now + 1500;
      this.act(() => api("POST", "/api/replay", { recording: id, preset: $("replay-preset").value,
        events: $("replay-events").checked ? "apply" : "ignore" }));
    } else if (act in JOBS) {
      this.act(async () => {
        const body = act === "sweep" ? this.sweepBody()
          : { presets: presetList($("compare-presets").value.trim() || "all") };
        this.jobs[act][id] = await api("POST", `/api/recordings/${id}/${act}`, body);
        this.poll(act, id);
      });
    } else if (act === "video") {
      this.act(async () => {
        this.videos[id] = await api("POST", `/api/recordings/${id}/video`);
        this.pollVideo(id);
      });
    } else if (act === "keep") {
      this.act(() => api("PATCH", `/api/recordings/${id}`, { keep: btn.checked }));
    } else if (act === "rename") {
      const cell = btn.closest(".rec-item").querySelector(".name");
      const item = this.items.find((r) => r.id === id);
      this.editing = id;
      cell.innerHTML = `<input class="rename" maxlength="120" value="${esc(item ? item.name : "")}" aria-label="new name">`;
      const input = cell.querySelector("input");
      input.focus(); input.select();
      delete cell.dataset.html; // rebuilt when the edit ends
      input.addEventListener("blur", () => { if (this.editing === id) { this.editing = null; this.render(); } });
    } else if (act === "delete") {
      if (this.armed === id) {
        this.armed = null;
        this.act(() => api("DELETE", `/api/recordings/${id}`));
      } else { // a second click within 3 s deletes: no accidental loss of an experiment
        this.armed = id;
        this.render();
        clearTimeout(this.armTimer);
        this.armTimer = setTimeout(() => { this.armed = null; this.render(); }, 3000);
      }
    }
  }

  onKey(ev) {
    if (!ev.target.classList.contains("rename") || ev.key !== "Enter") return;
    const id = this.editing;
    const name = ev.target.value;
    this.editing = null;
    this.act(async () => {
      const rec = await api("PATCH", `/api/recordings/${id}`, { name });
      this.items = this.items.map((r) => (r.id === id ? rec : r));
      this.gen++; // a list fetched before the rename is out of date
      this.render();
    });
  }

  // From each telemetry message: the live recording and the replay.
  update(rec, replay) {
    if (rec) {
      const parts = [];
      if (rec.recording) parts.push(`● REC ${fmtDur(rec.duration_s)}`);
      if (rec.lag_ms > 1000) parts.push(`writer ${rec.lag_ms.toFixed(0)} ms behind`);
      if (rec.lost_ticks) parts.push(`${rec.lost_ticks} ticks lost`);
      setText($("rec-live"), parts.join(" · "));
      if (rec.free_bytes !== null && rec.free_bytes !== undefined) {
        setText($("rec-space"), `recordings ${fmtSize(rec.used_bytes)} of ${fmtSize(rec.keep_bytes)} kept at most · ${fmtSize(rec.free_bytes)} free on disk`);
      }
      $("rec-live").classList.toggle("bad", !!(rec.error || rec.lost_ticks));
      setText($("rec-fault"), rec.error ? `Recording fault: ${rec.error}` : "");
    }
    const on = !!(replay && (replay.state === "playing" || replay.state === "paused"));
    this.replaying = on ? replay.recording : null;
    $("replay-bar").classList.toggle("hidden", !on);
    if (on) {
      const item = this.items.find((r) => r.id === replay.recording);
      setText($("replay-name"), item ? item.name : replay.recording);
      setText($("replay-through"), replay.preset);
      $("replay-progress").value = replay.progress;
      setText($("replay-time"), `${fmtDur(replay.position_s)} / ${fmtDur(replay.duration_s)}`);
      setText($("replay-pause"), replay.state === "paused" ? "Resume" : "Pause");
      $("replay-pause").dataset.state = replay.state;
    }
  }
}
