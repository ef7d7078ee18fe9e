// ugv-fdi dashboard: plain ES module, only the public REST and WebSocket API.

const $ = (s) => document.querySelector(s);
const state = {
  token: sessionStorage.getItem("ugv-fdi-token") || "",
  vehicles: [],
  history: new Map(), // id -> { path: [[x, y]], residuals: [[4]], thresholds: [[4]], friction: [[est, nom]] }
  selected: null,
  sort: { key: "id", dir: 1 },
  alarms: new Map(), // id -> alarm (the list shown)
  cursor: null,
  lastSeq: null,
  ws: null,
};
const HISTORY = 600;
const STATE_COLOUR = { healthy: "#1a9850", initializing: "#4575b4", fault: "#d73027", unisolated: "#f46d43", stale: "#9ca3af", out_of_service: "#6b21a8" };
const LINE_COLOUR = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"];

function banner(text) {
  const b = $("#banner");
  b.hidden = !text;
  b.textContent = text || "";
}

function askToken(reason) {
  $("#login-reason").textContent = reason;
  const d = $("#login");
  if (!d.open) d.showModal();
}

$("#login-form").addEventListener("submit", () => {
  state.token = $("#token").value.trim();
  sessionStorage.setItem("ugv-fdi-token", state.token);
  $("#logout").hidden = false;
  banner("");
  reloadAlarms();
  connectAlarms();
});
$("#logout").addEventListener("click", () => askToken("Enter another operator token."));

async function api(path, opts = {}) {
  const headers = Object.assign({ "content-type": "application/json" }, opts.headers || {});
  if (state.token) headers.authorization = `Bearer ${state.token}`;
  let r;
  try {
    r = await fetch(`/api/v1${path}`, { ...opts, headers });
  } catch (e) {
    banner("The server is unreachable; retrying…");
    throw e;
  }
  if (r.status === 401 || r.status === 403) {
    askToken(r.status === 401 ? "The token is missing or wrong." : "That token is not an operator token.");
    throw new Error(`auth ${r.status}`);
  }
  if (!r.ok) {
    const p = await r.json().catch(() => ({}));
    throw new Error(p.detail || `HTTP ${r.status}`);
  }
  banner("");
  return r.status === 204 ? null : r.json();
}

// ---- fleet ---------------------------------------------------------------

function remember(v) {
  let h = state.history.get(v.id);
  if (!h) state.history.set(v.id, (h = { path: [], residuals: [], thresholds: [], friction: [], lastT: null }));
  if (v.last_t === h.lastT) return;
  h.lastT = v.last_t;
  h.firstT ??= v.last_t;
  if (v.position) h.path.push([v.position[0], v.position[1]]);
  h.residuals.push(v.residuals);
  h.thresholds.push(v.thresholds);
  h.friction.push([v.friction_estimate, v.friction_nominal]);
  for (const k of ["path", "residuals", "thresholds", "friction"]) if (h[k].length > HISTORY) h[k].shift();
}

async function pollVehicles() {
  try {
    const r = await api("/vehicles");
    state.vehicles = r.items;
    r.items.forEach(remember);
    drawTable();
    drawMap();
    drawVehicle();
    const faults = r.items.filter((v) => v.state === "fault" || v.state === "unisolated").length;
    $("#summary").textContent = `${r.items.length} vehicles · ${faults} in fault`;
  } catch (_) {
    /* banner or dialog already shown */
  }
}

function drawTable() {
  const { key, dir } = state.sort;
  const rows = [...state.vehicles].sort((a, b) => {
    const x = a[key] ?? "", y = b[key] ?? "";
    return (x < y ? -1 : x > y ? 1 : 0) * dir;
  });
  const body = $("#vehicles tbody");
  body.replaceChildren(
    ...rows.map((v) => {
      const tr = document.createElement("tr");
      tr.dataset.vehicle = v.id;
      tr.className = `row-${v.state}${v.id === state.selected ? " selected" : ""}`;
      const cells = [
        v.id,
        v.state,
        v.isolated_actuator ?? "–",
        v.friction_estimate == null ? "–" : v.friction_estimate.toFixed(3),
        v.last_seen_at ? new Date(v.last_seen_at).toLocaleTimeString() : "never",
      ];
      cells.forEach((c, i) => {
        const td = document.createElement("td");
        td.textContent = c;
        if (i === 1) td.className = `state ${v.state}`;
        tr.append(td);
      });
      tr.addEventListener("click", () => select(v.id));
      return tr;
    }),
  );
  document.querySelectorAll("#vehicles th").forEach((th) => {
    th.classList.toggle("sorted", th.dataset.sort === key);
    th.classList.toggle("asc", th.dataset.sort === key && dir > 0);
  });
}

