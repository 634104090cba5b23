// Node tests of the decoder's parts against hand-made cases, and of the whole decoder against the Python
// decoder's output for a committed file (test/data/README.md). Run: npm test.
import assert from 'node:assert/strict';
import { createHash } from 'node:crypto';
import { execFileSync, spawnSync } from 'node:child_process';
import { existsSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join } from 'node:path';
import { test } from 'node:test';
import { fileURLToPath } from 'node:url';
import { crc32, readHeader } from '../src/container.js';
import { CorruptFileError, decode } from '../src/decode.js';
import { decodeLeaves, fromLevelOrder, leavesFromLevelOrder } from '../src/octree.js';
import { plyBytes } from '../src/ply.js';
import { BYTE_PLANES, COMPONENT_MAJOR, SPARSE, unpack } from '../src/streams.js';
import { decompress } from '../src/zstd.js';

const here = dirname(fileURLToPath(import.meta.url));
const seed = new Uint8Array(readFileSync(join(here, 'data', 'seed.splatpress')));

test('crc32 is zlib\'s (check value of "123456789")', () => {
  assert.equal(crc32(new TextEncoder().encode('123456789')), 0xcbf43926);
});

test('unpack: zigzag, widths, component-major, byte planes, sparse', () => {
  // values (2 splats x 2 components) -3, 2 / 0, 300 zigzag-coded: 5, 4, 0, 600
  const le16 = new Uint8Array([5, 0, 4, 0, 0, 0, 0x58, 0x02]);
  assert.deepEqual([...unpack(le16, 2, 2, 2, 0, true)], [-3, 2, 0, 300]);
  const major = new Uint8Array([5, 0, 0, 0, 4, 0, 0x58, 0x02]); // component 0 of both splats first
  assert.deepEqual([...unpack(major, 2, 2, 2, COMPONENT_MAJOR, true)], [-3, 2, 0, 300]);
  const planes = new Uint8Array([5, 4, 0, 0x58, 0, 0, 0, 0x02]); // low bytes, then high bytes
  assert.deepEqual([...unpack(planes, 2, 2, 2, BYTE_PLANES, true)], [-3, 2, 0, 300]);
  // sparse: mask 1101 0000 (msb first), the three non-zero values, one zero byte of padding to the raw length
  const sparse = new Uint8Array([0b11010000, 5, 4, 0x58 & 0xff, 0]);
  assert.deepEqual([...unpack(sparse, 2, 2, 1, SPARSE, false)], [5, 4, 0, 0x58]);
  assert.throws(() => unpack(new Uint8Array([0b11011000, 5, 4, 1, 0]), 2, 2, 1, SPARSE, false), /past its end/);
  assert.throws(() => unpack(new Uint8Array([0b11010000, 5, 0, 1, 0]), 2, 2, 1, SPARSE, false), /zero value/);
  assert.throws(() => unpack(new Uint8Array([0b11000000, 5, 4, 0, 9]), 2, 2, 1, SPARSE, false), /after its values/);
  assert.deepEqual([...unpack(new Uint8Array([255, 255, 255, 255]), 1, 1, 4, 0, true)], [-(2 ** 31)]);
  assert.deepEqual([...unpack(new Uint8Array([255, 255, 255, 255]), 1, 1, 4, 0, false)], [2 ** 32 - 1]);
});

test('octree: a hand-made tree, depth first and level by level', () => {
  // root with children in octants 0 and 7; octant 0 has a child in octant 3 (x=1, y=1, z=0); all else leaves
  const depthFirst = new Uint8Array([0b10000001, 0b00001000, 0, 0]);
  const r = decodeLeaves(depthFirst, 2);
  assert.equal(r.status, 0);
  assert.deepEqual([...r.depths], [2, 1]);
  assert.deepEqual([...r.cells], [1, 1, 0, 1, 1, 1]);
  const levels = new Uint8Array([0b10000001, 0b00001000, 0, 0]); // root; its two children; the grandchild
  assert.deepEqual([...fromLevelOrder(levels).occupancy], [...depthFirst]);
  assert.equal(decodeLeaves(depthFirst, 1).status, 3); // more leaves than the header says
  assert.equal(decodeLeaves(depthFirst, 3).status, 5); // fewer
  assert.equal(decodeLeaves(new Uint8Array([0b10000001, 0]), 2).status, 1); // ends inside a node
  assert.equal(decodeLeaves(new Uint8Array([0, 0]), 1).status, 4); // trailing bytes
  assert.equal(decodeLeaves(new Uint8Array(40).fill(1), 1).status, 2); // deeper than 32 levels
  assert.equal(fromLevelOrder(new Uint8Array([3, 0])).status, 1);
});

test('zstd: a hand-made raw-block frame, and refusals', () => {
  // magic, descriptor 0x20 (single segment, 1-byte content size), size 5, last raw block of 5 bytes
  const frame = new Uint8Array([0x28, 0xb5, 0x2f, 0xfd, 0x20, 5, 0x29, 0, 0, ...new TextEncoder().encode('hello')]);
  assert.equal(new TextDecoder().decode(decompress(frame, 5)), 'hello');
  assert.throws(() => decompress(frame, 4), /more than/);
  assert.throws(() => decompress(frame, 6), /decodes to 5 bytes/);
  assert.throws(() => decompress(frame.subarray(0, 10), 5), /decodes to 1 bytes/); // as far as the input goes
  const twice = new Uint8Array([...frame, ...frame]);
  assert.equal(decompress(twice, 10).length, 10); // frames back to back
  // a window of 2^21 (descriptor 0x00, window byte (21 - 10) << 3) is refused before decoding
  const wide = new Uint8Array([0x28, 0xb5, 0x2f, 0xfd, 0x00, 11 << 3, 0x29, 0, 0, 1, 2, 3, 4, 5]);
  assert.throws(() => decompress(wide, 5), /too much memory/);
  assert.throws(() => decompress(new Uint8Array([1, 2, 3, 4, 5, 6]), 5), /not valid zstd/);
});

