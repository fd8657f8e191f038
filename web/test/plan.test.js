// The exported frame plan replayed by the runtime under Dawn for Node.js (Tint compiling each kernel
// down to the adapter: Chromium's SwiftShader Vulkan driver here) labels the bundled sample exactly as
// `fidnet segment` on the CPU reference does, at 64×512, and its logits (every pixel, empty ones too,
// as `fidnet verify` compares them) are within verify's tolerance of the CLI's --save-logits. Without
// a Dawn adapter the test is skipped, unless FIDNET_REQUIRE_DAWN=1 (CI), which makes that a failure.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { readFile } from 'node:fs/promises';
import { join } from 'node:path';
import { dawnAdapter, fidnet, parseNpy, tempDir, SAMPLE } from './helpers.js';
import { load, parseScan } from '../src/fidnet.js';

const HEIGHT = 64;
const WIDTH = 512;

const { gpu, adapter } = await dawnAdapter();
globalThis.fidnetDawn = gpu; // Dawn aborts when its instance is collected while a device lives
const skip = adapter ? false : 'Dawn for Node.js found no adapter';
if (!adapter && process.env.FIDNET_REQUIRE_DAWN === '1') throw new Error('Dawn found no adapter (FIDNET_REQUIRE_DAWN=1)');

/** The CLI's labels and logits of the sample at HEIGHT×WIDTH on the CPU reference (verify's). */
function cliOutput() {
  const out = join(tempDir(), 'labels');
  const npy = join(out, 'logits.npy');
  fidnet(['segment', SAMPLE, '--device', 'cpu', '--cpu-executor', 'reference', '--height', String(HEIGHT), '--width', String(WIDTH),
    '--out', out, '--save-logits', npy]);
  return { labels: new Uint32Array(readFileSync(join(out, '000000.label')).buffer.slice(0)), logits: parseNpy(readFileSync(npy)) };
}

/** max |gpu − cpu| ≤ tol·(1 + max |cpu|), src/parity.rs compare_stage (NaN fails). */
function compareStage(gpu, cpu, tol) {
  assert.equal(gpu.length, cpu.length, 'logits lengths');
  let maxAbs = 0;
  let maxRef = 0;
  let nan = false;
  for (let i = 0; i < cpu.length; i++) {
    const d = Math.abs(gpu[i] - cpu[i]);
    nan ||= Number.isNaN(d);
    maxAbs = Math.max(maxAbs, d);
    maxRef = Math.max(maxRef, Math.abs(cpu[i]));
  }
  const bound = tol * (1 + maxRef);
  return { maxAbs, maxRef, bound, ok: !nan && maxAbs <= bound };
}

/** src/parity.rs tolerance(): f32 activations 1e-4, f16 5e-2 (coop::F16_TOLERANCE). */
const TOLERANCE = { f32: 1e-4, f16: 5e-2 };

test(`the plan replayed under Dawn labels the sample as fidnet segment does, logits within verify's tolerance (${HEIGHT}x${WIDTH})`, { skip }, async () => {
  const site = join(tempDir(), 'site');
  fidnet(['web', '--out', site, '--size', `${HEIGHT}x${WIDTH}`]);
  const rt = await load({ gpu, base: site + '/', read: async (p) => (await readFile(p)).buffer });
  const frame = await rt.prepare();
  const scan = parseScan(readFileSync(SAMPLE).buffer.slice(0), '000000.bin');
  const { labels, logits } = await rt.segment(scan.points, { logits: true });
  const expected = cliOutput();
  assert.equal(labels.length, expected.labels.length);
  let equal = 0;
  for (let i = 0; i < labels.length; i++) equal += labels[i] === expected.labels[i] ? 1 : 0;
  console.log(`# plan variant ${frame.variant.name} on ${rt.adapterName}: ${equal} / ${labels.length} labels equal the CLI's`);
  assert.equal(equal, labels.length, `${labels.length - equal} labels differ`);
  assert.deepEqual(expected.logits.shape, [20, HEIGHT, WIDTH], 'the CLI\'s logits shape');
  assert.equal(logits.length, 20 * HEIGHT * WIDTH, 'the runtime\'s logits length');
  const tol = TOLERANCE[frame.output.logits.element];
  const d = compareStage(logits, expected.logits.data, tol);
  console.log(`# logits [20,${HEIGHT},${WIDTH}] (every pixel): max |gpu-cpu| ${d.maxAbs.toExponential(3)}, max |cpu| ${d.maxRef.toFixed(3)}, ` +
    `bound ${tol}*(1+max|cpu|) = ${d.bound.toExponential(3)}: ${d.ok ? 'ok' : 'FAIL'}`);
  assert.ok(d.ok, `logits differ by ${d.maxAbs}, above ${d.bound}`);
  // Plain segment() still gives the labels alone.
  assert.deepEqual(await rt.segment(scan.points), labels);
});

test('parseScan rejects what the CLI rejects', () => {
  assert.throws(() => parseScan(new ArrayBuffer(17), 'x.bin'), /not a multiple of 16 bytes/);
  assert.throws(() => parseScan(new ArrayBuffer(0), 'x.bin'), /empty/);
  assert.throws(() => parseScan(new ArrayBuffer(16), 'x.txt'), /unknown extension/);
  assert.throws(() => parseScan(new ArrayBuffer(32), 'x.bin', 1), /exceed the limit of 1/);
  const nan = new Float32Array([NaN, 0, 0, 1, 1, 2, 3, Infinity]);
  const r = parseScan(nan.buffer, 'x.bin');
  assert.equal(r.badCoords, 1);
  assert.equal(r.badIntensities, 1);
  const nus = new Float32Array([1, 2, 3, 4, 5]);
  assert.deepEqual([...parseScan(nus.buffer, 'x.pcd.bin').points], [1, 2, 3, 4]);
});
