#!/usr/bin/env node
// node bin/decode.mjs FILE.splatpress OUT.ply: decode a compressed scene to an INRIA ply (the floats that
// `splatpress decompress FILE -o OUT.ply` writes). A bad file: a one-line message and exit status 1, no output.
import { readFileSync, renameSync, rmSync, writeFileSync } from 'node:fs';
import { basename, dirname, join } from 'node:path';
import { CorruptFileError, decode, isContainer } from '../src/decode.js';
import { plyBytes } from '../src/ply.js';

function main(argv) {
  if (argv.length !== 2) {
    process.stderr.write('usage: decode.mjs FILE.splatpress OUT.ply\n');
    return 2;
  }
  const [input, output] = argv;
  let bytes;
  try {
    bytes = new Uint8Array(readFileSync(input));
  } catch (exc) {
    process.stderr.write(`error: ${input}: ${exc.code === 'ENOENT' ? 'no such file' : 'cannot read'}\n`);
    return 1;
  }
  if (!isContainer(bytes)) {
    process.stderr.write(`error: ${input}: not a splatpress file (bad magic)\n`);
    return 1;
  }
  let scene;
  const start = process.hrtime.bigint();
  try {
    scene = decode(bytes, input);
  } catch (exc) {
    if (!(exc instanceof CorruptFileError)) throw exc;
    process.stderr.write(`error: ${exc.message}\n`);
    return 1;
  }
  const seconds = Number(process.hrtime.bigint() - start) / 1e9;
  const temporary = join(dirname(output), `.${basename(output)}.${process.pid}.tmp`);
  try {
    writeFileSync(temporary, plyBytes(scene));
    renameSync(temporary, output);
  } catch (exc) {
    rmSync(temporary, { force: true });
    process.stderr.write(`error: ${output}: cannot write (${exc.code || exc.message})\n`);
    return 1;
  }
  process.stdout.write(`decoded ${scene.numSplats.toLocaleString('en-US')} splats in ${seconds.toFixed(3)} s ` +
    `to ${output}\n`);
  return 0;
}

process.exitCode = main(process.argv.slice(2));
