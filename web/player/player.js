// tower-delta's player: swaps the level of detail of models in an X3D scene in the page,
// moving as few bytes as the browser and server allow.
//
//   import { Player } from "/player/player.js";
//   import { x3domAdapter } from "/player/x3dom-adapter.js";
//   const player = new Player({ adapter: x3domAdapter });
//   const model = await player.register({ inline: "suzanne", mpd: "/models/suzanne/manifest.mpd" });
//   model.changeLOD("lod100", { done: (report) => ..., error: (reason) => ... });
//
// Transports, best first, chosen per step:
//  1. "dictionary": RFC 9842 done by the browser itself. Every LOD response carries
//     Use-As-Dictionary, so a plain fetch of the next LOD arrives dcz/dcb-compressed against the
//     one before. A HEAD of the held LOD (headers only) tells whether the browser offers it.
//  2. "delta": RFC 3229. `A-IM: vcdiff, gzip` and `If-None-Match: <ETag held>`; a 226 is
//     gunzipped (DecompressionStream) and decoded against the held bytes (vcdiff.js).
//  3. "identity": the plain file.
// Whatever arrives is checked against its ETag (tower-delta's tags are the SHA-256 of the
// identity body) before a single attribute of the scene changes.

import { decodeVcdiff } from "./vcdiff.js";
import { applyLod, checkFits, geometryElements, geometryHash, hex, parseLod, sha256 } from "./geometry.js";

export { geometryHash } from "./geometry.js";

/** The renderer-neutral adapter: the model's geometry is in the page's DOM, and setAttribute is
 * how it changes (X3D clients that expose their scene as DOM, X3DOM included). */
export const domAdapter = {
  name: "dom",
  /** The element the model's geometry lives under, once it is there. */
  async ready(element) {
    return element;
  },
  geometry(root) {
    return geometryElements(root);
  },
  set(element, name, value) {
    element.setAttribute(name, value);
  },
  /** Resolves once the renderer has taken the change. */
  async settle() {},
  /** What the renderer holds, for a report (nothing to say here). */
  inspect() {
    return null;
  },
};

const TRANSPORTS = ["dictionary", "delta", "identity"];

/** The most any one body may hold once the browser has undone its Content-Encoding, when the MPD
 * gives no size for the LOD (a cut), and however stale the MPD's figure is: a few kilobytes of
 * gzip can claim gigabytes, and the browser inflates them before the script sees a byte. Far
 * above any LOD `serve` sends by default (`--max-body` is 8 MiB). */
export const MAX_BYTES = 64 << 20;
/** An MPD is a few kilobytes; one that is not is not an MPD. */
export const MAX_MPD_BYTES = 1 << 20;
/** How long one request may take, headers and body, before it is abandoned: a stalled
 * response must fail its step, or every later step (queued behind it) waits for ever. */
export const TIMEOUT_MS = 60000;

/** Steps in a row whose probe finds the server announcing dictionaries and the browser
 * offering none, before the player stops probing. */
const MISSES = 3;

/** Keeps what the player sends and checks in one place. */
const A_IM = "vcdiff, gzip";

/** A player: registers adaptive models of one page. */
export class Player {
  /**
   * @param {object} [options]
   * @param {object} [options.adapter] how the X3D client is driven (domAdapter by default)
   * @param {string[]} [options.transports] allowed transports, best first
   * @param {number} [options.maxBytes] the most a response body may hold (MAX_BYTES by default)
   * @param {number} [options.timeout] ms one request may take (TIMEOUT_MS by default; 0: none)
   */
  constructor(options = {}) {
    this.adapter = options.adapter || domAdapter;
    this.transports = options.transports || TRANSPORTS;
    this.maxBytes = options.maxBytes || MAX_BYTES;
    this.timeout = options.timeout ?? TIMEOUT_MS;
    this.models = new Map();
    observeTimings();
  }

  /**
   * Registers an adaptive model.
   * @param {object} spec
   * @param {string} [spec.inline] DEF or id of the Inline that shows the model
   * @param {string} [spec.shape] or: DEF or id of a Shape (or Group/Transform) holding its geometry
   * @param {string} spec.mpd URL of the model's MPEG-DASH manifest
   * @param {string} [spec.current] the representation the page shows now (deduced from the
   *   Inline's url when omitted)
   * @param {string[]} [spec.transports] allowed transports for this model
   * @param {number} [spec.timeout] ms one request may take, for this model
   * @returns {Promise<AdaptiveModel>}
   */
  async register(spec) {
    const key = spec.inline || spec.shape;
    if (!key) throw new Error("register: give the DEF or id of an Inline (inline) or Shape (shape)");
    if (!spec.mpd) throw new Error("register: give the model's MPD URL (mpd)");
    const element = findElement(key);
    if (!element) throw new Error(`register: no element with DEF or id "${key}"`);
    const mpdUrl = new URL(spec.mpd, document.baseURI).href;
    const got = await fetchBody(mpdUrl, {}, () => {}, {
      limit: Math.min(this.maxBytes, MAX_MPD_BYTES),
      timeout: spec.timeout ?? this.timeout,
    }).catch((e) => {
      throw new Error(`register: ${e.message}`);
    });
    if (got.status !== 200) throw new Error(`register: ${mpdUrl}: HTTP ${got.status}`);
    // BaseURLs are relative to where the MPD came from, after redirects (DASH §5.6.4).
    const representations = parseMpd(new TextDecoder().decode(got.bytes), got.url || mpdUrl);
    if (representations.length === 0) throw new Error(`register: ${mpdUrl} lists no representation`);
    const model = new AdaptiveModel(this, key, element, representations, spec);
    this.models.set(key, model);
    return model;
  }
}

