// Integer streams: the byte layouts of splatpress/codec/streams.py, read back.
//
// A stream holds an (count, components) integer array. Signed attributes are zigzag-coded (0, -1, 1, -2, ... ->
// 0, 1, 2, 3, ...), values are 1, 2 or 4 bytes wide, and three layout bits say how they were laid out:
// COMPONENT_MAJOR (component 0 of every splat first), BYTE_PLANES (lowest byte of every value first), SPARSE (a
// most-significant-bit-first mask of the non-zero values, then those values, then zero bytes).

export const COMPONENT_MAJOR = 1;
export const BYTE_PLANES = 2;
export const SPARSE = 4;
export const LAYOUT_BITS = COMPONENT_MAJOR | BYTE_PLANES | SPARSE;
export const LEVEL_ORDER = 8;
export const OCTREE_LAYOUT_BITS = LEVEL_ORDER;
export const WIDTHS = [1, 2, 4];

/** Bytes of a stream's serialized values: a function of the counts and the layout alone. */
export function rawLength(count, components, width, layout) {
  const values = count * components;
  return values * width + (layout & SPARSE ? Math.floor((values + 7) / 8) : 0);
}

const POPCOUNT = new Uint8Array(256).map((_, b) => {
  let c = 0;
  for (let x = b; x; x &= x - 1) c++;
  return c;
});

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

/**
 * Inverse of the encoder's pack: the values in splat-major order (value of splat j, component c at
 * j*components + c), as an Int32Array when `signed` (zigzag undone), else a Uint32Array. `raw` has exactly
 * rawLength bytes (the caller checks). Throws Error for a sparse stream that is not as the encoder writes it.
 *
 * One pass over the bytes: each value is read, zigzag-decoded and written straight to its splat-major place
 * (a sparse stream writes only its non-zero values into the zero-filled output).
 */
