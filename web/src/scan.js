// @ts-check
// Scan files read as the CLI reads them (src/io/scan/): KITTI .bin, nuScenes .pcd.bin, PCD (DATA ascii,
// binary and binary_compressed) and PLY (ascii and binary_little_endian), with the CLI's limits, field
// names and messages, so that a file gives the page the same points (and the same refusals) as
// `fidnet segment` (the contract: docs/scan-formats.md). tests/scan_vectors/ holds both readers to one set of files (web/test/scan_vectors.test.js
// here, tests/scan_vectors.rs for the CLI).
// Parsed here rather than with three.js's loaders: those drop the CLI's checks (truncation, duplicate
// or multi-valued fields, integer coordinates) and PLYLoader keeps no intensity unless told its name.
// Text is handled as the CLI's Rust handles it: keywords and names compared in ASCII case, header lines
// trimmed of Unicode White_Space (not of a byte-order mark), data tokens split at ASCII whitespace
// (space, \t, \n, \f, \r; not \v), f32 values rounded once from their decimal text.

// BEGIN generated from src/limits.rs by tests/scan_vectors.rs (FIDNET_WRITE_LIMITS=1 cargo test --test scan_vectors)
/** Largest scan file read (bytes), as the CLI (fidnet::limits::MAX_SCAN_BYTES). */
export const MAX_SCAN_BYTES = 268435456;
/** Most points in one scan, as the CLI (fidnet::limits::MAX_SCAN_POINTS). */
export const MAX_SCAN_POINTS = 4000000;
/** Largest |intensity| taken as a measurement (fidnet::limits::MAX_ABS_INTENSITY). */
export const MAX_ABS_INTENSITY = 1000000.0;
/** Most output bytes one LZF input byte can give (fidnet::io::scan::lzf::MAX_RATIO). */
export const LZF_MAX_RATIO = 88;
// END generated from src/limits.rs

/**
 * An error a user can act on (bad file, no WebGPU, image size without a plan). For a scan, `kind` is
 * the CLI's error variant: 'format' (fidnet::Error::Format), 'unusable' (Error::UnusableScan) or
 * 'limit' (Error::Limit); the page's other errors use 'load', 'webgpu', 'size', 'input', 'nonfinite'.
 */
export class FidnetError extends Error {
  /**
   * @param {string} message
   * @param {string} kind
   */
  constructor(message, kind) {
    super(message);
    this.name = 'FidnetError';
    /** @type {string} */
    this.kind = kind;
  }
}

/** @typedef {'kitti' | 'nuscenes' | 'pcd' | 'ply'} ScanFormat */

/**
 * The format a file name implies (`.pcd.bin` before `.bin`), as ScanFormat::from_path.
 * @param {string} name
 * @returns {ScanFormat | null}
 */
export function scanFormat(name) {
  const n = asciiLower(name);
  if (n.endsWith('.pcd.bin')) return 'nuscenes';
  if (n.endsWith('.bin')) return 'kitti';
  if (n.endsWith('.pcd')) return 'pcd';
  if (n.endsWith('.ply')) return 'ply';
  return null;
}

/**
 * What a decoder reports to: the file's name (messages start with it), the point limit, and whether
 * the file has rings.
 * @typedef {object} Ctx
 * @property {string} name
 * @property {number} limit
 * @property {(msg: string) => never} fail a format error naming the file
 * @property {(n: number) => void} count checks a point count against the limits before it is allocated
 */

/**
 * @typedef {object} ParsedScan
 * @property {Float32Array} points x, y, z, intensity per point, as stored
 * @property {number} n points
 * @property {boolean} rings whether the file has a ring field
 * @property {Uint16Array | null} ring the ring index per point, when it has one
 * @property {number} badCoords points with a non-finite coordinate (the projection leaves them out)
 * @property {number} badIntensities intensities that are not a measurement (projected as 0)
 */

/**
 * @typedef {object} Decoded
 * @property {Float32Array} points
 * @property {Uint16Array | null} ring
 */

/**
 * Reads a scan the way the CLI does and returns x, y, z, intensity per point plus counts of the values
 * the projection leaves out (non-finite coordinates) or replaces (intensities).
 * @param {ArrayBuffer} bytes
 * @param {string} name the file name (its extension picks the format)
 * @param {number} [maxPoints] the page's capacity (at most MAX_SCAN_POINTS)
 * @returns {ParsedScan}
 */