document.querySelectorAll("#vehicles th").forEach((th) =>
  th.addEventListener("click", () => {
    const k = th.dataset.sort;
    state.sort = { key: k, dir: state.sort.key === k ? -state.sort.dir : 1 };
    drawTable();
  }),
);

// A step of 1, 2 or 5 × 10^k metres giving about `n` grid lines across `span`.
function niceStep(span, n) {
  const raw = span / n, k = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * k).find((s) => s >= raw);
}

function drawMap() {
  const svg = $("#map");
  const pts = [];
  for (const h of state.history.values()) pts.push(...h.path.slice(-HISTORY));
  for (const v of state.vehicles) pts.push(...(v.config?.reference_path ?? []));
  if (!pts.length) return;
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const pad = 1;
  const x0 = Math.min(...xs) - pad, x1 = Math.max(...xs) + pad, y0 = Math.min(...ys) - pad, y1 = Math.max(...ys) + pad;
  const span = Math.max(x1 - x0, y1 - y0);
  // World y points up; SVG y points down: draw in (x, -y).
  svg.setAttribute("viewBox", `${x0} ${-y1} ${x1 - x0} ${y1 - y0}`);
  const ns = "http://www.w3.org/2000/svg";
  const el = (tag, attrs, text) => {
    const e = document.createElementNS(ns, tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text != null) e.textContent = text;
    return e;
  };
  const grid = [], paths = [], dots = [];
  // The metric grid, every `step` metres.
  const step = niceStep(span, 8), thin = span / 600;
  for (let gx = Math.ceil(x0 / step) * step; gx <= x1; gx += step) {
    grid.push(el("line", { x1: gx, y1: -y1, x2: gx, y2: -y0, class: "grid", "stroke-width": thin }));
  }
  for (let gy = Math.ceil(y0 / step) * step; gy <= y1; gy += step) {
    grid.push(el("line", { x1: x0, y1: -gy, x2: x1, y2: -gy, class: "grid", "stroke-width": thin }));
  }
  // The scale bar, bottom left: one grid step.
  const font = span / 28, sx = x0 + span / 30, sy = -y0 - span / 25;
  const bar = el("g", { class: "scale", id: "scale-bar" });
  bar.dataset.metres = step;
  bar.append(
    el("line", { x1: sx, y1: sy, x2: sx + step, y2: sy, "stroke-width": span / 150 }),
    el("text", { x: sx, y: sy - font * 0.4, "font-size": font, "stroke-width": font * 0.2 }, `${step} m`),
  );
  const r = span / 70;
  const placed = [];
  for (const v of state.vehicles) {
    const h = state.history.get(v.id);
    const colour = STATE_COLOUR[v.state] || "#888";
    const ref = v.config?.reference_path;
    if (ref && ref.length > 1) {
      const line = el("polyline", { points: ref.map((p) => `${p[0]},${-p[1]}`).join(" "), class: "reference", "stroke-width": thin * 2, "stroke-dasharray": `${span / 60} ${span / 90}` });
      line.dataset.vehicle = v.id;
      paths.push(line);
    }
    if (!h || !h.path.length) continue;
    paths.push(el("polyline", { points: h.path.map((p) => `${p[0]},${-p[1]}`).join(" "), stroke: colour, "stroke-width": thin * 3 }));
    const [x, y] = h.path[h.path.length - 1];
    const c = el("circle", { cx: x, cy: -y, r, fill: colour, "stroke-width": r / 4 });
    c.dataset.vehicle = v.id;
    c.dataset.state = v.state;
    c.addEventListener("click", () => select(v.id));
    dots.push(c);
    placed.push({ x: x - r * 1.25, y: -y - r * 1.25, width: r * 2.5, height: r * 2.5 });
  }
  svg.replaceChildren(...grid, ...paths, ...dots, bar);
  // Labels beside their dots, measured as drawn, on the side where they cover the fewest dots
  // and labels (none, wherever there is room).
  const overlaps = (a, b) => a.x < b.x + b.width && b.x < a.x + a.width && a.y < b.y + b.height && b.y < a.y + a.height;
  for (const c of dots) {
    const x = +c.getAttribute("cx"), y = +c.getAttribute("cy"), id = c.dataset.vehicle;
    const t = el("text", { x, y, "font-size": font, "stroke-width": font * 0.2 }, id);
    t.dataset.vehicle = id;
    svg.append(t);
    const b = t.getBBox();
    const w = b.width, hgt = b.height, lift = y - b.y; // baseline to the box's top
    const gap = r * 1.5;
    const sides = [];
    for (const d of [1, 2.5]) {
      sides.push([x + gap * d, y - hgt / 2], [x - gap * d - w, y - hgt / 2], [x - w / 2, y - gap * d - hgt], [x - w / 2, y + gap * d],
        [x + gap * d, y - gap * d - hgt], [x - gap * d - w, y - gap * d - hgt], [x + gap * d, y + gap * d], [x - gap * d - w, y + gap * d]);
    }
    const cost = ([lx, ly]) => placed.filter((p) => overlaps({ x: lx, y: ly, width: w, height: hgt }, p)).length;
    const best = sides.reduce((a, s) => (cost(s) < cost(a) ? s : a), sides[0]);
    t.setAttribute("x", best[0] - (b.x - x));
    t.setAttribute("y", best[1] + lift);
    placed.push({ x: best[0], y: best[1], width: w, height: hgt });
  }
}

