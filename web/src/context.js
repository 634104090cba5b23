// Context-coded streams: the decoders of splatpress/codec/context_coding.py (docs/format.md, "Context-coded
// streams"). Values are coded as a zero flag, the bit length of the magnitude in a binary tree, the bits below the
// leading one and a sign; each with adaptive models chosen by the previous splat's value and the splat's earlier
// component; the three colour channels of an AC coefficient share a flag first. The octree's depth-first bytes are
// coded as "one child" (then its octant), "leaf", or the byte bit by bit, given depth and the parent's child count.
import { MAX_DEPTH } from './octree.js';
import { RangeDecoder, newModels } from './rangecoder.js';
import { POPCOUNT } from './streams.js';

const A_LEVELS = 24;
const B_LEVELS = 8;
const CONTEXTS = A_LEVELS * B_LEVELS;
const SIGN_CONTEXTS = 9;
const OCTREE_DEPTHS = 16;
const SIGNED = { 1: Int8Array, 2: Int16Array, 4: Int32Array };
const UNSIGNED = { 1: Uint8Array, 2: Uint16Array, 4: Uint32Array };

/** Bit length of 0 ≤ m < 2^32. */
const bitlen = (m) => 32 - Math.clz32(m);

/** 0 for 0, 1 for 1, then two levels per octave (the bit below the leading one), capped at A_LEVELS − 1. */
function level(m) {
  if (m < 2) return m;
  const bl = bitlen(m);
  return Math.min(2 * (bl - 1) + ((m >>> (bl - 2)) & 1), A_LEVELS - 1);
}

const signClass = (v) => (v === 0 ? 0 : v > 0 ? 1 : 2);

/** The (count, components) integers of a context-coded stream, row-major, in the typed array `unpack` would give
 * for the width (signed or not). Throws Error for a frame its encoder cannot have written. */
export function decodeValues(frame, count, comps, width, signed) {
  const emax = 8 * width;
  let depth = 1;
  while (1 << depth < emax) depth++;
  const e1 = emax + 1;
  const mant0 = comps * CONTEXTS * (1 << depth);
  const low0 = mant0 + comps * CONTEXTS * e1 * 3;
  const sign0 = low0 + comps * e1 * emax;
  const group0 = sign0 + comps * SIGN_CONTEXTS;
  const models = newModels(group0 + 4 * comps);
  const group = comps > 3 && comps % 3 === 0 ? 3 : 1; // the colour channels of an AC coefficient share a flag
  const out = new (signed ? SIGNED : UNSIGNED)[width](count * comps);
  const rc = new RangeDecoder(frame, models);
  const topValue = 2 ** emax; // zigzag(v) must stay below 2^(8·width)
  for (let j = 0, at = 0; j < count; j++) {
    if (rc.pastEnd(8)) throw new Error('the coded values end before the last value (truncated)');
    let groupZero = false;
    for (let c = 0; c < comps; c++, at++) {
      if (group > 1 && c % group === 0) {
        let above = 0;
        let left = 0;
        for (let k = 0; k < group; k++) {
          if (j > 0 && out[at - comps + k] !== 0) above = 1;
          if (c > 0 && out[at - group + k] !== 0) left = 1;
        }
        groupZero = rc.bit(group0 + (c / group) * 4 + 2 * above + left) === 0;
      }
      if (groupZero) continue;
      const a = j > 0 ? level(Math.abs(out[at - comps])) : 0;
      const b = c === 0 ? 0 : 1 + Math.min(bitlen(Math.abs(out[at - 1])), B_LEVELS - 2);
      const ctx = c * CONTEXTS + a * B_LEVELS + b;
      const head = ctx * (1 << depth);
      if (rc.bit(head) === 0) continue; // out[at] is 0 already
      let node = 1;
      for (let k = 0; k < depth; k++) node = 2 * node + rc.bit(head + node);
      const e = node - (1 << depth) + 1;
      if (e > emax) throw new Error(`a value does not fit the stream's ${width}-byte width`);
      let m = 1;
      if (e >= 2) {
        const mb = mant0 + (ctx * e1 + e) * 3;
        const top = rc.bit(mb);
        m = 2 * m + top;
        if (e >= 3) m = 2 * m + rc.bit(mb + 1 + top);
        const lb = low0 + (c * e1 + e) * emax;
        for (let k = e - 4; k >= 0; k--) m = 2 * m + rc.bit(lb + k);
      }
      let x = m;
      if (signed) {
        const sa = j > 0 ? signClass(out[at - comps]) : 0;
        const sb = c > 0 ? signClass(out[at - 1]) : 0;
        if (rc.bit(sign0 + c * SIGN_CONTEXTS + sa * 3 + sb) === 1) x = -m;
        const zz = x >= 0 ? 2 * x : -2 * x - 1;
        if (zz >= topValue) throw new Error(`a value does not fit the stream's ${width}-byte width`);
      }
      out[at] = x;
    }
  }
  if (rc.pastEnd()) throw new Error('the coded values end before the last value (truncated)');
  return out;
}

/** The `nodes` depth-first occupancy bytes of a context-coded octree stream (a Uint8Array). */
export function decodeOctree(frame, nodes) {
  const models = newModels(OCTREE_DEPTHS * 9 * 512);
  const remaining = new Int32Array(MAX_DEPTH + 2);
  const parent = new Int32Array(MAX_DEPTH + 2);
  const occ = new Uint8Array(nodes);
  const rc = new RangeDecoder(frame, models);
  let d = 0;
  for (let k = 0; k < nodes; k++) {
    if (rc.pastEnd(8)) throw new Error('the coded occupancy ends before the last node (truncated)');
    const base = (Math.min(d, OCTREE_DEPTHS - 1) * 9 + (d > 0 ? parent[d] : 0)) * 512;
    let byte = 0;
    if (rc.bit(base) === 1) { // one child: its octant in 3 bits, high first
      let t = 1;
      for (let i = 0; i < 3; i++) t = 2 * t + rc.bit(base + 16 + t);
      byte = 1 << (t - 8);
    } else if (rc.bit(base + 1) === 0) { // not a leaf: the byte, octant 0 first
      let t = 1;
      for (let i = 0; i < 8; i++) {
        const bit = rc.bit(base + 256 + t);
        t = 2 * t + bit;
        byte |= bit << i;
      }
    }
    occ[k] = byte;
    if (byte !== 0 && d < MAX_DEPTH) {
      const pc = POPCOUNT[byte];
      remaining[d + 1] = pc;
      parent[d + 1] = pc;
      d++;
    } else {
      while (d > 0 && remaining[d] === 0) d--;
    }
    if (d > 0) remaining[d]--;
  }
  if (rc.pastEnd()) throw new Error('the coded occupancy ends before the last node (truncated)');
  return occ;
}
