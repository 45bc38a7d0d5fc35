"""calibrate: structure from motion (pycolmap, SIFT) → cameras at working resolution + sparse cloud.

Two modes:
- "sfm": features, matching (exhaustive for up to `exhaustive_max_images` photos, sequential beyond)
  and incremental mapping. Images that do not register are kept with camera None and a warning.
- "known": `known_cameras` is a `cameras.json` (proto.cameras format, matched by file name) or a COLMAP
  model folder (text or binary); only features, matching and point triangulation with the given,
  fixed poses run.

Camera model: PINHOLE (fx, fy, principal point at the image centre, no distortion), one shared
camera per image size (COLMAP's per-folder mode over one folder per size). The datasets we target are
undistorted or nearly so, and everything downstream is a pinhole `proto.cameras.Camera`, so an
undistortion step would buy little; a photo set with strong lens distortion would need one.

COLMAP puts pixel centres at +0.5; proto.cameras at integers: K's principal point is shifted by 0.5
on the way in and out, and so are observed 2D positions.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pycolmap

from proto.cameras import Camera, load_cameras_json
from worker.artifacts import Calibration, Ingested
from worker.build import BuildError
from worker.pipeline import Stage

log = logging.getLogger(__name__)

MIN_REGISTERED = 3


@dataclass(frozen=True)
class Config:
    num_threads: int = 2
    """CPU threads for feature extraction, matching and mapping."""
    max_num_features: int = 8192
    """SIFT features per image at most."""
    exhaustive_max_images: int = 30
    """Match every pair up to this many photos; beyond, sequential matching (by file order)."""
    sequential_overlap: int = 10
    """Sequential matching: each photo is matched to this many following photos."""
    camera_model: str = "PINHOLE"
    """COLMAP camera model for SfM (a pinhole model: distortion is not modelled downstream)."""
    random_seed: int = 0
    """Seed of COLMAP's RANSAC and mapper, for repeatable builds."""


# --- pycolmap ⇄ proto.cameras -------------------------------------------------------------------


def camera_from_colmap(cam: Any, cam_from_world: Any, width: int, height: int) -> Camera:
    """A proto Camera from a pycolmap camera + pose, rescaled to (width, height)."""
    K = np.array(cam.calibration_matrix(), dtype=np.float64)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    R = np.array(cam_from_world.rotation.matrix(), dtype=np.float64)
    t = np.array(cam_from_world.translation, dtype=np.float64).reshape(3)
    out = Camera(K=K, R=R, t=t, width=int(cam.width), height=int(cam.height))
    if (out.width, out.height) != (width, height):
        out = out.scaled(width, height)
    return out


def _cam_from_world(img: Any) -> Any:
    pose = img.cam_from_world
    return pose() if callable(pose) else pose


def calibration_from_reconstruction(rec: Any, names: list[str], sizes: list[tuple[int, int]],
                                    mode: str, cameras: list[Camera | None] | None = None) -> Calibration:
    """Convert a pycolmap Reconstruction (image names = basenames of `names`) to a Calibration.

    `cameras` overrides the reconstruction's cameras (known mode); observations always come from `rec`.
    """
    ids = np.array(sorted(rec.points3D.keys()), dtype=np.int64)
    index = {int(pid): i for i, pid in enumerate(ids)}
    points = np.array([rec.points3D[int(p)].xyz for p in ids], dtype=np.float64).reshape(-1, 3)
    colors = np.array([rec.points3D[int(p)].color for p in ids], dtype=np.uint8).reshape(-1, 3)
    by_name = {Path(img.name).name: img for img in rec.images.values() if img.has_pose}
    out_cams: list[Camera | None] = []
    observations = []
    for i, name in enumerate(names):
        img = by_name.get(name)
        w, h = sizes[i]
        if cameras is not None:
            out_cams.append(cameras[i])
        elif img is None:
            out_cams.append(None)
        else:
            out_cams.append(camera_from_colmap(rec.cameras[img.camera_id], _cam_from_world(img), w, h))
        pidx: list[int] = []
        pxy: list[tuple[float, float]] = []
        if img is not None and out_cams[-1] is not None:
            sx = w / rec.cameras[img.camera_id].width
            sy = h / rec.cameras[img.camera_id].height
            for p2d in img.points2D:
                if p2d.has_point3D():
                    pidx.append(index[int(p2d.point3D_id)])
                    pxy.append(((p2d.xy[0]) * sx - 0.5, (p2d.xy[1]) * sy - 0.5))
        observations.append((np.array(pidx, dtype=np.int64),
                             np.array(pxy, dtype=np.float64).reshape(-1, 2)))
    err = float(rec.compute_mean_reprojection_error()) if len(ids) else float("nan")
    return Calibration(cameras=out_cams, points=points, colors=colors, observations=observations,
                       mode=mode, reprojection_error_px=err)


