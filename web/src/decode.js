// Decode a .splatpress file to typed arrays: the JavaScript twin of splatpress.codec.decode (thesis chapter 8).
//
// The numbers are those of the Python decoder bit for bit: every step is done in the precision numpy does it in
// (float64 where numpy computes in float64, Math.fround at each float32 operation) and rounded to float32 at the
// same points (see docs/format.md, "De-quantization").
import { parseCamerasJson } from './cameras.js';
import { readCamerasFrame, readHeader, readStreams, STREAMS, streamShapes } from './container.js';
import { CorruptFileError } from './errors.js';
import { DECODE_ERRORS, MAX_DEPTH, decodeLeaves, fromLevelOrder } from './octree.js';
import { LEVEL_ORDER, unpack } from './streams.js';

export { CorruptFileError } from './errors.js';
export { isContainer, readHeader } from './container.js';

const ALPHA_EPS = 2 ** -24;
const EXACT = 2 ** 53;

/** Cumulative sums along the octree order of the DC differences (thesis 8.2.1), per component, as float64
 * (int64 sums rounded to float64, as numpy's astype; BigInt only where a sum leaves float64's exact range). */
function dcFromDifferences(diff, n) {
  const out = new Float64Array(3 * n);
  for (let c = 0; c < 3; c++) {
    let s = 0;
    let exact = true;
    for (let j = 0; j < n; j++) {
      s += diff[3 * j + c];
      if (s >= EXACT || s <= -EXACT) {
        exact = false;
        break;
      }
      out[3 * j + c] = s;
    }
    if (!exact) {
      let b = 0n;
      for (let j = 0; j < n; j++) {
        b += BigInt(diff[3 * j + c]);
        out[3 * j + c] = Number(b);
      }
    }
  }
  return out;
}

/** Leaf centres origin + (2 cell + 1)·side·2^-(depth+1) in float64, rounded once to float32, one per splat
 * (octree.leaf_centres, repeated by the leaf's splat count). */
function leafCentres(tree, extra, h, n) {
  const means = new Float32Array(3 * n);
  const [ox, oy, oz] = h.origin;
  const side = h.side;
  const { depths, cells } = tree;
  const halves = new Float64Array(MAX_DEPTH + 1);
  for (let d = 0; d <= MAX_DEPTH; d++) halves[d] = side * 2 ** -(d + 1);
  let j = 0;
  for (let leaf = 0; leaf < depths.length; leaf++) {
    const half = halves[depths[leaf]];
    const x = Math.fround(ox + (2 * cells[3 * leaf] + 1) * half);
    const y = Math.fround(oy + (2 * cells[3 * leaf + 1] + 1) * half);
    const z = Math.fround(oz + (2 * cells[3 * leaf + 2] + 1) * half);
    for (let k = extra[leaf]; k >= 0; k--, j++) {
      means[3 * j] = x;
      means[3 * j + 1] = y;
      means[3 * j + 2] = z;
    }
  }
  return means;
}

/** Log-scales q / PF in float64 (Eq. 8.2), rounded to float32. */
function dequantizeScales(q, pf) {
  const out = new Float32Array(q.length);
  for (let i = 0; i < q.length; i++) out[i] = q[i] / pf;
  return out;
}

/** Opacity α = (q + b) / PF clipped inside (0, 1), written back as the logit log α − log1p(−α), in float64
 * (8.2.3). */
function dequantizeOpacity(q, pf, boost) {
  const out = new Float32Array(q.length);
  for (let i = 0; i < q.length; i++) {
    let a = (q[i] + boost) / pf;
    a = Math.min(Math.max(a, ALPHA_EPS), 1 - ALPHA_EPS);
    out[i] = Math.log(a) - Math.log1p(-a);
  }
  return out;
}

/** Quaternions (w, x, y, z): x, y, z = q / PF (renormalised past unit length), w = √(1 − x² − y² − z²) ≥ 0, in
 * float64 (8.2.2). */
function dequantizeRotation(q, pf, n) {
  const quats = new Float32Array(4 * n);
  for (let i = 0; i < n; i++) {
    let x = q[3 * i] / pf;
    let y = q[3 * i + 1] / pf;
    let z = q[3 * i + 2] / pf;
    const n2 = x * x + y * y + z * z;
    if (n2 > 1) {
      const r = Math.sqrt(n2);
      x /= r;
      y /= r;
      z /= r;
    }
    quats[4 * i] = Math.sqrt(Math.max(0, 1 - (x * x + y * y + z * z)));
    quats[4 * i + 1] = x;
    quats[4 * i + 2] = y;
    quats[4 * i + 3] = z;
  }
  return quats;
}

/** Lighting: DC = q / PF in float64 rounded to float32, AC = float32(q) / float32(PF) in float32, then YCoCg to
 * RGB in float32 when the header says so; one pass, coefficient by coefficient. Returns null when a value is not
 * finite. An all-zero AC coefficient (most of them after energy compaction) stays the array's +0: 0 / PF and the
 * YCoCg sums of zeros are +0 too. */
