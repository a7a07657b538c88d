// The training panel (SPEC §13): pick a task and an operator, a countdown, the live
// score while it runs, a result card per component, the operator's history with a
// progress plot, the task's leaderboard, and "watch" (an attempt's recording replayed).
import { api } from "./api.js";
import { renderVideo } from "./video.js";
const $ = (id) => document.getElementById(id);
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const fmtDate = (iso) => new Date(iso).toLocaleString([], { dateStyle: "short", timeStyle: "short" });
const mm = (m) => (m == null ? "–" : `${(m * 1e3).toFixed(2)} mm`);
const num = (v, d = 2) => (v == null ? "–" : Number(v).toFixed(d));

// The result's components, as the card shows them (docs/training.md has the formula).
const ROWS = [
  ["time_s", "time", (v) => `${num(v, 1)} s`],
  ["targets_reached", "targets reached", (v) => v],
  ["passes", "passes through the singularity", (v) => v],
  ["path_efficiency", "path efficiency", (v) => num(v, 2)],
  ["base_peak_m", "base peak |x_b|", mm],
  ["base_rms_m", "base RMS", mm],
  ["limit_hits", "joint-limit hits (−5 each)", (v) => v],
  ["stalls", "stalls (−5 each)", (v) => v],
  ["sign_mismatches", "sign mismatches (−5 each)", (v) => v],
  ["estops", "e-stops (−20 each)", (v) => v],
  ["jerk_rms", "command jerk RMS [m/s³]", (v) => num(v, 1)],
];