# --- workspace ------------------------------------------------------------------------------------


def _write_images(ingested: Ingested, image_dir: Path) -> list[str]:
    """Write working-size images, one sub-folder per size (shared intrinsics per folder)."""
    rel: list[str] = []
    for name, rgb in zip(ingested.names, ingested.images, strict=True):
        h, w = rgb.shape[:2]
        sub = image_dir / f"{w}x{h}"
        sub.mkdir(parents=True, exist_ok=True)
        ext = Path(name).suffix.lower()
        params = [cv2.IMWRITE_JPEG_QUALITY, 95] if ext in (".jpg", ".jpeg") else []
        if not cv2.imwrite(str(sub / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
            raise OSError(f"cannot write {sub / name} for SfM")
        rel.append(f"{w}x{h}/{name}")
    return rel


def _extract_and_match(config: Config, db_path: Path, image_dir: Path, rel_names: list[str],
                       camera_mode: Any) -> None:
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = config.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = config.num_threads
    extraction.use_gpu = False
    extraction.sift.max_num_features = config.max_num_features
    pycolmap.extract_features(db_path, image_dir, image_names=rel_names, camera_mode=camera_mode,
                              reader_options=reader, extraction_options=extraction)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = config.num_threads
    matching.use_gpu = False
    if len(rel_names) <= config.exhaustive_max_images:
        pycolmap.match_exhaustive(db_path, matching_options=matching)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = config.sequential_overlap
        pairing.num_threads = config.num_threads
        pycolmap.match_sequential(db_path, matching_options=matching, pairing_options=pairing)


def _mapper_options(config: Config, n_images: int) -> Any:
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = config.num_threads
    opts.random_seed = config.random_seed
    opts.min_model_size = min(opts.min_model_size, max(MIN_REGISTERED, n_images // 2))
    opts.multiple_models = False
    return opts


def run_sfm(config: Config, ingested: Ingested, work: Path) -> Calibration:
    """Incremental SfM from scratch."""
    image_dir, db_path, out_path = work / "images", work / "database.db", work / "sparse"
    out_path.mkdir(parents=True, exist_ok=True)
    rel = _write_images(ingested, image_dir)
    _extract_and_match(config, db_path, image_dir, rel, pycolmap.CameraMode.PER_FOLDER)
    recs = pycolmap.incremental_mapping(db_path, image_dir, out_path,
                                        options=_mapper_options(config, len(rel)))
    sizes = [(im.shape[1], im.shape[0]) for im in ingested.images]
    if not recs:
        raise BuildError("structure from motion found no consistent camera poses: the photos may not "
                         "overlap enough (take them 1–3 m apart, all facing the same scene)")
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    return calibration_from_reconstruction(rec, ingested.names, sizes, mode="sfm")


def load_known_cameras(source: Path, ingested: Ingested) -> tuple[list[Camera | None], list[str]]:
    """Cameras for the ingested photos from a cameras.json or a COLMAP model folder, at working size.

    Returns (cameras, warnings); photos the source does not describe get None.
    """
    warnings: list[str] = []
    given: dict[str, Camera] = {}
    if source.is_dir():
        try:
            rec = pycolmap.Reconstruction(str(source))
        except Exception as e:  # pycolmap raises plain RuntimeError/ValueError on a bad folder
            raise BuildError(f"{source}: not a readable COLMAP model folder ({e})") from e
        for img in rec.images.values():
            if not img.has_pose:
                continue
            cam = rec.cameras[img.camera_id]
            if not cam.model_name.endswith("PINHOLE"):
                warnings.append(f"{source}: camera {img.camera_id} is {cam.model_name}; its distortion "
                                "is ignored (pinhole model downstream)")
            given[Path(img.name).name] = camera_from_colmap(cam, _cam_from_world(img), cam.width,
                                                            cam.height)
    else:
        try:
            given = load_cameras_json(str(source))
        except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
            raise BuildError(f"{source}: not a readable cameras.json ({e})") from e
    cams: list[Camera | None] = []
    for name, rgb in zip(ingested.names, ingested.images, strict=True):
        known = given.get(name)
        if known is None:
            warnings.append(f"{name}: no camera in {source.name}; left unregistered")
            cams.append(None)
            continue
        h, w = rgb.shape[:2]
        cams.append(known if (known.width, known.height) == (w, h) else known.scaled(w, h))
    return cams, list(dict.fromkeys(warnings))


def run_known(config: Config, ingested: Ingested, known: Path, work: Path) -> Calibration:
    """Features + matching + triangulation with fixed, given poses and intrinsics."""
    cams, warnings = load_known_cameras(known, ingested)
    keep = [i for i, c in enumerate(cams) if c is not None]
    if len(keep) < MIN_REGISTERED:
        raise BuildError(f"{known}: only {len(keep)} of the photos have a camera, at least "
                         f"{MIN_REGISTERED} are needed")
    image_dir, db_path, out_path = work / "images", work / "database.db", work / "sparse"
    out_path.mkdir(parents=True, exist_ok=True)
    sub = Ingested(names=[ingested.names[i] for i in keep], images=[ingested.images[i] for i in keep],
                   original_paths=[], original_sizes=[])
    rel = _write_images(sub, image_dir)
    _extract_and_match(config, db_path, image_dir, rel, pycolmap.CameraMode.PER_IMAGE)

    rec = pycolmap.Reconstruction()
    db = pycolmap.Database.open(str(db_path))
    try:
        by_name = {Path(im.name).name: im for im in db.read_all_images()}
        for i in keep:
            cam = cams[i]
            assert cam is not None
            dbim = by_name[ingested.names[i]]
            K = cam.K
            pcam = pycolmap.Camera.create_from_model_name(
                dbim.camera_id, "PINHOLE", 0.0, cam.width, cam.height)
            pcam.params = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]
            db.update_camera(pcam)
            rec.add_camera_with_trivial_rig(pcam)
            kp = np.asarray(db.read_keypoints(dbim.image_id))[:, :2].astype(np.float64)
            image = pycolmap.Image(name=dbim.name, keypoints=kp, camera_id=dbim.camera_id,
                                   image_id=dbim.image_id)
            pose = pycolmap.Rigid3d(pycolmap.Rotation3d(cam.R), cam.t)
            rec.add_image_with_trivial_frame(image, pose)
    finally:
        db.close()
    opts = _mapper_options(config, len(keep))
    rec = pycolmap.triangulate_points(rec, db_path, image_dir, out_path, clear_points=True, options=opts)
    sizes = [(im.shape[1], im.shape[0]) for im in ingested.images]
    calib = calibration_from_reconstruction(rec, ingested.names, sizes, mode="known", cameras=cams)
    calib.warnings.extend(warnings)
    return calib


def run(config: Config, ingest: Ingested, known_cameras: Path | None, out_dir: Path) -> Calibration:
    """Calibrate in a temporary workspace under OUT_DIR/cache (removed afterwards)."""
    cache = Path(out_dir) / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="calibrate-", dir=cache))
    try:
        if known_cameras is not None:
            calib = run_known(config, ingest, Path(known_cameras), work)
        else:
            calib = run_sfm(config, ingest, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for name, cam in zip(ingest.names, calib.cameras, strict=True):
        if cam is None and calib.mode == "sfm":
            msg = f"{name}: not registered by structure from motion; dropped from the walkthrough"
            log.warning(msg)
            calib.warnings.append(msg)
    n_reg = sum(c is not None for c in calib.cameras)
    if n_reg < MIN_REGISTERED:
        raise BuildError(f"only {n_reg} of {len(ingest.names)} photos could be registered, at least "
                         f"{MIN_REGISTERED} are needed: take more overlapping photos of the same scene")
    log.info("calibrate (%s): %d/%d registered, %d points, reprojection error %.3f px", calib.mode,
             n_reg, len(ingest.names), len(calib.points), calib.reprojection_error_px)
    return calib


def stage(config: Config) -> Stage:
    return Stage(name="calibrate", config=config, deps=("ingest", "known_cameras", "out_dir"), run=run,
                 version="1")