export function parseScan(bytes, name, maxPoints = MAX_SCAN_POINTS) {
  const format = scanFormat(name);
  if (!format) {
    throw new FidnetError(`${name}: unknown extension; the page reads KITTI .bin, nuScenes .pcd.bin, .pcd and .ply`, 'format');
  }
  if (bytes.byteLength > MAX_SCAN_BYTES) {
    throw new FidnetError(`${name}: ${bytes.byteLength} bytes exceed the limit of ${MAX_SCAN_BYTES} bytes`, 'limit');
  }
  const unusable = (/** @type {string} */ what) => new FidnetError(`${name}: ${what} contains no points`, 'unusable');
  if (bytes.byteLength === 0) throw unusable('the file is empty (0 bytes): it');
  const limit = Math.min(maxPoints, MAX_SCAN_POINTS);
  /** @type {Ctx} */
  const ctx = {
    name,
    limit,
    fail(msg) {
      throw new FidnetError(`${name}: ${msg}`, 'format');
    },
    count(n) {
      if (n > MAX_SCAN_POINTS) throw new FidnetError(`${name}: points in the scan: ${n} exceeds the limit of ${MAX_SCAN_POINTS}`, 'limit');
      if (n > limit) throw new FidnetError(`${name}: ${n} points exceed the limit of ${limit}`, 'limit');
    },
  };
  const { points, ring } = DECODERS[format](new Uint8Array(bytes), ctx);
  if (points.length === 0) throw unusable('the scan');
  // `rings`: the file has ring indices, which the CLI's default projection takes rows from and the
  // page does not (its plans project by elevation, as `--projection spherical`).
  return { points, n: points.length / 4, rings: ring !== null, ring, ...badValues(points) };
}

/**
 * Points with a non-finite coordinate, and intensities that are not a measurement.
 * @param {Float32Array} points
 */
function badValues(points) {
  let badCoords = 0;
  let badIntensities = 0;
  for (let o = 0; o < points.length; o += 4) {
    if (!Number.isFinite(points[o]) || !Number.isFinite(points[o + 1]) || !Number.isFinite(points[o + 2])) badCoords++;
    const v = points[o + 3];
    if (!Number.isFinite(v) || Math.abs(v) > MAX_ABS_INTENSITY) badIntensities++;
  }
  return { badCoords, badIntensities };
}

/** @type {Record<ScanFormat, (u8: Uint8Array, ctx: Ctx) => Decoded>} */
const DECODERS = { kitti: rawFloats(4), nuscenes: rawFloats(5), pcd: parsePcd, ply: parsePly };

/**
 * Rows of `k` little-endian f32 (x, y, z, intensity first, then the ring); the count is checked before copying.
 * @param {number} k
 * @returns {(u8: Uint8Array, ctx: Ctx) => Decoded}
 */
function rawFloats(k) {
  return (u8, ctx) => {
    const row = 4 * k;
    if (u8.byteLength % row !== 0) {
      ctx.fail(
        `size ${u8.byteLength} bytes is not a multiple of ${row} bytes (one point = ${k} little-endian f32: ` +
          `${k === 5 ? 'x, y, z, intensity, ring' : 'x, y, z, intensity'}); the file is truncated or not in this format`,
      );
    }
    const n = u8.byteLength / row;
    ctx.count(n);
    const src = new DataView(u8.buffer, u8.byteOffset, u8.byteLength);
    const out = new Float32Array(n * 4);
    const ring = k === 5 ? new Uint16Array(n) : null;
    for (let i = 0; i < n; i++) {
      for (let j = 0; j < 4; j++) out[4 * i + j] = src.getFloat32(i * row + 4 * j, true);
      if (ring) ring[i] = checkRing(src.getFloat32(i * row + 16, true), i, ctx);
    }
    return { points: out, ring };
  };
}

// --- text as Rust sees it ------------------------------------------------------------------------

/** @param {string} s */
const asciiLower = (s) => s.replace(/[A-Z]+/g, (c) => c.toLowerCase());
/** @param {string} s */
const asciiUpper = (s) => s.replace(/[a-z]+/g, (c) => c.toUpperCase());
// Unicode White_Space, what Rust's str::trim removes (JS's trim also takes U+FEFF and leaves U+0085).
const WS = '\\t\\n\\v\\f\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000';
const TRIM = new RegExp(`^[${WS}]+|[${WS}]+$`, 'g');
/** @param {string} s */
const rustTrim = (s) => s.replace(TRIM, '');
/** ASCII whitespace as Rust's u8::is_ascii_whitespace (no \v). @param {number} b */
const isAsciiSpace = (b) => b === 32 || b === 9 || b === 10 || b === 12 || b === 13;
/** @param {string} s */
const words = (s) => {
  // Split at runs of ASCII whitespace (str::split_ascii_whitespace); by hand, as a regex split and a
  // filter allocate twice per line.
  /** @type {string[]} */
  const out = [];
  let start = -1;
  for (let i = 0; i <= s.length; i++) {
    const c = i < s.length ? s.charCodeAt(i) : 32;
    const space = c === 32 || c === 9 || c === 10 || c === 12 || c === 13;
    if (space) {
      if (start >= 0) out.push(s.slice(start, i));
      start = -1;
    } else if (start < 0) start = i;
  }
  return out;
};
const lossy = new TextDecoder('utf-8', { ignoreBOM: true }); // as String::from_utf8_lossy
const strict = new TextDecoder('utf-8', { fatal: true, ignoreBOM: true }); // as str::from_utf8

/**
 * A line as text through `decoder`, ASCII lines without it: a TextDecoder call per short line costs
 * several times the line itself, and ASCII decodes the same under both decoders.
 * @param {TextDecoder} decoder
 * @param {Uint8Array} u8
 */
