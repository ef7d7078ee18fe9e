// The fleet map on a canvas: one dot a vehicle in its state's colour, labels for the selected
// and the faulted vehicles only (placed where they cover the fewest dots, and never over
// another label: a label that does not fit waits for a closer zoom), a tooltip
// on hover, wheel zoom around the pointer, drag to pan, a metric grid and a scale bar. It
// draws at most once a frame, however often the data changes.

const GRID_CELL = 24; // px: the bucket of the spatial index used for hover and labels

// A step of 1, 2 or 5 × 10^k metres giving about `n` grid lines across `span`.
export function niceStep(span, n) {
  const raw = span / n, k = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * k).find((s) => s >= raw);
}

export class FleetMap {
  // `colours`: state → CSS colour; `onSelect(id)`: a click on a dot.
  constructor(canvas, tip, colours, onSelect) {
    Object.assign(this, { canvas, tip, colours, onSelect });
    this.vehicles = new Map(); // id -> { state, actuator, x, y, th }
    this.selected = null;
    this.visible = () => true; // the tiles' filter
    this.paths = []; // [{ id, points: [[x, y]] }] reference paths
    this.trail = []; // the selected vehicle's recent path
    this.view = null; // { cx, cy, scale } once the user zooms or pans; null: fit the fleet
    this.drawn = { dots: [], labels: [], gridLines: 0, scaleMetres: 0, referencePaths: 0 };
    this.pending = false;
    this.listen();
    new ResizeObserver(() => this.redraw()).observe(canvas);
  }

  redraw() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  fit() {
    this.view = null;
    this.redraw();
  }

