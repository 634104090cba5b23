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

/** `values` unsigned values of `width` bytes at `offset`, little-endian or in byte planes, as a Uint32Array. */
function readValues(buf, offset, values, width, planes) {
  const u = new Uint32Array(values);
  if (width === 1) {
    for (let i = 0; i < values; i++) u[i] = buf[offset + i];
  } else if (width === 2) {
    if (planes) {
      const p1 = offset + values;
      for (let i = 0; i < values; i++) u[i] = buf[offset + i] | (buf[p1 + i] << 8);
    } else {
      for (let i = 0, p = offset; i < values; i++, p += 2) u[i] = buf[p] | (buf[p + 1] << 8);
    }
  } else if (planes) {
    const p1 = offset + values;
    const p2 = p1 + values;
    const p3 = p2 + values;
    for (let i = 0; i < values; i++) {
      u[i] = (buf[offset + i] | (buf[p1 + i] << 8) | (buf[p2 + i] << 16) | (buf[p3 + i] << 24)) >>> 0;
    }
  } else {
    for (let i = 0, p = offset; i < values; i++, p += 4) {
      u[i] = (buf[p] | (buf[p + 1] << 8) | (buf[p + 2] << 16) | (buf[p + 3] << 24)) >>> 0;
    }
  }
  return u;
}

const POPCOUNT = new Uint8Array(256).map((_, b) => {
  let c = 0;
  for (let x = b; x; x &= x - 1) c++;
  return c;
});

/** Zigzag-decoded (v >>> 1, negated less one for odd v) values of `u`, transposed when component-major. */
function signedValues(u, count, components, major) {
  const out = new Int32Array(u.length);
  if (major) {
    for (let c = 0; c < components; c++) {
      for (let j = 0, k = c * count; j < count; j++, k++) {
        const v = u[k];
        out[j * components + c] = (v >>> 1) ^ -(v & 1);
      }
    }
  } else {
    for (let i = 0; i < u.length; i++) {
      const v = u[i];
      out[i] = (v >>> 1) ^ -(v & 1);
    }
  }
  return out;
}

function unsignedValues(u, count, components, major) {
  if (!major) return u;
  const out = new Uint32Array(u.length);
  for (let c = 0; c < components; c++) {
    for (let j = 0, k = c * count; j < count; j++, k++) out[j * components + c] = u[k];
  }
  return out;
}

/**
 * Inverse of the encoder's pack: the values in splat-major order (value of splat j, component c at
 * j*components + c), as an Int32Array when `signed` (zigzag undone), else a Uint32Array. `raw` has exactly
 * rawLength bytes (the caller checks). Throws Error for a sparse stream that is not as the encoder writes it.
 */
export function unpack(raw, count, components, width, layout, signed) {
  const values = count * components;
  const planes = (layout & BYTE_PLANES) !== 0 && width > 1;
  let u;
  if (layout & SPARSE) {
    const maskBytes = Math.floor((values + 7) / 8);
    const pad = 8 * maskBytes - values;
    if (pad && raw[maskBytes - 1] & ((1 << pad) - 1)) throw new Error('sparse mask has bits set past its end');
    let k = 0;
    for (let i = 0; i < maskBytes; i++) k += POPCOUNT[raw[i]];
    const end = maskBytes + k * width;
    for (let i = end; i < raw.length; i++) {
      if (raw[i]) throw new Error('sparse stream has non-zero bytes after its values');
    }
    const nonzero = readValues(raw, maskBytes, k, width, planes);
    for (let i = 0; i < k; i++) {
      if (nonzero[i] === 0) throw new Error('sparse stream marks a zero value as non-zero');
    }
    u = new Uint32Array(values);
    let next = 0;
    for (let i = 0; i < maskBytes; i++) {
      // set bits from the most significant (value 8i) down
      for (let b = raw[i]; b; b &= ~(0x80 >>> (Math.clz32(b) - 24))) u[8 * i + Math.clz32(b) - 24] = nonzero[next++];
    }
  } else {
    u = readValues(raw, 0, values, width, planes);
  }
  const major = (layout & COMPONENT_MAJOR) !== 0 && components > 1;
  return signed ? signedValues(u, count, components, major) : unsignedValues(u, count, components, major);
}
