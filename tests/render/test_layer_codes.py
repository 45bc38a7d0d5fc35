"""The layer-code bits are defined once (render.layer_codes) and reach every shader as #defines."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import synthetic_scene as ss

from render import layer_codes
from render.gl.passes import SHADERS, shader_prelude, shader_source, with_prelude
from render.layer_codes import LAYER_CODE_BITS, LAYER_CORRESPONDENCE, LAYER_COVERED, LAYER_SYNTHESIZED
from render.reference.raster import rasterize
from render.warp_geometry import build_geometry, warp_image

SHADER_FILES = sorted(p for p in SHADERS.iterdir() if p.suffix in (".vert", ".frag"))
RENDER_PY = sorted((Path(layer_codes.__file__).parent).rglob("*.py"))

# what the shaders and the numpy code wrote before the bits had names: `(a & 2)`, `code & 4u`,
# `1.0 + 2.0 * in_info.y + 4.0 * in_info.z`, `cd >= 1`
LITERAL_BIT_TEST = re.compile(r"&\s*[24]u?\b")
LITERAL_CODE_SUM = re.compile(r"\b[124](?:\.0)?\s*\*\s*(?:in_info|geom\.synthesized|geom\.correspondence)")
LITERAL_COVERED_TEST = re.compile(r"\b(?:cd|codes?)\b\s*(?:>=\s*1|&\s*1u?)\b")


def parse_defines(prelude: str) -> dict[str, int]:
    return {m[1]: int(m[2]) for m in re.finditer(r"^#define (\w+) (\d+)$", prelude, re.MULTILINE)}


def test_the_prelude_defines_every_bit_with_its_python_value():
    defines = parse_defines(shader_prelude())
    assert defines == LAYER_CODE_BITS
    assert defines == {
        "LAYER_COVERED": LAYER_COVERED,
        "LAYER_SYNTHESIZED": LAYER_SYNTHESIZED,
        "LAYER_CORRESPONDENCE": LAYER_CORRESPONDENCE,
    }


def test_the_bits_are_distinct_and_every_code_fits_the_8_bits_of_a_layer_texel():
    bits = list(LAYER_CODE_BITS.values())
    assert all(b > 0 and b & (b - 1) == 0 for b in bits)  # powers of two
    assert len(set(bits)) == len(bits)
    assert sum(bits) <= 255


@pytest.mark.parametrize("path", SHADER_FILES, ids=lambda p: p.name)
def test_every_shader_file_gets_the_prelude_right_after_its_version_line(path: Path):
    raw = path.read_text(encoding="utf-8")
    version, _, body = raw.partition("\n")
    assert version.startswith("#version")
    assert shader_source(path.name) == version + "\n" + shader_prelude() + body
    # the prelude ends with `#line 2`: compiler messages keep the file's line numbers
    assert shader_prelude().endswith("#line 2\n")


@pytest.mark.parametrize("path", SHADER_FILES, ids=lambda p: p.name)
def test_no_shader_tests_a_layer_code_bit_by_its_number(path: Path):
    code = "\n".join(line.split("//")[0] for line in path.read_text(encoding="utf-8").splitlines())
    for pattern in (LITERAL_BIT_TEST, LITERAL_CODE_SUM, LITERAL_COVERED_TEST):
        assert not pattern.search(code), f"{path.name}: {pattern.search(code)[0]!r}; use the LAYER_* names"


def test_the_shaders_that_write_and_read_codes_use_the_names():
    text = {p.name: p.read_text(encoding="utf-8") for p in SHADER_FILES}
    for name in LAYER_CODE_BITS:
        assert name in text["warp.vert"]  # builds the code
        assert name in text["blend.frag"]  # tests its bits


@pytest.mark.parametrize("path", RENDER_PY, ids=lambda p: str(p.relative_to(p.parents[1])))
def test_no_render_module_tests_a_layer_code_bit_by_its_number(path: Path):
    code = "\n".join(line.split("#")[0] for line in path.read_text(encoding="utf-8").splitlines())
    for pattern in (LITERAL_CODE_SUM, re.compile(r"\bcodes?\w*\s*&\s*[124]\b"), LITERAL_COVERED_TEST):
        assert not pattern.search(code), f"{path}: {pattern.search(code)[0]!r}; use render.layer_codes"


def test_a_shader_without_a_version_line_is_refused_with_its_name():
    with pytest.raises(ValueError, match="broken.frag.*#version"):
        with_prelude("// no version\nvoid main() {}\n", "broken.frag")


def test_reference_layer_codes_are_built_from_the_bits():
    """Known answer on the synthetic scene: every covered pixel has LAYER_COVERED, and its other bits are
    the winning superpixel's flags (some synthesized, some with a correspondence)."""
    package = ss.make_package()
    image = package.images[1]
    geom = build_geometry(image)
    cam = ss.novel_camera((0.1, 0.05, 0.4))
    warped = warp_image(geom, cam, near=0.05, max_coord=1e5)
    labels = np.asarray(image.labels, np.int32)
    layer = rasterize(geom, warped, image.photo, labels, cam.width, cam.height, depth_push=0.02)
    covered = layer.depth > 0
    assert covered.mean() > 0.5
    assert np.all((layer.code[covered] & LAYER_COVERED) != 0)
    assert np.all(layer.code[~covered] == 0)
    assert np.all(layer.code <= sum(LAYER_CODE_BITS.values()))
    assert np.any((layer.code & LAYER_SYNTHESIZED) != 0)
    possible = {
        LAYER_COVERED + LAYER_SYNTHESIZED * s + LAYER_CORRESPONDENCE * c
        for s, c in zip(geom.synthesized[geom.usable], geom.correspondence[geom.usable], strict=True)
    }
    assert set(np.unique(layer.code[covered]).tolist()) <= possible
