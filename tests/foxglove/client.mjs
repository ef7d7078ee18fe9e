// A Foxglove client, as Foxglove's own code speaks the protocol (@foxglove/ws-protocol):
// connect to ugv-fdi's /foxglove, subscribe to one vehicle's residuals and to /alarms, check
// each message against its channel's advertised JSON Schema, and print what arrived as JSON
// lines. Exits 0 once `residuals` messages and one raised alarm have arrived.
//
//   node client.mjs ws://HOST:PORT/foxglove TOKEN VEHICLE RESIDUALS
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;

const [url, token, vehicle, wanted] = process.argv.slice(2);
const out = (o) => process.stdout.write(JSON.stringify(o) + "\n");
const fail = (why) => {
  out({ kind: "error", why });
  process.exit(1);
};
setTimeout(() => fail("timed out"), 60_000);

// The value matches the schema: types, required fields, enums, nested objects and arrays.
function check(schema, v, path) {
  const types = [].concat(schema.type ?? []);
  const typeOf = (x) =>
    x === null ? "null" : Array.isArray(x) ? "array" : Number.isInteger(x) ? "integer" : typeof x;
  const t = typeOf(v);
  if (types.length && !types.includes(t) && !(t === "integer" && types.includes("number"))) {
    throw new Error(`${path}: ${t}, the schema says ${types}`);
  }
  if (schema.enum && !schema.enum.includes(v)) throw new Error(`${path}: ${v} not in ${schema.enum}`);
  if (t === "object") {
    for (const r of schema.required ?? []) if (!(r in v)) throw new Error(`${path}: no ${r}`);
    for (const [k, s] of Object.entries(schema.properties ?? {})) if (k in v) check(s, v[k], `${path}.${k}`);
  }
  if (t === "array" && schema.items) v.forEach((x, i) => check(schema.items, x, `${path}[${i}]`));
}

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL], {
  headers: { Authorization: `Bearer ${token}` },
});
const client = new FoxgloveClient({ ws });
const channels = new Map();
const subscriptions = new Map();
let residuals = 0;
let raised = false;

client.on("error", (e) => fail(String(e)));
client.on("close", (e) => fail(`closed ${e.code} ${e.reason}`));
client.on("serverInfo", (info) => out({ kind: "serverInfo", name: info.name, protocol: ws.protocol }));
client.on("advertise", (list) => {
  for (const c of list) {
    if (c.encoding !== "json" || c.schemaEncoding !== "jsonschema") fail(`channel ${c.topic}: ${c.encoding}`);
    channels.set(c.id, { ...c, parsed: JSON.parse(c.schema) });
    if (c.topic === `/ugv/${vehicle}/residuals` || c.topic === "/alarms") {
      subscriptions.set(client.subscribe(c.id), c.id);
      out({ kind: "subscribed", topic: c.topic });
    }
  }
});
client.on("unadvertise", (ids) => out({ kind: "unadvertise", ids }));
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const c = channels.get(subscriptions.get(subscriptionId));
  if (!c) fail(`a message for subscription ${subscriptionId}`);
  const v = JSON.parse(new TextDecoder().decode(data));
  try {
    check(c.parsed, v, c.topic);
  } catch (e) {
    fail(String(e));
  }
  if (c.topic === "/alarms") {
    out({ kind: "alarm", event: v.event, vehicle: v.alarm.vehicle, actuator: v.alarm.actuator });
    raised ||= v.event === "raised";
  } else {
    residuals += 1;
    if (residuals <= 3 || residuals % 50 === 0) out({ kind: "residuals", t: v.t, state: v.state, ns: String(timestamp) });
  }
  if (residuals >= Number(wanted) && raised) {
    out({ kind: "done", residuals });
    process.exit(0);
  }
});
