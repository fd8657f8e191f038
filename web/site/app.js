// @ts-check
// The page: loads the runtime and the site's plans, segments a dropped or picked scan, shows the cloud
// (three.js), the range image, class counts and per-stage times, and offers the .label file.
import * as THREE from 'three';
import { OrbitControls } from './vendor/OrbitControls.js';
import { load, parseScan, FidnetError, MAX_SCAN_BYTES } from './fidnet.js';

/** @typedef {import('./fidnet.js').Runtime} Runtime */
/** @typedef {import('./fidnet.js').SiteIndex} SiteIndex */
/** @typedef {import('./fidnet.js').Timings} Timings */

/**
 * The page's element with this id (every id used here is in index.html).
 * @param {string} id
 * @returns {HTMLElement}
 */
function $(id) {
  const el = document.getElementById(id);
  if (!el) throw new Error(`index.html has no #${id}`);
  return el;
}
/**
 * The page's element with this id, of a type.
 * @template {HTMLElement} T
 * @param {string} id
 * @param {new () => T} type
 * @returns {T}
 */
function $as(id, type) {
  const el = $(id);
  if (!(el instanceof type)) throw new Error(`#${id} is not a ${type.name}`);
  return el;
}
/** @type {{runtime: Runtime | null, site: SiteIndex | null, labels: Uint32Array | null, name: string | null}} */
const state = { runtime: null, site: null, labels: null, name: null };

/** @param {unknown} e */
function showError(e) {
  const el = $('error');
  el.textContent = e instanceof FidnetError ? e.message : `error: ${e instanceof Error ? e.message : e}`;
  el.hidden = false;
  $('status').textContent = '';
}

function clearError() {
  $('error').hidden = true;
  $('error').textContent = '';
}

// --- 3D view -------------------------------------------------------------------------------------
const renderer = new THREE.WebGLRenderer({ canvas: $as('view', HTMLCanvasElement), antialias: false, preserveDrawingBuffer: true });
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(55, 16 / 9, 0.1, 500);
camera.up.set(0, 0, 1);
camera.position.set(-28, -28, 24);
const controls = new OrbitControls(camera, renderer.domElement);
/** @type {THREE.Points | null} */
let cloud = null;
function render() {
  renderer.render(scene, camera);
}
controls.addEventListener('change', render);

/**
 * @param {Float32Array} points x, y, z, intensity per point
 * @param {Uint32Array} classes learning class per point
 * @param {number[][]} rgb colour per class
 */
