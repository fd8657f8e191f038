// The site served from 127.0.0.1 in headless Chromium (its SwiftShader WebGPU adapter), written by a
// copy of the binary in a folder with no repository around (as an installed one): its file list is
// the one written from the repository root; the sample button, the bundled sample dropped through the
// file input, and the sample written as a PCD file are segmented with labels equal to `fidnet
// segment`'s on the same files (CPU, 64×512), the first picked the moment the page opens (it waits for
// WebGPU, saying so, then is labelled); bad files (a truncated .bin, a malformed PCD) show the error
// message, and the next good file is labelled; a plan with a field removed shows the field.
// FIDNET_PAGE_SHOTS=DIR saves screenshots of those moments. Skipped where /usr/bin/chromium is
// missing, unless FIDNET_REQUIRE_CHROMIUM=1 (CI).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { copyFileSync, cpSync, existsSync, readdirSync, readFileSync, writeFileSync } from 'node:fs';
import { execFileSync } from 'node:child_process';
import { basename, join, relative } from 'node:path';
import { fidnet, fidnetBin, tempDir, SAMPLE, CHROMIUM, CHROMIUM_ARGS } from './helpers.js';
import { serve } from './serve.js';
import { pcd } from './scanfiles.js';
import { parseScan } from '../src/fidnet.js';

const HEIGHT = 64;
const WIDTH = 512;
const skip = existsSync(CHROMIUM) ? false : `${CHROMIUM} not found`;
if (skip && process.env.FIDNET_REQUIRE_CHROMIUM === '1') throw new Error(`${CHROMIUM} not found (FIDNET_REQUIRE_CHROMIUM=1)`);

/** `fidnet segment FILE` on the CPU at HEIGHT×WIDTH: its .label values. */
function cliLabels(file, out) {
  fidnet(['segment', file, '--device', 'cpu', '--height', String(HEIGHT), '--width', String(WIDTH), '--out', out]);
  const name = basename(file).replace(/(\.pcd\.bin|\.bin|\.pcd|\.ply)$/i, '');
  return new Uint32Array(readFileSync(join(out, `${name}.label`)).buffer.slice(0));
}

/** Every file under `dir`, as sorted relative paths. */
function fileList(/** @type {string} */ dir) {
  return readdirSync(dir, { recursive: true, withFileTypes: true })
    .filter((e) => e.isFile())
    .map((e) => relative(dir, join(e.parentPath, e.name)))
    .sort();
}

/**
 * `fidnet web --out site` by a copy of the binary in a fresh folder, run from another fresh folder (no
 * repository under either): the site an installed binary writes.
 */
function installedSite(/** @type {string} */ work) {
  const bin = join(tempDir('fidnet-bin-'), 'fidnet');
  copyFileSync(fidnetBin(), bin);
  execFileSync('chmod', ['+x', bin]);
  const cwd = tempDir('fidnet-elsewhere-');
  execFileSync(bin, ['web', '--out', 'site', '--size', `${HEIGHT}x${WIDTH}`], { cwd, encoding: 'utf8' });
  const site = join(work, 'site');
  cpSync(join(cwd, 'site'), site, { recursive: true });
  return site;
}

/** Waits for the page to settle after loading: `ready` or `error`. */
async function settle(/** @type {import('playwright-core').Page} */ page) {
  await page.waitForFunction(() => ['ready', 'error'].includes(document.body.dataset.state ?? ''), null, { timeout: 300_000 });
  return page.evaluate(() => document.body.dataset.state);
}

/** The labels equal `expected`, every one. */
function assertSame(/** @type {number[]} */ labels, /** @type {Uint32Array} */ expected, /** @type {string} */ what) {
  assert.equal(labels.length, expected.length);
  let equal = 0;
  for (let i = 0; i < labels.length; i++) equal += labels[i] === expected[i] ? 1 : 0;
  console.log(`# page, ${what}: ${equal} / ${labels.length} labels equal the CLI's`);
  assert.equal(equal, labels.length, `${labels.length - equal} labels differ`);
}

/** A screenshot into $FIDNET_PAGE_SHOTS (when set), for looking at. */
async function shot(/** @type {import('playwright-core').Page} */ page, /** @type {string} */ name) {
  const dir = process.env.FIDNET_PAGE_SHOTS;
  if (dir) await page.screenshot({ path: join(dir, `${name}.png`), fullPage: true });
}

/** Clicks the sample button and compares the labels with `expected`. */
async function sampleAndCompare(/** @type {import('playwright-core').Page} */ page, /** @type {Uint32Array} */ expected) {
  assert.ok(await page.isEnabled('#sample'), 'the sample button is enabled');
  await page.evaluate(() => (document.body.dataset.state = 'clicking'));
  await page.click('#sample');
  await page.waitForFunction(() => ['done', 'error'].includes(document.body.dataset.state ?? ''), null, { timeout: 300_000 });
  assert.equal(await page.evaluate(() => document.body.dataset.state), 'done', await page.textContent('#error') ?? '');
  const labels = await page.evaluate(() => Array.from(/** @type {any} */ (window).fidnet.labels));
  assert.equal(labels.length, expected.length);
  let equal = 0;
  for (let i = 0; i < labels.length; i++) equal += labels[i] === expected[i] ? 1 : 0;
  console.log(`# page, the sample button: ${equal} / ${labels.length} labels equal the CLI's`);
  assert.equal(equal, labels.length, `${labels.length - equal} labels differ`);
}