/** One adaptive model: its representations, the one shown, and the way to change it. */
export class AdaptiveModel extends EventTarget {
  constructor(player, key, element, representations, spec) {
    super();
    this.player = player;
    this.key = key;
    this.element = element;
    this.adapter = player.adapter;
    this.transports = spec.transports || player.transports;
    this.timeout = spec.timeout ?? player.timeout;
    /** Representations, lowest first (by bandwidth, then qualityRanking). */
    this.representations = representations;
    /** Every step's report, oldest first. */
    this.history = [];
    this._queue = Promise.resolve();
    this._held = null; // { url, etag, weak, bytes } of the LOD shown, once the player has its bytes
    // The last listed LOD held, kept beside a cut the page shows: a server keeps cuts made on
    // request out of its bases (tower-delta's `serve` does), so from a cut the next step's
    // delta base is the listed LOD.
    this._listed = null;
    this._dictionary = "unknown"; // or "unsupported" once probes said the browser never offers one
    this._missed = 0; // steps in a row whose probe found a dictionary announced but not offered
    let current = spec.current ? representations.find((r) => r.id === spec.current) : null;
    if (!current && spec.inline) {
      const url = inlineUrl(element);
      if (url) current = representations.find((r) => r.url === new URL(url, document.baseURI).href) || null;
    }
    this._current = current || null;
    this._auto = null;
  }

  /** The representation shown (`{ id, url, bandwidth, qualityRanking, faces, vertices, bytes }`),
   * or null when the page shows something not in the MPD. */
  get currentLOD() {
    return this._current;
  }

  /** The representation named by id, or by DASH qualityRanking (a number; 1 is the best), or
   * `{ url }`: any LOD of the model's delta scope not listed in the MPD (a continuous model's
   * `lod?faces=R` cut, say). */
  find(which) {
    if (typeof which === "number") return this.representations.find((r) => r.qualityRanking === which) || null;
    if (which && typeof which === "object" && which.url) {
      const url = new URL(which.url, document.baseURI).href;
      const listed = this.representations.find((r) => r.url === url);
      if (listed) return listed;
      if (this._current && this._current.url === url) return this._current;
      return { id: which.id || url, url, bandwidth: 0, qualityRanking: 0, faces: null, vertices: null, bytes: null };
    }
    return this.representations.find((r) => r.id === which) || null;
  }

  /** Steps `by` representations up (positive) or down from the LOD shown when the step runs
   * (after those queued before it: two quick step(1) calls climb two). From a LOD the MPD does
   * not list (a cut), the nearest listed one in that direction by face count. */
  step(by, observer = {}) {
    return this._enqueue(() => this._change(this._stepTarget(by), observer), observer);
  }

  /** The representation (id) `by` steps from the one shown, or a refusal saying why none. */
  _stepTarget(by) {
    let at = this._current ? this.representations.indexOf(this._current) : -1;
    // Where a cut lies among the listed LODs needs every listed LOD's face count (the MPD's, or
    // learnt when the player showed it): a missing one compares as 0 and sends the step to the
    // top.
    const placed = this.representations.every((r) => Number.isFinite(r.faces));
    if (at < 0 && this._current && Number.isFinite(this._current.faces) && !placed) {
      return { refuse: "the model shows a LOD its MPD does not list, and the MPD gives no face counts to place it by" };
    }
    if (at < 0 && this._current && Number.isFinite(this._current.faces)) {
      const faces = this._current.faces;
      const above = this.representations.findIndex((r) => r.faces > faces);
      const below = this.representations.findLastIndex((r) => r.faces < faces);
      // One step from a cut is the listed LOD next to it; further steps go on from there.
      at = by > 0 ? (above < 0 ? this.representations.length : above) - 1 : (below < 0 ? -1 : below) + 1;
    } else if (at < 0 && this._current) {
      return { refuse: "the model shows a LOD its MPD does not list, of unknown size" };
    }
    const to = Math.max(0, Math.min(this.representations.length - 1, at + by));
    return this.representations[to].id;
  }

