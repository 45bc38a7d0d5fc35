// Top view of the scene on a 2D canvas: input cameras, the ones the last frame used, the current pose.
//
// "Top" means looking down the scene's `up` vector: map-up is the walkthrough's h0 (the initial
// horizontal viewing direction) and map-right is r0, so the map turns with nothing and the initial
// view points up the map. A click teleports the camera there (height kept).

import { cameraAxes, dot, sub, add, scale } from "./pose.js";

const COLORS = {
  camera: "#9aa0a6",
  used: "#ffa94d",
  pose: "#4fa3ff",
  bounds: "rgba(255,255,255,0.15)",
};

export class Minimap {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {(worldPoint: number[]) => void} onPick called with a world position when clicked
   */
  constructor(canvas, onPick) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.scene = null;
    this.frame = null;
    this.used = [];
    this.view = null; // {cx, cy, s}: map centre (h0, r0 coords) and pixels per world unit
    canvas.addEventListener("click", (ev) => {
      if (!this.view || !onPick) return;
      const rect = canvas.getBoundingClientRect();
      const px = ((ev.clientX - rect.left) / rect.width) * canvas.width;
      const py = ((ev.clientY - rect.top) / rect.height) * canvas.height;
      const { a, b } = this._unproject(px, py);
      // World point on the plane through the origin; the caller keeps its own height.
      onPick(add(scale(this.frame.r0, a), scale(this.frame.h0, b)));
    });
  }

  /** @param {object} scene SceneInfo  @param {object} frame from pose.makeFrame */
  setScene(scene, frame) {
    this.scene = scene;
    this.frame = frame;
    this.baseExtent = null;
  }

  setUsed(indices) {
    this.used = Array.isArray(indices) ? indices : [];
  }

  /** Map coordinates (right, forward-of-initial-view) of a world point. */
  _project(p) {
    return { a: dot(p, this.frame.r0), b: dot(p, this.frame.h0) };
  }

  _toPixel(a, b) {
    const { cx, cy, s } = this.view;
    return [this.canvas.width / 2 + (a - cx) * s, this.canvas.height / 2 - (b - cy) * s];
  }

  _unproject(px, py) {
    const { cx, cy, s } = this.view;
    return { a: cx + (px - this.canvas.width / 2) / s, b: cy - (py - this.canvas.height / 2) / s };
  }

  _fit(posePosition) {
    const pts = this.scene.cameras.map((c) => this._project(c.position));
    pts.push(this._project(posePosition));
    let minA = Infinity, maxA = -Infinity, minB = Infinity, maxB = -Infinity;
    for (const { a, b } of pts) {
      minA = Math.min(minA, a); maxA = Math.max(maxA, a);
      minB = Math.min(minB, b); maxB = Math.max(maxB, b);
    }
    const extent = Math.max(maxA - minA, maxB - minB, 1e-3) * 1.4;
    const s = Math.min(this.canvas.width, this.canvas.height) / extent;
    this.view = { cx: (minA + maxA) / 2, cy: (minB + maxB) / 2, s };
  }

  /** Redraw for the current pose {position, quaternion}. */
  draw(pose) {
    const { ctx, canvas } = this;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (!this.scene || !this.frame) return;
    this._fit(pose.position);
    const unit = 14 / this.view.s; // a 14-pixel tick, in world units

    // Bounds of the reconstruction, projected (a rectangle around the 8 corners).
    const { min, max } = this.scene.bounds;
    let minA = Infinity, maxA = -Infinity, minB = Infinity, maxB = -Infinity;
    for (const x of [min[0], max[0]]) for (const y of [min[1], max[1]]) for (const z of [min[2], max[2]]) {
      const { a, b } = this._project([x, y, z]);
      minA = Math.min(minA, a); maxA = Math.max(maxA, a); minB = Math.min(minB, b); maxB = Math.max(maxB, b);
    }
    if ([minA, maxA, minB, maxB].every(Number.isFinite)) {
      const [x0, y0] = this._toPixel(minA, maxB);
      const [x1, y1] = this._toPixel(maxA, minB);
      ctx.strokeStyle = COLORS.bounds;
      ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
    }

    const used = new Set(this.used);
    for (const cam of this.scene.cameras) {
      const isUsed = used.has(cam.index);
      this._drawCamera(cam.position, cam.quaternion, unit, isUsed ? COLORS.used : COLORS.camera, isUsed ? 4 : 2.5);
    }
    this._drawCamera(pose.position, pose.quaternion, unit * 1.6, COLORS.pose, 5, true);
  }

  _drawCamera(position, quaternion, len, color, radius, filledWedge = false) {
    const { ctx } = this;
    const { forward } = cameraAxes(quaternion);
    const p = this._project(position);
    const f = this._project(add(position, scale(forward, len)));
    const [x, y] = this._toPixel(p.a, p.b);
    const [fx, fy] = this._toPixel(f.a, f.b);
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = filledWedge ? 2 : 1.5;
    if (filledWedge) {
      const ang = Math.atan2(fy - y, fx - x);
      const r = Math.hypot(fx - x, fy - y);
      ctx.globalAlpha = 0.25;
      ctx.beginPath();
      ctx.moveTo(x, y);
      ctx.arc(x, y, r * 1.4, ang - 0.45, ang + 0.45);
      ctx.closePath();
      ctx.fill();
      ctx.globalAlpha = 1;
    }
    ctx.beginPath();
    ctx.moveTo(x, y);
    ctx.lineTo(fx, fy);
    ctx.stroke();
    ctx.beginPath();
    ctx.arc(x, y, radius, 0, 2 * Math.PI);
    ctx.fill();
  }
}

/** Index into `cameras` of the input camera nearest `position` (Euclidean), or -1. */
export function nearestCamera(cameras, position) {
  let best = -1, bestD = Infinity;
  cameras.forEach((c, i) => {
    const d = sub(c.position, position);
    const dd = dot(d, d);
    if (dd < bestD) { bestD = dd; best = i; }
  });
  return best;
}
