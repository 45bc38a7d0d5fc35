"""Publish a build: OUT_DIR/manifest.json, written last and atomically (the commit point).

The manifest (documented in docs/dataset-format.md, "manifest.json") describes every ingested image —
its camera at working resolution, or nulls when unregistered — and the sample counts, plus the stage
timings, the rejected files, the build's warnings and the calibration summary. Stages that did not
run (`ibr build --until ...`) simply contribute nothing.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from proto.manifest import MANIFEST_NAME, image_entry, new_manifest, write_json_atomic
from proto.package import write_package
from worker.artifacts import SOURCE_MVS, SOURCE_SFM
from worker.package_arrays import build_package, manifest_sections
from worker.pipeline import Pipeline

log = logging.getLogger(__name__)


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def publish_build(out_dir: Path, pipe: Pipeline, results: dict[str, Any]) -> dict[str, Any]:
    """Build the manifest from the stage results, write OUT_DIR/manifest.json, and return it."""
    ingest = results["ingest"]
    calib = results.get("calibrate")
    samples = results.get("depth_samples")
    images = []
    for i, name in enumerate(ingest.names):
        h, w = ingest.images[i].shape[:2]
        cam = calib.cameras[i] if calib is not None else None
        n_sfm = n_mvs = 0
        if samples is not None:
            src = samples.images[i].source
            n_sfm, n_mvs = int((src == SOURCE_SFM).sum()), int((src == SOURCE_MVS).sum())
        images.append(image_entry(name, w, h, cam, n_sfm, n_mvs))
    warnings: list[str] = [f"{r.file}: rejected ({r.reason})" for r in ingest.rejected]
    extra: dict[str, Any] = {
        "rejected": [{"file": r.file, "reason": r.reason} for r in ingest.rejected],
    }
    if calib is not None:
        warnings += list(calib.warnings)
        extra["calibration"] = {
            "mode": calib.mode,
            "registered": int(sum(c is not None for c in calib.cameras)),
            "reprojection_error_px": _finite_or_none(calib.reprojection_error_px),
        }
    extra["warnings"] = warnings
    doc = new_manifest(images, pipe.timings, **extra)
    if "warp_operators" in results:
        # write_package stores the package files first, then this manifest plus its `package`/`files`/
        # `effects` sections, so the manifest stays the commit point of a build with a package too.
        doc.update(manifest_sections(results))
        doc = write_package(out_dir, build_package(results), doc)
    else:
        write_json_atomic(doc, str(Path(out_dir) / MANIFEST_NAME))
    log.info("published %s (%d images)", Path(out_dir) / MANIFEST_NAME, len(images))
    return doc
