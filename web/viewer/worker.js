// The viewer's Web Worker: decodes a .splatpress file (posting progress) and hands the decoded arrays back to the
// page as transferables (moved, not copied). It holds the decoder alone, not Spark and three, so that it starts
// without parsing their megabytes a second time; the page packs the splats with Spark's own encoders.
import { decode } from '../src/decode.js';

function bounds(means, n) {
  // median centre and the 90th percentile of the distances to it: a framing camera that ignores floaters
  const axes = [0, 1, 2].map((a) => {
    const v = new Float32Array(n);
    for (let j = 0; j < n; j++) v[j] = means[3 * j + a];
    v.sort();
    return v[Math.floor(n / 2)] || 0;
  });
  const d = new Float32Array(n);
  for (let j = 0; j < n; j++) {
    d[j] = Math.hypot(means[3 * j] - axes[0], means[3 * j + 1] - axes[1], means[3 * j + 2] - axes[2]);
  }
  d.sort();
  return { centre: axes, radius: d[Math.floor(0.9 * (n - 1))] || 1 };
}

self.onmessage = (event) => {
  const { bytes, name } = event.data;
  try {
    const start = performance.now();
    const scene = decode(new Uint8Array(bytes), name, (f) => self.postMessage({ type: 'progress', fraction: f }));
    const decodeMs = performance.now() - start;
    const { means, logScales, quats, opacityLogits, sh } = scene;
    self.postMessage({
      type: 'done', numSplats: scene.numSplats, shDegree: scene.shDegree, cameras: scene.cameras, means, logScales,
      quats, opacityLogits, sh, decodeMs, whiteBackground: scene.header.whiteBackground,
      // the framing camera's bounds, only for a file that carries no cameras
      bounds: scene.cameras && scene.cameras.length ? null : bounds(means, scene.numSplats),
    }, [means.buffer, logScales.buffer, quats.buffer, opacityLogits.buffer, sh.buffer]);
  } catch (exc) {
    self.postMessage({ type: 'error', message: exc && exc.message ? exc.message : String(exc) });
  }
};
