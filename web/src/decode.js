// Decode a .splatpress file to typed arrays: the JavaScript twin of splatpress.codec.decode (thesis chapter 8).
//
// The numbers are those of the Python decoder bit for bit: every step is done in the precision numpy does it in
// (float64 where numpy computes in float64, Math.fround at each float32 operation) and rounded to float32 at the
// same points (see docs/format.md, "De-quantization").
import { parseCamerasJson } from './cameras.js';
import { readCamerasFrame, readHeader, readStreams, STREAMS, streamShapes } from './container.js';
import { CorruptFileError } from './errors.js';
import { classedLighting, unpackLighting } from './lighting.js';
import { DECODE_ERRORS, MAX_DEPTH, decodeLeaves, leavesFromLevelOrder } from './octree.js';
import { CONTEXT_CODED, LEVEL_ORDER, unpack } from './streams.js';
import { decodeOctree, decodeValues } from './context.js';

export { CorruptFileError } from './errors.js';
export { isContainer, readHeader } from './container.js';

const ALPHA_EPS = 2 ** -24;
const DC = STREAMS.findIndex(([stream]) => stream === 'dc');
const AC = STREAMS.findIndex(([stream]) => stream === 'ac');
const PRECISION = STREAMS.length;
/** Stream index of each attribute the precision classes may coarsen. */
const ATTRIBUTE_STREAMS = { scale: 2, opacity: 3, rotation: 4, dc: DC, ac: AC };
const EXACT = 2 ** 53;
const INT32 = 2 ** 31;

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

/** The permutation that lays splats out class by class, each class in octree order (a counting sort; the stable
 * sort of splatpress/codec/precision.py's class_major): stream row r of a coarsened attribute is splat perm[r]. */
function classMajor(classes, k) {
  const starts = new Uint32Array(k + 1);
  for (let j = 0; j < classes.length; j++) starts[classes[j] + 1]++;
  for (let c = 1; c <= k; c++) starts[c] += starts[c - 1];
  const perm = new Uint32Array(classes.length);
  for (let j = 0; j < classes.length; j++) perm[starts[classes[j]]++] = j;
  return perm;
}

/** Lighting from AC integers already decoded (a context-coded stream): classedLighting with every splat in class
 * 0, in its own row. */
function plainLighting(ac, components, n, acPf, dc, dcPf, convert, sh) {
  const perm = new Uint32Array(n);
  for (let j = 0; j < n; j++) perm[j] = j;
  return classedLighting(ac, components, perm, new Uint8Array(n), acPf, dc, dcPf, convert, sh);
}

/** A coarsened attribute's integers (`src`, stream order, `comps` per splat) back in octree order and on Eq. 8.2's
 * grid, q·2^s, as float64 (exact); null when one leaves the 32-bit range (the Python decoder's refusal). */
function unshiftRows(src, comps, perm, classes) {
  const out = new Float64Array(src.length);
  for (let r = 0; r < perm.length; r++) {
    const j = perm[r];
    const f = 1 << classes[j];
    for (let c = 0; c < comps; c++) {
      const v = src[r * comps + c] * f;
      if (v < -INT32 || v >= INT32) return null;
      out[j * comps + c] = v;
    }
  }
  return out;
}

/** Leaf centres origin + (2 cell + 1)·side·2^-(depth+1) in float64, rounded once to float32, one per splat
 * (octree.leaf_centres, repeated by the leaf's splat count). Returns false when a centre is not finite. */
function leafCentres(tree, extra, h, means) {
  const [ox, oy, oz] = h.origin;
  const side = h.side;
  const { depths, cells } = tree;
  const halves = new Float64Array(MAX_DEPTH + 1);
  for (let d = 0; d <= MAX_DEPTH; d++) halves[d] = side * 2 ** -(d + 1);
  let nonFinite = 0; // x - x is 0 for a finite x, NaN otherwise: the sum is 0 exactly when every x is finite
  for (let leaf = 0, j = 0; leaf < depths.length; leaf++) {
    const half = halves[depths[leaf]];
    const x = Math.fround(ox + (2 * cells[3 * leaf] + 1) * half);
    const y = Math.fround(oy + (2 * cells[3 * leaf + 1] + 1) * half);
    const z = Math.fround(oz + (2 * cells[3 * leaf + 2] + 1) * half);
    nonFinite += x - x + (y - y) + (z - z);
    for (let k = extra[leaf]; k >= 0; k--, j += 3) {
      means[j] = x;
      means[j + 1] = y;
      means[j + 2] = z;
    }
  }
  return nonFinite === 0;
}

