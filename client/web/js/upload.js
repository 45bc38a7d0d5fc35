// Upload page: pick or drop photos (or a zip) and optional known cameras, upload with progress,
// follow the build job stage by stage, list datasets (thumbnail, open, delete).

import {
  ApiError, apiBlob, createJob, deleteDataset, followJobEvents, getJob, isTerminal, listDatasets, uploadPhotoset,
} from "./api.js";

const IMAGE_RE = /\.(jpe?g|png)$/i;

const pct = (x) => `${Math.round(Math.max(0, Math.min(1, x)) * 100)} %`;
const seconds = (s) => (Number.isFinite(s) ? (s < 10 ? `${s.toFixed(2)} s` : `${s.toFixed(1)} s`) : "");

/** Text of an error as the user should see it: the server's detail verbatim. */
export function errorText(err) {
  if (err instanceof ApiError) return err.status ? `HTTP ${err.status}: ${err.message}` : err.message;
  return String(err && err.message ? err.message : err);
}

export class UploadPage {
  /** @param {object} el DOM elements of the upload view; @param {(id: string) => void} onOpen */
  constructor(el, onOpen) {
    this.el = el;
    this.onOpen = onOpen;
    this.files = [];
    this.thumbUrls = [];
    this.jobAbort = null;
    this.stages = new Map(); // name → {progress, seconds, state}
    this._bind();
  }

  _bind() {
    const { el } = this;
    el.photoInput.addEventListener("change", () => this.select(Array.from(el.photoInput.files)));
    el.dropZone.addEventListener("dragover", (ev) => { ev.preventDefault(); el.dropZone.classList.add("dragover"); });
    el.dropZone.addEventListener("dragleave", () => el.dropZone.classList.remove("dragover"));
    el.dropZone.addEventListener("drop", (ev) => {
      ev.preventDefault();
      el.dropZone.classList.remove("dragover");
      this.select(Array.from(ev.dataTransfer.files));
    });
    el.dropZone.addEventListener("keydown", (ev) => {
      if (ev.key === "Enter" || ev.key === " ") el.photoInput.click();
    });
    el.uploadButton.addEventListener("click", () => this.upload());
    el.refreshButton.addEventListener("click", () => this.refreshDatasets());
  }

  /** Accept a selection: photos, or a single zip; a dropped cameras.json becomes the known cameras. */
  select(files) {
    const cams = files.find((f) => f.name.toLowerCase() === "cameras.json");
    if (cams) {
      const dt = new DataTransfer();
      dt.items.add(cams);
      this.el.camerasInput.files = dt.files;
    }
    const zips = files.filter((f) => /\.zip$/i.test(f.name));
    const photos = files.filter((f) => IMAGE_RE.test(f.name));
    const ignored = files.filter((f) => f !== cams && !zips.includes(f) && !photos.includes(f));
    this.files = zips.length ? zips.slice(0, 1) : photos;
    const mb = this.files.reduce((s, f) => s + f.size, 0) / 1e6;
    let text = this.files.length === 0 ? "No photos or zip in the selection."
      : zips.length ? `${zips[0].name} (${mb.toFixed(1)} MB)` : `${photos.length} photos (${mb.toFixed(1)} MB)`;
    if (ignored.length) text += ` — ignored: ${ignored.map((f) => f.name).join(", ")}`;
    this.el.selectionSummary.textContent = text;
    this.el.uploadButton.disabled = this.files.length === 0;
  }

  _setUpload(fraction) {
    this.el.uploadProgress.value = fraction;
    this.el.uploadPercent.textContent = pct(fraction);
  }

  _setJob(fraction, state) {
    this.el.jobProgress.value = fraction;
    this.el.jobPercent.textContent = pct(fraction);
    this.el.jobState.textContent = state || "";
  }

  _showError(text) {
    this.el.uploadError.textContent = text;
    this.el.uploadError.hidden = !text;
  }

  async upload() {
    if (!this.files.length) return;
    if (this.jobAbort) this.jobAbort.abort();
    this._showError("");
    this._setUpload(0);
    this._setJob(0, "");
    this.stages.clear();
    this._renderStages();
    this.el.uploadButton.disabled = true;
    try {
      const cameras = this.el.camerasInput.files[0] || null;
      const name = this.el.nameInput.value.trim();
      const photoset = await uploadPhotoset(this.files, cameras, (f) => this._setUpload(f), name);
      this._setJob(0, "queued");
      const options = {};
      if (name) options.name = name;
      if (cameras) options.use_known_cameras = true;
      const job = await createJob(photoset.id, options);
      await this.followJob(job.id);
    } catch (err) {
      this._showError(errorText(err));
    } finally {
      this.el.uploadButton.disabled = this.files.length === 0;
    }
  }

