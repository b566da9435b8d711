// The X3D side of the player that any DOM-exposing X3D client shares: reading the geometry of a
// LOD document, finding the geometry nodes of a model in the page, writing new geometry into
// them (the thesis' way: the IndexedFaceSet's `coordIndex` and its Coordinate's `point`), and a
// hash of what the page holds. Renderer-specific work (X3DOM's) lives in x3dom-adapter.js.

/** Geometry nodes the player swaps, and the attribute holding each one's indices. */
const INDEX_ATTRIBUTE = { indexedfaceset: "coordIndex", indexedtriangleset: "index" };

const lower = (node) => (node.localName || node.nodeName || "").toLowerCase();

/** The geometry elements under `root`, in document order (case-insensitively: X3D files use
 * `IndexedFaceSet`, HTML pages `indexedfaceset`). */
export function geometryElements(root) {
  const found = [];
  const walk = (node) => {
    for (let child = node.firstElementChild; child; child = child.nextElementSibling) {
      if (lower(child) in INDEX_ATTRIBUTE) found.push(child);
      else walk(child);
    }
  };
  walk(root);
  return found;
}

/** The Coordinate child of a geometry element, or null. */
export function coordinateOf(geometry) {
  for (let child = geometry.firstElementChild; child; child = child.nextElementSibling) {
    if (lower(child) === "coordinate") return child;
  }
  return null;
}

/**
 * The geometry of a LOD document: one entry per IndexedFaceSet / IndexedTriangleSet, in
 * document order, each `{ kind, index, point }` with the attribute texts as written.
 * @param {string} text an X3D (XML) document
 */
export function parseLod(text) {
  const doc = new DOMParser().parseFromString(text, "application/xml");
  const error = doc.getElementsByTagName("parsererror")[0];
  if (error) throw new Error(`the LOD is not well-formed XML: ${error.textContent.trim().split("\n")[0]}`);
  const nodes = geometryElements(doc.documentElement);
  if (nodes.length === 0) throw new Error("the LOD has no IndexedFaceSet or IndexedTriangleSet");
  return nodes.map((node) => {
    const kind = lower(node);
    const coordinate = coordinateOf(node);
    if (!coordinate) throw new Error(`a ${node.localName} of the LOD has no Coordinate`);
    return {
      kind,
      index: node.getAttribute(INDEX_ATTRIBUTE[kind]) ?? "",
      point: coordinate.getAttribute("point") ?? "",
    };
  });
}

/**
 * Checks that `lod` (from parseLod) fits the page's `elements` node for node, so that nothing
 * is written unless everything can be. Throws with the reason.
 */
export function checkFits(elements, lod) {
  if (elements.length !== lod.length)
    throw new Error(`the LOD has ${lod.length} geometry nodes, the scene ${elements.length}`);
  elements.forEach((element, i) => {
    if (lower(element) !== lod[i].kind)
      throw new Error(`geometry node ${i} is a ${element.localName} in the scene, a ${lod[i].kind} in the LOD`);
    if (!coordinateOf(element)) throw new Error(`geometry node ${i} of the scene has no Coordinate`);
  });
}

/**
 * Writes `lod` into the page's geometry `elements`: points first, then indices, so that no
 * index ever names a point the renderer does not have yet. `set(element, name, value)` is the
 * client's way of changing a field (plain setAttribute by default).
 */
export function applyLod(elements, lod, set = (element, name, value) => element.setAttribute(name, value)) {
  checkFits(elements, lod);
  elements.forEach((element, i) => set(coordinateOf(element), "point", lod[i].point));
  elements.forEach((element, i) => set(element, INDEX_ATTRIBUTE[lod[i].kind], lod[i].index));
}

/** The text hashed by geometryHash: per node, its indices and points, each line-terminated. */
export function geometryText(entries) {
  return entries.map((g) => `${g.index}\n${g.point}\n`).join("");
}

/** Reads back what the page's `elements` hold, in parseLod's shape. */
export function readGeometry(elements) {
  return elements.map((element) => {
    const kind = lower(element);
    const coordinate = coordinateOf(element);
    return {
      kind,
      index: element.getAttribute(INDEX_ATTRIBUTE[kind]) ?? "",
      point: coordinate ? (coordinate.getAttribute("point") ?? "") : "",
    };
  });
}

/** Lower-case hex SHA-256 of the geometry `elements` hold (see geometryText). */
export async function geometryHash(elements) {
  return hex(await sha256(new TextEncoder().encode(geometryText(readGeometry(elements)))));
}

export const hex = (bytes) => Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");

/**
 * SHA-256 of `bytes`. SubtleCrypto where the page is a secure context; elsewhere (plain http
 * on a host name, exactly where the player falls back from RFC 9842) a small implementation
 * of FIPS 180-4, so the player can still check what it rebuilt against the ETag.
 * @returns {Promise<Uint8Array>}
 */
export async function sha256(bytes) {
  if (globalThis.crypto && crypto.subtle) return new Uint8Array(await crypto.subtle.digest("SHA-256", bytes));
  return sha256Fallback(bytes);
}

const K = new Uint32Array([
  0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5, 0xd807aa98,
  0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786,
  0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8,
  0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13,
  0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819,
  0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a,
  0x5b9cca4f, 0x682e6ff3, 0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
  0xc67178f2,
]);

export function sha256Fallback(bytes) {
  const length = bytes.length;
  const padded = new Uint8Array(((length + 9 + 63) >> 6) << 6);
  padded.set(bytes);
  padded[length] = 0x80;
  const view = new DataView(padded.buffer);
  view.setUint32(padded.length - 8, Math.floor(length / 0x20000000));
  view.setUint32(padded.length - 4, (length << 3) >>> 0);
  const h = new Uint32Array([
    0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19,
  ]);
  const w = new Uint32Array(64);
  const rotr = (x, n) => (x >>> n) | (x << (32 - n));
  for (let block = 0; block < padded.length; block += 64) {
    for (let i = 0; i < 16; i++) w[i] = view.getUint32(block + i * 4);
    for (let i = 16; i < 64; i++) {
      const s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >>> 3);
      const s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >>> 10);
      w[i] = (w[i - 16] + s0 + w[i - 7] + s1) | 0;
    }
    let [a, b, c, d, e, f, g, hh] = h;
    for (let i = 0; i < 64; i++) {
      const t1 = (hh + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) + K[i] + w[i]) | 0;
      const t2 = ((rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c))) | 0;
      hh = g;
      g = f;
      f = e;
      e = (d + t1) | 0;
      d = c;
      c = b;
      b = a;
      a = (t1 + t2) | 0;
    }
    h[0] += a;
    h[1] += b;
    h[2] += c;
    h[3] += d;
    h[4] += e;
    h[5] += f;
    h[6] += g;
    h[7] += hh;
  }
  const out = new Uint8Array(32);
  const outView = new DataView(out.buffer);
  h.forEach((v, i) => outView.setUint32(i * 4, v));
  return out;
}
