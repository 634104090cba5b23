// A decoded scene as the INRIA point_cloud.ply the reference 3DGS trainer writes (binary little-endian float32:
// x y z, nx ny nz (zero), f_dc_0..2, f_rest_* channel-major, opacity, scale_0..2, rot_0..3), byte for byte what
// splatpress.scene.write_ply writes.

/** The property names of a ply of SH degree `degree`, in file order. */
export function plyPropertyNames(degree) {
  const m = (degree + 1) ** 2;
  const names = ['x', 'y', 'z', 'nx', 'ny', 'nz', 'f_dc_0', 'f_dc_1', 'f_dc_2'];
  for (let i = 0; i < 3 * (m - 1); i++) names.push(`f_rest_${i}`);
  return names.concat(['opacity', 'scale_0', 'scale_1', 'scale_2', 'rot_0', 'rot_1', 'rot_2', 'rot_3']);
}

/** The bytes of the ply of a decoded scene (the result of decode). */
export function plyBytes(scene) {
  const n = scene.numSplats;
  const m = (scene.shDegree + 1) ** 2;
  const names = plyPropertyNames(scene.shDegree);
  const text = `ply\nformat binary_little_endian 1.0\nelement vertex ${n}\n`
    + names.map((p) => `property float ${p}\n`).join('') + 'end_header\n';
  const head = new TextEncoder().encode(text);
  const stride = names.length;
  const body = new Float32Array(n * stride); // little-endian on every platform this runs on (checked below)
  if (new Uint8Array(new Uint16Array([1]).buffer)[0] !== 1) throw new Error('big-endian platforms are not supported');
  const { means, logScales, quats, opacityLogits, sh } = scene;
  for (let j = 0; j < n; j++) {
    const r = j * stride;
    body[r] = means[3 * j];
    body[r + 1] = means[3 * j + 1];
    body[r + 2] = means[3 * j + 2];
    const s = 3 * m * j;
    body[r + 6] = sh[s];
    body[r + 7] = sh[s + 1];
    body[r + 8] = sh[s + 2];
    for (let c = 0; c < 3; c++) {
      for (let k = 0; k < m - 1; k++) body[r + 9 + c * (m - 1) + k] = sh[s + 3 * (1 + k) + c];
    }
    const t = r + 9 + 3 * (m - 1);
    body[t] = opacityLogits[j];
    body[t + 1] = logScales[3 * j];
    body[t + 2] = logScales[3 * j + 1];
    body[t + 3] = logScales[3 * j + 2];
    body[t + 4] = quats[4 * j];
    body[t + 5] = quats[4 * j + 1];
    body[t + 6] = quats[4 * j + 2];
    body[t + 7] = quats[4 * j + 3];
  }
  const out = new Uint8Array(head.length + body.byteLength);
  out.set(head, 0);
  out.set(new Uint8Array(body.buffer), head.length);
  return out;
}