function select(id) {
  state.selected = id;
  $("#vehicle").hidden = false;
  $("#vehicle-name").textContent = id;
  drawTable();
  prefill(id);
  drawVehicle();
  loadVehicleAlarms();
}

// The chart opens full: the server's recent points (about 10 s) before what this page saw.
async function prefill(id) {
  try {
    const r = await api(`/vehicles/${encodeURIComponent(id)}/residuals`);
    const h = state.history.get(id);
    if (!h || !r.points.length) return;
    const older = r.points.filter((p) => h.firstT == null || p.t < h.firstT);
    h.firstT = older.length ? older[0].t : h.firstT;
    h.residuals.unshift(...older.map((p) => p.residuals));
    h.thresholds.unshift(...older.map((p) => p.thresholds));
    $("#vehicle").dataset.prefilled = older.length;
    drawVehicle();
  } catch (_) {}
}

// Lines against the sample index, or against `opts.x` (one value per point) with a vertical
// marker at `opts.mark` (the raise).
function chart(canvas, series, dashed, opts = {}) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, m = 28;
  ctx.clearRect(0, 0, w, h);
  const all = [...series, ...dashed].flat().filter((v) => v != null && isFinite(v));
  const top = Math.max(1e-6, ...all) * 1.15;
  const n = Math.max(2, ...series.map((s) => s.length));
  const xs = opts.x;
  const x0 = xs ? xs[0] : 0, x1 = xs ? Math.max(xs[xs.length - 1], x0 + 1e-9) : n - 1;
  const Xv = (v) => m + ((v - x0) / (x1 - x0)) * (w - m - 8);
  const X = (i) => Xv(xs ? xs[i] : i), Y = (v) => h - 18 - (v / top) * (h - 28);
  ctx.strokeStyle = "#cbd5e1";
  ctx.fillStyle = "#6b7280";
  ctx.font = "11px system-ui";
  for (let k = 0; k <= 4; k++) {
    const v = (top * k) / 4;
    ctx.beginPath(); ctx.moveTo(m, Y(v)); ctx.lineTo(w - 8, Y(v)); ctx.stroke();
    ctx.fillText(v.toPrecision(2), 2, Y(v) + 4);
  }
  const draw = (s, colour, dash) => {
    ctx.setLineDash(dash ? [5, 4] : []);
    ctx.strokeStyle = colour;
    ctx.beginPath();
    s.forEach((v, i) => (v == null ? null : i ? ctx.lineTo(X(i), Y(v)) : ctx.moveTo(X(i), Y(v))));
    ctx.stroke();
  };
  series.forEach((s, j) => draw(s, LINE_COLOUR[j % 4], false));
  dashed.forEach((s, j) => draw(s, LINE_COLOUR[j % 4], true));
  ctx.setLineDash([]);
  if (opts.mark != null) {
    ctx.strokeStyle = "#dc2626";
    ctx.beginPath(); ctx.moveTo(Xv(opts.mark), 4); ctx.lineTo(Xv(opts.mark), h - 18); ctx.stroke();
    ctx.fillStyle = "#dc2626";
    ctx.fillText("raise", Xv(opts.mark) + 3, 12);
    ctx.fillStyle = "#6b7280";
  }
  if (xs) {
    for (const v of [x0, opts.mark ?? null, x1].filter((v) => v != null)) {
      ctx.fillText(`${(v - (opts.mark ?? 0)).toFixed(1)} s`, Xv(v) - 12, h - 4);
    }
  } else {
    ctx.fillText("older ← samples → now", w / 2 - 60, h - 4);
  }
}

