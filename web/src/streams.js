// Integer streams: the byte layouts of splatpress/codec/streams.py, read back.
//
// A stream holds an (count, components) integer array. Signed attributes are zigzag-coded (0, -1, 1, -2, ... ->
// 0, 1, 2, 3, ...), values are 1, 2 or 4 bytes wide, and three layout bits say how they were laid out:
// COMPONENT_MAJOR (component 0 of every splat first), BYTE_PLANES (lowest byte of every value first), SPARSE (a
// most-significant-bit-first mask of the non-zero values, then those values, then zero bytes).
//
// The readers of values and masks below are shared with lighting.js, which unpacks the AC stream (most of a
// scene's bytes) straight into the SH array.

export const COMPONENT_MAJOR = 1;
export const BYTE_PLANES = 2;
export const SPARSE = 4;
export const LAYOUT_BITS = COMPONENT_MAJOR | BYTE_PLANES | SPARSE;
export const LEVEL_ORDER = 8;
export const OCTREE_LAYOUT_BITS = LEVEL_ORDER;
/** A version 3 stream whose frame is the context code of its values (context.js), not zstd: this bit alone. */
export const CONTEXT_CODED = 16;
export const WIDTHS = [1, 2, 4];

/** Whether typed arrays are little-endian here (the file's byte order), as they are on every common platform. */
export const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

/** Bytes of a stream's serialized values: a function of the counts and the layout alone. */
export function rawLength(count, components, width, layout) {
  const values = count * components;
  return values * width + (layout & SPARSE ? Math.floor((values + 7) / 8) : 0);
}

export const POPCOUNT = new Uint8Array(256).map((_, b) => {
  let c = 0;
  for (let x = b; x; x &= x - 1) c++;
  return c;
});

/** The number of set bits of bytes[from] to bytes[to] (excluded), 32 bits at a time where the buffer is aligned. */
export function popcount(bytes, from, to) {
  let k = 0;
  let i = from;
  for (; i < to && (bytes.byteOffset + i) % 4 !== 0; i++) k += POPCOUNT[bytes[i]];
  const words = Math.max(0, Math.floor((to - i) / 4));
  if (words > 0) {
    const w = new Int32Array(bytes.buffer, bytes.byteOffset + i, words);
    for (let j = 0; j < words; j++) {
      // the bits of each byte summed in place (Hacker's Delight, 5-1), then the four bytes' sums
      let x = w[j];
      x -= (x >>> 1) & 0x55555555;
      x = (x & 0x33333333) + ((x >>> 2) & 0x33333333);
      x = (x + (x >>> 4)) & 0x0f0f0f0f;
      k += Math.imul(x, 0x01010101) >>> 24;
    }
    i += 4 * words;
  }
  for (; i < to; i++) k += POPCOUNT[bytes[i]];
  return k;
}

/** Whether the bytes of `raw` from `start` on are all zero (32 bits at a time where the buffer is aligned). */
function allZero(raw, start) {
  const end = raw.length;
  let i = start;
  for (; i < end && (raw.byteOffset + i) % 4 !== 0; i++) if (raw[i] !== 0) return false;
  const words = Math.floor((end - i) / 4);
  if (words > 0) {
    const w = new Int32Array(raw.buffer, raw.byteOffset + i, words);
    let acc = 0;
    for (let k = 0; k < words; k++) acc |= w[k];
    if (acc !== 0) return false;
    i += 4 * words;
  }
  for (; i < end; i++) if (raw[i] !== 0) return false;
  return true;
}

/** `count` unsigned values of `width` bytes from raw[start]: little-endian, or in byte planes `plane` bytes apart
 * (plane = 1 for little-endian values). One-byte values are the bytes themselves; aligned little-endian values are
 * a view of them; others are assembled into a new array. */