  /**
   * Changes the model to a representation (id, or qualityRanking as a number). Steps run one at
   * a time, in call order. The observer's `done(report)` or `error(reason)` is called, and its
   * `progress(detail)` on the way; the promise resolves to the report or rejects with an Error
   * whose message is the reason. On error the scene is left as it was.
   */
  changeLOD(representationOrQualityRanking, observer = {}) {
    return this._enqueue(() => this._change(representationOrQualityRanking, observer), observer);
  }

  /** Runs `job` once every step queued before it is over; its promise is the job's. */
  _enqueue(job, observer) {
    const result = this._queue.then(job, job);
    this._queue = result.catch(() => {});
    // With an observer to hear it, a failure needs no catch of the author's.
    if (observer.error) result.catch(() => {});
    return result;
  }

  /**
   * For a slider: changes to `which` as changeLOD does, unless another follow() call comes
   * before this one has started, which then replaces it: this one resolves to null without
   * fetching anything. A step already running finishes first, as with changeLOD.
   */
  follow(which, observer = {}) {
    const ticket = (this._followed = (this._followed || 0) + 1);
    return this._enqueue(() => (ticket === this._followed ? this._change(which, observer) : null), observer);
  }

  async _change(which, observer) {
    const started = performance.now();
    const progress = (phase, detail = {}) => {
      const event = { phase, ...detail };
      if (observer.progress) observer.progress(event);
      this.dispatchEvent(new CustomEvent("progress", { detail: event }));
    };
    try {
      if (which && which.refuse) throw new Error(which.refuse);
      const target = this.find(which);
      if (!target) throw new Error(`no representation ${JSON.stringify(which)} in the MPD`);
      const from = this._current;
      if (from === target) return this._finish(observer, { from: from.id, to: target.id, transport: "none", bytes: 0 });
      progress("locate");
      const root = await this.adapter.ready(this.element);
      const elements = this.adapter.geometry(root);
      if (elements.length === 0) throw new Error(`no geometry under "${this.key}" yet`);

      const fetched = await this._fetch(target, progress);
      progress("decode");
      const text = new TextDecoder().decode(fetched.bytes);
      const lod = parseLod(text);
      checkFits(elements, lod);
      progress("apply");
      applyLod(elements, lod, (element, name, value) => this.adapter.set(element, name, value));
      await this.adapter.settle(root);
      // A cut the MPD does not list gets its size from what arrived, so that steps from it
      // know where it lies among the listed LODs.
      if (target.faces == null) target.faces = faceCount(lod);
      this._current = target;
      this._held = { url: target.url, etag: fetched.etag, weak: fetched.weak, bytes: fetched.bytes };
      if (this.representations.includes(target)) this._listed = this._held;
      const report = {
        from: from ? from.id : null,
        to: target.id,
        transport: fetched.transport,
        encoding: fetched.encoding,
        status: fetched.status,
        bytes: fetched.bytes_moved,
        transferSize: fetched.transferSize,
        fullBytes: fetched.bytes.length,
        probeBytes: fetched.probeBytes,
        baseBytes: fetched.baseBytes,
        why: fetched.why,
        ms: Math.round(performance.now() - started),
        renderer: this.adapter.inspect(root),
      };
      return this._finish(observer, report);
    } catch (e) {
      const reason = e && e.message ? e.message : String(e);
      const to = typeof which === "number" ? `qualityRanking ${which}` : which && which.url ? which.url : which;
      const failure = { reason, to };
      this.history.push({ error: reason, to: failure.to });
      if (observer.error) observer.error(reason);
      this.dispatchEvent(new CustomEvent("error", { detail: failure }));
      throw new Error(reason);
    }
  }

  _finish(observer, report) {
    this.history.push(report);
    this.dispatchEvent(new CustomEvent("lodchange", { detail: report }));
    if (observer.done) observer.done(report);
    return report;
  }

