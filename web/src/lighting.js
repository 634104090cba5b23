// The splats' spherical harmonics: the AC stream unpacked straight into the SH array, the DC from its integers, and
// both from YCoCg to RGB when the file says so, bit for bit as splatpress.codec.quantize.dequantize (the AC
// float32(q) / float32(PF), the DC q / PF in float64 rounded to float32, the conversion in float32).
//
// The SH array is most of a decoded scene's memory, and on a compacted scene most of its values are zero. So the
// array is written once, coefficient by coefficient (a coefficient: three values, Y Co Cg or R G B): each
// coefficient is read from the stream, converted and stored in one step, ROWS splats at a time whatever the
// stream's layout, and a sparse stream's all-zero coefficients are skipped (the zero-filled array holds them
// already, and their conversion is +0). A store into a Float32Array rounds as Math.fround does.
import { BYTE_PLANES, COMPONENT_MAJOR, SPARSE, countBits, maskBits, sparseCount, words } from './streams.js';

/** Splats per block: a block's SH (48 float32 each at degree 3) stays in the second-level cache. */
export const ROWS = 1024;

/** float32(q) / pf for the zigzag-coded stream value u, from the table of the one-byte values when there is one. */
function quotient(u, table, pf) {
  return table !== null ? table[u] : Math.fround(Math.fround((u >>> 1) ^ -(u & 1)) / pf);
}

/** Write one coefficient's three values at sh[d], from (Y, Co, Cg) to (R, G, B) when `convert`. Returns 0, or NaN
 * when a written value is not finite (one that was not before the conversion makes one after it not finite). */
function put(sh, d, a, b, c, convert) {
  if (convert) {
    const tmp = Math.fround(a - c);
    const r = Math.fround(tmp + b);
    const g = Math.fround(a + c);
    const bl = Math.fround(tmp - b);
    sh[d] = r;
    sh[d + 1] = g;
    sh[d + 2] = bl;
    return r - r + (g - g) + (bl - bl);
  }
  sh[d] = a;
  sh[d + 1] = b;
  sh[d + 2] = c;
  return a - a + (b - b) + (c - c);
}

// The block writers: the AC of splats j0 to j1 (excluded), each splat's `components` values (coefficient k's three
// at 3k) to sh[j * stride + 3] on; each returns the sum of put's results.
//
// The sparse ones walk the mask 32 bits at a time and take a coefficient's three values at once. Which of the
// three are there is a bit each, b = 0 or 1: the next value of the stream is read whether it is there or not
// (src[min(at, last)], so never past the end), masked to 0 (a quotient of +0) unless b, and the cursor moves on
// by b. This costs a few operations more than a test per value but leaves no branch to mispredict, where at the
// densities of a compacted scene's values a test would go either way about as often. A zero marked as non-zero
// is refused after the block, as unpack refuses it.

/** A dense stream, splat-major (`src` the values in stream order) or component-major. */
function denseBlock(src, count, components, major, table, pf, sh, stride, j0, j1, convert) {
  const step = major ? count : 1;
  let sum = 0;
  for (let j = j0; j < j1; j++) {
    for (let c = 0, d = j * stride + 3; c < components; c += 3, d += 3) {
      const p = major ? c * count + j : j * components + c;
      sum += put(sh, d, quotient(src[p], table, pf), quotient(src[p + step], table, pf),
        quotient(src[p + 2 * step], table, pf), convert);
    }
  }
  return sum;
}

/** The first bit of each of the ten coefficients in 30 mask bits (the most significant first). */
const COEFFICIENT_STARTS = 0x92492490;

/** A sparse splat-major stream: splat j's mask bits from j·components, its non-zero values src[next[0]] on, in
 * order (next[0] is moved past them). A splat's bits are taken 30 (ten coefficients) at a time. */
