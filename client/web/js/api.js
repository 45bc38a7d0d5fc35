// REST + server-sent events client for the ibr service (/v1/...).
//
// Auth: a bearer token. The page receives it once in its own URL (`/?token=T`, printed by
// `ibr serve`), keeps it in sessionStorage (per tab, gone when the tab closes) and removes it from the
// address bar so it does not end up in history or screenshots. REST calls send
// `Authorization: Bearer T`; the websocket, which cannot carry headers from a browser, sends `?token=T`.
//
// Server errors are surfaced verbatim: FastAPI's {"detail": ...} body becomes ApiError.detail.

const TOKEN_KEY = "ibr.token";

/** Read the token from `?token=` (and forget it from the URL) or from sessionStorage. */
export function initToken() {
  const url = new URL(window.location.href);
  const fromUrl = url.searchParams.get("token");
  if (fromUrl) {
    sessionStorage.setItem(TOKEN_KEY, fromUrl);
    url.searchParams.delete("token");
    window.history.replaceState(null, "", url.pathname + url.search + url.hash);
  }
  return getToken();
}

/** The bearer token, or "" when the page was opened without one. */
export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

/** An error from the API, with the server's own `detail` text (shown to the user as is). */
export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail, null, 2));
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
  }
}

function authHeaders(extra = {}) {
  const token = getToken();
  return token ? { ...extra, Authorization: `Bearer ${token}` } : { ...extra };
}

async function errorFromResponse(resp) {
  let detail = `${resp.status} ${resp.statusText}`;
  try {
    const text = await resp.text();
    try {
      const body = JSON.parse(text);
      detail = body && body.detail !== undefined ? body.detail : body;
    } catch {
      if (text) detail = text;
    }
  } catch { /* keep the status line */ }
  return new ApiError(resp.status, detail);
}

/** fetch() with auth and an optional JSON body; throws ApiError on HTTP errors. */
async function authedFetch(method, path, body) {
  const init = { method, headers: authHeaders() };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const resp = await fetch(path, init);
  if (!resp.ok) throw await errorFromResponse(resp);
  return resp;
}

/** fetch() with auth; returns parsed JSON (or null for 204); throws ApiError on HTTP errors. */
export async function apiJson(method, path, body) {
  const resp = await authedFetch(method, path, body);
  if (resp.status === 204) return null;
  const text = await resp.text();
  return text ? JSON.parse(text) : null;
}

/** fetch() with auth returning a Blob (thumbnails, MP4s); throws ApiError on HTTP errors. */
export async function apiBlob(method, path, body) {
  return (await authedFetch(method, path, body)).blob();
}

/**
 * Upload photos (or one zip) and an optional cameras.json as multipart/form-data.
 * XMLHttpRequest rather than fetch: only XHR reports upload progress.
 * @param {File[]} files photos or a single .zip
 * @param {File|null} camerasFile optional known cameras (cameras.json)
 * @param {(fraction: number) => void} onProgress upload progress in [0, 1]
 * @param {string} name optional photoset name
 * @returns {Promise<object>} the created photoset ({id, ...})
 */
export function uploadPhotoset(files, camerasFile, onProgress, name = "") {
  return new Promise((resolve, reject) => {
    const form = new FormData();
    for (const f of files) form.append("files", f, f.name);
    // Known cameras travel as one more "files" part; the server recognises the name cameras.json.
    if (camerasFile) form.append("files", camerasFile, "cameras.json");
    if (name) form.append("name", name);
    const xhr = new XMLHttpRequest();
    xhr.open("POST", "/v1/photosets");
    const token = getToken();
    if (token) xhr.setRequestHeader("Authorization", `Bearer ${token}`);
    xhr.upload.onprogress = (ev) => {
      if (ev.lengthComputable && ev.total > 0) onProgress(ev.loaded / ev.total);
    };
    xhr.onload = () => {
      let body = null;
      try { body = xhr.responseText ? JSON.parse(xhr.responseText) : null; } catch { body = xhr.responseText; }
      if (xhr.status >= 200 && xhr.status < 300) {
        onProgress(1);
        resolve(body);
      } else {
        const detail = body && body.detail !== undefined ? body.detail : (body || `${xhr.status} ${xhr.statusText}`);
        reject(new ApiError(xhr.status, detail));
      }
    };
    xhr.onerror = () => reject(new ApiError(0, "network error during upload (is the server running?)"));
    xhr.send(form);
  });
}

/** Start a build job for a photoset; returns the job ({id, ...}). */
export function createJob(photosetId, options = {}) {
  return apiJson("POST", "/v1/jobs", { photoset_id: photosetId, options });
}

