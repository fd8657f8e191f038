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
export function formatVersion(schema: Schema): number;
/**
 * Checks a plan against the site's schema; the error names the field, e.g.
 * `plan-64x512.json: plan.variants[0].frame[3].dispatches[0].workgroups: missing`.
 * @param {Schema} schema
 * @param {unknown} plan
 * @param {string} file the plan's file name, for the message
 * @returns {Plan}
 */
export function validatePlan(schema: Schema, plan: unknown, file: string): Plan;
/**
 * A device on `adapter` with the adapter's own limits and the wanted features it has (as native
 * fidnet's `GpuContext::from_adapter`).
 * @param {GPUAdapter} adapter
 * @param {string[]} [wanted]
 * @returns {Promise<{device: GPUDevice, features: Set<string>}>}
 */
export function openDevice(adapter: GPUAdapter, wanted?: string[]): Promise<{
    device: GPUDevice;
    features: Set<string>;
}>;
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
export function createKernelPipeline(device: GPUDevice, kernel: KernelJson): Promise<KernelPipeline>;
/**
 * Whether `variant` may run on this device: every feature it requires is there, and a variant built for
 * subgroups of size S needs a device whose subgroup size is fixed at S (native `fixed_subgroup_of`).
 * @param {Pick<Variant, 'requires' | 'subgroupSize'>} variant
 * @param {Set<string>} features
 * @param {{subgroupMinSize?: number, subgroupMaxSize?: number}} [info] the adapter's info
 * @returns {boolean}
 */
export function eligible(variant: Pick<Variant, "requires" | "subgroupSize">, features: Set<string>, info?: {
    subgroupMinSize?: number;
    subgroupMaxSize?: number;
}): boolean;
/**
 * The variant to run: the first of the plan's (most capable first, as exported) that is
 * {@link eligible} on this device, so core WebGPU (`f32`) is the fallback every device takes.
 * @template {Pick<Variant, 'requires' | 'subgroupSize'>} V
 * @param {V[]} variants
 * @param {Set<string>} features
 * @param {{subgroupMinSize?: number, subgroupMaxSize?: number}} [info]
 * @returns {V | undefined}
 */
export function chooseVariant<V extends Pick<Variant, "requires" | "subgroupSize">>(variants: V[], features: Set<string>, info?: {
    subgroupMinSize?: number;
    subgroupMaxSize?: number;
}): V | undefined;
/**
 * Workgroup counts of a dispatch for `n` points: fixed `[x, y, z]`, or `{perPoint: {invocations,
 * group, maxX}}` folded by native fidnet's one grid rule: g = ⌈n·invocations / group⌉ workgroups,
 * x = min(g, maxX), y = ⌈g / x⌉ (at least one each).
 * @param {Workgroups} w
 * @param {number} n points of the frame
 * @returns {number[]}
 */
export function workgroups(w: Workgroups, n: number): number[];
/**
 * Loads the site's plans (`plans.json`: one entry per image size) and prepares the one for the default
 * size: the device, every pipeline and bind group, the weights uploaded.
 * @param {LoadOptions} [opts]
 * @returns {Promise<Runtime>}
 */
export function load(opts?: LoadOptions): Promise<Runtime>;
/**
 * C4HW4 (`[c/4][pixel][c%4]`) channels c0 … c0+count-1 into planar `out` ([channel][pixel]).
 * @param {ArrayLike<number>} blocked
 * @param {number} c0
 * @param {number} count
 * @param {number} hw pixels
 * @param {Float32Array} out
 */
export function unblock(blocked: ArrayLike<number>, c0: number, count: number, hw: number, out: Float32Array): void;
/**
 * IEEE binary16 bit patterns as numbers.
 * @param {Uint16Array} u16
 * @returns {Float32Array}
 */
export function halves(u16: Uint16Array): Float32Array;
/**
 * Loads the site once (see {@link load}) and labels `points`; `window.fidnet.segment` on the page.
 * @param {Float32Array} points x, y, z, intensity per point (a KITTI .bin's bytes)
 * @param {{height?: number, width?: number, load?: LoadOptions}} [options] the image size; `load`:
 *   how the site is loaded the first time
 * @returns {Promise<Uint32Array>} SemanticKITTI ids, one per point
 */
