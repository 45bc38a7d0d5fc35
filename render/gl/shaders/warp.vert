#version 330
// Pass 1: one warped superpixel grid vertex. Pixel centres at integers; framebuffer row y = image row y.
uniform vec2 out_size;   // novel view (width, height), pixels
in vec2 in_pos;          // warped vertex position, novel-view pixels
in float in_z;           // novel-view depth of the vertex's superpixel; <= 0: superpixel dropped
in vec2 in_uv;           // rest position in the source photo, pixels (texture coordinate)
in vec3 in_info;         // (superpixel id, synthesized 0/1, has correspondence 0/1)
out vec2 v_uv;
flat out float v_z;
flat out int v_sp;
flat out float v_code;
void main() {
    v_uv = in_uv;
    v_z = in_z;
    v_sp = int(in_info.x + 0.5);
    // layer code (render.layer_codes) / 255: warp.frag packs it like an RGBA8 channel
    v_code = (float(LAYER_COVERED) + float(LAYER_SYNTHESIZED) * in_info.y
              + float(LAYER_CORRESPONDENCE) * in_info.z) / 255.0;
    if (in_z > 0.0) {
        gl_Position = vec4(2.0 * (in_pos + 0.5) / out_size - 1.0, 0.0, 1.0);
    } else {
        gl_Position = vec4(2.0, 2.0, 2.0, 1.0);  // outside the clip volume: the triangle is dropped
    }
}
