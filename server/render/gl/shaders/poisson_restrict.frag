#version 330
// Pass 3 (hole filling), restriction: mean of the known 2x2 children (a = known flag). The value goes
// to this level's values texture and both work textures (their known pixels are never rewritten: the
// prolong and Jacobi passes of this level run on its hole pixels only); depth 0 where known, 1 where a
// hole, so those passes (depth 0.5, test "<") are culled to the holes.
uniform sampler2D fine;
layout(location = 0) out vec4 out_value;
layout(location = 1) out vec4 out_work_a;
layout(location = 2) out vec4 out_work_b;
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
    vec4 r = m > 0.0 ? vec4(s / m, 1.0) : vec4(0.0);
    out_value = r;
    out_work_a = r;
    out_work_b = r;
    gl_FragDepth = m > 0.0 ? 0.0 : 1.0;
}
