// The light 2D top view (canvas, no WebGL): what the 3D view shows, seen from above.
// The beam is bent by the magnified deflection over its ghost. Each arm has its own
// colour, tinted red near a singularity. The commanded tip velocity is drawn in dark
// blue and the actual one in orange, with a short trail of the tips and a training
// attempt's targets. Drawn at most every MIN_MS, from the latest telemetry: the pad
// loop comes first.
const BEAM = 0.4;
const COLOUR = { u: [37, 99, 235], l: [22, 163, 74] };
const NEAR = [220, 38, 38];
const ALGORITHMIC = "rgb(124,58,237)";
const MIN_MS = 33; // ≤ 30 frames/s
const TRAIL = 150;
const BAND_TRAIL = 30; // the band's tube: the phantom tips' last second (30 frames)

function chain(q, lengths) {
  // joint positions from the shoulder, angles cumulative (SPEC §2.1)
  const pts = [[0, 0]];
  let a = 0;
  for (const qi of q) {
    a += qi;
    const [x, y] = pts[pts.length - 1];
    const l = lengths[pts.length - 1];
    pts.push([x + l * Math.cos(a), y + l * Math.sin(a)]);
  }
  return pts;
}

function tipVelocity(pts, dq) {
  // v = Σ_i q̇_i ẑ × (p_tip − p_i): joint i turns everything beyond it about itself
  const [tx, ty] = pts[pts.length - 1];
  let vx = 0, vy = 0;
  for (let i = 0; i < dq.length; i++) {
    vx += -dq[i] * (ty - pts[i][1]);
    vy += dq[i] * (tx - pts[i][0]);
  }
  return [vx, vy];
}

export class TopView {
  constructor(canvas) {
    this.cv = canvas;
    this.last = 0;
    this.trail = { u: [], l: [] };
    this.frames = 0;
    this.magnification = 20;
    this.targets = null; // {targets, now: [i], reached}
    this.plan = null; // a plan's tip path while previewed or run (plan.js)
    // each arm's link lengths, m: the model file's, from the server's hello
    this.lengths = { u: [0.1, 0.1, 0.1], l: [0.1, 0.1] };
  }

