// Child of tint.test.js: compiles the kernels at the given indices of a kernel-set JSON under Dawn and
// prints one JSON line per kernel ({index, error?}). A child per few kernels, because Dawn for
// Node.js 0.6 on SwiftShader sometimes aborts the process after many pipelines (a crash, not a
// compiler verdict); the parent retries a crashed kernel alone.
import { readFileSync } from 'node:fs';
import { dawnAdapter } from './helpers.js';
import { openDevice, createKernelPipeline } from '../src/fidnet.js';

const [file, ...indices] = process.argv.slice(2);
const set = JSON.parse(readFileSync(file, 'utf8'));
const { adapter } = await dawnAdapter();
const { device } = await openDevice(adapter);
const keep = [];
for (const i of indices.map(Number)) {
  const r = await createKernelPipeline(device, set.kernels[i]);
  keep.push(r);
  process.stdout.write(JSON.stringify({ index: i, error: r.error ?? null }) + '\n');
}
