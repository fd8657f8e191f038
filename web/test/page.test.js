// The site served from 127.0.0.1 in headless Chromium (its SwiftShader WebGPU adapter): the bundled
// sample dropped through the file input is segmented with labels equal to `fidnet segment`'s (CPU
// reference, 64×512), and a bad file shows the error message. Skipped where /usr/bin/chromium is
// missing, unless FIDNET_REQUIRE_CHROMIUM=1 (CI).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, readFileSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { fidnet, tempDir, SAMPLE, CHROMIUM, CHROMIUM_ARGS } from './helpers.js';
import { serve } from './serve.js';

const HEIGHT = 64;
const WIDTH = 512;
const skip = existsSync(CHROMIUM) ? false : `${CHROMIUM} not found`;
if (skip && process.env.FIDNET_REQUIRE_CHROMIUM === '1') throw new Error(`${CHROMIUM} not found (FIDNET_REQUIRE_CHROMIUM=1)`);

test(`the page segments the dropped sample like fidnet segment (${HEIGHT}x${WIDTH}) and reports a bad file`, { skip, timeout: 600_000 }, async () => {
  const { chromium } = await import('playwright-core');
  const work = tempDir();
  const site = join(work, 'site');
  fidnet(['web', '--out', site, '--size', `${HEIGHT}x${WIDTH}`]);
  const out = join(work, 'labels');
  fidnet(['segment', SAMPLE, '--device', 'cpu', '--height', String(HEIGHT), '--width', String(WIDTH), '--out', out]);
  const expected = new Uint32Array(readFileSync(join(out, '000000.label')).buffer.slice(0));
  const bad = join(work, 'truncated.bin');
  writeFileSync(bad, Buffer.alloc(1001));
  const server = await serve(site);
  const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: true });
  try {
    const page = await browser.newPage();
    const logs = [];
    page.on('console', (m) => logs.push(m.text()));
    await page.goto(`${server.url}/index.html`);
    await page.waitForFunction(() => ['ready', 'error'].includes(document.body.dataset.state), null, { timeout: 300_000 });
    assert.equal(await page.evaluate(() => document.body.dataset.state), 'ready', await page.textContent('#error'));
    await page.setInputFiles('#file', SAMPLE);
    await page.waitForFunction(() => ['done', 'error'].includes(document.body.dataset.state), null, { timeout: 300_000 });
    assert.equal(await page.evaluate(() => document.body.dataset.state), 'done', await page.textContent('#error'));
    const labels = await page.evaluate(() => Array.from(window.fidnet.labels));
    assert.equal(labels.length, expected.length);
    let equal = 0;
    for (let i = 0; i < labels.length; i++) equal += labels[i] === expected[i] ? 1 : 0;
    const adapter = await page.textContent('#adapter');
    console.log(`# page (${adapter}): ${equal} / ${labels.length} labels equal the CLI's`);
    assert.equal(equal, labels.length, `${labels.length - equal} labels differ`);
    assert.ok(await page.isVisible('#download'));
    // A bad file: the error names it and the problem; no labels are offered.
    await page.setInputFiles('#file', bad);
    await page.waitForFunction(() => document.body.dataset.state === 'error', null, { timeout: 60_000 });
    const message = await page.textContent('#error');
    assert.match(message, /truncated\.bin: size 1001 bytes is not a multiple of 16 bytes/);
    assert.ok(!(await page.isVisible('#download')));
  } finally {
    await browser.close();
    server.close();
  }
});
