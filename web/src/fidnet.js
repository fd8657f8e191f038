// @ts-check
// fidnet's browser runtime: replays a frame plan written by `fidnet web` (src/gpu/export/) on
// WebGPU. No Rust and no build step: the plan holds every kernel's WGSL, its overrides and explicit
// bind-group layout, the buffer table, and the frame's steps in the order native fidnet dispatches them.
//
//   import { load } from './fidnet.js';
//   const fidnet = await load({ base: './' });        // pipelines and bind groups made once
//   const labels = await fidnet.segment(points);      // Float32Array x,y,z,i → Uint32Array .label ids
//
//   const { labels, logits } = await fidnet.segment(points, { logits: true }); // + [20][H][W] f32
//
// Runs on `navigator.gpu` or any object with the same interface (Dawn for Node.js's `create()`).
//
// Every plan is validated on load against the site's plan.schema.json, which `fidnet web` derives from
// the Rust structs the plan is serialised from (src/gpu/export/); the format version is the schema's
// `properties.version.const`, not a copy here. The plan's typedefs (for tsc, web/tsconfig.json) are
// derived from the same schema (web/src/plan.d.ts); the schema is what a plan is checked against.

import { FidnetError } from './scan.js';
import { validate } from './schema.js';

/** @typedef {import('./schema.js').Schema} Schema */

/**
 * The site's index (`plans.json`).
 * @typedef {object} SiteIndex
 * @property {string} format `fidnet-site`
 * @property {number} version the format version (the schema's)
 * @property {Size} default the image size the page starts with
 * @property {PlanEntry[]} plans one per image size
 * @property {string} weights the weights the plans were made from
 * @property {number} maxPoints most points of a scan
 * @property {string | null} sample the sample scan's file
 * @property {{name: string, id: number, rgb: number[]}[]} classes learning classes
 * @property {string} [schema] the plans' JSON Schema file (default `plan.schema.json`)
 */
/** @typedef {{height: number, width: number}} Size */
/** @typedef {{height: number, width: number, plan: string, data: string}} PlanEntry */

// The plan's types are derived from its JSON Schema (web/src/plan.d.ts, by web/scripts/plan_types.js).
/** @typedef {import('./plan').Plan} Plan */
/** @typedef {import('./plan').Variant} Variant */
/** @typedef {import('./plan').KernelJson} KernelJson */
/** @typedef {import('./plan').Step} Step */
/** @typedef {import('./plan').Dispatch} Dispatch */
/** @typedef {import('./plan').WorkgroupsJson} Workgroups */
/** @typedef {import('./plan').At} At */
/** @typedef {import('./plan').Output} Output */
/**
 * What `load` takes.
 * @typedef {object} LoadOptions
 * @property {string} [base] the site's URL prefix (default `./`)
 * @property {GPU} [gpu] `navigator.gpu` or Dawn for Node.js's
 * @property {(path: string) => Promise<ArrayBuffer>} [read] reads a file instead of `fetch`
 * @property {string} [variant] a variant by name instead of the first eligible one
 * @property {(p: Progress) => void} [onProgress] told what preparing a frame has done so far
 */
/**
 * How far preparing a frame has come: `stage` is `plan` (fetching and validating it), `data`
 * (fetching the weights), `kernels` (compiling: `done` of `total`) or `ready`.
 * @typedef {{stage: 'plan' | 'data' | 'kernels' | 'ready', done: number, total: number}} Progress
 */
/**
 * @typedef {{wall: number, source: string, stages: Record<string, number>}} Timings
 */

/**
 * The format version a plan schema fixes (`properties.version.const`).
 * @param {Schema} schema
 * @returns {number}
 */
export function formatVersion(schema) {
  const v = schema.properties?.version?.const;
  if (typeof v !== 'number') throw new FidnetError('the plan schema fixes no format version (properties.version.const)', 'load');
  return v;
}

/**
 * Checks a plan against the site's schema; the error names the field, e.g.
 * `plan-64x512.json: plan.variants[0].frame[3].dispatches[0].workgroups: missing`.
 * @param {Schema} schema
 * @param {unknown} plan
 * @param {string} file the plan's file name, for the message
 * @returns {Plan}
 */
