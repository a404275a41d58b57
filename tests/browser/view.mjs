// Foxglove Studio (the npm web bundle of @foxglove/studio-base 1.48.0) in headless Chromium,
// connected to a Foxglove WebSocket server with a layout, as a user opens it:
//   node tests/browser/view.mjs --ws ws://127.0.0.1:8765 --layout docs/foxglove_layout.json \
//        --out /tmp/view [--estimates 5] [--timeout 75]
// Once --estimates mesh estimates (and a marker set) have reached the app, the app is held at
// what it has (further messages are not passed to it; see tapWorkers) and photographed.
// Writes OUT/page.png (the whole window) and OUT/panel3d.png (the 3D panel's canvas, the HTML
// controls over it hidden), prints one JSON line: what the app's WebSocket offered and got, the
// topics the server advertised to it, the frames it received per topic, the topics its
// sidebar lists, the 3D panel's box. Exit status 1 (and the reason in "error") if the app did
// not connect or fewer than --estimates mesh estimates reached it in --timeout seconds.
//
// The app runs its WebSocket in a Web Worker (FoxgloveWebSocketPlayer/worker.js); the page's
// Worker class is wrapped to see the messages between the app and that worker: what it sends
// and receives is the app's own traffic, unchanged.
import { createServer } from "node:http";
import { mkdirSync, readFileSync } from "node:fs";
import { extname, join, normalize } from "node:path";
import { fileURLToPath } from "node:url";
import { parseArgs } from "node:util";
import puppeteer from "puppeteer-core";

const started = Date.now();
const progress = (what) => console.error(`view.mjs ${((Date.now() - started) / 1000).toFixed(1)} s: ${what}`);
const here = fileURLToPath(new URL(".", import.meta.url));
const { values: args } = parseArgs({
  options: {
    ws: { type: "string" },
    layout: { type: "string" },
    out: { type: "string" },
    estimates: { type: "string", default: "5" },
    timeout: { type: "string", default: "75" },
    chromium: { type: "string", default: process.env.CHROMIUM ?? "/usr/bin/chromium" },
    width: { type: "string", default: "1280" },
    height: { type: "string", default: "720" },
  },
});
for (const name of ["ws", "layout", "out"]) {
  if (!args[name]) {
    console.error(`view.mjs: --${name} is required`);
    process.exit(2);
  }
}
const ESTIMATE_TOPIC = "/tissue/mesh_estimate";
const wantEstimates = Number(args.estimates);
mkdirSync(args.out, { recursive: true });

const modules = join(here, "node_modules");
const routes = {
  "/": join(here, "page", "index.html"),
  "/page.js": join(here, "page", "page.js"),
  "/react.js": join(modules, "react", "umd", "react.production.min.js"),
  "/react-dom.js": join(modules, "react-dom", "umd", "react-dom.production.min.js"),
  "/layout.json": args.layout,
};
const NO_CONTENT = new Set(["/favicon.ico"]);
const assets = join(modules, "@foxglove", "studio-base", "assets");
const types = { ".html": "text/html", ".js": "text/javascript", ".json": "application/json",
  ".wasm": "application/wasm", ".png": "image/png", ".ttf": "font/ttf" };
const server = createServer((req, res) => {
  const path = new URL(req.url, "http://x").pathname;
  if (NO_CONTENT.has(path)) {
    res.writeHead(204);
    res.end();
    return;
  }
  const file = routes[path] ?? (path.startsWith("/assets/")
    ? join(assets, normalize(path.slice("/assets/".length)).replace(/^(\.\.[/\\])+/, "")) : undefined);
  try {
    const body = readFileSync(file);
    res.writeHead(200, { "Content-Type": types[extname(file)] ?? "application/octet-stream" });
    res.end(body);
  } catch {
    res.writeHead(404);
    res.end();
  }
});
await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
const origin = `http://127.0.0.1:${server.address().port}`;

// In the page, before any of its scripts: tap the app's socket worker.
// Once `hold` mesh estimates and a marker set have reached the app, the socket worker's further
// messages are held back from it (counted in `held`): the app stays connected and keeps what it
// has drawn, and a machine too busy to draw and decode 16 MB/s at once answers the screenshot.
function tapWorkers(estimateTopic, hold) {
  const tap = { offered: null, attempts: 0, protocol: null, opened: false, connected: false,
    opens: 0, closes: 0, error: null,
    topics: {}, subscriptions: {}, frames: {}, held: 0 };
  window.__tap = tap;
  const Native = window.Worker;
  window.Worker = class extends Native {
    constructor(...params) {
      super(...params);
      this.addEventListener("message", (event) => {
        const msg = event.data;
        if (!msg || typeof msg !== "object") return;
        if (msg.type === "message" && (tap.frames[estimateTopic] ?? 0) >= hold
            && (tap.frames["/tissue/markers"] ?? 0) >= 1) {
          tap.held += 1;
          event.stopImmediatePropagation(); // registered first: the app's listener never sees it
          return;
        }
        if (msg.type === "open" && "protocol" in msg) {
          tap.opened = true;
          tap.connected = true;
          tap.opens += 1;
          tap.protocol = msg.protocol;
        } else if (msg.type === "close") {
          tap.connected = false;
          tap.closes += 1;
        } else if (msg.type === "error") {
          tap.error = String(msg.error ?? "error");
        } else if (msg.type === "message" && typeof msg.data === "string") {
          const m = JSON.parse(msg.data);
          if (m.op === "advertise") for (const c of m.channels) tap.topics[c.id] = c.topic;
        } else if (msg.type === "message" && msg.data instanceof ArrayBuffer) {
          const view = new DataView(msg.data);
          if (view.byteLength >= 13 && view.getUint8(0) === 1) {
            const topic = tap.topics[tap.subscriptions[view.getUint32(1, true)]] ?? "?";
            tap.frames[topic] = (tap.frames[topic] ?? 0) + 1;
          }
        }
      });
    }
    postMessage(msg, ...rest) {
      if (msg && msg.type === "open" && msg.data && msg.data.wsUrl) {
        tap.offered = msg.data.protocols;
        tap.attempts += 1;
      } else if (msg && msg.type === "data" && typeof msg.data === "string") {
        const m = JSON.parse(msg.data);
        if (m.op === "subscribe") for (const s of m.subscriptions) tap.subscriptions[s.id] = s.channelId;
      }
      return super.postMessage(msg, ...rest);
    }
  };
}

