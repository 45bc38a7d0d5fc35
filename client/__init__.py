"""The clients' static files, shipped as package data so that a non-editable install can serve them.

`WEB_ROOT` is the browser client (plain ES modules, served by `ibr serve` at `/`).
"""

from pathlib import Path

WEB_ROOT = Path(__file__).resolve().parent / "web"
