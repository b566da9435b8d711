// Drives headless Chromium over the DevTools protocol on a pipe (--remote-debugging-pipe: JSON
// messages ending in NUL, commands on the child's fd 3, replies and events on its fd 4), so no
// websocket library or chromedriver is needed.
//
//   node cdp.mjs CHROMIUM PAGE_URL SCRIPT_FILE [chromium flags...]
//
// Opens PAGE_URL, evaluates SCRIPT_FILE's expression there (a promise is awaited), and prints
// one JSON object: {"result": <value>, "requests": [{url, method, headers}], "responses": [{url,
// method, status, headers}], "console": [what the page logged]}. Headers are those Chromium put on the
// wire (the *ExtraInfo events), so a test sees Available-Dictionary and Content-Encoding as they
// really went. CDP_TIMEOUT_MS overrides the 60 s deadline.
//
// The page may take screenshots: `await cdpScreenshot(PATH)` (a function the driver defines in
// every page) writes a PNG of the viewport to PATH (Page.captureScreenshot) and resolves after.
import { spawn } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const [chromium, pageUrl, scriptFile, ...extra] = process.argv.slice(2);
const expression = readFileSync(scriptFile, "utf8");
const home = mkdtempSync(join(tmpdir(), "tower-delta-chromium-"));
// Chromium may still be writing its profile while it exits: removing it is best effort.
const cleanup = () => {
  try {
    rmSync(home, { recursive: true, force: true, maxRetries: 10, retryDelay: 50 });
  } catch {}
};
const child = spawn(
  chromium,
  [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--remote-debugging-pipe",
    `--user-data-dir=${join(home, "profile")}`,
    ...extra,
    "about:blank",
  ],
  { stdio: ["ignore", "ignore", "pipe", "pipe", "pipe"], env: { ...process.env, HOME: home } },
);
let stderr = "";
child.stdio[2].on("data", (d) => (stderr += d));

const fail = (message) => {
  process.stderr.write(`${message}\n--- chromium stderr ---\n${stderr.slice(-4000)}\n`);
  child.kill("SIGKILL");
  cleanup();
  process.exit(1);
};
const timeout = Number(process.env.CDP_TIMEOUT_MS) || 60_000;
const deadline = setTimeout(() => fail(`timed out after ${timeout / 1000} s`), timeout);
child.on("error", (e) => fail(`cannot start ${chromium}: ${e.message}`));

let nextId = 1;
const pending = new Map();
const listeners = [];
let buffer = Buffer.alloc(0);
child.stdio[4].on("data", (chunk) => {
  buffer = Buffer.concat([buffer, chunk]);
  let end;
  while ((end = buffer.indexOf(0)) >= 0) {
    const message = JSON.parse(buffer.subarray(0, end).toString("utf8"));
    buffer = buffer.subarray(end + 1);
    if (message.id && pending.has(message.id)) {
      const { resolve, reject } = pending.get(message.id);
      pending.delete(message.id);
      message.error ? reject(new Error(JSON.stringify(message.error))) : resolve(message.result);
    } else if (message.method) {
      for (const l of listeners) l(message);
    }
  }
});

const send = (method, params = {}, sessionId) =>
  new Promise((resolve, reject) => {
    const id = nextId++;
    pending.set(id, { resolve, reject });
    const message = { id, method, params };
    if (sessionId) message.sessionId = sessionId;
    child.stdio[3].write(JSON.stringify(message) + "\0");
  });

