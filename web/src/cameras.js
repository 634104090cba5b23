// The cameras a file carries: an INRIA cameras.json (splatpress/camera_io.py's parse_cameras_json checks).
//
// Each entry: position = camera centre C in world coordinates, rotation = the 3x3 camera-to-world rotation with
// OpenCV camera axes (x right, y down, z forward), fx, fy in pixels of a width x height image, principal point
// (cx, cy) if present, else the image centre.
import { CorruptFileError } from './errors.js';

const ROTATION_TOLERANCE = 1e-4;

function isNumber(v) {
  return typeof v === 'number';
}

/** Parse and validate the bytes of a cameras.json; throws CorruptFileError naming `name`. */
export function parseCamerasJson(raw, name = 'cameras.json') {
  const fail = (problem) => new CorruptFileError(`${name}: ${problem}`);
  let data;
  try {
    data = JSON.parse(new TextDecoder('utf-8', { fatal: true }).decode(raw));
  } catch (exc) {
    throw fail(`not valid JSON (${String(exc.message).split('\n')[0]})`);
  }
  if (!Array.isArray(data)) throw fail(`expected a JSON list of cameras, got ${typeof data}`);
  return data.map((entry, index) => {
    const where = `camera ${index}`;
    if (entry === null || typeof entry !== 'object' || Array.isArray(entry)) {
      throw fail(`${where} is not an object`);
    }
    const missing = ['id', 'img_name', 'width', 'height', 'position', 'rotation', 'fx', 'fy']
      .filter((k) => !(k in entry));
    if (missing.length) throw fail(`${where} lacks key(s) ${missing.join(', ')}`);
    if (!Number.isInteger(entry.id)) throw fail(`${where}: id must be an integer`);
    if (typeof entry.img_name !== 'string') throw fail(`${where}: img_name must be a string`);
    const number = (key) => {
      const v = entry[key];
      if (!isNumber(v)) throw fail(`${where}: ${key} must be a number`);
      if (!Number.isFinite(v)) throw fail(`${where}: ${key} must be finite`);
      return v;
    };
    const positiveInt = (key) => {
      const v = number(key);
      if (v <= 0 || !Number.isInteger(v)) throw fail(`${where}: ${key} must be a positive integer, got ${v}`);
      return v;
    };
    const width = positiveInt('width');
    const height = positiveInt('height');
    const fx = number('fx');
    const fy = number('fy');
    if (fx <= 0 || fy <= 0) throw fail(`${where}: focal lengths must be positive, got fx=${fx}, fy=${fy}`);
    const cx = 'cx' in entry ? number('cx') : width / 2;
    const cy = 'cy' in entry ? number('cy') : height / 2;
    const position = entry.position;
    if (!Array.isArray(position) || !position.every(isNumber) || position.length !== 3) {
      throw fail(`${where}: position must be a 3 array of numbers`);
    }
    if (!position.every(Number.isFinite)) throw fail(`${where}: position has non-finite entries`);
    const rot = entry.rotation;
    if (!Array.isArray(rot) || rot.length !== 3
        || !rot.every((row) => Array.isArray(row) && row.length === 3 && row.every(isNumber))) {
      throw fail(`${where}: rotation must be a 3×3 array of numbers`);
    }
    if (!rot.flat().every(Number.isFinite)) throw fail(`${where}: rotation has non-finite entries`);
    let error = 0;
    for (let i = 0; i < 3; i++) {
      for (let j = 0; j < 3; j++) {
        let dot = 0;
        for (let k = 0; k < 3; k++) dot += rot[k][i] * rot[k][j];
        error = Math.max(error, Math.abs(dot - (i === j ? 1 : 0)));
      }
    }
    if (error > ROTATION_TOLERANCE) throw fail(`${where}: rotation is not orthonormal`);
    const det = rot[0][0] * (rot[1][1] * rot[2][2] - rot[1][2] * rot[2][1])
      - rot[0][1] * (rot[1][0] * rot[2][2] - rot[1][2] * rot[2][0])
      + rot[0][2] * (rot[1][0] * rot[2][1] - rot[1][1] * rot[2][0]);
    if (det < 0) throw fail(`${where}: rotation is a reflection (determinant < 0)`);
    return {
      id: entry.id, name: entry.img_name, width, height, fx, fy, cx, cy,
      position: position.slice(), rotation: rot.map((row) => row.slice()),
    };
  });
}
