// @ts-check
// A small JSON Schema validator: the subset that `fidnet web`'s plan.schema.json uses (derived by
// schemars from the serde structs of src/gpu/export/): $ref into $defs, type, const, enum, required,
// properties, items, prefixItems, minItems/maxItems, minimum/maximum, the uintN formats, oneOf/anyOf.
// Keys the schema does not name are allowed (a newer exporter may add fields). The first problem is
// reported with the path of the field, e.g. `plan.variants[0].frame[3].dispatches[0].workgroups: missing`.

/**
 * A JSON Schema object (the keywords this validator reads).
 * @typedef {object} Schema
 * @property {string} [$ref]
 * @property {Record<string, Schema>} [$defs]
 * @property {string | string[]} [type]
 * @property {unknown} [const]
 * @property {unknown[]} [enum]
 * @property {string[]} [required]
 * @property {Record<string, Schema>} [properties]
 * @property {Schema | boolean} [items]
 * @property {Schema[]} [prefixItems]
 * @property {number} [minItems]
 * @property {number} [maxItems]
 * @property {number} [minimum]
 * @property {number} [maximum]
 * @property {string} [format]
 * @property {Schema[]} [oneOf]
 * @property {Schema[]} [anyOf]
 * @property {Schema | boolean} [additionalProperties]
 */

/** Largest value of each unsigned integer format schemars writes. */
const UINT_MAX = { uint8: 255, uint16: 65535, uint32: 4294967295, uint64: Number.MAX_SAFE_INTEGER, uint: Number.MAX_SAFE_INTEGER };

/**
 * The JSON type name of `v` (`integer` for whole numbers, which are also `number`s).
 * @param {unknown} v
 * @returns {string}
 */
function typeOf(v) {
  if (v === null) return 'null';
  if (Array.isArray(v)) return 'array';
  if (typeof v === 'number') return Number.isInteger(v) ? 'integer' : 'number';
  return typeof v;
}

/**
 * Whether `v` is of JSON Schema type `t`.
 * @param {unknown} v
 * @param {string} t
 */
function isType(v, t) {
  const have = typeOf(v);
  return have === t || (t === 'number' && have === 'integer');
}

/**
 * `path.key`, or `path[i]` for an index.
 * @param {string} path
 * @param {string | number} key
 */
function child(path, key) {
  return typeof key === 'number' ? `${path}[${key}]` : `${path}.${key}`;
}

/**
 * A short rendering of a value for messages.
 * @param {unknown} v
 */
function show(v) {
  const s = JSON.stringify(v);
  return s === undefined ? String(v) : s.length > 40 ? s.slice(0, 37) + '...' : s;
}

/**
 * The first problem of `value` against `schema` (`null` when it conforms), as `PATH: problem`.
 * @param {Schema} root the whole schema ($ref targets)
 * @param {Schema | boolean} schema
 * @param {unknown} value
 * @param {string} path
 * @returns {string | null}
 */
