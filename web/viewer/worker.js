// The viewer's Web Worker: decodes a .splatpress file (posting progress) and packs the splats into Spark's
// PackedSplats layout, so the page only uploads them. INRIA parameters to Spark's (see docs/format.md, "Showing
// a decoded scene"): colour = 0.5 + C0·DC, opacity = sigmoid(logit), scale = exp(log-scale), quaternion
// (w, x, y, z) to Spark's (x, y, z, w); the AC coefficients keep the INRIA basis and order (coefficient-major,
// RGB inner), which Spark's sh1/sh2/sh3 encoders take as they are.
import { setPackedSplat, utils } from '@sparkjsdev/spark';
import { decode } from '../src/decode.js';

const C0 = 0.28209479177387814;
const TEX_WIDTH = 2048;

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

function bounds(means, n) {
  // median centre and the 90th percentile of the distances to it: a framing camera that ignores floaters
  const axes = [0, 1, 2].map((a) => {
    const v = new Float32Array(n);
    for (let j = 0; j < n; j++) v[j] = means[3 * j + a];
    v.sort();
    return v[Math.floor(n / 2)] || 0;
  });
  const d = new Float32Array(n);
  for (let j = 0; j < n; j++) {
    d[j] = Math.hypot(means[3 * j] - axes[0], means[3 * j + 1] - axes[1], means[3 * j + 2] - axes[2]);
  }
  d.sort();
  return { centre: axes, radius: d[Math.floor(0.9 * (n - 1))] || 1 };
}

self.onmessage = (event) => {
  const { bytes, name } = event.data;
  try {
    const start = performance.now();
    const scene = decode(new Uint8Array(bytes), name, (f) => self.postMessage({ type: 'progress', fraction: f }));
    const decodeMs = performance.now() - start;
    const { packedArray, extra, encoding } = pack(scene);
    const transfer = [packedArray.buffer, ...Object.values(extra).map((a) => a.buffer)];
    self.postMessage({
      type: 'done', numSplats: scene.numSplats, shDegree: scene.shDegree, cameras: scene.cameras, packedArray,
      extra, encoding, decodeMs, packMs: performance.now() - start - decodeMs,
      // the framing camera's bounds, only for a file that carries no cameras
      bounds: scene.cameras && scene.cameras.length ? null : bounds(scene.means, scene.numSplats),
    }, transfer);
  } catch (exc) {
    self.postMessage({ type: 'error', message: exc && exc.message ? exc.message : String(exc) });
  }
};