export function validatePlan(schema, plan, file) {
  const problem = validate(schema, plan, 'plan');
  if (problem) throw new FidnetError(`${file}: ${problem}`, 'load');
  return /** @type {Plan} */ (plan);
}

export { FidnetError, parseScan, scanFormat, MAX_SCAN_BYTES, MAX_SCAN_POINTS, MAX_ABS_INTENSITY } from './scan.js';

/** Optional WebGPU features the kernels use where the adapter has them. */
export const WANTED_FEATURES = ['shader-f16', 'subgroups', 'timestamp-query'];

/**
 * A device on `adapter` with the adapter's own limits and the wanted features it has (as native
 * fidnet's `GpuContext::from_adapter`).
 * @param {GPUAdapter} adapter
 * @param {string[]} [wanted]
 * @returns {Promise<{device: GPUDevice, features: Set<string>}>}
 */
export async function openDevice(adapter, wanted = WANTED_FEATURES) {
  const requiredFeatures = /** @type {GPUFeatureName[]} */ (wanted.filter((f) => adapter.features.has(f)));
  /** @type {Record<string, number>} */
  const requiredLimits = {};
  const limits = /** @type {Record<string, unknown>} */ (/** @type {unknown} */ (adapter.limits));
  for (const key in adapter.limits) {
    const v = limits[key];
    if (typeof v === 'number') requiredLimits[key] = v;
  }
  const device = await adapter.requestDevice({ requiredFeatures, requiredLimits, label: 'fidnet' });
  return { device, features: new Set(requiredFeatures) };
}

/**
 * A compiled kernel: its pipeline and explicit bind-group layout, or the compiler's messages.
 * @typedef {{pipeline: GPUComputePipeline, layout: GPUBindGroupLayout, error?: undefined} | {pipeline?: undefined, layout?: undefined, error: string}} KernelPipeline
 */

/**
 * A compute pipeline of one exported kernel (`{source, entry, constants, layout}`), with its explicit
 * bind-group layout; `error` holds the compiler's messages when it fails.
 * @param {GPUDevice} device
 * @param {KernelJson} kernel
 * @returns {Promise<KernelPipeline>}
 */
export async function createKernelPipeline(device, kernel) {
  device.pushErrorScope('validation');
  const module = device.createShaderModule({ code: kernel.source, label: kernel.label });
  const layout = device.createBindGroupLayout({
    label: kernel.label,
    entries: kernel.layout.map(({ binding, type }) => ({
      binding,
      visibility: GPUShaderStage.COMPUTE,
      buffer: { type },
    })),
  });
  let pipeline;
  let error;
  try {
    // Synchronous creation: Dawn for Node.js 0.6 aborts the process in createComputePipelineAsync on
    // this workplace's Linux; errors arrive through the error scope either way.
    pipeline = device.createComputePipeline({
      label: kernel.label,
      layout: device.createPipelineLayout({ bindGroupLayouts: [layout] }),
      compute: { module, entryPoint: kernel.entry, constants: kernel.constants },
    });
  } catch (e) {
    error = e instanceof Error ? e.message : String(e);
  }
  const scoped = await device.popErrorScope();
  if (scoped) error = (error ? error + '\n' : '') + scoped.message;
  if (error || !pipeline) {
    const info = await module.getCompilationInfo();
    const msgs = info.messages.map((m) => `${m.type} ${m.lineNum}:${m.linePos} ${m.message}`);
    return { error: [error ?? 'no pipeline', ...msgs].join('\n') };
  }
  return { pipeline, layout };
}

/**
 * Whether `variant` may run on this device: every feature it requires is there, and a variant built for
 * subgroups of size S needs a device whose subgroup size is fixed at S (native `fixed_subgroup_of`).
 * @param {Pick<Variant, 'requires' | 'subgroupSize'>} variant
 * @param {Set<string>} features
 * @param {{subgroupMinSize?: number, subgroupMaxSize?: number}} [info] the adapter's info
 * @returns {boolean}
 */
export function eligible(variant, features, info) {
  if (!variant.requires.every((f) => features.has(f))) return false;
  if (variant.subgroupSize == null) return true;
  const min = info?.subgroupMinSize;
  const max = info?.subgroupMaxSize;
  return min === max && min === variant.subgroupSize;
}

