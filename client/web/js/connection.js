// A websocket that reconnects by itself. Transport only: it knows nothing of the messages it carries.
//
// Backoff: 100 ms, doubling, capped at MAX_BACKOFF_MS (1 s) so that after a server restart the
// client is back within about a second of the server listening again. Close codes that retrying
// cannot fix (the caller names them: bad token, unknown dataset, protocol mismatch) stop the retries
// and are reported with the caller's explanation.

export const MIN_BACKOFF_MS = 100;
export const MAX_BACKOFF_MS = 1000;

export class Connection {
  /**
   * @param {object} opts
   * @param {() => string} opts.url builds the URL for each attempt (token may change)
   * @param {string[]} opts.protocols websocket subprotocols to offer
   * @param {Map<number, string>} [opts.fatalCloseCodes] close code → explanation; no retry after these
   * @param {() => void} [opts.onOpen]
   * @param {(text: string) => void} [opts.onText]
   * @param {(data: ArrayBuffer) => void} [opts.onBinary]
   * @param {(status: {state: string, attempt: number, code?: number, reason?: string, retryInMs?: number}) => void} [opts.onStatus]
   */
  constructor(opts) {
    this.opts = opts;
    this.ws = null;
    this.attempt = 0;
    this.closedByUser = false;
    this.retryTimer = null;
    this.opens = 0;
  }

  get connected() {
    return this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  start() {
    this.closedByUser = false;
    this._connect();
  }

  /** Send a JSON-serialisable object; returns false (and drops it) when not connected. */
  send(obj) {
    if (!this.connected) return false;
    this.ws.send(JSON.stringify(obj));
    return true;
  }

  /** Bytes queued in the browser but not yet sent (to avoid piling poses on a slow link). */
  get bufferedAmount() {
    return this.ws ? this.ws.bufferedAmount : 0;
  }

  close() {
    this.closedByUser = true;
    clearTimeout(this.retryTimer);
    if (this.ws) {
      try { this.ws.close(1000, "client closed"); } catch { /* already closing */ }
    }
    this.ws = null;
  }

  _status(status) {
    if (this.opts.onStatus) this.opts.onStatus({ attempt: this.attempt, ...status });
  }

  _connect() {
    clearTimeout(this.retryTimer);
    this._status({ state: this.opens ? "reconnecting" : "connecting" });
    let ws;
    try {
      ws = new WebSocket(this.opts.url(), this.opts.protocols);
    } catch (err) {
      this._status({ state: "failed", reason: String(err) });
      return;
    }
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      if (ws !== this.ws) return;
      this.attempt = 0;
      this.opens += 1;
      this._status({ state: "open" });
      if (this.opts.onOpen) this.opts.onOpen();
    };
    ws.onmessage = (ev) => {
      if (ws !== this.ws) return;
      if (typeof ev.data === "string") {
        if (this.opts.onText) this.opts.onText(ev.data);
      } else if (this.opts.onBinary) {
        this.opts.onBinary(ev.data);
      }
    };
    ws.onclose = (ev) => {
      if (ws !== this.ws) return;
      this.ws = null;
      if (this.closedByUser) return;
      const fatal = this.opts.fatalCloseCodes && this.opts.fatalCloseCodes.get(ev.code);
      if (fatal) {
        this._status({ state: "failed", code: ev.code, reason: ev.reason ? `${fatal} (${ev.reason})` : fatal });
        return;
      }
      const delay = Math.min(MAX_BACKOFF_MS, MIN_BACKOFF_MS * 2 ** this.attempt);
      this.attempt += 1;
      this._status({ state: "disconnected", code: ev.code, reason: ev.reason, retryInMs: delay });
      this.retryTimer = setTimeout(() => this._connect(), delay);
    };
    // onerror is always followed by onclose, which schedules the retry.
    ws.onerror = () => {};
  }
}