/** Log-scales q / PF in float64 (Eq. 8.2), rounded to float32; false when one is not finite. */
function dequantizeScales(q, pf, out) {
  let nonFinite = 0;
  for (let i = 0; i < q.length; i++) {
    const x = Math.fround(q[i] / pf);
    nonFinite += x - x;
    out[i] = x;
  }
  return nonFinite === 0;
}

/** Opacity α = (q + b) / PF clipped inside (0, 1), written back as the logit log α − log1p(−α), in float64
 * (8.2.3); false when one is not finite. Values of at most two bytes take few distinct values, and each logit is
 * computed once, into a table indexed by q + 2^15 (NaN: not yet computed; a logit never is). */
function dequantizeOpacity(q, pf, boost, out) {
  const logit = (v) => {
    const a = Math.min(Math.max((v + boost) / pf, ALPHA_EPS), 1 - ALPHA_EPS);
    return Math.log(a) - Math.log1p(-a);
  };
  let nonFinite = 0;
  if (q.BYTES_PER_ELEMENT <= 2) {
    const memo = new Float32Array(1 << 16).fill(NaN);
    for (let i = 0; i < q.length; i++) {
      const key = q[i] + (1 << 15);
      let x = memo[key];
      if (x !== x) {
        x = Math.fround(logit(q[i]));
        memo[key] = x;
      }
      nonFinite += x - x;
      out[i] = x;
    }
  } else {
    for (let i = 0; i < q.length; i++) {
      const x = Math.fround(logit(q[i]));
      nonFinite += x - x;
      out[i] = x;
    }
  }
  return nonFinite === 0;
}

/** Quaternions (w, x, y, z): x, y, z = q / PF (renormalised past unit length), w = √(1 − x² − y² − z²) ≥ 0, in
 * float64 (8.2.2); false when one is not finite. */
function dequantizeRotation(q, pf, n, quats) {
  let nonFinite = 0;
  for (let i = 0, j = 0; i < n; i++, j += 4) {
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
    const w = Math.sqrt(Math.max(0, 1 - (x * x + y * y + z * z)));
    nonFinite += x - x + (y - y) + (z - z) + (w - w); // all within [-1, 1] or NaN: float32 keeps them finite
    quats[j] = w;
    quats[j + 1] = x;
    quats[j + 2] = y;
    quats[j + 3] = z;
  }
  return nonFinite === 0;
}

