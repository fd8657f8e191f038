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
import { load, parseScan, validatePlan, formatVersion } from '../src/fidnet.js';

const HEIGHT = 64;
const WIDTH = 512;

const { gpu, adapter } = await dawnAdapter();
globalThis.fidnetDawn = gpu; // Dawn aborts when its instance is collected while a device lives
const skip = adapter ? false : 'Dawn for Node.js found no adapter';
if (!adapter && process.env.FIDNET_REQUIRE_DAWN === '1') throw new Error('Dawn found no adapter (FIDNET_REQUIRE_DAWN=1)');

/** @type {string | null} */
let written = null;
/** A site written by `fidnet web` at HEIGHT×WIDTH (once). */
function site() {
  written ??= (() => {
    const dir = join(tempDir(), 'site');
    fidnet(['web', '--out', dir, '--size', `${HEIGHT}x${WIDTH}`]);
    return dir;
  })();
  return written;
}
const PLAN = `plan-${HEIGHT}x${WIDTH}.json`;
const readJson = (/** @type {string} */ p) => JSON.parse(readFileSync(p, 'utf8'));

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
  const rt = await load({ gpu, base: site() + '/', read: async (p) => (await readFile(p)).buffer });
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

/** The index of the first pass step of a variant's frame (the test removes fields from it). */
function firstPass(/** @type {{op: string}[]} */ frame) {
  const i = frame.findIndex((s) => s.op === 'pass');
  assert.ok(i >= 0, 'the frame has a pass');
  return i;
}

test('the exported plan conforms to its schema; a plan with a field removed or wrong is refused naming the field', () => {
  const schema = readJson(join(site(), 'plan.schema.json'));
  const index = readJson(join(site(), 'plans.json'));
  const plan = readJson(join(site(), PLAN));
  assert.equal(index.schema, 'plan.schema.json');
  assert.equal(formatVersion(schema), plan.version, 'the schema fixes the plan\'s version');
  assert.equal(formatVersion(schema), index.version, 'the schema fixes the site index\'s version');
  validatePlan(schema, plan, PLAN); // no throw
  const i = firstPass(plan.variants[0].frame);
  // The first pass whose first dispatch has fixed counts [x, y, z].
  const j = plan.variants[0].frame.findIndex((/** @type {any} */ s) => s.op === 'pass' && Array.isArray(s.dispatches[0]?.workgroups));
  assert.ok(j >= 0, 'a pass with fixed workgroup counts');
  /** Each case: how the plan is spoiled, and the message expected (path written by hand here). */
  const cases = [
    [(/** @type {any} */ p) => delete p.variants[0].frame[i].dispatches[0].workgroups, `${PLAN}: plan.variants[0].frame[${i}].dispatches[0].workgroups: missing`],
    [(/** @type {any} */ p) => delete p.height, `${PLAN}: plan.height: missing`],
    [(/** @type {any} */ p) => (p.width = '512'), `${PLAN}: plan.width: expected integer, found string "512"`],
    [(/** @type {any} */ p) => (p.version = 99), new RegExp(`^${PLAN}: plan\\.version: expected ${plan.version}, found 99$`)],
    [(/** @type {any} */ p) => (p.variants[0].frame[i].op = 'blit'), new RegExp(`^${PLAN}: plan\\.variants\\[0\\]\\.frame\\[${i}\\]\\.op: "blit" is none of `)],
    [(/** @type {any} */ p) => (p.variants[0].buffers[0].size = -4), `${PLAN}: plan.variants[0].buffers[0].size: -4 is below the minimum 0`],
    [(/** @type {any} */ p) => p.variants[0].frame[j].dispatches[0].workgroups.splice(2), `${PLAN}: plan.variants[0].frame[${j}].dispatches[0].workgroups: 2 items, at least 3 expected`],
  ];
  for (const [spoil, message] of cases) {
    const bad = structuredClone(plan);
    /** @type {Function} */ (spoil)(bad);
    assert.throws(() => validatePlan(schema, bad, PLAN), (e) => {
      assert.ok(e instanceof Error);
      if (typeof message === 'string') assert.equal(e.message, message);
      else assert.match(e.message, /** @type {RegExp} */ (message));
      return true;
    });
  }
});

test('every kernel of the plan\'s variants is in the kernel set (fidnet web --list-kernels)', () => {
  const listed = new Set(fidnet(['web', '--list-kernels']).split('\n').filter((l) => l.trim()));
  const plan = readJson(join(site(), PLAN));
  for (const v of plan.variants) {
    const outside = v.kernels.map((/** @type {{label: string}} */ k) => k.label).filter((/** @type {string} */ l) => !listed.has(l));
    assert.deepEqual(outside, [], `variant ${v.name}: kernels outside the kernel set`);
  }
});

test('the runtime refuses a plan with a field removed, naming it', { skip }, async () => {
  const plan = readJson(join(site(), PLAN));
  const i = firstPass(plan.variants[0].frame);
  for (const v of plan.variants) delete v.frame[i].dispatches[0].workgroups;
  const spoiled = new TextEncoder().encode(JSON.stringify(plan)).buffer;
  const read = async (/** @type {string} */ p) => (p.endsWith(PLAN) ? spoiled : (await readFile(p)).buffer);
  await assert.rejects(load({ gpu, base: site() + '/', read }), (e) => {
    assert.ok(e instanceof Error);
    assert.equal(e.message, `${PLAN}: plan.variants[0].frame[${i}].dispatches[0].workgroups: missing`);
    return true;
  });
});