const requests = new Map();
const responses = [];
const consoleMessages = [];
listeners.push((m) => {
  const p = m.params;
  if (m.method === "Runtime.consoleAPICalled") {
    consoleMessages.push(`${p.type}: ${p.args.map((a) => a.value ?? a.description ?? "").join(" ")}`.slice(0, 500));
  } else if (m.method === "Runtime.exceptionThrown") {
    consoleMessages.push(`exception: ${p.exceptionDetails.exception?.description ?? p.exceptionDetails.text}`);
  }
  if (m.method === "Network.requestWillBeSent") {
    requests.set(p.requestId, { ...(requests.get(p.requestId) || {}), url: p.request.url, method: p.request.method });
  } else if (m.method === "Network.requestWillBeSentExtraInfo") {
    requests.set(p.requestId, { ...(requests.get(p.requestId) || {}), headers: p.headers });
  } else if (m.method === "Network.responseReceived") {
    const r = responses.find((x) => x.requestId === p.requestId);
    const method = (requests.get(p.requestId) || {}).method;
    if (r) Object.assign(r, { url: p.response.url, method });
    else responses.push({ requestId: p.requestId, url: p.response.url, method });
  } else if (m.method === "Network.responseReceivedExtraInfo") {
    const r = responses.find((x) => x.requestId === p.requestId);
    if (r) Object.assign(r, { status: p.statusCode, headers: p.headers });
    else responses.push({ requestId: p.requestId, status: p.statusCode, headers: p.headers });
  }
});

try {
  const { targetId } = await send("Target.createTarget", { url: "about:blank" });
  const { sessionId } = await send("Target.attachToTarget", { targetId, flatten: true });
  await send("Network.enable", {}, sessionId);
  await send("Page.enable", {}, sessionId);
  // Screenshots on the page's request: a binding carries the path out, and the page's promise
  // is resolved by name once the file is written.
  await send("Runtime.enable", {}, sessionId);
  await send("Runtime.addBinding", { name: "__cdpScreenshotBinding" }, sessionId);
  await send(
    "Page.addScriptToEvaluateOnNewDocument",
    {
      source: `window.cdpScreenshot = (path) => new Promise((resolve, reject) => {
        window.__cdpScreenshotDone = (error) => (error ? reject(new Error(error)) : resolve(path));
        window.__cdpScreenshotBinding(path);
      });`,
    },
    sessionId,
  );
  listeners.push(async (m) => {
    if (m.method !== "Runtime.bindingCalled" || m.params.name !== "__cdpScreenshotBinding") return;
    let error = null;
    try {
      const shot = await send("Page.captureScreenshot", { format: "png" }, m.sessionId);
      writeFileSync(m.params.payload, Buffer.from(shot.data, "base64"));
    } catch (e) {
      error = String(e.message || e);
    }
    await send(
      "Runtime.evaluate",
      { expression: `window.__cdpScreenshotDone(${JSON.stringify(error)})` },
      m.sessionId,
    ).catch(() => {});
  });
  const loaded = new Promise((resolve) =>
    listeners.push((m) => m.method === "Page.loadEventFired" && m.sessionId === sessionId && resolve()),
  );
  const nav = await send("Page.navigate", { url: pageUrl }, sessionId);
  if (nav.errorText) fail(`navigation failed: ${nav.errorText}`);
  await loaded;
  const evaluated = await send(
    "Runtime.evaluate",
    { expression, awaitPromise: true, returnByValue: true },
    sessionId,
  );
  if (evaluated.exceptionDetails)
    fail(`script threw: ${JSON.stringify(evaluated.exceptionDetails)}\n--- console ---\n${consoleMessages.join("\n")}`);
  // Let the last ExtraInfo events arrive.
  await new Promise((r) => setTimeout(r, 200));
  const out = {
    result: evaluated.result.value,
    requests: [...requests.values()].filter((r) => r.url),
    responses: responses.filter((r) => r.url),
    console: consoleMessages,
  };
  process.stdout.write(JSON.stringify(out) + "\n");
  await send("Browser.close").catch(() => {});
} catch (e) {
  fail(`devtools: ${e.message}`);
}
clearTimeout(deadline);
setTimeout(() => {
  child.kill("SIGKILL");
  cleanup();
  process.exit(0);
}, 300).unref();
child.on("exit", () => {
  cleanup();
  process.exit(0);
});
