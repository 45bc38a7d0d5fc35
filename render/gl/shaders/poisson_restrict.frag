#version 330
// Pass 3 (hole filling), restriction: mean of the known 2x2 children (a = known flag). Depth 0 where
// known, 1 where a hole: this level's prolong and Jacobi passes (depth 0.5, test "<") run on its holes
// only, and read known pixels from this values texture.
uniform sampler2D fine;
layout(location = 0) out vec4 out_value;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 fs = textureSize(fine, 0);
    vec3 s = vec3(0.0);
    float m = 0.0;
    for (int dy = 0; dy < 2; ++dy) {
        for (int dx = 0; dx < 2; ++dx) {
            ivec2 q = 2 * p + ivec2(dx, dy);
            if (q.x < fs.x && q.y < fs.y) {
                vec4 v = texelFetch(fine, q, 0);
                s += v.rgb * v.a;
                m += v.a;
            }
        }
    }
    out_value = m > 0.0 ? vec4(s / m, 1.0) : vec4(0.0);
    gl_FragDepth = m > 0.0 ? 0.0 : 1.0;
}
