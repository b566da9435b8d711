// A VCDIFF (RFC 3284) decoder for the page: what the player needs to apply a `226 IM Used`
// delta from tower-delta's DeltaLayer. No dependencies, synchronous, strict: every length and
// address is checked, and an error names what was wrong, so a corrupt delta is reported and
// never half-applied.
//
// Supported: the default code table, source and target windows, an application header
// (skipped), and xdelta3's per-window Adler-32 (Win_Indicator bit 0x04), which is checked.
// Refused, with a VcdiffError: secondary compression (VCD_DECOMPRESS, Delta_Indicator bits)
// and application-defined code tables (VCD_CODETABLE) — tower-delta's encoder never emits them.

/** A delta that cannot be decoded: malformed, truncated, or using a feature we refuse. */
export class VcdiffError extends Error {
  constructor(message) {
    super(`vcdiff: ${message}`);
    this.name = "VcdiffError";
  }
}

const NOOP = 0;
const ADD = 1;
const RUN = 2;
const COPY = 3;

// RFC 3284 §5.6, built the way the RFC lists it: [type1, size1, mode1, type2, size2, mode2].
const CODE_TABLE = (() => {
  const t = [[RUN, 0, 0, NOOP, 0, 0]];
  for (let size = 0; size <= 17; size++) t.push([ADD, size, 0, NOOP, 0, 0]);
  for (let mode = 0; mode <= 8; mode++) {
    t.push([COPY, 0, mode, NOOP, 0, 0]);
    for (let size = 4; size <= 18; size++) t.push([COPY, size, mode, NOOP, 0, 0]);
  }
  for (let mode = 0; mode <= 5; mode++)
    for (let add = 1; add <= 4; add++) for (let copy = 4; copy <= 6; copy++) t.push([ADD, add, 0, COPY, copy, mode]);
  for (let mode = 6; mode <= 8; mode++) for (let add = 1; add <= 4; add++) t.push([ADD, add, 0, COPY, 4, mode]);
  for (let mode = 0; mode <= 8; mode++) t.push([COPY, 4, mode, ADD, 1, 0]);
  return t;
})();

const NEAR = 4;
const SAME = 3;

class Reader {
  constructor(bytes, start, end, what) {
    this.bytes = bytes;
    this.pos = start;
    this.end = end;
    this.what = what;
  }
  byte() {
    if (this.pos >= this.end) throw new VcdiffError(`${this.what} ends early`);
    return this.bytes[this.pos++];
  }
  // RFC 3284 §2: base-128, most significant digit first. Kept below 2^53 (and 2^32 in
  // practice: no window of ours is larger).
  integer() {
    let value = 0;
    for (let i = 0; i < 8; i++) {
      const b = this.byte();
      value = value * 128 + (b & 0x7f);
      if (value > Number.MAX_SAFE_INTEGER / 128) throw new VcdiffError(`${this.what}: integer too large`);
      if (!(b & 0x80)) return value;
    }
    throw new VcdiffError(`${this.what}: integer longer than 8 bytes`);
  }
  take(n) {
    if (n > this.end - this.pos) throw new VcdiffError(`${this.what} ends early`);
    const start = this.pos;
    this.pos += n;
    return start;
  }
}

/**
 * Decodes `delta` against `source` (the dictionary: the LOD the page holds).
 * @param {Uint8Array} source
 * @param {Uint8Array} delta
 * @param {number} [maxOutput] the most bytes the target may have (default 256 MiB), checked
 *   before each window is allocated
 * @returns {Uint8Array} the target
 */
export function decodeVcdiff(source, delta, maxOutput = 1 << 28) {
  const r = new Reader(delta, 0, delta.length, "header");
  if (r.byte() !== 0xd6 || r.byte() !== 0xc3 || r.byte() !== 0xc4) throw new VcdiffError("not a VCDIFF delta (magic)");
  const version = r.byte();
  // 0x53 is open-vcdiff's 'S' format (interleaved sections, a varint checksum), which this
  // decoder does not read: refused by name rather than misread.
  if (version === 0x53) throw new VcdiffError("open-vcdiff's interleaved format (version 'S') is not supported");
  if (version !== 0) throw new VcdiffError(`unknown version ${version}`);
  const indicator = r.byte();
  if (indicator & 0x01) throw new VcdiffError("secondary compression is not supported");
  if (indicator & 0x02) throw new VcdiffError("application-defined code tables are not supported");
  if (indicator & 0xf8) throw new VcdiffError("reserved header indicator bits set");
  if (indicator & 0x04) r.take(r.integer());

  // One buffer for the whole output, grown by doubling: a window's target segment is a view
  // of it, so many VCD_TARGET windows cost linear time, not a copy of everything each.
  const out = { bytes: new Uint8Array(0), length: 0 };
  while (r.pos < delta.length) {
    const window = decodeWindow(delta, r, source, out.bytes.subarray(0, out.length), out.length, maxOutput);
    if (out.length === 0 && r.pos >= delta.length) return window;
    if (out.length + window.length > out.bytes.length) {
      const grown = new Uint8Array(Math.min(maxOutput, Math.max(out.length + window.length, 2 * out.bytes.length)));
      grown.set(out.bytes.subarray(0, out.length));
      out.bytes = grown;
    }
    out.bytes.set(window, out.length);
    out.length += window.length;
  }
  return out.bytes.subarray(0, out.length);
}

