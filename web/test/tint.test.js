// Every kernel of the kernel set (`fidnet web --kernels FILE`: Kernel::all() with each one's composed
// WGSL, overrides, entry point and explicit layout) creates a compute pipeline under Dawn for Node.js,
// whose WGSL compiler is Tint (stricter than naga). Kernels needing a feature the adapter lacks, and the
// wgpu-only cooperative-matrix kernels, are reported as skipped with the reason. Without an adapter
// every kernel is skipped, unless FIDNET_REQUIRE_DAWN=1 (CI), which makes that a failure.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { readFileSync } from 'node:fs';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { dawnAdapter, fidnet, tempDir } from './helpers.js';
import { openDevice } from '../src/fidnet.js';

const CHILD = join(dirname(fileURLToPath(import.meta.url)), 'compile-kernels.js');
const CHUNK = 6;

const file = join(tempDir(), 'kernels.json');
fidnet(['web', '--kernels', file]);
const set = JSON.parse(readFileSync(file, 'utf8'));
const { adapter } = await dawnAdapter();
if (!adapter && process.env.FIDNET_REQUIRE_DAWN === '1') throw new Error('Dawn found no adapter (FIDNET_REQUIRE_DAWN=1)');
const features = adapter ? (await openDevice(adapter)).features : new Set();

/** Compiles kernels `indices` in child processes; returns index → error (null when it compiled). */
function compile(indices) {
  const out = new Map();
  const run = (list) => {
    try {
      const text = execFileSync(process.execPath, [CHILD, file, ...list.map(String)], { encoding: 'utf8', stdio: ['ignore', 'pipe', 'ignore'] });
      for (const line of text.split('\n').filter(Boolean)) {
        const r = JSON.parse(line);
        out.set(r.index, r.error);
      }
      return true;
    } catch (e) {
      for (const line of (e.stdout ?? '').split('\n').filter(Boolean)) {
        const r = JSON.parse(line);
        out.set(r.index, r.error);
      }
      return false;
    }
  };
  for (let i = 0; i < indices.length; i += CHUNK) {
    const chunk = indices.slice(i, i + CHUNK);
    if (run(chunk)) continue;
    for (const k of chunk.filter((k) => !out.has(k))) {
      if (!run([k])) out.set(k, 'Dawn for Node.js crashed creating this pipeline on its own');
    }
  }
  return out;
}

const skips = set.kernels.map((k) => {
  if (!adapter) return 'Dawn found no adapter';
  if (k.unsupported) return k.unsupported;
  const missing = k.requires.filter((f) => !features.has(f));
  return missing.length ? `adapter lacks ${missing.join(', ')}` : false;
});
const results = compile(set.kernels.map((_, i) => i).filter((i) => !skips[i]));

test('the kernel set is complete', () => {
  assert.equal(set.format, 'fidnet-kernels');
  assert.ok(set.kernels.length > 50, `only ${set.kernels.length} kernels`);
});

set.kernels.forEach((k, i) => {
  test(`Tint compiles ${k.label}`, { skip: skips[i] }, () => {
    assert.ok(results.has(i), 'no result');
    assert.equal(results.get(i), null, results.get(i));
  });
});