export function segment(points: Float32Array, options?: {
    height?: number;
    width?: number;
    load?: LoadOptions;
}): Promise<Uint32Array>;
/** Optional WebGPU features the kernels use where the adapter has them. */
export const WANTED_FEATURES: string[];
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
    constructor(adapter: GPUAdapter, device: GPUDevice, features: Set<string>, index: SiteIndex, schema: Schema, base: string, opts: LoadOptions);
    adapter: GPUAdapter;
    device: GPUDevice;
    features: Set<string>;
    index: SiteIndex;
    schema: import("./schema.js").Schema;
    /** SemanticKITTI id (the `.label` value) of each learning class. */
    ids: Uint32Array<ArrayBuffer>;
    base: string;
    opts: LoadOptions;
    /** @type {Map<string, Frame>} */
    frames: Map<string, Frame>;
    adapterName: string;
    /**
     * The plan entry of `{height, width}` (the default size when absent).
     * @param {Size} [size]
     * @returns {PlanEntry}
     */
    entry(size?: Size): PlanEntry;
    /**
     * Prepares (once) the frame for `size`: pipelines, buffers, bind groups.
     * @param {Size} [size]
     * @returns {Promise<Frame>}
     */
    prepare(size?: Size): Promise<Frame>;
    /**
     * Labels every point with `logits: true`: the labels and the logits, planar [classes][H][W] f32 over
     * every pixel (empty ones too), as `fidnet segment --save-logits` writes them.
     * @overload
     * @param {Float32Array} points x, y, z, intensity per point
     * @param {{height?: number, width?: number, logits: true}} options the image size (default: the site's)
     * @returns {Promise<{labels: Uint32Array, logits: Float32Array}>}
     */
    segment(points: Float32Array, options: {
        height?: number;
        width?: number;
        logits: true;
    }): Promise<{
        labels: Uint32Array;
        logits: Float32Array;
    }>;
    /**
     * Labels every point: SemanticKITTI ids as a `.label` file holds them.
     * @overload
     * @param {Float32Array} points x, y, z, intensity per point
     * @param {{height?: number, width?: number, logits?: false}} [options] the image size (default: the site's)
     * @returns {Promise<Uint32Array>}
     */
    segment(points: Float32Array, options?: {
        height?: number;
        width?: number;
        logits?: false;
    } | undefined): Promise<Uint32Array>;
    /**
     * The last frame's pixel labels (learning classes, H×W) and range image (H×W metres, -1 = empty).
     * @param {Size} [size]
     */
    images(size?: Size): Promise<{
        height: number;
        width: number;
        labels: Uint32Array;
        range: Float32Array;
    }>;
}
/** One prepared frame: buffers, pipelines and bind groups made once, one command buffer per run. */
export class Frame {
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
    static create(device: GPUDevice, features: Set<string>, plan: Plan, variant: Variant, weights: ArrayBuffer, progress?: (p: Progress) => void): Promise<Frame>;
    /**
     * @param {GPUDevice} device
     * @param {Plan} plan
     * @param {Variant} variant
     * @param {KernelPipeline[]} kernels compiled, in the variant's order
     */
    constructor(device: GPUDevice, plan: Plan, variant: Variant, kernels: KernelPipeline[]);
    device: GPUDevice;
    plan: import("./plan").Plan;
    variant: import("./plan").Variant;
    maxPoints: number;
    kernels: KernelPipeline[];
    /** @type {GPUBuffer[]} */
    buffers: GPUBuffer[];
    /** @type {GPUBindGroup[]} */
    bindGroups: GPUBindGroup[];
    readback: GPUBuffer;
    /** @type {GPUQuerySet | null} */
    querySet: GPUQuerySet | null;
    /** @type {GPUBuffer | null} */
    resolve: GPUBuffer | null;
    /** @type {GPUBuffer | null} */
    stamps: GPUBuffer | null;
    output: import("./plan").Output;
    /** Milliseconds per stage of the last run (GPU timestamps where available, else wall clock). @type {Timings | null} */
    timings: Timings | null;
    /**
     * Replays the frame on `points` and reads the learning class of every point back.
     * @param {Float32Array} points x, y, z, intensity per point
     * @returns {Promise<Uint32Array>}
     */
    run(points: Float32Array): Promise<Uint32Array>;
    /**
     * Records one plan step: queue writes of the frame's data, a compute pass, a copy or a clear.
     * @param {GPUCommandEncoder} enc
     * @param {GPUQueue} q
     * @param {Step} step
     * @param {Float32Array} points
     * @param {number} n points
     * @param {string[]} stages the passes' stages so far (timestamp query pairs)
     */
    record(enc: GPUCommandEncoder, q: GPUQueue, step: Step, points: Float32Array, n: number, stages: string[]): void;
    /**
     * Reads the pixel labels and the range image of the last frame.
     * @returns {Promise<{height: number, width: number, labels: Uint32Array, range: Float32Array}>}
     */
    readImages(): Promise<{
        height: number;
        width: number;
        labels: Uint32Array;
        range: Float32Array;
    }>;
    /**
     * The last frame's logits, planar [classes][H][W] f32 (from the plan's C4HW4 f32 or f16 chunks).
     * @returns {Promise<Float32Array>}
     */
    readLogits(): Promise<Float32Array>;
    /**
     * Per-stage milliseconds: summed pass timestamps by stage, or the wall clock of the whole frame.
     * @param {string[]} stages
     * @param {number} wall
     * @returns {Promise<Timings>}
     */
    readTimings(stages: string[], wall: number): Promise<Timings>;
}
export type Schema = import("./schema.js").Schema;
/**
 * The site's index (`plans.json`).
 */
