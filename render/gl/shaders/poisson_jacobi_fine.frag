#version 330
// Pass 3, one Jacobi sweep on the holes of a level. Runs on hole pixels only (depth-tested against the
// level's hole mask); known neighbours are read from `known`, holes from u.
uniform sampler2D u;       // current hole values (RGBA32F)
uniform sampler2D known;   // finest level: the blended image (RGBA8, a = 1 where covered); coarser
                           // levels: the restricted values (RGBA32F, a = 1 where known)
layout(location = 0) out vec4 out_value;

vec3 neighbour(ivec2 q) {
    vec4 k = texelFetch(known, q, 0);
    return k.a > 0.0 ? k.rgb : texelFetch(u, q, 0).rgb;
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 sz = textureSize(u, 0);
    vec3 s = vec3(0.0);
    float n = 0.0;
    if (p.y > 0) { s += neighbour(p + ivec2(0, -1)); n += 1.0; }
    if (p.y < sz.y - 1) { s += neighbour(p + ivec2(0, 1)); n += 1.0; }
    if (p.x > 0) { s += neighbour(p + ivec2(-1, 0)); n += 1.0; }
    if (p.x < sz.x - 1) { s += neighbour(p + ivec2(1, 0)); n += 1.0; }
    out_value = n > 0.0 ? vec4(s / n, 0.0) : texelFetch(u, p, 0);
}