function check(root, schema, value, path) {
  if (schema === true || schema === undefined) return null;
  if (schema === false) return `${path}: not allowed`;
  if (schema.$ref) {
    const m = /^#\/\$defs\/(.+)$/.exec(schema.$ref);
    const target = m && root.$defs?.[m[1]];
    if (!target) return `${path}: the schema's reference ${schema.$ref} is not defined`;
    const e = check(root, target, value, path);
    if (e) return e;
  }
  if (schema.type !== undefined) {
    const types = Array.isArray(schema.type) ? schema.type : [schema.type];
    if (!types.some((t) => isType(value, t))) return `${path}: expected ${types.join(' or ')}, found ${typeOf(value)} ${show(value)}`;
  }
  if ('const' in schema && value !== schema.const) return `${path}: expected ${show(schema.const)}, found ${show(value)}`;
  if (schema.enum && !schema.enum.includes(value)) return `${path}: ${show(value)} is none of ${schema.enum.map(show).join(', ')}`;
  if (typeof value === 'number') {
    if (schema.minimum !== undefined && value < schema.minimum) return `${path}: ${value} is below the minimum ${schema.minimum}`;
    if (schema.maximum !== undefined && value > schema.maximum) return `${path}: ${value} is above the maximum ${schema.maximum}`;
    const max = schema.format ? UINT_MAX[/** @type {keyof typeof UINT_MAX} */ (schema.format)] : undefined;
    if (max !== undefined && (value < 0 || value > max)) return `${path}: ${value} is outside ${schema.format}`;
  }
  if (Array.isArray(value)) {
    if (schema.minItems !== undefined && value.length < schema.minItems) return `${path}: ${value.length} items, at least ${schema.minItems} expected`;
    if (schema.maxItems !== undefined && value.length > schema.maxItems) return `${path}: ${value.length} items, at most ${schema.maxItems} expected`;
    const prefix = schema.prefixItems ?? [];
    for (let i = 0; i < value.length; i++) {
      const s = i < prefix.length ? prefix[i] : schema.items;
      if (s === undefined) continue;
      const e = check(root, s, value[i], child(path, i));
      if (e) return e;
    }
  } else if (value !== null && typeof value === 'object') {
    const obj = /** @type {Record<string, unknown>} */ (value);
    for (const key of schema.required ?? []) if (!(key in obj)) return `${child(path, key)}: missing`;
    for (const [key, s] of Object.entries(schema.properties ?? {})) {
      if (!(key in obj)) continue;
      const e = check(root, s, obj[key], child(path, key));
      if (e) return e;
    }
  }
  const alternatives = schema.oneOf ?? schema.anyOf;
  if (alternatives) return checkAlternatives(root, alternatives, value, path);
  return null;
}

/**
 * `value` against alternatives (a tagged or untagged enum): conforming to one is enough. Otherwise the
 * problem reported is the one of the alternative whose tag (a `const` property) the value carries, or
 * else of the one whose type it has, so that the message names the field, not the alternatives.
 * @param {Schema} root
 * @param {Schema[]} alternatives
 * @param {unknown} value
 * @param {string} path
 * @returns {string | null}
 */
function checkAlternatives(root, alternatives, value, path) {
  const errors = [];
  for (const alt of alternatives) {
    const e = check(root, alt, value, path);
    if (!e) return null;
    errors.push(e);
  }
  const resolved = alternatives.map((a) => (a.$ref ? resolve(root, a) : a));
  if (value !== null && typeof value === 'object' && !Array.isArray(value)) {
    const obj = /** @type {Record<string, unknown>} */ (value);
    const tagged = resolved.findIndex((a) =>
      Object.entries(a.properties ?? {}).some(([k, s]) => 'const' in s && obj[k] === s.const));
    if (tagged >= 0) return errors[tagged];
    const tags = resolved.flatMap((a) => Object.entries(a.properties ?? {}).filter(([, s]) => 'const' in s));
    if (tags.length) {
      const key = tags[0][0];
      if (!(key in obj)) return `${child(path, key)}: missing`;
      return `${child(path, key)}: ${show(obj[key])} is none of ${tags.map(([, s]) => show(s.const)).join(', ')}`;
    }
  }
  const typed = resolved.findIndex((a) => a.type !== undefined && [a.type].flat().some((t) => isType(value, t)));
  if (typed >= 0) return errors[typed];
  return `${path}: ${typeOf(value)} ${show(value)} matches none of the ${alternatives.length} forms the schema allows`;
}

/**
 * The definition a `$ref` names (the schema itself when it names none that exists).
 * @param {Schema} root
 * @param {Schema} s
 * @returns {Schema}
 */
function resolve(root, s) {
  const m = /^#\/\$defs\/(.+)$/.exec(s.$ref ?? '');
  return (m && root.$defs?.[m[1]]) || s;
}

/**
 * The first problem of `value` against `schema`, as `NAME.path: problem`, or `null` when it conforms.
 * @param {Schema} schema a JSON Schema (its `$defs` hold the `$ref` targets)
 * @param {unknown} value
 * @param {string} [name] the root's name in messages
 * @returns {string | null}
 */
export function validate(schema, value, name = 'plan') {
  return check(schema, schema, value, name);
}
