// Live plots with a fixed history (uPlot, served locally), and the state strip.
// Data arrive with every telemetry message; the charts redraw at most 30 times a
// second, fill their cards (ResizeObserver), clear when the session clock starts
// again (a restarted control process), show the values under the cursor (uPlot's
// live legend) and freeze on a click (click again, or "live", to follow again).

const HISTORY_S = 62; // the longest window (60 s) and a little
// The window shown (the operator's choice: 5, 10, 30 or 60 s) and the y scale (auto,
// or locked at the range shown when it was locked): every plot and the strip together.
export const view = { shown: 10, lockY: false };
let SHOWN_S = view.shown;
export function setWindow(s) { view.shown = SHOWN_S = s; }

// Every plot and the strip freeze together: one operator, one moment to look at.
export const freeze = { on: false, listeners: [] };
export function setFrozen(on) {
  freeze.on = on;
  for (const f of freeze.listeners) f(on);
}

class History {
  constructor(columns) {
    this.cap = 60 * HISTORY_S;
    this.n = 0;
    this.data = Array.from({ length: columns }, () => new Float64Array(this.cap));
  }

  push(t, values) {
    if (this.n > 0 && t < this.data[0][this.n - 1]) this.n = 0; // the clock restarted
    if (this.n === this.cap) {
      for (const a of this.data) a.copyWithin(0, 1);
      this.n--;
    }
    this.data[0][this.n] = t;
    values.forEach((v, i) => { this.data[i + 1][this.n] = v ?? NaN; });
    this.n++;
  }

  window() { // [start, n) of the last SHOWN_S seconds
    const t = this.data[0];
    const tEnd = t[this.n - 1];
    let start = 0;
    while (start < this.n && t[start] < tEnd - SHOWN_S) start++;
    return start;
  }
}

