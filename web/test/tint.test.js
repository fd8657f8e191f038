// Every kernel of the kernel set (`fidnet web --kernels FILE`: Kernel::all() with each one's WGSL for
// WebGPU, overrides, entry point and explicit layout) creates a compute pipeline under Dawn for Node.js,
// whose WGSL compiler is Tint (stricter than naga). Dawn's null backend has every feature (f16,
// subgroups) and runs Tint's parser, resolver, uniformity analysis and layout checks without a driver,
// so all kernels are checked on any machine; the plan replay test (plan.test.js) then compiles the
// kernels a frame uses down to SwiftShader. Cooperative-matrix kernels (a wgpu extension) are reported
// as skipped with the reason.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { dawnAdapter, fidnet, tempDir } from './helpers.js';
import { openDevice, createKernelPipeline } from '../src/fidnet.js';

const file = join(tempDir(), 'kernels.json');
fidnet(['web', '--kernels', file]);
const set = JSON.parse(readFileSync(file, 'utf8'));
// Keep `gpu` referenced: Dawn aborts when its instance is collected while a device lives.
const { gpu, adapter } = await dawnAdapter(['backend=null']);
globalThis.fidnetDawn = gpu;
if (!adapter) throw new Error("Dawn's null backend gave no adapter");
const { device } = await openDevice(adapter);

test('the kernel set is exactly the exporter\'s kernel list (fidnet web --list-kernels)', () => {
  assert.equal(set.format, 'fidnet-kernels');
  const list = fidnet(['web', '--list-kernels']).split('\n').filter((l) => l.trim());
  const labels = set.kernels.map((/** @type {{label: string}} */ k) => k.label);
  const dup = (/** @type {string[]} */ xs) => xs.filter((x, i) => xs.indexOf(x) !== i);
  assert.deepEqual(dup(list), [], 'labels listed twice by --list-kernels');
  assert.deepEqual(dup(labels), [], 'labels twice in the kernel set');
  const inSet = new Set(labels);
  const listed = new Set(list);
  const missing = list.filter((l) => !inSet.has(l));
  const extra = labels.filter((l) => !listed.has(l));
  assert.ok(missing.length === 0 && extra.length === 0,
    `kernel set vs --list-kernels: missing ${JSON.stringify(missing)}, extra ${JSON.stringify(extra)}`);
  assert.ok(list.length > 0, '--list-kernels printed no kernel');
});

test('the null device has f16 and subgroups', () => {
  assert.ok(device.features.has('shader-f16') && device.features.has('subgroups'));
});

const keep = [];
for (const k of set.kernels) {
  const missing = k.requires?.filter((f) => !device.features.has(f)) ?? [];
  const skip = k.unsupported ?? (missing.length ? `adapter lacks ${missing.join(', ')}` : false);
  test(`Tint compiles ${k.label}`, { skip }, async () => {
    const r = await createKernelPipeline(device, k);
    keep.push(r);
    assert.equal(r.error, undefined, r.error);
    assert.ok(r.pipeline);
  });
}
