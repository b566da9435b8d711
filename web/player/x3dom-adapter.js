// The X3DOM-specific part of the player, kept small: waiting for an Inline's content, finding
// geometry that X3DOM keeps outside the page's DOM (an Inline without nameSpaceName), and
// reading back what X3DOM's nodes hold. Everything else is renderer-neutral (geometry.js).

import { geometryElements } from "./geometry.js";

const GEOMETRY = new Set(["IndexedFaceSet", "IndexedTriangleSet"]);

/** X3DOM's node behind a DOM element, if X3DOM has set it up. */
const nodeOf = (element) => (element && element._x3domNode) || null;

/** The DOM elements of X3DOM's geometry nodes under `node`, walking X3DOM's own tree. */
function x3domGeometry(node, out = [], seen = new Set()) {
  if (!node || seen.has(node)) return out;
  seen.add(node);
  if (GEOMETRY.has(node.typeName && node.typeName()) && node._xmlNode) out.push(node._xmlNode);
  for (const child of node._childNodes || []) x3domGeometry(child, out, seen);
  return out;
}

export const x3domAdapter = {
  name: "x3dom",

  /** Waits (up to `timeout` ms) until X3DOM has set the element up and, for an Inline, loaded
   * its content. */
  async ready(element, timeout = 30000) {
    const deadline = performance.now() + timeout;
    for (;;) {
      const node = nodeOf(element);
      if (node && this.geometry(element).length > 0) return element;
      if (performance.now() > deadline)
        throw new Error(node ? "the Inline has not loaded any geometry" : "X3DOM has not set up the element");
      await new Promise((r) => setTimeout(r, 50));
    }
  },

  /** The geometry elements of the model: in the page's DOM (an Inline with nameSpaceName, or
   * geometry written in the page), or else from X3DOM's node tree. */
  geometry(root) {
    const inDom = geometryElements(root);
    return inDom.length ? inDom : x3domGeometry(nodeOf(root));
  },

  /** setAttribute, which X3DOM's mutation observer turns into a field update for elements in
   * the page; X3DOM does not observe an Inline's detached content, so those get updateField. */
  set(element, name, value) {
    element.setAttribute(name, value);
    const node = nodeOf(element);
    // Not isConnected: the Inline's XML document is a document too, so its elements count as
    // connected there.
    if (node && !document.contains(element)) {
      node.updateField(name, value);
      if (node._nameSpace && node._nameSpace.doc) node._nameSpace.doc.needRender = true;
    }
  },

  /** Resolves after X3DOM has taken the change (its mutation callback runs before the next
   * frame) and drawn a frame with it. */
  async settle() {
    for (let i = 0; i < 2; i++) await new Promise((r) => requestAnimationFrame(() => r()));
  },

  /** What X3DOM's nodes hold now: per geometry node, indices, points and triangles drawn. */
  inspect(root) {
    return this.geometry(root).map((element) => {
      const node = nodeOf(element);
      if (!node) return null;
      const index = node._vf.coordIndex || node._vf.index || [];
      const coord = node._cf && node._cf.coord && node._cf.coord.node;
      const mesh = node._mesh;
      const triangles = mesh && mesh._indices ? mesh._indices.reduce((n, a) => n + (a ? a.length : 0), 0) / 3 : null;
      return { indices: index.length, points: coord ? coord._vf.point.length : null, triangles };
    });
  },
};
