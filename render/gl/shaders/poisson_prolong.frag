#version 330
// Pass 3, prolongation: holes of this level start from the bilinear interpolation of the coarser
// solution at ((x + 0.5) / 2 - 0.5, (y + 0.5) / 2 - 0.5), indices clamped; known pixels keep their value.
uniform sampler2D coarse;   // solution of the coarser level on its holes (its known pixels: not written)
uniform sampler2D coarse_values;  // the coarser level's restricted values (a = known)
uniform sampler2D values;   // this level's restricted values (a = known)
layout(location = 0) out vec4 out_value;
vec3 coarse_at(ivec2 q) {
    vec4 k = texelFetch(coarse_values, q, 0);
    return k.a > 0.0 ? k.rgb : texelFetch(coarse, q, 0).rgb;
}
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 v = texelFetch(values, p, 0);
    if (v.a > 0.0) { out_value = v; return; }
    ivec2 cs = textureSize(coarse, 0) - 1;
    vec2 c = (vec2(p) + 0.5) * 0.5 - 0.5;
    vec2 i0f = floor(c);
    vec2 f = c - i0f;
    ivec2 i0 = ivec2(i0f);
    ivec2 a = clamp(i0, ivec2(0), cs), b = clamp(i0 + 1, ivec2(0), cs);
    vec3 top = coarse_at(ivec2(a.x, a.y)) * (1.0 - f.x) + coarse_at(ivec2(b.x, a.y)) * f.x;
    vec3 bot = coarse_at(ivec2(a.x, b.y)) * (1.0 - f.x) + coarse_at(ivec2(b.x, b.y)) * f.x;
    vec3 r = top * (1.0 - f.y) + bot * f.y;
    out_value = vec4(r, 0.0);
}
