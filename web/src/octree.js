// The octree of positions (thesis 8.1, Eq. 8.1): splatpress/codec/octree.py's decoder.
//
// One byte per node, the child occupancy (bit i: a child in octant i = x + 2y + 4z), 0 for a leaf; depth first,
// or level by level (LEVEL_ORDER). Leaves are the splat order. Every step of a walk consumes one byte, so a
// walk ends within the stream's length; cells stay below 2^32 per axis (depth <= MAX_DEPTH), exact in float64.

export const MAX_DEPTH = 32;

export const DECODE_ERRORS = {
  1: 'the octree ends in the middle of a node',
  2: `the octree is deeper than ${MAX_DEPTH} levels`,
  3: 'the octree has more leaves than the header says',
  4: 'bytes follow the last octree node',
  5: 'the octree has fewer leaves than the header says',
};

const POPCOUNT = new Uint8Array(256).map((_, b) => {
  let c = 0;
  for (let x = b; x; x &= x - 1) c++;
  return c;
});
const popcount = (b) => POPCOUNT[b];
/** The index of the lowest set bit of a non-zero byte. */
const lowestBit = (b) => 31 - Math.clz32(b & -b);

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
    for (let p = pos; p < pos + count; p++) below += popcount(lev[p]);
    pos += count;
    levels++;
    count = below;
  }
  if (pos !== n) return { status: 4, occupancy: out };
  starts[levels] = n;
  const before = new Float64Array(n + 1); // children of the nodes before p
  for (let p = 0; p < n; p++) before[p + 1] = before[p] + popcount(lev[p]);
  const next = new Float64Array(MAX_DEPTH + 2);
  const left = new Float64Array(MAX_DEPTH + 2);
  out[0] = lev[0];
  let k = 1;
  let top = -1;
  if (lev[0] !== 0) {
    top = 0;
    next[0] = starts[1];
    left[0] = popcount(lev[0]);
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
      left[top + 1] = popcount(lev[node]);
      top++;
    }
  }
  return { status: 0, occupancy: out };
}

/** Walk depth-first bytes: {status, depths (Uint8Array), cells (Float64Array, 3 per leaf)}. */
export function decodeLeaves(occ, numLeaves) {
  const depths = new Uint8Array(numLeaves);
  const cells = new Float64Array(3 * numLeaves);
  const n = occ.length;
  if (n === 0) return { status: numLeaves === 0 ? 0 : 5, depths, cells };
  const mask = new Int32Array(MAX_DEPTH + 1);
  const px = new Float64Array(MAX_DEPTH + 1);
  const py = new Float64Array(MAX_DEPTH + 1);
  const pz = new Float64Array(MAX_DEPTH + 1);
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
      px[depth] = x;
      py[depth] = y;
      pz[depth] = z;
      const k = lowestBit(b);
      mask[depth] = b & (b - 1);
      x = 2 * x + (k & 1);
      y = 2 * y + ((k >> 1) & 1);
      z = 2 * z + ((k >> 2) & 1);
      depth++;
      continue;
    }
    if (leaf >= numLeaves) return { status: 3, depths, cells };
    depths[leaf] = depth;
    cells[3 * leaf] = x;
    cells[3 * leaf + 1] = y;
    cells[3 * leaf + 2] = z;
    leaf++;
    while (depth > 0 && mask[depth - 1] === 0) depth--;
    if (depth === 0) break;
    const m = mask[depth - 1];
    const k = lowestBit(m);
    mask[depth - 1] = m & (m - 1);
    x = 2 * px[depth - 1] + (k & 1);
    y = 2 * py[depth - 1] + ((k >> 1) & 1);
    z = 2 * pz[depth - 1] + ((k >> 2) & 1);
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
  const cells = new Float64Array(3 * numLeaves);
  const n = lev.length;
  if (n === 0) return { status: numLeaves === 0 ? 0 : 5, depths, cells };
  const starts = new Float64Array(MAX_DEPTH + 2);
  let pos = 0;
  let count = 1;
  let levels = 0;
  while (count > 0) {
    if (levels > MAX_DEPTH) return { status: 2, depths, cells };
    if (pos + count > n) return { status: 1, depths, cells };
    starts[levels] = pos;
    let below = 0;
    for (let p = pos, end = pos + count; p < end; p++) below += POPCOUNT[lev[p]];
    pos += count;
    levels++;
    count = below;
  }
  if (pos !== n) return { status: 4, depths, cells };
  starts[levels] = n;
  // per depth d of the stack: the parent's remaining child mask, its cell, and the level-order index of the next
  // child (at depth d + 1) to visit; cursor[d]: the first child of the next non-leaf node met at depth d
  const mask = new Int32Array(MAX_DEPTH + 1);
  const px = new Float64Array(MAX_DEPTH + 1);
  const py = new Float64Array(MAX_DEPTH + 1);
  const pz = new Float64Array(MAX_DEPTH + 1);
  const next = new Float64Array(MAX_DEPTH + 1);
  const cursor = new Float64Array(MAX_DEPTH + 2);
  for (let d = 0; d < levels; d++) cursor[d] = starts[d + 1];
  let leaf = 0;
  const root = lev[0];
  if (root === 0) {
    if (numLeaves < 1) return { status: 3, depths, cells };
    leaf = 1;
  } else {
    mask[0] = root;
    next[0] = cursor[0];
    cursor[0] += POPCOUNT[root];
    let top = 0;
    while (top >= 0) {
      const m = mask[top];
      if (m === 0) {
        top--;
        continue;
      }
      const k = 31 - Math.clz32(m & -m);
      mask[top] = m & (m - 1);
      const node = next[top]++;
      const x = 2 * px[top] + (k & 1);
      const y = 2 * py[top] + ((k >> 1) & 1);
      const z = 2 * pz[top] + ((k >> 2) & 1);
      const b = lev[node];
      if (b !== 0) {
        const d = top + 1;
        mask[d] = b;
        px[d] = x;
        py[d] = y;
        pz[d] = z;
        next[d] = cursor[d];
        cursor[d] += POPCOUNT[b];
        top = d;
      } else {
        if (leaf >= numLeaves) return { status: 3, depths, cells };
        depths[leaf] = top + 1;
        cells[3 * leaf] = x;
        cells[3 * leaf + 1] = y;
        cells[3 * leaf + 2] = z;
        leaf++;
      }
    }
  }
  if (leaf !== numLeaves) return { status: 5, depths, cells };
  return { status: 0, depths, cells };
}
