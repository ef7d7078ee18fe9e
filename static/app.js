// ugv-fdi dashboard: plain ES modules, only the public REST and WebSocket API. The fleet comes
// from the live fleet stream (/fleet/stream: the summary, every state change, positions every
// few seconds, and status deltas for the rows on screen) and from paged requests for the table:
// nothing polls the whole fleet.

import { FleetMap } from "/map.js";

const $ = (s) => document.querySelector(s);
const PAGE = 50; // table rows a page: the DOM holds at most this many
const state = {
  token: sessionStorage.getItem("ugv-fdi-token") || "",
  summary: null,
  rows: [], // the table's page: statuses from GET /vehicles, updated by the stream's deltas
  details: new Map(), // id -> the latest status seen (page rows and the selected vehicle)
  history: new Map(), // the selected vehicle: { path, residuals, thresholds, friction }
  selected: null,
  filter: new Set(), // states picked on the tiles; empty: all
  pages: [null], // the cursor of each page visited
  page: 0,
  fleetWs: null,
  fleetSeq: null,
  alarms: new Map(), // id -> alarm (the list shown)
  alarmsPaged: 0, // alarms the operator paged to with "Older alarms"
  cursor: null,
  lastSeq: null,
  ws: null,
  me: null, // GET /whoami: the signed-in token's name, role and scope
};
const ROLES = ["viewer", "operator", "admin"];
// What the role cannot do is not offered: the server refuses it anyway (403).
const can = (role) => !!state.me && ROLES.indexOf(state.me.role) >= ROLES.indexOf(role);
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
  start();
});
$("#logout").addEventListener("click", () => askToken("Enter another operator token."));

async function api(path, opts = {}) {
  const headers = Object.assign({ "content-type": "application/json" }, opts.headers || {});
  const sent = state.token;
  if (sent) headers.authorization = `Bearer ${sent}`;
  let r;
  try {
    r = await fetch(`/api/v1${path}`, { ...opts, headers });
  } catch (e) {
    banner("The server is unreachable; retrying…");
    throw e;
  }
  if (r.status === 401) {
    // An answer to a request sent before the operator signed in says nothing of the new token.
    if (sent === state.token) askToken("The token is missing, wrong, revoked or expired.");
    throw new Error("auth 401");
  }
  if (r.status === 403) {
    // The role falls short: the server says which role it takes.
    const p = await r.json().catch(() => ({}));
    banner(`Refused: ${p.detail || "this token may not do that"}`);
    throw new Error(p.detail || "forbidden");
  }
  if (!r.ok) {
    const p = await r.json().catch(() => ({}));
    throw new Error(p.detail || `HTTP ${r.status}`);
  }
  banner("");
  return r.status === 204 ? null : r.json();
}

// ---- fleet ---------------------------------------------------------------

const map = new FleetMap($("#map"), $("#map-tip"), STATE_COLOUR, (id) => select(id));
map.visible = (v) => !state.filter.size || state.filter.has(v.state);
window.ugvFdiMap = map; // for a look from the console (and the browser tests)
window.ugvFdiApi = (path, opts) => api(path, opts); // the page's own requests, from the console
$("#map-fit").addEventListener("click", () => map.fit());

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
  if (v.id === state.selected) map.trail = h.path;
}

function drawSummary() {
  const s = state.summary;
  if (!s) return;
  for (const b of document.querySelectorAll("#tiles .tile")) {
    const k = b.dataset.state;
    const n = k ? s.states[k] : s.vehicles;
    b.querySelector(".count").textContent = n;
    b.classList.toggle("nonzero", n > 0);
    b.setAttribute("aria-pressed", k ? state.filter.has(k) : !state.filter.size);
  }
  const faults = s.states.fault + s.states.unisolated;
  $("#summary").textContent = `${s.vehicles} vehicles · ${faults} in fault · ${s.states.stale} stale`;
  const o = s.oldest_unacknowledged;
  $("#oldest").textContent = o
    ? `Oldest unacknowledged alarm: ${o.vehicle} · ${o.actuator ? `actuator ${o.actuator}` : o.kind.replace("_", " ")} · raised ${new Date(o.raised_at).toLocaleString()}`
    : "No unacknowledged alarm.";
  $("#oldest").dataset.alarmId = o ? o.id : "";
}