test('the committed seed file decodes to the Python decoder\'s ply', () => {
  const scene = decode(seed, 'seed.splatpress');
  assert.equal(scene.numSplats, 300);
  assert.equal(scene.cameras.length, 4);
  const sha = createHash('sha256').update(plyBytes(scene)).digest('hex');
  assert.equal(sha, readFileSync(join(here, 'data', 'seed.ply.sha256'), 'utf8').trim());
});

test('header refusals: magic, version, checksum, truncation', () => {
  const h = readHeader(seed, 'x');
  assert.equal(h.numSplats, 300);
  const bad = (mutate) => {
    const b = seed.slice();
    mutate(b);
    return b;
  };
  assert.throws(() => decode(bad((b) => { b[0] = 0; }), 'x'), /bad magic/);
  assert.throws(() => decode(bad((b) => { b[8] = 2; }), 'x'), /version 2/);
  assert.throws(() => decode(bad((b) => { b[500] ^= 1; }), 'x'), /checksum/);
  assert.throws(() => decode(seed.subarray(0, 100), 'x'), /truncated/);
  assert.throws(() => decode(seed.subarray(0, seed.length - 1), 'x'), CorruptFileError);
});

test('the background flag: bit 2 of the flags byte says white, the splats unchanged; other bits refused', () => {
  assert.equal(readHeader(seed, 'x').whiteBackground, false);
  const flagged = (bits) => {
    const b = seed.slice();
    b[32] |= bits;
    new DataView(b.buffer).setUint32(12, crc32(b.subarray(16)), true);
    return b;
  };
  const white = decode(flagged(4), 'x');
  assert.equal(white.header.whiteBackground, true);
  assert.deepEqual(white.means, decode(seed, 'x').means);
  assert.throws(() => decode(flagged(8), 'x'), /unknown flags/);
});

test('bin/decode.mjs: a ply, or one line and exit 1 with no output', () => {
  const dir = mkdtempSync(join(tmpdir(), 'splatpress-test-'));
  try {
    const cli = join(here, '..', 'bin', 'decode.mjs');
    execFileSync(process.execPath, [cli, join(here, 'data', 'seed.splatpress'), join(dir, 'out.ply')]);
    const sha = createHash('sha256').update(readFileSync(join(dir, 'out.ply'))).digest('hex');
    assert.equal(sha, readFileSync(join(here, 'data', 'seed.ply.sha256'), 'utf8').trim());
    writeFileSync(join(dir, 'bad.splatpress'), seed.subarray(0, 1000));
    const run = spawnSync(process.execPath, [cli, join(dir, 'bad.splatpress'), join(dir, 'bad.ply')],
      { encoding: 'utf8' });
    assert.equal(run.status, 1);
    assert.equal(run.stderr.trim().split('\n').length, 1);
    assert.ok(!existsSync(join(dir, 'bad.ply')));
  } finally {
    rmSync(dir, { recursive: true, force: true });
  }
});

test('octree: the level-order walk gives what the depth-first walk of the converted bytes gives', () => {
  // random trees (as level-order bytes), and the same with a byte changed, cut short or grown
  let seed = 12345;
  const rand = () => {
    seed = (seed * 1103515245 + 12345) % 2 ** 31;
    return seed / 2 ** 31;
  };
  const cases = [new Uint8Array(0), new Uint8Array([0]), new Uint8Array([0, 0])];
  for (let t = 0; t < 300; t++) {
    const levels = [[1 + Math.floor(rand() * 255)]];
    const maxDepth = 1 + Math.floor(rand() * 6);
    for (let d = 1; d <= maxDepth; d++) {
      const children = levels[d - 1].reduce((a, b) => a + [...b.toString(2)].filter((c) => c === '1').length, 0);
      levels.push(Array.from({ length: children }, () => (d === maxDepth || rand() < 0.4 ? 0
        : 1 << Math.floor(rand() * 8) | (rand() < 0.5 ? 1 << Math.floor(rand() * 8) : 0))));
    }
    const lev = new Uint8Array(levels.flat());
    cases.push(lev);
    const bad = lev.slice();
    bad[Math.floor(rand() * bad.length)] ^= 1 << Math.floor(rand() * 8);
    cases.push(bad, lev.subarray(0, Math.floor(rand() * lev.length)), new Uint8Array([...lev, 0]));
  }
  cases.push(new Uint8Array(40).fill(1), new Uint8Array([...new Uint8Array(33).fill(1), 0])); // too deep / at most
  let valid = 0;
  for (const lev of cases) {
    const leaves = lev.filter((b) => b === 0).length; // of a valid tree
    for (const numLeaves of [leaves, leaves + 1, Math.max(0, leaves - 1)]) {
      const converted = fromLevelOrder(lev);
      const expected = converted.status ? { status: converted.status } : decodeLeaves(converted.occupancy, numLeaves);
      const got = leavesFromLevelOrder(lev, numLeaves);
      assert.equal(got.status, expected.status);
      if (!expected.status) {
        valid++;
        assert.deepEqual([...got.depths], [...expected.depths]);
        assert.deepEqual([...got.cells], [...expected.cells]);
      }
    }
  }
  assert.ok(valid > 200, `only ${valid} valid cases`);
});