function showCloud(points, classes, rgb) {
  const n = points.length / 4;
  const pos = new Float32Array(n * 3);
  const col = new Float32Array(n * 3);
  for (let i = 0; i < n; i++) {
    const finite = Number.isFinite(points[4 * i]) && Number.isFinite(points[4 * i + 1]) && Number.isFinite(points[4 * i + 2]);
    for (let k = 0; k < 3; k++) pos[3 * i + k] = finite ? points[4 * i + k] : 0;
    const c = rgb[classes[i]] ?? [0, 0, 0];
    const lift = classes[i] === 0 ? 60 : 0; // unlabeled points in grey, not black on black
    for (let k = 0; k < 3; k++) col[3 * i + k] = (c[k] + lift) / 255;
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.setAttribute('color', new THREE.BufferAttribute(col, 3));
  if (cloud) {
    scene.remove(cloud);
    cloud.geometry.dispose();
  }
  cloud = new THREE.Points(g, new THREE.PointsMaterial({ size: 0.08, vertexColors: true }));
  scene.add(cloud);
  render();
}

// --- range image, counts, times ------------------------------------------------------------------
/**
 * @param {{height: number, width: number, labels: Uint32Array, range: Float32Array}} images
 * @param {number[][]} rgb
 */
function showRange({ height, width, labels, range }, rgb) {
  const c = $as('range', HTMLCanvasElement);
  c.width = width;
  c.height = height;
  const ctx = c.getContext('2d');
  if (!ctx) return;
  const img = ctx.createImageData(width, height);
  for (let i = 0; i < height * width; i++) {
    const col = range[i] > 0 ? rgb[labels[i]] ?? [0, 0, 0] : [0, 0, 0];
    img.data.set([...col, 255], 4 * i);
  }
  ctx.putImageData(img, 0, 0);
}

/**
 * @param {Uint32Array} classes
 * @param {SiteIndex} site
 */
function showCounts(classes, site) {
  const counts = new Array(site.classes.length).fill(0);
  for (const c of classes) counts[c]++;
  const body = $as('counts', HTMLTableElement).tBodies[0];
  body.replaceChildren(
    ...site.classes.map((k, i) => {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td><span class="swatch" style="background:rgb(${k.rgb.join(',')})"></span></td>` +
        `<td>${k.name}</td><td class="n">${k.id}</td><td class="n">${counts[i]}</td>`;
      return tr;
    }),
  );
}

/**
 * @param {Timings} t
 * @param {[string, number][]} extra
 */
function showTimes(t, extra) {
  /** @type {[string, number][]} */
  const rows = [...Object.entries(t.stages).map(([k, v]) => /** @type {[string, number]} */ ([k.replace(/^fidnet /, ''), v])), ['frame (wall clock)', t.wall], ...extra];
  $as('timings', HTMLTableElement).tBodies[0].replaceChildren(
    ...rows.map(([k, v]) => {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td>${k}</td><td class="n">${v.toFixed(1)} ms</td>`;
      return tr;
    }),
    Object.assign(document.createElement('tr'), { innerHTML: `<td colspan="2">(${t.source})</td>` }),
  );
}

// --- segmenting a file -----------------------------------------------------------------------------
/**
 * @param {ArrayBuffer} bytes
 * @param {string} name
 * @returns {Promise<Uint32Array>}
 */
async function segmentBytes(bytes, name) {
  clearError();
  $('download').hidden = true;
  /** @type {{height: number, width: number}} */
  const size = JSON.parse($as('size', HTMLSelectElement).value);
  const site = state.site;
  const rt = state.runtime;
  if (!site || !rt) throw new FidnetError('the page has not loaded the site yet', 'load');
  const scan = parseScan(bytes, name, site.maxPoints);
  $('status').textContent = `segmenting ${name} (${scan.n} points)…`;
  const t0 = performance.now();
  const labels = await rt.segment(scan.points, { height: size.height, width: size.width });
  const total = performance.now() - t0;
  const frame = await rt.prepare(size);
  const learning = new Uint32Array(labels.length);
  const byId = new Map(site.classes.map((c, i) => [c.id, i]));
  labels.forEach((id, i) => (learning[i] = byId.get(id) ?? 0));
  const rgb = site.classes.map((c) => c.rgb);
  showCloud(scan.points, learning, rgb);
  showRange(await rt.images(size), rgb);
  showCounts(learning, site);
  if (frame.timings) showTimes(frame.timings, [['segment() total', total]]);
  state.labels = labels;
  state.name = name;
  const url = URL.createObjectURL(new Blob([/** @type {ArrayBuffer} */ (labels.buffer)], { type: 'application/octet-stream' }));
  Object.assign($as('download', HTMLAnchorElement), { href: url, download: name.replace(/(\.pcd\.bin|\.bin|\.pcd|\.ply)$/i, '') + '.label', hidden: false });
  const notes = [];
  if (scan.badCoords) notes.push(`${scan.badCoords} points with non-finite coordinates left out (label 0)`);
  if (scan.badIntensities) notes.push(`${scan.badIntensities} non-finite or out-of-range intensities taken as 0`);
  if (scan.rings) notes.push('the file has ring indices: rows by elevation here (fidnet segment --projection spherical), the CLI by default takes them from the rings');
  $('status').textContent = `${name}: ${labels.length} points labelled at ${size.height}×${size.width}` + (notes.length ? ` — warning: ${notes.join('; ')}` : '');
  document.body.dataset.state = 'done';
  return labels;
}

/** The work the page has taken, one job after another (a file picked while WebGPU prepares waits). */
let queue = Promise.resolve();

/**
 * Runs `job` once the runtime is ready and the jobs before it are done; until then the status says
 * what it waits for. Errors are shown, and the next job runs as usual.
 * @param {string} what the file, for the status line
 * @param {() => Promise<unknown>} job
 */
function enqueue(what, job) {
  if (!state.runtime) $('status').textContent = `${what} will be segmented once WebGPU is ready (${progressText})…`;
  queue = queue.then(async () => {
    try {
      await ready;
      if (!state.runtime) throw new FidnetError(`${what}: not segmented: the page could not start WebGPU (${startError})`, 'load');
      document.body.dataset.state = 'busy';
      await job();
    } catch (e) {
      showError(e);
      document.body.dataset.state = 'error';
    }
  });
}

/** @param {File} file */
function segmentFile(file) {
  enqueue(file.name, async () => {
    if (file.size > MAX_SCAN_BYTES) throw new FidnetError(`${file.name}: ${file.size} bytes exceed the limit of ${MAX_SCAN_BYTES} bytes`, 'limit');
    await segmentBytes(await file.arrayBuffer(), file.name);
  });
}

const input = $as('file', HTMLInputElement);
input.addEventListener('change', () => input.files?.[0] && segmentFile(input.files[0]));
const drop = $('drop');
drop.addEventListener('dragover', (ev) => { ev.preventDefault(); drop.classList.add('over'); });
drop.addEventListener('dragleave', () => drop.classList.remove('over'));
drop.addEventListener('drop', (ev) => {
  ev.preventDefault();
  drop.classList.remove('over');
  const file = ev.dataTransfer?.files[0];
  if (file) segmentFile(file);
});
$('sample').addEventListener('click', () => enqueue('the sample scan', async () => {
  const sample = state.site?.sample;
  if (!sample) throw new FidnetError('this site has no sample scan (fidnet web --sample FILE adds one)', 'load');
  const r = await fetch(sample);
  if (!r.ok) throw new FidnetError(`${sample}: HTTP ${r.status}`, 'load');
  await segmentBytes(await r.arrayBuffer(), 'sample.bin');
}));

/** What preparing WebGPU is doing, for the header and the waiting status. */
let progressText = 'starting';
/** Why WebGPU could not start, once it failed. */
let startError = '';

/** @param {import('./fidnet.js').Progress} p */
function showProgress(p) {
  progressText = p.stage === 'kernels' ? `compiling kernel ${p.done + 1} of ${p.total}`
    : p.stage === 'plan' ? 'reading the frame plan'
    : p.stage === 'data' ? 'reading the weights' : 'ready';
  $('adapter').textContent = `preparing WebGPU: ${progressText}…`;
  const status = $('status');
  if (status.textContent?.includes('once WebGPU is ready')) status.textContent = status.textContent.replace(/\(.*\)…$/, `(${progressText})…`);
}

async function main() {
  try {
    const site = /** @type {SiteIndex} */ (await (await fetch('plans.json')).json());
    state.site = site;
    for (const p of site.plans) {
      const o = document.createElement('option');
      o.value = JSON.stringify({ height: p.height, width: p.width });
      o.textContent = `${p.height}×${p.width}`;
      $('size').append(o);
    }
    const sample = $as('sample', HTMLButtonElement);
    sample.title = site.sample ? `segments ${site.sample}, the sample scan this site was written with (it waits for WebGPU to be ready)` : 'this site has no sample scan (fidnet web --sample FILE adds one)';
    const runtime = await load({ base: './', onProgress: showProgress });
    const frame = await runtime.prepare();
    state.runtime = runtime;
    $('adapter').textContent = `adapter: ${runtime.adapterName} · kernels: ${frame.variant.name} · ${[...runtime.features].join(', ') || 'core WebGPU'}`;
    document.body.dataset.state = 'ready';
  } catch (e) {
    showError(e);
    startError = e instanceof Error ? e.message : String(e);
    $('adapter').textContent = 'WebGPU unavailable';
    document.body.dataset.state = 'error';
  }
}

/** @type {any} */ (window).fidnet = {
  /** Labels `points` (Float32Array x, y, z, intensity): SemanticKITTI ids, as a .label file holds. */
  /**
   * @param {Float32Array} points
   * @param {{height?: number, width?: number}} [options]
   */
  segment: async (points, options) => {
    await ready;
    if (!state.runtime) throw new FidnetError('the page could not load the site', 'load');
    return state.runtime.segment(points, { height: options?.height, width: options?.width });
  },
  get runtime() { return state.runtime; },
  get labels() { return state.labels; },
};
const ready = main();
/** @type {any} */ (window).fidnet.ready = ready;
