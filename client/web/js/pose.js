// Camera pose math for the walkthrough (no DOM).
//
// Wire convention: camera-to-world, OpenCV camera axes (+x right, +y down, +z forward); the
// quaternion (w, x, y, z) rotates camera axes into world axes, so the columns of its rotation matrix
// are the camera's right, down and forward directions in world coordinates.
//
// The viewer keeps an upright camera described by yaw (about the world up vector) and pitch (about the
// camera's x axis), relative to a fixed horizontal frame (h0 = forward at yaw 0, r0 = right at yaw 0)
// built once from the scene's `up` and initial pose. Roll is always zero: the horizon stays level.

export const MAX_PITCH = (85 * Math.PI) / 180;

export const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
export const norm = (a) => Math.hypot(a[0], a[1], a[2]);

export function normalize(a, fallback = [0, 0, 1]) {
  const n = norm(a);
  return n > 1e-12 && Number.isFinite(n) ? scale(a, 1 / n) : fallback.slice();
}

/** Unit quaternion (w, x, y, z) → 3×3 rotation matrix (row-major nested arrays). */
export function quatToMatrix(q) {
  const n = Math.hypot(q[0], q[1], q[2], q[3]) || 1;
  const [w, x, y, z] = q.map((c) => c / n);
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

/** 3×3 rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0 (Shepperd's method). */
export function matrixToQuat(R) {
  const tr = R[0][0] + R[1][1] + R[2][2];
  let q;
  if (tr > 0) {
    const s = 2 * Math.sqrt(tr + 1);
    q = [0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s];
  } else if (R[0][0] > R[1][1] && R[0][0] > R[2][2]) {
    const s = 2 * Math.sqrt(1 + R[0][0] - R[1][1] - R[2][2]);
    q = [(R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s];
  } else if (R[1][1] > R[2][2]) {
    const s = 2 * Math.sqrt(1 + R[1][1] - R[0][0] - R[2][2]);
    q = [(R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s];
  } else {
    const s = 2 * Math.sqrt(1 + R[2][2] - R[0][0] - R[1][1]);
    q = [(R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s];
  }
  const n = Math.hypot(...q);
  q = q.map((c) => c / n);
  return q[0] < 0 ? q.map((c) => -c) : q;
}

/** Columns of a camera-to-world rotation: {right, down, forward} in world coordinates. */
export function cameraAxes(q) {
  const R = quatToMatrix(q);
  return {
    right: [R[0][0], R[1][0], R[2][0]],
    down: [R[0][1], R[1][1], R[2][1]],
    forward: [R[0][2], R[1][2], R[2][2]],
  };
}

/**
 * The horizontal frame of the walkthrough: `up` (unit), `h0` (horizontal forward at yaw 0) and
 * `r0` = h0 × up (horizontal right at yaw 0; with OpenCV axes right = forward × up).
 */
export function makeFrame(up, initialQuaternion) {
  const u = normalize(up, [0, -1, 0]);
  const { forward, down } = cameraAxes(initialQuaternion);
  let h = sub(forward, scale(u, dot(forward, u)));
  if (norm(h) < 1e-6) h = sub(scale(down, -1), scale(u, dot(down, -1))); // looking straight up/down
  if (norm(h) < 1e-6) h = Math.abs(u[0]) < 0.9 ? cross(u, [1, 0, 0]) : cross(u, [0, 1, 0]);
  const h0 = normalize(h);
  return { up: u, h0, r0: normalize(cross(h0, u)) };
}

/** Unit forward direction for (yaw, pitch) in `frame`; yaw > 0 turns right, pitch > 0 looks up. */
export function forwardOf(frame, yaw, pitch) {
  const c = Math.cos(pitch);
  return normalize(add(add(scale(frame.h0, c * Math.cos(yaw)), scale(frame.r0, c * Math.sin(yaw))),
    scale(frame.up, Math.sin(pitch))));
}

/** Camera-to-world quaternion (w, x, y, z) of an upright camera looking along (yaw, pitch). */
export function quaternionOf(frame, yaw, pitch) {
  const f = forwardOf(frame, yaw, pitch);
  const right = normalize(cross(f, frame.up), frame.r0);
  const down = cross(f, right);
  const R = [
    [right[0], down[0], f[0]],
    [right[1], down[1], f[1]],
    [right[2], down[2], f[2]],
  ];
  return matrixToQuat(R);
}

/** (yaw, pitch) of a camera-to-world quaternion in `frame` (its roll is dropped). */
export function yawPitchOf(frame, q) {
  const { forward } = cameraAxes(q);
  const pitch = Math.asin(Math.max(-1, Math.min(1, dot(forward, frame.up))));
  const yaw = Math.atan2(dot(forward, frame.r0), dot(forward, frame.h0));
  return { yaw, pitch: clampPitch(pitch) };
}

export function clampPitch(p) {
  return Math.max(-MAX_PITCH, Math.min(MAX_PITCH, p));
}

/** Spherical linear interpolation of unit quaternions (w, x, y, z), shortest arc. */
export function slerp(a, b, t) {
  let d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  let bb = b;
  if (d < 0) { d = -d; bb = b.map((c) => -c); }
  if (d > 0.9995) {
    const q = a.map((c, i) => c + t * (bb[i] - c));
    const n = Math.hypot(...q);
    return q.map((c) => c / n);
  }
  const th = Math.acos(d);
  const s = Math.sin(th);
  const wa = Math.sin((1 - t) * th) / s;
  const wb = Math.sin(t * th) / s;
  return a.map((c, i) => wa * c + wb * bb[i]);
}

export function lerp3(a, b, t) {
  return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])];
}