for (const b of document.querySelectorAll("#tiles .tile")) {
  b.addEventListener("click", () => {
    const k = b.dataset.state;
    if (!k) state.filter.clear();
    else if (state.filter.has(k)) state.filter.delete(k);
    else state.filter.add(k);
    drawSummary();
    firstPage();
    map.redraw();
  });
}

function listQuery() {
  const q = new URLSearchParams({ sort: $("#sort").value, limit: PAGE });
  for (const k of state.filter) q.append("state", k);
  const prefix = $("#search").value.trim();
  if (prefix) q.set("q", prefix);
  const c = state.pages[state.page];
  if (c) q.set("cursor", c);
  return q;
}

// The page on screen, again: at most twice a second, however many changes call for it.
let reloading = null, reloadAgain = false;
function reloadPage() {
  if (reloading) {
    reloadAgain = true;
    return;
  }
  reloading = (async () => {
    try {
      const r = await api(`/vehicles?${listQuery()}`);
      state.rows = r.items;
      for (const v of r.items) state.details.set(v.id, v);
      state.pages.length = state.page + 1;
      if (r.next_cursor) state.pages.push(r.next_cursor);
      const from = r.items.length ? state.page * PAGE + 1 : 0;
      $("#page-info").textContent = `${from}–${state.page * PAGE + r.items.length} of ${r.total}`;
      $("#prev").disabled = state.page === 0;
      $("#next").disabled = !r.next_cursor;
      map.paths = r.items.filter((v) => v.config?.reference_path?.length > 1).map((v) => ({ id: v.id, points: v.config.reference_path }));
      drawTable();
      map.redraw();
      subscribe();
    } catch (_) {
      /* banner or dialog already shown */
    }
    await new Promise((ok) => setTimeout(ok, 500));
    reloading = null;
    if (reloadAgain) {
      reloadAgain = false;
      reloadPage();
    }
  })();
}

function firstPage() {
  state.pages = [null];
  state.page = 0;
  reloadPage();
}

$("#prev").addEventListener("click", () => { state.page = Math.max(0, state.page - 1); reloadPage(); });
$("#next").addEventListener("click", () => { if (state.pages[state.page + 1]) { state.page++; reloadPage(); } });
$("#sort").addEventListener("change", firstPage);
let searchTimer = null;
$("#search").addEventListener("input", () => { clearTimeout(searchTimer); searchTimer = setTimeout(firstPage, 200); });
$("#table-tools").addEventListener("submit", (e) => e.preventDefault());

function cells(v) {
  return [
    v.id,
    v.state,
    v.isolated_actuator ?? "–",
    v.friction_estimate == null ? "–" : v.friction_estimate.toFixed(3),
    v.last_seen_at ? new Date(v.last_seen_at).toLocaleTimeString() : "never",
  ];
}

function drawTable() {
  $("#vehicles tbody").replaceChildren(
    ...state.rows.map((row) => {
      const v = state.details.get(row.id) || row;
      const tr = document.createElement("tr");
      tr.dataset.vehicle = v.id;
      tr.dataset.service = v.service || "in_service";
      tr.className = `row-${v.state}${v.id === state.selected ? " selected" : ""}${v.service === "maintenance" ? " maintenance" : ""}`;
      cells(v).forEach((c, i) => {
        const td = document.createElement("td");
        td.textContent = c;
        if (i === 1) td.className = `state ${v.state}`;
        tr.append(td);
      });
      // Rows are reachable from the keyboard: Tab to one, Enter or Space to open it.
      tr.tabIndex = 0;
      tr.addEventListener("click", () => select(v.id));
      tr.addEventListener("keydown", (e) => {
        if (e.key === "Enter" || e.key === " ") {
          e.preventDefault();
          select(v.id);
          // The table was drawn again: keep the focus on the row.
          document.querySelector(`#vehicles tr[data-vehicle="${CSS.escape(v.id)}"]`)?.focus();
        }
      });
      return tr;
    }),
  );
}

// A row's cells from a delta, in place.
function drawRow(v) {
  const tr = document.querySelector(`#vehicles tr[data-vehicle="${CSS.escape(v.id)}"]`);
  if (!tr) return;
  tr.className = `row-${v.state}${v.id === state.selected ? " selected" : ""}${v.service === "maintenance" ? " maintenance" : ""}`;
  cells(v).forEach((c, i) => {
    const td = tr.children[i];
    if (td.textContent !== String(c)) td.textContent = c;
    if (i === 1) td.className = `state ${v.state}`;
  });
}