/**
 * The variant to run: the first of the plan's (most capable first, as exported) that is
 * {@link eligible} on this device, so core WebGPU (`f32`) is the fallback every device takes.
 * @template {Pick<Variant, 'requires' | 'subgroupSize'>} V
 * @param {V[]} variants
 * @param {Set<string>} features
 * @param {{subgroupMinSize?: number, subgroupMaxSize?: number}} [info]
 * @returns {V | undefined}
 */
export function chooseVariant(variants, features, info) {
  return variants.find((v) => eligible(v, features, info));
}

/**
 * Workgroup counts of a dispatch for `n` points: fixed `[x, y, z]`, or `{perPoint: {invocations,
 * group, maxX}}` folded by native fidnet's one grid rule: g = ⌈n·invocations / group⌉ workgroups,
 * x = min(g, maxX), y = ⌈g / x⌉ (at least one each).
 * @param {Workgroups} w
 * @param {number} n points of the frame
 * @returns {number[]}
 */
export function workgroups(w, n) {
  if (Array.isArray(w)) return w;
  const { invocations, group, maxX } = w.perPoint;
  const g = Math.max(1, Math.ceil((n * invocations) / group));
  const x = Math.min(g, maxX);
  return [x, Math.ceil(g / x), 1];
}

/**
 * Fetches JSON or bytes by URL (browser `fetch`, or a `read(path)` the host passes, e.g. Node's fs).
 * @overload
 * @param {string} url
 * @param {'json'} kind
 * @param {LoadOptions['read']} read
 * @returns {Promise<unknown>}
 */
/**
 * @overload
 * @param {string} url
 * @param {'bytes'} kind
 * @param {LoadOptions['read']} read
 * @returns {Promise<ArrayBuffer>}
 */
/**
 * @param {string} url
 * @param {'json' | 'bytes'} kind
 * @param {LoadOptions['read']} read
 * @returns {Promise<unknown>}
 */
async function fetchAs(url, kind, read) {
  if (read) {
    const buf = await read(url);
    return kind === 'json' ? JSON.parse(new TextDecoder().decode(buf)) : buf;
  }
  const r = await fetch(url);
  if (!r.ok) throw new FidnetError(`${url}: HTTP ${r.status}`, 'load');
  return kind === 'json' ? r.json() : r.arrayBuffer();
}

/**
 * Loads the site's plans (`plans.json`: one entry per image size) and prepares the one for the default
 * size: the device, every pipeline and bind group, the weights uploaded.
 * @param {LoadOptions} [opts]
 * @returns {Promise<Runtime>}
 */
export async function load(opts = {}) {
  const gpu = opts.gpu ?? globalThis.navigator?.gpu;
  if (!gpu) {
    throw new FidnetError(
      'WebGPU is not available in this browser (navigator.gpu is missing): use a current Chrome or Edge, ' +
        'Safari 26, or Firefox 141+ on Windows, or enable WebGPU in the browser settings',
      'webgpu',
    );
  }
  const adapter = await gpu.requestAdapter({ powerPreference: 'high-performance' });
  if (!adapter) throw new FidnetError('WebGPU found no adapter (navigator.gpu.requestAdapter() gave null)', 'webgpu');
  const base = opts.base ?? './';
  const index = /** @type {SiteIndex} */ (await fetchAs(base + 'plans.json', 'json', opts.read));
  const schemaFile = index.schema ?? 'plan.schema.json';
  const schema = /** @type {Schema} */ (await fetchAs(base + schemaFile, 'json', opts.read));
  const version = formatVersion(schema);
  if (index.format !== 'fidnet-site' || index.version !== version) {
    throw new FidnetError(`plans.json: format ${index.format} v${index.version}, its ${schemaFile} is v${version}`, 'load');
  }
  const { device, features } = await openDevice(adapter);
  device.lost?.then?.((i) => console.warn?.(`fidnet: WebGPU device lost: ${i.message}`));
  const runtime = new Runtime(adapter, device, features, index, schema, base, opts);
  await runtime.prepare(index.default);
  return runtime;
}

