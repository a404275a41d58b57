// The Foxglove WebSocket protocol's own npm client (@foxglove/ws-protocol 0.8.0, which offers
// only the subprotocol foxglove.websocket.v1) against a server: subscribes to a topic, prints
// one JSON line with the negotiated subprotocol, the advertised channel (its schema) and the
// first message's payload (base64), for the test to decode with the channel's own schema.
//   node tests/browser/wsprotocol.mjs ws://127.0.0.1:8765 /tissue/mesh_estimate [timeout_s]
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, topic, timeout = "60"] = process.argv.slice(2);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const done = (result, status) => {
  client.close();
  // Exit once the line is written: on a pipe, console.log is asynchronous.
  process.stdout.write(`${JSON.stringify(result)}\n`, () => process.exit(status));
};
const timer = setTimeout(() => done({ error: `no message on ${topic} in ${timeout} s` }, 1),
  1000 * Number(timeout));
let channel;
let serverName;
client.on("error", (err) => { clearTimeout(timer); done({ error: String(err) }, 1); });
client.on("serverInfo", (info) => { serverName = info.name; });
client.on("advertise", (channels) => {
  const found = channels.find((c) => c.topic === topic);
  if (found && !channel) {
    channel = found;
    client.subscribe(channel.id);
  }
});
client.on("message", ({ data }) => {
  clearTimeout(timer);
  const payload = Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("base64");
  done({ offered: [FoxgloveClient.SUPPORTED_SUBPROTOCOL], protocol: ws.protocol, serverName,
    channel, payload }, 0);
});