  /** Follow a build job's events until it ends; shows stage names, progress and times. */
  async followJob(jobId) {
    this.jobAbort = new AbortController();
    let final = null;
    await followJobEvents(jobId, (data) => {
      this._applyJobEvent(data);
      if (isTerminal(data)) { final = data; return true; }
      return false;
    }, this.jobAbort.signal);
    if (!final) final = await getJob(jobId);
    this._applyJobEvent(final);
    if (final.state === "succeeded") {
      this._setJob(1, "done");
      await this.refreshDatasets();
    } else if (final.state === "failed") {
      const log = Array.isArray(final.log_tail) && final.log_tail.length ? `\n\n${final.log_tail.join("\n")}` : "";
      this._showError(`build failed: ${final.error || "no detail"}${log}`);
    } else if (final.state === "cancelled") {
      this._setJob(0, "cancelled");
    }
    return final;
  }

  _applyJobEvent(ev) {
    if (!ev || typeof ev !== "object") return;
    const timings = ev.timings || {};
    for (const [name, s] of Object.entries(timings)) {
      const st = this.stages.get(name) || { progress: 0 };
      this.stages.set(name, { ...st, seconds: s, progress: 1, state: "done" });
    }
    if (ev.stage && !this.stages.has(ev.stage)) {
      // A new stage started: the ones before it are finished (a stage without timings ran nothing).
      for (const [name, st] of this.stages) {
        if (st.state !== "done") this.stages.set(name, { ...st, progress: 1, state: "done" });
      }
    }
    if (ev.state === "succeeded") {
      for (const [name, st] of this.stages) this.stages.set(name, { ...st, progress: 1, state: "done" });
    }
    if (ev.stage) {
      const st = this.stages.get(ev.stage) || { progress: 0 };
      const running = ev.state === "running" && !(ev.stage in timings);
      const stageProgress = Number.isFinite(ev.stage_progress) ? ev.stage_progress : st.progress;
      this.stages.set(ev.stage, { ...st, progress: running ? stageProgress : 1, state: running ? "running" : "done" });
    }
    if (Number.isFinite(ev.progress)) this._setJob(ev.state === "succeeded" ? 1 : ev.progress, ev.state);
    else if (ev.state) this.el.jobState.textContent = ev.state;
    this._renderStages();
  }

  _renderStages() {
    const tbody = this.el.stageTable.tBodies[0];
    tbody.replaceChildren(...[...this.stages.entries()].map(([name, st]) => {
      const tr = document.createElement("tr");
      tr.className = st.state || "";
      tr.dataset.stage = name;
      for (const text of [name, pct(st.progress || 0), seconds(st.seconds)]) {
        const td = document.createElement("td");
        td.textContent = text;
        tr.appendChild(td);
      }
      return tr;
    }));
  }

  async refreshDatasets() {
    this.el.datasetsError.hidden = true;
    let list;
    try {
      const body = await listDatasets();
      list = Array.isArray(body) ? body : (body && (body.items || body.datasets)) || [];
    } catch (err) {
      this.el.datasetsError.textContent = errorText(err);
      this.el.datasetsError.hidden = false;
      return;
    }
    for (const u of this.thumbUrls) URL.revokeObjectURL(u);
    this.thumbUrls = [];
    list.sort((a, b) => (b.created_ms || 0) - (a.created_ms || 0));
    this.el.datasetsEmpty.hidden = list.length > 0;
    this.el.datasetList.replaceChildren(...list.map((d) => this._datasetItem(d)));
  }

  _datasetItem(d) {
    const li = document.createElement("li");
    li.dataset.datasetId = d.id;
    const img = document.createElement("img");
    img.alt = `thumbnail of ${d.name || d.id}`;
    const thumb = d.thumbnail_url || `/v1/datasets/${encodeURIComponent(d.id)}/thumbnail`;
    apiBlob("GET", thumb).then((blob) => {
      const url = URL.createObjectURL(blob);
      this.thumbUrls.push(url);
      img.src = url;
    }).catch(() => { img.alt = "no thumbnail"; });
    const title = document.createElement("div");
    title.className = "title";
    title.textContent = d.name || d.id;
    const meta = document.createElement("div");
    meta.className = "muted";
    const when = d.created_ms ? new Date(d.created_ms).toLocaleString() : "";
    meta.textContent = `${d.n_images ?? "?"} photos · ${when}`;
    const actions = document.createElement("div");
    actions.className = "actions";
    const open = document.createElement("button");
    open.textContent = "open";
    open.className = "open";
    open.addEventListener("click", () => this.onOpen(d.id));
    const del = document.createElement("button");
    del.textContent = "delete";
    del.className = "danger delete";
    // Two clicks (no modal dialog): the first arms the button for 3 s.
    del.addEventListener("click", async () => {
      if (!del.dataset.armed) {
        del.dataset.armed = "1";
        del.textContent = "really delete?";
        setTimeout(() => { delete del.dataset.armed; del.textContent = "delete"; }, 3000);
        return;
      }
      try {
        await deleteDataset(d.id);
        await this.refreshDatasets();
      } catch (err) {
        this.el.datasetsError.textContent = errorText(err);
        this.el.datasetsError.hidden = false;
      }
    });
    actions.append(open, del);
    li.append(img, title, meta, actions);
    return li;
  }
}