/** A loaded site: a device, the weights and the prepared frames per image size. */
export class Runtime {
  /**
   * @param {GPUAdapter} adapter
   * @param {GPUDevice} device
   * @param {Set<string>} features
   * @param {SiteIndex} index
   * @param {Schema} schema the plans' schema
   * @param {string} base
   * @param {LoadOptions} opts
   */
  constructor(adapter, device, features, index, schema, base, opts) {
    this.adapter = adapter;
    this.device = device;
    this.features = features;
    this.index = index;
    this.schema = schema;
    /** SemanticKITTI id (the `.label` value) of each learning class. */
    this.ids = Uint32Array.from(index.classes.map((c) => c.id));
    this.base = base;
    this.opts = opts;
    /** @type {Map<string, Frame>} */
    this.frames = new Map();
    const info = adapter.info ?? {};
    this.adapterName = [info.vendor, info.architecture, info.device, info.description].filter(Boolean).join(' ') || 'unknown adapter';
  }

  /**
   * The plan entry of `{height, width}` (the default size when absent).
   * @param {Size} [size]
   * @returns {PlanEntry}
   */
  entry(size) {
    const want = size ?? this.index.default;
    const e = this.index.plans.find((p) => p.height === want.height && p.width === want.width);
    if (!e) {
      const have = this.index.plans.map((p) => `${p.height}×${p.width}`).join(', ');
      throw new FidnetError(`no plan for a ${want.height}×${want.width} image (this site has ${have}; fidnet web --size adds one)`, 'size');
    }
    return e;
  }

  /**
   * Prepares (once) the frame for `size`: pipelines, buffers, bind groups.
   * @param {Size} [size]
   * @returns {Promise<Frame>}
   */
  async prepare(size) {
    const e = this.entry(size);
    const key = `${e.height}x${e.width}`;
    if (!this.frames.has(key)) {
      const progress = this.opts.onProgress ?? (() => {});
      progress({ stage: 'plan', done: 0, total: 1 });
      const plan = validatePlan(this.schema, await fetchAs(this.base + e.plan, 'json', this.opts.read), e.plan);
      const variant = this.opts.variant
        ? plan.variants.find((v) => v.name === this.opts.variant)
        : chooseVariant(plan.variants, this.features, this.adapter.info);
      if (!variant) throw new FidnetError(`${e.plan}: no variant runs on this adapter`, 'webgpu');
      progress({ stage: 'data', done: 0, total: 1 });
      const data = await fetchAs(this.base + e.data, 'bytes', this.opts.read);
      if (data.byteLength !== plan.dataBytes) throw new FidnetError(`${e.data}: ${data.byteLength} bytes, the plan expects ${plan.dataBytes}`, 'load');
      this.frames.set(key, await Frame.create(this.device, this.features, plan, variant, data, progress));
      progress({ stage: 'ready', done: 1, total: 1 });
    }
    return /** @type {Frame} */ (this.frames.get(key));
  }

  /**
   * Labels every point with `logits: true`: the labels and the logits, planar [classes][H][W] f32 over
   * every pixel (empty ones too), as `fidnet segment --save-logits` writes them.
   * @overload
   * @param {Float32Array} points x, y, z, intensity per point
   * @param {{height?: number, width?: number, logits: true}} options the image size (default: the site's)
   * @returns {Promise<{labels: Uint32Array, logits: Float32Array}>}
   */
  /**
   * Labels every point: SemanticKITTI ids as a `.label` file holds them.
   * @overload
   * @param {Float32Array} points x, y, z, intensity per point
   * @param {{height?: number, width?: number, logits?: false}} [options] the image size (default: the site's)
   * @returns {Promise<Uint32Array>}
   */
  /**
   * @param {Float32Array} points
   * @param {{height?: number, width?: number, logits?: boolean}} [options]
   * @returns {Promise<Uint32Array | {labels: Uint32Array, logits: Float32Array}>}
   */
  async segment(points, options = {}) {
    const size = options.height || options.width
      ? { height: options.height ?? this.index.default.height, width: options.width ?? this.index.default.width }
      : undefined;
    const frame = await this.prepare(size);
    const classes = await frame.run(points);
    const labels = classes.map((c) => this.ids[c] ?? 0);
    return options.logits ? { labels, logits: await frame.readLogits() } : labels;
  }

  /**
   * The last frame's pixel labels (learning classes, H×W) and range image (H×W metres, -1 = empty).
   * @param {Size} [size]
   */
  async images(size) {
    const frame = await this.prepare(size);
    return frame.readImages();
  }
}

