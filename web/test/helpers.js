// Shared by the Node tests: Dawn for Node.js (npm `webgpu`, the Tint compiler), the fidnet binary and
// the bundled sample. Dawn refuses bookworm's lavapipe, so without VK_ICD_FILENAMES set the tests use
// Chromium's SwiftShader Vulkan driver where it is installed (Debian's chromium-common).
import { existsSync, mkdtempSync } from 'node:fs';
import { execFileSync } from 'node:child_process';
import { tmpdir } from 'node:os';
import { join, dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

export const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
export const SWIFTSHADER_ICD = '/usr/lib/chromium/vk_swiftshader_icd.json';
export const SAMPLE = join(ROOT, 'data', 'sample', '000000.bin');
export const DEMO_WEIGHTS = join(ROOT, 'data', 'demo_w4.safetensors');
/** Debian's Chromium (never a downloaded browser) and the flags for WebGPU on SwiftShader as root. */
export const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
export const CHROMIUM_ARGS = [
  '--enable-unsafe-webgpu', '--enable-features=Vulkan', '--use-angle=swiftshader', '--no-sandbox',
  '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run',
];

/** The fidnet binary: $FIDNET_BIN, else target/release/fidnet of this checkout. */
export function fidnetBin() {
  const bin = process.env.FIDNET_BIN || join(ROOT, 'target', 'release', 'fidnet');
  if (!existsSync(bin)) throw new Error(`${bin} not found: build it with cargo build --release (or set FIDNET_BIN)`);
  return bin;
}

/** Runs `fidnet ARGS` and returns its stdout. */
export function fidnet(args, env = {}) {
  return execFileSync(fidnetBin(), args, { cwd: ROOT, encoding: 'utf8', env: { ...process.env, ...env }, maxBuffer: 1 << 28 });
}

/** A fresh temporary folder. */
export function tempDir(prefix = 'fidnet-web-') {
  return mkdtempSync(join(tmpdir(), prefix));
}

/**
 * Dawn for Node.js's `navigator.gpu`, with WebGPU's globals (GPUBufferUsage, …) installed. `flags` are
 * Dawn's (`backend=null`: Tint parses, validates and reflects every shader, no driver runs it).
 */
export async function dawnGPU(flags = []) {
  if (!process.env.VK_ICD_FILENAMES && existsSync(SWIFTSHADER_ICD)) process.env.VK_ICD_FILENAMES = SWIFTSHADER_ICD;
  const { create, globals } = await import('webgpu');
  Object.assign(globalThis, globals);
  return create(flags);
}

/** Dawn's adapter (null when it finds none). */
export async function dawnAdapter(flags = []) {
  const gpu = await dawnGPU(flags);
  const adapter = await gpu.requestAdapter();
  return { gpu, adapter };
}

/**
 * A little-endian f32 `.npy` (format 1.0, C order) as {shape, data}; anything else is an error.
 * @param {Buffer} bytes
 */
export function parseNpy(bytes) {
  if (bytes.subarray(0, 6).toString('latin1') !== '\x93NUMPY' || bytes[6] !== 1 || bytes[7] !== 0) throw new Error('not a .npy 1.0 file');
  const len = bytes.readUInt16LE(8);
  const header = bytes.subarray(10, 10 + len).toString('latin1');
  const field = (k) => header.match(new RegExp(`'${k}':\\s*([^,]+|\\([^)]*\\))`))?.[1].trim();
  if (field('descr') !== "'<f4'") throw new Error(`.npy descr ${field('descr')}, expected '<f4'`);
  if (field('fortran_order') !== 'False') throw new Error('.npy in Fortran order');
  const shape = header.match(/'shape':\s*\(([^)]*)\)/)[1].split(',').filter((s) => s.trim()).map(Number);
  const n = shape.reduce((a, b) => a * b, 1);
  const body = bytes.subarray(10 + len);
  if (body.byteLength !== n * 4) throw new Error(`.npy holds ${body.byteLength} bytes, shape ${shape} needs ${n * 4}`);
  return { shape, data: new Float32Array(body.buffer.slice(body.byteOffset, body.byteOffset + body.byteLength)) };
}