function decodeLine(decoder, u8) {
  if (u8.length > 256) return decoder.decode(u8);
  for (let i = 0; i < u8.length; i++) if (u8[i] > 0x7f) return decoder.decode(u8);
  return String.fromCharCode.apply(null, /** @type {number[]} */ (/** @type {unknown} */ (u8)));
}
const U64_MAX = 2n ** 64n - 1n;

/**
 * A whole number as Rust's `usize` parses it (optional `+`, ASCII digits, at most 2^64 − 1), or null.
 * @param {string} w
 * @returns {bigint | null}
 */
function whole(w) {
  if (!/^\+?\d+$/.test(w)) return null;
  const v = BigInt(w);
  return v <= U64_MAX ? v : null;
}

// --- the record layout shared by PCD and PLY (src/io/scan/mod.rs Layout) -------------------------------

/** @typedef {'int8' | 'uint8' | 'int16' | 'uint16' | 'int32' | 'uint32' | 'int64' | 'uint64' | 'float32' | 'float64'} Scalar */
/** @typedef {{ name: string, ty: Scalar, count: number }} FieldDecl */
/** @typedef {{ name: string, ty: Scalar, offset: number, token: number }} Column */
/** @typedef {{ xyz: Column[], intensity: Column | null, ring: Column | null, rowBytes: number, rowTokens: number }} Layout */

