// tsc (the lockfile's typescript) checks every web module (web/tsconfig.json: strict, @ts-check), and
// src/fidnet.d.ts, the public module's declarations, is what tsc derives from fidnet.js's JSDoc now.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT, tempDir } from './helpers.js';

const WEB = join(ROOT, 'web');
const TSC = join(WEB, 'node_modules', 'typescript', 'bin', 'tsc');

/** Runs tsc with `args` in web/; its output on failure. */
function tsc(/** @type {string[]} */ args) {
  try {
    execFileSync(process.execPath, [TSC, ...args], { cwd: WEB, encoding: 'utf8' });
    return '';
  } catch (e) {
    const err = /** @type {{stdout?: string, stderr?: string, message: string}} */ (e);
    return err.stdout || err.stderr || err.message;
  }
}

test('tsc --noEmit finds no type error in the web modules', () => {
  assert.equal(tsc(['--noEmit', '-p', '.']), '');
});

test('src/fidnet.d.ts is the declarations tsc derives from fidnet.js', () => {
  const out = tempDir('fidnet-dts-');
  assert.equal(tsc(['-p', '.', '--noEmit', 'false', '--declaration', '--emitDeclarationOnly', '--outDir', out]), '');
  const derived = readFileSync(join(out, 'src', 'fidnet.d.ts'), 'utf8');
  const committed = readFileSync(join(WEB, 'src', 'fidnet.d.ts'), 'utf8');
  assert.ok(derived === committed,
    'web/src/fidnet.d.ts is stale: regenerate it with `npx tsc -p . --noEmit false --declaration --emitDeclarationOnly --outDir /tmp/d && cp /tmp/d/src/fidnet.d.ts src/` in web/');
});
