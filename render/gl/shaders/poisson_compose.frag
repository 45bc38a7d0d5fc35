#version 330
// Pass 3, last step: copy the filled hole pixels into the RGBA8 output (runs on hole pixels only).
uniform sampler2D u;
layout(location = 0) out vec4 out_final;
void main() {
    out_final = vec4(texelFetch(u, ivec2(gl_FragCoord.xy), 0).rgb, 1.0);
}
