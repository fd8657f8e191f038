// No GPU needed: the shared scan test vectors (tests/scan_vectors/, written by its generate.py, which
// computes every expected value from the numbers it encodes) read by the page's reader. The CLI's
// reader is held to the same manifest by tests/scan_vectors.rs, so a file gives both the same points
// (bit for bit, NaN as NaN) and rings, or an error of the same kind with the same message.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT } from './helpers.js';
import * as scan from '../src/scan.js';

const DIR = join(ROOT, 'tests', 'scan_vectors');
const manifest = JSON.parse(readFileSync(join(DIR, 'manifest.json'), 'utf8'));
const byFile = new Map(manifest.vectors.map((v) => [v.file, v]));

/** An expected value: a JSON number (the shortest decimal that rounds to the f32) or "NaN", "Infinity", "-Infinity". */
function value(v) {
  if (v === 'NaN') return NaN;
  if (v === 'Infinity') return Infinity;
  if (v === '-Infinity') return -Infinity;
  assert.equal(typeof v, 'number', `bad expected value ${v}`);
  return Math.fround(v);
}

function read(file) {
  const b = readFileSync(join(DIR, file));
  return scan.parseScan(b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength), file);
}

/** Same value bit for bit (-0 is not 0), any NaN equal to any NaN. */
function checkPoints(file, got, want, ring) {
  assert.equal(got.n, want.length, `${file}: point count`);
  for (let i = 0; i < want.length; i++) {
    for (let k = 0; k < 4; k++) {
      const [g, w] = [got.points[4 * i + k], want[i][k]];
      if (!Object.is(g, w)) assert.fail(`${file}: point ${i} value ${k}: ${g}, expected ${w}`);
    }
  }
  assert.deepEqual(got.ring === null ? null : [...got.ring], ring ?? null, `${file}: rings`);
}

test("the manifest's limits are scan.js's (which tests/scan_vectors.rs generates from src/limits.rs)", () => {
  for (const [name, v] of Object.entries(manifest.limits)) assert.equal(scan[name], v, name);
  assert.equal(scan.MAX_SCAN_BYTES, 256 * 1024 * 1024);
  assert.equal(scan.MAX_SCAN_POINTS, 4_000_000);
});

test('every shared scan vector reads as its manifest says', () => {
  const counts = { points: 0, twins: 0, errors: 0 };
  const failures = [];
  for (const v of manifest.vectors) {
    try {
      one(v, counts);
    } catch (e) {
      failures.push(e.message);
    }
  }
  assert.deepEqual(failures, []);
  console.log(`${manifest.vectors.length} vectors: ${counts.points} with expected points, ${counts.twins} twins, ${counts.errors} errors`);
  assert.equal(counts.points + counts.twins + counts.errors, manifest.vectors.length);
  assert.ok(counts.errors > 0 && counts.points > 0 && counts.twins > 0);
});

/** Checks one vector, counting it in `counts`. */
function one(v, counts) {
  {
    if (v.error) {
      let err;
      try {
        const s = read(v.file);
        assert.fail(`${v.file}: read ${s.n} points, expected a ${v.error.kind} error`);
      } catch (e) {
        err = e;
      }
      assert.ok(err instanceof scan.FidnetError, `${v.file}: ${err}`);
      assert.equal(err.kind, v.error.kind, `${v.file}: ${err.message}`);
      assert.ok(err.message.startsWith(`${v.file}: `), `${v.file}: the message does not start with the file's name: ${err.message}`);
      assert.ok(err.message.includes(v.error.message), `${v.file}: '${err.message}' lacks '${v.error.message}'`);
      counts.errors++;
      return;
    }
    const got = read(v.file);
    let entry = v;
    if (v.same_as) {
      entry = byFile.get(v.same_as);
      const twin = read(v.same_as);
      assert.equal(got.n, twin.n, `${v.file}: point count vs ${v.same_as}`);
      for (let i = 0; i < got.points.length; i++) {
        if (!Object.is(got.points[i], twin.points[i])) assert.fail(`${v.file}: value ${i} differs from ${v.same_as}'s`);
      }
      counts.twins++;
    } else {
      counts.points++;
    }
    checkPoints(v.file, got, entry.points.map((p) => p.map(value)), entry.ring);
  }
}

test('lzfDecompress on hand-made streams (the same as src/io/scan/lzf.rs tests)', () => {
  const fail = (msg) => {
    throw new Error(msg);
  };
  const d = (s, n) => [...scan.lzfDecompress(new Uint8Array(s), n, fail)];
  // "abc", then 6 bytes from 3 back (an overlapping run).
  assert.deepEqual(d([2, 97, 98, 99, 4 << 5, 2], 9), [...'abcabcabc'].map((c) => c.charCodeAt(0)));
  // One literal, then 7 + 3 + 2 = 12 copies of it from 1 back.
  assert.deepEqual(d([0, 122, 7 << 5, 3, 0], 13), Array(13).fill(122));
  assert.deepEqual(d([], 0), []);
  assert.throws(() => d([0, 122, 1 << 5, 1], 4), /back-reference before the start of the output at byte 2 \(2 bytes back, 1 bytes written\)/);
  assert.throws(() => d([2, 1, 2], 3), /truncated: a literal run of 3 bytes at byte 0/);
  assert.throws(() => d([0, 1, 7 << 5], 10), /truncated: a back-reference at byte 2/);
  assert.throws(() => d([0, 1, 1 << 5, 0], 3), /overruns the declared uncompressed size of 3 bytes at byte 2/);
  assert.throws(() => d([0, 1], 2), /ends after 1 of the 2 declared uncompressed bytes/);
});
