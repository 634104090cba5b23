// node bench/decode_speed.mjs FILE REPEATS [BASELINE_DIR]: time the JavaScript decoder (one thread) on FILE,
// REPEATS times after a warm-up (three runs and a second at least), and print one JSON line {numSplats, bytes,
// seconds: [...], cpuSeconds: [...], coldSeconds (the first decode, the one a page pays), stages: {stage: median
// ms}} (wall and CPU time: on a shared machine the CPU time is the decoder's own cost).
// BASELINE_DIR: another copy of src/ (an earlier commit's); its decoder is timed in the same process, run for run
// alternating with this one, and reported as baselineSeconds and baselineCpuSeconds.
import { readFileSync } from 'node:fs';
import { resolve } from 'node:path';
import { pathToFileURL } from 'node:url';
import { decode } from '../src/decode.js';

const [file, repeats, baselineDir] = process.argv.slice(2);
const bytes = new Uint8Array(readFileSync(file));
const baseline = baselineDir ? (await import(pathToFileURL(resolve(baselineDir, 'decode.js')).href)).decode : null;

function timed(fn) {
  const start = process.hrtime.bigint();
  const cpu = process.cpuUsage();
  fn();
  const used = process.cpuUsage(cpu);
  return [Number(process.hrtime.bigint() - start) / 1e9, (used.user + used.system) / 1e6];
}

const median = (v) => [...v].sort((a, b) => a - b)[Math.floor(v.length / 2)];
let scene;
const [coldSeconds] = timed(() => { scene = decode(bytes, file); });
const result = { numSplats: scene.numSplats, bytes: bytes.length, coldSeconds, seconds: [], cpuSeconds: [] };
if (baseline) {
  const [baselineColdSeconds] = timed(() => baseline(bytes, file));
  Object.assign(result, { baselineColdSeconds, baselineSeconds: [], baselineCpuSeconds: [] });
}
// warm-up: until the JIT has settled on both decoders (three runs each, and at least a second in all)
const warmStart = performance.now();
for (let i = 0; i < 3 || performance.now() - warmStart < 1000; i++) {
  decode(bytes, file);
  if (baseline) baseline(bytes, file);
}
const stages = {};
for (let i = 0; i < Number(repeats); i++) {
  const [wall, cpu] = timed(() => decode(bytes, file));
  result.seconds.push(wall);
  result.cpuSeconds.push(cpu);
  if (baseline) {
    const [bWall, bCpu] = timed(() => baseline(bytes, file));
    result.baselineSeconds.push(bWall);
    result.baselineCpuSeconds.push(bCpu);
  }
  const t = {};
  decode(bytes, file, () => {}, t);
  for (const [k, v] of Object.entries(t)) (stages[k] ||= []).push(v);
}
result.stages = Object.fromEntries(Object.entries(stages).map(([k, v]) => [k, median(v)]));
process.stdout.write(JSON.stringify(result) + '\n');