  /** Fetches `target` by the best transport this page has; checks it against its ETag. */
  async _fetch(target, progress) {
    const allowed = (t) => this.transports.includes(t);
    const result = { probeBytes: 0, baseBytes: 0 };
    const maxBytes = this.player.maxBytes;
    const bound = sizeBound(target, maxBytes);
    const timeout = this.timeout;
    let why = "";
    const because = (reason) => (why = (why ? why + "; " : "") + reason);
    // A plain GET (which the browser may answer dictionary-compressed), checked; `reason`
    // adds to why nothing better was used.
    const plain = async (reason, limit = bound) => {
      if (reason) because(reason);
      const got = await this._plainGet(target, progress, because, limit);
      return this._checked({ ...result, ...got, why, transport: transportOf(got) }, target);
    };
    if (allowed("dictionary") && this._current) {
      const probe = await this._probeDictionary(target);
      result.probeBytes = probe.bytes;
      why = probe.why;
      if (probe.ok) return plain();
    }
        if (allowed("delta") && this._current) {
      let base;
      try {
        base = await this._base();
      } catch (e) {
        // The LOD the page was loaded with may be gone (a model replaced, a network error):
        // the step still has the plain file.
        if (!allowed("identity")) throw e;
        return plain(`no delta base: ${e.message}`);
      }
      result.baseBytes = base.moved;
      // A held LOD without a strong tag cannot be named as a base (and must not be offered
      // as the string "null"): the plain file then.
      if (!base.etag || base.weak) return plain("the held LOD has no strong ETag to offer as a delta base");
      // The LOD shown first, then the last listed one when the shown one is a cut.
      const bases = [base];
      const listed = this._listed;
      if (listed && listed.etag && !listed.weak && listed.etag !== base.etag)
        bases.push({ ...listed, moved: 0 });
      const headers = { "A-IM": A_IM, "If-None-Match": bases.map((b) => b.etag).join(", ") };
      let got;
      try {
        got = await fetchBody(target.url, { headers, cache: "no-store" }, progress, { limit: bound, timeout });
      } catch (e) {
        // A delta larger than the LOD it rebuilds is no delta: the plain file, under the cap.
        if (!(e instanceof TooLarge) || !allowed("identity")) throw e;
        return plain(`the delta response was refused (${e.message})`, maxBytes);
      }
      // An RFC 3229 answer the page cannot use costs one plain request, not the step (the
      // plain file is bounded by the fixed cap alone: the MPD's figure may be what was wrong).
      const unusable = (e, what) => {
        if (!allowed("identity")) throw e;
        return plain(`${what} (${e.message})`, maxBytes);
      };
      if (got.status === 226) {
        try {
          const whole = imList(got.im)[0] !== "vcdiff";
          let against = base;
          if (!whole) {
            // With two offered, Delta-Base says which the delta is against (RFC 3229 §10.5.1).
            const named = got.deltaBase ? got.deltaBase.replace(/^W\//, "") : null;
            against = bases.find((b) => b.etag === named) || (bases.length === 1 && !named ? base : null);
            if (!against)
              throw new Error(
                named
                  ? "delta: the server used a base the page does not hold"
                  : "delta: two bases were offered and the 226 has no Delta-Base to say which it used",
              );
          }
          const bytes = await undelta(got, against, bound);
          const via = whole
            ? `the server sent ${target.id} whole (IM: ${got.im})`
            : against === base
              ? ""
              : `the delta is against the listed LOD ${against.url}`;
          const said = [why, via].filter(Boolean).join("; ");
          return await this._checked({ ...result, ...got, bytes, why: said, transport: "delta", encoding: got.im }, target);
        } catch (e) {
          return unusable(e, "the 226 could not be applied");
        }
      }
      // The target has an offered LOD's very bytes (a cut that rounds to the same mesh): the
      // server says so with a 304 naming it by its strong tag, and those bytes are the answer.
      // A 304 with no tag, a weak one or one not offered names nothing the page holds.
      if (got.status === 304) {
        const etag = got.etag && !got.etag.startsWith("W/") ? got.etag : null;
        const same = etag && bases.find((b) => b.etag === etag);
        if (!same) {
          const what = etag ? `names ${etag}, which the page did not offer` : "names no strong ETag";
          return unusable(new Error(`delta: the 304 ${what}`), "the 304 could not be used");
        }
        return this._checked(
          { ...result, ...got, status: 200, etag, bytes: same.bytes, why, transport: "delta", encoding: "not modified" },
          target,
        );
      }
      // A 200 is the instance itself (the server declined); anything else (406, a 5xx from
      // something in between) gets one plain request.
      if (got.status !== 200 && allowed("identity")) return plain(`the delta request was answered ${got.status}`);
      why = (why ? why + "; " : "") + `the server answered ${got.status}, not a delta`;
      return this._checked({ ...result, ...got, why, transport: transportOf(got) }, target);
    }
    return plain();
  }

  /**
   * Does the browser offer a dictionary for this model's LODs? A HEAD of the held LOD answers
   * with headers only: `Content-Encoding: dcz` or `dcb` there means the browser sent
   * Available-Dictionary, so the plain GET of the next LOD will be dictionary-compressed too.
   */
  async _probeDictionary(target) {
    try {
      return await this._probe(target);
    } catch (e) {
      // A probe that fails (the held LOD gone, the network down) only means no dictionary
      // this time; the step goes on with the other transports.
      return { ok: false, bytes: 0, why: `the dictionary probe failed (${e.message})` };
    }
  }

  async _probe(target) {
    if (this._dictionary === "unsupported") return { ok: false, bytes: 0, why: "no dictionary offered earlier" };
    if (!globalThis.isSecureContext)
      return { ok: false, bytes: 0, why: "not a secure context: browsers use RFC 9842 only over https or on localhost" };
    const url = this._current.url;
    // A dictionary is usable a few milliseconds after its body was read: a second look if the
    // first one came too soon after the last step.
    for (let attempt = 0; attempt < 2; attempt++) {
      const t0 = performance.now();
      const signal = deadline(this.timeout);
      let response;
      try {
        response = await fetch(url, { method: "HEAD", cache: "no-store", ...(signal && { signal }) });
      } catch (e) {
        throw timedOut(e, signal, url, this.timeout);
      }
      const timing = await timingOf(url, t0);
      const bytes = timing ? timing.transferSize : 0;
      // A failure (the LOD gone, a 503 from something in between) says nothing about
      // dictionaries: the next step probes again.
      if (!response.ok) return { ok: false, bytes, why: `the dictionary probe was answered ${response.status}` };
      const coding = (response.headers.get("content-encoding") || "").toLowerCase();
      const pattern = response.headers.get("use-as-dictionary");
      if (coding === "dcz" || coding === "dcb") {
        this._missed = 0;
        if (!pattern || matchesDictionary(pattern, url, target.url)) return { ok: true, bytes, why: "" };
        return { ok: false, bytes, why: "the held LOD is not a dictionary for the next one" };
      }
      if (!pattern) {
        this._dictionary = "unsupported";
        return { ok: false, bytes, why: "the server offers no dictionaries" };
      }
      if (attempt === 0) await new Promise((r) => setTimeout(r, 100));
      else {
        // A browser that has the feature can still miss once (the dictionary not stored yet, a
        // cache evicted); one that lacks it misses every time: it is given up after MISSES steps.
        if (++this._missed >= MISSES) this._dictionary = "unsupported";
        return { ok: false, bytes, why: "the browser offered no dictionary" };
      }
    }
    return { ok: false, bytes: 0, why: "" };
  }

  /** The held LOD's bytes and strong ETag: the base of an RFC 3229 request. */
  async _base() {
    if (this._held) return { ...this._held, moved: 0 };
    // The LOD the page was loaded with: fetched once (usually from the HTTP cache, or a
    // few dozen dictionary-compressed bytes against itself).
    const got = await this._plainGet(this._current, () => {}, () => {});
    if (got.status !== 200) throw new Error(`fetching the held LOD ${this._current.url}: HTTP ${got.status}`);
    const checked = await this._checked({ ...got }, this._current);
    this._held = { url: this._current.url, etag: checked.etag, weak: checked.weak, bytes: checked.bytes };
    if (this.representations.includes(this._current)) this._listed = this._held;
    return { ...this._held, moved: got.transferSize || 0 };
  }

  /** A plain GET of `rep`, read no further than `limit` (sizeBound by default); past a bound
   * from the MPD, once more under the fixed cap alone, since the MPD's figure may be out of
   * date (a model replaced since it was read), and `note` hears of it. */
  async _plainGet(rep, progress, note, limit = sizeBound(rep, this.player.maxBytes)) {
    const maxBytes = this.player.maxBytes;
    try {
      return await fetchBody(rep.url, {}, progress, { expected: rep.bytes, limit, timeout: this.timeout });
    } catch (e) {
      if (!(e instanceof TooLarge) || limit >= maxBytes) throw e;
      note(`${rep.id} is larger than its MPD says`);
      return fetchBody(rep.url, {}, progress, { expected: null, limit: maxBytes, timeout: this.timeout });
    }
  }

  /** Checks `got.bytes` against its ETag when the tag is a SHA-256 (tower-delta's); returns
   * the result with the tag's opaque part as `etag`, and `weak` set for a W/ tag the check
   * could not vouch for: such a tag promises equivalent bytes only, never a delta base. (A weak
   * SHA-256 tag whose hash the bytes match names them exactly: `serve` weakens the tag of a
   * br or gzip copy, and the browser has undone the coding.) */
  async _checked(got, target) {
    if (got.status !== 200 && got.status !== 226) throw new Error(`${target.url}: HTTP ${got.status}`);
    const opaque = (got.etag || "").replace(/^W\//, "");
    const tag = /^"([A-Za-z0-9_-]{43})"$/.exec(opaque);
    if (tag) {
      const digest = await sha256(got.bytes);
      if (base64url(digest) !== tag[1])
        throw new Error(`${got.transport || "response"}: what arrived for ${target.id} does not match its ETag`);
    }
    return { ...got, etag: opaque || null, weak: /^W\//.test(got.etag || "") && !tag };
  }

  /**
   * The optional automatic policy: every `interval` ms, while the page is visible and the
   * model's canvas on screen, step up one representation if the last step was fast, that is,
   * finished within `fastMs` (a slow link or a slow renderer both make steps slow, and both
   * are reasons to stop refining). Stops at `max` (an id) or the top.
   * @returns {() => void} stops the policy
   */
  auto(options = {}) {
    this.stopAuto();
    const interval = options.interval ?? 1000;
    const fastMs = options.fastMs ?? 1000;
    const max = options.max ? this.find(options.max) : null;
    const canvas = options.visibilityTarget || this.element.closest("x3d") || this.element;
    let onScreen = true;
    let observer = null;
    if (globalThis.IntersectionObserver) {
      observer = new IntersectionObserver((entries) => (onScreen = entries.some((e) => e.isIntersecting)));
      observer.observe(canvas);
    }
    let busy = false;
    let failures = 0;
    const tick = async () => {
      if (busy || document.visibilityState === "hidden" || !onScreen) return;
      const at = this._current ? this.representations.indexOf(this._current) : -1;
      // A LOD the MPD does not list (a cut): there is no "next" to refine to from it.
      if (at < 0) return this.stopAuto("the model shows a LOD its MPD does not list");
      const top = max ? this.representations.indexOf(max) : this.representations.length - 1;
      if (at >= top) return this.stopAuto("reached the top");
      const last = this.history[this.history.length - 1];
      if (last && !last.error && last.ms > fastMs) return this.stopAuto(`the last step took ${last.ms} ms`);
      busy = true;
      const quiet = { error: () => {} };
      try {
        // "The next one up" is decided when the step runs, not now: a step the page asked for
        // may be queued before it (to the top, say), and refining must not undo it.
        await this._enqueue(() => {
          const now = this._current ? this.representations.indexOf(this._current) : -1;
          return now >= 0 && now < top ? this._change(this.representations[now + 1].id, quiet) : null;
        }, quiet);
        failures = 0;
      } catch {
        // Reported through the "error" event; tried again on the next tick, three times.
        if (++failures >= 3) this.stopAuto("three steps in a row failed");
      } finally {
        busy = false;
      }
    };
    const timer = setInterval(tick, interval);
    this._auto = () => {
      clearInterval(timer);
      if (observer) observer.disconnect();
    };
    tick();
    // Through stopAuto, so that the policy is known to have stopped (and says so) however
    // it was stopped.
    return () => this.stopAuto();
  }

  /** Stops the automatic policy; its "autostop" event's `detail.reason` says why ("stopped"
   * when asked to). */
  stopAuto(reason = "stopped") {
    if (this._auto) {
      const stop = this._auto;
      this._auto = null;
      stop();
      this.dispatchEvent(new CustomEvent("autostop", { detail: { reason } }));
    }
  }

  /** SHA-256 (hex) of the geometry the page holds for this model (see geometry.js). */
  async geometryHash() {
    const root = await this.adapter.ready(this.element);
    return geometryHash(this.adapter.geometry(root));
  }
}

/** Faces of a parsed LOD: polygons of its IndexedFaceSets, triangles of its
 * IndexedTriangleSets. */
function faceCount(lod) {
  let faces = 0;
  for (const node of lod) {
    const tokens = node.index.trim().split(/[\s,]+/).filter(Boolean);
    if (node.kind === "indexedtriangleset") faces += Math.floor(tokens.length / 3);
    else faces += tokens.filter((t) => t === "-1").length + (tokens.length && tokens[tokens.length - 1] !== "-1" ? 1 : 0);
  }
  return faces;
}

function transportOf(got) {
  const coding = got.encoding || "";
  if (coding === "dcz" || coding === "dcb") return "dictionary";
  if (got.transferSize === 0 && got.bytes_moved === 0) return "cache";
  return "identity";
}

/** The most a body for `target` may hold: twice the MPD's size of it (in case the figure is
 * older than the file) when the MPD gives one, never more than `maxBytes`. */
function sizeBound(target, maxBytes) {
  const bytes = target && target.bytes;
  return Number.isFinite(bytes) && bytes > 0 ? Math.min(maxBytes, 2 * bytes + 65536) : maxBytes;
}

/** A response body past the bound it was read with. */
class TooLarge extends Error {}

/** A signal that aborts a request, body included, `ms` after it starts (null for no deadline). */
function deadline(ms) {
  return ms > 0 && Number.isFinite(ms) ? AbortSignal.timeout(ms) : null;
}

/** What a request failed with, said as a deadline passed when that is why (the body's reader
 * rejects with a plain AbortError then, not the signal's TimeoutError). */
function timedOut(e, signal, url, ms) {
  return signal && signal.aborted ? new Error(`${url}: no complete answer within ${ms} ms`) : e;
}

/**
 * GETs `url`, reading the body chunk by chunk for progress events, and no further than
 * `limit` bytes (as the browser hands them over, Content-Encoding undone): past it the read is
 * cancelled and a TooLarge thrown. Returns the body, status, ETag, Content-Encoding, IM, and
 * what resource timing says moved: `bytes_moved` is the body as it was on the wire
 * (encodedBodySize), `transferSize` adds the headers (0 from cache). Past `timeout` ms the
 * request is aborted, wherever it is.
 */
async function fetchBody(url, init, progress, { expected = null, limit, timeout }) {
  const signal = deadline(timeout);
  try {
    return await readBody(url, signal ? { ...init, signal } : init, progress, expected, limit);
  } catch (e) {
    throw timedOut(e, signal, url, timeout);
  }
}

async function readBody(url, init, progress, expected, limit) {
  const t0 = performance.now();
  progress("request", { url });
  const response = await fetch(url, init);
  const encoding = (response.headers.get("content-encoding") || "").toLowerCase() || null;
  const length = Number(response.headers.get("content-length")) || null;
  const tooLarge = () => new TooLarge(`${url}: the response is larger than ${limit} bytes`);
  // Without a coding, Content-Length is what will arrive (the browser holds the server to it).
  if (!encoding && length > limit) {
    if (response.body) response.body.cancel().catch(() => {});
    throw tooLarge();
  }
  const total = encoding ? expected : length;
  const chunks = [];
  let loaded = 0;
  if (response.body) {
    const reader = response.body.getReader();
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      loaded += value.length;
      if (loaded > limit) {
        reader.cancel().catch(() => {});
        throw tooLarge();
      }
      chunks.push(value);
      progress("transfer", { url, loaded, total });
    }
  }
  const bytes = new Uint8Array(loaded);
  let at = 0;
  for (const c of chunks) {
    bytes.set(c, at);
    at += c.length;
  }
  const timing = await timingOf(url, t0);
  return {
    status: response.status,
    url: response.url,
    bytes,
    etag: response.headers.get("etag"),
    deltaBase: response.headers.get("delta-base"),
    im: (response.headers.get("im") || "").toLowerCase() || null,
    encoding,
    bytes_moved: timing ? timing.encodedBodySize : null,
    transferSize: timing ? timing.transferSize : null,
  };
}

/** Resource timing entries the player's own observer saw, oldest first, at most TIMINGS_KEPT.
 * The page's buffer (shared with the page's own code, 250 entries by default) stops taking
 * entries once full, and a long session fills it; an observer hears of every entry. */
const timings = [];
const TIMINGS_KEPT = 256;
let observing = false;

function observeTimings() {
  if (observing || !globalThis.PerformanceObserver) return;
  try {
    new PerformanceObserver((list) => {
      timings.push(...list.getEntries());
      if (timings.length > TIMINGS_KEPT) timings.splice(0, timings.length - TIMINGS_KEPT);
    }).observe({ type: "resource" });
    observing = true;
  } catch {
    // No resource timing here: reports say null for the bytes moved.
  }
}

/** The resource timing entry of the fetch of `url` started at `t0` (it can trail the body,
 * and an observer hears of it a little later still). */
async function timingOf(url, t0) {
  const href = new URL(url, document.baseURI).href;
  const mine = (e) => e.name === href && e.startTime >= t0 - 1;
  for (let i = 0; i < 60; i++) {
    const entries = performance.getEntriesByName(href, "resource").filter(mine);
    if (entries.length) return entries[entries.length - 1];
    const heard = timings.filter(mine);
    if (heard.length) return heard[heard.length - 1];
    await new Promise((r) => setTimeout(r, i < 40 ? 5 : 25));
  }
  return null;
}

/** An IM header's instance-manipulations, in the order the server applied them. */
function imList(im) {
  return (im || "")
    .split(",")
    .map((s) => s.trim())
    .filter(Boolean);
}

/** Rebuilds a 226's instance from `base`: undoes the IM list right to left, then checks
 * Delta-Base; `limit` (see sizeBound) bounds what the delta may expand to. `IM: gzip` alone
 * (a valid answer to `A-IM: vcdiff, gzip`) is the whole instance, gzipped. */
async function undelta(got, base, limit) {
  const ims = imList(got.im);
  const delta = ims[0] === "vcdiff";
  const layers = delta ? ims.slice(1) : ims;
  if (layers.length === 0 && !delta) throw new Error(`delta: a 226 without an IM`);
  for (const coding of layers)
    if (coding !== "gzip" && coding !== "deflate") throw new Error(`delta: unsupported IM "${got.im}"`);
  if (delta && got.deltaBase && got.deltaBase.replace(/^W\//, "") !== base.etag)
    throw new Error("delta: the server used a base the page does not hold");
  // A delta is never much larger than its target: what a gzip or deflate layer inflates to is
  // bounded as the Rust decoder bounds a window's sections, before the VCDIFF cap applies.
  const inflated = delta ? 4 * limit + 65536 : limit;
  let body = got.bytes;
  for (const coding of layers.slice().reverse()) body = await inflate(body, coding, inflated);
  if (!delta) return body;
  try {
    return decodeVcdiff(base.bytes, body, limit);
  } catch (e) {
    throw new Error(`delta: ${e.message}`);
  }
}

/** `body` decompressed with `coding` (a DecompressionStream format), refused once it passes
 * `limit` bytes: a few kilobytes of gzip can claim gigabytes. */
export async function inflate(body, coding, limit) {
  let reader;
  try {
    reader = new Blob([body]).stream().pipeThrough(new DecompressionStream(coding)).getReader();
  } catch (e) {
    throw new Error(`delta: the ${coding} layer does not decompress (${e.message})`);
  }
  const chunks = [];
  let total = 0;
  for (;;) {
    let step;
    try {
      step = await reader.read();
    } catch (e) {
      throw new Error(`delta: the ${coding} layer does not decompress (${e.message})`);
    }
    if (step.done) break;
    total += step.value.length;
    if (total > limit) {
      await reader.cancel();
      throw new Error(`delta: the ${coding} layer inflates past ${limit} bytes`);
    }
    chunks.push(step.value);
  }
  const out = new Uint8Array(total);
  let at = 0;
  for (const c of chunks) {
    out.set(c, at);
    at += c.length;
  }
  return out;
}

/** Does Use-As-Dictionary's `match` (a URL pattern, RFC 9842 §2.1.1) cover `url`? The
 * browser's own URLPattern decides where it has one, as it is what decides which dictionary the
 * browser offers; elsewhere only `*` wildcards are understood. */
function matchesDictionary(header, dictionaryUrl, url) {
  const m = /(?:^|[;,\s])match="((?:[^"\\]|\\.)*)"/.exec(header);
  if (!m) return false;
  const source = m[1].replace(/\\(.)/g, "$1");
  const target = new URL(url, document.baseURI);
  if (globalThis.URLPattern) {
    try {
      return new URLPattern(source, dictionaryUrl).test(target.href);
    } catch {
      return false;
    }
  }
  const pattern = new URL(source, dictionaryUrl);
  if (pattern.origin !== target.origin) return false;
  const escaped = decodeURI(pattern.pathname + pattern.search)
    .split("*")
    .map((s) => s.replace(/[.+?^${}()|[\]\\]/g, "\\$&"))
    .join(".*");
  return new RegExp(`^${escaped}$`).test(decodeURI(target.pathname + target.search));
}

function base64url(bytes) {
  let s = "";
  for (const b of bytes) s += String.fromCharCode(b);
  return btoa(s).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

/** An element by id, or by DEF (X3D's name; HTML attribute names are case-insensitive). */
function findElement(key) {
  // DEF first, and an id only on a node of the scene: a page element that shares the name
  // (a button "up", a span "status") is not the model.
  const byDef = document.querySelector(`[DEF="${CSS.escape(key)}"]`);
  if (byDef) return byDef;
  const byId = document.getElementById(key);
  return byId && byId.closest("x3d, scene") ? byId : null;
}

/** The first URL of an Inline's MFString `url` field. */
function inlineUrl(element) {
  const raw = (element.getAttribute("url") || "").trim();
  const quoted = /^"([^"]*)"/.exec(raw) || /^'([^']*)'/.exec(raw);
  return quoted ? quoted[1] : raw.split(/\s+/)[0] || null;
}

