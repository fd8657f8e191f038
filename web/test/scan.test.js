// No GPU needed: PCD and PLY read as the CLI reads them (the sample's points written both ways give
// the .bin's Float32Array bit for bit; hand-made files give hand-computed points; malformed ones the
// CLI's refusals), the variant choice and the requested features with fake adapters, and the logits'
// C4HW4 and f16 decoding on hand values.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { SAMPLE } from './helpers.js';
import { pcd, ply } from './scanfiles.js';
import { parseScan, chooseVariant, openDevice, unblock, halves } from '../src/fidnet.js';

const buf = (b) => (typeof b === 'string' ? new TextEncoder().encode(b) : b).buffer.slice(0);
const bytesOf = (b) => b.buffer.slice(b.byteOffset, b.byteOffset + b.byteLength);
const sample = parseScan(bytesOf(readFileSync(SAMPLE)), '000000.bin').points;

function assertSamePoints(got, want) {
  assert.equal(got.length, want.length);
  for (let i = 0; i < want.length; i++) if (!Object.is(got[i], want[i])) assert.fail(`value ${i}: ${got[i]} != ${want[i]}`);
}

test('the sample written as PCD (binary, ascii) and PLY (binary_little_endian, ascii) reads as its .bin', () => {
  const files = { 'b.pcd': pcd(sample), 'a.pcd': pcd(sample, 'ascii'), 'b.ply': ply(sample), 'a.ply': ply(sample, 'ascii') };
  for (const [name, bytes] of Object.entries(files)) {
    const r = parseScan(bytesOf(bytes), name);
    assertSamePoints(r.points, sample);
    console.log(`# ${name}: ${r.n} points equal the .bin's`);
  }
});

test('PCD and PLY fields as the CLI takes them: types, order, no intensity', () => {
  // No intensity field: 0, as the CLI; x, y, z in any order among other fields.
  const noI = 'VERSION 0.7\nFIELDS rgb z y x\nSIZE 4 4 4 4\nTYPE U F F F\nPOINTS 2\nDATA ascii\n7 3 2 1\n\n8 -6.5 5 4e0\n';
  assert.deepEqual([...parseScan(buf(noI), 'n.pcd').points], [1, 2, 3, 0, 4, 5, -6.5, 0]);
  // PLY: doubles for x, y, z, an integer intensity, an element before the vertices skipped.
  const p = 'ply\nformat ascii 1.0\nelement camera 1\nproperty float k\nelement vertex 1\nproperty double x\n' +
    'property double y\nproperty double z\nproperty uchar Intensity\nelement face 1\nproperty list uchar int v\nend_header\n' +
    '9.5\n0.1 -2 1e2 200\n3 0 1 2\n';
  assert.deepEqual([...parseScan(buf(p), 'p.ply').points], [Math.fround(0.1), -2, 100, 200]);
  // Non-finite values are kept (the projection leaves the point out, the intensity becomes 0).
  const nan = parseScan(buf('FIELDS x y z i\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 1\nDATA ascii\nnan 0 inf -inf\n'), 'x.pcd');
  assert.deepEqual([nan.badCoords, nan.badIntensities], [1, 1]);
  // A ring field is checked as the CLI checks it and reported (the page does not project by rings).
  const ring = (v) => buf(`FIELDS x y z ring\nSIZE 4 4 4 2\nTYPE F F F U\nPOINTS 1\nDATA ascii\n1 2 3 ${v}\n`);
  assert.deepEqual([parseScan(ring(5), 'r.pcd').rings, nan.rings, parseScan(new ArrayBuffer(20), 'n.pcd.bin').rings], [true, false, true]);
  assert.throws(() => parseScan(ring(70000), 'r.pcd'), /point 0: ring value 70000 is not an integer in 0..=65535/);
});