export type SiteIndex = {
    /**
     * `fidnet-site`
     */
    format: string;
    /**
     * the format version (the schema's)
     */
    version: number;
    /**
     * the image size the page starts with
     */
    default: Size;
    /**
     * one per image size
     */
    plans: PlanEntry[];
    /**
     * the weights the plans were made from
     */
    weights: string;
    /**
     * most points of a scan
     */
    maxPoints: number;
    /**
     * the sample scan's file
     */
    sample: string | null;
    /**
     * learning classes
     */
    classes: {
        name: string;
        id: number;
        rgb: number[];
    }[];
    /**
     * the plans' JSON Schema file (default `plan.schema.json`)
     */
    schema?: string | undefined;
};
export type Size = {
    height: number;
    width: number;
};
export type PlanEntry = {
    height: number;
    width: number;
    plan: string;
    data: string;
};
export type Plan = import("./plan").Plan;
export type Variant = import("./plan").Variant;
export type KernelJson = import("./plan").KernelJson;
export type Step = import("./plan").Step;
export type Dispatch = import("./plan").Dispatch;
export type Workgroups = import("./plan").WorkgroupsJson;
export type At = import("./plan").At;
export type Output = import("./plan").Output;
/**
 * What `load` takes.
 */
export type LoadOptions = {
    /**
     * the site's URL prefix (default `./`)
     */
    base?: string | undefined;
    /**
     * `navigator.gpu` or Dawn for Node.js's
     */
    gpu?: GPU | undefined;
    /**
     * reads a file instead of `fetch`
     */
    read?: ((path: string) => Promise<ArrayBuffer>) | undefined;
    /**
     * a variant by name instead of the first eligible one
     */
    variant?: string | undefined;
    /**
     * told what preparing a frame has done so far
     */
    onProgress?: ((p: Progress) => void) | undefined;
};
/**
 * How far preparing a frame has come: `stage` is `plan` (fetching and validating it), `data`
 * (fetching the weights), `kernels` (compiling: `done` of `total`) or `ready`.
 */
export type Progress = {
    stage: "plan" | "data" | "kernels" | "ready";
    done: number;
    total: number;
};
export type Timings = {
    wall: number;
    source: string;
    stages: Record<string, number>;
};
/**
 * A compiled kernel: its pipeline and explicit bind-group layout, or the compiler's messages.
 */
export type KernelPipeline = {
    pipeline: GPUComputePipeline;
    layout: GPUBindGroupLayout;
    error?: undefined;
} | {
    pipeline?: undefined;
    layout?: undefined;
    error: string;
};
export { FidnetError, parseScan, scanFormat, MAX_SCAN_BYTES, MAX_SCAN_POINTS, MAX_ABS_INTENSITY } from "./scan.js";
