#version 330
// Pass 1: matte by label (+ soft extension into close-depth neighbours), constant depth per superpixel.
uniform sampler2D photo;     // RGB8, linear, clamp to edge
uniform isampler2D matte;    // RGBA16I (RGBA32I for ids > 32767) (label, up to 3 superpixels whose soft matte covers the pixel, -1 none)
uniform vec2 src_size;       // source photo (width, height)
uniform float near;          // depth buffer stores 1 - near / z
uniform float push;          // extension fragments are tested at z * (1 + push)
in vec2 v_uv;
flat in float v_z;
flat in int v_sp;
flat in float v_code;
// x: r | g << 8 | b << 16 | code << 24 (8-bit, rounded half up as an RGBA8 target would store them;
// code = LAYER_COVERED + LAYER_SYNTHESIZED * synthesized + LAYER_CORRESPONDENCE * correspondence,
// the #defines of render.layer_codes), y: float bits of the superpixel's novel-view depth
layout(location = 0) out uvec2 out_layer;
void main() {
    ivec2 t = clamp(ivec2(floor(v_uv + 0.5)), ivec2(0), ivec2(src_size) - 1);
    float z = v_z;
    ivec4 m = texelFetch(matte, t, 0);
    if (m.x != v_sp) {
        if (m.y != v_sp && m.z != v_sp && m.w != v_sp) discard;
        z *= 1.0 + push;
    }
    gl_FragDepth = 1.0 - near / z;
    uvec4 c = uvec4(clamp(vec4(texture(photo, (v_uv + 0.5) / src_size).rgb, v_code), 0.0, 1.0) * 255.0 + 0.5);
    out_layer = uvec2(c.r | (c.g << 8u) | (c.b << 16u) | (c.a << 24u), floatBitsToUint(v_z));
}