function decodeWindow(delta, r, source, decoded, decodedSoFar, maxOutput) {
  r.what = "window header";
  const winIndicator = r.byte();
  if (winIndicator & 0xf8) throw new VcdiffError("reserved window indicator bits set");
  if ((winIndicator & 0x03) === 0x03) throw new VcdiffError("window uses both source and target segments");
  let segment = new Uint8Array(0);
  if (winIndicator & 0x03) {
    const length = r.integer();
    const position = r.integer();
    if (winIndicator & 0x01) {
      if (position + length > source.length) throw new VcdiffError("source segment outside the base");
      segment = source.subarray(position, position + length);
    } else {
      if (position + length > decodedSoFar) throw new VcdiffError("target segment outside the output so far");
      segment = decoded.subarray(position, position + length);
    }
  }
  const encodingLength = r.integer();
  const encodingEnd = r.pos + encodingLength;
  if (encodingEnd > delta.length) throw new VcdiffError("window ends early");
  const targetLength = r.integer();
  // Checked before anything is allocated: a RUN turns a few bytes into any length.
  if (decodedSoFar + targetLength > maxOutput)
    throw new VcdiffError(`output larger than the ${maxOutput} bytes expected`);
  if (r.byte() !== 0) throw new VcdiffError("compressed sections are not supported");
  const dataLength = r.integer();
  const instLength = r.integer();
  const addrLength = r.integer();
  let checksum = null;
  if (winIndicator & 0x04) {
    const at = r.take(4);
    checksum = ((delta[at] << 24) | (delta[at + 1] << 16) | (delta[at + 2] << 8) | delta[at + 3]) >>> 0;
  }
  if (r.pos + dataLength + instLength + addrLength !== encodingEnd)
    throw new VcdiffError("section lengths do not add up to the window length");
  const data = new Reader(delta, r.pos, r.pos + dataLength, "data section");
  const inst = new Reader(delta, data.end, data.end + instLength, "instruction section");
  const addr = new Reader(delta, inst.end, inst.end + addrLength, "address section");
  r.pos = encodingEnd;

  const target = new Uint8Array(targetLength);
  const near = new Array(NEAR).fill(0);
  const same = new Array(SAME * 256).fill(0);
  let nextNear = 0;
  let out = 0;
  const sourceLength = segment.length;

  const run = (type, tableSize, mode) => {
    if (type === NOOP) return;
    const size = tableSize === 0 ? inst.integer() : tableSize;
    if (size > targetLength - out) throw new VcdiffError("instruction writes past the target window");
    if (type === ADD) {
      const at = data.take(size);
      target.set(delta.subarray(at, at + size), out);
      out += size;
    } else if (type === RUN) {
      target.fill(data.byte(), out, out + size);
      out += size;
    } else {
      const here = sourceLength + out;
      let address;
      if (mode === 0) address = addr.integer();
      else if (mode === 1) address = here - addr.integer();
      else if (mode < 2 + NEAR) address = near[mode - 2] + addr.integer();
      else address = same[(mode - 2 - NEAR) * 256 + addr.byte()];
      if (address < 0 || address >= here) throw new VcdiffError("COPY address out of range");
      near[nextNear] = address;
      nextNear = (nextNear + 1) % NEAR;
      same[address % (SAME * 256)] = address;
      // Byte by byte where the copy overlaps what it writes (RFC 3284 §3: a run-like copy).
      for (let i = 0; i < size; i++) {
        const from = address + i;
        target[out++] = from < sourceLength ? segment[from] : target[from - sourceLength];
      }
    }
  };
  while (inst.pos < inst.end) {
    const [t1, s1, m1, t2, s2, m2] = CODE_TABLE[inst.byte()];
    run(t1, s1, m1);
    run(t2, s2, m2);
  }
  if (out !== targetLength) throw new VcdiffError("window decodes to fewer bytes than it declares");
  if (data.pos !== data.end || addr.pos !== addr.end) throw new VcdiffError("unused bytes in the window");
  if (checksum !== null && adler32(target) !== checksum) throw new VcdiffError("window checksum mismatch");
  return target;
}

function adler32(bytes) {
  let a = 1;
  let b = 0;
  for (let i = 0; i < bytes.length; ) {
    const end = Math.min(i + 5552, bytes.length);
    for (; i < end; i++) {
      a += bytes[i];
      b += a;
    }
    a %= 65521;
    b %= 65521;
  }
  return ((b << 16) | a) >>> 0;
}
