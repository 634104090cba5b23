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
import { ROWS, unpackLighting } from '../src/lighting.js';
import { decodeLeaves, fromLevelOrder, leavesFromLevelOrder } from '../src/octree.js';
import { plyBytes } from '../src/ply.js';
import {
  BYTE_PLANES, COMPONENT_MAJOR, SPARSE, countBits, maskBits, popcount, rawLength, unpack,
} from '../src/streams.js';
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

/** A deterministic generator of numbers in [0, 1). */
function generator(seed) {
  return () => {
    seed = (seed * 1103515245 + 12345) % 2 ** 31;
    return seed / 2 ** 31;
  };
}

/** The encoder's pack (splatpress.codec.streams.pack) of signed `values` (count x components, splat-major). */
function pack(values, count, components, layout) {
  const u = values.map((q) => (q < 0 ? -2 * q - 1 : 2 * q));
  const top = u.reduce((a, b) => Math.max(a, b), 0);
  const width = top < 2 ** 8 ? 1 : top < 2 ** 16 ? 2 : 4;
  const flat = layout & COMPONENT_MAJOR
    ? Array.from({ length: u.length }, (_, v) => u[(v % count) * components + Math.floor(v / count)]) : u;
  const body = (list) => {
    const out = new Uint8Array(list.length * width);
    list.forEach((x, i) => {
      for (let b = 0; b < width; b++) {
        out[layout & BYTE_PLANES ? b * list.length + i : i * width + b] = Math.floor(x / 2 ** (8 * b)) & 0xff;
      }
    });
    return out;
  };
  const raw = new Uint8Array(rawLength(count, components, width, layout));
  if (!(layout & SPARSE)) {
    raw.set(body(flat));
    return { raw, width };
  }
  flat.forEach((x, v) => { if (x) raw[v >> 3] |= 0x80 >> (v & 7); });
  raw.set(body(flat.filter((x) => x)), Math.ceil(flat.length / 8));
  return { raw, width };
}

test('bit counts and mask reads', () => {
  const rand = generator(7);
  const buffer = new Uint8Array(102).map(() => Math.floor(rand() * 256));
  const bytes = buffer.subarray(1); // not 4-byte aligned
  const bit = (i) => (bytes[i >> 3] >> (7 - (i & 7))) & 1;
  const naive = (a, b) => {
    let k = 0;
    for (let i = a; i < b; i++) k += bit(i);
    return k;
  };
  for (const [a, b] of [[0, 0], [0, 808], [3, 5], [5, 17], [9, 800], [64, 130], [1, 807]]) {
    assert.equal(countBits(bytes, a, b), naive(a, b), `bits ${a} to ${b}`);
  }
  for (const [from, to] of [[0, 101], [0, 3], [2, 99], [3, 100], [40, 40]]) {
    assert.equal(popcount(bytes, from, to), naive(8 * from, 8 * to), `bytes ${from} to ${to}`);
  }
  for (const pos of [0, 1, 7, 8, 13, 770, 790, 805]) {
    let w = 0;
    for (let i = 0; i < 32; i++) w = (w << 1) | (pos + i < 808 ? bit(pos + i) : 0);
    assert.equal(maskBits(bytes, pos, 101), w, `32 bits from ${pos}`);
  }
});

test('lighting: every layout and width, against unpack and the float32 steps of the Python decoder', () => {
  const rand = generator(99);
  const fround = Math.fround;
  const bits = (a) => new Uint32Array(a.buffer);
  for (const components of [0, 9, 45]) {
    for (const count of [1, 31, ROWS + 70]) {
      for (const layout of [0, COMPONENT_MAJOR, BYTE_PLANES, SPARSE, SPARSE | COMPONENT_MAJOR,
        SPARSE | BYTE_PLANES | COMPONENT_MAJOR]) {
        for (const magnitude of [100, 3000, 2 ** 20]) {
          const q = Array.from({ length: count * components }, () => (rand() < 0.7 ? 0
            : Math.floor((rand() - 0.5) * magnitude)));
          const { raw, width } = pack(q, count, components, layout);
          const dc = new Int32Array(3 * count).map(() => Math.floor((rand() - 0.5) * 200));
          for (const [convert, sums] of [[true, true], [false, false]]) {
            const acPf = 1000;
            const dcPf = 64;
            const stride = components + 3;
            const expected = new Float32Array(count * stride);
            const ints = unpack(raw, count, components, width, layout, true);
            let s = [0, 0, 0];
            for (let j = 0; j < count; j++) {
              s = s.map((x, c) => (sums ? x + dc[3 * j + c] : dc[3 * j + c]));
              const coefficients = [s.map((x) => fround(x / dcPf))];
              for (let c = 0; c < components; c += 3) {
                coefficients.push([0, 1, 2].map((e) => fround(fround(ints[j * components + c + e]) / fround(acPf))));
              }
              coefficients.forEach(([a, b, c], k) => {
                const tmp = fround(a - c);
                const values = convert ? [fround(tmp + b), fround(a + c), fround(tmp - b)] : [a, b, c];
                expected.set(values, j * stride + 3 * k);
              });
            }
            const sh = new Float32Array(count * stride);
            assert.ok(unpackLighting(raw, count, components, width, layout, acPf, dc, sums, dcPf, convert, sh));
            assert.deepEqual(bits(sh), bits(expected), `${count} x ${components}, width ${width}, layout ${layout}`);
          }
        }
      }
    }
  }
});

