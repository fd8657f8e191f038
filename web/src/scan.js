// Scan files read as the CLI reads them (src/scan/): KITTI .bin, nuScenes .pcd.bin, PCD (DATA ascii and
// binary) and PLY (ascii and binary_little_endian), with the CLI's limits, field names and messages,
// so that a file gives the page the same points (and the same refusals) as `fidnet segment`.
// Parsed here rather than with three.js's loaders: those drop the CLI's checks (truncation, duplicate
// or multi-valued fields, integer coordinates) and PLYLoader keeps no intensity unless told its name.

/** Largest scan file the page reads, as the CLI (fidnet::limits::MAX_SCAN_BYTES). */
export const MAX_SCAN_BYTES = 256 * 1024 * 1024;
/** Most points in one scan, as the CLI (fidnet::limits::MAX_SCAN_POINTS). */
export const MAX_SCAN_POINTS = 4_000_000;
/** Largest |intensity| taken as a measurement (fidnet::limits::MAX_ABS_INTENSITY). */
export const MAX_ABS_INTENSITY = 1e6;

/** An error a user can act on (bad file, no WebGPU, image size without a plan). */
export class FidnetError extends Error {
  constructor(message, kind) {
    super(message);
    this.name = 'FidnetError';
    this.kind = kind;
  }
}

/** The format a file name implies (`.pcd.bin` before `.bin`), as ScanFormat::from_path. */
export function scanFormat(name) {
  const n = name.toLowerCase();
  if (n.endsWith('.pcd.bin')) return 'nuscenes';
  if (n.endsWith('.bin')) return 'kitti';
  if (n.endsWith('.pcd')) return 'pcd';
  if (n.endsWith('.ply')) return 'ply';
  return null;
}

/**
 * Reads a scan the way the CLI does and returns x, y, z, intensity per point plus counts of the values
 * the projection leaves out (non-finite coordinates) or replaces (intensities).
 * @param {ArrayBuffer} bytes
 * @param {string} name the file name (its extension picks the format)
 */
export function parseScan(bytes, name, maxPoints = MAX_SCAN_POINTS) {
  const format = scanFormat(name);
  if (!format) {
    throw new FidnetError(`${name}: unknown extension; the page reads KITTI .bin, nuScenes .pcd.bin, .pcd and .ply`, 'format');
  }
  if (bytes.byteLength > MAX_SCAN_BYTES) {
    throw new FidnetError(`${name}: ${bytes.byteLength} bytes exceed the limit of ${MAX_SCAN_BYTES} bytes`, 'limit');
  }
  if (bytes.byteLength === 0) throw new FidnetError(`${name}: the file is empty (0 bytes): it contains no points`, 'format');
  const fail = (msg) => {
    throw new FidnetError(`${name}: ${msg}`, 'format');
  };
  const limit = Math.min(maxPoints, MAX_SCAN_POINTS);
  // Checked once the data is known to hold `n` points, before they are copied.
  fail.count = (n) => {
    if (n > limit) throw new FidnetError(`${name}: ${n} points exceed the limit of ${limit}`, 'limit');
  };
  const points = DECODERS[format](new Uint8Array(bytes), fail);
  if (points.length === 0) fail('the scan contains no points');
  // `rings`: the file has ring indices, which the CLI's default projection takes rows from and the
  // page does not (its plans project by elevation, as `--projection spherical`).
  return { points, n: points.length / 4, rings: !!fail.rings, ...badValues(points) };
}

/** Points with a non-finite coordinate, and intensities that are not a measurement. */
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

const DECODERS = { kitti: rawFloats(4), nuscenes: rawFloats(5), pcd: parsePcd, ply: parsePly };

