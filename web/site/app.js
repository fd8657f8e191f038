// The page: loads the runtime and the site's plans, segments a dropped or picked scan, shows the cloud
// (three.js), the range image, class counts and per-stage times, and offers the .label file.
import * as THREE from 'three';
import { OrbitControls } from './vendor/OrbitControls.js';
import { load, parseScan, FidnetError, MAX_SCAN_BYTES } from './fidnet.js';

const $ = (id) => document.getElementById(id);
const state = { runtime: null, site: null, labels: null, name: null };

function showError(e) {
  const el = $('error');
  el.textContent = e instanceof FidnetError ? e.message : `error: ${e?.message ?? e}`;
  el.hidden = false;
  $('status').textContent = '';
}

function clearError() {
  $('error').hidden = true;
  $('error').textContent = '';
}

// --- 3D view -------------------------------------------------------------------------------------
const renderer = new THREE.WebGLRenderer({ canvas: $('view'), antialias: false, preserveDrawingBuffer: true });
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(55, 16 / 9, 0.1, 500);
camera.up.set(0, 0, 1);
camera.position.set(-28, -28, 24);
const controls = new OrbitControls(camera, renderer.domElement);
let cloud = null;
function render() {
  renderer.render(scene, camera);
}
controls.addEventListener('change', render);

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
function showRange({ height, width, labels, range }, rgb) {
  const c = $('range');
  c.width = width;
  c.height = height;
  const ctx = c.getContext('2d');
  const img = ctx.createImageData(width, height);
  for (let i = 0; i < height * width; i++) {
    const col = range[i] > 0 ? rgb[labels[i]] ?? [0, 0, 0] : [0, 0, 0];
    img.data.set([...col, 255], 4 * i);
  }
  ctx.putImageData(img, 0, 0);
}

function showCounts(classes, site) {
  const counts = new Array(site.classes.length).fill(0);
  for (const c of classes) counts[c]++;
  const body = $('counts').tBodies[0];
  body.replaceChildren(
    ...site.classes.map((k, i) => {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td><span class="swatch" style="background:rgb(${k.rgb.join(',')})"></span></td>` +
        `<td>${k.name}</td><td class="n">${k.id}</td><td class="n">${counts[i]}</td>`;
      return tr;
    }),
  );
}

function showTimes(t, extra) {
  const rows = [...Object.entries(t.stages).map(([k, v]) => [k.replace(/^fidnet /, ''), v]), ['frame (wall clock)', t.wall], ...extra];
  $('timings').tBodies[0].replaceChildren(
    ...rows.map(([k, v]) => {
      const tr = document.createElement('tr');
      tr.innerHTML = `<td>${k}</td><td class="n">${v.toFixed(1)} ms</td>`;
      return tr;
    }),
    Object.assign(document.createElement('tr'), { innerHTML: `<td colspan="2">(${t.source})</td>` }),
  );
}

// --- segmenting a file -----------------------------------------------------------------------------
async function segmentBytes(bytes, name) {
  clearError();
  $('download').hidden = true;
  const size = JSON.parse($('size').value);
  const scan = parseScan(bytes, name, state.site.maxPoints);
  $('status').textContent = `segmenting ${name} (${scan.n} points)…`;
  const rt = state.runtime;
  const t0 = performance.now();
  const labels = await rt.segment(scan.points, size);
  const total = performance.now() - t0;
  const frame = await rt.prepare(size);
  const learning = new Uint32Array(labels.length);
  const byId = new Map(state.site.classes.map((c, i) => [c.id, i]));
  labels.forEach((id, i) => (learning[i] = byId.get(id) ?? 0));
  const rgb = state.site.classes.map((c) => c.rgb);
  showCloud(scan.points, learning, rgb);
  showRange(await rt.images(size), rgb);
  showCounts(learning, state.site);
  showTimes(frame.timings, [['segment() total', total]]);
  state.labels = labels;
  state.name = name;
  const url = URL.createObjectURL(new Blob([labels.buffer], { type: 'application/octet-stream' }));
  Object.assign($('download'), { href: url, download: name.replace(/(\.pcd\.bin|\.bin|\.pcd|\.ply)$/i, '') + '.label', hidden: false });
  const notes = [];
  if (scan.badCoords) notes.push(`${scan.badCoords} points with non-finite coordinates left out (label 0)`);
  if (scan.badIntensities) notes.push(`${scan.badIntensities} non-finite or out-of-range intensities taken as 0`);
  if (scan.rings) notes.push('the file has ring indices: rows by elevation here (fidnet segment --projection spherical), the CLI by default takes them from the rings');
  $('status').textContent = `${name}: ${labels.length} points labelled at ${size.height}×${size.width}` + (notes.length ? ` — warning: ${notes.join('; ')}` : '');
  document.body.dataset.state = 'done';
  return labels;
}

async function segmentFile(file) {
  try {
    document.body.dataset.state = 'busy';
    if (file.size > MAX_SCAN_BYTES) throw new FidnetError(`${file.name}: ${file.size} bytes exceed the limit of ${MAX_SCAN_BYTES} bytes`, 'limit');
    await segmentBytes(await file.arrayBuffer(), file.name);
  } catch (e) {
    showError(e);
    document.body.dataset.state = 'error';
  }
}

$('file').addEventListener('change', (ev) => ev.target.files[0] && segmentFile(ev.target.files[0]));
const drop = $('drop');
drop.addEventListener('dragover', (ev) => { ev.preventDefault(); drop.classList.add('over'); });
drop.addEventListener('dragleave', () => drop.classList.remove('over'));
drop.addEventListener('drop', (ev) => {
  ev.preventDefault();
  drop.classList.remove('over');
  if (ev.dataTransfer.files[0]) segmentFile(ev.dataTransfer.files[0]);
});
$('sample').addEventListener('click', async () => {
  try {
    const r = await fetch(state.site.sample);
    await segmentBytes(await r.arrayBuffer(), 'sample.bin');
  } catch (e) {
    showError(e);
  }
});

async function main() {
  try {
    state.site = await (await fetch('plans.json')).json();
    for (const p of state.site.plans) {
      const o = document.createElement('option');
      o.value = JSON.stringify({ height: p.height, width: p.width });
      o.textContent = `${p.height}×${p.width}`;
      $('size').append(o);
    }
    state.runtime = await load({ base: './' });
    const frame = await state.runtime.prepare();
    $('adapter').textContent = `adapter: ${state.runtime.adapterName} · kernels: ${frame.variant.name} · ${[...state.runtime.features].join(', ') || 'core WebGPU'}`;
    $('sample').disabled = !state.site.sample;
    document.body.dataset.state = 'ready';
  } catch (e) {
    showError(e);
    $('adapter').textContent = 'WebGPU unavailable';
    document.body.dataset.state = 'error';
  }
}

window.fidnet = {
  /** Labels `points` (Float32Array x, y, z, intensity): SemanticKITTI ids, as a .label file holds. */
  segment: async (points, options) => {
    await ready;
    return state.runtime.segment(points, options);
  },
  get runtime() { return state.runtime; },
  get labels() { return state.labels; },
};
const ready = main();
window.fidnet.ready = ready;
