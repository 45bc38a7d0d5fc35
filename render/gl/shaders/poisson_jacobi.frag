#version 330
// Pass 3, one Jacobi sweep of the Laplace equation on the holes (a = 0); known pixels (a > 0) fixed.
uniform sampler2D u;
layout(location = 0) out vec4 out_value;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 sz = textureSize(u, 0);
    vec4 v = texelFetch(u, p, 0);
    vec3 s = vec3(0.0);
    float n = 0.0;
    if (v.a <= 0.0) {
        if (p.y > 0) { s += texelFetch(u, p + ivec2(0, -1), 0).rgb; n += 1.0; }
        if (p.y < sz.y - 1) { s += texelFetch(u, p + ivec2(0, 1), 0).rgb; n += 1.0; }
        if (p.x > 0) { s += texelFetch(u, p + ivec2(-1, 0), 0).rgb; n += 1.0; }
        if (p.x < sz.x - 1) { s += texelFetch(u, p + ivec2(1, 0), 0).rgb; n += 1.0; }
    }
    vec4 r = (v.a <= 0.0 && n > 0.0) ? vec4(s / n, 0.0) : v;
    out_value = r;
}
