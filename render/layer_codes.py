"""The per-pixel code of a camera layer (pass 1 → pass 2), defined once for numpy and GLSL.

A layer pixel's code is 0 where no superpixel covers it (a hole), else

    LAYER_COVERED + LAYER_SYNTHESIZED·synthesized + LAYER_CORRESPONDENCE·has_correspondence

of the winning superpixel: 1 + 2·synthesized + 4·correspondence, at most 7, so it fits the 8 bits the
GL layer texel keeps for it (render.gl.passes.Layer). The reference raster writes it
(render.reference.raster), the reference blend tests its bits (render.reference.blend); the GL shaders
get the same names as ``#define``s built from `LAYER_CODE_BITS` (render.gl.passes.shader_prelude, put
after the ``#version`` line of every shader file), so Python and GLSL cannot drift apart.
"""

from __future__ import annotations

from typing import Final

LAYER_COVERED: Final = 1
"""Set on every pixel some kept superpixel covers (0 = hole)."""
LAYER_SYNTHESIZED: Final = 2
"""The winning superpixel's depth came from depth synthesis (proto.package.SP_FILLED)."""
LAYER_CORRESPONDENCE: Final = 4
"""The winning superpixel shares a reconstructed point with another image's superpixel."""

LAYER_CODE_BITS: Final[dict[str, int]] = {
    "LAYER_COVERED": LAYER_COVERED,
    "LAYER_SYNTHESIZED": LAYER_SYNTHESIZED,
    "LAYER_CORRESPONDENCE": LAYER_CORRESPONDENCE,
}
"""Name → value of every layer-code bit, in the order of the GLSL ``#define``s."""