/** One prepared frame: buffers, pipelines and bind groups made once, one command buffer per run. */
export class Frame {
  /**
   * @param {GPUDevice} device
   * @param {Plan} plan
   * @param {Variant} variant
   * @param {KernelPipeline[]} kernels compiled, in the variant's order
   */
  constructor(device, plan, variant, kernels) {
    this.device = device;
    this.plan = plan;
    this.variant = variant;
    this.maxPoints = variant.maxPoints;
    this.kernels = kernels;
    /** @type {GPUBuffer[]} */
    this.buffers = [];
    /** @type {GPUBindGroup[]} */
    this.bindGroups = [];
    this.readback = device.createBuffer({ label: 'fidnet labels readback', size: Math.max(4, this.maxPoints * 4 + 4), usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    /** @type {GPUQuerySet | null} */
    this.querySet = null;
    /** @type {GPUBuffer | null} */
    this.resolve = null;
    /** @type {GPUBuffer | null} */
    this.stamps = null;
    this.output = variant.output;
    /** Milliseconds per stage of the last run (GPU timestamps where available, else wall clock). @type {Timings | null} */
    this.timings = null;
  }

  /**
   * Compiles the variant's kernels, creates its buffers (uploading their initial contents from
   * `weights`, the plan's data file) and bind groups.
   * @param {GPUDevice} device
   * @param {Set<string>} features
   * @param {Plan} plan
   * @param {Variant} variant
   * @param {ArrayBuffer} weights
   * @param {(p: Progress) => void} [progress] told after each kernel compiled
   * @returns {Promise<Frame>}
   */
  static async create(device, features, plan, variant, weights, progress = () => {}) {
    /** @type {KernelPipeline[]} */
    const kernels = [];
    const total = variant.kernels.length;
    for (const k of variant.kernels) {
      progress({ stage: 'kernels', done: kernels.length, total });
      const r = await createKernelPipeline(device, k);
      if (r.error !== undefined) throw new FidnetError(`compiling ${k.label}: ${r.error}`, 'webgpu');
      kernels.push(r);
    }
    const f = new Frame(device, plan, variant, kernels);
    f.buffers = variant.buffers.map((b) => {
      const buffer = device.createBuffer({
        label: b.label,
        size: Math.max(4, Math.ceil(b.size / 4) * 4),
        usage: b.usage,
        mappedAtCreation: !!b.init,
      });
      if (b.init) {
        const dst = new Uint8Array(buffer.getMappedRange());
        dst.set(new Uint8Array(weights, b.init.offset, b.init.size));
        buffer.unmap();
      }
      return buffer;
    });
    f.bindGroups = variant.bindGroups.map((g) =>
      device.createBindGroup({
        label: variant.kernels[g.kernel].label,
        layout: /** @type {GPUBindGroupLayout} */ (kernels[g.kernel].layout),
        entries: g.entries.map(({ binding, buffer, offset, size }) => ({
          binding,
          resource: { buffer: f.buffers[buffer], offset, size },
        })),
      }),
    );
    const passes = variant.frame.filter((s) => s.op === 'pass').length;
    if (features.has('timestamp-query') && passes > 0) {
      f.querySet = device.createQuerySet({ type: 'timestamp', count: passes * 2 });
      f.resolve = device.createBuffer({ size: passes * 16, usage: GPUBufferUsage.QUERY_RESOLVE | GPUBufferUsage.COPY_SRC });
      f.stamps = device.createBuffer({ size: passes * 16, usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    }
    return f;
  }

  /**
   * Replays the frame on `points` and reads the learning class of every point back.
   * @param {Float32Array} points x, y, z, intensity per point
   * @returns {Promise<Uint32Array>}
   */
  async run(points) {
    if (!(points instanceof Float32Array) || points.length % 4 !== 0) {
      throw new FidnetError('points must be a Float32Array of x, y, z, intensity per point', 'input');
    }
    const n = points.length / 4;
    if (n === 0) throw new FidnetError('the scan contains no points', 'input');
    if (n > this.maxPoints) throw new FidnetError(`${n} points exceed this plan's capacity of ${this.maxPoints} (fidnet web --max-points)`, 'limit');
    const t0 = performance.now();
    const q = this.device.queue;
    const enc = this.device.createCommandEncoder({ label: 'fidnet frame' });
    /** @type {string[]} */
    const stages = [];
    for (const step of this.variant.frame) this.record(enc, q, step, points, n, stages);
    const labelsBytes = n * 4;
    enc.copyBufferToBuffer(this.buffers[this.output.labels.buffer], this.output.labels.offset, this.readback, 0, labelsBytes);
    const flag = this.output.nonFinite;
    if (flag) enc.copyBufferToBuffer(this.buffers[flag.buffer], flag.offset, this.readback, labelsBytes, 4);
    if (this.querySet && this.resolve && this.stamps) {
      enc.resolveQuerySet(this.querySet, 0, stages.length * 2, this.resolve, 0);
      enc.copyBufferToBuffer(this.resolve, 0, this.stamps, 0, stages.length * 16);
    }
    q.submit([enc.finish()]);
    await this.readback.mapAsync(GPUMapMode.READ, 0, labelsBytes + 4);
    const all = new Uint32Array(this.readback.getMappedRange(0, labelsBytes + 4).slice(0));
    this.readback.unmap();
    const wall = performance.now() - t0;
    if (flag && all[n] !== 0) {
      throw new FidnetError('the network produced non-finite logits (NaN or infinity); no labels written', 'nonfinite');
    }
    this.timings = await this.readTimings(stages, wall);
    return all.subarray(0, n);
  }

  /**
   * Records one plan step: queue writes of the frame's data, a compute pass, a copy or a clear.
   * @param {GPUCommandEncoder} enc
   * @param {GPUQueue} q
   * @param {Step} step
   * @param {Float32Array} points
   * @param {number} n points
   * @param {string[]} stages the passes' stages so far (timestamp query pairs)
   */
  record(enc, q, step, points, n, stages) {
    switch (step.op) {
      case 'write':
        if (step.value === 'points') q.writeBuffer(this.buffers[step.buffer], step.offset, points.buffer, points.byteOffset, n * 16);
        else if (step.value === 'pointCount') q.writeBuffer(this.buffers[step.buffer], step.offset, Uint32Array.of(n));
        else q.writeBuffer(this.buffers[step.buffer], step.offset, Uint8Array.from(step.bytes ?? []));
        break;
      case 'pass': {
        const i = stages.length;
        stages.push(step.label);
        /** @type {GPUComputePassDescriptor} */
        const desc = { label: step.label };
        if (this.querySet) desc.timestampWrites = { querySet: this.querySet, beginningOfPassWriteIndex: 2 * i, endOfPassWriteIndex: 2 * i + 1 };
        const pass = enc.beginComputePass(desc);
        for (const d of step.dispatches) {
          pass.setPipeline(/** @type {GPUComputePipeline} */ (this.kernels[d.kernel].pipeline));
          pass.setBindGroup(0, this.bindGroups[d.bindGroup]);
          const [x, y, z] = workgroups(d.workgroups, n);
          pass.dispatchWorkgroups(x, y, z);
        }
        pass.end();
        break;
      }
      case 'copy': {
        const size = step.size + n * (step.perPoint ?? 0);
        if (size > 0) enc.copyBufferToBuffer(this.buffers[step.src], step.srcOffset, this.buffers[step.dst], step.dstOffset, size);
        break;
      }
      case 'clear':
        enc.clearBuffer(this.buffers[step.buffer], step.offset, step.size);
        break;
      default:
        throw new FidnetError(`plan step ${/** @type {{op: string}} */ (step).op} unknown to this runtime`, 'load');
    }
  }

  /**
   * Reads the pixel labels and the range image of the last frame.
   * @returns {Promise<{height: number, width: number, labels: Uint32Array, range: Float32Array}>}
   */
  async readImages() {
    const { pixelLabels, range } = this.output;
    const hw = this.plan.height * this.plan.width;
    const staging = this.device.createBuffer({ size: hw * 8, usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    const enc = this.device.createCommandEncoder();
    enc.copyBufferToBuffer(this.buffers[pixelLabels.buffer], pixelLabels.offset, staging, 0, hw * 4);
    enc.copyBufferToBuffer(this.buffers[range.buffer], range.offset, staging, hw * 4, hw * 4);
    this.device.queue.submit([enc.finish()]);
    await staging.mapAsync(GPUMapMode.READ);
    const bytes = staging.getMappedRange().slice(0);
    staging.destroy();
    return { height: this.plan.height, width: this.plan.width, labels: new Uint32Array(bytes, 0, hw), range: new Float32Array(bytes, hw * 4, hw) };
  }

  /**
   * The last frame's logits, planar [classes][H][W] f32 (from the plan's C4HW4 f32 or f16 chunks).
   * @returns {Promise<Float32Array>}
   */
  async readLogits() {
    const { classes, element, chunks } = this.output.logits;
    const hw = this.plan.height * this.plan.width;
    const bytesPer = element === 'f16' ? 2 : 4;
    const sizes = chunks.map((c) => Math.ceil(c.count / 4) * hw * 4 * bytesPer);
    const staging = this.device.createBuffer({ size: sizes.reduce((a, b) => a + b, 0), usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    const enc = this.device.createCommandEncoder({ label: 'fidnet logits' });
    let at = 0;
    chunks.forEach((c, i) => {
      enc.copyBufferToBuffer(this.buffers[c.buffer], c.offset, staging, at, sizes[i]);
      at += sizes[i];
    });
    this.device.queue.submit([enc.finish()]);
    await staging.mapAsync(GPUMapMode.READ);
    const bytes = staging.getMappedRange().slice(0);
    staging.destroy();
    const out = new Float32Array(classes * hw);
    at = 0;
    chunks.forEach((c, i) => {
      const raw = element === 'f16' ? halves(new Uint16Array(bytes, at, sizes[i] / 2)) : new Float32Array(bytes, at, sizes[i] / 4);
      unblock(raw, c.c0, c.count, hw, out);
      at += sizes[i];
    });
    return out;
  }

  /**
   * Per-stage milliseconds: summed pass timestamps by stage, or the wall clock of the whole frame.
   * @param {string[]} stages
   * @param {number} wall
   * @returns {Promise<Timings>}
   */
  async readTimings(stages, wall) {
    /** @type {Timings} */
    const out = { wall, source: 'wall clock', stages: {} };
    if (!this.querySet || !this.stamps || stages.length === 0) return out;
    await this.stamps.mapAsync(GPUMapMode.READ, 0, stages.length * 16);
    const t = new BigInt64Array(this.stamps.getMappedRange(0, stages.length * 16).slice(0));
    this.stamps.unmap();
    stages.forEach((s, i) => {
      const ms = Number(t[2 * i + 1] - t[2 * i]) / 1e6;
      out.stages[s] = (out.stages[s] ?? 0) + (ms > 0 ? ms : 0);
    });
    out.source = 'timestamp queries';
    return out;
  }
}

/**
 * C4HW4 (`[c/4][pixel][c%4]`) channels c0 … c0+count-1 into planar `out` ([channel][pixel]).
 * @param {ArrayLike<number>} blocked
 * @param {number} c0
 * @param {number} count
 * @param {number} hw pixels
 * @param {Float32Array} out
 */
export function unblock(blocked, c0, count, hw, out) {
  for (let c = 0; c < count; c++) {
    const [b, j] = [c >> 2, c & 3];
    for (let p = 0; p < hw; p++) out[(c0 + c) * hw + p] = blocked[(b * hw + p) * 4 + j];
  }
}

/**
 * IEEE binary16 bit patterns as numbers.
 * @param {Uint16Array} u16
 * @returns {Float32Array}
 */
export function halves(u16) {
  return Float32Array.from(u16, (h) => {
    const e = (h >> 10) & 31;
    const m = h & 1023;
    const v = e === 0 ? m * 2 ** -24 : e === 31 ? (m ? NaN : Infinity) : (1 + m / 1024) * 2 ** (e - 15);
    return h & 0x8000 ? -v : v;
  });
}

/** @type {Promise<Runtime> | null} */
let current = null;

/**
 * Loads the site once (see {@link load}) and labels `points`; `window.fidnet.segment` on the page.
 * @param {Float32Array} points x, y, z, intensity per point (a KITTI .bin's bytes)
 * @param {{height?: number, width?: number, load?: LoadOptions}} [options] the image size; `load`:
 *   how the site is loaded the first time
 * @returns {Promise<Uint32Array>} SemanticKITTI ids, one per point
 */
export async function segment(points, options = {}) {
  current ??= load(options.load ?? {});
  const { height, width } = options;
  return (await current).segment(points, { height, width });
}
