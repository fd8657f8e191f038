// @ts-check
// Reads every file of a folder with the page's scan reader (src/scan.js) and prints one JSON line per
// file: {file, ok: true, n, digest} (FNV-1a 64 over the f32 bits of x, y, z, intensity of every
// point, any NaN as 0x7fc00000, then the ring indices as u16) or {file, ok: false, kind, message}
// (kind 'crash' for anything but a FidnetError). tests/scan_differential.rs compares these lines with
// the CLI reader's outcome on the same files.
//
//   node web/scripts/read_scans.js [--time] DIR   (--time adds each read's milliseconds: ms)
import { readdirSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { parseScan, FidnetError } from '../src/scan.js';

const FNV_OFFSET = 0xcbf29ce484222325n;
const FNV_PRIME = 0x100000001b3n;
const MASK = 0xffffffffffffffffn;

/** FNV-1a 64 of the points' f32 bits (NaN canonical) and the rings' u16s, as 16 hex digits. */
function digest(/** @type {Float32Array} */ points, /** @type {Uint16Array | null} */ ring) {
  const bits = new Uint32Array(points.buffer, points.byteOffset, points.length);
  // Hash 32-bit words in two 16-bit halves to stay in small BigInt steps; Rust hashes the same bytes.
  let h = FNV_OFFSET;
  const byte = (/** @type {number} */ b) => {
    h = ((h ^ BigInt(b)) * FNV_PRIME) & MASK;
  };
  for (let i = 0; i < bits.length; i++) {
    const w = Number.isNaN(points[i]) ? 0x7fc00000 : bits[i];
    byte(w & 0xff);
    byte((w >>> 8) & 0xff);
    byte((w >>> 16) & 0xff);
    byte(w >>> 24);
  }
  for (const r of ring ?? []) {
    byte(r & 0xff);
    byte(r >>> 8);
  }
  return h.toString(16).padStart(16, '0');
}

/** One file's outcome. */
function outcome(/** @type {string} */ dir, /** @type {string} */ file) {
  const b = readFileSync(join(dir, file));
  const t0 = performance.now();
  const r = read(b, file);
  return timed ? { ...r, ms: performance.now() - t0 } : r;
}

/** The outcome of reading `b` as `file`. */
function read(/** @type {Buffer} */ b, /** @type {string} */ file) {
  try {
    const s = parseScan(b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength), file);
    return { file, ok: true, n: s.n, digest: digest(s.points, s.ring) };
  } catch (e) {
    if (e instanceof FidnetError) return { file, ok: false, kind: e.kind, message: e.message };
    return { file, ok: false, kind: 'crash', message: String(e instanceof Error ? e.stack : e) };
  }
}

const timed = process.argv[2] === '--time';
const dir = process.argv[timed ? 3 : 2];
if (!dir) {
  process.stderr.write('usage: node read_scans.js [--time] DIR\n');
  process.exit(2);
}
const lines = readdirSync(dir).sort().map((f) => JSON.stringify(outcome(dir, f)));
process.stdout.write(lines.join('\n') + '\n');