  draw(s, linksU, now, phantom = null) {
    if (!s || now - this.last < MIN_MS) return false;
    this.last = now;
    this.frames++;
    const cv = this.cv;
    const w = cv.clientWidth, h = cv.clientHeight;
    if (!w || !h) return false;
    const dpr = window.devicePixelRatio || 1;
    if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
      cv.width = Math.round(w * dpr); cv.height = Math.round(h * dpr);
    }
    const g = cv.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    // the arms reach 0.3 m, the beam 0.4 m behind: the world's x in [−0.36, 0.36] and
    // y in [−0.42, 0.34], centred
    const k = Math.min(w / 0.72, h / 0.8);
    const ox = w / 2, oy = (h - 0.76 * k) / 2 + 0.34 * k;
    const P = (x, y) => [ox + x * k, oy - y * k];
    const xb = (s.x_b || 0) * this.magnification;
    const base = (x, y) => P(x + xb, y);
    // beam: ghost, then bent (a cantilever's shape from its root to the tip's deflection)
    g.lineCap = "round";
    g.strokeStyle = "rgba(150,150,150,.45)"; g.lineWidth = 5;
    g.beginPath(); g.moveTo(...P(0, -BEAM)); g.lineTo(...P(0, 0)); g.stroke();
    g.strokeStyle = "rgb(161,98,7)"; g.lineWidth = 4; g.beginPath();
    for (let i = 0; i <= 20; i++) {
      const u = i / 20;
      const pt = P(xb * (3 * u * u - u * u * u) / 2, -BEAM + BEAM * u);
      i ? g.lineTo(...pt) : g.moveTo(...pt);
    }
    g.stroke();
    g.fillStyle = "rgb(71,85,105)";
    const [bx, by] = P(xb, 0);
    g.fillRect(bx - 0.02 * k, by - 0.02 * k, 0.04 * k, 0.04 * k);
    // reach circles
    g.strokeStyle = "rgb(203,213,225)"; g.lineWidth = 1;
    const reach = (arm, n) => this.lengths[arm].slice(0, n).reduce((a, b) => a + b, 0);
    for (const r of new Set([reach("l", 2), reach("u", linksU === 3 ? 3 : 2)])) {
      g.beginPath(); g.arc(bx, by, r * k, 0, 2 * Math.PI); g.stroke();
    }
    this.drawTargets(g, base, k);
    if (this.plan) this.drawPlan(g, base);
    if (phantom) this.drawPhantom(g, P, k, phantom, linksU);
    for (const arm of ["l", "u"]) { // the upper arm's layer is above
      const n = arm === "u" && linksU === 3 ? 3 : 2;
      const q = [], dq = [];
      for (let i = 1; i <= n; i++) { q.push(s[`q_${arm}${i}`] || 0); dq.push(s[`dq_${arm}${i}`] || 0); }
      const pts = chain(q, this.lengths[arm]);
      const tip = pts[pts.length - 1];
      const trail = this.trail[arm];
      if (this.frames % 3 === 0) { trail.push(tip); if (trail.length > TRAIL) trail.shift(); }
      if (trail.length > 1) {
        g.strokeStyle = "rgba(150,150,150,.8)"; g.lineWidth = 1; g.beginPath();
        trail.forEach((p, i) => (i ? g.lineTo(...base(...p)) : g.moveTo(...base(...p))));
        g.stroke();
      }
      // (the lower arm drawn wider, beneath: where the two overlap, at home, both show)
      g.strokeStyle = this.colour(arm, s, n); g.lineWidth = armWidth(arm, k);
      g.beginPath(); pts.forEach((p, i) => (i ? g.lineTo(...base(...p)) : g.moveTo(...base(...p)))); g.stroke();
      g.fillStyle = "#111827";
      for (const p of pts.slice(1, -1)) { const [x, y] = base(...p); g.beginPath(); g.arc(x, y, 3, 0, 2 * Math.PI); g.fill(); }
      const v = tipVelocity(pts, dq);
      this.arrow(g, base, tip, [s[`cmd_${arm}_x`] || 0, s[`cmd_${arm}_y`] || 0], "rgb(40,90,230)");
      this.arrow(g, base, tip, v, "rgb(240,140,20)");
    }
    g.fillStyle = "#111827"; g.font = "12px system-ui";
    // (the value itself is the view row's one readout: two of them, drawn at other
    // moments, disagreed on screen, #35)
    g.fillText(`the base's deflection drawn ×${this.magnification}`, 8, 16);
    this.legend(g, w, !!phantom);
    return true;
  }

  // What each colour is, top right (#35: the view had no legend).
  legend(g, w, phantom) {
    const rows = [[`rgb(${COLOUR.u.join(",")})`, "upper arm (red near a singularity)"],
                  [`rgb(${COLOUR.l.join(",")})`, "lower arm"], ["rgb(161,98,7)", "beam, bent (grey: straight)"],
                  ["rgb(40,90,230)", "→ tip velocity commanded", 2], ["rgb(240,140,20)", "→ tip velocity actual", 2]];
    if (phantom) rows.push(["rgba(71,85,105,.5)", "phantom (translucent) and its band"]);
    g.font = "11px system-ui";
    const tw = Math.max(...rows.map(([, t]) => g.measureText(t).width));
    const x = w - tw - 26;
    g.fillStyle = "rgba(255,255,255,.85)"; g.fillRect(x - 6, 4, tw + 30, rows.length * 15 + 6);
    rows.forEach(([c, t, thin], i) => {
      const y = 16 + i * 15, hh = thin || 6; // (an arrow's swatch a thin line, an arm's a bar)
      g.fillStyle = c; g.fillRect(x, y - 4 - hh / 2, 14, hh);
      g.fillStyle = "#111827"; g.fillText(t, x + 18, y);
    });
  }

  drawPlan(g, base) {
    // the planned tip path (rows [t, ee_u_x, ee_u_y, x_b, band mm]), in the base's
    // frame; the stretches where the phantom's band is wide (planWide: [from, until] s,
    // the server's "uncertain" events), marked (SPEC §12)
    g.save();
    g.strokeStyle = "rgb(124,58,237)"; g.lineWidth = 2; g.setLineDash([2, 3]);
    g.beginPath();
    this.plan.forEach((r, i) => (i ? g.lineTo(...base(r[1], r[2])) : g.moveTo(...base(r[1], r[2]))));
    g.stroke();
    g.setLineDash([]); g.strokeStyle = "rgba(234,88,12,.55)"; g.lineWidth = 8; g.lineCap = "round";
    for (let i = 1; i < this.plan.length; i++) {
      const r = this.plan[i], q = this.plan[i - 1];
      if (!(this.planWide || []).some(([a, b]) => r[0] >= a && q[0] <= b)) continue;
      g.beginPath(); g.moveTo(...base(q[1], q[2])); g.lineTo(...base(r[1], r[2])); g.stroke();
      this.wideMarks = (this.wideMarks || 0) + 1;
    }
    g.restore();
    this.planFrames = (this.planFrames || 0) + 1;
  }

  drawPhantom(g, P, k, p, linksU) {
    // the robot when the current input lands onboard (SPEC §12), translucent and
    // dashed under the confirmed one, its base at its own predicted deflection, its tips
    // in their band
    const xb = (p.x_b || 0) * this.magnification;
    const base = (x, y) => P(x + xb, y);
    g.save();
    g.globalAlpha = 0.4;
    g.setLineDash([6, 4]);
    const [bx, by] = P(xb, 0);
    g.strokeStyle = "rgb(71,85,105)"; g.lineWidth = 1.5;
    g.strokeRect(bx - 0.02 * k, by - 0.02 * k, 0.04 * k, 0.04 * k);
    const tips = {};
    for (const arm of ["l", "u"]) {
      const n = arm === "u" && linksU === 3 ? 3 : 2;
      const q = [];
      for (let i = 1; i <= n; i++) q.push(p[`q_${arm}${i}`] || 0);
      const pts = chain(q, this.lengths[arm]);
      tips[arm] = base(...pts[pts.length - 1]);
      g.strokeStyle = `rgb(${COLOUR[arm].join(",")})`; g.lineWidth = armWidth(arm, k);
      g.beginPath(); pts.forEach((pt, i) => (i ? g.lineTo(...base(...pt)) : g.moveTo(...base(...pt)))); g.stroke();
    }
    g.restore();
    this.drawBand(g, k, tips, p.band);
    this.phantomFrames = (this.phantomFrames || 0) + 1;
  }

  // The phantom's band (SPEC §12): a translucent tube along the phantom tips' recent
  // path, as wide as the band, magnified as the deflection is (a millimetre at arm
  // scale is under a pixel), and its width written out.
  drawBand(g, k, tips, band) {
    const r = band && band.tip_mm != null ? band.tip_mm : null;
    const tube = this.tube || (this.tube = { u: [], l: [] });
    if (r === null) { tube.u.length = tube.l.length = 0; return; }
    const px = Math.max(2, r * 1e-3 * this.magnification * k);
    g.save();
    g.lineCap = g.lineJoin = "round";
    g.strokeStyle = "rgba(100,116,139,.22)"; g.fillStyle = "rgba(100,116,139,.22)";
    for (const arm of ["u", "l"]) {
      const path = tube[arm];
      path.push([...tips[arm], px]);
      if (path.length > BAND_TRAIL) path.shift();
      for (let i = 1; i < path.length; i++) {
        g.lineWidth = 2 * path[i][2];
        g.beginPath(); g.moveTo(path[i - 1][0], path[i - 1][1]); g.lineTo(path[i][0], path[i][1]); g.stroke();
      }
      g.beginPath(); g.arc(tips[arm][0], tips[arm][1], px, 0, 2 * Math.PI); g.fill();
    }
    g.restore();
    g.fillStyle = "#475569"; g.font = "12px system-ui";
    g.fillText(`phantom band ±${r.toFixed(2)} mm (drawn ×${this.magnification})`, 8, 32);
    this.bandFrames = (this.bandFrames || 0) + 1;
  }

  arrow(g, base, tip, v, colour) {
    const s = 1.0; // m per m/s, as the 3D view
    const [x0, y0] = base(...tip), [x1, y1] = base(tip[0] + v[0] * s, tip[1] + v[1] * s);
    if (Math.hypot(x1 - x0, y1 - y0) < 2) return;
    g.strokeStyle = colour; g.lineWidth = 2;
    g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
    const a = Math.atan2(y1 - y0, x1 - x0);
    g.beginPath(); g.moveTo(x1, y1);
    g.lineTo(x1 - 7 * Math.cos(a - 0.4), y1 - 7 * Math.sin(a - 0.4));
    g.lineTo(x1 - 7 * Math.cos(a + 0.4), y1 - 7 * Math.sin(a + 0.4)); g.closePath();
    g.fillStyle = colour; g.fill();
  }

  colour(arm, s, links) {
    // as the 3D view: an idle lower arm keeps its colour; purple at an algorithmic one
    const idle = arm === "l" && !s.cmd_l_x && !s.cmd_l_y && !s.dq_cmd_l1 && !s.dq_cmd_l2;
    if (!idle && links === 3 && s.sing_u === 2) return ALGORITHMIC;
    const near = idle ? 0 : 1 - Math.sqrt(Math.min(Math.abs(s[`det_j_${arm}`] || 0) / (this.lengths[arm][0] * this.lengths[arm][1]), 1));
    const c = COLOUR[arm].map((v, i) => Math.round(v + near * (NEAR[i] - v)));
    return `rgb(${c.join(",")})`;
  }

  drawTargets(g, base, k) {
    const t = this.targets;
    if (!t) return;
    t.targets.forEach((tg, i) => {
      const now = t.now.includes(i);
      g.strokeStyle = now ? "rgb(234,88,12)" : i < t.reached ? "rgb(22,163,74)" : "rgb(148,163,184)";
      g.lineWidth = now ? 3 : 1.5;
      const [x, y] = base(tg.x, tg.y);
      g.beginPath(); g.arc(x, y, tg.r * k, 0, 2 * Math.PI); g.stroke();
      g.fillStyle = g.strokeStyle; g.font = "11px system-ui";
      g.fillText(`${i + 1}${tg.arm === "l" ? "ₗ" : ""}`, x + tg.r * k + 2, y - 2);
    });
  }
}

const armWidth = (arm, k) => (arm === "l" ? 2.2 : 1) * Math.max(4, 0.018 * k);

// Is WebGL drawn in software here (no GPU: SwiftShader, llvmpipe)? Then the 2D view
// is the default: a software 3D view costs the pad loop its frames.
export function softwareWebGL() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const r = String(info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
    return /swiftshader|llvmpipe|software|softpipe/i.test(r);
  } catch { return true; }
}
