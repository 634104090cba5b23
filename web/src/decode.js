// Decode a .splatpress file to typed arrays: the JavaScript twin of splatpress.codec.decode (thesis chapter 8).
//
// The numbers are those of the Python decoder bit for bit: every step is done in the precision numpy does it in
// (float64 where numpy computes in float64, Math.fround at each float32 operation) and rounded to float32 at the
// same points (see docs/format.md, "De-quantization").
import { parseCamerasJson } from './cameras.js';
import { readCamerasFrame, readHeader, readStreams, STREAMS, streamShapes } from './container.js';
import { CorruptFileError } from './errors.js';
import { DECODE_ERRORS, decodeLeaves, fromLevelOrder } from './octree.js';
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

  // positions: origin + (2 cell + 1) side 2^-(depth+1) in float64, rounded once to float32 (octree.leaf_centres)
  const means = new Float32Array(3 * n);
  const [ox, oy, oz] = h.origin;
  let j = 0;
  for (let leaf = 0; leaf < h.numLeaves; leaf++) {
    const half = h.side * 2 ** -(tree.depths[leaf] + 1);
    const x = Math.fround(ox + (2 * tree.cells[3 * leaf] + 1) * half);
    const y = Math.fround(oy + (2 * tree.cells[3 * leaf + 1] + 1) * half);
    const z = Math.fround(oz + (2 * tree.cells[3 * leaf + 2] + 1) * half);
    for (let k = extra[leaf]; k >= 0; k--, j++) {
      means[3 * j] = x;
      means[3 * j + 1] = y;
      means[3 * j + 2] = z;
    }
  }
  const [qScale, qOpacity, qRotation, qDc, qAc] = values.slice(2);
  // log-scales: q / PF in float64 (Eq. 8.2)
  const logScales = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i++) logScales[i] = qScale[i] / h.scalePf;
  // opacity: alpha = (q + b) / PF clipped inside (0, 1), written back as a logit, float64 (8.2.3)
  const opacityLogits = new Float32Array(n);
  for (let i = 0; i < n; i++) {
    let a = (qOpacity[i] + h.opacityBoost) / h.opacityPf;
    a = Math.min(Math.max(a, ALPHA_EPS), 1 - ALPHA_EPS);
    opacityLogits[i] = Math.log(a) - Math.log1p(-a);
  }
  // rotation: x, y, z = q / PF (renormalised past unit length), w = sqrt(1 - x^2 - y^2 - z^2) >= 0 (8.2.2)
  const quats = new Float32Array(4 * n);
  for (let i = 0; i < n; i++) {
    let x = qRotation[3 * i] / h.rotationPf;
    let y = qRotation[3 * i + 1] / h.rotationPf;
    let z = qRotation[3 * i + 2] / h.rotationPf;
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
  // lighting: DC = q / PF in float64 rounded to float32, AC = float32(q) / float32(PF) in float32, then the
  // colour-space transform in float32
  const sh = new Float32Array(3 * m * n);
  const dc = h.dcDifferential ? dcFromDifferences(qDc, n) : qDc;
  const acPf = Math.fround(h.acPf);
  for (let i = 0; i < n; i++) {
    const base = 3 * m * i;
    for (let c = 0; c < 3; c++) sh[base + c] = dc[3 * i + c] / h.dcPf;
    const acBase = 3 * (m - 1) * i;
    for (let k = 0; k < 3 * (m - 1); k++) sh[base + 3 + k] = Math.fround(qAc[acBase + k]) / acPf;
  }
  if (h.colourSpace === 'ycocg') {
    const f = Math.fround;
    for (let p = 0; p < sh.length; p += 3) {
      const y = sh[p];
      const co = sh[p + 1];
      const cg = sh[p + 2];
      const tmp = f(y - cg);
      sh[p] = tmp + co;
      sh[p + 1] = y + cg;
      sh[p + 2] = tmp - co;
    }
  }
  for (const [label, arr] of [['means', means], ['log scales', logScales], ['quats', quats],
    ['opacity logits', opacityLogits], ['sh', sh]]) {
    for (let i = 0; i < arr.length; i++) {
      if (!Number.isFinite(arr[i])) throw fail(`decoded ${label} are not finite`);
    }
  }
  onProgress(1);
  return { header: h, numSplats: n, shDegree: h.shDegree, means, logScales, quats, opacityLogits, sh, cameras };
}
