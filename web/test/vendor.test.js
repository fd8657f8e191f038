// The three.js files committed under web/vendor/three (which `fidnet web` embeds, so that an installed
// binary writes the whole site) are the npm package's, byte for byte, and that package is the one the
// lockfile pins (`npm ci` has checked its integrity against package-lock.json).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT } from './helpers.js';

const WEB = join(ROOT, 'web');
const THREE = join(WEB, 'node_modules', 'three');
const VENDOR = join(WEB, 'vendor', 'three');
const json = (/** @type {string} */ p) => JSON.parse(readFileSync(p, 'utf8'));

test('the vendored three.js files equal the lockfile\'s three package', () => {
  const lock = json(join(WEB, 'package-lock.json'));
  const pinned = lock.packages['node_modules/three'];
  assert.ok(pinned?.integrity, 'package-lock.json pins three with an integrity hash');
  assert.equal(json(join(THREE, 'package.json')).version, pinned.version, 'the installed three is the lockfile\'s (run npm ci)');
  assert.equal(json(join(WEB, 'package.json')).dependencies.three, pinned.version);
  const readme = readFileSync(join(VENDOR, 'README.md'), 'utf8');
  assert.ok(readme.includes(`three@${pinned.version}`), `web/vendor/three/README.md names three@${pinned.version}`);
  for (const [from, to] of [
    ['build/three.module.js', 'three.module.js'],
    ['build/three.core.js', 'three.core.js'],
    ['examples/jsm/controls/OrbitControls.js', 'OrbitControls.js'],
    ['LICENSE', 'LICENSE'],
  ]) {
    assert.ok(readFileSync(join(THREE, from)).equals(readFileSync(join(VENDOR, to))), `web/vendor/three/${to} differs from three@${pinned.version}'s ${from}`);
  }
});