/** Rows of `k` little-endian f32 (x, y, z, intensity first); the point count is checked before copying. */
function rawFloats(k) {
  return (u8, fail) => {
    const row = 4 * k;
    if (u8.byteLength % row !== 0) {
      fail(
        `size ${u8.byteLength} bytes is not a multiple of ${row} bytes (one point = ${k} little-endian f32: ` +
          `${k === 5 ? 'x, y, z, intensity, ring' : 'x, y, z, intensity'}); the file is truncated or not in this format`,
      );
    }
    const n = u8.byteLength / row;
    fail.count(n);
    fail.rings = k === 5;
    const src = new DataView(u8.buffer, u8.byteOffset, u8.byteLength);
    const out = new Float32Array(n * 4);
    for (let i = 0; i < n; i++) for (let j = 0; j < 4; j++) out[4 * i + j] = src.getFloat32(i * row + 4 * j, true);
    return out;
  };
}

// --- the record layout shared by PCD and PLY (src/scan/mod.rs Layout) -------------------------------

/** Scalar types: bytes, float or not, and how one little-endian value reads as f32. */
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
const size = (ty) => SCALARS[ty][0];
const FLOAT_TOKEN = /^[+-]?(?:inf|infinity|nan|(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)$/i;

/** One ascii token as the type reads it (Rust's `str::parse`), or null when it is not one. */
function parseToken(ty, t) {
  if (SCALARS[ty][1]) {
    if (!FLOAT_TOKEN.test(t)) return null;
    if (/nan/i.test(t)) return NaN;
    if (/inf/i.test(t)) return t[0] === '-' ? -Infinity : Infinity;
    return Number(t);
  }
  const unsigned = ty.startsWith('u');
  if (!(unsigned ? /^\+?\d+$/ : /^[+-]?\d+$/).test(t)) return null;
  const v = BigInt(t);
  const ok = unsigned ? v <= 0xffffffffffffffffn : v >= -(2n ** 63n) && v < 2n ** 63n;
  return ok ? Number(v) : null;
}

/** Which columns hold x, y, z, intensity and ring, from the declared `{name, ty, count}` fields. */
function layout(fields, intensityNames, what, context, fail) {
  let bytes = 0;
  let tokens = 0;
  const cols = fields.map((f) => {
    const c = { name: f.name, ty: f.ty, offset: bytes, token: tokens };
    bytes += size(f.ty) * f.count;
    tokens += f.count;
    return c;
  });
  const names = fields.map((f) => f.name).join(' ');
  const find = (name) => {
    const hits = fields.map((f, i) => [f, cols[i]]).filter(([f]) => f.name.toLowerCase() === name);
    if (hits.length === 0) return null;
    if (hits.length > 1) fail(`${context}: ${what} '${name}' appears more than once (${names})`);
    const [f, c] = hits[0];
    if (f.count !== 1) fail(`${context}: ${what} '${f.name}' has ${f.count} values per point; it must have 1`);
    return c;
  };
  const xyz = ['x', 'y', 'z'].map((axis) => {
    const c = find(axis);
    if (!c) fail(`${context}: no ${what} '${axis}' (found: ${names || 'none'}); x, y and z are required`);
    if (!SCALARS[c.ty][1]) fail(`${context}: ${what} '${axis}' is ${c.ty}; x, y and z must be 32- or 64-bit floats`);
    return c;
  });
  let intensity = null;
  for (const n of intensityNames) if (!intensity) intensity = find(n);
  const ring = find('ring');
  fail.rings = !!ring;
  return { xyz, intensity, ring, rowBytes: bytes, rowTokens: tokens };
}

/** A ring value as the CLI checks it (an integer in 0..=65535); fidnet's page projects spherically. */
function checkRing(v, i, fail) {
  if (Number.isNaN(v) || v < 0 || !Number.isInteger(v) || v > 65535) fail(`point ${i}: ring value ${v} is not an integer in 0..=65535`);
}

/** `count` little-endian records from the start of `u8` (bytes after them are ignored). */
function decodeBinary(lay, u8, count, fail) {
  const needed = count * lay.rowBytes;
  if (!(needed <= u8.byteLength && lay.rowBytes > 0)) {
    fail(`the data is truncated: ${count} points × ${lay.rowBytes} bytes per point are declared, but only ${u8.byteLength} bytes of data follow the header`);
  }
  fail.count(count);
  const d = new DataView(u8.buffer, u8.byteOffset, needed);
  const out = new Float32Array(count * 4);
  const read = (c, base) => SCALARS[c.ty][2](d, base + c.offset);
  for (let i = 0, base = 0; i < count; i++, base += lay.rowBytes) {
    for (let k = 0; k < 3; k++) out[4 * i + k] = read(lay.xyz[k], base);
    if (lay.intensity) out[4 * i + 3] = read(lay.intensity, base);
    if (lay.ring) checkRing(read(lay.ring, base), i, fail);
  }
  return out;
}

/** `count` ascii records, one per non-blank line; more non-blank lines are an error unless `trailing`. */
function decodeAscii(lay, u8, count, trailing, fail) {
  if (count > Math.floor((u8.byteLength + 1) / Math.max(lay.rowTokens * 2, 1))) {
    fail(`the data is truncated: ${count} points of ${lay.rowTokens} values are declared but only ${u8.byteLength} bytes of data follow the header`);
  }
  fail.count(count);
  const text = new TextDecoder('utf-8', { fatal: true });
  const out = new Float32Array(count * 4);
  const lines = nonBlankLines(u8);
  for (let i = 0; i < count; i++) {
    const line = lines.next();
    if (line.done) fail(`the data is truncated: ${count} points are declared but the data holds ${i}`);
    let s;
    try {
      s = text.decode(line.value);
    } catch {
      fail(`point ${i}: the data line is not text`);
    }
    const tokens = words(s);
    if (tokens.length !== lay.rowTokens) fail(`point ${i}: the data line has ${tokens.length} values, expected ${lay.rowTokens}`);
    const value = (c) => {
      const v = parseToken(c.ty, tokens[c.token]);
      if (v === null) fail(`point ${i}: '${tokens[c.token]}' is not a valid ${c.ty} value for '${c.name}'`);
      return v;
    };
    for (let k = 0; k < 3; k++) out[4 * i + k] = value(lay.xyz[k]);
    if (lay.intensity) out[4 * i + 3] = value(lay.intensity);
    if (lay.ring) checkRing(value(lay.ring), i, fail);
  }
  if (!trailing && !lines.next().done) fail(`the data holds more than the ${count} points declared`);
  return out;
}

/** Lines split at `\n` (a trailing `\r` dropped), from `pos`: `[line bytes, position after it]`. */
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

function* nonBlankLines(u8) {
  for (const [line] of lineSpans(u8)) if (!line.every((b) => b === 32 || (b >= 9 && b <= 13))) yield line;
}

const lossy = new TextDecoder('utf-8'); // as String::from_utf8_lossy
const words = (s) => s.split(/[ \t\n\f\r]+/).filter(Boolean);

// --- PCD (src/scan/pcd.rs) ---------------------------------------------------------------------------

const PCD_INTENSITY = ['intensity', 'i', 'remission', 'reflectance'];
const PCD_TYPES = { F4: 'float32', F8: 'float64', U1: 'uint8', U2: 'uint16', U4: 'uint32', U8: 'uint64', I1: 'int8', I2: 'int16', I4: 'int32', I8: 'int64' };

/** The header's keywords up to DATA, and where the data starts. */
function pcdHeader(u8, fail) {
  const h = {};
  for (const [line, next] of lineSpans(u8)) {
    const text = lossy.decode(line).trim();
    if (!text || text.startsWith('#')) continue;
    const [key, ...rest] = words(text);
    const numbers = (what) =>
      rest.map((w) => {
        if (!/^\+?\d+$/.test(w)) fail(`${what} value '${w}' is not a whole number`);
        return Number(w);
      });
    const one = (what) => {
      const v = numbers(what);
      if (v.length !== 1) fail(`${what} must have one value, found '${text}'`);
      return v[0];
    };
    const k = key.toUpperCase();
    if (k === 'FIELDS' || k === 'TYPE') h[k] = rest;
    else if (k === 'SIZE' || k === 'COUNT') h[k] = numbers(k);
    else if (k === 'WIDTH' || k === 'HEIGHT' || k === 'POINTS') h[k] = one(k);
    else if (k === 'DATA') return { ...h, DATA: (rest[0] ?? '').toLowerCase(), body: u8.subarray(next) };
  }
  return fail('no DATA line found; this is not a PCD file (or its header is damaged)');
}

/** The declared fields of a PCD header, checked as the CLI checks them. */
function pcdFields(h, fail) {
  if (!h.FIELDS) fail('the header has no FIELDS line');
  if (h.FIELDS.length === 0) fail('FIELDS names no fields');
  if (!h.SIZE) fail('the header has no SIZE line');
  if (!h.TYPE) fail('the header has no TYPE line');
  const counts = h.COUNT ?? h.FIELDS.map(() => 1);
  for (const [what, list] of [['SIZE', h.SIZE], ['TYPE', h.TYPE], ['COUNT', counts]]) {
    if (list.length !== h.FIELDS.length) fail(`${what} has ${list.length} values but FIELDS names ${h.FIELDS.length} fields (${h.FIELDS.join(' ')})`);
  }
  return h.FIELDS.map((name, i) => {
    const [t, s] = [h.TYPE[i], h.SIZE[i]];
    const ty = PCD_TYPES[t + s];
    if (!ty && ['F', 'U', 'I'].includes(t)) fail(`field '${name}' has TYPE ${t} with SIZE ${s}; F needs SIZE 4 or 8, U and I need 1, 2, 4 or 8`);
    if (!ty) fail(`field '${name}' has TYPE '${t}'; TYPE must be F, U or I`);
    if (counts[i] === 0) fail(`field '${name}' has COUNT 0`);
    return { name, ty, count: counts[i] };
  });
}

/** The point count: POINTS, WIDTH × HEIGHT, and that they agree. */
function pcdCount(h, fail) {
  const wh = h.WIDTH === undefined ? undefined : h.WIDTH * (h.HEIGHT ?? 1);
  if (h.POINTS !== undefined && wh !== undefined && h.POINTS !== wh) fail(`POINTS ${h.POINTS} differs from WIDTH × HEIGHT = ${wh}`);
  if (h.POINTS === undefined && wh === undefined) fail('the header has neither POINTS nor WIDTH');
  return h.POINTS ?? wh;
}

function parsePcd(u8, fail) {
  const h = pcdHeader(u8, fail);
  const lay = layout(pcdFields(h, fail), PCD_INTENSITY, 'field', 'PCD header', fail);
  const count = pcdCount(h, fail);
  if (h.DATA === 'ascii') return decodeAscii(lay, h.body, count, false, fail);
  if (h.DATA === 'binary') return decodeBinary(lay, h.body, count, fail);
  if (h.DATA === 'binary_compressed') {
    fail('DATA binary_compressed is not supported; convert the file to binary or ascii (e.g. pcl_convert_pcd_ascii_binary in.pcd out.pcd 1)');
  }
  return fail(`DATA '${h.DATA}' is not a known PCD encoding (ascii, binary)`);
}

// --- PLY (src/scan/ply.rs) ---------------------------------------------------------------------------

const PLY_INTENSITY = ['intensity', 'scalar_intensity', 'reflectance', 'remission'];
const PLY_TYPES = {
  char: 'int8', int8: 'int8', uchar: 'uint8', uint8: 'uint8', short: 'int16', int16: 'int16', ushort: 'uint16',
  uint16: 'uint16', int: 'int32', int32: 'int32', uint: 'uint32', uint32: 'uint32', float: 'float32',
  float32: 'float32', double: 'float64', float64: 'float64',
};

function plyType(name, fail) {
  return PLY_TYPES[name] ?? fail(`unknown PLY property type '${name}'`);
}

/** One header line applied to `h` (format, elements); true at end_header. */
function plyHeaderLine(h, w, lineNo, text, fail) {
  const bad = () => fail(`header line ${lineNo} is malformed: '${text.trim()}'`);
  if (w.length === 0 || w[0] === 'comment' || w[0] === 'obj_info') return false;
  if (w.length === 1 && w[0] === 'end_header') return true;
  if (w.length === 3 && w[0] === 'format') {
    if (w[1] === 'binary_big_endian') fail('format binary_big_endian is not supported; convert the file to binary_little_endian or ascii');
    if (w[1] !== 'ascii' && w[1] !== 'binary_little_endian') fail(`unknown PLY format '${w[1]}'`);
    h.format = w[1];
  } else if (w.length === 3 && w[0] === 'element') {
    if (!/^\+?\d+$/.test(w[2])) fail(`element '${w[1]}' count '${w[2]}' is not a whole number`);
    h.elements.push({ name: w[1], count: Number(w[2]), props: [], list: null });
  } else if (w.length === 5 && w[0] === 'property' && w[1] === 'list') {
    plyType(w[2], fail);
    plyType(w[3], fail);
    const el = h.elements.at(-1) ?? bad();
    el.list ??= w[4];
  } else if (w.length === 3 && w[0] === 'property') {
    const ty = plyType(w[1], fail);
    (h.elements.at(-1) ?? bad()).props.push({ name: w[2], ty, count: 1 });
  } else {
    bad();
  }
  return false;
}

function plyHeader(u8, fail) {
  const spans = lineSpans(u8);
  const first = spans.next();
  if (first.done) fail('not a PLY file (empty)');
  if (lossy.decode(first.value[0]).trim() !== 'ply') fail("not a PLY file (the first line is not 'ply')");
  const h = { format: null, elements: [] };
  let lineNo = 1;
  for (const [line, next] of spans) {
    const text = lossy.decode(line);
    if (plyHeaderLine(h, words(text), ++lineNo, text, fail)) return { ...h, body: u8.subarray(next) };
  }
  return fail('the header has no end_header line');
}

/** The data after element `e` (fixed-size records only). */
function skipElement(body, e, format, fail) {
  const truncated = () => fail(`the data is truncated: it ends inside element '${e.name}' (${e.count} records), before the vertices`);
  if (format === 'binary_little_endian') {
    const n = e.count * e.props.reduce((s, p) => s + size(p.ty), 0);
    return n <= body.byteLength ? body.subarray(n) : truncated();
  }
  let left = e.count;
  let pos = 0;
  for (const [line, next] of lineSpans(body)) {
    if (left === 0) break;
    pos = next;
    if (!line.every((b) => b === 32 || (b >= 9 && b <= 13))) left--;
  }
  return left > 0 ? truncated() : body.subarray(pos);
}

function parsePly(u8, fail) {
  const h = plyHeader(u8, fail);
  if (!h.format) fail('the header has no format line');
  const vi = h.elements.findIndex((e) => e.name === 'vertex');
  if (vi < 0) fail("no 'element vertex'; x, y and z are required");
  for (const e of h.elements.slice(0, vi + 1)) {
    if (e.list) fail(`element '${e.name}' has list property '${e.list}'; list properties in or before the vertex element are not supported`);
  }
  const vertex = h.elements[vi];
  const lay = layout(vertex.props, PLY_INTENSITY, 'property', 'element vertex', fail);
  let body = h.body;
  for (const e of h.elements.slice(0, vi)) body = skipElement(body, e, h.format, fail);
  if (h.format === 'ascii') return decodeAscii(lay, body, vertex.count, true, fail);
  return decodeBinary(lay, body, vertex.count, fail);
}