function dequantizeLighting(dc, qAc, h, n, m) {
  const sh = new Float32Array(3 * m * n);
  const dcPf = h.dcPf;
  const acPf = Math.fround(h.acPf);
  const ac = 3 * (m - 1);
  const ycocg = h.colourSpace === 'ycocg';
  const fround = Math.fround;
  let finite = true;
  for (let i = 0, base = 0, acBase = 0; i < n; i++) {
    let a = fround(dc[3 * i] / dcPf);
    let b = fround(dc[3 * i + 1] / dcPf);
    let c = fround(dc[3 * i + 2] / dcPf);
    if (ycocg) {
      const tmp = fround(a - c);
      const g = fround(a + c);
      a = fround(tmp + b);
      c = fround(tmp - b);
      b = g;
    }
    if (a - a + (b - b) + (c - c) !== 0) finite = false; // NaN or ±Infinity
    sh[base] = a;
    sh[base + 1] = b;
    sh[base + 2] = c;
    base += 3;
    for (let k = 0; k < ac; k += 3, base += 3, acBase += 3) {
      const q0 = qAc[acBase];
      const q1 = qAc[acBase + 1];
      const q2 = qAc[acBase + 2];
      if ((q0 | q1 | q2) === 0) continue;
      let x = fround(fround(q0) / acPf);
      let y = fround(fround(q1) / acPf);
      let z = fround(fround(q2) / acPf);
      if (ycocg) {
        const tmp = fround(x - z);
        const g = fround(x + z);
        x = fround(tmp + y);
        z = fround(tmp - y);
        y = g;
      }
      if (x - x + (y - y) + (z - z) !== 0) finite = false;
      sh[base] = x;
      sh[base + 1] = y;
      sh[base + 2] = z;
    }
  }
  return finite ? sh : null;
}

function allFinite(arr) {
  for (let i = 0; i < arr.length; i++) {
    if (arr[i] - arr[i] !== 0) return false; // NaN or ±Infinity
  }
  return true;
}

/**
 * Decode `bytes` (a Uint8Array holding a whole .splatpress file). Returns
 * {header, numSplats, shDegree, means (N*3), logScales (N*3), quats (N*4, w x y z), opacityLogits (N),
 *  sh (N*M*3, M = (degree+1)^2, coefficient-major then RGB), cameras (array or null)}, all Float32Array.
 * Throws CorruptFileError (one line, naming `name`) for any bad input; `onProgress(fraction)` is called between
 * the stages.
 */
export function decode(bytes, name = 'input', onProgress = () => {}) {
  const h = readHeader(bytes, name);
  const fail = (problem) => new CorruptFileError(`${name}: ${problem}`);
  let cameras = null;
  const camerasRaw = readCamerasFrame(bytes, h, name);
  if (camerasRaw !== null) cameras = parseCamerasJson(camerasRaw, `${name} (its cameras)`);
  onProgress(0.05);
  const raws = readStreams(bytes, h, name);
  onProgress(0.5);
  const n = h.numSplats;
  const m = (h.shDegree + 1) ** 2;
  const values = streamShapes(h).map(([count, comps], i) => {
    try {
      return unpack(raws[i], count, comps, h.widths[i], h.layouts[i], STREAMS[i][1]);
    } catch (exc) {
      throw fail(`the ${STREAMS[i][0]} stream: ${exc.message}`);
    }
  });
  onProgress(0.7);
  let occupancy = values[0];
  if (h.layouts[0] & LEVEL_ORDER) {
    const r = fromLevelOrder(occupancy);
    if (r.status) throw fail(DECODE_ERRORS[r.status]);
    occupancy = r.occupancy;
  }
  const extra = values[1];
  let held = h.numLeaves;
  for (let i = 0; i < extra.length && held <= n; i++) held += extra[i];
  if (held !== n) {
    throw fail(`the octree leaves hold ${held > n ? 'more than' : held.toLocaleString('en-US')} splats, ` +
      `the header says ${n.toLocaleString('en-US')}`);
  }
  const tree = decodeLeaves(occupancy, h.numLeaves);
  if (tree.status) throw fail(DECODE_ERRORS[tree.status]);

  const means = leafCentres(tree, extra, h, n);
  const [qScale, qOpacity, qRotation, qDc, qAc] = values.slice(2);
  const logScales = dequantizeScales(qScale, h.scalePf);
  const opacityLogits = dequantizeOpacity(qOpacity, h.opacityPf, h.opacityBoost);
  const quats = dequantizeRotation(qRotation, h.rotationPf, n);
  const dc = h.dcDifferential ? dcFromDifferences(qDc, n) : qDc;
  const sh = dequantizeLighting(dc, qAc, h, n, m);
  for (const [label, arr] of [['means', means], ['log scales', logScales], ['quats', quats],
    ['opacity logits', opacityLogits]]) {
    if (!allFinite(arr)) throw fail(`decoded ${label} are not finite`);
  }
  if (sh === null) throw fail('decoded sh are not finite');
  onProgress(1);
  return { header: h, numSplats: n, shDegree: h.shDegree, means, logScales, quats, opacityLogits, sh, cameras };
}
