// The octree of positions (thesis 8.1, Eq. 8.1): splatpress/codec/octree.py's decoder.
//
// One byte per node, the child occupancy (bit i: a child in octant i = x + 2y + 4z), 0 for a leaf; depth first,
// or level by level (LEVEL_ORDER). Leaves are the splat order. Every step of a walk consumes one byte, so a
// walk ends within the stream's length; cells stay below 2^32 per axis (depth <= MAX_DEPTH), exact in float64 and
// in a Uint32Array.
import { POPCOUNT, popcount } from './streams.js';

export const MAX_DEPTH = 32;

export const DECODE_ERRORS = {
  1: 'the octree ends in the middle of a node',
  2: `the octree is deeper than ${MAX_DEPTH} levels`,
  3: 'the octree has more leaves than the header says',
  4: 'bytes follow the last octree node',
  5: 'the octree has fewer leaves than the header says',
};


/** Depth-first bytes from level-order bytes: {status, occupancy} (status 0 when valid). */
export function fromLevelOrder(lev) {
  const n = lev.length;
  const out = new Uint8Array(n);
  if (n === 0) return { status: 0, occupancy: out };
  const starts = new Float64Array(MAX_DEPTH + 2);
  let pos = 0;
  let count = 1;
  let levels = 0;
  while (count > 0) {
    if (levels > MAX_DEPTH) return { status: 2, occupancy: out };
    if (pos + count > n) return { status: 1, occupancy: out };
    starts[levels] = pos;
    let below = 0;
    for (let p = pos; p < pos + count; p++) below += POPCOUNT[lev[p]];
    pos += count;
    levels++;
    count = below;
  }
  if (pos !== n) return { status: 4, occupancy: out };
  starts[levels] = n;
  const before = new Float64Array(n + 1); // children of the nodes before p
  for (let p = 0; p < n; p++) before[p + 1] = before[p] + POPCOUNT[lev[p]];
  const next = new Float64Array(MAX_DEPTH + 2);
  const left = new Float64Array(MAX_DEPTH + 2);
  out[0] = lev[0];
  let k = 1;
  let top = -1;
  if (lev[0] !== 0) {
    top = 0;
    next[0] = starts[1];
    left[0] = POPCOUNT[lev[0]];
  }
  while (top >= 0) {
    if (left[top] === 0) {
      top--;
      continue;
    }
    const node = next[top];
    next[top]++;
    left[top]--;
    out[k++] = lev[node];
    if (lev[node] !== 0) {
      next[top + 1] = starts[top + 2] + before[node] - before[starts[top + 1]];
      left[top + 1] = POPCOUNT[lev[node]];
      top++;
    }
  }
  return { status: 0, occupancy: out };
}

// Both walks below keep a stack of the nodes that still have children to visit (a node with one child is passed
// through without one): each step reads one node, and after a leaf the walk resumes at the next child of the
// deepest node with children left. Cells are below 2^32 per axis, exact in a Uint32Array.

/** Walk depth-first bytes: {status, depths (Uint8Array), cells (Uint32Array, 3 per leaf)}. */
export function decodeLeaves(occ, numLeaves) {
  const depths = new Uint8Array(numLeaves);
  const cells = new Uint32Array(3 * numLeaves);
  const n = occ.length;
  if (n === 0) return { status: numLeaves === 0 ? 0 : 5, depths, cells };
  // per stack entry: the node's remaining child mask, its cell and the depth of its children
  const mask = new Int32Array(MAX_DEPTH + 1);
  const px = new Uint32Array(MAX_DEPTH + 1);
  const py = new Uint32Array(MAX_DEPTH + 1);
  const pz = new Uint32Array(MAX_DEPTH + 1);
  const below = new Int32Array(MAX_DEPTH + 1);
  let top = 0;
  let pos = 0;
  let leaf = 0;
  let depth = 0;
  let x = 0;
  let y = 0;
  let z = 0;
  for (;;) {
    if (pos >= n) return { status: 1, depths, cells };
    const b = occ[pos++];
    if (b !== 0) {
      if (depth >= MAX_DEPTH) return { status: 2, depths, cells };
      const rest = b & (b - 1);
      if (rest !== 0) {
        mask[top] = rest;
        px[top] = x;
        py[top] = y;
        pz[top] = z;
        below[top] = depth + 1;
        top++;
      }
      const k = 31 - Math.clz32(b & -b);
      x = 2 * x + (k & 1);
      y = 2 * y + ((k >> 1) & 1);
      z = 2 * z + (k >> 2);
      depth++;
      continue;
    }
    if (leaf >= numLeaves) return { status: 3, depths, cells };
    depths[leaf] = depth;
    cells[3 * leaf] = x;
    cells[3 * leaf + 1] = y;
    cells[3 * leaf + 2] = z;
    leaf++;
    if (top === 0) break;
    const t = top - 1;
    const m = mask[t];
    const k = 31 - Math.clz32(m & -m);
    mask[t] = m & (m - 1);
    if (mask[t] === 0) top = t;
    x = 2 * px[t] + (k & 1);
    y = 2 * py[t] + ((k >> 1) & 1);
    z = 2 * pz[t] + (k >> 2);
    depth = below[t];
  }
  if (pos !== n) return { status: 4, depths, cells };
  if (leaf !== numLeaves) return { status: 5, depths, cells };
  return { status: 0, depths, cells };
}