/**
 * Decode `bytes` (a Uint8Array holding a whole .splatpress file). Returns
 * {header, numSplats, shDegree, means (N*3), logScales (N*3), quats (N*4, w x y z), opacityLogits (N),
 *  sh (N*M*3, M = (degree+1)^2, coefficient-major then RGB), cameras (array or null)}, all Float32Array.
 * Throws CorruptFileError (one line, naming `name`) for any bad input; `onProgress(fraction)` is called between
 * the stages. `timings`, when given, gets the milliseconds of each stage (header and checksum, cameras, zstd,
 * streams and lighting (the SH are finished block by block as the AC stream is read), octree, centres,
 * attributes).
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
  const sh = new Float32Array(3 * m * n);
  let shFinite = true;
  const values = [];
  const classed = h.precisionClasses > 1;
  for (const [i, [count, comps]] of streamShapes(h).entries()) {
    try {
      if (h.layouts[i] & CONTEXT_CODED) {
        values.push(i === 0 ? decodeOctree(raws[i], count)
          : decodeValues(raws[i], count, comps, h.widths[i], h.streams[i][1]));
        if (i === AC && !classed) {
          const dc = h.dcDifferential ? dcFromDifferences(values[DC], n) : values[DC];
          shFinite = plainLighting(values[AC], comps, n, h.acPf, dc, h.dcPf, h.colourSpace === 'ycocg', sh);
        }
        continue;
      }
      if (i !== AC || classed) { // with precision classes the lighting waits for the class of every splat
        values.push(unpack(raws[i], count, comps, h.widths[i], h.layouts[i], h.streams[i][1]));
        continue;
      }
      // the AC stream goes straight into the SH array, which gets the DC too (so the streams stage includes the
      // lighting); DC differences are summed there unless a sum could leave float64's exact range (2^22 splats
      // and more)
      const sums = h.dcDifferential && n * 2 ** 31 < EXACT;
      const dc = h.dcDifferential && !sums ? dcFromDifferences(values[DC], n) : values[DC];
      shFinite = unpackLighting(raws[i], count, comps, h.widths[i], h.layouts[i], h.acPf, dc, sums, h.dcPf,
        h.colourSpace === 'ycocg', sh);
    } catch (exc) {
      throw fail(`the ${h.streams[i][0]} stream: ${exc.message}`);
    }
  }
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

  const means = new Float32Array(3 * n);
  const meansFinite = leafCentres(tree, extra, h, means);
  lap('centres');
  let [qScale, qOpacity, qRotation] = values.slice(2);
  if (classed) {
    // splatpress/codec/precision.py: coarsened attributes hold their rows class by class, at each class's step
    const classes = values[PRECISION];
    for (let j = 0; j < n; j++) {
      if (classes[j] >= h.precisionClasses) {
        let top = 0;
        for (let t = 0; t < n; t++) top = Math.max(top, classes[t]);
        throw fail(`a splat of precision class ${top}, the header has ${h.precisionClasses} classes`);
      }
    }
    const perm = classMajor(classes, h.precisionClasses);
    const rows = values.slice(0, AC + 1);
    if (h.dcDifferential) rows[DC] = dcFromDifferences(values[DC], n);
    const range = (attr) => fail(`a ${attr} value times its precision class's step leaves the 32-bit range`);
    for (const attr of h.precisionAttributes) {
      const i = ATTRIBUTE_STREAMS[attr];
      if (i === AC) continue; // below, straight into the SH
      rows[i] = unshiftRows(rows[i], streamShapes(h)[i][1], perm, classes);
      if (rows[i] === null) throw range(attr);
    }
    [qScale, qOpacity, qRotation] = rows.slice(2);
    const comps = streamShapes(h)[AC][1];
    const convert = h.colourSpace === 'ycocg';
    if (h.precisionAttributes.includes('ac')) {
      shFinite = classedLighting(rows[AC], comps, perm, classes, h.acPf, rows[DC], h.dcPf, convert, sh);
      if (shFinite === 'range') throw range('ac');
    } else if (h.layouts[AC] & CONTEXT_CODED) {
      shFinite = plainLighting(rows[AC], comps, n, h.acPf, rows[DC], h.dcPf, convert, sh);
    } else {
      try {
        shFinite = unpackLighting(raws[AC], n, comps, h.widths[AC], h.layouts[AC], h.acPf, rows[DC], false, h.dcPf,
          convert, sh);
      } catch (exc) {
        throw fail(`the ac stream: ${exc.message}`);
      }
    }
    lap('lighting');
  }
  const logScales = new Float32Array(3 * n);
  const opacityLogits = new Float32Array(n);
  const quats = new Float32Array(4 * n);
  const finite = [
    ['means', meansFinite],
    ['log scales', dequantizeScales(qScale, h.scalePf, logScales)],
    ['quats', dequantizeRotation(qRotation, h.rotationPf, n, quats)],
    ['opacity logits', dequantizeOpacity(qOpacity, h.opacityPf, h.opacityBoost, opacityLogits)],
    ['sh', shFinite],
  ];
  lap('attributes');
  for (const [label, ok] of finite) if (!ok) throw fail(`decoded ${label} are not finite`);
  onProgress(1);
  return { header: h, numSplats: n, shDegree: h.shDegree, means, logScales, quats, opacityLogits, sh, cameras };
}
