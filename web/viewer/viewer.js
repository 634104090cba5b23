// The viewer page: fetches a .splatpress file (?file=NAME, default scene.splatpress beside the page), decodes it in
// a Web Worker, hands the packed splats to Spark (PackedSplats in a SplatMesh) and starts at the first camera the
// file carries (a framing camera when it carries none); [ and ] or the buttons step through the cameras.
// ?camera=I starts at camera I, ?bare=1 hides the overlay (for screenshots).
//
// Cameras: cameras.json gives the centre C and the camera-to-world rotation R in OpenCV axes (x right, y down,
// z forward); three.js cameras look down -z with y up, so the camera's world rotation is R·diag(1, -1, -1).
import * as THREE from 'three';
import { PackedSplats, SparkControls, SparkRenderer, SplatMesh, setPackedSplat, utils } from '@sparkjsdev/spark';

const params = new URLSearchParams(location.search);
const meta = document.querySelector('meta[name="splatpress-file"]');
const fileName = params.get('file') || (meta && meta.content) || 'scene.splatpress';
const state = { cameras: [], index: 0, ready: false };
const $ = (id) => document.getElementById(id);
if (params.get('bare')) document.body.classList.add('bare');

const t0 = performance.now();
// the download and the decoder worker start before the WebGL set-up, which takes a while with software GL
const worker = new Worker('worker.js', { type: 'module' });
const download = fetchWithProgress(fileName);
download.catch(() => {});

const renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
document.body.appendChild(renderer.domElement);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 1000);
const spark = new SparkRenderer({ renderer });
scene.add(spark);
const controls = new SparkControls({ canvas: renderer.domElement });

const C0 = 0.28209479177387814;
const TEX_WIDTH = 2048;

// The decoded splats in Spark's PackedSplats layout. INRIA parameters to Spark's (see docs/format.md, "Showing a
// decoded scene"): colour = 0.5 + C0·DC, opacity = sigmoid(logit), scale = exp(log-scale), quaternion (w, x, y, z)
// to Spark's (x, y, z, w); the AC coefficients keep the INRIA basis and order (coefficient-major, RGB inner),
// which Spark's sh1/sh2/sh3 encoders take as they are.
function pack(scene) {
  const n = scene.numSplats;
  const m = (scene.shDegree + 1) ** 2;
  const capacity = Math.max(TEX_WIDTH, Math.ceil(n / TEX_WIDTH) * TEX_WIDTH);
  const packedArray = new Uint32Array(4 * capacity);
  const { means, logScales, quats, opacityLogits, sh } = scene;
  // Spark's default encoding: base colour 8 bits in [0, 1], SH coefficients clipped to [-1, 1] (7, 8 and 6 bits for
  // degrees 1, 2, 3). Ranges fitted to the data and given to PackedSplats were not applied when rendering (Spark
  // 2.4.0, as used here): the browser test's PSNR against our renderer fell from 32 dB to 20-28 dB with them.
  const encoding = {};
  for (let j = 0; j < n; j++) {
    const s = 3 * m * j;
    setPackedSplat(packedArray, j, means[3 * j], means[3 * j + 1], means[3 * j + 2],
      Math.exp(logScales[3 * j]), Math.exp(logScales[3 * j + 1]), Math.exp(logScales[3 * j + 2]),
      quats[4 * j + 1], quats[4 * j + 2], quats[4 * j + 3], quats[4 * j],
      1 / (1 + Math.exp(-opacityLogits[j])),
      0.5 + C0 * sh[s], 0.5 + C0 * sh[s + 1], 0.5 + C0 * sh[s + 2], encoding);
  }
  const extra = {};
  const encoders = [[1, 'sh1', 2, utils.encodeSh1Rgb, 9], [2, 'sh2', 4, utils.encodeSh2Rgb, 15],
    [3, 'sh3', 4, utils.encodeSh3Rgb, 21]];
  for (const [degree, key, words, encode, count] of encoders) {
    if (scene.shDegree < degree) break;
    const arr = new Uint32Array(words * capacity);
    const start = 3 * degree * degree;
    const coefficients = new Float32Array(count); // one scratch array, no view per splat
    for (let j = 0; j < n; j++) {
      const base = 3 * m * j + start;
      for (let k = 0; k < count; k++) coefficients[k] = sh[base + k];
      encode(arr, j, coefficients, encoding);
    }
    extra[key] = arr;
  }
  return { packedArray, extra, encoding };
}

function fmtBytes(n) {
  return n >= 1 << 20 ? `${(n / (1 << 20)).toFixed(2)} MiB` : `${(n / 1024).toFixed(1)} KiB`;
}

// The projection of a carried camera, its pinhole exactly (fx, fy and the principal point cx, cy of a W x H image,
// u = fx·x/z + cx, v = fy·y/z + cy in OpenCV axes), with its image fitted inside the w x h canvas at scale
// s = min(w/W, h/H) and centred; the canvas beyond it shows more of the scene, never a stretched one. In three.js
// camera axes (y up, looking down -z) that is NDC x = A·x/(-z) + B, NDC y = C·y/(-z) + D with the constants
// below, and the usual depth rows for the near and far planes.
function setProjection(view, w, h) {
  const s = Math.min(w / view.width, h / view.height);
  const cx = view.cx === undefined ? view.width / 2 : view.cx;
  const cy = view.cy === undefined ? view.height / 2 : view.cy;
  const a = (2 * s * view.fx) / w;
  const b = (s * (2 * cx - view.width)) / w;
  const c = (2 * s * view.fy) / h;
  const d = (s * (view.height - 2 * cy)) / h;
  const { near: n, far: f } = camera;
  camera.projectionMatrix.set(
    a, 0, -b, 0,
    0, c, -d, 0,
    0, 0, -(f + n) / (f - n), (-2 * f * n) / (f - n),
    0, 0, -1, 0);
  camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
}

