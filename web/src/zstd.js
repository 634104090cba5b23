// Bounded zstd decompression of one stream: the JavaScript twin of splatpress/codec/entropy.py.
//
// The decoder is libzstd's own (compiled to WebAssembly, from the zstddec package), driven through
// ZSTD_decompressStream as the Python reader drives it, so that the two accept and refuse the same frames. The
// input may hold several frames back to back (and skippable frames); together they must decode to exactly
// `expected` bytes. Each frame's header is read here before libzstd starts on it, and a frame asking for a window
// beyond 2^20 bytes is refused (the Python reader's max_window_size), which bounds libzstd's allocation; output is
// taken at most 128 KiB at a time into a buffer, refused as soon as it passes `expected`. The buffer is allocated
// up front for `expected` bytes when they are at most OUTPUT_RATIO times the input's (as for most streams), else
// for that many, and grows with the real output beyond: what a forged frame makes us allocate before its output
// is real stays bounded by its own size. Input that ends inside a frame ends the data, as in the Python reader
// (the length check then refuses it).
import { ZSTD_WASM_BASE64 } from './zstd-wasm.js';

export const WINDOW_LOG = 20;
const MAX_WINDOW = 2 ** WINDOW_LOG;
const ZSTD_MAGIC = 0xfd2fb528;
const OUTPUT_RATIO = 64;

/** A frame is not valid zstd, asks for too much memory, or decodes to the wrong length. */
export class FrameError extends Error {}

let wasm = null;

function base64Bytes(text) {
  if (typeof Buffer !== 'undefined') return new Uint8Array(Buffer.from(text, 'base64'));
  const binary = atob(text);
  const out = new Uint8Array(binary.length);
  for (let i = 0; i < binary.length; i++) out[i] = binary.charCodeAt(i);
  return out;
}

function instance() {
  if (wasm) return wasm;
  const state = {};
  const imports = { env: { emscripten_notify_memory_growth: () => { state.heap = null; } } };
  const module = new WebAssembly.Module(base64Bytes(ZSTD_WASM_BASE64));
  state.exports = new WebAssembly.Instance(module, imports).exports;
  state.heapU8 = () => {
    if (!state.heap || state.heap.buffer !== state.exports.memory.buffer) {
      state.heap = new Uint8Array(state.exports.memory.buffer);
    }
    return state.heap;
  };
  state.view = () => new DataView(state.exports.memory.buffer);
  state.outSize = state.exports.ZSTD_DStreamOutSize() >>> 0;
  wasm = state;
  return wasm;
}

function u32(b, p) {
  return (b[p] | (b[p + 1] << 8) | (b[p + 2] << 16) | (b[p + 3] << 24)) >>> 0;
}

/** The window a zstd frame starting at `pos` asks for (0 for a skippable or unreadable header). */
function frameWindow(buf, pos) {
  if (pos + 6 > buf.length || u32(buf, pos) !== ZSTD_MAGIC) return 0;
  const fhd = buf[pos + 4];
  const fcsFlag = fhd >> 6;
  const single = (fhd >> 5) & 1;
  if (!single) {
    const wd = buf[pos + 5];
    const base = 2 ** (10 + (wd >> 3));
    return base + (base / 8) * (wd & 7);
  }
  const p = pos + 5 + [0, 1, 2, 4][fhd & 3];
  const fcsBytes = fcsFlag === 0 ? 1 : 1 << fcsFlag;
  if (p + fcsBytes > buf.length) return 0;
  let size = 0;
  for (let i = 0; i < fcsBytes; i++) size += buf[p + i] * 2 ** (8 * i);
  return fcsBytes === 2 ? size + 256 : size;
}

const isError = (ret) => (ret >>> 0) > 0xffffff00;

/** Whether the `count` bytes of `heap` from `start` (4-byte aligned, as malloc's blocks are) are all zero. */
function zeroBytes(heap, start, count) {
  const words = count >>> 2;
  const w = new Int32Array(heap.buffer, start, words);
  let acc = 0;
  // 64 words at a time, to stop soon after the first non-zero one
  for (let i = 0; i < words && acc === 0; i += 64) {
    for (let j = i, end = Math.min(words, i + 64); j < end; j++) acc |= w[j];
  }
  for (let i = start + 4 * words; i < start + count; i++) acc |= heap[i];
  return acc === 0;
}

/**
 * Decode the zstd frames of `frame` (a Uint8Array), which must produce exactly `expected` bytes.
 * Throws FrameError otherwise. Returns a Uint8Array of `expected` bytes.
 */
export function decompress(frame, expected) {
  let out = new Uint8Array(Math.min(expected, Math.max(1 << 16, OUTPUT_RATIO * frame.length)));
  let length = 0;
  const big = (n) => n.toLocaleString('en-US');
  if (frame.length) {
    const z = instance();
    const x = z.exports;
    const input = x.malloc(frame.length);
    const buffers = x.malloc(24); // ZSTD_inBuffer {src, size, pos}, ZSTD_outBuffer {dst, size, pos}
    const dst = x.malloc(z.outSize);
    const dctx = x.ZSTD_createDCtx();
    try {
      if (!input || !buffers || !dst || !dctx) throw new FrameError('cannot be decoded (out of memory)');
      z.heapU8().set(frame, input);
      let pos = 0;
      let atFrameStart = true;
      while (pos < frame.length) {
        if (atFrameStart && frameWindow(frame, pos) > MAX_WINDOW) {
          throw new FrameError('is not valid zstd data (Frame requires too much memory for decoding)');
        }
        let view = z.view();
        view.setUint32(buffers, input, true);
        view.setUint32(buffers + 4, frame.length, true);
        view.setUint32(buffers + 8, pos, true);
        view.setUint32(buffers + 12, dst, true);
        view.setUint32(buffers + 16, z.outSize, true);
        view.setUint32(buffers + 20, 0, true);
        const ret = x.ZSTD_decompressStream(dctx, buffers + 12, buffers);
        if (isError(ret)) throw new FrameError(`is not valid zstd data (libzstd error ${-(ret | 0)})`);
        view = z.view();
        const newPos = view.getUint32(buffers + 8, true);
        const produced = view.getUint32(buffers + 20, true);
        if (length + produced > expected) {
          throw new FrameError(`decodes to more than the ${big(expected)} bytes the header implies`);
        }
        if (length + produced > out.length) {
          let size = out.length;
          while (size < length + produced) size *= 2;
          const grown = new Uint8Array(Math.min(expected, size));
          grown.set(out.subarray(0, length));
          out = grown;
        }
        // `out` starts zero-filled: runs of zeros (a sparse stream's tail) need no copy, and its pages no writing
        if (!zeroBytes(z.heapU8(), dst, produced)) out.set(z.heapU8().subarray(dst, dst + produced), length);
        length += produced;
        atFrameStart = ret === 0;
        if (newPos === pos && produced === 0) break; // no progress: the input ends inside a frame
        pos = newPos;
      }
    } finally {
      if (dctx) x.ZSTD_freeDCtx(dctx);
      x.free(dst);
      x.free(buffers);
      x.free(input);
    }
  }
  if (length !== expected) {
    throw new FrameError(`decodes to ${big(length)} bytes, the header implies ${big(expected)} (truncated or corrupt)`);
  }
  return out.length === length ? out : out.subarray(0, length);
}
