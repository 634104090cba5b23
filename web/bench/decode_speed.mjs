// node bench/decode_speed.mjs FILE REPEATS: time the JavaScript decoder (one thread) on FILE, REPEATS times after
// one warm-up, and print one JSON line {numSplats, bytes, seconds: [...], cpuSeconds: [...]} (wall and CPU time:
// on a shared machine the CPU time is the decoder's own cost).
import { readFileSync } from 'node:fs';
import { decode } from '../src/decode.js';

const [file, repeats] = process.argv.slice(2);
const bytes = new Uint8Array(readFileSync(file));
const scene = decode(bytes, file);
const seconds = [];
const cpuSeconds = [];
for (let i = 0; i < Number(repeats); i++) {
  const start = process.hrtime.bigint();
  const cpu = process.cpuUsage();
  decode(bytes, file);
  const used = process.cpuUsage(cpu);
  seconds.push(Number(process.hrtime.bigint() - start) / 1e9);
  cpuSeconds.push((used.user + used.system) / 1e6);
}
process.stdout.write(JSON.stringify({ numSplats: scene.numSplats, bytes: bytes.length, seconds, cpuSeconds }) + '\n');