test('lighting: the refusals of unpack, and values that are not finite', () => {
  const q = [0, 0, 5, 0, -3, 0, 0, 0, 0, 7, 0, 0, 0, 0, 0, 0, 1, 2];
  const dc = new Int32Array(6);
  for (const layout of [SPARSE, SPARSE | COMPONENT_MAJOR]) {
    const { raw, width } = pack(q, 2, 9, layout);
    const refusal = (mutate) => {
      const bad = raw.slice();
      mutate(bad);
      let message = null;
      try {
        unpack(bad, 2, 9, width, layout, true);
      } catch (exc) {
        message = exc.message;
      }
      assert.ok(message);
      assert.throws(() => unpackLighting(bad, 2, 9, width, layout, 1000, dc, true, 64, true, new Float32Array(24)),
        { message });
    };
    refusal((b) => { b[2] |= 0x3f; }); // bits past the mask's end (18 values: 6 bits of padding)
    refusal((b) => { b[b.length - 1] = 1; }); // a non-zero byte after the values
    refusal((b) => { b[3] = 0; }); // a zero value marked as non-zero
    const sh = new Float32Array(24);
    assert.equal(unpackLighting(raw, 2, 9, width, layout, 1e-50, dc, true, 64, true, sh), false); // PF float32 0
    const big = new Int32Array([0, 0, 0, 5, 0, 0]);
    assert.equal(unpackLighting(raw, 2, 9, width, layout, 1000, big, true, 1e-300, true, sh), false); // overflow
    assert.equal(unpackLighting(raw, 2, 9, width, layout, 1e-40, dc, true, 64, true, sh), false); // AC overflow
  }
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

test('zstd: long runs of zeros and output far past the input\'s size', () => {
  // a frame (window 2^20, no content size) of RLE blocks (type 1: one byte, repeated) and a raw one
  const block = (type, size, content, last = false) => [(size << 3) | (type << 1) | (last ? 1 : 0), (size >> 5) & 0xff,
    size >> 13, ...content];
  const frame = new Uint8Array([0x28, 0xb5, 0x2f, 0xfd, 0x00, 10 << 3, ...block(1, 1 << 17, [0]),
    ...block(1, 70000, [0]), ...block(0, 5, new TextEncoder().encode('hello')), ...block(1, 1000, [7]),
    ...block(1, 1 << 17, [0]), ...block(1, 20000, [0], true)]);
  const expected = new Uint8Array((1 << 17) + 70000 + 5 + 1000 + (1 << 17) + 20000);
  expected.set(new TextEncoder().encode('hello'), (1 << 17) + 70000);
  expected.fill(7, (1 << 17) + 70005, (1 << 17) + 71005);
  assert.deepEqual(decompress(frame, expected.length), expected);
});

test('the committed seed file decodes to the Python decoder\'s ply', () => {
  const scene = decode(seed, 'seed.splatpress');
  assert.equal(scene.numSplats, 300);
  assert.equal(scene.cameras.length, 4);
  const sha = createHash('sha256').update(plyBytes(scene)).digest('hex');
  assert.equal(sha, readFileSync(join(here, 'data', 'seed.ply.sha256'), 'utf8').trim());
});

test('a version 2 file (four precision classes on every attribute) decodes to the Python decoder\'s ply', () => {
  const v2 = new Uint8Array(readFileSync(join(here, 'data', 'seed_v2.splatpress')));
  const scene = decode(v2, 'seed_v2.splatpress');
  assert.equal(scene.header.version, 2);
  assert.equal(scene.header.precisionClasses, 4);
  assert.deepEqual(scene.header.precisionAttributes, ['scale', 'opacity', 'rotation', 'dc', 'ac']);
  const sha = createHash('sha256').update(plyBytes(scene)).digest('hex');
  assert.equal(sha, readFileSync(join(here, 'data', 'seed_v2.ply.sha256'), 'utf8').trim());
  assert.equal(readHeader(v2, 'x').streams.length, 8);
  // more classes than the format allows, or none named in a version 2 file: refused (checksum recomputed)
  for (const [at, value] of [[34, 5], [34, 1], [35, 0], [35, 32]]) {
    const b = v2.slice();
    b[at] = value;
    new DataView(b.buffer).setUint32(12, crc32(b.subarray(16)), true);
    assert.throws(() => decode(b, 'x'), /invalid precision classes/);
  }
});

test('a version 3 file (context-coded streams beside zstd ones) decodes to the Python decoder\'s ply', () => {
  const v3 = new Uint8Array(readFileSync(join(here, 'data', 'seed_v3.splatpress')));
  const scene = decode(v3, 'seed_v3.splatpress');
  assert.equal(scene.header.version, 3);
  assert.equal(scene.header.precisionClasses, 3);
  const coded = scene.header.layouts.map((lay) => lay === 16);
  assert.ok(coded.includes(true) && coded.includes(false));
  const sha = createHash('sha256').update(plyBytes(scene)).digest('hex');
  assert.equal(sha, readFileSync(join(here, 'data', 'seed_v3.ply.sha256'), 'utf8').trim());
  // the context code cut short: refused, naming the stream
  const i = coded.indexOf(true);
  const h = readHeader(v3, 'x');
  const start = h.headerSize + h.frameLengths.slice(0, i).reduce((a, b) => a + b, 0);
  const b = v3.slice();
  b.fill(0, start + Math.floor(h.frameLengths[i] / 2), start + h.frameLengths[i]);
  new DataView(b.buffer).setUint32(12, crc32(b.subarray(16)), true);
  assert.throws(() => decode(b, 'x'), CorruptFileError);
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
  assert.throws(() => decode(bad((b) => { b[8] = 3; }), 'x'), /version 3/);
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
