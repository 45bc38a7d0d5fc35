"""superpixels: ~1000 SLIC superpixels at 768×512, contiguous labels, exact 4-connected adjacency."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from worker.stages import superpixels


def photo_like(w: int = 768, h: int = 512, seed: int = 0) -> np.ndarray:
    """Smooth random colour field with some edges: superpixel-able like a photo."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, (h // 16, w // 16, 3), dtype=np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(img)


def brute_force_adjacency(labels: np.ndarray) -> set[tuple[int, int]]:
    pairs = set()
    H, W = labels.shape
    for y in range(H):
        for x in range(W):
            for dy, dx in ((0, 1), (1, 0)):
                if y + dy < H and x + dx < W and labels[y, x] != labels[y + dy, x + dx]:
                    a, b = sorted((int(labels[y, x]), int(labels[y + dy, x + dx])))
                    pairs.add((a, b))
    return pairs


def test_about_a_thousand_superpixels_with_contiguous_labels() -> None:
    sp = superpixels.segment(photo_like(), superpixels.Config())
    assert sp.labels.shape == (512, 768) and sp.labels.dtype == np.int32
    assert 700 <= sp.count <= 1300
    assert np.array_equal(np.unique(sp.labels), np.arange(sp.count))


def test_adjacency_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    labels = superpixels.relabel_contiguous(rng.integers(0, 7, (12, 15)) * 10)
    adj = superpixels.adjacency(labels)
    assert adj.dtype == np.int32 and adj.shape[1] == 2
    assert (adj[:, 0] < adj[:, 1]).all()
    assert len(np.unique(adj, axis=0)) == len(adj)
    assert set(map(tuple, adj.tolist())) == brute_force_adjacency(labels)


def test_adjacency_of_real_segmentation_is_symmetric_and_connected() -> None:
    sp = superpixels.segment(photo_like(200, 160, 1), superpixels.Config())
    assert set(map(tuple, sp.adjacency.tolist())) == brute_force_adjacency(sp.labels)
    # every superpixel touches another (connected label map with more than one superpixel)
    assert set(np.unique(sp.adjacency)) == set(range(sp.count))


@pytest.mark.parametrize("shape", [(512, 768), (40, 30)])
def test_uniform_image_still_segments(shape: tuple[int, int]) -> None:
    sp = superpixels.segment(np.full((*shape, 3), 128, np.uint8), superpixels.Config())
    assert sp.count >= 1 and np.array_equal(np.unique(sp.labels), np.arange(sp.count))


def test_single_label_has_no_adjacency() -> None:
    assert superpixels.adjacency(np.zeros((5, 5), np.int32)).shape == (0, 2)


def test_unknown_algorithm_is_refused() -> None:
    with pytest.raises(ValueError, match="SLIC, SLICO or MSLIC|must be one of"):
        superpixels.segment(photo_like(64, 64), superpixels.Config(algorithm="watershed"))