export function unpack(raw, count, components, width, layout, signed) {
  const values = count * components;
  const planes = (layout & BYTE_PLANES) !== 0 && width > 1;
  const major = (layout & COMPONENT_MAJOR) !== 0 && components > 1;
  const out = signed ? new Int32Array(values) : new Uint32Array(values);
  if (layout & SPARSE) {
    const maskBytes = Math.floor((values + 7) / 8);
    const pad = 8 * maskBytes - values;
    if (pad && raw[maskBytes - 1] & ((1 << pad) - 1)) throw new Error('sparse mask has bits set past its end');
    let k = 0;
    for (let i = 0; i < maskBytes; i++) k += POPCOUNT[raw[i]];
    if (!allZero(raw, maskBytes + k * width)) throw new Error('sparse stream has non-zero bytes after its values');
    // the k non-zero values start at maskBytes: little-endian, or byte planes k bytes apart
    const p0 = maskBytes;
    const step = planes ? 1 : width;
    const plane = planes ? k : 1;
    let next = 0;
    for (let i = 0; i < maskBytes; i++) {
      // set bits from the most significant (value 8i) down
      for (let b = raw[i]; b !== 0;) {
        const bit = Math.clz32(b) - 24;
        b ^= 0x80 >>> bit;
        const v = 8 * i + bit;
        const p = p0 + next * step;
        let u = raw[p];
        if (width === 2) u |= raw[p + plane] << 8;
        else if (width === 4) u |= (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
        next++;
        if (u === 0) throw new Error('sparse stream marks a zero value as non-zero');
        const d = major ? (v % count) * components + Math.floor(v / count) : v;
        out[d] = signed ? (u >>> 1) ^ -(u & 1) : u;
      }
    }
    return out;
  }
  // dense: value k of the stream (component c of splat j when component-major) goes to splat-major place d
  const outer = major ? components : 1;
  const inner = major ? count : values;
  const stride = major ? components : 1;
  const step = planes ? 1 : width;
  const plane = planes ? values : 1;
  for (let c = 0, p = 0; c < outer; c++) {
    for (let j = 0, d = c; j < inner; j++, d += stride, p += step) {
      let u = raw[p];
      if (width === 2) u |= raw[p + plane] << 8;
      else if (width === 4) u |= (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
      out[d] = signed ? (u >>> 1) ^ -(u & 1) : u;
    }
  }
  return out;
}

/**
 * unpack for a signed stream whose values are wanted as float32(q) / float32(divisor) in a larger float32 array:
 * component c of splat j goes to out[j * stride + offset + c]. The same checks and refusals as unpack, in the same
 * order, without the integer array between (for the lighting's AC stream, most of a scene's bytes: its values
 * land in the SH array in one pass). A sparse stream writes its non-zero values only; a zero is +0 in the
 * zero-filled `out` as float32(0) / divisor is. Returns false when a value is not finite (float32 overflow).
 */
export function unpackScaled(raw, count, components, width, layout, out, stride, offset, divisor) {
  const values = count * components;
  const planes = (layout & BYTE_PLANES) !== 0 && width > 1;
  const major = (layout & COMPONENT_MAJOR) !== 0 && components > 1;
  const pf = Math.fround(divisor);
  const fround = Math.fround;
  let finite = true;
  if (layout & SPARSE) {
    const maskBytes = Math.floor((values + 7) / 8);
    const pad = 8 * maskBytes - values;
    if (pad && raw[maskBytes - 1] & ((1 << pad) - 1)) throw new Error('sparse mask has bits set past its end');
    let k = 0;
    for (let i = 0; i < maskBytes; i++) k += POPCOUNT[raw[i]];
    if (!allZero(raw, maskBytes + k * width)) throw new Error('sparse stream has non-zero bytes after its values');
    const p0 = maskBytes;
    const step = planes ? 1 : width;
    const plane = planes ? k : 1;
    // value v is (splat, component) = (v / components, v % components), or (v % count, v / count) when
    // component-major
    const rowLength = major ? count : components;
    let next = 0;
    for (let i = 0; i < maskBytes; i++) {
      for (let b = raw[i]; b !== 0;) {
        const bit = Math.clz32(b) - 24;
        b ^= 0x80 >>> bit;
        const v = 8 * i + bit;
        const p = p0 + next * step;
        let u = raw[p];
        if (width === 2) u |= raw[p + plane] << 8;
        else if (width === 4) u |= (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
        next++;
        if (u === 0) throw new Error('sparse stream marks a zero value as non-zero');
        const row = Math.floor(v / rowLength);
        const col = v - row * rowLength;
        const d = major ? col * stride + offset + row : row * stride + offset + col;
        const x = fround(fround((u >>> 1) ^ -(u & 1)) / pf);
        if (x - x !== 0) finite = false;
        out[d] = x;
      }
    }
    return finite;
  }
  const step = planes ? 1 : width;
  const plane = planes ? values : 1;
  if (major) {
    for (let c = 0, p = 0; c < components; c++) {
      for (let j = 0, d = offset + c; j < count; j++, d += stride, p += step) {
        let u = raw[p];
        if (width === 2) u |= raw[p + plane] << 8;
        else if (width === 4) u |= (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
        const x = fround(fround((u >>> 1) ^ -(u & 1)) / pf);
        if (x - x !== 0) finite = false;
        out[d] = x;
      }
    }
  } else {
    for (let j = 0, p = 0; j < count; j++) {
      for (let c = 0, d = j * stride + offset; c < components; c++, d++, p += step) {
        let u = raw[p];
        if (width === 2) u |= raw[p + plane] << 8;
        else if (width === 4) u |= (raw[p + plane] << 8) | (raw[p + 2 * plane] << 16) | (raw[p + 3 * plane] << 24);
        const x = fround(fround((u >>> 1) ^ -(u & 1)) / pf);
        if (x - x !== 0) finite = false;
        out[d] = x;
      }
    }
  }
  return finite;
}