function sparseRowsBlock(raw, maskBytes, src, next, components, table, pf, sh, stride, j0, j1, convert) {
  const last = src.length - 1;
  let at = next[0];
  let zero = 0;
  let sum = 0;
  for (let j = j0, pos = j0 * components, row = j0 * stride + 3; j < j1; j++, pos += components, row += stride) {
    for (let c = 0; c < components; c += 30) {
      let w = maskBits(raw, pos + c, maskBytes);
      if (components - c < 32) w &= ~(-1 >>> (components - c));
      // a bit at the first bit of each coefficient with a value
      for (let any = (w | (w << 1) | (w << 2)) & COEFFICIENT_STARTS; any !== 0;) {
        const bit = Math.clz32(any);
        any ^= 1 << (31 - bit);
        const b0 = (w << bit) >>> 31;
        const b1 = (w << (bit + 1)) >>> 31;
        const b2 = (w << (bit + 2)) >>> 31;
        const u0 = src[Math.min(at, last)] & -b0;
        at += b0;
        const u1 = src[Math.min(at, last)] & -b1;
        at += b1;
        const u2 = src[Math.min(at, last)] & -b2;
        at += b2;
        zero |= ((u0 === 0) & b0) | ((u1 === 0) & b1) | ((u2 === 0) & b2);
        sum += put(sh, row + c + bit, quotient(u0, table, pf), quotient(u1, table, pf), quotient(u2, table, pf),
          convert);
      }
    }
  }
  if (zero) throw new Error('sparse stream marks a zero value as non-zero');
  next[0] = at;
  return sum;
}

/** A sparse component-major stream: component c's mask bits from c·count + j, its non-zero values src[next[c]]
 * on (next[c] is moved past them). The three components of a coefficient are walked together, 32 splats at a
 * time. */
function sparseColumnsBlock(raw, maskBytes, src, next, count, components, table, pf, sh, stride, j0, j1, convert) {
  const last = src.length - 1;
  const rows = j1 - j0;
  let zero = 0;
  let sum = 0;
  for (let c = 0; c < components; c += 3) {
    let at0 = next[c];
    let at1 = next[c + 1];
    let at2 = next[c + 2];
    for (let t = 0; t < rows; t += 32) {
      const p = c * count + j0 + t;
      const w0 = maskBits(raw, p, maskBytes);
      const w1 = maskBits(raw, p + count, maskBytes);
      const w2 = maskBits(raw, p + 2 * count, maskBytes);
      let any = w0 | w1 | w2;
      if (rows - t < 32) any &= ~(-1 >>> (rows - t));
      while (any !== 0) {
        const bit = Math.clz32(any);
        any ^= 1 << (31 - bit);
        const b0 = (w0 << bit) >>> 31;
        const b1 = (w1 << bit) >>> 31;
        const b2 = (w2 << bit) >>> 31;
        const u0 = src[Math.min(at0, last)] & -b0;
        const u1 = src[Math.min(at1, last)] & -b1;
        const u2 = src[Math.min(at2, last)] & -b2;
        at0 += b0;
        at1 += b1;
        at2 += b2;
        zero |= ((u0 === 0) & b0) | ((u1 === 0) & b1) | ((u2 === 0) & b2);
        sum += put(sh, (j0 + t + bit) * stride + 3 + c, quotient(u0, table, pf), quotient(u1, table, pf),
          quotient(u2, table, pf), convert);
      }
    }
    next[c] = at0;
    next[c + 1] = at1;
    next[c + 2] = at2;
  }
  if (zero) throw new Error('sparse stream marks a zero value as non-zero');
  return sum;
}

/**
 * The SH of `count` splats into `sh` (zero-filled, `stride` = 3·(degree + 1)² float32 per splat): the AC from its
 * stream (`raw`, `components` = stride − 3 values per splat, as streams.unpack reads it), the DC from `dc` (its
 * integers, 3 per splat, as numbers; with `sums`, differences whose running sums are the integers, to be summed
 * only where no sum can leave float64's exact range), converted from YCoCg to RGB when `convert`. Returns false
 * when a value is not finite (float32 overflow, a PF float32 rounds to 0: even 0 / 0 is NaN). Throws Error, with
 * unpack's checks and messages, for an AC stream that is not as the encoder writes it.
 */
