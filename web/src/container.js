// The container (thesis 8.2, 8.3): header, stream table and frames; splatpress/codec/container.py's reader.
// docs/format.md gives the byte layout. Every count is checked against the format's limits and every length
// against the file's real size before anything is allocated.
import { CorruptFileError } from './errors.js';
import { MAX_DEPTH } from './octree.js';
import { CONTEXT_CODED, LAYOUT_BITS, LITTLE_ENDIAN, OCTREE_LAYOUT_BITS, WIDTHS, rawLength } from './streams.js';
import { FrameError, decompress } from './zstd.js';

export const MAGIC = [0x89, 0x53, 0x50, 0x4c, 0x41, 0x54, 0x50, 0x0a]; // "\x89SPLATP\n"
/** The newest version this build reads (3: context-coded streams); versions 1 (no precision classes) and 2
 * (precision classes) are read too. */
export const VERSION = 3;
export const VERSIONS = [1, 2, 3];
/** At most this many precision classes (splatpress/codec/precision.py). */
export const MAX_CLASSES = 4;
/** Attribute → bit of the header's precision mask (byte 35). */
export const PRECISION_BITS = { scale: 1, opacity: 2, rotation: 4, dc: 8, ac: 16 };
export const MAX_SPLATS = 2 ** 30;
export const FREE_SPLATS = 2 ** 16;
export const SINGLE_FRAME = 0;
export const PER_STREAM = 1;
export const FLAG_DC_DIFFERENTIAL = 1;
export const FLAG_CAMERAS = 2;
/** The scene was trained on a white background (3DGS's -w); clear: black. */
export const FLAG_WHITE_BACKGROUND = 4;
export const MAX_CAMERAS_JSON = 2 ** 22;
export const CAMERAS_FREE_BYTES = 2 ** 16;
export const CAMERAS_MAX_RATIO = 64;
export const UNKNOWN_ITERATION = 0xffffffff;
export const COLOUR_SPACES = ['rgb', 'ycocg'];
export const FIXED_SIZE = 140;
const PREFIX = 16;

/** [name, signed] of every stream, in file order. */
export const STREAMS = [
  ['octree', false],
  ['leaf_counts', false],
  ['scale', true],
  ['opacity', true],
  ['rotation', true],
  ['dc', true],
  ['ac', true],
];
/** The stream of the splats' precision classes, last, in files with classes only. */
export const PRECISION_STREAM = ['precision', false];

/** [name, signed] of the streams of a file whose header says `precisionClasses`. */
export function streamsOf(precisionClasses) {
  return precisionClasses > 1 ? [...STREAMS, PRECISION_STREAM] : STREAMS;
}

// CRC-32 by slicing: table t holds the CRC of byte n followed by t zero bytes, so that sixteen bytes (four
// little-endian words) are folded in per step (Kounavis and Berry, "A Systematic Approach to Building High
// Performance Software-Based CRC Generators").
const CRC_TABLES = (() => {
  const tables = new Int32Array(16 * 256);
  for (let n = 0; n < 256; n++) {
    let c = n;
    for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
    tables[n] = c;
  }
  for (let n = 0; n < 256; n++) {
    for (let t = 1; t < 16; t++) {
      const prev = tables[256 * (t - 1) + n];
      tables[256 * t + n] = tables[prev & 0xff] ^ (prev >>> 8);
    }
  }
  return tables;
})();

