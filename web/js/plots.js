// Live plots with a fixed history (uPlot, served locally).  Data arrive with every
// telemetry message; the charts redraw at most 30 times a second.

const HISTORY_S = 12;

export class LivePlot {
  // span: the smallest symmetric y range shown (a flat signal stays readable)
  constructor(el, series, { width = 400, height = 150, range = null, span = 1 } = {}) {
    this.n = 0;
    this.cap = 60 * HISTORY_S;
    this.data = [new Float64Array(this.cap), ...series.map(() => new Float64Array(this.cap))];
    const opts = {
      width, height, legend: { show: true, live: false },
      scales: { x: { time: false },
                y: { range: range ?? ((u, lo, hi) => [Math.min(lo, -span), Math.max(hi, span)]) } },
      axes: [{ size: 28 }, { size: 44 }],
      series: [{ label: "t [s]" }, ...series.map((s) => ({ label: s.label, stroke: s.color, width: 1.3, points: { show: false } }))],
    };
    this.chart = new uPlot(opts, [[], ...series.map(() => [])], el);
    this.dirty = false;
  }

  push(t, values) {
    if (this.n === this.cap) {
      for (const a of this.data) a.copyWithin(0, 1);
      this.n--;
    }
    this.data[0][this.n] = t;
    values.forEach((v, i) => { this.data[i + 1][this.n] = v ?? NaN; });
    this.n++;
    this.dirty = true;
  }

  redraw() {
    if (!this.dirty) return;
    this.dirty = false;
    const t = this.data[0];
    const tEnd = t[this.n - 1];
    let start = 0;
    while (start < this.n && t[start] < tEnd - 10.0) start++;
    this.chart.setData(this.data.map((a) => Array.from(a.subarray(start, this.n))));
  }

  get points() { return this.n; }
}