/** Drops `file` through the page's file input and compares the labels with `expected`. */
async function dropAndCompare(page, file, expected) {
  await page.evaluate(() => (document.body.dataset.state = 'dropping'));
  await page.setInputFiles('#file', file);
  await page.waitForFunction(() => ['done', 'error'].includes(document.body.dataset.state), null, { timeout: 300_000 });
  assert.equal(await page.evaluate(() => document.body.dataset.state), 'done', await page.textContent('#error'));
  const labels = await page.evaluate(() => Array.from(window.fidnet.labels));
  assert.equal(labels.length, expected.length);
  let equal = 0;
  for (let i = 0; i < labels.length; i++) equal += labels[i] === expected[i] ? 1 : 0;
  const adapter = await page.textContent('#adapter');
  console.log(`# page (${adapter}), ${basename(file)}: ${equal} / ${labels.length} labels equal the CLI's`);
  assert.equal(equal, labels.length, `${labels.length - equal} labels differ`);
  assert.ok(await page.isVisible('#download'));
}

/** Drops a bad file: the error names it and the problem; no labels are offered. */
async function dropBad(page, file, reason) {
  await page.evaluate(() => (document.body.dataset.state = 'dropping'));
  await page.setInputFiles('#file', file);
  await page.waitForFunction(() => document.body.dataset.state === 'error', null, { timeout: 60_000 });
  assert.match(await page.textContent('#error'), reason);
  assert.ok(!(await page.isVisible('#download')));
}

test(`the installed binary's site segments the sample picked as it opens, its sample button and a PCD file like fidnet segment (${HEIGHT}x${WIDTH}) and reports bad files (then labels a good one) and a bad plan`, { skip, timeout: 1_800_000 }, async () => {
  const { chromium } = await import('playwright-core');
  const work = tempDir();
  const site = installedSite(work);
  const fromRoot = join(work, 'site-from-root');
  fidnet(['web', '--out', fromRoot, '--size', `${HEIGHT}x${WIDTH}`]);
  assert.deepEqual(fileList(site), fileList(fromRoot), 'the installed binary\'s site has the files of the one written from the repository root');
  assert.ok(readFileSync(join(site, 'sample.bin')).equals(readFileSync(SAMPLE)), 'the installed binary\'s site offers the bundled sample');
  // The same site with a field removed from the plan.
  const spoiled = join(work, 'site-spoiled');
  cpSync(site, spoiled, { recursive: true });
  const planFile = `plan-${HEIGHT}x${WIDTH}.json`;
  const plan = JSON.parse(readFileSync(join(spoiled, planFile), 'utf8'));
  const pass = plan.variants[0].frame.findIndex((/** @type {{op: string}} */ s) => s.op === 'pass');
  for (const v of plan.variants) delete v.frame[pass].dispatches[0].workgroups;
  writeFileSync(join(spoiled, planFile), JSON.stringify(plan));
  const expected = cliLabels(SAMPLE, join(work, 'labels'));
  const cloud = join(work, 'sample.pcd');
  writeFileSync(cloud, pcd(parseScan(readFileSync(SAMPLE).buffer.slice(0), 'x.bin').points));
  const expectedPcd = cliLabels(cloud, join(work, 'labels-pcd'));
  const bad = join(work, 'truncated.bin');
  writeFileSync(bad, Buffer.alloc(1001));
  const badPcd = join(work, 'broken.pcd');
  writeFileSync(badPcd, 'VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 100\nDATA binary\n' + 'x'.repeat(24));
  const server = await serve(site);
  const spoiledServer = await serve(spoiled);
  const browser = await chromium.launch({ executablePath: CHROMIUM, args: CHROMIUM_ARGS, headless: true });
  try {
    // The plan is validated before any kernel compiles: the page shows the missing field.
    const refused = await browser.newPage();
    await refused.goto(`${spoiledServer.url}/index.html`);
    assert.equal(await settle(refused), 'error');
    assert.ok(await refused.isVisible('#error'), 'the error is shown');
    assert.equal(await refused.textContent('#error'), `${planFile}: plan.variants[0].frame[${pass}].dispatches[0].workgroups: missing`);
    await refused.close();
    const page = await browser.newPage();
    const logs = [];
    page.on('console', (m) => logs.push(m.text()));
    await page.goto(`${server.url}/index.html`);
    // A file picked the moment the page opens waits for WebGPU (the page says so) and is then labelled.
    await page.setInputFiles('#file', SAMPLE);
    const waiting = await page.textContent('#status');
    assert.match(waiting ?? '', /000000\.bin will be segmented once WebGPU is ready \(.+\)…/);
    assert.match(await page.textContent('#adapter') ?? '', /starting WebGPU|preparing WebGPU: /);
    await shot(page, 'waiting');
    await page.waitForFunction(() => ['done', 'error'].includes(document.body.dataset.state ?? ''), null, { timeout: 600_000 });
    assert.equal(await page.evaluate(() => document.body.dataset.state), 'done', await page.textContent('#error') ?? '');
    assertSame(await page.evaluate(() => Array.from(/** @type {any} */ (window).fidnet.labels)), expected, 'the file picked at once');
    await shot(page, 'picked-at-once');
    await sampleAndCompare(page, expected);
    await dropAndCompare(page, cloud, expectedPcd);
    await dropBad(page, bad, /truncated\.bin: size 1001 bytes is not a multiple of 16 bytes/);
    await shot(page, 'bad-file');
    await dropBad(page, badPcd, /broken\.pcd: the data is truncated: 100 points × 12 bytes per point are declared, but only 24 bytes/);
    // After an error the next good file is labelled.
    await dropAndCompare(page, cloud, expectedPcd);
    await shot(page, 'good-after-error');
  } finally {
    await browser.close();
    server.close();
    spoiledServer.close();
  }
});