export class TrainingPanel {
  constructor(linksU, operatorName) {
    this.linksU = linksU;
    this.tasks = [];
    this.current = null;
    this.gen = 0;
    $("train-operator").value = operatorName() || "";
    $("train-task").addEventListener("change", () => { this.describe(); this.refreshLists(); });
    $("train-operator").addEventListener("change", () => this.refreshLists());
    $("train-start").addEventListener("click", () => this.start());
    $("train-result").addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-video]");
      if (b) renderVideo(b.dataset.video, b.parentElement);
    });
    $("train-abandon").addEventListener("click", () => this.act(() => api("DELETE", "/api/training/attempts/current")));
    $("train-lists").addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-watch]");
      if (b) this.act(() => api("POST", `/api/training/attempts/${b.dataset.watch}/watch`));
    });
    this.load();
    this.poll();
  }

  async load() {
    try {
      this.tasks = await api("GET", "/api/training/tasks");
      const st = await api("GET", "/api/training");
      $("train-db").textContent = st.error ? "database off" : st.pending ? `${st.pending} attempt(s) waiting for the database` : "";
      $("train-db").title = st.error || (st.database ? `attempts are written to ${st.database}` : "");
    } catch (e) { this.error(e.message); return; }
    const model = this.linksU === 3 ? "redundant" : "trep";
    $("train-task").innerHTML = this.tasks.map((t) => `<option value="${esc(t.name)}"${t.model !== model ? " disabled" : ""}>${esc(t.name)} · ${esc(t.kind)}${t.model !== model ? ` (the ${esc(t.model)} model)` : ""}</option>`).join("");
    const first = this.tasks.find((t) => t.model === model);
    if (first) $("train-task").value = first.name;
    this.describe();
    this.refreshLists();
  }

  task() { return this.tasks.find((t) => t.name === $("train-task").value); }

  // The targets to draw (the 2D view; the 3D view and Foxglove get them from the server)
  drawn() {
    const a = this.current;
    if (!a || (a.state !== "countdown" && a.state !== "running")) return null;
    const now = a.step_targets || [];
    return { targets: a.targets, now, reached: now.length ? now[0] : a.targets.length };
  }

  describe() {
    const t = this.task();
    $("train-desc").textContent = t ? `${t.description} (preset ${t.preset}${t.preset_locked ? ", locked" : ""}; ${t.time_limit_s} s limit)` : "";
  }

  error(text) { $("train-error").textContent = text; }

  async act(fn) {
    try { await fn(); this.error(""); } catch (e) { this.error(e.message); }
    this.poll(true);
  }

  async start() {
    const t = this.task();
    const operator = $("train-operator").value.trim();
    if (!t) { this.error("pick a task"); return; }
    if (!operator) { this.error("who is training? type the operator's name"); $("train-operator").focus(); return; }
    await this.act(() => api("POST", "/api/training/attempts", { task: t.name, operator }));
  }

  // The attempt: every 200 ms while one runs, every 2 s otherwise.
  async poll(once = false) {
    const gen = ++this.gen;
    let a = null;
    try { a = await api("GET", "/api/training/attempts/current"); } catch (e) { this.error(e.message); }
    if (gen !== this.gen) return;
    const was = this.current?.state;
    this.current = a;
    this.render(a);
    if (a && was && was !== a.state && (a.state === "done" || a.state === "failed")) this.refreshLists();
    if (!once) setTimeout(() => this.poll(), a && (a.state === "countdown" || a.state === "running") ? 200 : 2000);
  }

  render(a) {
    const active = a && (a.state === "countdown" || a.state === "running");
    $("train-start").disabled = !!active;
    $("train-abandon").classList.toggle("hidden", !active);
    $("train-task").disabled = $("train-operator").disabled = !!active;
    const el = $("train-status");
    el.dataset.state = a ? a.state : "";
    if (!a) { el.innerHTML = ""; this.result(""); return; }
    const s = a.score || {};
    if (a.state === "countdown") {
      el.innerHTML = `<span class="count">${Math.ceil(a.countdown_s) || "go"}</span> <b>${esc(a.task)}</b> for ${esc(a.operator)}: the arms go home; release the deadman, then hold it when the clock starts`;
    } else if (a.state === "running") {
      const n = a.targets.length;
      const tgt = a.kind === "damp" ? "quiet the base" : `target ${Math.min((s.targets_reached ?? 0) + 1, n)} of ${n}`;
      el.innerHTML = `<b>${esc(a.task)}</b> · ${tgt} · <span class="clock">${num(a.elapsed_s, 1)} / ${a.time_limit_s} s</span> · score so far <b>${num(s.total, 0)}</b> · base peak ${mm(s.base_peak_m)}`;
    } else {
      el.innerHTML = `<b>${esc(a.task)}</b> by ${esc(a.operator)}: ${a.state === "done" ? "completed" : "not completed"}${a.stored === false ? ' <span class="tag" title="the database is unreachable: the attempt is kept and written when it is back">not yet in the database</span>' : ""}`;
    }
    this.result(a.result ? this.resultHtml(a.result, a) : "");
  }

  // Rewritten only when it changes: a video being rendered from it keeps its progress.
  result(html) {
    if (this.resultShown === html) return;
    this.resultShown = html;
    $("train-result").innerHTML = html;
  }

  resultHtml(r, a) {
    const rows = ROWS.filter(([k]) => r[k] != null)
      .map(([k, label, f]) => `<tr><td>${label}</td><td>${esc(f(r[k]))}</td></tr>`).join("");
    const c = r.components || {};
    const parts = ["time", "efficiency", "base", "smooth"].filter((k) => c[k] != null)
      .map((k) => `${k} ${num(c[k], 2)}`).join(" · ");
    return `<div class="result ${r.completed ? "ok" : "bad"}">
      <div class="total"><b>${num(r.total, 1)}</b><span class="small">/ 100</span></div>
      <div>${r.completed ? "Completed" : `Not completed: ${esc(r.reason || "")}`}<div class="small">${parts}</div></div></div>
      <table class="result-table">${rows}</table>
      ${a.recording ? `<div class="train-video"><button data-video="${esc(a.recording)}" title="render this attempt's recording as a video (MP4), for the debrief">video of this attempt</button></div>` : ""}`;
  }

  async refreshLists() {
    const t = this.task();
    if (!t) return;
    const op = $("train-operator").value.trim();
    try {
      const q = new URLSearchParams({ task: t.name, ...(op ? { operator: op } : {}) });
      const [mine, board] = await Promise.all([
        op ? api("GET", `/api/training/attempts?${q}`) : Promise.resolve([]),
        api("GET", `/api/training/leaderboard?task=${encodeURIComponent(t.name)}`),
      ]);
      this.history = mine;
      $("train-history").innerHTML = mine.length
        ? `<table><tr><th>when</th><th>score</th><th>time</th><th></th></tr>${mine.slice(0, 8).map((m) => `<tr><td>${fmtDate(m.finished_at)}</td><td>${num(m.total, 1)}${m.completed ? "" : " ✗"}</td><td>${num(m.time_s, 1)} s</td><td>${m.id && m.recording ? `<button data-watch="${m.id}" title="replay this attempt in the console">watch</button>` : ""}</td></tr>`).join("")}</table>`
        : `<div class="small">${op ? `no attempts by ${esc(op)} at this task yet` : "type the operator's name to see their history"}</div>`;
      $("train-board").innerHTML = board.length
        ? `<table><tr><th>#</th><th>operator</th><th>best</th><th>tries</th><th></th></tr>${board.map((b) => `<tr><td>${b.rank}</td><td>${esc(b.operator)}</td><td>${num(b.best, 1)}</td><td>${b.attempts}</td><td>${b.recording ? `<button data-watch="${b.attempt}" title="replay this attempt in the console">watch</button>` : ""}</td></tr>`).join("")}</table>`
        : '<div class="small">no attempts at this task yet</div>';
      this.plot(mine.slice().reverse());
    } catch (e) { this.error(e.message); }
  }

  // The operator's totals over their attempts at this task, oldest first.
  plot(items) {
    const cv = $("train-progress");
    const w = cv.clientWidth || 390;
    cv.width = w * devicePixelRatio; cv.height = 90 * devicePixelRatio;
    const g = cv.getContext("2d");
    g.scale(devicePixelRatio, devicePixelRatio);
    g.clearRect(0, 0, w, 90);
    g.strokeStyle = "#d1d5db"; g.fillStyle = "#4b5563"; g.font = "11px system-ui";
    for (const v of [0, 50, 100]) {
      const y = 80 - v * 0.7;
      g.beginPath(); g.moveTo(24, y); g.lineTo(w - 4, y); g.stroke();
      g.fillText(String(v), 2, y + 4);
    }
    if (!items.length) { g.fillText("progress: no attempts yet", 30, 45); return; }
    const x = (i) => 28 + (items.length === 1 ? 0 : (i * (w - 40)) / (items.length - 1));
    g.strokeStyle = "#2563eb"; g.lineWidth = 2; g.beginPath();
    items.forEach((m, i) => { const y = 80 - m.total * 0.7; i ? g.lineTo(x(i), y) : g.moveTo(x(i), y); });
    g.stroke();
    items.forEach((m, i) => {
      g.fillStyle = m.completed ? "#15803d" : "#dc2626";
      g.beginPath(); g.arc(x(i), 80 - m.total * 0.7, 3, 0, 2 * Math.PI); g.fill();
    });
  }
}
