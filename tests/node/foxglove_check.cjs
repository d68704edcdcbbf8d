// Drives `r4 foxglove` with Foxglove's own protocol client (npm @foxglove/ws-protocol) and
// decodes what it receives with Foxglove's own ROS 2 message parsers (@foxglove/rosmsg,
// @foxglove/rosmsg2-serialization).
//
// Usage: node foxglove_check.cjs ws://HOST:PORT NAMESPACE SWAP_TO|--read-only [SUBPROTOCOL]
//
// SUBPROTOCOL is the one the socket offers: the client's own (FoxgloveClient.SUPPORTED_SUBPROTOCOL,
// foxglove.websocket.v1) unless given, e.g. foxglove.sdk.v1 (the name the foxglove SDK uses).
//
// Prints one JSON object: the subprotocol the server chose, the advertised channels and services,
// per topic the number of messages and the first one decoded by its advertised schema, the
// answer of /NS/status and /NS/swap, /NS/stop and /NS/reset, and the parameter round trips (all
// gains; feedforward.kp set and read back; an out of bounds value, its error status and the
// value after it). The caller judges the figures.

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const [url, ns, swapTo, offered] = process.argv.slice(2);
const out = { channels: {}, services: [], messages: {}, first: {}, statuses: [], safety_events: [] };
const fail = (why) => {
  out.error = String(why);
  console.log(JSON.stringify(out));
  process.exit(1);
};
setTimeout(() => fail("timed out after 60 s"), 60_000);

