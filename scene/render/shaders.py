"""GLSL 3.30 core sources of the renderer: lit/skinned/instanced surfaces, shadow depth, lens distortion.

Variants are made by prepending ``#define`` lines (``SKINNED``, ``INSTANCED``)
after the version line; ``program_source`` does that.  Colours are handled in
linear RGB: textures are decoded from sRGB in the shader and the result is
encoded back to sRGB when written.
"""

from __future__ import annotations

#: Maximum joints of one skinned mesh (the avatar uses the 25 Kinect v2 joints).
MAX_BONES = 32

SURFACE_VERTEX = """
uniform mat4 u_model;
uniform mat3 u_normal_matrix;
uniform mat4 u_view_proj;
uniform mat4 u_light_vp;
in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
#ifdef SKINNED
layout(std140) uniform Bones { mat4 u_bones[MAX_BONES]; };
in vec4 in_joints;
in vec4 in_weights;
#endif
#ifdef INSTANCED
in mat4 in_instance;
in vec4 in_icolor;
out vec4 v_icolor;
#endif
out vec3 v_world;
out vec3 v_normal;
out vec2 v_uv;
out vec4 v_light;
void main() {
    vec4 p = vec4(in_position, 1.0);
    vec3 n = in_normal;
#ifdef SKINNED
    // linear blend skinning: M = sum_k w_k B_{j_k}
    mat4 skin = in_weights.x * u_bones[int(in_joints.x)] + in_weights.y * u_bones[int(in_joints.y)]
              + in_weights.z * u_bones[int(in_joints.z)] + in_weights.w * u_bones[int(in_joints.w)];
    p = skin * p;
    n = mat3(skin) * n;
#endif
#ifdef INSTANCED
    p = in_instance * p;
    n = mat3(in_instance) * n;
    v_icolor = in_icolor;
#endif
    vec4 world = u_model * p;
    v_world = world.xyz;
    v_normal = u_normal_matrix * n;
    v_uv = in_uv;
    v_light = u_light_vp * world;
    gl_Position = u_view_proj * world;
}
"""

SURFACE_FRAGMENT = """
uniform vec4 u_base_color;
uniform vec3 u_emissive;
uniform bool u_has_texture;
uniform sampler2D u_texture;
uniform bool u_shadows;
uniform sampler2DShadow u_shadow_map;
uniform float u_shadow_texel;
uniform vec3 u_to_light;      // unit vector toward the light, world
uniform vec3 u_light_color;
uniform vec3 u_ambient;
uniform vec3 u_eye;
uniform float u_shininess;
uniform float u_metalness;
uniform bool u_unlit;
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec4 v_light;
#ifdef INSTANCED
in vec4 v_icolor;
#endif
out vec4 f_color;

float shadow_factor(float ndotl) {
    if (!u_shadows) return 1.0;
    vec3 s = v_light.xyz / v_light.w * 0.5 + 0.5;
    if (s.x < 0.0 || s.x > 1.0 || s.y < 0.0 || s.y > 1.0 || s.z > 1.0) return 1.0;
    float bias = max(0.0025 * (1.0 - ndotl), 0.0006);
    float lit = 0.0;
    // 3x3 percentage-closer filtering on the hardware depth comparison
    for (int i = -1; i <= 1; ++i)
        for (int j = -1; j <= 1; ++j)
            lit += texture(u_shadow_map, vec3(s.xy + vec2(i, j) * u_shadow_texel, s.z - bias));
    return lit / 9.0;
}

void main() {
    vec4 base = u_base_color;
#ifdef INSTANCED
    base = v_icolor;
#endif
    if (u_has_texture) {
        vec4 t = texture(u_texture, v_uv);
        base *= vec4(pow(t.rgb, vec3(2.2)), t.a);
    }
    vec3 color;
    if (u_unlit) {
        color = base.rgb;
    } else {
        vec3 n = normalize(v_normal);
        if (!gl_FrontFacing) n = -n;
        vec3 v = normalize(u_eye - v_world);
        float ndotl = max(dot(n, u_to_light), 0.0);
        vec3 h = normalize(u_to_light + v);
        // Blinn-Phong: diffuse (1 - metalness) c, specular tinted by the base colour for metals
        vec3 spec_color = mix(vec3(0.04), base.rgb, u_metalness);
        float spec = pow(max(dot(n, h), 0.0), u_shininess) * (u_shininess + 8.0) / 25.1327;
        float sh = shadow_factor(ndotl);
        // hemisphere ambient: brighter from above (world Z up) so shapes read without direct light
        vec3 ambient = u_ambient * (0.65 + 0.35 * n.z) * base.rgb;
        color = ambient + sh * ndotl * u_light_color * (base.rgb * (1.0 - u_metalness) + spec_color * spec);
    }
    color += u_emissive;
    f_color = vec4(pow(clamp(color, 0.0, 1.0), vec3(1.0 / 2.2)), base.a);
}
"""

DEPTH_FRAGMENT = """
void main() {}
"""

FULLSCREEN_VERTEX = """
out vec2 v_uv;
void main() {
    // one triangle covering the viewport, no vertex buffer needed
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    v_uv = p;
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

DISTORTION_FRAGMENT = """
// Barrel lens-distortion pre-warp with per-channel chromatic aberration (PanoTools polynomial,
// as OpenHMD applies it for the Rift).  v_uv covers one eye's half of the panel, 0..1.
uniform sampler2D u_eye;
uniform vec2 u_half_size_m;      // physical size of one eye's half of the panel, metres
uniform vec2 u_lens_center_m;    // lens centre inside that half, metres from its lower-left corner
uniform float u_warp_scale_m;    // radius (metres) that the polynomial maps to r = 1
uniform vec4 u_k;                // r_src = r (k0 r^3 + k1 r^2 + k2 r + k3) ... stored as (a, b, c, d)
uniform vec3 u_aberration;       // per-channel radial scale (red, green, blue)
uniform vec2 u_tan_scale;        // eye texture: metres on the panel → texture uv (from the eye FOV)
uniform vec2 u_tan_offset;
in vec2 v_uv;
out vec4 f_color;

void main() {
    vec2 r = (v_uv * u_half_size_m - u_lens_center_m) / u_warp_scale_m;
    float rm = length(r);
    float scale = ((u_k.x * rm + u_k.y) * rm + u_k.z) * rm + u_k.w;
    vec2 src = r * scale * u_warp_scale_m;
    vec2 uv_r = src * u_aberration.r * u_tan_scale + u_tan_offset;
    vec2 uv_g = src * u_aberration.g * u_tan_scale + u_tan_offset;
    vec2 uv_b = src * u_aberration.b * u_tan_scale + u_tan_offset;
    if (any(lessThan(uv_b, vec2(0.0))) || any(greaterThan(uv_b, vec2(1.0)))) {
        f_color = vec4(0.0, 0.0, 0.0, 1.0);
        return;
    }
    f_color = vec4(texture(u_eye, uv_r).r, texture(u_eye, uv_g).g, texture(u_eye, uv_b).b, 1.0);
}
"""


def program_source(body: str, defines: tuple[str, ...] = ()) -> str:
    """Full GLSL source: version line, ``#define`` lines for the variant, then ``body``."""
    lines = ["#version 330 core", f"#define MAX_BONES {MAX_BONES}"] + [f"#define {d}" for d in defines]
    return "\n".join(lines) + "\n" + body
