// headway run viewer. Reads the data embedded in this page (script elements hw-meta and
// hw-run-N), decodes it and draws the network on canvases. Loads nothing from anywhere else.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const META = JSON.parse($("hw-meta").textContent);
  const RUN_COLOURS = ["#1f5fa8", "#d9661f"];
  const NBINS = 64; // colours per colour map; bin NBINS = no value (NaN)
  const NAN_COLOUR = "#b9bec4";
  const CMAPS = {
    traffic: ["#1a9850", "#91cf60", "#fee08b", "#fc8d59", "#d73027", "#a50026"],
    blues: ["#cfe1f2", "#93c4df", "#4a98c9", "#1764ab", "#08306b"],
    purples: ["#dcdaeb", "#b1aed3", "#807dba", "#5e3c99", "#3f007d"],
  };
  CMAPS.traffic_r = CMAPS.traffic.slice().reverse();

  const api = {
    meta: META, runs: [], maps: [], tick: 0, times: [], mode: 0, playing: false,
    focus: null, pinned: false, stats: { draws: 0, drawMs: 0, maxDrawMs: 0 }, ready: null,
  };
  window.headwayViewer = api;

  function showError(message) {
    const e = $("hw-error");
    e.textContent = "error: " + message;
    e.hidden = false;
    console.error("headway viewer: " + message);
  }

  // ------------------------------------------------------------------ decoding
  function fromBase64(text) {
    if (typeof Uint8Array.fromBase64 === "function") return Uint8Array.fromBase64(text);
    const bin = atob(text);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }

  async function gunzip(bytes) {
    if (typeof DecompressionStream !== "function") {
      throw new Error("this browser has no DecompressionStream; open the page in a current browser");
    }
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new Response(stream).arrayBuffer();
  }

  function float32s(b64) {
    const bytes = fromBase64(b64);
    return new Float32Array(bytes.buffer, bytes.byteOffset, bytes.byteLength / 4);
  }

  const C = META.cells.link.length;
  const Q = META.stored.length;
  const ROWS = META.rows;
  const ROW_INDEX = Object.fromEntries(ROWS.map((r, i) => [r.key, i]));
  // Per row and cell: display value = stored value * rowMul[row][cell].
  const rowMul = ROWS.map((r) => {
    const m = new Float64Array(C);
    const per = r.per_cell ? META.cells[r.per_cell] : null;
    for (let c = 0; c < C; c++) m[c] = r.factor * (per ? per[c] : 1);
    return m;
  });

  async function loadRun(rm, index) {
    const F = rm.frames;
    const bytes = fromBase64($(rm.blob).textContent);
    const buf = await gunzip(bytes);
    const codes = rm.bits === 8 ? new Uint8Array(buf) : new Uint16Array(buf);
    if (codes.length !== Q * C * F) throw new Error(`run ${rm.label}: data has ${codes.length} values, expected ${Q * C * F}`);
    const mask = rm.bits === 8 ? 0xff : 0xffff;
    for (let s = 0; s < Q * C; s++) { // undo the delta coding: running sums per series
      let acc = 0;
      const o = s * F;
      for (let t = 0; t < F; t++) { acc = (acc + codes[o + t]) & mask; codes[o + t] = acc; }
    }
    const lo = float32s(rm.lo), hi = float32s(rm.hi);
    const top = mask - 1;
    const stepv = new Float64Array(Q * C);
    for (let s = 0; s < Q * C; s++) stepv[s] = (hi[s] - lo[s]) / top;
    const run = {
      index, meta: rm, label: rm.label, F, codes, lo, stepv, nanCode: mask, frame: 0,
      times: rm.time_s,
      // Stored quantity q of cell c at frame f [SI], NaN where the file has none.
      value(q, c, f) {
        const s = q * C + c;
        const code = codes[s * F + f];
        return code === mask ? NaN : lo[s] + code * stepv[s];
      },
      row(ri, c, f) { return this.value(ROWS[ri].stored, c, f) * rowMul[ri][c]; },
      frameAt(timeS) { // last frame at or before timeS
        const t = this.times;
        let a = 0, b = t.length - 1;
        if (timeS <= t[0]) return 0;
        while (a < b) { const m = (a + b + 1) >> 1; if (t[m] <= timeS + 1e-9) a = m; else b = m - 1; }
        return a;
      },
      netAt(key, timeS) { // network total at timeS (last row at or before it)
        const n = rm.network, t = n.time_s;
        let a = 0, b = t.length - 1;
        if (timeS < t[0]) return NaN;
        while (a < b) { const m = (a + b + 1) >> 1; if (t[m] <= timeS + 1e-9) a = m; else b = m - 1; }
        return n[key][a];
      },
    };
    return run;
  }

  // ------------------------------------------------------------------ formatting
  function fmt(v) {
    if (v === null || Number.isNaN(v)) return "–";
    const a = Math.abs(v);
    if (a === 0) return "0";
    if (a >= 1000) return v.toFixed(0);
    const d = Math.min(6, Math.max(0, 3 - Math.floor(Math.log10(a))));
    return v.toFixed(d);
  }
  // Short form for axes, legends and lane counts: no trailing zeros.
  function fmtShort(v) {
    const t = fmt(v);
    return t.includes(".") ? t.replace(/0+$/, "").replace(/\.$/, "") : t;
  }
  function fmtTime(s) {
    const neg = s < 0 ? "-" : "";
    s = Math.abs(s);
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s - 3600 * h - 60 * m;
    const ss = Number.isInteger(sec) ? String(sec).padStart(2, "0") : sec.toFixed(1).padStart(4, "0");
    return `${neg}${h}:${String(m).padStart(2, "0")}:${ss}`;
  }
  function esc(text) {
    return String(text).replace(/[&<>"]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[ch]);
  }

  // ------------------------------------------------------------------ colours
  function hexRgb(h) { return [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16)); }
  function lerpStops(stops, t) {
    const x = Math.min(1, Math.max(0, t)) * (stops.length - 1);
    const i = Math.min(stops.length - 2, Math.floor(x));
    const a = hexRgb(stops[i]), b = hexRgb(stops[i + 1]), f = x - i;
    return a.map((v, k) => Math.round(v + f * (b[k] - v)));
  }
  const PALETTES = {};
  for (const [name, stops] of Object.entries(CMAPS)) {
    PALETTES[name] = [];
    for (let b = 0; b < NBINS; b++) PALETTES[name].push(lerpStops(stops, (b + 0.5) / NBINS));
  }
  const css = (rgb) => `rgb(${rgb[0]},${rgb[1]},${rgb[2]})`;
  const PALETTE_CSS = Object.fromEntries(Object.entries(PALETTES).map(([k, p]) => [k, p.map(css)]));

  function binOf(mode, v) {
    if (Number.isNaN(v)) return NBINS;
    const [lo, hi] = mode.range;
    const b = Math.floor(((v - lo) / (hi - lo || 1)) * NBINS);
    return b < 0 ? 0 : b >= NBINS ? NBINS - 1 : b;
  }
  // The colour [r, g, b] a link with value v gets under colour mode m (for tests and legend).
  api.colourOf = function (m, v) {
    const mode = META.modes[m];
    const b = binOf(mode, v);
    return b === NBINS ? hexRgb(NAN_COLOUR) : PALETTES[mode.cmap][b];
  };

  // ------------------------------------------------------------------ geometry and view
  const nodes = META.nodes, links = META.links;
  const L = links.id.length;
  const world = (() => {
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    for (let i = 0; i < nodes.x_m.length; i++) {
      x0 = Math.min(x0, nodes.x_m[i]); x1 = Math.max(x1, nodes.x_m[i]);
      y0 = Math.min(y0, nodes.y_m[i]); y1 = Math.max(y1, nodes.y_m[i]);
    }
    return { x0, x1, y0, y1 };
  })();
  const maxLanes = links.lanes.reduce((a, b) => Math.max(a, b), 0) || 1;
  // Rank of each link among parallel links (same from and to), so that they sit side by side.
  const parallelRank = (() => {
    const seen = new Map(), rank = new Int32Array(L);
    for (let l = 0; l < L; l++) {
      const key = links.from[l] + ">" + links.to[l];
      rank[l] = seen.get(key) || 0;
      seen.set(key, rank[l] + 1);
    }
    return rank;
  })();
  const linkFirstCell = new Int32Array(L + 1);
  for (let l = 0; l < L; l++) linkFirstCell[l + 1] = linkFirstCell[l] + links.cells[l];
  api.view = { zoom: 1, cx: (world.x0 + world.x1) / 2, cy: (world.y0 + world.y1) / 2 };

  class MapView {
    constructor(run, container) {
      this.run = run;
      this.el = container;
      this.canvas = container.querySelector("canvas");
      this.ctx = this.canvas.getContext("2d", { alpha: false });
      this.overlay = document.createElement("canvas");
      this.segs = new Float32Array(4 * C);
      this.cellWidth = new Float32Array(C);
      this.cellClass = new Int32Array(C);
      this.classWidth = [];
      this.linkGeom = [];
      this.clockEl = container.querySelector(".hw-map-clock");
      this.nowEl = container.querySelector(".hw-map-now");
    }

    resize() {
      const dpr = window.devicePixelRatio || 1;
      const r = this.canvas.getBoundingClientRect();
      this.w = Math.max(50, r.width); this.h = Math.max(50, r.height); this.dpr = dpr;
      this.canvas.width = Math.round(this.w * dpr); this.canvas.height = Math.round(this.h * dpr);
      this.overlay.width = this.canvas.width; this.overlay.height = this.canvas.height;
      this.layout();
    }

    // World [m] -> CSS pixels of this canvas.
    toScreen(x, y) {
      const v = api.view, s = this.scale();
      return [(x - v.cx) * s + this.w / 2, this.h / 2 - (y - v.cy) * s];
    }
    fitScale() {
      const pad = 28;
      const sx = (this.w - 2 * pad) / Math.max(world.x1 - world.x0, 1e-9);
      const sy = (this.h - 2 * pad) / Math.max(world.y1 - world.y0, 1e-9);
      return Math.min(sx, sy);
    }
    scale() { return this.fitScale() * api.view.zoom; }

    layout() {
      const lens = [];
      const P = nodes.x_m.map((x, i) => this.toScreen(x, nodes.y_m[i]));
      for (let l = 0; l < L; l++) {
        const a = P[links.from[l]], b = P[links.to[l]];
        lens.push(Math.hypot(b[0] - a[0], b[1] - a[1]));
      }
      const sorted = lens.slice().sort((p, q) => p - q);
      const median = sorted[Math.floor(sorted.length / 2)] || 1;
      const base = Math.min(9, Math.max(1.2, median / 14));
      this.base = base;
      const classes = new Map();
      this.classWidth = [];
      this.linkGeom = [];
      for (let l = 0; l < L; l++) {
        const w = base * (0.45 + 0.55 * Math.sqrt(links.lanes[l] / maxLanes));
        const wq = Math.round(w * 4) / 4;
        if (!classes.has(wq)) { classes.set(wq, this.classWidth.length); this.classWidth.push(wq); }
        const cls = classes.get(wq);
        const a = P[links.from[l]], b = P[links.to[l]];
        const len = lens[l] || 1e-9;
        const dx = (b[0] - a[0]) / len, dy = (b[1] - a[1]) / len;
        const gap = Math.max(0.6, 0.15 * wq);
        // Offset to the right of the direction of travel (screen y points down: right = (-dy, dx)),
        // so that the two directions of a road are drawn side by side.
        const off = wq / 2 + gap / 2 + parallelRank[l] * (wq + gap);
        const ox = -dy * off, oy = dx * off;
        const n = links.cells[l];
        for (let k = 0; k < n; k++) {
          const c = linkFirstCell[l] + k;
          const f0 = k / n, f1 = (k + 1) / n;
          this.segs[4 * c] = a[0] + (b[0] - a[0]) * f0 + ox;
          this.segs[4 * c + 1] = a[1] + (b[1] - a[1]) * f0 + oy;
          this.segs[4 * c + 2] = a[0] + (b[0] - a[0]) * f1 + ox;
          this.segs[4 * c + 3] = a[1] + (b[1] - a[1]) * f1 + oy;
          this.cellWidth[c] = wq;
          this.cellClass[c] = cls;
        }
        this.linkGeom.push({ a, b, dx, dy, off, w: wq, len });
      }
      this.P = P;
      this.order = new Int32Array(C);
      this.counts = new Int32Array(this.classWidth.length * (NBINS + 1) + 1);
      this.drawOverlay();
    }

    drawOverlay() {
      const ctx = this.overlay.getContext("2d");
      ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
      ctx.clearRect(0, 0, this.w, this.h);
      const few = L <= 60, fewNodes = nodes.id.length <= 50;
      const r = fewNodes ? Math.max(5, Math.min(11, this.base * 1.4)) : Math.max(1.2, this.base * 0.55);
      // Direction arrows near the downstream end of links long enough to show them.
      ctx.fillStyle = "rgba(30,30,30,0.55)";
      for (let l = 0; l < L; l++) {
        const g = this.linkGeom[l];
        if (g.len < 40 || g.w < 2.5) continue;
        const tipx = g.b[0] - g.dx * (r + 2) - g.dy * g.off, tipy = g.b[1] - g.dy * (r + 2) + g.dx * g.off;
        const s = Math.max(4, g.w * 0.9);
        ctx.beginPath();
        ctx.moveTo(tipx, tipy);
        ctx.lineTo(tipx - g.dx * 1.8 * s - g.dy * s * 0.6, tipy - g.dy * 1.8 * s + g.dx * s * 0.6);
        ctx.lineTo(tipx - g.dx * 1.8 * s + g.dy * s * 0.6, tipy - g.dy * 1.8 * s - g.dx * s * 0.6);
        ctx.closePath();
        ctx.fill();
      }
      ctx.fillStyle = "#2b4c7e";
      ctx.beginPath();
      for (const p of this.P) { ctx.moveTo(p[0] + r, p[1]); ctx.arc(p[0], p[1], r, 0, 2 * Math.PI); }
      ctx.fill();
      if (fewNodes) {
        ctx.fillStyle = "#fff"; ctx.font = `600 ${Math.round(r * 1.1)}px system-ui, sans-serif`;
        ctx.textAlign = "center"; ctx.textBaseline = "middle";
        nodes.id.forEach((id, i) => ctx.fillText(id, this.P[i][0], this.P[i][1] + 0.5));
      }
      if (few) { // link ids beside the link, on its right, clear of the coloured stroke
        ctx.font = "12px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
        for (let l = 0; l < L; l++) {
          const g = this.linkGeom[l];
          const d = g.off + g.w / 2 + 9;
          const x = (g.a[0] + g.b[0]) / 2 - g.dy * d, y = (g.a[1] + g.b[1]) / 2 + g.dx * d;
          const text = links.id[l], tw = ctx.measureText(text).width;
          ctx.fillStyle = "rgba(255,255,255,0.85)";
          ctx.fillRect(x - tw / 2 - 2, y - 8, tw + 4, 16);
          ctx.fillStyle = "#333";
          ctx.fillText(text, x, y);
        }
      }
      if (!META.layout_auto) this.drawScaleBar(ctx);
    }

    drawScaleBar(ctx) {
      const s = this.scale(); // px per metre
      const target = 110 / s;
      const k = Math.pow(10, Math.floor(Math.log10(target)));
      const m = [5, 2, 1].map((f) => f * k).find((v) => v <= target) || k;
      const px = m * s, x = 12, y = this.h - 14;
      ctx.strokeStyle = "#333"; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + px, y); ctx.lineTo(x + px, y - 4); ctx.stroke();
      ctx.fillStyle = "#333"; ctx.font = "12px system-ui, sans-serif"; ctx.textAlign = "left"; ctx.textBaseline = "bottom";
      ctx.fillText(m >= 1000 ? `${m / 1000} km` : `${m} m`, x + px + 6, y + 2);
    }

    draw() {
      const ctx = this.ctx, run = this.run, f = run.frame;
      ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
      ctx.fillStyle = "#fff";
      ctx.fillRect(0, 0, this.w, this.h);
      const mode = META.modes[api.mode], ri = ROW_INDEX[mode.row];
      const palette = PALETTE_CSS[mode.cmap];
      // Counting sort of the cells by (width class, colour bin): one stroke per group.
      const K = NBINS + 1, counts = this.counts, order = this.order, key = this.keyBuf || (this.keyBuf = new Int32Array(C));
      counts.fill(0);
      for (let c = 0; c < C; c++) {
        const k = this.cellClass[c] * K + binOf(mode, run.row(ri, c, f));
        key[c] = k;
        counts[k + 1]++;
      }
      for (let i = 1; i < counts.length; i++) counts[i] += counts[i - 1];
      const start = counts.slice();
      for (let c = 0; c < C; c++) order[start[key[c]]++] = c;
      ctx.lineCap = "butt";
      const segs = this.segs;
      for (let k = 0; k < counts.length - 1; k++) {
        const a = counts[k], b = counts[k + 1];
        if (a === b) continue;
        const bin = k % K;
        ctx.strokeStyle = bin === NBINS ? NAN_COLOUR : palette[bin];
        ctx.lineWidth = this.classWidth[(k / K) | 0];
        ctx.beginPath();
        for (let i = a; i < b; i++) {
          const c = order[i];
          ctx.moveTo(segs[4 * c], segs[4 * c + 1]);
          ctx.lineTo(segs[4 * c + 2], segs[4 * c + 3]);
        }
        ctx.stroke();
      }
      if (api.focus) this.drawFocus(mode, ri, palette);
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.drawImage(this.overlay, 0, 0);
      const t = run.times[f];
      this.clockEl.textContent = `t = ${fmtTime(t)}`;
      this.clockEl.dataset.timeS = String(t);
      const ttt = run.netAt("ttt_veh_h", t), queued = run.netAt("queued_veh", t);
      this.nowEl.textContent = `TTT so far ${fmt(ttt)} veh·h · queued ${fmt(queued)} veh`;
    }

    drawFocus(mode, ri, palette) {
      const ctx = this.ctx, l = api.focus.link, segs = this.segs;
      for (const pass of [0, 1]) {
        for (let c = linkFirstCell[l]; c < linkFirstCell[l + 1]; c++) {
          const w = this.cellWidth[c];
          ctx.lineWidth = pass === 0 ? w + 3 : w;
          const bin = binOf(mode, this.run.row(ri, c, this.run.frame));
          ctx.strokeStyle = pass === 0 ? "#111" : bin === NBINS ? NAN_COLOUR : palette[bin];
          ctx.beginPath();
          ctx.moveTo(segs[4 * c], segs[4 * c + 1]);
          ctx.lineTo(segs[4 * c + 2], segs[4 * c + 3]);
          ctx.stroke();
        }
      }
    }

    // The cell under CSS point (x, y) of this canvas, or -1.
    hit(x, y) {
      let best = -1, bestD = Infinity;
      const segs = this.segs;
      for (let c = 0; c < C; c++) {
        const x0 = segs[4 * c], y0 = segs[4 * c + 1], x1 = segs[4 * c + 2], y1 = segs[4 * c + 3];
        const vx = x1 - x0, vy = y1 - y0, ll = vx * vx + vy * vy;
        let t = ll > 0 ? ((x - x0) * vx + (y - y0) * vy) / ll : 0;
        t = t < 0 ? 0 : t > 1 ? 1 : t;
        const d = Math.hypot(x - x0 - t * vx, y - y0 - t * vy);
        if (d < bestD) { bestD = d; best = c; }
      }
      return best >= 0 && bestD <= Math.max(5, this.cellWidth[best] / 2 + 3) ? best : -1;
    }
  }

  // ------------------------------------------------------------------ time series plot
  class TotalsPlot {
    constructor(canvas) { this.canvas = canvas; this.ctx = canvas.getContext("2d"); this.bg = document.createElement("canvas"); }

    resize() {
      const dpr = window.devicePixelRatio || 1, r = this.canvas.getBoundingClientRect();
      this.w = Math.max(100, r.width); this.h = Math.max(60, r.height); this.dpr = dpr;
      for (const c of [this.canvas, this.bg]) { c.width = Math.round(this.w * dpr); c.height = Math.round(this.h * dpr); }
      this.pad = { l: 58, r: 58, t: 8, b: 24 };
      const all = api.runs.map((r) => r.meta.network);
      this.t0 = Math.min(...all.map((n) => n.time_s[0]), ...api.times.slice(0, 1));
      this.t1 = Math.max(...all.map((n) => n.time_s[n.time_s.length - 1]), api.times[api.times.length - 1]);
      const finiteMax = (key) => all.reduce((m, n) => n[key].reduce((a, v) => (v === null ? a : Math.max(a, v)), m), 0) || 1;
      this.tttMax = niceMax(finiteMax("ttt_veh_h"));
      this.qMax = niceMax(finiteMax("queued_veh"));
      this.drawBackground();
    }
    x(t) { const p = this.pad; return p.l + ((t - this.t0) / (this.t1 - this.t0 || 1)) * (this.w - p.l - p.r); }
    timeAt(x) { const p = this.pad; return this.t0 + ((x - p.l) / (this.w - p.l - p.r)) * (this.t1 - this.t0); }
    y(v, max) { const p = this.pad; return this.h - p.b - (v / max) * (this.h - p.t - p.b); }

    drawBackground() {
      const ctx = this.bg.getContext("2d"), p = this.pad;
      ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
      ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, this.w, this.h);
      ctx.strokeStyle = "#d5d9de"; ctx.lineWidth = 1; ctx.fillStyle = "#5b6570";
      ctx.font = "11px system-ui, sans-serif";
      const hours = this.t1 - this.t0 > 2 * 3600;
      const unit = hours ? 3600 : 60;
      for (let i = 0; i <= 4; i++) {
        const yy = this.y((this.tttMax * i) / 4, this.tttMax);
        ctx.beginPath(); ctx.moveTo(p.l, yy); ctx.lineTo(this.w - p.r, yy); ctx.stroke();
        ctx.textAlign = "right"; ctx.textBaseline = "middle";
        ctx.fillText(fmtShort((this.tttMax * i) / 4), p.l - 5, yy);
        ctx.textAlign = "left";
        ctx.fillText(fmtShort((this.qMax * i) / 4), this.w - p.r + 5, yy);
      }
      const span = (this.t1 - this.t0) / unit;
      const stepT = niceStep(span / 6) * unit;
      // The unit sits at the right end of the axis; a tick label that would touch it is left
      // out (else the last one ran into it: "time [min]120").
      const unitLabel = hours ? "time [h]" : "time [min]";
      const unitLeft = this.w - p.r - ctx.measureText(unitLabel).width - 6;
      ctx.textAlign = "center"; ctx.textBaseline = "top";
      const ticks = [];
      for (let t = Math.ceil(this.t0 / stepT) * stepT; t <= this.t1 + 1e-9; t += stepT) {
        const label = fmtShort(t / unit), xx = this.x(t), half = ctx.measureText(label).width / 2;
        if (xx + half > unitLeft) continue;
        ctx.fillText(label, xx, this.h - p.b + 4);
        ticks.push({ text: label, left: xx - half, right: xx + half });
      }
      ctx.textAlign = "right";
      ctx.fillText(unitLabel, this.w - p.r, this.h - p.b + 4);
      // What the time axis shows, in CSS pixels (for tests: window.headwayViewer.timeAxis()).
      this.axis = { ticks, unit: { text: unitLabel, left: unitLeft + 6, right: this.w - p.r } };
      api.runs.forEach((run, i) => {
        const n = run.meta.network;
        for (const [key, max, dash] of [["ttt_veh_h", this.tttMax, []], ["queued_veh", this.qMax, [5, 4]]]) {
          ctx.strokeStyle = RUN_COLOURS[i]; ctx.lineWidth = 1.8; ctx.setLineDash(dash);
          ctx.beginPath();
          let started = false;
          for (let k = 0; k < n.time_s.length; k++) {
            const v = n[key][k];
            if (v === null) { started = false; continue; }
            const xx = this.x(n.time_s[k]), yy = this.y(v, max);
            if (started) ctx.lineTo(xx, yy); else { ctx.moveTo(xx, yy); started = true; }
          }
          ctx.stroke();
        }
      });
      ctx.setLineDash([]);
    }

    draw() {
      const ctx = this.ctx;
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.drawImage(this.bg, 0, 0);
      ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
      const t = api.times[api.tick], xx = this.x(t);
      ctx.strokeStyle = "#111"; ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(xx, this.pad.t); ctx.lineTo(xx, this.h - this.pad.b); ctx.stroke();
      api.runs.forEach((run, i) => {
        for (const [key, max] of [["ttt_veh_h", this.tttMax], ["queued_veh", this.qMax]]) {
          const v = run.netAt(key, t);
          if (Number.isNaN(v) || v === null) continue;
          ctx.fillStyle = RUN_COLOURS[i];
          ctx.beginPath(); ctx.arc(xx, this.y(v, max), 3.2, 0, 2 * Math.PI); ctx.fill();
        }
      });
    }
  }

  function niceStep(x) {
    const k = Math.pow(10, Math.floor(Math.log10(x || 1)));
    return [1, 2, 2.5, 5, 10].map((m) => m * k).find((v) => v >= x) || 10 * k;
  }
  function niceMax(x) { return niceStep(x); }

  // ------------------------------------------------------------------ legend
  function drawLegend() {
    const cv = $("hw-legend-canvas"), ctx = cv.getContext("2d");
    const dpr = window.devicePixelRatio || 1, w = 300, h = 40;
    cv.width = w * dpr; cv.height = h * dpr; cv.style.width = w + "px"; cv.style.height = h + "px";
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const mode = META.modes[api.mode], pal = PALETTE_CSS[mode.cmap];
    const x0 = 6, x1 = w - 60, bw = (x1 - x0) / NBINS;
    pal.forEach((c, i) => { ctx.fillStyle = c; ctx.fillRect(x0 + i * bw, 4, bw + 0.5, 12); });
    ctx.fillStyle = NAN_COLOUR; ctx.fillRect(w - 44, 4, 12, 12);
    ctx.fillStyle = "#333"; ctx.font = "11px system-ui, sans-serif"; ctx.textBaseline = "top";
    ctx.textAlign = "left"; ctx.fillText("none", w - 30, 5);
    const [lo, hi] = mode.range;
    for (const [f, align] of [[0, "left"], [0.5, "center"], [1, "right"]]) {
      ctx.textAlign = align;
      ctx.fillText(fmtShort(lo + f * (hi - lo)), x0 + f * (x1 - x0), 19);
    }
    ctx.textAlign = "center";
    ctx.fillText(mode.label, (x0 + x1) / 2, 29);
    cv.setAttribute("aria-label", `legend: ${mode.label} from ${fmtShort(lo)} to ${fmtShort(hi)}`);
  }

  // ------------------------------------------------------------------ hover box
  const tip = $("hw-tip");
  function tipHtml(cell) {
    const l = META.cells.link[cell], k = META.cells.index[cell], n = links.cells[l];
    const head = `<div class="hw-tip-head">link ${esc(links.id[l])}: ${esc(nodes.id[links.from[l]])} → ${esc(nodes.id[links.to[l]])}${n > 1 ? ` · cell ${k + 1} of ${n}` : ""}</div>`;
    const sub = `<div class="hw-tip-sub">${fmtShort(links.lanes[l])} lanes · ${fmtShort(links.length_m[l] / 1000)} km · t = ${fmtTime(api.times[api.tick])}</div>`;
    const cur = META.modes[api.mode].row;
    let rows = api.runs.length > 1
      ? `<tr><th></th>${api.runs.map((r, i) => `<th style="color:${RUN_COLOURS[i]}">${esc(r.label)}</th>`).join("")}<th></th></tr>` : "";
    ROWS.forEach((row, ri) => {
      const vals = api.runs.map((r) => `<td class="v" data-run="${r.index}">${fmt(r.row(ri, cell, r.frame))}</td>`).join("");
      rows += `<tr data-q="${row.key}"${row.key === cur ? ' class="current"' : ""}><td>${esc(row.label)}</td>${vals}<td class="u">${esc(row.unit)}</td></tr>`;
    });
    return `${head}${sub}<table>${rows}</table><canvas id="hw-spark" width="300" height="74"></canvas>`;
  }
  function drawSpark(cell) {
    const cv = $("hw-spark");
    if (!cv) return;
    const dpr = window.devicePixelRatio || 1, w = 300, h = 74;
    cv.width = w * dpr; cv.height = h * dpr; cv.style.width = w + "px"; cv.style.height = h + "px";
    const ctx = cv.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const mode = META.modes[api.mode], ri = ROW_INDEX[mode.row];
    // Scaled to this cell's own values (both runs), from 0 or the legend's low end.
    let vmin = Math.min(0, mode.range[0]), vmax = -Infinity;
    for (const run of api.runs) for (let f = 0; f < run.F; f++) {
      const v = run.row(ri, cell, f);
      if (v > vmax) vmax = v;
    }
    if (!(vmax > vmin)) vmax = mode.range[1];
    const t0 = api.times[0], t1 = api.times[api.times.length - 1] || 1;
    const X = (t) => 4 + ((t - t0) / (t1 - t0 || 1)) * (w - 8), Y = (v) => h - 14 - ((v - vmin) / (vmax - vmin || 1)) * (h - 22);
    ctx.strokeStyle = "#d5d9de"; ctx.lineWidth = 1; ctx.strokeRect(4, 8, w - 8, h - 22);
    api.runs.forEach((run, i) => {
      ctx.strokeStyle = RUN_COLOURS[i]; ctx.lineWidth = 1.5; ctx.beginPath();
      let started = false;
      const stride = Math.max(1, Math.floor(run.F / 600));
      for (let f = 0; f < run.F; f += stride) {
        const v = run.row(ri, cell, f);
        if (Number.isNaN(v)) { started = false; continue; }
        const xx = X(run.times[f]), yy = Y(v);
        if (started) ctx.lineTo(xx, yy); else { ctx.moveTo(xx, yy); started = true; }
      }
      ctx.stroke();
    });
    const xx = X(api.times[api.tick]);
    ctx.strokeStyle = "#111"; ctx.beginPath(); ctx.moveTo(xx, 6); ctx.lineTo(xx, h - 12); ctx.stroke();
    ctx.fillStyle = "#5b6570"; ctx.font = "10.5px system-ui, sans-serif"; ctx.textBaseline = "bottom"; ctx.textAlign = "left";
    ctx.fillText(`${mode.label} over time (top: ${fmtShort(vmax)})`, 4, h);
  }
  function updateTip() {
    if (!api.focus) { tip.hidden = true; return; }
    tip.innerHTML = tipHtml(api.focus.cell);
    tip.classList.toggle("pinned", api.pinned);
    tip.hidden = false;
    drawSpark(api.focus.cell);
    placeTip();
  }
  function placeTip() {
    if (!api.focus) return;
    const r = tip.getBoundingClientRect();
    let x = api.focus.x + 16, y = api.focus.y + 16;
    if (x + r.width > window.innerWidth - 4) x = Math.max(4, api.focus.x - r.width - 16);
    if (y + r.height > window.innerHeight - 4) y = Math.max(4, api.focus.y - r.height - 16);
    tip.style.left = x + "px"; tip.style.top = y + "px";
  }

  // ------------------------------------------------------------------ clock and drawing
  let dirty = true, rafPending = false, lastNow = null, carry = 0;
  const slider = $("hw-slider"), clockEl = $("hw-clock"), playBtn = $("hw-play"), speedSel = $("hw-speed");
  let plot = null;

  function schedule() { if (!rafPending) { rafPending = true; requestAnimationFrame(onFrame); } }
  function invalidate() { dirty = true; schedule(); }

  function setTick(k) {
    k = Math.max(0, Math.min(api.times.length - 1, k | 0));
    if (k === api.tick && !dirty) return;
    api.tick = k;
    const t = api.times[k];
    for (const run of api.runs) run.frame = run.frameAt(t);
    invalidate();
  }
  api.setTick = setTick;

  function render() {
    const t0 = performance.now();
    const t = api.times[api.tick];
    slider.value = String(api.tick);
    clockEl.textContent = `t = ${fmtTime(t)} · frame ${api.tick + 1} of ${api.times.length}`;
    for (const m of api.maps) m.draw();
    plot.draw();
    if (api.focus) updateTip();
    const dt = performance.now() - t0;
    api.stats.draws++; api.stats.drawMs += dt; api.stats.maxDrawMs = Math.max(api.stats.maxDrawMs, dt);
    dirty = false;
  }

  function onFrame(now) {
    rafPending = false;
    if (api.playing) {
      if (lastNow === null) lastNow = now;
      const fps = Number(speedSel.value);
      let adv = 1;
      if (fps > 0) { carry += ((now - lastNow) / 1000) * fps; adv = Math.floor(carry); carry -= adv; }
      lastNow = now;
      if (adv > 0) setTick(api.tick + adv);
      if (api.tick >= api.times.length - 1) setPlaying(false);
    }
    if (dirty) render();
    if (api.playing) schedule();
  }

  function setPlaying(on) {
    if (on && api.tick >= api.times.length - 1) setTick(0);
    api.playing = on;
    lastNow = null; carry = 0;
    playBtn.innerHTML = on ? "&#10074;&#10074;" : "&#9654;";
    playBtn.setAttribute("aria-label", on ? "pause" : "play");
    schedule();
  }
  api.setPlaying = setPlaying;

  // ------------------------------------------------------------------ test helpers
  // Draw frame k now, and wait for the pixels (a 1-pixel read forces the canvas to raster):
  // the full cost of one frame, for benchmarks.
  api.drawNow = function (k) {
    setTick(k);
    render();
    for (const m of api.maps) m.ctx.getImageData(0, 0, 1, 1);
  };
  // Page coordinates of the middle of a cell's stroke on map i.
  api.cellPoint = function (i, linkId, cellInLink = 0) {
    const l = links.id.indexOf(String(linkId));
    if (l < 0) throw new Error(`no link ${linkId}`);
    const m = api.maps[i], c = linkFirstCell[l] + cellInLink, s = m.segs;
    const r = m.canvas.getBoundingClientRect();
    return { x: r.left + (s[4 * c] + s[4 * c + 2]) / 2, y: r.top + (s[4 * c + 1] + s[4 * c + 3]) / 2 };
  };
  // [r, g, b, a] of map i's canvas at page coordinates (x, y).
  api.pixel = function (i, x, y) {
    const m = api.maps[i], r = m.canvas.getBoundingClientRect();
    const d = m.ctx.getImageData(Math.floor((x - r.left) * m.dpr), Math.floor((y - r.top) * m.dpr), 1, 1).data;
    return [d[0], d[1], d[2], d[3]];
  };

  // ------------------------------------------------------------------ set up
  function buildDom() {
    $("hw-title").textContent = META.title;
    if (META.layout_auto) {
      const note = $("hw-note");
      note.textContent = "The scenario gives no node coordinates: the nodes were laid out automatically (positions and distances on the map are not geographic).";
      note.hidden = false;
    }
    const mapsEl = $("hw-maps");
    mapsEl.style.setProperty("--hw-runs", String(META.runs.length));
    META.runs.forEach((rm, i) => {
      const div = document.createElement("div");
      div.className = "hw-map";
      div.style.setProperty("--run-colour", RUN_COLOURS[i]);
      const total = rm.summary && typeof rm.summary.ttt_veh_h === "number" ? ` · TTT ${fmt(rm.summary.ttt_veh_h)} veh·h` : "";
      div.innerHTML = `<div class="hw-map-head"><span class="hw-run-label"></span><span class="hw-map-total"></span><span class="hw-map-clock"></span><span class="hw-map-now"></span></div><canvas class="hw-map-canvas"></canvas>`;
      div.querySelector(".hw-run-label").textContent = rm.label;
      div.querySelector(".hw-map-total").textContent = total.replace(/^ · /, "");
      div.dataset.run = String(i);
      mapsEl.appendChild(div);
    });
    const modeSel = $("hw-mode");
    META.modes.forEach((m, i) => { const o = document.createElement("option"); o.value = String(i); o.textContent = m.label; modeSel.appendChild(o); });
    modeSel.addEventListener("change", () => { api.mode = Number(modeSel.value); drawLegend(); invalidate(); });
  }

  function attachEvents() {
    slider.addEventListener("input", () => { if (api.playing) setPlaying(false); setTick(Number(slider.value)); });
    playBtn.addEventListener("click", () => setPlaying(!api.playing));
    speedSel.addEventListener("change", () => { lastNow = null; carry = 0; });
    document.addEventListener("keydown", (e) => {
      const tag = (e.target && e.target.tagName) || "";
      if (e.key === " " && tag !== "SELECT" && tag !== "BUTTON") { e.preventDefault(); setPlaying(!api.playing); }
      else if ((e.key === "ArrowRight" || e.key === "ArrowLeft") && tag !== "INPUT" && tag !== "SELECT") {
        e.preventDefault(); setPlaying(false); setTick(api.tick + (e.key === "ArrowRight" ? 1 : -1));
      }
    });
    for (const m of api.maps) {
      const cv = m.canvas;
      let drag = null;
      cv.addEventListener("pointerdown", (e) => { drag = { x: e.clientX, y: e.clientY, moved: false }; cv.setPointerCapture(e.pointerId); });
      cv.addEventListener("pointermove", (e) => {
        if (drag && (e.buttons & 1)) {
          const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
          if (drag.moved || Math.hypot(dx, dy) > 3) {
            drag.moved = true;
            const s = m.scale();
            api.view.cx -= dx / s; api.view.cy += dy / s;
            drag.x = e.clientX; drag.y = e.clientY;
            relayout();
          }
          return;
        }
        if (api.pinned) return;
        hover(m, e);
      });
      cv.addEventListener("pointerup", (e) => {
        if (drag && !drag.moved) {
          const r = cv.getBoundingClientRect(), c = m.hit(e.clientX - r.left, e.clientY - r.top);
          if (c >= 0) { api.pinned = true; setFocus(c, e.clientX, e.clientY); }
          else { api.pinned = false; setFocus(-1); }
        }
        drag = null;
      });
      cv.addEventListener("pointerleave", () => { if (!api.pinned && !drag) setFocus(-1); });
      cv.addEventListener("wheel", (e) => {
        e.preventDefault();
        const r = cv.getBoundingClientRect(), s0 = m.scale();
        const mx = e.clientX - r.left - m.w / 2, my = m.h / 2 - (e.clientY - r.top);
        const wx = api.view.cx + mx / s0, wy = api.view.cy + my / s0;
        api.view.zoom = Math.min(400, Math.max(0.2, api.view.zoom * Math.exp(-e.deltaY * 0.0015)));
        const s1 = m.scale();
        api.view.cx = wx - mx / s1; api.view.cy = wy - my / s1;
        relayout();
      }, { passive: false });
      cv.addEventListener("dblclick", () => {
        api.view.zoom = 1; api.view.cx = (world.x0 + world.x1) / 2; api.view.cy = (world.y0 + world.y1) / 2;
        relayout();
      });
    }
    const pc = $("hw-plot");
    const seek = (e) => {
      const r = pc.getBoundingClientRect(), t = plot.timeAt(e.clientX - r.left);
      let k = 0;
      while (k + 1 < api.times.length && api.times[k + 1] <= t) k++;
      if (api.playing) setPlaying(false);
      setTick(k);
    };
    pc.addEventListener("pointerdown", (e) => { seek(e); pc.setPointerCapture(e.pointerId); });
    pc.addEventListener("pointermove", (e) => { if (e.buttons & 1) seek(e); });
    new ResizeObserver(() => { for (const m of api.maps) m.resize(); plot.resize(); invalidate(); }).observe(document.body);
  }

  function hover(m, e) {
    const r = m.canvas.getBoundingClientRect(), c = m.hit(e.clientX - r.left, e.clientY - r.top);
    setFocus(c, e.clientX, e.clientY);
  }
  function setFocus(c, x, y) {
    const prev = api.focus ? api.focus.cell : -1;
    api.focus = c >= 0 ? { cell: c, link: META.cells.link[c], x, y } : null;
    if (c !== prev) invalidate(); else placeTip();
    if (!api.focus) tip.hidden = true;
  }
  function relayout() { for (const m of api.maps) m.layout(); invalidate(); }

  api.ready = (async () => {
    try {
      buildDom();
      api.runs = await Promise.all(META.runs.map(loadRun));
      const ts = new Set();
      for (const r of api.runs) for (const t of r.times) ts.add(t);
      api.times = Array.from(ts).sort((a, b) => a - b);
      slider.max = String(api.times.length - 1);
      api.maps = api.runs.map((run, i) => new MapView(run, $("hw-maps").children[i]));
      plot = new TotalsPlot($("hw-plot"));
      api.timeAxis = () => plot.axis;
      for (const m of api.maps) m.resize();
      plot.resize();
      drawLegend();
      attachEvents();
      setTick(0);
      render();
      document.body.dataset.ready = "1";
      api.readyMs = performance.now(); // since navigation start
      return true;
    } catch (err) {
      showError(err && err.message ? err.message : String(err));
      throw err;
    }
  })();
})();