/**
 * The representations of an MPD, lowest first, with absolute URLs (BaseURLs resolved from the
 * MPD down to the Representation, as DASH does) and tower-delta's face/vertex/byte counts
 * where the SupplementalProperty gives them.
 */
export function parseMpd(text, mpdUrl) {
  const doc = new DOMParser().parseFromString(text, "application/xml");
  if (doc.getElementsByTagName("parsererror")[0]) throw new Error("the MPD is not well-formed XML");
  const childBase = (element, base) => {
    for (let c = element.firstElementChild; c; c = c.nextElementSibling)
      if (c.localName === "BaseURL") return new URL(c.textContent.trim(), base).href;
    return base;
  };
  // By local name in any namespace: an MPD may spell its elements with a prefix (`<d:Period>`).
  const all = (element, name) => element.getElementsByTagNameNS("*", name);
  const out = [];
  const mpd = doc.documentElement;
  const mpdBase = childBase(mpd, mpdUrl);
  for (const period of all(mpd, "Period")) {
    const periodBase = childBase(period, mpdBase);
    for (const set of all(period, "AdaptationSet")) {
      const setBase = childBase(set, periodBase);
      for (const rep of all(set, "Representation")) {
        const r = {
          id: rep.getAttribute("id"),
          url: childBase(rep, setBase),
          bandwidth: Number(rep.getAttribute("bandwidth")) || 0,
          qualityRanking: Number(rep.getAttribute("qualityRanking")) || 0,
          faces: null,
          vertices: null,
          bytes: null,
        };
        // A Representation with no BaseURL of its own or above it names no file of its own.
        if (r.url === new URL(mpdUrl).href) continue;
        for (const p of all(rep, "SupplementalProperty")) {
          if (!(p.getAttribute("schemeIdUri") || "").startsWith("urn:tower-delta:lod:")) continue;
          for (const kv of (p.getAttribute("value") || "").split(",")) {
            const [k, v] = kv.split("=").map((x) => (x || "").trim());
            if (k in r && r[k] === null && v !== "") r[k] = Number(v);
          }
        }
        out.push(r);
      }
    }
  }
  out.sort((a, b) => a.bandwidth - b.bandwidth || b.qualityRanking - a.qualityRanking);
  return out;
}

export { hex };