// The stream follows the page's rows and the selected vehicle.
function subscribe() {
  const ws = state.fleetWs;
  if (!ws || ws.readyState !== WebSocket.OPEN) return;
  const ids = state.rows.map((v) => v.id);
  ws.send(JSON.stringify({ type: "subscribe", fleet: true, ids, interval_ms: 2000, focus: state.selected }));
}

function onFleet(msg) {
  if (msg.type === "summary") {
    state.summary = msg.summary;
    drawSummary();
    reloadPage();
  } else if (msg.type === "states") {
    if (msg.reset) for (const v of map.vehicles.values()) v.unconfirmed = true;
    for (const c of msg.changes) {
      if (c.state == null) {
        map.vehicles.delete(c.id);
        continue;
      }
      const v = map.vehicles.get(c.id) || { x: null, y: null };
      Object.assign(v, { state: c.state, actuator: c.isolated_actuator, unconfirmed: false });
      map.vehicles.set(c.id, v);
    }
    if (msg.reset) for (const [id, v] of map.vehicles) if (v.unconfirmed) map.vehicles.delete(id);
    state.fleetSeq = msg.seq;
    // A state change can reorder the table without changing the counts.
    if (!msg.reset && msg.changes.length) reloadPage();
    map.redraw();
  } else if (msg.type === "positions") {
    for (const [id, x, y, th] of msg.items) {
      const v = map.vehicles.get(id);
      if (v) Object.assign(v, { x, y, th });
    }
    map.redraw();
  } else if (msg.type === "vehicles") {
    for (const d of msg.items) {
      const v = Object.assign(state.details.get(d.id) || {}, d);
      state.details.set(d.id, v);
      drawRow(v);
      if (d.id === state.selected) {
        remember(v);
        drawVehicle();
      }
    }
  }
}

// A WebSocket of the API, with the token in the query (a browser cannot set its headers).
function openSocket(path, params) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = new URLSearchParams(params);
  if (state.token) q.set("access_token", state.token);
  return new WebSocket(`${proto}//${location.host}/api/v1${path}?${q}`);
}

function connectFleet() {
  if (state.fleetWs) state.fleetWs.onclose = null, state.fleetWs.close();
  const ws = openSocket("/fleet/stream", state.fleetSeq != null ? { since: state.fleetSeq } : {});
  state.fleetWs = ws;
  ws.onopen = () => subscribe();
  ws.onmessage = (m) => onFleet(JSON.parse(m.data));
  ws.onclose = () => {
    // Back once the server answers (the request shows the banner or the token dialog).
    setTimeout(async () => {
      try {
        state.summary = await api("/fleet/summary");
        drawSummary();
        connectFleet();
      } catch (_) {
        ws.onclose();
      }
    }, 1000);
  };
}

function drawService(v) {
  const s = v.service || "in_service";
  $("#service-state").textContent = s.replace("_", " ");
  $("#vehicle").dataset.service = s;
  const b = $("#maintenance");
  b.hidden = !can("operator");
  b.textContent = s === "maintenance" ? "Back in service" : "Put in maintenance";
  b.dataset.next = s === "maintenance" ? "in_service" : "maintenance";
}

$("#maintenance").addEventListener("click", async () => {
  const id = state.selected, b = $("#maintenance");
  try {
    await api(`/vehicles/${encodeURIComponent(id)}/service`, {
      method: "PUT",
      body: JSON.stringify({ state: b.dataset.next, comment: "from the dashboard" }),
    });
    const v = await api(`/vehicles/${encodeURIComponent(id)}`);
    state.details.set(id, Object.assign(state.details.get(id) || {}, v));
    drawService(v);
    reloadPage();
  } catch (err) {
    banner(`Service state failed: ${err.message}`);
  }
});

function select(id) {
  state.selected = id;
  $("#vehicle").hidden = false;
  $("#vehicle-name").textContent = id;
  map.selected = id;
  map.trail = state.history.get(id)?.path || [];
  drawTable();
  map.redraw();
  subscribe();
  api(`/vehicles/${encodeURIComponent(id)}`)
    .then((v) => {
      state.details.set(id, Object.assign(state.details.get(id) || {}, v));
      remember(state.details.get(id));
      drawService(v);
      prefill(id);
      drawVehicle();
    })
    .catch(() => {});
  loadVehicleAlarms();
  loadFrictionHistory(id);
}