// The flight recorder's trace of an alarm: residuals against thresholds, 10 s before the
// raise to 5 s after.
async function showTrace(a) {
  const d = $("#snapshot");
  const what = a.actuator ? `actuator ${a.actuator}` : a.kind.replace("_", " ");
  $("#snapshot-title").textContent = `${a.vehicle} · ${what}`;
  try {
    const detail = await api(`/alarms/${a.id}`);
    const tr = detail.trace;
    d.dataset.alarmId = a.id;
    d.dataset.points = tr ? tr.points.length : 0;
    d.dataset.complete = tr ? tr.complete : false;
    $("#snapshot-caption").textContent = tr
      ? `Residuals γ₁…γ₄ against thresholds δ (dashed), ${tr.points.length} points` +
        (tr.complete ? "" : " (the 5 s after the raise are still being recorded)")
      : "No trace: this alarm was not raised from residuals.";
    const c = $("#snapshot-chart");
    if (tr) {
      const xs = tr.points.map((p) => p.t);
      const res = [0, 1, 2, 3].map((j) => tr.points.map((p) => p.residuals[j]));
      const th = [0, 1, 2, 3].map((j) => tr.points.map((p) => p.thresholds[j]));
      chart(c, res, th, { x: xs, mark: tr.raised_t });
    } else {
      c.getContext("2d").clearRect(0, 0, c.width, c.height);
    }
    if (!d.open) d.showModal();
  } catch (err) {
    banner(`Trace failed: ${err.message}`);
  }
}

function drawVehicle() {
  const id = state.selected;
  if (!id) return;
  const v = state.vehicles.find((x) => x.id === id);
  const h = state.history.get(id);
  if (!v || !h) return;
  $("#lamps").replaceChildren(
    ...[0, 1, 2, 3].map((j) => {
      const on = v.residuals[j] > v.thresholds[j];
      const d = document.createElement("span");
      d.className = `lamp${on ? " on" : ""}`;
      d.dataset.lamp = j + 1;
      d.dataset.on = on;
      d.innerHTML = `<i></i>γ${j + 1} ${on ? "&gt;" : "≤"} δ`;
      return d;
    }),
  );
  const res = [0, 1, 2, 3].map((j) => h.residuals.map((r) => r[j]));
  const th = [0, 1, 2, 3].map((j) => h.thresholds.map((r) => r[j]));
  chart($("#residual-chart"), res, th);
  chart($("#friction-chart"), [h.friction.map((f) => f[0])], [h.friction.map((f) => f[1])]);
}

async function loadVehicleAlarms() {
  if (!state.selected) return;
  try {
    const r = await api(`/alarms?vehicle=${encodeURIComponent(state.selected)}&limit=50`);
    $("#vehicle-alarms").replaceChildren(...r.items.map((a) => alarmItem(a, false)));
  } catch (_) {}
}

// ---- alarms --------------------------------------------------------------

function filterQuery() {
  const q = new URLSearchParams();
  const v = $("#f-vehicle").value.trim(), k = $("#f-kind").value, s = $("#f-status").value;
  if (v) q.set("vehicle", v);
  if (k) q.set("kind", k);
  if (s) q.set("status", s);
  return q;
}

function matches(a) {
  const v = $("#f-vehicle").value.trim(), k = $("#f-kind").value, s = $("#f-status").value;
  if (v && a.vehicle !== v) return false;
  if (k && a.kind !== k) return false;
  if (s === "ACTIVE") return a.status.startsWith("ACTIVE");
  if (s === "CLEARED") return a.status.startsWith("CLEARED");
  return !s || a.status === s;
}