/** @type {Record<Scalar, [number, boolean, (d: DataView, o: number) => number]>} bytes, float or not, and how one little-endian value reads */
const SCALARS = {
  int8: [1, false, (d, o) => d.getInt8(o)],
  uint8: [1, false, (d, o) => d.getUint8(o)],
  int16: [2, false, (d, o) => d.getInt16(o, true)],
  uint16: [2, false, (d, o) => d.getUint16(o, true)],
  int32: [4, false, (d, o) => d.getInt32(o, true)],
  uint32: [4, false, (d, o) => d.getUint32(o, true)],
  int64: [8, false, (d, o) => Number(d.getBigInt64(o, true))],
  uint64: [8, false, (d, o) => Number(d.getBigUint64(o, true))],
  float32: [4, true, (d, o) => d.getFloat32(o, true)],
  float64: [8, true, (d, o) => d.getFloat64(o, true)],
};
/** @param {Scalar} ty */
const size = (ty) => SCALARS[ty][0];
const FLOAT_TOKEN = /^[+-]?(?:inf|infinity|nan|(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)$/i;

/**
 * One ascii token as the type reads it (Rust's `str::parse` to f64, or to u64/i64 for integers), or
 * null when it is not one.
 * @param {Scalar} ty
 * @param {string} t
 * @returns {number | null}
 */
function parseToken(ty, t) {
  if (SCALARS[ty][1]) {
    if (!FLOAT_TOKEN.test(t)) return null;
    const last = t.charCodeAt(t.length - 1);
    if ((last >= 48 && last <= 57) || last === 46) return Number(t); // a finite number ends so
    if (/nan/i.test(t)) return NaN;
    if (/inf/i.test(t)) return t[0] === '-' ? -Infinity : Infinity;
    return Number(t);
  }
  const unsigned = ty.startsWith('u');
  if (!(unsigned ? /^\+?\d+$/ : /^[+-]?\d+$/).test(t)) return null;
  const v = BigInt(t);
  const ok = unsigned ? v <= U64_MAX : v >= -(2n ** 63n) && v < 2n ** 63n;
  return ok ? Number(v) : null;
}

const f32buf = new Float32Array(1);
const u32buf = new Uint32Array(f32buf.buffer);
const f64view = new DataView(new ArrayBuffer(8));

/**
 * A float token (already checked by FLOAT_TOKEN) rounded to f32 once, as Rust's `str::parse::<f32>`:
 * through f64 it would be rounded twice, which differs where the f64 lands exactly on the midpoint of
 * two f32 values; there the decimal text is compared with the midpoint exactly.
 * @param {string} t
 * @param {number} d the token as f64 (parseToken)
 */
function toF32(t, d) {
  const f = Math.fround(d);
  if (f === d || !Number.isFinite(d)) return f;
  // The f32 neighbour of f on d's side (past the largest f32, f is infinite: take 2^128 there).
  let lo, hi;
  if (!Number.isFinite(f)) {
    lo = Math.sign(d) * 3.4028234663852886e38;
    hi = Math.sign(d) * 2 ** 128;
  } else {
    f32buf[0] = f;
    if (f === 0) u32buf[0] = d > 0 ? 1 : 0x80000001;
    else u32buf[0] += Math.abs(d) > Math.abs(f) ? 1 : -1;
    [lo, hi] = Math.abs(f) < Math.abs(f32buf[0]) ? [f, f32buf[0]] : [f32buf[0], f];
  }
  const mid = (lo + hi) / 2;
  if (d !== mid) return f;
  const c = compareDecimal(t, Math.abs(mid));
  if (c === 0) return f; // a true tie: fround's ties-to-even
  return Math.fround(c > 0 ? hi : lo);
}

/**
 * The sign of |decimal t| − m, exactly (m > 0 finite). Digits past the 800th significant one are
 * folded into one sticky digit (an f32 midpoint has fewer than 200 significant digits).
 * @param {string} t
 * @param {number} m
 */
function compareDecimal(t, m) {
  const g = /^[+-]?(\d*)\.?(\d*)(?:e([+-]?\d+))?$/i.exec(t);
  if (!g) return 0;
  let digits = (g[1] + g[2]).replace(/^0+/, '');
  let e = Number(g[3] ?? 0) - g[2].length;
  if (!digits) return -1;
  if (digits.length > 800) {
    const rest = digits.slice(800);
    digits = digits.slice(0, 800);
    e += rest.length;
    if (/[1-9]/.test(rest)) {
      digits += '1';
      e -= 1;
    }
  }
  f64view.setFloat64(0, m);
  const bits = f64view.getBigUint64(0);
  const be = Number((bits >> 52n) & 0x7ffn);
  let M = bits & ((1n << 52n) - 1n);
  let k;
  if (be === 0) k = -1074;
  else {
    M |= 1n << 52n;
    k = be - 1075;
  }
  let L = BigInt(digits);
  let R = M;
  if (e >= 0) L *= 10n ** BigInt(e);
  else R *= 10n ** BigInt(-e);
  if (k >= 0) R <<= BigInt(k);
  else L <<= BigInt(-k);
  return L > R ? 1 : L < R ? -1 : 0;
}

/**
 * Which columns hold x, y, z, intensity and ring, from the declared `{name, ty, count}` fields.
 * @param {FieldDecl[]} fields
 * @param {string[]} intensityNames
 * @param {string} what 'field' or 'property'
 * @param {string} context where they were declared (for messages)
 * @param {Ctx} ctx
 * @returns {Layout}
 */
function layout(fields, intensityNames, what, context, ctx) {
  let bytes = 0n;
  let tokens = 0;
  const cols = fields.map((f) => {
    const c = { name: f.name, ty: f.ty, offset: Number(bytes), token: tokens };
    bytes += BigInt(size(f.ty)) * BigInt(f.count);
    tokens += f.count;
    if (bytes > U64_MAX) ctx.fail(`${context}: the record size overflows`);
    return c;
  });
  const names = fields.map((f) => f.name).join(' ');
  /** @param {string} name */
  const find = (name) => {
    const hits = fields.map((f, i) => /** @type {[FieldDecl, Column]} */ ([f, cols[i]])).filter(([f]) => asciiLower(f.name) === name);
    if (hits.length === 0) return null;
    if (hits.length > 1) ctx.fail(`${context}: ${what} '${name}' appears more than once (${names})`);
    const [f, c] = hits[0];
    if (f.count !== 1) ctx.fail(`${context}: ${what} '${f.name}' has ${f.count} values per point; it must have 1`);
    return c;
  };
  const xyz = ['x', 'y', 'z'].map((axis) => {
    const c = find(axis);
    if (!c) return ctx.fail(`${context}: no ${what} '${axis}' (found: ${names || 'none'}); x, y and z are required`);
    if (!SCALARS[c.ty][1]) ctx.fail(`${context}: ${what} '${axis}' is ${c.ty}; x, y and z must be 32- or 64-bit floats`);
    return c;
  });
  /** @type {Column | null} */
  let intensity = null;
  for (const n of intensityNames) if (!intensity) intensity = find(n);
  const ring = find('ring');
  return { xyz, intensity, ring, rowBytes: Number(bytes), rowTokens: tokens };
}

/**
 * A ring value as the CLI checks it (an integer in 0..=65535); fidnet's page projects spherically.
 * @param {number} v
 * @param {number} i
 * @param {Ctx} ctx
 */
function checkRing(v, i, ctx) {
  if (Number.isNaN(v) || v < 0 || !Number.isInteger(v) || v > 65535) ctx.fail(`point ${i}: ring value ${v} is not an integer in 0..=65535`);
  return v;
}

/**
 * `count` little-endian records from the start of `u8` (bytes after them are ignored); `planar`: the
 * fields stored one after another (PCD binary_compressed, decompressed), each `SIZE × COUNT × count` bytes.
 * @param {Layout} lay
 * @param {Uint8Array} u8
 * @param {number} count
 * @param {Ctx} ctx
 * @param {boolean} [planar]
 * @returns {Decoded}
 */
function decodeBinary(lay, u8, count, ctx, planar = false) {
  const needed = count * lay.rowBytes;
  if (!(needed <= u8.byteLength && lay.rowBytes > 0)) {
    ctx.fail(`the data is truncated: ${count} points × ${lay.rowBytes} bytes per point are declared, but only ${u8.byteLength} bytes of data follow the header`);
  }
  ctx.count(count);
  const d = new DataView(u8.buffer, u8.byteOffset, needed);
  const out = new Float32Array(count * 4);
  const ring = lay.ring ? new Uint16Array(count) : null;
  /** @type {(c: Column, i: number) => number} */
  const read = planar
    ? (c, i) => SCALARS[c.ty][2](d, count * c.offset + i * size(c.ty))
    : (c, i) => SCALARS[c.ty][2](d, i * lay.rowBytes + c.offset);
  for (let i = 0; i < count; i++) {
    for (let k = 0; k < 3; k++) out[4 * i + k] = read(lay.xyz[k], i);
    if (lay.intensity) out[4 * i + 3] = read(lay.intensity, i);
    if (lay.ring && ring) ring[i] = checkRing(read(lay.ring, i), i, ctx);
  }
  return { points: out, ring };
}

/**
 * Column `c` of point `i`'s tokens as its type reads it (rounded once to f32 when `f32`).
 * @param {string[]} tokens
 * @param {Column} c
 * @param {boolean} f32
 * @param {number} i
 * @param {Ctx} ctx
 */
function asciiValue(tokens, c, f32, i, ctx) {
  const t = tokens[c.token];
  const v = parseToken(c.ty, t);
  if (v === null) return ctx.fail(`point ${i}: '${t}' is not a valid ${c.ty} value for '${c.name}'`);
  return f32 && c.ty === 'float32' ? toF32(t, v) : v;
}

/**
 * `count` ascii records, one per non-blank line; more non-blank lines are an error unless `trailing`.
 * @param {Layout} lay
 * @param {Uint8Array} u8
 * @param {number} count
 * @param {boolean} trailing
 * @param {Ctx} ctx
 * @returns {Decoded}
 */
function decodeAscii(lay, u8, count, trailing, ctx) {
  if (count > Math.floor((u8.byteLength + 1) / Math.max(lay.rowTokens * 2, 1))) {
    ctx.fail(`the data is truncated: ${count} points of ${lay.rowTokens} values are declared but only ${u8.byteLength} bytes of data follow the header`);
  }
  ctx.count(count);
  const out = new Float32Array(count * 4);
  const ring = lay.ring ? new Uint16Array(count) : null;
  const lines = nonBlankLines(u8);
  for (let i = 0; i < count; i++) {
    const line = lines.next();
    if (line.done) return ctx.fail(`the data is truncated: ${count} points are declared but the data holds ${i}`);
    let s = '';
    try {
      s = decodeLine(strict, line.value);
    } catch {
      ctx.fail(`point ${i}: the data line is not text`);
    }
    const tokens = words(s);
    if (tokens.length !== lay.rowTokens) ctx.fail(`point ${i}: the data line has ${tokens.length} values, expected ${lay.rowTokens}`);
    for (let k = 0; k < 3; k++) out[4 * i + k] = asciiValue(tokens, lay.xyz[k], true, i, ctx);
    if (lay.intensity) out[4 * i + 3] = asciiValue(tokens, lay.intensity, true, i, ctx);
    if (lay.ring && ring) ring[i] = checkRing(asciiValue(tokens, lay.ring, false, i, ctx), i, ctx);
  }
  if (!trailing && !lines.next().done) ctx.fail(`the data holds more than the ${count} points declared`);
  return { points: out, ring };
}

/**
 * Lines split at `\n` (a trailing `\r` dropped), from `pos`: `[line bytes, position after it]`.
 * @param {Uint8Array} u8
 * @returns {Generator<[Uint8Array, number], void, unknown>}
 */
function* lineSpans(u8, pos = 0) {
  while (pos < u8.byteLength) {
    let end = u8.indexOf(10, pos);
    const next = end < 0 ? u8.byteLength : end + 1;
    if (end < 0) end = u8.byteLength;
    if (end > pos && u8[end - 1] === 13) end--;
    yield [u8.subarray(pos, end), next];
    pos = next;
  }
}

/**
 * The lines of `u8` that are not blank (all ASCII whitespace), as lineSpans cuts them, in order. A
 * cursor over the bytes: runs of blank lines are skipped byte by byte with no object per line, so the
 * time stays linear in the bytes with a small constant (a generator over every line took 5 s for
 * 64 MiB of newlines).
 * @param {Uint8Array} u8
 * @returns {{next(): {done: true, value?: undefined} | {done: false, value: Uint8Array}}}
 */
function nonBlankLines(u8) {
  let pos = 0;
  const len = u8.byteLength;
  return {
    next() {
      let i = pos;
      while (i < len && isAsciiSpace(u8[i])) i++;
      if (i >= len) {
        pos = len;
        return { done: true };
      }
      let start = i;
      while (start > pos && u8[start - 1] !== 10) start--;
      let end = u8.indexOf(10, i);
      pos = end < 0 ? len : end + 1;
      if (end < 0) end = len;
      if (u8[end - 1] === 13) end--;
      return { done: false, value: u8.subarray(start, end) };
    },
  };
}

// --- LZF (src/io/scan/lzf.rs) -----------------------------------------------------------------------

/**
 * Decompresses an LZF stream (liblzf's format) that must give exactly `expected` bytes; every length
 * and back-reference is checked, nothing beyond `expected` bytes is allocated, and the messages are
 * the CLI's.
 * @param {Uint8Array} input
 * @param {number} expected
 * @param {(msg: string) => never} fail
 */
export function lzfDecompress(input, expected, fail) {
  const out = new Uint8Array(expected);
  let op = 0;
  let ip = 0;
  const n = input.byteLength;
  while (ip < n) {
    const at = ip;
    const ctrl = input[ip++];
    if (ctrl < 32) {
      const len = ctrl + 1;
      if (ip + len > n) fail(`the LZF data is truncated: a literal run of ${len} bytes at byte ${at} runs past its end`);
      if (op + len > expected) fail(`the LZF data overruns the declared uncompressed size of ${expected} bytes at byte ${at}`);
      out.set(input.subarray(ip, ip + len), op);
      op += len;
      ip += len;
    } else {
      const truncated = () => fail(`the LZF data is truncated: a back-reference at byte ${at} runs past its end`);
      let len = ctrl >> 5;
      if (len === 7) {
        if (ip >= n) truncated();
        len += input[ip++];
      }
      if (ip >= n) truncated();
      const distance = ((ctrl & 31) << 8) + input[ip++] + 1;
      len += 2;
      if (op + len > expected) fail(`the LZF data overruns the declared uncompressed size of ${expected} bytes at byte ${at}`);
      if (distance > op) {
        fail(`the LZF data has a back-reference before the start of the output at byte ${at} (${distance} bytes back, ${op} bytes written)`);
      }
      if (distance >= len) out.copyWithin(op, op - distance, op - distance + len);
      else for (let k = 0; k < len; k++) out[op + k] = out[op - distance + k];
      op += len;
    }
  }
  if (op !== expected) fail(`the LZF data ends after ${op} of the ${expected} declared uncompressed bytes`);
  return out;
}

// --- PCD (src/io/scan/pcd.rs) ---------------------------------------------------------------------------

const PCD_INTENSITY = ['intensity', 'i', 'remission', 'reflectance'];
/** @type {Record<string, Scalar>} */
const PCD_TYPES = { F4: 'float32', F8: 'float64', U1: 'uint8', U2: 'uint16', U4: 'uint32', U8: 'uint64', I1: 'int8', I2: 'int16', I4: 'int32', I8: 'int64' };

/**
 * @typedef {object} PcdHeader
 * @property {string[]} [FIELDS]
 * @property {string[]} [TYPE]
 * @property {number[]} [SIZE]
 * @property {number[]} [COUNT]
 * @property {bigint} [WIDTH]
 * @property {bigint} [HEIGHT]
 * @property {bigint} [POINTS]
 * @property {string} DATA
 * @property {Uint8Array} body
 */

/**
 * The header's keywords up to DATA, and where the data starts.
 * @param {Uint8Array} u8
 * @param {Ctx} ctx
 * @returns {PcdHeader}
 */
function pcdHeader(u8, ctx) {
  /** @type {Partial<PcdHeader>} */
  const h = {};
  for (const [line, next] of lineSpans(u8)) {
    if (line[0] === 0x23) continue; // '#': a comment, whatever follows (trimming cannot change that)
    const text = rustTrim(decodeLine(lossy, line));
    if (!text || text.startsWith('#')) continue;
    const [key, ...rest] = words(text);
    /** @param {string} what */
    const numbers = (what) =>
      rest.map((w) => {
        const v = whole(w);
        if (v === null) return ctx.fail(`${what} value '${w}' is not a whole number`);
        return v;
      });
    /** @param {string} what */
    const one = (what) => {
      const v = numbers(what);
      if (v.length !== 1) ctx.fail(`${what} must have one value, found '${text}'`);
      return v[0];
    };
    const k = asciiUpper(key ?? '');
    if (k === 'FIELDS' || k === 'TYPE') h[k] = rest;
    else if (k === 'SIZE' || k === 'COUNT') h[k] = numbers(k).map(Number);
    else if (k === 'WIDTH' || k === 'HEIGHT' || k === 'POINTS') h[k] = one(k);
    else if (k === 'DATA') return { ...h, DATA: asciiLower(rest[0] ?? ''), body: u8.subarray(next) };
  }
  return ctx.fail('no DATA line found; this is not a PCD file (or its header is damaged)');
}

/**
 * The declared fields of a PCD header, checked as the CLI checks them.
 * @param {PcdHeader} h
 * @param {Ctx} ctx
 * @returns {FieldDecl[]}
 */
function pcdFields(h, ctx) {
  const fields = h.FIELDS ?? ctx.fail('the header has no FIELDS line');
  if (fields.length === 0) ctx.fail('FIELDS names no fields');
  const sizes = h.SIZE ?? ctx.fail('the header has no SIZE line');
  const types = h.TYPE ?? ctx.fail('the header has no TYPE line');
  const counts = h.COUNT ?? fields.map(() => 1);
  for (const [what, list] of /** @type {[string, unknown[]][]} */ ([['SIZE', sizes], ['TYPE', types], ['COUNT', counts]])) {
    if (list.length !== fields.length) ctx.fail(`${what} has ${list.length} values but FIELDS names ${fields.length} fields (${fields.join(' ')})`);
  }
  return fields.map((name, i) => {
    const [t, s] = [types[i], sizes[i]];
    const ty = PCD_TYPES[t + s];
    if (!ty && ['F', 'U', 'I'].includes(t)) ctx.fail(`field '${name}' has TYPE ${t} with SIZE ${s}; F needs SIZE 4 or 8, U and I need 1, 2, 4 or 8`);
    if (!ty) return ctx.fail(`field '${name}' has TYPE '${t}'; TYPE must be F, U or I`);
    if (counts[i] === 0) ctx.fail(`field '${name}' has COUNT 0`);
    return { name, ty, count: counts[i] };
  });
}

/**
 * The point count: POINTS, WIDTH × HEIGHT, and that they agree.
 * @param {PcdHeader} h
 * @param {Ctx} ctx
 */
function pcdCount(h, ctx) {
  const wh = h.WIDTH === undefined ? undefined : h.WIDTH * (h.HEIGHT ?? 1n);
  if (wh !== undefined && wh > U64_MAX) ctx.fail('WIDTH × HEIGHT overflows');
  if (h.POINTS !== undefined && wh !== undefined && h.POINTS !== wh) ctx.fail(`POINTS ${h.POINTS} differs from WIDTH × HEIGHT = ${wh}`);
  const n = h.POINTS ?? wh ?? ctx.fail('the header has neither POINTS nor WIDTH');
  return Number(n);
}

/**
 * The data of a `DATA binary_compressed` file, decompressed (src/io/scan/pcd.rs `decompress`): the
 * compressed and uncompressed sizes (u32 little-endian each), then the LZF bytes. The declared sizes
 * are checked against the point count, the limits and the file before anything is allocated.
 * @param {Uint8Array} body
 * @param {number} count
 * @param {number} rowBytes
 * @param {Ctx} ctx
 */
function pcdDecompress(body, count, rowBytes, ctx) {
  /** @param {string} msg @returns {never} */
  const fail = (msg) => ctx.fail(`DATA binary_compressed: ${msg}`);
  if (body.byteLength < 8) {
    fail(`the data is truncated: it must start with the compressed and uncompressed sizes (8 bytes), but only ${body.byteLength} bytes follow the header`);
  }
  const dv = new DataView(body.buffer, body.byteOffset, 8);
  const compressed = dv.getUint32(0, true);
  const uncompressed = dv.getUint32(4, true);
  ctx.count(count);
  const expected = count * rowBytes;
  if (expected !== uncompressed) {
    fail(`the header declares ${uncompressed} uncompressed bytes, but ${count} points × ${rowBytes} bytes per point are ${expected}`);
  }
  if (expected > MAX_SCAN_BYTES) {
    throw new FidnetError(`${ctx.name}: uncompressed PCD data: ${expected} bytes exceeds the limit of ${MAX_SCAN_BYTES} bytes`, 'limit');
  }
  const available = body.byteLength - 8;
  if (compressed > available) {
    fail(`the data is truncated: the header declares ${compressed} compressed bytes, but only ${available} bytes follow the sizes`);
  }
  if (expected > compressed * LZF_MAX_RATIO) {
    fail(`${compressed} compressed bytes cannot hold the ${expected} uncompressed bytes declared (LZF expands at most ${LZF_MAX_RATIO}-fold)`);
  }
  return lzfDecompress(body.subarray(8, 8 + compressed), expected, fail);
}

/**
 * @param {Uint8Array} u8
 * @param {Ctx} ctx
 * @returns {Decoded}
 */
function parsePcd(u8, ctx) {
  const h = pcdHeader(u8, ctx);
  const fields = pcdFields(h, ctx);
  const lay = layout(fields, PCD_INTENSITY, 'field', 'PCD header', ctx);
  const count = pcdCount(h, ctx);
  if (h.DATA === 'ascii') return decodeAscii(lay, h.body, count, false, ctx);
  if (h.DATA === 'binary') return decodeBinary(lay, h.body, count, ctx);
  if (h.DATA === 'binary_compressed') {
    // Padding fields ('_') are not stored in the compressed data (PCL's writer and reader skip them).
    const stored = layout(fields.filter((f) => f.name !== '_'), PCD_INTENSITY, 'field', 'PCD header', ctx);
    return decodeBinary(stored, pcdDecompress(h.body, count, stored.rowBytes, ctx), count, ctx, true);
  }
  return ctx.fail(`DATA '${h.DATA}' is not a known PCD encoding (ascii, binary, binary_compressed)`);
}

// --- PLY (src/io/scan/ply.rs) ---------------------------------------------------------------------------

const PLY_INTENSITY = ['intensity', 'scalar_intensity', 'reflectance', 'remission'];
/** @type {Record<string, Scalar>} */
const PLY_TYPES = {
  char: 'int8', int8: 'int8', uchar: 'uint8', uint8: 'uint8', short: 'int16', int16: 'int16', ushort: 'uint16',
  uint16: 'uint16', int: 'int32', int32: 'int32', uint: 'uint32', uint32: 'uint32', float: 'float32',
  float32: 'float32', double: 'float64', float64: 'float64',
};

/**
 * @param {string} name
 * @param {Ctx} ctx
 * @returns {Scalar}
 */
function plyType(name, ctx) {
  return Object.hasOwn(PLY_TYPES, name) ? PLY_TYPES[name] : ctx.fail(`unknown PLY property type '${name}'`);
}

/** @typedef {{ name: string, count: number, props: FieldDecl[], list: string | null }} PlyElement */
/** @typedef {{ format: string | null, elements: PlyElement[] }} PlyHeader */

/**
 * One header line applied to `h` (format, elements); true at end_header.
 * @param {PlyHeader} h
 * @param {string[]} w
 * @param {number} lineNo
 * @param {string} text
 * @param {Ctx} ctx
 */
function plyHeaderLine(h, w, lineNo, text, ctx) {
  const bad = () => ctx.fail(`header line ${lineNo} is malformed: '${rustTrim(text)}'`);
  if (w.length === 0 || w[0] === 'comment' || w[0] === 'obj_info') return false;
  if (w.length === 1 && w[0] === 'end_header') return true;
  if (w.length === 3 && w[0] === 'format') {
    if (w[1] === 'binary_big_endian') ctx.fail('format binary_big_endian is not supported; convert the file to binary_little_endian or ascii');
    if (w[1] !== 'ascii' && w[1] !== 'binary_little_endian') ctx.fail(`unknown PLY format '${w[1]}'`);
    h.format = w[1];
  } else if (w.length === 3 && w[0] === 'element') {
    const count = whole(w[2]);
    if (count === null) ctx.fail(`element '${w[1]}' count '${w[2]}' is not a whole number`);
    h.elements.push({ name: w[1], count: Number(count), props: [], list: null });
  } else if (w.length === 5 && w[0] === 'property' && w[1] === 'list') {
    plyType(w[2], ctx);
    plyType(w[3], ctx);
    const el = h.elements.at(-1) ?? bad();
    el.list ??= w[4];
  } else if (w.length === 3 && w[0] === 'property') {
    const ty = plyType(w[1], ctx);
    (h.elements.at(-1) ?? bad()).props.push({ name: w[2], ty, count: 1 });
  } else {
    bad();
  }
  return false;
}

/**
 * @param {Uint8Array} u8
 * @param {Ctx} ctx
 * @returns {PlyHeader & { body: Uint8Array }}
 */
function plyHeader(u8, ctx) {
  const spans = lineSpans(u8);
  const first = spans.next();
  if (first.done) return ctx.fail('not a PLY file (empty)');
  // The magic line trimmed of ASCII whitespace only, as the CLI (<[u8]>::trim_ascii).
  const magic = first.value[0];
  let a = 0;
  let b = magic.byteLength;
  while (a < b && isAsciiSpace(magic[a])) a++;
  while (b > a && isAsciiSpace(magic[b - 1])) b--;
  if (b - a !== 3 || magic[a] !== 0x70 || magic[a + 1] !== 0x6c || magic[a + 2] !== 0x79) ctx.fail("not a PLY file (the first line is not 'ply')");
  /** @type {PlyHeader} */
  const h = { format: null, elements: [] };
  let lineNo = 1;
  for (const [line, next] of spans) {
    const text = decodeLine(lossy, line);
    if (plyHeaderLine(h, words(text), ++lineNo, text, ctx)) return { ...h, body: u8.subarray(next) };
  }
  return ctx.fail('the header has no end_header line');
}

/**
 * The data after element `e` (fixed-size records only).
 * @param {Uint8Array} body
 * @param {PlyElement} e
 * @param {string} format
 * @param {Ctx} ctx
 */
function skipElement(body, e, format, ctx) {
  const truncated = () => ctx.fail(`the data is truncated: it ends inside element '${e.name}' (${e.count} records), before the vertices`);
  if (format === 'binary_little_endian') {
    const n = e.count * e.props.reduce((s, p) => s + size(p.ty), 0);
    return n <= body.byteLength ? body.subarray(n) : truncated();
  }
  let left = e.count;
  let pos = 0;
  for (const [line, next] of lineSpans(body)) {
    if (left === 0) break;
    pos = next;
    if (!line.every(isAsciiSpace)) left--;
  }
  return left > 0 ? truncated() : body.subarray(pos);
}

/**
 * @param {Uint8Array} u8
 * @param {Ctx} ctx
 * @returns {Decoded}
 */
function parsePly(u8, ctx) {
  const h = plyHeader(u8, ctx);
  const format = h.format ?? ctx.fail('the header has no format line');
  const vi = h.elements.findIndex((e) => e.name === 'vertex');
  if (vi < 0) ctx.fail("no 'element vertex'; x, y and z are required");
  for (const e of h.elements.slice(0, vi + 1)) {
    if (e.list) ctx.fail(`element '${e.name}' has list property '${e.list}'; list properties in or before the vertex element are not supported`);
  }
  const vertex = h.elements[vi];
  const lay = layout(vertex.props, PLY_INTENSITY, 'property', 'element vertex', ctx);
  let body = h.body;
  for (const e of h.elements.slice(0, vi)) body = skipElement(body, e, format, ctx);
  if (format === 'ascii') return decodeAscii(lay, body, vertex.count, true, ctx);
  return decodeBinary(lay, body, vertex.count, ctx);
}