// The friction history's sparkline: a point a minute of streaming, the last 1,000 minutes.
async function loadFrictionHistory(id) {
  const since = new Date(Date.now() - 1000 * 60 * 1000).toISOString();
  const c = $("#friction-history");
  try {
    const r = await api(`/vehicles/${encodeURIComponent(id)}/friction?since=${since}&limit=1000`);
    if (state.selected !== id) return;
    c.dataset.points = r.items.length;
    const est = r.items.map((p) => p.estimate ?? p.nominal);
    chart(c, [est], [r.items.map((p) => p.nominal)]);
  } catch (_) {
    c.dataset.points = 0;
  }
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
    $("#snapshot-story").replaceChildren(
      ...(detail.events || []).filter((e) => e.event !== "updated").map((e) => {
        const li = document.createElement("li");
        li.dataset.event = e.event;
        const who = e.by ? ` by ${e.by}` : "";
        const text = e.text ? `: “${e.text}”` : e.event === "assigned" ? ` to ${e.assignee ?? "no one"}` : "";
        li.textContent = `${e.event}${who}${text}${e.at ? ` · ${new Date(e.at).toLocaleTimeString()}` : ""}`;
        return li;
      }),
    );
    if (!d.open) d.showModal();
  } catch (err) {
    banner(`Trace failed: ${err.message}`);
  }
}