export function getJob(jobId) {
  return apiJson("GET", `/v1/jobs/${encodeURIComponent(jobId)}`);
}

export function listDatasets() {
  return apiJson("GET", "/v1/datasets");
}

export function getDataset(id) {
  return apiJson("GET", `/v1/datasets/${encodeURIComponent(id)}`);
}

export function deleteDataset(id) {
  return apiJson("DELETE", `/v1/datasets/${encodeURIComponent(id)}`);
}

/** Thumbnail as an object URL (an <img src> cannot carry the bearer header). Caller revokes it. */
export async function thumbnailUrl(id) {
  const blob = await apiBlob("GET", `/v1/datasets/${encodeURIComponent(id)}/thumbnail`);
  return URL.createObjectURL(blob);
}

/**
 * Follow a job's server-sent events (text/event-stream) until it ends or `signal` aborts.
 * fetch + a small SSE parser rather than EventSource, because EventSource cannot send the
 * Authorization header. Each event's JSON `data` is passed to onEvent together with its event name.
 * Reconnects (with Last-Event-ID) if the stream drops before a terminal event.
 * @param {string} jobId
 * @param {(data: object, eventName: string) => (boolean|void)} onEvent return true to stop
 * @param {AbortSignal} [signal]
 */
export async function followJobEvents(jobId, onEvent, signal) {
  let lastId = "";
  for (let attempt = 0; attempt < 50; attempt++) {
    if (signal && signal.aborted) return;
    const headers = authHeaders({ Accept: "text/event-stream" });
    if (lastId) headers["Last-Event-ID"] = lastId;
    let resp;
    try {
      resp = await fetch(`/v1/jobs/${encodeURIComponent(jobId)}/events`, { headers, signal });
    } catch (err) {
      if (signal && signal.aborted) return;
      await sleep(Math.min(1000, 100 * 2 ** attempt));
      continue;
    }
    if (!resp.ok) throw await errorFromResponse(resp);
    const reader = resp.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    let stop = false;
    try {
      while (!stop) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value.replace(/\r\n?/g, "\n");
        let sep;
        while ((sep = buffer.indexOf("\n\n")) >= 0) {
          const raw = buffer.slice(0, sep);
          buffer = buffer.slice(sep + 2);
          const ev = parseSseEvent(raw);
          if (ev.id) lastId = ev.id;
          if (ev.data === null) continue;
          let data;
          try { data = JSON.parse(ev.data); } catch { data = { message: ev.data }; }
          if (ev.event === "error") throw new ApiError(0, data.detail || data.message || "job event stream error");
          if (onEvent(data, ev.event) === true) { stop = true; break; }
        }
      }
    } catch (err) {
      if (signal && signal.aborted) return;
      if (err instanceof ApiError) throw err;
    } finally {
      try { reader.cancel(); } catch { /* already closed */ }
    }
    if (stop) return;
    // The stream ended without a terminal event: the caller decides from the job state.
    const job = await getJob(jobId);
    if (isTerminal(job)) {
      onEvent(job, "end");
      return;
    }
    await sleep(300);
  }
}

/** Parse one SSE block ("event: x\nid: y\ndata: ...") into {event, id, data}. */
export function parseSseEvent(raw) {
  const ev = { event: "message", id: "", data: null };
  const dataLines = [];
  for (const line of raw.split("\n")) {
    if (!line || line.startsWith(":")) continue;
    const colon = line.indexOf(":");
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? "" : line.slice(colon + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "event") ev.event = value;
    else if (field === "id") ev.id = value;
    else if (field === "data") dataLines.push(value);
  }
  if (dataLines.length) ev.data = dataLines.join("\n");
  return ev;
}

/** True for a job (or job event) in a final state. */
export function isTerminal(job) {
  const s = job && (job.state || job.status);
  return s === "succeeded" || s === "failed" || s === "done" || s === "error" || s === "cancelled";
}

export function sleep(ms) {
  return new Promise((r) => setTimeout(r, ms));
}

/** Ask the server to render a camera path to MP4 (POST /v1/datasets/{id}/renders); returns the job. */
export function renderPath(datasetId, body) {
  return apiJson("POST", `/v1/datasets/${encodeURIComponent(datasetId)}/renders`, body);
}

/** Follow any job to its end; `onUpdate` sees every event; resolves to the final job. */
export async function followJob(jobId, onUpdate) {
  let final = null;
  await followJobEvents(jobId, (data) => {
    if (onUpdate) onUpdate(data);
    if (isTerminal(data)) { final = data; return true; }
    return false;
  });
  return final && final.id ? final : getJob(jobId);
}
