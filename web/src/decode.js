// Decode a .splatpress file to typed arrays: the JavaScript twin of splatpress.codec.decode (thesis chapter 8).
//
// The numbers are those of the Python decoder bit for bit: every step is done in the precision numpy does it in
// (float64 where numpy computes in float64, Math.fround at each float32 operation) and rounded to float32 at the
// same points (see docs/format.md, "De-quantization").
import { parseCamerasJson } from './cameras.js';
import { readCamerasFrame, readHeader, readStreams, STREAMS, streamShapes } from './container.js';
import { CorruptFileError } from './errors.js';
import { DECODE_ERRORS, MAX_DEPTH, decodeLeaves, leavesFromLevelOrder } from './octree.js';
import { LEVEL_ORDER, unpack, unpackScaled } from './streams.js';

export { CorruptFileError } from './errors.js';
export { isContainer, readHeader } from './container.js';

const ALPHA_EPS = 2 ** -24;
const AC = STREAMS.findIndex(([stream]) => stream === 'ac');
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

/** Lighting: DC = q / PF in float64 rounded to float32 into `sh`, which holds the AC = float32(q) / float32(PF)
 * already (unpackScaled), then YCoCg to RGB in float32 when the header says so, coefficient by coefficient.
 * Returns false when a value is not finite. Every coefficient goes through the same branch-free steps (an all-zero
 * one too: the YCoCg sums of +0 are +0), which is faster than testing for zeros. */
function dequantizeLighting(dc, sh, h, n, m) {
  const dcPf = h.dcPf;

  const stride = 3 * m;
  let finite = true;
  if (h.colourSpace !== 'ycocg') {
    for (let i = 0, base = 0; i < n; i++, base += stride) {
      const r = Math.fround(dc[3 * i] / dcPf);
      const g = Math.fround(dc[3 * i + 1] / dcPf);
      const b = Math.fround(dc[3 * i + 2] / dcPf);
      if (r - r + (g - g) + (b - b) !== 0) finite = false; // NaN or ±Infinity
      sh[base] = r;
      sh[base + 1] = g;
      sh[base + 2] = b;
    }
    return finite;
  }
  for (let i = 0, p = 0; i < n; i++) {
    // the DC from the differences, then each AC coefficient of this splat, in place
    const y = Math.fround(dc[3 * i] / dcPf);
    const co = Math.fround(dc[3 * i + 1] / dcPf);
    const cg = Math.fround(dc[3 * i + 2] / dcPf);
    const tmp = Math.fround(y - cg);
    const r = Math.fround(tmp + co);
    const g = Math.fround(y + cg);
    const b = Math.fround(tmp - co);
    if (r - r + (g - g) + (b - b) !== 0) finite = false; // NaN or ±Infinity
    sh[p] = r;
    sh[p + 1] = g;
    sh[p + 2] = b;
    p += 3;
    for (const end = p + stride - 3; p < end; p += 3) {
      const ay = sh[p];
      const aco = sh[p + 1];
      const acg = sh[p + 2];
      const at = Math.fround(ay - acg);
      const ar = Math.fround(at + aco);
      const ag = Math.fround(ay + acg);
      const ab = Math.fround(at - aco);
      if (ar - ar + (ag - ag) + (ab - ab) !== 0) finite = false;
      sh[p] = ar;
      sh[p + 1] = ag;
      sh[p + 2] = ab;
    }
  }
  return finite;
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
 * the stages. `timings`, when given, gets the milliseconds of each stage (header and checksum, cameras, zstd,
 * streams, octree, centres, attributes, lighting).
 */
export function decode(bytes, name = 'input', onProgress = () => {}, timings = null) {
  let last = timings ? performance.now() : 0;
  const lap = timings ? (stage) => {
    const now = performance.now();
    timings[stage] = (timings[stage] || 0) + now - last;
    last = now;
  } : () => {};
  const h = readHeader(bytes, name);
  lap('header');
  const fail = (problem) => new CorruptFileError(`${name}: ${problem}`);
  let cameras = null;
  const camerasRaw = readCamerasFrame(bytes, h, name);
  if (camerasRaw !== null) cameras = parseCamerasJson(camerasRaw, `${name} (its cameras)`);
  lap('cameras');
  onProgress(0.05);
  const raws = readStreams(bytes, h, name);
  lap('zstd');
  onProgress(0.5);
  const n = h.numSplats;
  const m = (h.shDegree + 1) ** 2;
  // the AC stream goes straight into the SH array (splat j's coefficients at 3·m·j, the AC after the DC's 3)
  const sh = new Float32Array(3 * m * n);
  let acFinite = true;
  const values = streamShapes(h).map(([count, comps], i) => {
    try {
      if (i === AC) {
        acFinite = unpackScaled(raws[i], count, comps, h.widths[i], h.layouts[i], sh, 3 * m, 3, h.acPf);
        return null;
      }
      return unpack(raws[i], count, comps, h.widths[i], h.layouts[i], STREAMS[i][1]);
    } catch (exc) {
      throw fail(`the ${STREAMS[i][0]} stream: ${exc.message}`);
    }
  });
  lap('streams');
  onProgress(0.7);
  // level order: walked straight to the leaves; the structural refusals (statuses 1, 2, 4) come first, as when
  // the bytes are first put in depth-first order, the leaf-count ones (3, 5) after the splat-count check
  const levelOrder = (h.layouts[0] & LEVEL_ORDER) !== 0;
  const walked = levelOrder ? leavesFromLevelOrder(values[0], h.numLeaves) : null;
  if (walked && walked.status && walked.status !== 3 && walked.status !== 5) throw fail(DECODE_ERRORS[walked.status]);
  const extra = values[1];
  let held = h.numLeaves;
  for (let i = 0; i < extra.length && held <= n; i++) held += extra[i];
  if (held !== n) {
    throw fail(`the octree leaves hold ${held > n ? 'more than' : held.toLocaleString('en-US')} splats, ` +
      `the header says ${n.toLocaleString('en-US')}`);
  }
  const tree = walked || decodeLeaves(values[0], h.numLeaves);
  if (tree.status) throw fail(DECODE_ERRORS[tree.status]);
  lap('octree');

  const means = leafCentres(tree, extra, h, n);
  lap('centres');
  const [qScale, qOpacity, qRotation, qDc] = values.slice(2);
  const logScales = dequantizeScales(qScale, h.scalePf);
  const opacityLogits = dequantizeOpacity(qOpacity, h.opacityPf, h.opacityBoost);
  const quats = dequantizeRotation(qRotation, h.rotationPf, n);
  lap('attributes');
  const dc = h.dcDifferential ? dcFromDifferences(qDc, n) : qDc;
  const lightingFinite = dequantizeLighting(dc, sh, h, n, m);
  lap('lighting');
  for (const [label, arr] of [['means', means], ['log scales', logScales], ['quats', quats],
    ['opacity logits', opacityLogits]]) {
    if (!allFinite(arr)) throw fail(`decoded ${label} are not finite`);
  }
  if (!acFinite || !lightingFinite) throw fail('decoded sh are not finite');
  lap('attributes');
  onProgress(1);
  return { header: h, numSplats: n, shDegree: h.shDegree, means, logScales, quats, opacityLogits, sh, cameras };
}