function alarmItem(a, withAck) {
  const li = document.createElement("li");
  li.className = a.status;
  Object.assign(li.dataset, { alarmId: a.id, vehicle: a.vehicle, kind: a.kind, actuator: a.actuator ?? "", status: a.status });
  const what = a.actuator ? `${a.kind.replace("_", " ")} · actuator ${a.actuator}` : a.kind.replace("_", " ");
  const t = a.raised_t == null ? "" : ` at t = ${a.raised_t.toFixed(2)} s`;
  li.innerHTML = `<strong></strong> <span class="what"></span><div class="meta"></div>`;
  li.querySelector("strong").textContent = a.vehicle;
  li.querySelector(".what").textContent = what;
  const acked = a.acked_by ? ` · acked by ${a.acked_by}${a.comment ? ` (“${a.comment}”)` : ""}` : "";
  li.querySelector(".meta").textContent = `${a.status}${t} · raised ${new Date(a.raised_at).toLocaleTimeString()}${acked}`;
  if (a.residuals) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "trace";
    b.textContent = "Residuals";
    b.addEventListener("click", () => showTrace(a));
    li.append(b);
  }
  if (withAck && !a.acked_at) {
    const f = document.createElement("form");
    f.className = "ack";
    f.innerHTML = `<input name="comment" placeholder="comment"><button type="submit">Acknowledge</button>`;
    f.addEventListener("submit", async (e) => {
      e.preventDefault();
      try {
        const done = await api(`/alarms/${a.id}/ack`, {
          method: "POST",
          body: JSON.stringify({ by: "dashboard", comment: f.comment.value || null }),
        });
        upsert(done);
      } catch (err) {
        banner(`Acknowledge failed: ${err.message}`);
      }
    });
    li.append(f);
  }
  return li;
}

function drawAlarms(freshId) {
  const items = [...state.alarms.values()].filter(matches).sort((a, b) => b.id - a.id);
  $("#alarms").replaceChildren(
    ...items.map((a) => {
      const li = alarmItem(a, true);
      if (a.id === freshId) li.classList.add("fresh");
      return li;
    }),
  );
}

function upsert(a) {
  state.alarms.set(a.id, a);
  drawAlarms(a.id);
  if (a.vehicle === state.selected) loadVehicleAlarms();
}

async function reloadAlarms(older = false) {
  const q = filterQuery();
  q.set("limit", "25");
  if (older && state.cursor) q.set("cursor", state.cursor);
  try {
    const r = await api(`/alarms?${q}`);
    if (!older) state.alarms.clear();
    r.items.forEach((a) => state.alarms.set(a.id, a));
    state.cursor = r.next_cursor;
    $("#older").hidden = !r.next_cursor;
    drawAlarms();
  } catch (_) {}
}

$("#older").addEventListener("click", () => reloadAlarms(true));
$("#filters").addEventListener("input", () => reloadAlarms());
$("#filters").addEventListener("submit", (e) => e.preventDefault());

function connectAlarms() {
  if (state.ws) state.ws.onclose = null, state.ws.close();
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = new URLSearchParams();
  if (state.lastSeq != null) q.set("since_seq", state.lastSeq);
  if (state.token) q.set("access_token", state.token);
  const ws = new WebSocket(`${proto}//${location.host}/api/v1/alarms/stream?${q}`);
  state.ws = ws;
  ws.onopen = () => { $("#live").textContent = "live"; $("#live").classList.add("on"); };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === "hello" && state.lastSeq == null) state.lastSeq = msg.last_seq;
    if (msg.type === "alarm") {
      state.lastSeq = msg.seq;
      upsert(msg.alarm);
    }
  };
  ws.onclose = () => {
    $("#live").textContent = "reconnecting";
    $("#live").classList.remove("on");
    // Reconnect by itself, resuming after the last event seen.
    setTimeout(connectAlarms, 1000);
  };
}

// ---- start ---------------------------------------------------------------

// The alarm filters offer what the server's description says the history takes: the alarm
// domain is defined once, on the server.
async function loadFilterChoices() {
  const r = await fetch("/openapi.json");
  if (!r.ok) return;
  const spec = await r.json();
  const params = spec.paths["/api/v1/alarms"].get.parameters;
  const resolve = (s) => (s && s.$ref ? spec.components.schemas[s.$ref.split("/").pop()] : s);
  for (const [name, select] of [["kind", "#f-kind"], ["status", "#f-status"]]) {
    const p = params.find((x) => x.name === name);
    for (const v of (p && resolve(p.schema)?.enum) || []) {
      const o = document.createElement("option");
      o.textContent = v;
      $(select).append(o);
    }
  }
}

if (state.token) $("#logout").hidden = false;
loadFilterChoices();
reloadAlarms();
connectAlarms();
pollVehicles();
setInterval(pollVehicles, 500);
setInterval(() => state.selected && loadVehicleAlarms(), 3000);