// The least and greatest value of the chart's shown series (0, 0 for none: a series
// with no values, e.g. u3 on a 2-link model, gives nothing).
function extent(u) {
  let lo = Infinity, hi = -Infinity;
  u.series.forEach((s, i) => {
    if (i === 0 || !s.show) return;
    for (const v of u.data[i] || []) {
      if (v == null || !Number.isFinite(v)) continue;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  });
  return Number.isFinite(lo) ? [lo, hi] : [0, 0];
}

export class LivePlot {
  // span: the smallest symmetric y range shown (a flat signal stays readable)
  // bands: [upper label, lower label, fill] pairs of series filled between (uPlot's bands)
  constructor(el, series, { height = 150, range = null, span = 1, bands = [] } = {}) {
    this.el = el;
    this.h = new History(series.length + 1);
    this.height = height;
    const opts = {
      width: Math.max(el.clientWidth, 200), height,
      legend: { show: true, live: true },
      cursor: { drag: { x: false, y: false } },
      scales: { x: { time: false },
                // Auto: every shown series fits, the foretold part ahead of "now" too
                // (uPlot's own min/max left it out); `range` or ±span is the least shown.
                y: { range: (u) => {
                  if (view.lockY && this.locked) return this.locked;
                  const [lo, hi] = extent(u);
                  const [least, most] = range ?? [-span, span];
                  const r = [Math.min(lo, least), Math.max(hi, most)];
                  this.shownY = r;
                  return r;
                } } },
      axes: [{ size: 28 }, { size: 48 }],
      bands: bands.map(([hi, lo, fill]) => ({
        series: [series.findIndex((x) => x.label === hi) + 1, series.findIndex((x) => x.label === lo) + 1], fill })),
      series: [{ label: "t [s]", value: (u, v) => (v == null ? "–" : v.toFixed(2)) },
               ...series.map((s) => ({ label: s.label, stroke: s.color, width: 1.5, points: { show: false },
                                       dash: s.dash, value: (u, v) => (v == null ? "–" : v.toPrecision(3)) }))],
    };
    this.chart = new uPlot(opts, [[], ...series.map(() => [])], el);
    this.dirty = false;
    // (its figure: with the view off the plots share the column's height, #35)
    new ResizeObserver(() => this.fit()).observe(el.closest("figure") || el);
    el.addEventListener("click", () => setFrozen(!freeze.on));
    el.title = "click: freeze / follow (the values under the cursor are in the legend)";
  }

  // A series the model does not have (u3, det J_e on a 2-link arm): off the chart and
  // its legend, so the auto-range and the reader see only what exists.
  showSeries(label, on) {
    const i = this.chart.series.findIndex((s) => s.label === label);
    if (i <= 0) return;
    if (this.chart.series[i].show !== on) this.chart.setSeries(i, { show: on });
    const row = this.chart.root.querySelectorAll(".u-legend .u-series")[i];
    if (row) row.style.display = on ? "" : "none";
  }

  // The y scale locked at the range shown now (view.lockY), or free again.
  lock(on) { this.locked = on ? this.shownY : null; this.dirty = true; }

  // Its width, and its height: its own where the plots take their room (the view on);
  // what its figure leaves beside its caption and legend where they fill the column.
  fit() {
    const w = Math.floor(this.el.clientWidth);
    const fig = this.el.closest("figure");
    let h = this.height;
    if (fig && fig.closest(".plots.fill")) {
      const cap = fig.querySelector("figcaption"), legend = this.chart.root.querySelector(".u-legend");
      h = Math.max(this.height, Math.floor(fig.clientHeight - (cap ? cap.offsetHeight : 0) - (legend ? legend.offsetHeight : 0) - 12));
    }
    if (w > 0 && (w !== this.chart.width || h !== this.chart.height)) this.chart.setSize({ width: w, height: h });
  }

  push(t, values) {
    this.h.push(t, values);
    this.dirty = true;
  }

  // Points ahead of the newest sample ([t, value], SPEC §12: what the phantom foretells
  // for moments not yet confirmed), drawn in series `label` alone, from the newest
  // sample of series `from` on; [] for none.
  // Several series may have points ahead (a prediction and its band): each its own; a
  // `from` of null starts it at its first point ahead (a band has no value "now").
  setAhead(label, points, from = 0) {
    this.aheads = this.aheads || {};
    this.aheads[label] = { i: this.chart.series.findIndex((s) => s.label === label), points, from };
    this.dirty = true;
  }

  redraw() {
    if (!this.dirty || freeze.on) return;
    this.dirty = false;
    const start = this.h.window();
    const data = this.h.data.map((a) => Array.from(a.subarray(start, this.h.n)));
    const last = data[0].length - 1;
    const ahead = Object.values(this.aheads || {}).filter((a) => a.i > 0 && a.points.length);
    if (ahead.length && last >= 0) {
      const rows = new Map(); // t → the value of each series ahead there
      for (const a of ahead) {
        if (a.from !== null) data[a.i][last] = data[a.from + 1][last]; // (one line from "now" on)
        for (const [t, v] of a.points) {
          if (t <= data[0][last]) continue;
          if (!rows.has(t)) rows.set(t, {});
          rows.get(t)[a.i] = v;
        }
      }
      for (const t of [...rows.keys()].sort((x, y) => x - y)) {
        const r = rows.get(t);
        data.forEach((col, j) => col.push(j === 0 ? t : (r[j] ?? null)));
      }
    }
    this.chart.setData(data);
  }

  get points() { return this.h.n; }
}

// One lane per flag over the last 10 s, and markers where the operator let go,
// where the sign was taken again, and where an e-stop began.
export const LANES = [
  ["deadman", "#2563eb"], ["σ = −1", "#7c3aed"], ["latch", "#0891b2"], ["mismatch", "#dc2626"],
  ["stall", "#ea580c"], ["limit", "#b45309"], ["vs", "#16a34a"], ["e-stop", "#991b1b"],
];
const MARKERS = { release: "#2563eb", retake: "#7c3aed", estop: "#991b1b", mark: "#0f766e" };

export class StateStrip {
  constructor(canvas) {
    this.canvas = canvas;
    this.h = new History(LANES.length + 1);
    this.marks = []; // [t, kind]
    this.prev = null;
    this.dirty = false;
    new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
    canvas.addEventListener("click", () => setFrozen(!freeze.on));
  }

  // the flags of the arm the operator drives (upper) and the shared ones
  push(s) {
    const f = [s.deadman, s.sigma_u < 0 ? 1 : 0, s.latch_u, s.mismatch_u,
               s.stall_u || s.stall_l, s.limit_flags ? 1 : 0, s.vs_u || s.vs_l, s.estop];
    const p = this.prev;
    if (p && s.t < p.t) { this.marks = []; this.prev = null; }
    if (this.prev) {
      if (p.deadman && !s.deadman) this.marks.push([s.t, "release"]);
      if (p.sigma_u !== s.sigma_u) this.marks.push([s.t, "retake"]);
      if (!p.estop && s.estop) this.marks.push([s.t, "estop"]);
    }
    this.prev = { t: s.t, deadman: s.deadman, sigma_u: s.sigma_u, estop: s.estop };
    this.h.push(s.t, f);
    this.dirty = true;
  }

  redraw() {
    if (!this.dirty || freeze.on) return;
    this.dirty = false;
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const W = c.clientWidth, H = c.clientHeight;
    if (c.width !== Math.round(W * dpr) || c.height !== Math.round(H * dpr)) {
      c.width = Math.round(W * dpr); c.height = Math.round(H * dpr);
    }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, W, H);
    const left = 70, lane = (H - 14) / LANES.length;
    const n = this.h.n;
    if (n === 0) return;
    const t = this.h.data[0], tEnd = t[n - 1], t0 = tEnd - SHOWN_S;
    const x = (tt) => left + ((tt - t0) / SHOWN_S) * (W - left - 4);
    g.font = "11px system-ui, sans-serif";
    g.textBaseline = "middle";
    LANES.forEach(([name, colour], i) => {
      const y = 2 + i * lane;
      g.fillStyle = "#374151";
      g.fillText(name, 4, y + lane / 2);
      g.fillStyle = "#f3f4f6";
      g.fillRect(left, y + 1, W - left - 4, lane - 2);
      g.fillStyle = colour;
      const v = this.h.data[i + 1];
      let runStart = -1;
      for (let k = this.h.window(); k <= n; k++) {
        const on = k < n && v[k] > 0.5;
        if (on && runStart < 0) runStart = k;
        if (!on && runStart >= 0) {
          const xa = x(t[runStart]), xb = x(t[Math.min(k, n - 1)]);
          g.fillRect(xa, y + 2, Math.max(xb - xa, 1.5), lane - 4);
          runStart = -1;
        }
      }
    });
    this.marks = this.marks.filter(([tm]) => tm >= t0);
    for (const [tm, kind] of this.marks) {
      g.strokeStyle = MARKERS[kind];
      g.lineWidth = 1.5;
      g.beginPath(); g.moveTo(x(tm), 0); g.lineTo(x(tm), H - 12); g.stroke();
    }
    g.fillStyle = "#374151";
    g.fillText(`${(-SHOWN_S).toFixed(0)} s`, left, H - 6);
    g.fillText("now", W - 26, H - 6);
  }

  mark(t) { this.marks.push([t, "mark"]); this.dirty = true; } // an operator's mark

  marksOf(kind) { return this.marks.filter((m) => m[1] === kind).length; }
}
