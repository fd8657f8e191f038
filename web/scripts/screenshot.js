// A screenshot of the page on the bundled sample: node web/scripts/screenshot.js OUT.png [--headed]
// Headless Chromium's WebGL canvas can come out black; --headed runs a window (under Xvfb:
// `xvfb-run -a node web/scripts/screenshot.js out.png --headed`).
import { join } from 'node:path';
import { fidnet, tempDir } from '../test/helpers.js';
import { CHROMIUM, CHROMIUM_ARGS } from '../test/helpers.js';
import { serve } from '../test/serve.js';

const out = process.argv[2] ?? 'fidnet-page.png';
const headed = process.argv.includes('--headed');
const size = process.argv.includes('--full') ? '64x2048' : '64x512';
const site = join(tempDir(), 'site');
fidnet(['web', '--out', site, '--size', size]);
const { chromium } = await import('playwright-core');
const server = await serve(site);
const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: !headed });
const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
await page.goto(`${server.url}/index.html`);
await page.waitForFunction(() => document.body.dataset.state === 'ready', null, { timeout: 600_000 });
await page.click('#sample');
await page.waitForFunction(() => ['done', 'error'].includes(document.body.dataset.state), null, { timeout: 600_000 });
await page.screenshot({ path: out, fullPage: true });
await browser.close();
server.close();
console.log(`wrote ${out}`);
