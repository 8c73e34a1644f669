// A Foxglove viewer as Foxglove's own client library connects: subscribes to every channel the server advertises and
// decodes each message with the protobuf schema the server sends (protobufjs), as Foxglove does.
//
//   node client.js URL OUT.json SECONDS [--stall]
//
// Writes, per topic: the schema, the number of messages decoded, and each one's fields (bytes as base64).
// --stall: connect and subscribe, then never read the socket again (a viewer that hangs): the server must drop to it.
const fs = require("fs");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { WebSocket } = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, out, seconds] = process.argv.slice(2, 5);
const stall = process.argv.includes("--stall");
const deadline = Date.now() + Number(seconds) * 1000;
const topics = {};
const bySubscription = new Map();

function plain(message) {
  const object = message.$type.toObject(message, { bytes: String, longs: Number, defaults: true });
  return object;
}

function finish(code) {
  fs.writeFileSync(out, JSON.stringify(topics));
  process.exit(code);
}

function connect() {
  const socket = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]);
  socket.on("error", () => {});  // refused while the server is not up yet: retried below
  const client = new FoxgloveClient({ ws: socket });
  let opened = false;
  client.on("open", () => { opened = true; });
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
      const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
      const id = client.subscribe(channel.id);
      bySubscription.set(id, { topic: channel.topic, type });
      topics[channel.topic] = { schema: channel.schemaName, encoding: channel.encoding, count: 0, messages: [] };
    }
    if (stall) {
      setTimeout(() => socket._socket && socket._socket.pause(), 200);  // subscribed: now never read again
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const { topic, type } = bySubscription.get(subscriptionId);
    const message = type.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    topics[topic].count += 1;
    const object = plain(message);
    topics[topic].messages.push(object);
  });
  client.on("close", () => {
    if (!opened && Date.now() < deadline) {
      setTimeout(connect, 100);
    } else {
      finish(opened ? 0 : 1);
    }
  });
}

setTimeout(() => finish(Object.keys(topics).length ? 0 : 1), Number(seconds) * 1000);
connect();
