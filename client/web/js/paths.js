// Camera paths: record while walking, replay, download as JSON (the format `ibr render --path`
// reads, docs/api.md "camera path format"), and ask the server to render one to MP4.
//
// Recording samples the pose at display rate with its time; export resamples to a fixed `fps`
// (positions linearly, rotations by slerp) so the file plays at the speed it was walked.

import { lerp3, slerp } from "./pose.js";

export const PATH_FPS = 30;

/** Resample time-stamped samples [{t (ms), position, quaternion}] to frames at `fps`. */
export function resample(samples, fps = PATH_FPS) {
  if (!samples.length) return [];
  const t0 = samples[0].t;
  const duration = samples[samples.length - 1].t - t0;
  const n = Math.max(1, Math.floor((duration / 1000) * fps) + 1);
  const frames = [];
  let j = 0;
  for (let i = 0; i < n; i++) {
    const t = t0 + (i * 1000) / fps;
    while (j < samples.length - 2 && samples[j + 1].t < t) j++;
    const a = samples[j];
    const b = samples[Math.min(j + 1, samples.length - 1)];
    const u = b.t > a.t ? Math.min(1, Math.max(0, (t - a.t) / (b.t - a.t))) : 0;
    frames.push({ position: lerp3(a.position, b.position, u), quaternion: slerp(a.quaternion, b.quaternion, u) });
  }
  return frames;
}

/**
 * The camera path document: camera-to-world poses (OpenCV axes, quaternion w,x,y,z) at `fps`,
 * rendered at `size` [width, height] pixels with vertical field of view `fov_y` (radians).
 */
export function pathDocument(frames, { fps = PATH_FPS, size, fov_y, mode, dataset_id }) {
  const doc = {
    format: "ibr-camera-path",
    version: 1,
    fps,
    size,
    fov_y,
    frames: frames.map((f) => ({ position: f.position, quaternion: f.quaternion })),
  };
  if (mode) doc.mode = mode;
  if (dataset_id) doc.dataset_id = dataset_id;
  return doc;
}

/** Save a Blob under `filename` through a temporary link. */
export function downloadBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/** Wires the record / replay / download / render buttons to a Viewer. */
export class PathController {
  /**
   * @param {import("./viewer.js").Viewer} viewer
   * @param {object} el {record, replay, download, render, status}
   * @param {object} api {renderPath(datasetId, body) → job, followJob(jobId, onUpdate) → job, fetchBlob(url) → Blob}
   */
  constructor(viewer, el, api) {
    this.viewer = viewer;
    this.el = el;
    this.api = api;
    this.recording = false;
    this.samples = [];
    this.frames = [];
    this.replayStart = null;
    this.hook = (now) => this._onTick(now);
    viewer.tickHooks.push(this.hook);
    this.handlers = [
      [el.record, () => this.toggleRecord()],
      [el.replay, () => this.replay()],
      [el.download, () => this.download()],
      [el.render, () => this.renderMp4()],
    ];
    for (const [b, fn] of this.handlers) b.addEventListener("click", fn);
    this._refreshButtons();
  }

  dispose() {
    for (const [b, fn] of this.handlers) b.removeEventListener("click", fn);
    this.viewer.tickHooks = this.viewer.tickHooks.filter((h) => h !== this.hook);
    this.viewer.poseOverride = null;
  }

  _status(text) {
    this.el.status.textContent = text;
  }

  _refreshButtons() {
    const have = this.frames.length > 1;
    this.el.record.textContent = this.recording ? "■ stop recording" : "● record path";
    this.el.replay.disabled = !have || this.recording;
    this.el.download.disabled = !have || this.recording;
    this.el.render.disabled = !have || this.recording;
  }

  toggleRecord() {
    if (this.recording) {
      this.recording = false;
      this.frames = resample(this.samples, PATH_FPS);
      this._status(`recorded ${this.frames.length} frames (${(this.frames.length / PATH_FPS).toFixed(1)} s)`);
    } else {
      this.viewer.poseOverride = null;
      this.recording = true;
      this.samples = [];
      this._status("recording… walk around, then stop");
    }
    this._refreshButtons();
  }

  _onTick(now) {
    if (!this.recording) return;
    const p = this.viewer.getPose();
    if (p) this.samples.push({ t: now, position: p.position, quaternion: p.quaternion });
  }

  replay() {
    if (this.frames.length < 2) return;
    const frames = this.frames;
    let start = null;
    this._status("replaying…");
    this.viewer.poseOverride = (now) => {
      if (start === null) start = now;
      const i = Math.floor(((now - start) / 1000) * PATH_FPS);
      if (i >= frames.length) {
        this.viewer.poseOverride = null;
        this._status(`replayed ${frames.length} frames`);
        return frames[frames.length - 1];
      }
      return frames[i];
    };
  }

  document() {
    const v = this.viewer;
    const h = v.lastHeader;
    const [w, hh] = v.scene ? [v.scene.width, v.scene.height] : h ? [h.width, h.height] : [1280, 720];
    const size = [w - (w % 2), hh - (hh % 2)]; // even: H.264 (yuv420p) needs even dimensions
    return pathDocument(this.frames, {
      fps: PATH_FPS, size, fov_y: v.scene ? v.scene.fov_y : undefined, mode: v.mode, dataset_id: v.datasetId,
    });
  }

  download() {
    const blob = new Blob([JSON.stringify(this.document(), null, 1)], { type: "application/json" });
    downloadBlob(blob, `camera-path-${this.viewer.datasetId}.json`);
  }

  async renderMp4() {
    const doc = this.document();
    this.el.render.disabled = true;
    try {
      this._status("render requested…");
      const job = await this.api.renderPath(this.viewer.datasetId, {
        path: doc, width: doc.size[0], height: doc.size[1], fps: doc.fps, mode: doc.mode,
      });
      const done = await this.api.followJob(job.id, (j) => {
        this._status(`rendering MP4… ${Math.round((j.progress || 0) * 100)} %`);
      });
      if (done.state !== "succeeded") throw new Error(done.error || `render job ${done.state}`);
      const url = (done.result && (done.result.video || done.result.url)) || `/v1/jobs/${done.id}/video`;
      const blob = await this.api.fetchBlob(url);
      downloadBlob(blob, `walkthrough-${this.viewer.datasetId}.mp4`);
      this._status(`MP4 ready (${(blob.size / 1e6).toFixed(1)} MB)`);
    } catch (err) {
      this._status(`render failed: ${err.message}`);
    } finally {
      this._refreshButtons();
    }
  }
}