/** CRC-32 (the zlib polynomial) of `bytes`. */
export function crc32(bytes) {
  const t = CRC_TABLES;
  let c = -1;
  const n = bytes.length;
  let i = 0;
  if (LITTLE_ENDIAN) {
    for (; i < n && (bytes.byteOffset + i) % 4 !== 0; i++) c = t[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
    const words = 4 * Math.floor((n - i) / 16);
    const w = new Int32Array(bytes.buffer, bytes.byteOffset + i, words);
    for (let k = 0; k < words; k += 4) {
      const a = c ^ w[k];
      const b = w[k + 1];
      const d = w[k + 2];
      const e = w[k + 3];
      c = t[3840 + (a & 0xff)] ^ t[3584 + ((a >>> 8) & 0xff)] ^ t[3328 + ((a >>> 16) & 0xff)] ^ t[3072 + (a >>> 24)]
        ^ t[2816 + (b & 0xff)] ^ t[2560 + ((b >>> 8) & 0xff)] ^ t[2304 + ((b >>> 16) & 0xff)] ^ t[2048 + (b >>> 24)]
        ^ t[1792 + (d & 0xff)] ^ t[1536 + ((d >>> 8) & 0xff)] ^ t[1280 + ((d >>> 16) & 0xff)] ^ t[1024 + (d >>> 24)]
        ^ t[768 + (e & 0xff)] ^ t[512 + ((e >>> 8) & 0xff)] ^ t[256 + ((e >>> 16) & 0xff)] ^ t[e >>> 24];
    }
    i += 4 * words;
  }
  for (; i < n; i++) c = t[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return (c ^ -1) >>> 0;
}

function fmt(n) {
  return typeof n === 'bigint' ? n.toLocaleString('en-US') : Number(n).toLocaleString('en-US');
}

/** Whether `bytes` starts with the container's magic. */
export function isContainer(bytes) {
  if (bytes.length < MAGIC.length) return false;
  return MAGIC.every((b, i) => bytes[i] === b);
}

function validPf(name, what, value) {
  if (!(Number.isFinite(value) && value > 0 && value < 2 ** 24)) {
    throw new CorruptFileError(`${name}: invalid ${what} precision factor ${value}`);
  }
  return value;
}

/** Parse and validate the header, the stream table, the frame table and the checksum. */
export function readHeader(bytes, name = 'input') {
  const fail = (problem) => new CorruptFileError(`${name}: ${problem}`);
  const size = bytes.length;
  if (!isContainer(bytes)) throw fail('not a splatpress file (bad magic)');
  if (size < PREFIX) throw fail(`truncated header (${size} bytes)`);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const version = view.getUint16(8, true);
  const headerSize = view.getUint16(10, true);
  const crc = view.getUint32(12, true);
  if (!VERSIONS.includes(version)) {
    throw fail(`unsupported container version ${version} (this build reads versions ${VERSIONS.join(', ')})`);
  }
  if (size < FIXED_SIZE) throw fail(`truncated header (${size} of ${FIXED_SIZE} bytes)`);
  if (crc32(bytes.subarray(PREFIX)) !== crc) throw fail('checksum mismatch (the file is corrupted or truncated)');
  const n = view.getUint32(16, true);
  const nodes = view.getUint32(20, true);
  const leaves = view.getUint32(24, true);
  const degree = bytes[28];
  const colour = bytes[29];
  const channels = bytes[30];
  const frameMode = bytes[31];
  const flags = bytes[32];
  const rule = bytes[33];
  const classes = bytes[34];
  const mask = bytes[35];
  const f64 = (i) => view.getFloat64(36 + 8 * i, true);
  const origin = [f64(0), f64(1), f64(2)];
  const side = f64(3);
  const [positionPf, radius, scalePf, opacityPf, boost, rotationPf, dcPf, acPf] = [4, 5, 6, 7, 8, 9, 10, 11].map(f64);
  const iteration = view.getUint32(132, true);
  const numStreams = bytes[136];
  const numFrames = bytes[137];
  const reserved2 = view.getUint16(138, true);
  if (n > MAX_SPLATS) throw fail(`${fmt(n)} splats is more than the format allows (${fmt(MAX_SPLATS)})`);
  if (n > Math.max(FREE_SPLATS, size)) {
    throw fail(`${fmt(n)} splats cannot be held in ${fmt(size)} bytes (the format needs one byte per splat ` +
      `beyond ${fmt(FREE_SPLATS)})`);
  }
  if (leaves > n || (n > 0) !== (leaves > 0)) throw fail(`${fmt(leaves)} octree leaves cannot hold ${fmt(n)} splats`);
  if (nodes < leaves || nodes > (MAX_DEPTH + 1) * leaves) {
    throw fail(`${fmt(nodes)} octree nodes do not fit ${fmt(leaves)} leaves`);
  }
  if (degree > 3) throw fail(`SH degree ${degree} (0–3 supported)`);
  if (colour >= COLOUR_SPACES.length) throw fail(`unknown colour space ${colour}`);
  if (channels !== 3) throw fail(`${channels} colour channels (3 supported)`);
  if (frameMode !== SINGLE_FRAME && frameMode !== PER_STREAM) throw fail(`unknown frame mode ${frameMode}`);
  if (flags & ~(FLAG_DC_DIFFERENTIAL | FLAG_CAMERAS | FLAG_WHITE_BACKGROUND) || reserved2) {
    throw fail('unknown flags or non-zero reserved fields');
  }
  if (version === 1 && (classes || mask)) throw fail('precision classes in a version 1 file');
  const allBits = Object.values(PRECISION_BITS).reduce((a, b) => a | b, 0);
  const withClasses = version === 2 || (version === 3 && (classes || mask));
  if (withClasses && !(classes >= 2 && classes <= MAX_CLASSES && mask && !(mask & ~allBits))) {
    throw fail(`invalid precision classes (${classes} classes, attribute bits 0x${mask.toString(16)})`);
  }
  const precisionClasses = withClasses ? classes : 1;
  const streams = streamsOf(precisionClasses);
  if (rule !== 0 && rule !== 1) throw fail(`unknown position rule ${rule}`);
  if (numStreams !== streams.length) throw fail(`${numStreams} streams (expected ${streams.length})`);
  const hasCameras = (flags & FLAG_CAMERAS) !== 0;
  const streamFrames = frameMode === SINGLE_FRAME ? 1 : streams.length;
  const expectedFrames = streamFrames + (hasCameras ? 1 : 0);
  if (numFrames !== expectedFrames) {
    throw fail(`${numFrames} frames (frame mode ${frameMode} has ${expectedFrames})`);
  }
  if (![...origin, side, radius].every(Number.isFinite) || !(side > 0) || !(radius >= 0)) {
    throw fail('invalid octree root cube or position parameters');
  }
  validPf(name, 'position', positionPf);
  if (!(boost >= 0 && boost < 1)) throw fail(`invalid opacity boost ${boost}`);
  const expectedSize = FIXED_SIZE + 2 * numStreams + 8 * numFrames;
  if (headerSize !== expectedSize) throw fail(`header size ${headerSize} (expected ${expectedSize})`);
  if (size < headerSize) throw fail(`truncated stream table (${size} of ${headerSize} bytes)`);
  const widths = [];
  const layouts = [];
  streams.forEach(([stream], i) => {
    const w = bytes[FIXED_SIZE + 2 * i];
    const lay = bytes[FIXED_SIZE + 2 * i + 1];
    const allowed = stream === 'octree' ? OCTREE_LAYOUT_BITS : LAYOUT_BITS;
    const codedOk = lay === CONTEXT_CODED && version === 3 && frameMode === PER_STREAM;
    if (!WIDTHS.includes(w) || (lay & ~allowed && !codedOk) ||
        ((stream === 'octree' || stream === 'precision') && w !== 1)) {
      throw fail(`invalid width ${w} or layout ${lay} of the ${stream} stream`);
    }
    widths.push(w);
    layouts.push(lay);
  });
  const table = FIXED_SIZE + 2 * numStreams;
  const big = [];
  for (let i = 0; i < numFrames; i++) big.push(view.getBigUint64(table + 8 * i, true));
  const total = big.reduce((a, b) => a + b, 0n);
  if (total !== BigInt(size - headerSize)) {
    throw fail(`the frames take ${fmt(total)} bytes, the file has ${fmt(size - headerSize)} after the header`);
  }
  const frameLengths = big.map(Number); // each at most the file size now
  if (hasCameras && frameLengths[frameLengths.length - 1] < 4) throw fail('truncated cameras frame');
  if (version === 3 && !layouts.some((lay) => lay & CONTEXT_CODED)) {
    throw fail('a version 3 file without a context-coded stream');
  }
  return {
    numSplats: n,
    numNodes: nodes,
    numLeaves: leaves,
    shDegree: degree,
    colourSpace: COLOUR_SPACES[colour],
    frameMode,
    dcDifferential: (flags & FLAG_DC_DIFFERENTIAL) !== 0,
    whiteBackground: (flags & FLAG_WHITE_BACKGROUND) !== 0,
    positionRule: rule,
    origin,
    side,
    positionPf,
    extentRadius: radius,
    scalePf: validPf(name, 'scale', scalePf),
    opacityPf: validPf(name, 'opacity', opacityPf),
    opacityBoost: boost,
    rotationPf: validPf(name, 'rotation', rotationPf),
    dcPf: validPf(name, 'DC', dcPf),
    acPf: validPf(name, 'AC', acPf),
    iteration: iteration === UNKNOWN_ITERATION ? null : iteration,
    widths,
    layouts,
    frameLengths,
    headerSize,
    fileSize: size,
    hasCameras,
    streamFrames,
    version,
    precisionClasses,
    precisionAttributes: Object.keys(PRECISION_BITS).filter((a) => mask & PRECISION_BITS[a]),
    streams,
  };
}

/** (elements, components) of every stream, from the counts alone. */
export function streamShapes(h) {
  const n = h.numSplats;
  const m = (h.shDegree + 1) ** 2;
  const shapes = [[h.numNodes, 1], [h.numLeaves, 1], [n, 3], [n, 1], [n, 3], [n, 3], [n, 3 * (m - 1)]];
  return h.precisionClasses > 1 ? [...shapes, [n, 1]] : shapes;
}

export function rawLengths(h) {
  return streamShapes(h).map(([c, k], i) => rawLength(c, k, h.widths[i], h.layouts[i]));
}

/** The bytes of the cameras.json a file carries (null when it carries none), length-checked. */
export function readCamerasFrame(bytes, h, name = 'input') {
  if (!h.hasCameras) return null;
  const frameLength = h.frameLengths[h.frameLengths.length - 1];
  const start = h.headerSize + h.frameLengths.slice(0, -1).reduce((a, b) => a + b, 0);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const length = view.getUint32(start, true);
  if (length > MAX_CAMERAS_JSON) {
    throw new CorruptFileError(`${name}: the cameras claim ${fmt(length)} bytes, more than a file may carry ` +
      `(${fmt(MAX_CAMERAS_JSON)})`);
  }
  if (length > Math.max(CAMERAS_FREE_BYTES, CAMERAS_MAX_RATIO * frameLength)) {
    throw new CorruptFileError(`${name}: the cameras claim ${fmt(length)} bytes from a frame of ${fmt(frameLength)}`);
  }
  try {
    return decompress(bytes.subarray(start + 4, start + frameLength), length);
  } catch (exc) {
    if (exc instanceof FrameError) throw new CorruptFileError(`${name}: the cameras frame ${exc.message}`);
    throw exc;
  }
}

/** Decompress the frames of a file whose header readHeader accepted: one raw buffer per stream. */
export function readStreams(bytes, h, name = 'input') {
  const lengths = rawLengths(h);
  let offset = h.headerSize;
  const frames = [];
  for (let i = 0; i < h.streamFrames; i++) {
    frames.push(bytes.subarray(offset, offset + h.frameLengths[i]));
    offset += h.frameLengths[i];
  }
  try {
    if (h.frameMode === SINGLE_FRAME) {
      const whole = decompress(frames[0], lengths.reduce((a, b) => a + b, 0));
      const out = [];
      let pos = 0;
      for (const n of lengths) {
        out.push(whole.subarray(pos, pos + n));
        pos += n;
      }
      return out;
    }
    return h.streams.map(([stream], i) => {
      if (h.layouts[i] & CONTEXT_CODED) return frames[i]; // the context code itself (context.js)
      try {
        return decompress(frames[i], lengths[i]);
      } catch (exc) {
        if (exc instanceof FrameError) throw new FrameError(`the ${stream} stream ${exc.message}`);
        throw exc;
      }
    });
  } catch (exc) {
    if (exc instanceof FrameError) throw new CorruptFileError(`${name}: ${exc.message}`);
    throw exc;
  }
}