export function words(raw, start, count, width, plane) {
  if (width === 1) return raw.subarray(start, start + count);
  const Type = width === 2 ? Uint16Array : Uint32Array;
  if (plane === 1 && LITTLE_ENDIAN && (raw.byteOffset + start) % width === 0) {
    return new Type(raw.buffer, raw.byteOffset + start, count);
  }
  const out = new Type(count);
  const step = plane === 1 ? width : 1;
  if (width === 2) {
    for (let i = 0, p = start; i < count; i++, p += step) out[i] = raw[p] | (raw[p + plane] << 8);
  } else {
    for (let i = 0, p = start; i < count; i++, p += step) {
      out[i] = raw[p] | (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
    }
  }
  return out;
}

/** The checks of a sparse stream's mask and tail, as splatpress's unpack makes them (bits past the mask's end,
 * then non-zero bytes after the values); returns the number of non-zero values. */
export function sparseCount(raw, values, width) {
  const maskBytes = Math.floor((values + 7) / 8);
  const pad = 8 * maskBytes - values;
  if (pad && raw[maskBytes - 1] & ((1 << pad) - 1)) throw new Error('sparse mask has bits set past its end');
  const k = popcount(raw, 0, maskBytes);
  if (!allZero(raw, maskBytes + k * width)) throw new Error('sparse stream has non-zero bytes after its values');
  return k;
}

/** 32 bits of the mask from byte i, the first byte in the most significant bits (zero past the mask's end), so that
 * Math.clz32 finds the next value in stream order. */
function maskWord(raw, i, maskBytes) {
  if (i + 4 <= maskBytes) return (raw[i] << 24) | (raw[i + 1] << 16) | (raw[i + 2] << 8) | raw[i + 3];
  let w = 0;
  for (let b = 0; b < 4; b++) w = (w << 8) | (i + b < maskBytes ? raw[i + b] : 0);
  return w;
}

/** The number of set bits of the mask from bit a to bit b (excluded), bit 0 the first byte's most significant. */
export function countBits(raw, a, b) {
  if (a >= b) return 0;
  const first = Math.floor(a / 8);
  const last = Math.floor((b - 1) / 8);
  const head = raw[first] & (0xff >> (a - 8 * first));
  if (first === last) return POPCOUNT[head & (0xff00 >> (b - 8 * last))];
  return POPCOUNT[head] + popcount(raw, first + 1, last) + POPCOUNT[raw[last] & (0xff00 >> (b - 8 * last))];
}

/** 32 bits of the mask from bit `pos` on, bit pos in the most significant (zero past the mask's end). */
export function maskBits(raw, pos, maskBytes) {
  const i = pos >>> 3;
  const shift = pos & 7;
  const w = maskWord(raw, i, maskBytes);
  if (shift === 0) return w;
  return (w << shift) | ((i + 4 < maskBytes ? raw[i + 4] : 0) >>> (8 - shift));
}

/** The values of a checked sparse stream, in stream order, zeros included (a typed array of the stream's width). */
function sparseWords(raw, values, width, planes, k) {
  const maskBytes = Math.floor((values + 7) / 8);
  const nonZero = words(raw, maskBytes, k, width, planes ? k : 1);
  const out = width === 1 ? new Uint8Array(values) : width === 2 ? new Uint16Array(values) : new Uint32Array(values);
  let next = 0;
  for (let i = 0; i < maskBytes; i += 4) {
    for (let w = maskWord(raw, i, maskBytes); w !== 0;) {
      const bit = Math.clz32(w);
      w ^= 1 << (31 - bit);
      const u = nonZero[next++];
      if (u === 0) throw new Error('sparse stream marks a zero value as non-zero');
      out[8 * i + bit] = u;
    }
  }
  return out;
}

const SIGNED = { 1: Int8Array, 2: Int16Array, 4: Int32Array };

/**
 * Inverse of the encoder's pack: the values in splat-major order (value of splat j, component c at
 * j*components + c), in a typed array of the stream's width: signed (Int8Array, Int16Array or Int32Array), zigzag
 * undone, or unsigned (Uint8Array, Uint16Array or Uint32Array), then a view of `raw` itself where the values lie in
 * that order already. `raw` has exactly rawLength bytes (the caller checks). Throws Error for a sparse stream that
 * is not as the encoder writes it.
 */
export function unpack(raw, count, components, width, layout, signed) {
  const values = count * components;
  const planes = (layout & BYTE_PLANES) !== 0 && width > 1;
  const major = (layout & COMPONENT_MAJOR) !== 0 && components > 1;
  const src = layout & SPARSE ? sparseWords(raw, values, width, planes, sparseCount(raw, values, width))
    : words(raw, 0, values, width, planes ? values : 1);
  if (!major) {
    if (!signed) return src;
    const out = new SIGNED[width](values);
    for (let i = 0; i < values; i++) {
      const u = src[i];
      out[i] = (u >>> 1) ^ -(u & 1);
    }
    return out;
  }
  const out = signed ? new SIGNED[width](values) : new src.constructor(values);
  // component-major: value c*count + j of the stream is component c of splat j
  for (let c = 0, p = 0; c < components; c++) {
    if (signed) {
      for (let d = c; d < values; d += components) {
        const u = src[p++];
        out[d] = (u >>> 1) ^ -(u & 1);
      }
    } else {
      for (let d = c; d < values; d += components) out[d] = src[p++];
    }
  }
  return out;
}
