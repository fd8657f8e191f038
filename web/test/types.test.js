// tsc (the lockfile's typescript) checks every web module (web/tsconfig.json: strict, @ts-check), and
// src/fidnet.d.ts, the public module's declarations, is what tsc derives from fidnet.js's JSDoc now, and
// src/plan.d.ts (the plan's types fidnet.js uses) is what scripts/plan_types.js derives from the JSON
// Schema the fidnet binary writes from its Rust structs.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT, tempDir, fidnet } from './helpers.js';
import { planDeclarations } from '../scripts/plan_types.js';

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

test('src/plan.d.ts is what scripts/plan_types.js derives from the schema `fidnet web --schema` writes', () => {
  const schemaFile = join(tempDir('fidnet-schema-'), 'plan.schema.json');
  fidnet(['web', '--schema', schemaFile]);
  const schema = JSON.parse(readFileSync(schemaFile, 'utf8'));
  const committed = readFileSync(join(WEB, 'src', 'plan.d.ts'), 'utf8');
  assert.ok(planDeclarations(schema) === committed,
    'web/src/plan.d.ts is stale: regenerate it with `fidnet web --schema /tmp/s.json && node web/scripts/plan_types.js /tmp/s.json > web/src/plan.d.ts`');
  // A field the Rust structs drop is a type error in the runtime, not a silent undefined.
  delete schema.$defs.Dispatch.properties.bindGroup;
  assert.ok(!planDeclarations(schema).includes('bindGroup: number'));
});

test('plan_types.js refuses a schema construct it does not read', () => {
  assert.throws(() => planDeclarations({ type: 'object', properties: { a: { type: 'tuple' } } }), /#\/properties\/a: schema type "tuple"/);
});
