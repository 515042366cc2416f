"""GLSL 3.30 core sources of the renderer: lit/skinned/instanced surfaces, shadow depth, lens distortion.

Variants are made by prepending ``#define`` lines (``SKINNED``, ``INSTANCED``)
after the version line; ``program_source`` does that.  Colours are handled in
linear RGB: textures are decoded from sRGB in the shader and the result is
encoded back to sRGB when written.
"""

from __future__ import annotations

#: Maximum joints of one skinned mesh (the avatar uses the 25 Kinect v2 joints).
MAX_BONES = 32

#: Uniform blocks shared by the surface vertex and fragment shaders (std140; ``scene.render.blocks`` packs them).
#: ``Frame`` is written once per pass (camera, light, shadow switches), ``Object`` once per node when it moves
#: (model and normal matrices, material), ``Bones`` once per skin change.
SURFACE_BLOCKS = """
layout(std140) uniform Frame {
    mat4 u_view_proj;
    mat4 u_light_vp;
    vec4 u_to_light;      // xyz: unit vector toward the light, world
    vec4 u_light_color;   // rgb
    vec4 u_ambient;       // rgb
    vec4 u_eye;           // xyz: camera position, world
    vec4 u_shadow;        // x: shadows on (1) / off (0), y: one shadow-map texel in uv
};
layout(std140) uniform Object {
    mat4 u_model;
    mat4 u_normal_matrix; // upper-left 3x3 used
    vec4 u_base_color;
    vec4 u_emissive;      // rgb
    vec4 u_material;      // x: shininess, y: metalness, z: unlit (1/0), w: has texture (1/0)
};
"""

SURFACE_VERTEX = SURFACE_BLOCKS + """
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
    v_normal = mat3(u_normal_matrix) * n;
    v_uv = in_uv;
    v_light = u_light_vp * world;
    gl_Position = u_view_proj * world;
}
"""

SURFACE_FRAGMENT = SURFACE_BLOCKS + """
uniform sampler2D u_texture;
uniform sampler2DShadow u_shadow_map;
in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
in vec4 v_light;
#ifdef INSTANCED
in vec4 v_icolor;
#endif
out vec4 f_color;

float shadow_factor(float ndotl) {
    if (u_shadow.x < 0.5) return 1.0;
    vec3 s = v_light.xyz / v_light.w * 0.5 + 0.5;
    if (s.x < 0.0 || s.x > 1.0 || s.y < 0.0 || s.y > 1.0 || s.z > 1.0) return 1.0;
    float bias = max(0.0025 * (1.0 - ndotl), 0.0006);
    // 2x2 taps half a texel apart on the hardware-filtered depth comparison: each tap is already a
    // bilinear 2x2 percentage-closer filter, so four taps give a smooth 3x3-texel penumbra
    float lit = 0.0;
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j)
            lit += texture(u_shadow_map, vec3(s.xy + (vec2(i, j) - 0.5) * u_shadow.y, s.z - bias));
    return lit / 4.0;
}

void main() {
    vec4 base = u_base_color;
#ifdef INSTANCED
    base = v_icolor;
#endif
    if (u_material.w > 0.5) {
        vec4 t = texture(u_texture, v_uv);
        base *= vec4(pow(t.rgb, vec3(2.2)), t.a);
    }
    vec3 color;
    if (u_material.z > 0.5) {
        color = base.rgb;
    } else {
        vec3 n = normalize(v_normal);
        if (!gl_FrontFacing) n = -n;
        vec3 v = normalize(u_eye.xyz - v_world);
        vec3 to_light = u_to_light.xyz;
        float ndotl = max(dot(n, to_light), 0.0);
        vec3 h = normalize(to_light + v);
        // Blinn-Phong: diffuse (1 - metalness) c, specular tinted by the base colour for metals
        float shininess = u_material.x, metalness = u_material.y;
        vec3 spec_color = mix(vec3(0.04), base.rgb, metalness);
        float spec = pow(max(dot(n, h), 0.0), shininess) * (shininess + 8.0) / 25.1327;
        float sh = shadow_factor(ndotl);
        // hemisphere ambient: brighter from above (world Z up) so shapes read without direct light
        vec3 ambient = u_ambient.rgb * (0.65 + 0.35 * n.z) * base.rgb;
        color = ambient + sh * ndotl * u_light_color.rgb * (base.rgb * (1.0 - metalness) + spec_color * spec);
    }
    color += u_emissive.rgb;
    f_color = vec4(pow(clamp(color, 0.0, 1.0), vec3(1.0 / 2.2)), base.a);
}
"""

DEPTH_FRAGMENT = """
void main() {}
"""

DISTORTION_VERTEX = """
// One vertex of the lens pre-warp grid (scene.stereo.HeadsetOptics.distortion_mesh): half-panel NDC
// position and where the red, green and blue channels sample the eye image.
in vec2 in_ndc;
in vec2 in_uv_r;
in vec2 in_uv_g;
in vec2 in_uv_b;
out vec2 v_uv_r;
out vec2 v_uv_g;
out vec2 v_uv_b;
void main() {
    v_uv_r = in_uv_r;
    v_uv_g = in_uv_g;
    v_uv_b = in_uv_b;
    gl_Position = vec4(in_ndc, 0.0, 1.0);
}
"""

DISTORTION_FRAGMENT = """
uniform sampler2D u_eye;
in vec2 v_uv_r;
in vec2 v_uv_g;
in vec2 v_uv_b;
out vec4 f_color;
float inside(vec2 uv) {
    return float(all(greaterThanEqual(uv, vec2(0.0))) && all(lessThanEqual(uv, vec2(1.0))));
}
void main() {
    // per-channel sampling = chromatic-aberration correction; outside the eye image stays black
    f_color = vec4(texture(u_eye, v_uv_r).r * inside(v_uv_r), texture(u_eye, v_uv_g).g * inside(v_uv_g),
                   texture(u_eye, v_uv_b).b * inside(v_uv_b), 1.0);
}
"""


def program_source(body: str, defines: tuple[str, ...] = ()) -> str:
    """Full GLSL source: version line, ``#define`` lines for the variant, then ``body``."""
    lines = ["#version 330 core", f"#define MAX_BONES {MAX_BONES}"] + [f"#define {d}" for d in defines]
    return "\n".join(lines) + "\n" + body