function resize() {
  const view = state.cameras[state.index];
  const w = params.get('width') ? Number(params.get('width')) : window.innerWidth;
  const h = params.get('height') ? Number(params.get('height')) : window.innerHeight;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  if (view) setProjection(view, w, h);
  else camera.updateProjectionMatrix();
}

function useCamera(i) {
  if (!state.cameras.length) return;
  state.index = ((i % state.cameras.length) + state.cameras.length) % state.cameras.length;
  const c = state.cameras[state.index];
  const r = c.rotation; // camera to world, OpenCV axes
  const m = new THREE.Matrix4().set(
    r[0][0], -r[0][1], -r[0][2], c.position[0],
    r[1][0], -r[1][1], -r[1][2], c.position[1],
    r[2][0], -r[2][1], -r[2][2], c.position[2],
    0, 0, 0, 1);
  m.decompose(camera.position, camera.quaternion, new THREE.Vector3());
  camera.up.set(-r[0][1], -r[1][1], -r[2][1]);
  $('camera-name').textContent = `camera ${state.index + 1}/${state.cameras.length}: ${c.name}`;
  resize();
}

function framingCamera(bounds) {
  // no cameras in the file: look at the median centre from 2.5 radii away along -z, y down as in the data
  const [x, y, z] = bounds.centre;
  const d = 2.5 * bounds.radius;
  return { name: 'framing', width: 1280, height: 960, fx: 1000, fy: 1000, position: [x, y, z - d],
    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]] };
}

window.addEventListener('resize', resize);
window.addEventListener('keydown', (e) => {
  if (e.key === ']') useCamera(state.index + 1);
  if (e.key === '[') useCamera(state.index - 1);
});
$('next').onclick = () => useCamera(state.index + 1);
$('prev').onclick = () => useCamera(state.index - 1);

async function fetchWithProgress(url) {
  await Promise.resolve(); // the page's elements exist once the module runs
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  const total = Number(response.headers.get('Content-Length')) || 0;
  const reader = response.body.getReader();
  const chunks = [];
  let received = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    chunks.push(value);
    received += value.length;
    if (total) $('progress').value = 0.3 * (received / total);
  }
  const bytes = new Uint8Array(received);
  let p = 0;
  for (const c of chunks) {
    bytes.set(c, p);
    p += c.length;
  }
  return bytes;
}

async function main() {
  $('status').textContent = `loading ${fileName}…`;
  const bytes = await download;
  const fileSize = bytes.length;
  $('status').textContent = `decoding ${fileName}…`;
  const result = await new Promise((resolve, reject) => {
    worker.onmessage = ({ data }) => {
      if (data.type === 'progress') $('progress').value = 0.3 + 0.7 * data.fraction;
      else if (data.type === 'error') reject(new Error(data.message));
      else resolve(data);
    };
    worker.onerror = (e) => reject(new Error(e.message || 'the decoder worker failed'));
    worker.postMessage({ bytes: bytes.buffer, name: fileName }, [bytes.buffer]);
  });
  worker.terminate();
  // the background the scene was trained on (the file's header flag): uncovered pixels show it, as in training
  renderer.setClearColor(result.whiteBackground ? 0xffffff : 0x000000, 1);
  const packStart = performance.now();
  const { packedArray, extra, encoding } = pack(result);
  const packMs = performance.now() - packStart;
  const packed = new PackedSplats({ packedArray, numSplats: result.numSplats, extra, splatEncoding: encoding });
  const mesh = new SplatMesh({ packedSplats: packed });
  scene.add(mesh);
  state.cameras = result.cameras && result.cameras.length ? result.cameras : [framingCamera(result.bounds)];
  useCamera(Number(params.get('camera') || 0));
  $('cameras').hidden = false;
  $('info').textContent = `${fmtBytes(fileSize)} · ${result.numSplats.toLocaleString('en-US')} splats · `
    + `SH degree ${result.shDegree} · decoded in ${result.decodeMs.toFixed(0)} ms`;
  $('status').textContent = fileName;
  await mesh.initialized;
  renderer.setAnimationLoop(() => {
    controls.update(camera);
    renderer.render(scene, camera);
    if (!state.ready) {
      state.ready = true;
      window.splatpressViewer.interactiveMs = performance.now() - t0;
      window.splatpressViewer.sinceNavigationMs = performance.now();
      document.body.dataset.state = 'ready';
    }
  });
  Object.assign(window.splatpressViewer, { fileSize, numSplats: result.numSplats,
    decodeMs: result.decodeMs, packMs, cameras: state.cameras.length });
}

window.splatpressViewer = { useCamera: (i) => useCamera(i) };
main().catch((exc) => {
  $('status').textContent = `error: ${exc.message}`;
  document.body.dataset.state = 'error';
  window.splatpressViewer.error = exc.message;
});