test('malformed PCD and PLY files are refused with the CLI\'s reasons', () => {
  const head = 'FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n';
  const cases = [
    ['a.pcd', 'VERSION 0.7\nFIELDS x y z\n', /no DATA line found/],
    ['b.pcd', head + 'POINTS 3\nDATA binary\n' + 'x'.repeat(40), /truncated: 3 points × 16 bytes per point are declared, but only 40 bytes/],
    ['c.pcd', head + 'POINTS 2\nWIDTH 3\nDATA ascii\n', /POINTS 2 differs from WIDTH × HEIGHT = 3/],
    ['d.pcd', head + 'POINTS 1\nDATA binary_compressed\n', /DATA binary_compressed: the data is truncated: it must start with the compressed and uncompressed sizes/],
    ['e.pcd', head + 'POINTS 1\nDATA ascii\n1.00 2.00 3.00\n', /point 0: the data line has 3 values, expected 4/],
    ['f.pcd', head + 'POINTS 1\nDATA ascii\n1 2 3 4\n5 6 7 8\n', /more than the 1 points declared/],
    ['g.pcd', head + 'POINTS 1\nDATA ascii\n1 2 three 4\n', /point 0: 'three' is not a valid float32 value for 'z'/],
    ['h.pcd', 'FIELDS x y x z\nSIZE 4 4 4 4\nTYPE F F F F\nPOINTS 1\nDATA ascii\n', /field 'x' appears more than once/],
    ['i.pcd', 'FIELDS x y z\nSIZE 4 4 4\nTYPE F I F\nPOINTS 1\nDATA ascii\n', /field 'y' is int32; x, y and z must be 32- or 64-bit floats/],
    ['a.ply', 'ply\nformat binary_big_endian 1.0\nend_header\n', /binary_big_endian is not supported/],
    ['b.ply', 'PLY\n', /the first line is not 'ply'/],
    ['c.ply', 'ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n', /no property 'z' \(found: x y\)/],
    ['d.ply', 'ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n', /no end_header line/],
    ['e.ply', 'ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n' + 'x'.repeat(12), /truncated: 2 points × 12 bytes/],
    ['f.ply', 'ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n', /contains no points/],
  ];
  for (const [name, text, reason] of cases) {
    assert.throws(() => parseScan(buf(text), name), (e) => e.name === 'FidnetError' && e.message.startsWith(`${name}: `) && reason.test(e.message), name);
  }
  assert.throws(() => parseScan(bytesOf(pcd(sample)), 'big.pcd', 1000), /124668 points exceed the limit of 1000/);
});

test('the variant is chosen at load by the native eligibility rules (fake adapters)', () => {
  const variants = [
    { name: 'f16-sg32', requires: ['shader-f16', 'subgroups'], subgroupSize: 32 },
    { name: 'f16', requires: ['shader-f16'], subgroupSize: null },
    { name: 'sg8', requires: ['subgroups'], subgroupSize: 8 },
    { name: 'f32', requires: [], subgroupSize: null },
  ];
  const pick = (features, min, max) => chooseVariant(variants, new Set(features), { subgroupMinSize: min, subgroupMaxSize: max })?.name;
  assert.equal(pick([], 4, 4), 'f32'); // core WebGPU
  assert.equal(pick(['subgroups'], 4, 4), 'f32'); // SwiftShader (Dawn, Chromium): size 4 is not built
  assert.equal(pick(['subgroups'], 8, 8), 'sg8');
  assert.equal(pick(['subgroups'], 8, 64), 'f32'); // size not fixed
  assert.equal(pick(['shader-f16', 'subgroups'], 32, 32), 'f16-sg32');
  assert.equal(pick(['shader-f16', 'subgroups'], 16, 16), 'f16');
  assert.equal(pick(['shader-f16'], undefined, undefined), 'f16');
  assert.equal(chooseVariant(variants.slice(0, 1), new Set(), {}), undefined);
});

test('the device asks only for the wanted features the adapter has (fake adapter)', async () => {
  let asked;
  const adapter = {
    features: new Set(['subgroups', 'timestamp-query', 'texture-compression-bc']),
    limits: { maxBufferSize: 1 << 30, maxStorageBuffersPerShaderStage: 10 },
    requestDevice: async (d) => ((asked = d), { label: d.label }),
  };
  const { features } = await openDevice(adapter);
  assert.deepEqual(asked.requiredFeatures, ['subgroups', 'timestamp-query']);
  assert.deepEqual([...features], ['subgroups', 'timestamp-query']);
  assert.deepEqual(asked.requiredLimits, adapter.limits);
});

test('logits decoding: C4HW4 to planar, binary16 to numbers (hand values)', () => {
  // 6 channels (2 blocks) × 2 pixels; value = 10·channel + pixel.
  const blocked = [0, 10, 20, 30, 1, 11, 21, 31, 40, 50, 0, 0, 41, 51, 0, 0];
  const out = new Float32Array(6 * 2);
  unblock(blocked, 0, 6, 2, out);
  assert.deepEqual([...out], [0, 1, 10, 11, 20, 21, 30, 31, 40, 41, 50, 51]);
  const part = new Float32Array(8 * 2);
  unblock([7, 0, 0, 0, 8, 0, 0, 0], 5, 1, 2, part);
  assert.deepEqual([...part.subarray(10, 12)], [7, 8]);
  // 1, -2, 0.5, 65504, the smallest subnormal, +inf.
  assert.deepEqual([...halves(Uint16Array.of(0x3c00, 0xc000, 0x3800, 0x7bff, 0x0001, 0x7c00))], [1, -2, 0.5, 65504, 2 ** -24, Infinity]);
});
