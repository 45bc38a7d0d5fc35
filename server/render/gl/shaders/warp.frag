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
layout(location = 0) out vec4 out_color;  // rgb, a = (1 + 2 synthesized + 4 correspondence) / 255
layout(location = 1) out float out_depth; // novel-view depth of the superpixel
void main() {
    ivec2 t = clamp(ivec2(floor(v_uv + 0.5)), ivec2(0), ivec2(src_size) - 1);
    float z = v_z;
    ivec4 m = texelFetch(matte, t, 0);
    if (m.x != v_sp) {
        if (m.y != v_sp && m.z != v_sp && m.w != v_sp) discard;
        z *= 1.0 + push;
    }
    gl_FragDepth = 1.0 - near / z;
    out_color = vec4(texture(photo, (v_uv + 0.5) / src_size).rgb, v_code);
    out_depth = v_z;
}