/**
 * Walk level-order bytes straight to the leaves, in depth-first order: what decodeLeaves(fromLevelOrder(lev))
 * returns, with the same statuses, in one walk and without the depth-first copy. A first pass checks the levels
 * (their starts, the node count and the depth bound); the walk then visits the nodes depth first, and since it
 * meets the nodes of one level in their level order, the first child of each is found by a running cursor per
 * level.
 */
export function leavesFromLevelOrder(lev, numLeaves) {
  const depths = new Uint8Array(numLeaves);
  const cells = new Uint32Array(3 * numLeaves);
  const n = lev.length;
  if (n === 0) return { status: numLeaves === 0 ? 0 : 5, depths, cells };
  // cursor[d]: the level-order index of the first child of the next non-leaf node met at depth d
  const cursor = new Uint32Array(MAX_DEPTH + 2);
  let pos = 0;
  let count = 1;
  let levels = 0;
  while (count > 0) {
    if (levels > MAX_DEPTH) return { status: 2, depths, cells };
    if (pos + count > n) return { status: 1, depths, cells };
    const below = popcount(lev, pos, pos + count);
    pos += count;
    cursor[levels] = pos;
    levels++;
    count = below;
  }
  if (pos !== n) return { status: 4, depths, cells };
  // per stack entry: the node's remaining child mask, its cell, the depth of its children and the level-order index
  // of the next of them
  const mask = new Int32Array(MAX_DEPTH + 1);
  const px = new Uint32Array(MAX_DEPTH + 1);
  const py = new Uint32Array(MAX_DEPTH + 1);
  const pz = new Uint32Array(MAX_DEPTH + 1);
  const below = new Int32Array(MAX_DEPTH + 1);
  const next = new Uint32Array(MAX_DEPTH + 1);
  let top = 0;
  let node = 0;
  let leaf = 0;
  let depth = 0;
  let x = 0;
  let y = 0;
  let z = 0;
  for (;;) {
    const b = lev[node];
    if (b !== 0) {
      const first = cursor[depth];
      cursor[depth] = first + POPCOUNT[b];
      const rest = b & (b - 1);
      if (rest !== 0) {
        mask[top] = rest;
        px[top] = x;
        py[top] = y;
        pz[top] = z;
        below[top] = depth + 1;
        next[top] = first + 1;
        top++;
      }
      const k = 31 - Math.clz32(b & -b);
      x = 2 * x + (k & 1);
      y = 2 * y + ((k >> 1) & 1);
      z = 2 * z + (k >> 2);
      depth++;
      node = first;
      continue;
    }
    if (leaf >= numLeaves) return { status: 3, depths, cells };
    depths[leaf] = depth;
    cells[3 * leaf] = x;
    cells[3 * leaf + 1] = y;
    cells[3 * leaf + 2] = z;
    leaf++;
    if (top === 0) break;
    const t = top - 1;
    const m = mask[t];
    const k = 31 - Math.clz32(m & -m);
    mask[t] = m & (m - 1);
    if (mask[t] === 0) top = t;
    x = 2 * px[t] + (k & 1);
    y = 2 * py[t] + ((k >> 1) & 1);
    z = 2 * pz[t] + (k >> 2);
    depth = below[t];
    node = next[t]++;
  }
  if (leaf !== numLeaves) return { status: 5, depths, cells };
  return { status: 0, depths, cells };
}