const ws = new WebSocket(url, [offered || FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
client.on("error", (e) => fail(`client error: ${e && e.message}`));
client.on("serverInfo", (info) => {
  out.subprotocol = ws.protocol;
  out.capabilities = info.capabilities;
  check();
});
client.on("close", () => {});

const readers = new Map(); // subscription id -> { topic, reader }
const waiters = [];
const waitFor = (what, pred) =>
  new Promise((resolve) => waiters.push({ what, pred, resolve }));
const check = () => {
  for (let i = waiters.length - 1; i >= 0; i--) {
    const v = waiters[i].pred();
    if (v !== undefined) {
      waiters[i].resolve(v);
      waiters.splice(i, 1);
    }
  }
};
const plain = (v) => {
  if (typeof v === "bigint") return Number(v);
  if (ArrayBuffer.isView(v)) return Array.from(v, plain);
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") {
    const o = {};
    for (const [k, x] of Object.entries(v)) o[k] = plain(x);
    return o;
  }
  return v;
};
const text = (bytes) => Buffer.from(bytes.filter((b) => b !== 0)).toString("utf8");

client.on("advertise", (channels) => {
  for (const c of channels) {
    // the safety stops share /NS/events with the gain changes, under a schema of their own
    const safety = c.schemaName.endsWith("SafetyEvent");
    const key = safety ? `${c.topic}#safety` : c.topic;
    out.channels[key] = { encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding };
    const defs = parse(c.schema, { ros2: true });
    const id = client.subscribe(c.id);
    readers.set(id, { topic: key, safety, reader: new MessageReader(defs) });
  }
  check();
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const r = readers.get(subscriptionId);
  if (!r) return;
  const msg = r.reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  out.messages[r.topic] = (out.messages[r.topic] || 0) + 1;
  if (r.safety) {
    const m = plain(msg);
    m.kind_name = text(m.kind_name);
    m.text = text(m.text);
    out.safety_events.push(m);
  }
  if (!out.first[r.topic]) {
    const m = plain(msg);
    for (const k of ["active", "controller", "key", "origin"]) {
      if (Array.isArray(m[k])) m[k] = text(m[k]);
    }
    // the large arrays are not needed to judge the decoding
    delete m.controllers;
    out.first[r.topic] = { timestamp_ns: Number(timestamp), ...m };
  }
  check();
});
let services = [];
client.on("advertiseServices", (s) => {
  services = services.concat(s);
  out.services = services.map((x) => x.name);
  check();
});
const responses = new Map();
client.on("serviceCallResponse", (r) => {
  responses.set(r.callId, { ok: true, body: JSON.parse(Buffer.from(r.data.buffer, r.data.byteOffset, r.data.byteLength).toString("utf8")) });
  check();
});
client.on("serviceCallFailure", (r) => {
  responses.set(r.callId, { ok: false, message: r.message });
  check();
});
const paramAnswers = new Map();
client.on("parameterValues", ({ parameters, id }) => {
  if (id) paramAnswers.set(id, parameters);
  check();
});
client.on("status", (s) => {
  out.statuses.push({ level: s.level, message: s.message });
  check();
});

let callId = 0;
const call = async (name, body) => {
  const svc = await waitFor(`service ${name}`, () => services.find((s) => s.name === name));
  const id = ++callId;
  const data = new TextEncoder().encode(JSON.stringify(body));
  client.sendServiceCallRequest({ serviceId: svc.id, callId: id, encoding: "json", data: new DataView(data.buffer) });
  return waitFor(`answer of ${name}`, () => responses.get(id));
};
const params = (id, send) => {
  send();
  return waitFor(`parameters ${id}`, () => paramAnswers.get(id));
};
const valueOf = (list, name) => (list.find((p) => p.name === name) || {}).value;

(async () => {
  const want = ["state", "reference", "command", "driver_status", "events"].map((s) => `/${ns}/${s}`);
  await waitFor("the channels", () => (want.every((t) => out.channels[t]) ? true : undefined));
  await waitFor("per-tick messages", () =>
    ["state", "reference", "command", "driver_status"].every((s) => (out.messages[`/${ns}/${s}`] || 0) >= 3) ? true : undefined,
  );
  if (swapTo === "--read-only") {
    // channels only: give services a moment to be advertised, were there any
    await new Promise((r) => setTimeout(r, 1000));
    console.log(JSON.stringify(out));
    process.exit(0);
  }
  const svc = (s) => `/${ns}/${s}`;
  out.status = await call(svc("status"), {});
  // A refusal of timing (the candidate's standby commands had not reached the driver's gate
  // window yet, on a loaded machine) is asked again, as the Rust tests' swap helper does;
  // any other answer is the one judged.
  out.swap_retries = [];
  for (;;) {
    out.swap = await call(svc("swap"), { name: swapTo });
    const m = out.swap.message || "";
    const timing = ["sent no standby command", "not healthy", "had commands rejected"].some((t) => m.includes(t));
    if (out.swap.ok || !timing || out.swap_retries.length >= 30) break;
    out.swap_retries.push(m);
    await new Promise((r) => setTimeout(r, 300));
  }
  out.swap_unknown = await call(svc("swap"), { name: "nobody" });
  const all = await params("all", () => client.getParameters([], "all"));
  out.parameters = all.map((p) => p.name);
  out.kp_before = valueOf(all, "feedforward.kp");
  const set = await params("set", () => client.setParameters([{ name: "feedforward.kp", value: 9000.0 }], "set"));
  out.kp_set_answer = valueOf(set, "feedforward.kp");
  const got = await params("get", () => client.getParameters(["feedforward.kp"], "get"));
  out.kp_read_back = valueOf(got, "feedforward.kp");
  const errorsBefore = out.statuses.length;
  const bad = await params("bad", () => client.setParameters([{ name: "feedforward.kp", value: 1e9 }], "bad"));
  out.kp_bad_answer = valueOf(bad, "feedforward.kp");
  await waitFor("the error status", () => (out.statuses.length > errorsBefore ? true : undefined));
  out.bad_status = out.statuses[out.statuses.length - 1];
  const after = await params("after", () => client.getParameters(["feedforward.kp"], "after"));
  out.kp_after_bad = valueOf(after, "feedforward.kp");
  // the change made here comes back as an event on /NS/events
  await waitFor("the gain change event", () => (out.first[`/${ns}/events`] ? true : undefined));
  // the safety supervisor's operator stop and its reset, last (a stop ends the motion)
  out.stop_bad = await call(svc("stop"), { category: 5 });
  out.stop = await call(svc("stop"), { category: 2 });
  out.status_stopped = await call(svc("status"), {});
  out.reset = await call(svc("reset"), {});
  // both as live events, told by the driver's statuses
  await waitFor("the stop and reset events", () => (out.safety_events.length >= 2 ? true : undefined));
  console.log(JSON.stringify(out));
  client.close();
  process.exit(0);
})().catch(fail);
