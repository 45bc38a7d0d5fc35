"""`ibr inspect PACKAGE [--json] [--no-verify]`: load (and verify) a packaged warp dataset, summarise it.

Exit status: 0 when the package loads, 1 when it is refused (the message on stderr names the file), 2 on
a usage error. The JSON form (`--json`) has `images` (one entry per packaged image), `depth_synthesis`
{targets, filled, filled_fraction, holes}, `warp` {worst_condition_number, triangles, …}, `sky` (the
per-image decisions recorded by the build) and `effects`, `timings`, sizes.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from proto.package import Package, PackageError, package_stats, read_package


def summarise(pkg: Package, verified: bool) -> dict[str, Any]:
    """The JSON summary of a loaded package (see the module docstring)."""
    doc = pkg.manifest
    section = doc.get("package", {})
    entries = {e.get("name"): e for e in section.get("images", [])}
    effects = doc.get("effects", {}) if isinstance(doc.get("effects"), dict) else {}
    sky_by_name = {s.get("image"): s for s in effects.get("sky", []) if isinstance(s, dict)}
    images = []
    for im in pkg.images:
        entry = entries.get(im.name, {})
        stats = dict(entry.get("stats", {}))
        sky = sky_by_name.get(im.name, {"ran": False, "reason": "not recorded"})
        images.append({"name": im.name, "width": im.camera.width, "height": im.camera.height,
                       **stats, "bytes": entry.get("bytes"),
                       "sky": {"ran": bool(sky.get("ran")), "reason": str(sky.get("reason", ""))}})
    totals = package_stats(pkg.images)
    n_bytes = int(section.get("bytes", 0))
    return {
        "path": pkg.root,
        "format_version": doc.get("format_version"),
        "verified": verified,
        "images": images,
        "depth_synthesis": totals["depth_synthesis"],
        "warp": totals["warp"],
        "sky": [{"image": im["name"], **im["sky"]} for im in images],
        "effects": effects,
        "correspondences": int(len(pkg.correspondences)),
        "points": int(len(pkg.points)),
        "extras": sorted(pkg.extras),
        "bytes": n_bytes,
        "bytes_per_image": n_bytes / len(images) if images else 0.0,
        "timings": doc.get("timings", {}),
    }


def _text(s: dict[str, Any]) -> str:
    ds, wp = s["depth_synthesis"], s["warp"]
    lines = [
        f"package {s['path']} (format {s['format_version']}, "
        f"{'checksums verified' if s['verified'] else 'checksums NOT verified'})",
        f"  {len(s['images'])} images, {s['bytes'] / 1e6:.1f} MB "
        f"({s['bytes_per_image'] / 1e6:.2f} MB per image), "
        f"{s['points']} points, {s['correspondences']} superpixel correspondences"
        + (f", extras: {', '.join(s['extras'])}" if s["extras"] else ""),
        f"  depth synthesis: {ds['filled']}/{ds['targets']} targets filled "
        f"({100 * ds['filled_fraction']:.1f} %), {ds['holes']} holes",
        f"  warp: {wp['warped_superpixels']} superpixels warped, {wp['unusable_superpixels']} unusable, "
        f"{wp['triangles']} triangles, worst condition number {wp['worst_condition_number']:.3g}",
    ]
    for im in s["images"]:
        sky = "sky: ran" if im["sky"]["ran"] else "sky: skipped"
        lines.append(f"  - {im['name']}: {im['width']}×{im['height']}, "
                     f"{im.get('n_superpixels', '?')} superpixels, "
                     f"{im.get('n_samples', '?')} samples, {im.get('triangles', '?')} triangles, "
                     f"{(im.get('bytes') or 0) / 1e6:.2f} MB, {sky} ({im['sky']['reason']})")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ibr inspect", description=__doc__.splitlines()[0])
    parser.add_argument("package", help="the build's output folder (holding manifest.json) or the manifest")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-verify", action="store_true",
                        help="skip the SHA-256 checks (sizes are still checked)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse exits 2 on usage errors, 0 on --help
        return int(e.code or 0)
    try:
        pkg = read_package(args.package, verify=not args.no_verify)
    except PackageError as e:
        print(f"ibr inspect: {e}", file=sys.stderr)
        return 1
    summary = summarise(pkg, verified=not args.no_verify)
    print(json.dumps(summary, indent=1) if args.json else _text(summary))
    return 0