const browser = await puppeteer.launch({
  executablePath: args.chromium,
  headless: true,
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist", `--window-size=${args.width},${args.height}`],
  defaultViewport: { width: Number(args.width), height: Number(args.height) },
  protocolTimeout: 300000,
});
const result = { url: args.ws };
const pageErrors = [];
let status = 0;
try {
  const page = await browser.newPage();
  page.on("pageerror", (err) => pageErrors.push(String(err).slice(0, 300)));
  page.on("console", (msg) => {
    if (msg.type() === "error") pageErrors.push(`console: ${msg.text().slice(0, 300)}`);
  });
  await page.evaluateOnNewDocument(tapWorkers, ESTIMATE_TOPIC, wantEstimates);
  const query = new URLSearchParams({ ds: "foxglove-websocket", "ds.url": args.ws, layoutId: "tissue" });
  // Loading the bundle (56 MB of script) takes a minute on a loaded machine; --timeout counts
  // from when the page has loaded.
  progress("browser up, loading the app");
  await page.goto(`${origin}/?${query}`, { waitUntil: "load", timeout: 300000 });
  progress("the app's page has loaded");
  const deadline = Date.now() + 1000 * Number(args.timeout);
  const tap = () => page.evaluate(() => ({ ...window.__tap, mountError: window.__mountError ?? null }));
  let state = await tap();
  // (The app gives a connection 10 s to open, then tries again: a close is no end here.)
  while (Date.now() < deadline && !state.mountError
         && (state.frames[ESTIMATE_TOPIC] ?? 0) < wantEstimates) {
    await new Promise((r) => setTimeout(r, 500));
    state = await tap();
    progress(`connected ${state.opened}, mesh estimates received ${state.frames[ESTIMATE_TOPIC] ?? 0}`);
  }
  // Let the 3D panel draw what has come (a loaded machine renders slowly in SwiftShader).
  await new Promise((r) => setTimeout(r, 4000));
  state = await tap();
  Object.assign(result, state, { topics: Object.values(state.topics).sort() });
  // The topics the app's sidebar lists: its "Topics" tab (the app switches to "Problems" when
  // a connection attempt fails, and back is a click).
  await page.evaluate(() => {
    const tab = [...document.querySelectorAll("button, [role='tab']")]
      .find((el) => el.innerText && el.innerText.trim() === "Topics");
    if (tab) tab.click();
  });
  await new Promise((r) => setTimeout(r, 1000));
  result.listed = await page.evaluate(
    () => [...new Set(document.body.innerText.match(/\/tissue\/[a-z_]+/g) ?? [])].sort());
  result.connectionFailed = await page.evaluate(() => document.body.innerText.includes("Connection failed"));
  progress("taking the screenshots");
  await page.screenshot({ path: join(args.out, "page.png") });
  result.timing = { loaded_to_shot_s: (Date.now() - deadline) / 1000 + Number(args.timeout) };
  // The 3D panel: the largest WebGL canvas. Its HTML controls are hidden for the canvas shot.
  const box = await page.evaluate(() => {
    const canvases = [...document.querySelectorAll("canvas")].map((c) => [c, c.getBoundingClientRect()]);
    canvases.sort((a, b) => b[1].width * b[1].height - a[1].width * a[1].height);
    if (!canvases.length) return null;
    const [canvas, r] = canvases[0];
    canvas.setAttribute("data-tissue-3d", "1");
    return { x: r.x, y: r.y, width: r.width, height: r.height };
  });
  result.panel3d = box;
  if (box) {
    await page.addStyleTag({ content: "body * { visibility: hidden !important; } canvas[data-tissue-3d] { visibility: visible !important; }" });
    await new Promise((r) => setTimeout(r, 500));
    await page.screenshot({ path: join(args.out, "panel3d.png"), clip: box });
  }
  if (state.mountError) result.error = `the page did not mount: ${state.mountError}`;
  else if (!state.opened) result.error = "the app's WebSocket never opened";
  else if ((state.frames[ESTIMATE_TOPIC] ?? 0) < wantEstimates) {
    result.error = `${state.frames[ESTIMATE_TOPIC] ?? 0} mesh estimates reached the app, ${wantEstimates} wanted`;
  }
  if (result.error) status = 1;
} catch (err) {
  result.error = String(err && err.stack || err);
  status = 1;
} finally {
  result.pageErrors = pageErrors.slice(0, 20);
  await browser.close();
  server.close();
}
// Exit once the line is written: on a pipe, console.log is asynchronous.
process.stdout.write(`${JSON.stringify(result)}\n`, () => process.exit(status));
