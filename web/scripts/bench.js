// Speed, side by side on one adapter (SwiftShader): the page's frame in headless Chromium against
// native `fidnet bench` at the same image size, in one run. For the lead's quiet machine:
//   node web/scripts/bench.js [--height 64] [--width 512] [--iters 10]
// Native runs on SwiftShader's Vulkan driver (VK_ICD_FILENAMES), the page on Chromium's SwiftShader
// WebGPU adapter. Prints both medians and their ratio; writes nothing but a temporary site.
import { execFileSync } from 'node:child_process';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { fidnet, fidnetBin, tempDir, SAMPLE, SWIFTSHADER_ICD, ROOT } from '../test/helpers.js';
import { CHROMIUM, CHROMIUM_ARGS } from '../test/helpers.js';
import { serve } from '../test/serve.js';

const arg = (name, dflt) => {
  const i = process.argv.indexOf(`--${name}`);
  return i > 0 ? Number(process.argv[i + 1]) : dflt;
};
const H = arg('height', 64);
const W = arg('width', 512);
const ITERS = arg('iters', 10);
const median = (a) => [...a].sort((x, y) => x - y)[a.length >> 1];

const site = join(tempDir(), 'site');
fidnet(['web', '--out', site, '--size', `${H}x${W}`]);

// Native first: fidnet bench on SwiftShader, same weights (demo), scan, size and post-processing.
const json = join(tempDir(), 'bench.json');
execFileSync(fidnetBin(), ['bench', SAMPLE, '--weights', 'demo', '--height', String(H), '--width', String(W), '--iters', String(ITERS), '--warmup', '2', '--json', json], {
  cwd: ROOT, stdio: 'inherit', env: { ...process.env, VK_ICD_FILENAMES: SWIFTSHADER_ICD },
});
const native = JSON.parse(readFileSync(json, 'utf8'));

const { chromium } = await import('playwright-core');
const server = await serve(site);
const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: true });
const page = await browser.newPage();
await page.goto(`${server.url}/index.html`);
await page.waitForFunction(() => ['ready', 'error'].includes(document.body.dataset.state), null, { timeout: 600_000 });
const times = await page.evaluate(async ({ iters }) => {
  const pts = new Float32Array(await (await fetch('sample.bin')).arrayBuffer());
  const rt = window.fidnet.runtime;
  const frame = await rt.prepare();
  for (let i = 0; i < 2; i++) await rt.segment(pts);
  const wall = [];
  const stages = [];
  for (let i = 0; i < iters; i++) {
    const t0 = performance.now();
    await rt.segment(pts);
    wall.push(performance.now() - t0);
    stages.push(frame.timings);
  }
  return { wall, stages, adapter: rt.adapterName, variant: frame.variant.name };
}, { iters: ITERS });
await browser.close();
server.close();

const pageMs = median(times.wall);
console.log(`\nsize ${H}x${W}, ${ITERS} frames each, sample scan, demo weights`);
console.log(`native fidnet bench (${native.device}): median ${native.frame_ms.median.toFixed(1)} ms per frame; stages ${native.stages.map((s) => `${s.name} ${s.median_ms.toFixed(1)}`).join(', ')}`);
console.log(`page (Chromium ${times.adapter}, ${times.variant}): median ${pageMs.toFixed(1)} ms per frame (points in → labels read back)`);
const gpuStages = times.stages.at(-1);
if (gpuStages?.source === 'timestamp queries') console.log(`page stages (last frame, GPU timestamps): ${JSON.stringify(gpuStages.stages)}`);
const nativeMs = native.frame_ms.median;
console.log(`ratio page / native: ${(pageMs / nativeMs).toFixed(2)} (goal ≤ 1.5)`);
