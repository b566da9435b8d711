// The demo page of one model (/models/{id}/viewer): the model's scene in X3DOM, buttons to step
// its LODs with the player, and what each step moved against the full file.

import { Player, domAdapter } from "./player.js";
import { x3domAdapter } from "./x3dom-adapter.js";

const id = document.body.dataset.model;
const $ = (selector) => document.querySelector(selector);
const format = (n) => (n === null || n === undefined ? "–" : n.toLocaleString("en"));
const percent = (part, whole) => (whole ? `${((100 * part) / whole).toFixed(1)} %` : "–");

/** Copies an X3D element (from an XML document) into the page as HTML elements, which is how
 * X3DOM wants its scene. */
function importX3d(node) {
  const element = document.createElement(node.localName.toLowerCase());
  for (const attribute of node.attributes) element.setAttribute(attribute.name, attribute.value);
  for (const child of node.children) element.appendChild(importX3d(child));
  return element;
}

/** Gives unlit geometry (an Appearance without Material, as Blender exports it) a material, so
 * the viewer shows its shape rather than a silhouette. Only the viewer does this. */
function light(root) {
  for (const appearance of root.querySelectorAll("appearance")) {
    if (![...appearance.children].some((c) => c.localName.toLowerCase() === "material")) {
      const material = document.createElement("material");
      material.setAttribute("diffuseColor", "0.85 0.7 0.45");
      material.setAttribute("specularColor", "0.2 0.2 0.2");
      appearance.appendChild(material);
    }
  }
}

async function start() {
  const hasX3dom = typeof window.x3dom !== "undefined";
  const scene = $("#scene");
  const text = await (await fetch(`/models/${encodeURIComponent(id)}/scene.x3d`)).text();
  const parsed = new DOMParser().parseFromString(text, "application/xml");
  const stub = parsed.getElementsByTagName("Scene")[0];
  const nodes = [...stub.children].map(importX3d);
  const inline = nodes.find((n) => n.localName === "inline");
  if (!inline) throw new Error(`/models/${id}/scene.x3d has no Inline`);
  // Namespaced, the Inline's content joins the page's DOM: the player then works through
  // plain DOM attributes, as it would with any X3D client that exposes its scene. (Set before
  // X3DOM sees the element: it reads the field once.)
  inline.setAttribute("nameSpaceName", id);
  inline.setAttribute("mapDEFToID", "true");
  for (const node of nodes) scene.appendChild(node);

  const adapter = hasX3dom ? x3domAdapter : domAdapter;
  const player = new Player({ adapter, transports: transportsFromQuery() });
  const model = await player.register({ inline: id, mpd: `/models/${encodeURIComponent(id)}/manifest.mpd` });
  window.viewer.player = player;
  window.viewer.model = model;
  buildControls(model);
  if (hasX3dom) {
    await adapter.ready(inline);
    light(inline);
    await adapter.settle();
  }
  show(model);
  return model;
}

/** `?transports=delta,identity` restricts the player (for comparing transports by hand). */
function transportsFromQuery() {
  const value = new URLSearchParams(location.search).get("transports");
  return value ? value.split(",").map((s) => s.trim()) : undefined;
}

const totals = { moved: 0, full: 0 };

function buildControls(model) {
  const list = $("#lods");
  for (const r of model.representations) {
    const button = document.createElement("button");
    button.type = "button";
    button.dataset.representation = r.id;
    button.textContent = r.id;
    button.title = `${format(r.faces)} faces, ${format(r.bytes)} bytes`;
    button.addEventListener("click", () => change(model, () => model.changeLOD(r.id, { error: () => {} })));
    list.appendChild(button);
  }
  $("#down").addEventListener("click", () => change(model, () => model.step(-1, { error: () => {} })));
  $("#up").addEventListener("click", () => change(model, () => model.step(+1, { error: () => {} })));
  $("#auto").addEventListener("change", (e) => {
    if (e.target.checked) model.auto({ interval: 800 });
    else model.stopAuto();
  });
  model.addEventListener("autostop", () => ($("#auto").checked = false));
  model.addEventListener("progress", (e) => {
    const { phase, loaded, total } = e.detail;
    $("#progress").value = phase === "transfer" && total ? loaded / total : phase === "apply" ? 1 : 0;
    $("#phase").textContent = phase;
  });
  model.addEventListener("lodchange", (e) => record(model, e.detail));
  model.addEventListener("error", (e) => {
    $("#phase").textContent = "error";
    log(`✗ ${e.detail.to}: ${e.detail.reason}`, "error");
  });
}

async function change(model, step) {
  try {
    await step();
  } catch {
    // Shown by the "error" listener.
  }
}

function record(model, report) {
  if (report.transport === "none") return;
  const moved = (report.bytes || 0) + (report.probeBytes || 0) + (report.baseBytes || 0);
  totals.moved += moved;
  totals.full += report.fullBytes;
  log(
    `${report.from ?? "?"} → ${report.to}: ${report.transport}${report.encoding ? ` (${report.encoding})` : ""}, ` +
      `${format(report.bytes)} of ${format(report.fullBytes)} bytes (${percent(report.bytes, report.fullBytes)})` +
      (report.why ? ` — ${report.why}` : ""),
    report.transport,
  );
  $("#step-transport").textContent = report.transport + (report.encoding ? ` (${report.encoding})` : "");
  $("#step-bytes").textContent = `${format(report.bytes)} B`;
  $("#step-full").textContent = `${format(report.fullBytes)} B`;
  $("#step-ratio").textContent = percent(report.bytes, report.fullBytes);
  show(model);
}

function show(model) {
  const current = model.currentLOD;
  $("#current").textContent = current ? `${current.id} (${format(current.faces)} faces)` : "–";
  for (const b of document.querySelectorAll("#lods button"))
    b.classList.toggle("current", current !== null && b.dataset.representation === current.id);
  $("#total-moved").textContent = `${format(totals.moved)} B`;
  $("#total-full").textContent = `${format(totals.full)} B`;
  $("#total-ratio").textContent = percent(totals.moved, totals.full);
  $("#phase").textContent = "ready";
  document.body.dataset.lod = current ? current.id : "";
}

function log(text, kind) {
  const item = document.createElement("li");
  item.textContent = text;
  item.className = kind;
  $("#log").prepend(item);
}

window.viewer = { totals };
window.viewer.ready = start();
window.viewer.ready.catch((e) => {
  $("#phase").textContent = "error";
  log(`✗ ${e.message}`, "error");
});