export function unpackLighting(raw, count, components, width, layout, acPf, dc, sums, dcPf, convert, sh) {
  const stride = components + 3;
  const values = count * components;
  const planes = (layout & BYTE_PLANES) !== 0 && width > 1;
  const major = (layout & COMPONENT_MAJOR) !== 0 && components > 1;
  const sparse = (layout & SPARSE) !== 0;
  const pf = Math.fround(acPf);
  // one-byte values through a table of the 256 quotients
  const table = width === 1 ? new Float32Array(256).map((_, u) => ((u >>> 1) ^ -(u & 1)) / pf) : null;
  let sum = values > 0 && pf === 0 ? NaN : 0; // the zeros a sparse stream leaves out are 0 / 0
  const maskBytes = sparse ? Math.floor((values + 7) / 8) : 0;
  const k = sparse ? sparseCount(raw, values, width) : 0;
  const src = sparse ? words(raw, maskBytes, k, width, planes ? k : 1)
    : words(raw, 0, values, width, planes ? values : 1);
  // sparse: next[c], the index in src of the next non-zero value of component c (of any component, next[0], when
  // the stream is splat-major)
  const next = new Uint32Array(major ? components : 1);
  if (sparse && major) {
    for (let c = 1; c < components; c++) next[c] = next[c - 1] + countBits(raw, (c - 1) * count, c * count);
  }
  let q0 = 0; // the DC integers of splat j
  let q1 = 0;
  let q2 = 0;
  for (let j0 = 0; j0 < count; j0 += ROWS) {
    const j1 = Math.min(count, j0 + ROWS);
    if (!sparse) {
      sum += denseBlock(src, count, components, major, table, pf, sh, stride, j0, j1, convert);
    } else if (major) {
      sum += sparseColumnsBlock(raw, maskBytes, src, next, count, components, table, pf, sh, stride, j0, j1, convert);
    } else {
      sum += sparseRowsBlock(raw, maskBytes, src, next, components, table, pf, sh, stride, j0, j1, convert);
    }
    for (let j = j0, d = j0 * stride; j < j1; j++, d += stride) {
      if (sums) {
        q0 += dc[3 * j];
        q1 += dc[3 * j + 1];
        q2 += dc[3 * j + 2];
      } else {
        q0 = dc[3 * j];
        q1 = dc[3 * j + 1];
        q2 = dc[3 * j + 2];
      }
      sum += put(sh, d, Math.fround(q0 / dcPf), Math.fround(q1 / dcPf), Math.fround(q2 / dcPf), convert);
    }
  }
  return sum === 0;
}

/**
 * The SH of a version 2 file whose AC the precision classes coarsen (docs/format.md, section 5a): `ac` holds the
 * AC integers in stream order (class by class, `components` per splat, as streams.unpack reads them), row r being
 * splat perm[r] of class classes[perm[r]]; each integer times 2^class is the value of Eq. 8.2's grid, written as
 * unpackLighting writes it (all-zero coefficients skipped: the array holds them already). The DC from `dc`, its
 * integers in splat order. Returns 'range' when an AC integer times its class's step leaves [−2^31, 2^31), else
 * whether every value is finite.
 */
export function classedLighting(ac, components, perm, classes, acPf, dc, dcPf, convert, sh) {
  const stride = components + 3;
  const count = perm.length;
  const pf = Math.fround(acPf);
  let sum = count * components > 0 && pf === 0 ? NaN : 0; // the zeros are 0 / 0, as in unpackLighting
  const limit = 2 ** 31;
  for (let r = 0; r < count; r++) {
    const j = perm[r];
    const f = 2 ** classes[j];
    for (let c = 0, at = r * components, d = j * stride + 3; c < components; c += 3, at += 3, d += 3) {
      const a = ac[at];
      const b = ac[at + 1];
      const e = ac[at + 2];
      if (a === 0 && b === 0 && e === 0) continue;
      const qa = a * f;
      const qb = b * f;
      const qe = e * f;
      if (qa < -limit || qa >= limit || qb < -limit || qb >= limit || qe < -limit || qe >= limit) return 'range';
      sum += put(sh, d, Math.fround(Math.fround(qa) / pf), Math.fround(Math.fround(qb) / pf),
        Math.fround(Math.fround(qe) / pf), convert);
    }
  }
  for (let j = 0, d = 0; j < count; j++, d += stride) {
    sum += put(sh, d, Math.fround(dc[3 * j] / dcPf), Math.fround(dc[3 * j + 1] / dcPf),
      Math.fround(dc[3 * j + 2] / dcPf), convert);
  }
  return sum === 0;
}
