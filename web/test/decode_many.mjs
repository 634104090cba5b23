// node test/decode_many.mjs DIR: decode every *.splatpress in DIR, print one JSON line per file:
// {"file", "accepted", "sha256" (of the ply bytes) or "error" (the message)}. Used by tests/test_web.py to
// compare the JavaScript decoder with the Python one on many (mutated) files in one process. "streams" is the
// sha256 of the decompressed streams and cameras when the zstd layer accepted them, so that a disagreement of the two zstd
// builds on a corrupted frame can be told from one of the decoders behind them.
import { createHash } from 'node:crypto';
import { readdirSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { readCamerasFrame, readHeader, readStreams } from '../src/container.js';
import { CorruptFileError, decode } from '../src/decode.js';
import { plyBytes } from '../src/ply.js';

const dir = process.argv[2];
for (const file of readdirSync(dir).filter((f) => f.endsWith('.splatpress')).sort()) {
  const bytes = new Uint8Array(readFileSync(join(dir, file)));
  const start = performance.now();
  let line;
  try {
    const scene = decode(bytes, file);
    line = { file, accepted: true, sha256: createHash('sha256').update(plyBytes(scene)).digest('hex') };
  } catch (exc) {
    if (!(exc instanceof CorruptFileError)) {
      line = { file, accepted: false, crash: `${exc.name}: ${exc.message}` };
    } else {
      line = { file, accepted: false, error: exc.message };
    }
  }
  line.ms = performance.now() - start;
  try {
    const h = readHeader(bytes, file);
    const hash = createHash('sha256');
    for (const raw of readStreams(bytes, h, file)) hash.update(raw);
    hash.update(readCamerasFrame(bytes, h, file) || new Uint8Array(0));
    line.streams = hash.digest('hex');
  } catch {
    line.streams = null;
  }
  process.stdout.write(JSON.stringify(line) + '\n');
}