function drawVehicle() {
  const id = state.selected;
  if (!id) return;
  const v = state.details.get(id);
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

// A fault's size as an operator reads it: "−0.35 ± 0.03 N·m".
function magnitudeText(m) {
  const sign = m.torque < 0 ? "\u2212" : "+";
  return `${sign}${Math.abs(m.torque).toFixed(2)} ± ${m.std.toFixed(2)} N·m`;
}

function alarmItem(a, withAck) {
  const li = document.createElement("li");
  li.className = a.status;
  Object.assign(li.dataset, { alarmId: a.id, vehicle: a.vehicle, kind: a.kind, actuator: a.actuator ?? "", status: a.status });
  let what = a.actuator ? `${a.kind.replace("_", " ")} · actuator ${a.actuator}` : a.kind.replace("_", " ");
  if (a.actuator && a.magnitude) what += `: ${magnitudeText(a.magnitude)}`;
  if (a.confidence != null) what += ` (confidence ${a.confidence.toFixed(2)})`;
  const t = a.raised_t == null ? "" : ` at t = ${a.raised_t.toFixed(2)} s`;
  li.innerHTML = `<strong></strong> <span class="what"></span><div class="meta"></div>`;
  li.querySelector("strong").textContent = a.vehicle;
  li.querySelector(".what").textContent = what;
  const acked = a.acked_by ? ` · acked by ${a.acked_by}${a.comment ? ` (“${a.comment}”)` : ""}` : "";
  const on = a.assignee ? ` · on it: ${a.assignee}` : "";
  const quiet = a.silenced_by ? ` · silenced (${a.silenced_by.maintenance ? "maintenance" : `silence ${a.silenced_by.silence}`}, ${a.silenced_by.by})` : "";
  li.querySelector(".meta").textContent = `${a.status}${t} · raised ${new Date(a.raised_at).toLocaleTimeString()}${acked}${on}${quiet}`;
  if (a.silenced_by) li.classList.add("silenced");
  if (a.residuals || withAck) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "trace";
    b.textContent = a.residuals ? "Residuals" : "Story";
    b.addEventListener("click", () => showTrace(a));
    li.append(b);
  }
  if (withAck && !a.acked_at && can("operator")) {
    const f = document.createElement("form");
    f.className = "ack";
    f.innerHTML = `<input name="comment" placeholder="comment"><button type="submit">Acknowledge</button>`;
    f.addEventListener("submit", async (e) => {
      e.preventDefault();
      try {
        // `by` is the token's name: the server says who.
        const done = await api(`/alarms/${a.id}/ack`, {
          method: "POST",
          body: JSON.stringify({ comment: f.comment.value || null }),
        });
        upsert(done);
      } catch (err) {
        banner(`Acknowledge failed: ${err.message}`);
      }
    });
    li.append(f);
  }
  if (withAck && can("operator")) {
    const f = document.createElement("form");
    f.className = "note";
    f.innerHTML = `<input name="text" placeholder="note" required><button type="submit">Add note</button><button type="button" class="take">Take it</button>`;
    f.addEventListener("submit", async (e) => {
      e.preventDefault();
      try {
        upsert(await api(`/alarms/${a.id}/notes`, { method: "POST", body: JSON.stringify({ text: f.text.value }) }));
      } catch (err) {
        banner(`Note failed: ${err.message}`);
      }
    });
    f.querySelector(".take").addEventListener("click", async () => {
      try {
        upsert(await api(`/alarms/${a.id}/assignee`, { method: "PUT", body: JSON.stringify({ name: state.me.name }) }));
      } catch (err) {
        banner(`Assign failed: ${err.message}`);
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

// The list keeps the newest alarms it was sent live, so that a storm of them does not grow the
// page without bound: the older ones are a click away ("Older alarms").
const ALARMS_SHOWN = 100;
function upsert(a) {
  state.alarms.set(a.id, a);
  const cap = Math.max(ALARMS_SHOWN, state.alarmsPaged);
  if (state.alarms.size > cap) {
    const ids = [...state.alarms.keys()].sort((x, y) => y - x);
    for (const id of ids.slice(cap)) state.alarms.delete(id);
    state.cursor = String(ids[cap - 1]);
    $("#older").hidden = false;
  }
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
    // What the operator paged to stays until the filters change.
    state.alarmsPaged = older ? state.alarms.size : 0;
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
  const ws = openSocket("/alarms/stream", state.lastSeq != null ? { since_seq: state.lastSeq } : {});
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

// ---- silences -------------------------------------------------------------

async function loadSilences() {
  try {
    const r = await api("/silences");
    $("#silence-list").replaceChildren(
      ...r.items.map((s) => {
        const li = document.createElement("li");
        li.dataset.silenceId = s.id;
        const what = [s.vehicle, s.kind, s.actuator && `actuator ${s.actuator}`].filter(Boolean).join(" · ");
        li.innerHTML = `<strong></strong><div class="meta"></div>`;
        li.querySelector("strong").textContent = what;
        li.querySelector(".meta").textContent = `until ${new Date(s.ends_at).toLocaleString()} · by ${s.created_by} · ${s.comment}`;
        if (can("operator")) {
          const b = document.createElement("button");
          b.type = "button";
          b.textContent = "End";
          b.addEventListener("click", async () => {
            try {
              await api(`/silences/${s.id}`, { method: "DELETE" });
              loadSilences();
              reloadAlarms();
            } catch (err) {
              banner(`Ending the silence failed: ${err.message}`);
            }
          });
          li.append(b);
        }
        return li;
      }),
    );
  } catch (_) {}
}

$("#silence-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  const f = e.target;
  const ends = new Date(Date.now() + Number(f.hours.value) * 3600e3).toISOString();
  try {
    await api("/silences", { method: "POST", body: JSON.stringify({ vehicle: f.vehicle.value.trim(), ends_at: ends, comment: f.comment.value }) });
    f.reset();
    loadSilences();
    reloadAlarms();
  } catch (err) {
    banner(`Silence failed: ${err.message}`);
  }
});

// Who the token is: its name and role in the header, and what it may do offered.
async function loadMe() {
  state.me = await api("/whoami");
  const m = state.me;
  $("#whoami").textContent = `${m.name} · ${m.role}${m.vehicles ? ` · ${m.vehicles}*` : ""}`;
  document.body.dataset.role = m.role;
  $("#silence-form").hidden = !can("operator");
}

// The tiles and the map at once, then the table and the live streams.
async function start() {
  try {
    await loadMe();
    state.summary = await api("/fleet/summary");
    drawSummary();
  } catch (_) {
    return; // the token dialog is open; signing in starts again
  }
  drawAlarms();
  loadSilences();
  firstPage();
  connectFleet();
}

if (state.token) $("#logout").hidden = false;
loadFilterChoices();
reloadAlarms();
connectAlarms();
start();
setInterval(() => state.selected && loadVehicleAlarms(), 3000);
setInterval(() => state.me && loadSilences(), 10000);