  // The transform in use: the user's, or one that fits every shown vehicle and path.
  transform(w, h) {
    if (this.view) return this.view;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    const take = (x, y) => { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); };
    for (const v of this.vehicles.values()) if (v.x != null && this.visible(v)) take(v.x, v.y);
    for (const p of this.paths) for (const [x, y] of p.points) take(x, y);
    if (!isFinite(x0)) { x0 = -10; x1 = 10; y0 = -10; y1 = 10; }
    const pad = Math.max(1, 0.06 * Math.max(x1 - x0, y1 - y0));
    const scale = Math.min(w / (x1 - x0 + 2 * pad), h / (y1 - y0 + 2 * pad));
    return { cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, scale };
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (!w || !h) return;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const t = (this.current = this.transform(w, h));
    const sx = (x) => w / 2 + (x - t.cx) * t.scale, sy = (y) => h / 2 - (y - t.cy) * t.scale;
    // The metric grid.
    const span = Math.max(w, h) / t.scale, step = niceStep(span, 8);
    const wx0 = t.cx - w / 2 / t.scale, wx1 = t.cx + w / 2 / t.scale;
    const wy0 = t.cy - h / 2 / t.scale, wy1 = t.cy + h / 2 / t.scale;
    ctx.strokeStyle = "#cbd5e1";
    ctx.lineWidth = 1;
    let gridLines = 0;
    ctx.beginPath();
    for (let gx = Math.ceil(wx0 / step) * step; gx <= wx1; gx += step, gridLines++) { ctx.moveTo(sx(gx), 0); ctx.lineTo(sx(gx), h); }
    for (let gy = Math.ceil(wy0 / step) * step; gy <= wy1; gy += step, gridLines++) { ctx.moveTo(0, sy(gy)); ctx.lineTo(w, sy(gy)); }
    ctx.stroke();
    // Reference paths (dashed) and the selected vehicle's trail.
    ctx.setLineDash([6, 4]);
    ctx.strokeStyle = "rgba(100,116,139,.6)";
    for (const p of this.paths) {
      ctx.beginPath();
      p.points.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x), sy(y)) : ctx.moveTo(sx(x), sy(y))));
      ctx.stroke();
    }
    ctx.setLineDash([]);
    const sel = this.vehicles.get(this.selected);
    if (sel && this.trail.length > 1) {
      ctx.strokeStyle = this.colours[sel.state] || "#888";
      ctx.lineWidth = 2;
      ctx.beginPath();
      this.trail.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x), sy(y)) : ctx.moveTo(sx(x), sy(y))));
      ctx.stroke();
    }
    // Dots: the urgent ones last, on top; smaller when there are many.
    const shown = [...this.vehicles].filter(([, v]) => v.x != null && this.visible(v));
    const r = shown.length > 2000 ? 2.5 : shown.length > 200 ? 3.5 : 6;
    const urgent = (v) => v.state === "fault" || v.state === "unisolated";
    shown.sort((a, b) => urgent(a[1]) - urgent(b[1]));
    const dots = [];
    this.index = new Map();
    for (const [id, v] of shown) {
      const x = sx(v.x), y = sy(v.y);
      if (x < -r || y < -r || x > w + r || y > h + r) continue;
      const rr = urgent(v) || id === this.selected ? r * 1.5 : r;
      ctx.fillStyle = this.colours[v.state] || "#888";
      ctx.beginPath();
      ctx.arc(x, y, rr, 0, 2 * Math.PI);
      ctx.fill();
      if (id === this.selected || urgent(v)) {
        ctx.strokeStyle = id === this.selected ? "#1d2430" : "#fff";
        ctx.lineWidth = id === this.selected ? 2 : 1;
        ctx.stroke();
      }
      const d = { id, x, y, r: rr, state: v.state };
      dots.push(d);
      this.bucket(d, rr);
    }
    // Labels: the selected vehicle's first, then the faulted ones; each where it covers the
    // fewest dots and labels.
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.textBaseline = "top";
    const labels = [];
    const want = dots.filter((d) => d.id === this.selected || urgent(d)).sort((a, b) => (b.id === this.selected) - (a.id === this.selected));
    for (const d of want.slice(0, 300)) {
      const tw = ctx.measureText(d.id).width + 4, th = 15, g = d.r + 3;
      const sides = [];
      for (const k of [1, 2.5]) {
        sides.push([d.x + g * k, d.y - th / 2], [d.x - g * k - tw, d.y - th / 2], [d.x - tw / 2, d.y - g * k - th], [d.x - tw / 2, d.y + g * k],
          [d.x + g * k, d.y - g * k - th], [d.x - g * k - tw, d.y - g * k - th], [d.x + g * k, d.y + g * k], [d.x - g * k - tw, d.y + g * k]);
      }
      const box = ([x, y]) => ({ x, y, w: tw, h: th });
      // A label cut by the canvas's edge counts as covering many.
      const cost = (b) => this.covered(b, labels) + (b.x < 0 || b.y < 0 || b.x + b.w > w || b.y + b.h > h ? 100 : 0);
      const best = sides.map(box).reduce((a, b) => (cost(b) < cost(a) ? b : a));
      // A faulted vehicle's label that would cover another label waits for a closer zoom; the
      // selected vehicle's is always drawn (it comes first).
      if (d.id !== this.selected && labels.some((l) => l.x < best.x + best.w && best.x < l.x + l.w && l.y < best.y + best.h && best.y < l.y + l.h)) continue;
      ctx.fillStyle = "rgba(238,242,247,.85)";
      ctx.fillRect(best.x, best.y, best.w, best.h);
      ctx.fillStyle = "#1d2430";
      ctx.fillText(d.id, best.x + 2, best.y + 1);
      labels.push({ id: d.id, ...best });
    }
    // The scale bar, bottom left: one grid step.
    const bar = step * t.scale, bx = 12, by = h - 14;
    ctx.strokeStyle = "#1d2430";
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(bx + bar, by); ctx.moveTo(bx, by - 4); ctx.lineTo(bx, by + 4); ctx.moveTo(bx + bar, by - 4); ctx.lineTo(bx + bar, by + 4); ctx.stroke();
    ctx.fillStyle = "#1d2430";
    ctx.textBaseline = "bottom";
    ctx.fillText(`${step} m`, bx, by - 5);
    // A tooltip whose vehicle is no longer drawn (filtered out, deleted, off screen) goes.
    if (!this.tip.hidden && !dots.some((d) => d.id === this.tip.dataset.vehicle)) this.tip.hidden = true;
    this.drawn = { dots, labels, gridLines, scaleMetres: step, referencePaths: this.paths.length };
    c.dataset.dots = dots.length;
    c.dataset.labels = labels.map((l) => l.id).join(",");
    c.setAttribute("aria-label", `map of ${dots.length} vehicles; ${labels.length} labelled`);
  }

  bucket(d, r) {
    for (let i = Math.floor((d.x - r) / GRID_CELL); i <= Math.floor((d.x + r) / GRID_CELL); i++) {
      for (let j = Math.floor((d.y - r) / GRID_CELL); j <= Math.floor((d.y + r) / GRID_CELL); j++) {
        const k = `${i},${j}`;
        if (!this.index.has(k)) this.index.set(k, []);
        this.index.get(k).push(d);
      }
    }
  }

  // Dots and labels a box covers.
  covered(b, labels) {
    const hit = new Set();
    for (let i = Math.floor(b.x / GRID_CELL); i <= Math.floor((b.x + b.w) / GRID_CELL); i++) {
      for (let j = Math.floor(b.y / GRID_CELL); j <= Math.floor((b.y + b.h) / GRID_CELL); j++) {
        for (const d of this.index.get(`${i},${j}`) || []) {
          if (d.x + d.r > b.x && d.x - d.r < b.x + b.w && d.y + d.r > b.y && d.y - d.r < b.y + b.h) hit.add(d);
        }
      }
    }
    let n = hit.size;
    for (const l of labels) if (l.x < b.x + b.w && b.x < l.x + l.w && l.y < b.y + b.h && b.y < l.y + l.h) n++;
    return n;
  }

  // The dot under the pointer, within a few pixels.
  nearest(px, py) {
    let best = null, bestD = Infinity;
    for (let i = Math.floor((px - 8) / GRID_CELL); i <= Math.floor((px + 8) / GRID_CELL); i++) {
      for (let j = Math.floor((py - 8) / GRID_CELL); j <= Math.floor((py + 8) / GRID_CELL); j++) {
        for (const d of this.index?.get(`${i},${j}`) || []) {
          const dd = (d.x - px) ** 2 + (d.y - py) ** 2;
          if (dd <= Math.max(64, d.r * d.r) && dd < bestD) { best = d; bestD = dd; }
        }
      }
    }
    return best;
  }

  listen() {
    const c = this.canvas;
    let drag = null;
    const at = (e) => { const b = c.getBoundingClientRect(); return [e.clientX - b.left, e.clientY - b.top]; };
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [px, py] = at(e), t = this.current || this.transform(c.clientWidth, c.clientHeight);
      const w = c.clientWidth, h = c.clientHeight;
      // The point under the pointer stays where it is.
      const wx = t.cx + (px - w / 2) / t.scale, wy = t.cy - (py - h / 2) / t.scale;
      const scale = Math.min(2000, Math.max(0.005, t.scale * Math.exp(-e.deltaY * 0.0015)));
      this.view = { scale, cx: wx - (px - w / 2) / scale, cy: wy + (py - h / 2) / scale };
      this.redraw();
    }, { passive: false });
    c.addEventListener("pointerdown", (e) => {
      const t = this.current || this.transform(c.clientWidth, c.clientHeight);
      drag = { start: at(e), view: { ...t }, moved: false };
      c.setPointerCapture(e.pointerId);
    });
    c.addEventListener("pointermove", (e) => {
      const [px, py] = at(e);
      if (drag) {
        const dx = px - drag.start[0], dy = py - drag.start[1];
        if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
        if (drag.moved) {
          c.classList.add("panning");
          this.view = { scale: drag.view.scale, cx: drag.view.cx - dx / drag.view.scale, cy: drag.view.cy + dy / drag.view.scale };
          this.redraw();
        }
        return;
      }
      const d = this.nearest(px, py);
      this.tip.hidden = !d;
      if (d) {
        const v = this.vehicles.get(d.id);
        this.tip.textContent = `${d.id} · ${v.state.replace("_", " ")}${v.actuator ? ` · actuator ${v.actuator}` : ""}`;
        this.tip.style.left = `${px + 12}px`;
        this.tip.style.top = `${py + 12}px`;
        this.tip.dataset.vehicle = d.id;
      }
    });
    c.addEventListener("pointerleave", () => (this.tip.hidden = true));
    c.addEventListener("pointerup", (e) => {
      const wasDrag = drag?.moved;
      drag = null;
      c.classList.remove("panning");
      if (!wasDrag) {
        const d = this.nearest(...at(e));
        if (d) this.onSelect(d.id);
      }
    });
  }
}
