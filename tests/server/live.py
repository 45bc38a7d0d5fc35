"""Helpers for tests against the real thing: `ibr serve` / `ibr worker` / redis-server subprocesses on
free loopback ports, a synthetic scene upload, and a websocket session client."""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

REPO_ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, timeout: float, proc: subprocess.Popen[Any] | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening on {port}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


def stop(proc: subprocess.Popen[Any], sig: int = signal.SIGTERM, timeout: float = 15.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@dataclass
class Server:
    url: str
    port: int
    token: str
    proc: subprocess.Popen[Any]
    log: Path

    def client(self, timeout: float = 60.0) -> httpx.Client:
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.token}"}, timeout=timeout
        )

    def ws_url(self, dataset_id: str) -> str:
        return f"ws://127.0.0.1:{self.port}/v1/datasets/{dataset_id}/session?token={self.token}"


def launch(storage: Path, port: int, env: dict[str, str], log: Path, *args: str) -> subprocess.Popen[bytes]:
    """Start `ibr serve` on `port` with exactly `env` (nothing inherited), its output to `log`."""
    command = [sys.executable, "-m", "cli.main", "serve", "--port", str(port), "--storage", str(storage)]
    with open(log, "wb") as out:
        return subprocess.Popen(
            [*command, *args],
            cwd=REPO_ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )


@contextlib.contextmanager
def serve(
    storage: Path, token: str, *args: str, env: dict[str, str] | None = None, log_dir: Path | None = None
) -> Iterator[Server]:
    """`ibr serve` on a free port (uvicorn, real sockets), stopped afterwards."""
    port = free_port()
    log = (log_dir or storage.parent) / f"serve-{port}.log"
    proc = launch(storage, port, dict(os.environ, IBR_TOKENS=token, **(env or {})), log, *args)
    try:
        wait_for_port(port, 60, proc)
        yield Server(f"http://127.0.0.1:{port}", port, token, proc, log)
    finally:
        stop(proc)


def synth_scene(out: Path, preset: str = "tiny") -> Path:
    """`ibr synth PRESET OUT` (cached at OUT)."""
    if not (out / "cameras.json").is_file():
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run(
            [sys.executable, "-m", "cli.main", "synth", preset, str(out)],
            cwd=REPO_ROOT,
            check=True,
            capture_output=True,
            timeout=300,
        )
    return out


def upload_scene(client: httpx.Client, scene: Path, name: str = "tiny") -> dict[str, Any]:
    """POST the scene's photos + cameras.json as one multipart upload; returns the photoset."""
    files = [
        ("files", (Path(p).name, Path(p).read_bytes(), "image/jpeg"))
        for p in sorted(glob.glob(str(scene / "images" / "*.jpg")))
    ]
    files.append(("files", ("cameras.json", (scene / "cameras.json").read_bytes(), "application/json")))
    r = client.post("/v1/photosets", files=files, data={"name": name})
    r.raise_for_status()
    return dict(r.json())


def follow_events(client: httpx.Client, job_id: str, timeout: float = 600.0) -> list[dict[str, Any]]:
    """Read /v1/jobs/{id}/events until `end`; returns every event's Job (the last is the final one)."""
    events: list[dict[str, Any]] = []
    with client.stream("GET", f"/v1/jobs/{job_id}/events", timeout=timeout) as s:
        kind = None
        for line in s.iter_lines():
            if line.startswith("event:"):
                kind = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                doc = json.loads(line[5:])
                doc["_event"] = kind
                events.append(doc)
                if kind == "end":
                    break
    return events


def redis_server(tmp: Path) -> tuple[subprocess.Popen[Any], int]:
    """A throwaway redis-server on a free loopback port (no persistence)."""
    binary = shutil.which("redis-server") or "/usr/bin/redis-server"
    port = free_port()
    proc = subprocess.Popen(
        [
            binary,
            "--port",
            str(port),
            "--bind",
            "127.0.0.1",
            "--save",
            "",
            "--appendonly",
            "no",
            "--dir",
            str(tmp),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_for_port(port, 20, proc)
    return proc, port
