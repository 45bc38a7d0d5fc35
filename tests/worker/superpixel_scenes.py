"""Hand-built inputs for the depth-synthesis, sky and correspondence tests: block superpixels."""

from __future__ import annotations

import numpy as np

from worker.artifacts import SOURCE_MVS, ImageSamples, ImageSuperpixels


def block_superpixels(h: int, w: int, block: int) -> ImageSuperpixels:
    """Square `block`-pixel superpixels in row-major order, with their 4-connected adjacency."""
    ys, xs = np.mgrid[0:h, 0:w]
    cols = (w + block - 1) // block
    labels = ((ys // block) * cols + xs // block).astype(np.int32)
    pairs = np.concatenate([
        np.stack([labels[:, :-1].ravel(), labels[:, 1:].ravel()], axis=1),
        np.stack([labels[:-1].ravel(), labels[1:].ravel()], axis=1),
    ])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    pairs = np.unique(np.sort(pairs, axis=1), axis=0).astype(np.int32)
    return ImageSuperpixels(labels=labels, adjacency=pairs)


def samples_in(sp: ImageSuperpixels, ids: list[int] | np.ndarray, depth_of, per_sp: int = 10,
               seed: int = 0) -> ImageSamples:
    """`per_sp` samples at random distinct pixels of each listed superpixel; depth_of(sp_id, x, y) → depth."""
    rng = np.random.default_rng(seed)
    xy, d = [], []
    for s in ids:
        ys, xs = np.nonzero(sp.labels == s)
        pick = rng.choice(xs.size, size=min(per_sp, xs.size), replace=False)
        for k in pick:
            xy.append((xs[k], ys[k]))
            d.append(depth_of(int(s), float(xs[k]), float(ys[k])))
    xy_a = np.asarray(xy, np.float32).reshape(-1, 2)
    return ImageSamples(xy=xy_a, depth=np.asarray(d, np.float32),
                        source=np.full(len(d), SOURCE_MVS, np.uint8), point_id=np.full(len(d), -1, np.int64))


def empty_samples() -> ImageSamples:
    return ImageSamples(xy=np.zeros((0, 2), np.float32), depth=np.zeros(0, np.float32),
                        source=np.zeros(0, np.uint8), point_id=np.zeros(0, np.int64))
