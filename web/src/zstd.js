// Bounded zstd decompression of one stream: the JavaScript twin of splatpress/codec/entropy.py.
//
// The input may hold several zstd frames back to back (and skippable frames); together they must decode to exactly
// `expected` bytes. Every frame header is read here before the decoder (fzstd) sees it, so a frame that asks for a
// window beyond 2^20 bytes is refused before anything is allocated, and output is gathered block by block
// (fzstd's streaming decoder hands over at most one block, 128 KiB, at a time) into a buffer that grows with the
// real output and is refused as soon as it passes `expected`: a forged frame can never make us allocate for a
// claimed size.
import { Decompress } from 'fzstd';

export const WINDOW_LOG = 20;
const MAX_WINDOW = 2 ** WINDOW_LOG;
const ZSTD_MAGIC = 0xfd2fb528;

/** A frame is not valid zstd, asks for too much memory, or decodes to the wrong length. */
export class FrameError extends Error {}

function u32(b, p) {
  return (b[p] | (b[p + 1] << 8) | (b[p + 2] << 16) | (b[p + 3] << 24)) >>> 0;
}

/**
 * The header of the zstd frame at `pos`: {kind: 'skip', end} for a skippable frame, or {kind: 'zstd'} with the
 * window and content size; null when the input ends inside the header.
 */
function frameHeader(buf, pos) {
  if (pos + 4 > buf.length) return null;
  const magic = u32(buf, pos);
  if ((magic & 0xfffffff0) >>> 0 === 0x184d2a50) {
    if (pos + 8 > buf.length) return null;
    return { kind: 'skip', end: pos + 8 + u32(buf, pos + 4) };
  }
  if (magic !== ZSTD_MAGIC) throw new FrameError('is not valid zstd data (unknown frame descriptor)');
  if (pos + 5 > buf.length) return null;
  const fhd = buf[pos + 4];
  const fcsFlag = fhd >> 6;
  const single = (fhd >> 5) & 1;
  const reserved = (fhd >> 3) & 1;
  const checksum = (fhd >> 2) & 1;
  const dictFlag = fhd & 3;
  if (reserved) throw new FrameError('is not valid zstd data (reserved frame header bit set)');
  let p = pos + 5;
  let window = 0;
  if (!single) {
    if (p + 1 > buf.length) return null;
    const wd = buf[p++];
    const exponent = wd >> 3;
    const base = 2 ** (10 + exponent);
    window = base + (base / 8) * (wd & 7);
  }
  const dictBytes = [0, 1, 2, 4][dictFlag];
  if (p + dictBytes > buf.length) return null;
  let dictId = 0;
  for (let i = 0; i < dictBytes; i++) dictId += buf[p + i] * 2 ** (8 * i);
  p += dictBytes;
  const fcsBytes = fcsFlag === 0 ? single : 1 << fcsFlag;
  if (p + fcsBytes > buf.length) return null;
  let contentSize = -1;
  if (fcsBytes) {
    contentSize = 0;
    for (let i = 0; i < fcsBytes; i++) contentSize += buf[p + i] * 2 ** (8 * i);
    if (fcsBytes === 2) contentSize += 256;
  }
  p += fcsBytes;
  if (single) window = contentSize;
  if (dictId !== 0) throw new FrameError('is not valid zstd data (the frame needs a dictionary)');
  if (window > MAX_WINDOW) {
    throw new FrameError('is not valid zstd data (the frame needs a window larger than 2^20 bytes)');
  }
  return { kind: 'zstd', start: pos, blocks: p, checksum, contentSize };
}

/**
 * Where the zstd frame whose blocks start at `p` ends (after its checksum), or -1 when the input ends inside it.
 */
function frameEnd(buf, p, checksum) {
  for (;;) {
    if (p + 3 > buf.length) return -1;
    const b0 = buf[p] | (buf[p + 1] << 8) | (buf[p + 2] << 16);
    const last = b0 & 1;
    const type = (b0 >> 1) & 3;
    const size = b0 >>> 3;
    if (type === 3) throw new FrameError('is not valid zstd data (reserved block type)');
    p += 3 + (type === 1 ? 1 : size);
    if (p > buf.length) return -1;
    if (last) {
      p += 4 * checksum;
      return p > buf.length ? -1 : p;
    }
  }
}

/**
 * Decode the zstd frames of `frame` (a Uint8Array), which must produce exactly `expected` bytes.
 * Throws FrameError otherwise. Returns a Uint8Array of `expected` bytes.
 */
export function decompress(frame, expected) {
  let out = new Uint8Array(Math.min(expected, 1 << 16));
  let length = 0;
  const append = (chunk) => {
    if (length + chunk.length > expected) {
      throw new FrameError(`decodes to more than the ${expected.toLocaleString('en-US')} bytes the header implies`);
    }
    if (length + chunk.length > out.length) {
      let size = out.length;
      while (size < length + chunk.length) size *= 2;
      const grown = new Uint8Array(Math.min(expected, size));
      grown.set(out.subarray(0, length));
      out = grown;
    }
    out.set(chunk, length);
    length += chunk.length;
  };
  let pos = 0;
  while (pos < frame.length) {
    const header = frameHeader(frame, pos);
    if (header === null) break; // the input ends inside a frame header: nothing more decodes
    if (header.kind === 'skip') {
      if (header.end > frame.length) break;
      pos = header.end;
      continue;
    }
    const end = frameEnd(frame, header.blocks, header.checksum);
    const stop = end < 0 ? frame.length : end;
    const before = length;
    const stream = new Decompress((chunk) => {
      if (chunk.length) append(chunk);
    });
    try {
      stream.push(frame.subarray(pos, stop), true);
    } catch (exc) {
      if (exc instanceof FrameError) throw exc;
      // fzstd code 5: the input ends inside the frame, which the reference decoder reads as the end of the data
      if (!(end < 0 && exc && exc.code === 5)) {
        throw new FrameError(`is not valid zstd data (${exc && exc.message ? exc.message : 'invalid data'})`);
      }
    }
    if (end < 0) break;
    if (header.checksum) throw new FrameError('is not valid zstd data (frame checksums are not supported)');
    if (header.contentSize >= 0 && length - before !== header.contentSize) {
      throw new FrameError('is not valid zstd data (the frame decodes to another size than its header says)');
    }
    pos = end;
  }
  if (length !== expected) {
    const got = length.toLocaleString('en-US');
    throw new FrameError(`decodes to ${got} bytes, the header implies ${expected.toLocaleString('en-US')} ` +
      '(truncated or corrupt)');
  }
  return out.length === length ? out : out.subarray(0, length);
}
