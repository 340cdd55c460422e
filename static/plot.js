// A small time-series plot on a canvas: the last `seconds` of simulation time, always.
// The x-range follows the newest sample (any simulation time, after a reset, after a
// reconnect), the y-range the data (never narrower than `minSpan`), tick labels have as many
// decimals as their step needs and never read "-0", the legend shows each series' newest
// value, and gain changes are drawn as dashed vertical lines.
// What was drawn last is kept in `plot.drawn` (data coordinates), for tests and for the curious.
"use strict";

function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const norm = raw / mag;
  return (norm < 1.5 ? 1 : norm < 3.5 ? 2 : norm < 7.5 ? 5 : 10) * mag;
}

function tickLabel(v, step) {
  const decimals = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  const clean = Math.abs(v) < step * 1e-6 ? 0 : v;
  return clean.toFixed(decimals);
}

class TimePlot {
  constructor(canvas, legend, series, { seconds = 5, minSpan = 0.02, unit = "m" } = {}) {
    this.canvas = canvas;
    this.legend = legend;
    this.series = series; // [{key, label, color, dash}]
    this.seconds = seconds;
    this.minSpan = minSpan;
    this.unit = unit;
    this.drawn = null;
    legend.innerHTML = series.map((s) =>
      `<span class="item"><i style="background:${s.color}"></i>${s.label} <b data-key="${s.key}">–</b></span>`).join("") +
      `<span class="item"><i class="mark"></i>gain change</span>`;
  }

  draw(buffer) {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = Math.max(200, c.clientWidth), h = Math.max(120, c.clientHeight);
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const t = buffer.t;
    if (t.length < 2) { this.drawn = null; return; }
    const xmax = t[t.length - 1], xmin = xmax - this.seconds;
    let first = 0;
    while (first < t.length - 1 && t[first] < xmin) first++;
    let lo = Infinity, hi = -Infinity;
    for (const s of this.series) {
      const v = buffer.values[s.key];
      for (let i = first; i < t.length; i++) if (v[i] !== null && Number.isFinite(v[i])) { lo = Math.min(lo, v[i]); hi = Math.max(hi, v[i]); }
    }
    if (!Number.isFinite(lo)) { lo = -this.minSpan / 2; hi = this.minSpan / 2; }
    if (hi - lo < this.minSpan) { const mid = (hi + lo) / 2; lo = mid - this.minSpan / 2; hi = mid + this.minSpan / 2; }
    const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
    const L = 52, R = 8, T = 8, B = 22;
    const X = (x) => L + ((x - xmin) / (xmax - xmin)) * (w - L - R);
    const Y = (y) => T + (1 - (y - lo) / (hi - lo)) * (h - T - B);
    g.font = "11px system-ui, sans-serif";
    g.fillStyle = "#6b7280";
    g.strokeStyle = "#eef0f3";
    g.lineWidth = 1;
    const ystep = niceStep(hi - lo, 4);
    for (let y = Math.ceil(lo / ystep) * ystep; y <= hi; y += ystep) {
      g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(w - R, Y(y)); g.stroke();
      g.textAlign = "right"; g.textBaseline = "middle";
      g.fillText(tickLabel(y, ystep), L - 4, Y(y));
    }
    const xstep = niceStep(this.seconds, 5);
    for (let x = Math.ceil(xmin / xstep) * xstep; x <= xmax; x += xstep) {
      g.beginPath(); g.moveTo(X(x), T); g.lineTo(X(x), h - B); g.stroke();
      g.textAlign = "center"; g.textBaseline = "top";
      g.fillText(tickLabel(x, xstep), X(x), h - B + 4);
    }
    g.textAlign = "left"; g.textBaseline = "top";
    g.fillText(this.unit, 4, T);
    g.textAlign = "right"; g.textBaseline = "bottom";
    g.fillText("t [s]", w - R, h - B - 2);
    // gain changes
    g.save();
    g.setLineDash([3, 3]); g.strokeStyle = "#9ca3af";
    for (const m of buffer.marks) if (m >= xmin && m <= xmax) { g.beginPath(); g.moveTo(X(m), T); g.lineTo(X(m), h - B); g.stroke(); }
    g.restore();
    const drawn = { xmin, xmax, ymin: lo, ymax: hi, series: {}, marks: buffer.marks.filter((m) => m >= xmin && m <= xmax) };
    for (const s of this.series) {
      const v = buffer.values[s.key];
      const pts = [];
      g.save();
      g.strokeStyle = s.color; g.lineWidth = s.width || 1.5;
      if (s.dash) g.setLineDash(s.dash);
      g.beginPath();
      let pen = false;
      for (let i = first; i < t.length; i++) {
        if (v[i] === null || !Number.isFinite(v[i])) { pen = false; continue; }
        pts.push([t[i], v[i]]);
        if (pen) g.lineTo(X(t[i]), Y(v[i])); else { g.moveTo(X(t[i]), Y(v[i])); pen = true; }
      }
      g.stroke();
      g.restore();
      drawn.series[s.key] = pts;
      const last = pts.length ? pts[pts.length - 1][1] : null;
      const cell = this.legend.querySelector(`b[data-key="${s.key}"]`);
      if (cell) cell.textContent = last === null ? "–" : (Math.abs(last) < 5e-5 ? 0 : last).toFixed(4);
    }
    this.drawn = drawn;
  }
}

// The samples behind the plots: appended from the telemetry stream, cleared when time goes
// backwards (a reset or a new simulation), trimmed to a little more than the plot shows.
class SampleBuffer {
  constructor(keys, keepSeconds = 6) {
    this.keys = keys;
    this.keep = keepSeconds;
    this.clear();
  }

  clear() {
    this.t = [];
    this.values = Object.fromEntries(this.keys.map((k) => [k, []]));
    this.marks = [];
    this.version = null;
  }

  push(time, sample, gainsVersion) {
    const n = this.t.length;
    if (n && time < this.t[n - 1]) this.clear();
    else if (n && time === this.t[n - 1]) return;
    if (this.version !== null && gainsVersion !== this.version) this.marks.push(time);
    this.version = gainsVersion;
    this.t.push(time);
    for (const k of this.keys) this.values[k].push(sample[k] === undefined ? null : sample[k]);
    let cut = 0;
    while (cut < this.t.length && this.t[cut] < time - this.keep) cut++;
    if (cut > 50) {
      this.t.splice(0, cut);
      for (const k of this.keys) this.values[k].splice(0, cut);
      this.marks = this.marks.filter((m) => m >= time - this.keep);
    }
  }
}
