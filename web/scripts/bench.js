// Speed, side by side on one adapter (SwiftShader): the page's frame in headless Chromium against
// native `fidnet bench` at the same image size and precision, in one run. For the lead's quiet machine:
//   node web/scripts/bench.js [--height 64] [--width 512] [--iters 10] [--json FILE]
// The page runs on Chromium's SwiftShader WebGPU adapter, native on SwiftShader's Vulkan driver
// (VK_ICD_FILENAMES, the GPU path: `fidnet bench` has no --device flag, --cpu being the other one).
// Both: the bundled sample, demo weights, NLA post-processing, the default (untuned) kernels as the plan
// has them (native gets an empty tune cache), 2 warm-up frames, then the median of --iters frames by
// wall clock, scan in → labels read back. Prints both, their ratio, and the JSON.
import { execFileSync } from 'node:child_process';
import { readFileSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { fidnet, fidnetBin, tempDir, SAMPLE, SWIFTSHADER_ICD, ROOT, CHROMIUM, CHROMIUM_ARGS } from '../test/helpers.js';
import { serve } from '../test/serve.js';

const arg = (name, dflt) => {
  const i = process.argv.indexOf(`--${name}`);
  return i > 0 ? process.argv[i + 1] : dflt;
};
const H = Number(arg('height', 64));
const W = Number(arg('width', 512));
const ITERS = Number(arg('iters', 10));
const WARMUP = 2;
const median = (a) => [...a].sort((x, y) => x - y)[a.length >> 1];

/** The page's frames in headless Chromium: wall clock per segment() call, and the last GPU stages. */
async function pageFrames(site) {
  const { chromium } = await import('playwright-core');
  const server = await serve(site);
  const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: true });
  try {
    const page = await browser.newPage();
    await page.goto(`${server.url}/index.html`);
    await page.waitForFunction(() => ['ready', 'error'].includes(document.body.dataset.state), null, { timeout: 600_000 });
    if ((await page.evaluate(() => document.body.dataset.state)) !== 'ready') throw new Error(`page: ${await page.textContent('#error')}`);
    return await page.evaluate(async ({ iters, warmup }) => {
      const pts = new Float32Array(await (await fetch('sample.bin')).arrayBuffer());
      const rt = window.fidnet.runtime;
      const frame = await rt.prepare();
      for (let i = 0; i < warmup; i++) await rt.segment(pts);
      const wall = [];
      for (let i = 0; i < iters; i++) {
        const t0 = performance.now();
        await rt.segment(pts);
        wall.push(performance.now() - t0);
      }
      return { wall, stages: frame.timings, adapter: rt.adapterName, variant: frame.variant.name };
    }, { iters: ITERS, warmup: WARMUP });
  } finally {
    await browser.close();
    server.close();
  }
}

/** `fidnet bench` on SwiftShader's Vulkan driver at the page's size and precision (its JSON report). */
function nativeFrames(precision) {
  const json = join(tempDir(), 'bench.json');
  const args = ['bench', SAMPLE, '--weights', 'demo', '--precision', precision, '--post', 'nla', '--height', String(H), '--width', String(W),
    '--iters', String(ITERS), '--warmup', String(WARMUP), '--tune-cache', join(tempDir(), 'no-tune.tsv'), '--json', json];
  execFileSync(fidnetBin(), args, { cwd: ROOT, stdio: 'inherit', env: { ...process.env, VK_ICD_FILENAMES: SWIFTSHADER_ICD } });
  return JSON.parse(readFileSync(json, 'utf8'));
}

const site = join(tempDir(), 'site');
fidnet(['web', '--out', site, '--size', `${H}x${W}`]);
const page = await pageFrames(site);
const native = nativeFrames(page.variant);
const pageMs = median(page.wall);
const nativeMs = native.frame_ms.median;
const report = {
  height: H, width: W, iters: ITERS, warmup: WARMUP, scan: 'sample', weights: 'demo', precision: page.variant,
  page: { adapter: `Chromium ${page.adapter}`, medianMs: pageMs, wallMs: page.wall, lastFrameStages: page.stages },
  native: { adapter: native.device, medianMs: nativeMs, stages: native.stages.map((s) => ({ name: s.name, medianMs: s.median_ms })) },
  ratio: pageMs / nativeMs,
};
console.log(`\nsize ${H}x${W}, precision ${page.variant}, ${ITERS} frames each after ${WARMUP} warm-up, sample scan, demo weights`);
console.log(`native fidnet bench (${native.device}): median ${nativeMs.toFixed(1)} ms per frame; stages ${native.stages.map((s) => `${s.name} ${s.median_ms.toFixed(1)}`).join(', ')}`);
console.log(`page (Chromium ${page.adapter}, ${page.variant}): median ${pageMs.toFixed(1)} ms per frame (points in → labels read back)`);
if (page.stages?.source === 'timestamp queries') console.log(`page stages (last frame, GPU timestamps): ${JSON.stringify(page.stages.stages)}`);
console.log(`ratio page / native: ${report.ratio.toFixed(2)} (goal ≤ 1.5)`);
console.log(JSON.stringify(report));
const out = arg('json');
if (out) writeFileSync(out, JSON.stringify(report, null, 2) + '\n');
