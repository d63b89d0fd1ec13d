// usdbrdf: the factored BRDF, the single GLSL definition.
//
//   f(wi, wo) = scale * prod_{k < termCount} T[termTexture[k]](pi[termProjection[k]](wi, wo))
//             + sum_{a < addCount} addScale[a] * T[addTexture[a]](pi[addProjection[a]](wi, wo))
//
// except for an additive term on the table projection (the residual table lobe,
// usdbrdf.factor.table; the last one): it turns the sum F so far into
// max(0, (F + addScale[a]) * M(u, v, w) - addScale[a]), M read by usdbrdf_table below.
//
// in the local shading frame (z = normal, x = tangent, y = normal x tangent);
// wi points to the light, wo to the viewer. Shading is f * max(0, wi.z) * light
// (usdbrdf_shade). The projections pi are those of usdbrdf.factor.projections
// (same GLSL names, same formulas); their integer codes are USDBRDF_PROJ_* below and
// usdbrdf.usd.shader.PROJECTION_CODES. Parabolic map (DESIGN.md section 3):
// (s, t) = 0.5 + 0.5 * (d.x, d.y) / (1 + d.z). Textures are sampled with
// GL_LINEAR / CLAMP_TO_EDGE at level 0, which is exactly the CPU reference
// usdbrdf.geometry.bilinear_lookup.
//
// No #version line: the includer prepends one (GLSL 3.30 core or later) and,
// for a render context other than ours, defines USDBRDF_EXTERNAL_BINDINGS and
// provides usdbrdf_texel(slot, st) and usdbrdf_params() itself, before or
// after this file (the Storm glslfx does, through HdGet_* accessors).

#ifndef USDBRDF_FACTORED_BRDF_GLSL
#define USDBRDF_FACTORED_BRDF_GLSL

#define USDBRDF_MAX_TEXTURES 5
#define USDBRDF_MAX_TERMS 6
#define USDBRDF_MAX_ADDITIVE 2
#define USDBRDF_DOME_MAX_LOBES 8

#define USDBRDF_PROJ_WO 0
#define USDBRDF_PROJ_WI 1
#define USDBRDF_PROJ_H 2
#define USDBRDF_PROJ_D 3
#define USDBRDF_PROJ_THETA_HD 4
#define USDBRDF_PROJ_THETA_IO 5
#define USDBRDF_PROJ_THETA_H_PHI_D 6
#define USDBRDF_PROJ_THETA_H_ABS_PHI_D 7
#define USDBRDF_PROJ_RUSINKIEWICZ_TABLE 8
#define USDBRDF_PROJ_RUSINKIEWICZ_TABLE_W 9
#define USDBRDF_PROJ_WO_RADIAL 10
#define USDBRDF_PROJ_WI_RADIAL 11

#define USDBRDF_HALF_PI 1.57079632679489662
#define USDBRDF_PI 3.14159265358979324

struct UsdBrdfParams {
    vec3 scale;
    int termCount;
    int termTexture[USDBRDF_MAX_TERMS];
    int termProjection[USDBRDF_MAX_TERMS];
    int addCount;
    int addTexture[USDBRDF_MAX_ADDITIVE];
    int addProjection[USDBRDF_MAX_ADDITIVE];
    vec3 addScale[USDBRDF_MAX_ADDITIVE];
};

// Provided by the bindings of the render context (below for ours).
vec3 usdbrdf_texel(int slot, vec2 st);
UsdBrdfParams usdbrdf_params();

// --- conventions (usdbrdf.geometry) ------------------------------------------------

// Parabolic-map texture coordinates of a direction; below-horizon z clamps to 0.
vec2 usdbrdf_parabolic_st(vec3 d)
{
    return 0.5 + 0.5 * d.xy / (1.0 + max(d.z, 0.0));
}

// Rusinkiewicz difference vector: wi in the frame whose pole is h,
// d = R_y(-theta_h) R_z(-phi_h) wi.
vec3 usdbrdf_difference(vec3 wi, vec3 h)
{
    float sin_h = length(h.xy);
    float c = 1.0;
    float s = 0.0;
    if (sin_h > 0.0) {
        c = h.x / sin_h;
        s = h.y / sin_h;
    }
    vec3 r = vec3(c * wi.x + s * wi.y, -s * wi.x + c * wi.y, wi.z);
    return vec3(h.z * r.x - sin_h * r.z, r.y, sin_h * r.x + h.z * r.z);
}

// (theta_h, theta_d) of unit wi, wo from s = wi + wo and wi - wo (usdbrdf.geometry.half_difference_thetas):
// atan2 is scale-free, so h need not be normalised for theta_h, and |wi - wo| / |wi + wo| = tan theta_d.
// atan forms: acos loses precision near 0 in float32, where sqrt(theta_h) is steepest. Every projection
// of theta_h calls this one function, so a shader with several such lookups computes it once.
vec2 usdbrdf_half_difference_thetas(vec3 wi, vec3 wo)
{
    vec3 s = wi + wo;
    return vec2(atan(length(s.xy), s.z), atan(length(wi - wo), length(s)));
}

// --- projections (usdbrdf.factor.projections) --------------------------------------

vec2 usdbrdf_st_wo(vec3 wi, vec3 wo) { return usdbrdf_parabolic_st(wo); }

vec2 usdbrdf_st_wi(vec3 wi, vec3 wo) { return usdbrdf_parabolic_st(wi); }

// A direction turned about the normal to azimuth 0: (sin theta, 0, cos theta). A factor looked up
// there depends on theta alone, so an isotropic asset renders the same whatever tangent a renderer picks.
vec3 usdbrdf_radial(vec3 w) { return vec3(length(w.xy), 0.0, w.z); }

vec2 usdbrdf_st_wo_radial(vec3 wi, vec3 wo) { return usdbrdf_parabolic_st(usdbrdf_radial(wo)); }

vec2 usdbrdf_st_wi_radial(vec3 wi, vec3 wo) { return usdbrdf_parabolic_st(usdbrdf_radial(wi)); }

vec2 usdbrdf_st_h(vec3 wi, vec3 wo) { return usdbrdf_parabolic_st(normalize(wi + wo)); }

vec2 usdbrdf_st_d(vec3 wi, vec3 wo)
{
    return usdbrdf_parabolic_st(usdbrdf_difference(wi, normalize(wi + wo)));
}

// (sqrt(theta_h / (pi/2)), theta_d / (pi/2)): MERL's square-root spacing of theta_h.
vec2 usdbrdf_st_theta_hd(vec3 wi, vec3 wo)
{
    vec2 t = usdbrdf_half_difference_thetas(wi, wo);
    return vec2(sqrt(clamp(t.x / USDBRDF_HALF_PI, 0.0, 1.0)), clamp(t.y / USDBRDF_HALF_PI, 0.0, 1.0));
}

// (min, max) of (theta_i, theta_o) / (pi/2): a diffuse body, symmetric in wi and wo.
vec2 usdbrdf_st_theta_io(vec3 wi, vec3 wo)
{
    float ti = atan(length(wi.xy), wi.z);
    float to = atan(length(wo.xy), wo.z);
    return clamp(vec2(min(ti, to), max(ti, to)) / USDBRDF_HALF_PI, 0.0, 1.0);
}

// (sqrt(theta_h / (pi/2)), min(|phi_d|, pi - |phi_d|) / (pi/2)).
vec2 usdbrdf_st_theta_h_phi_d(vec3 wi, vec3 wo)
{
    float theta_h = usdbrdf_half_difference_thetas(wi, wo).x;
    vec3 d = usdbrdf_difference(wi, normalize(wi + wo));
    float a = abs(atan(d.y, d.x));
    a = min(a, USDBRDF_PI - a);
    return vec2(sqrt(clamp(theta_h / USDBRDF_HALF_PI, 0.0, 1.0)), clamp(a / USDBRDF_HALF_PI, 0.0, 1.0));
}

// (sqrt(theta_h / (pi/2)), |phi_d| / pi): phi_d without assuming reciprocity.
vec2 usdbrdf_st_theta_h_abs_phi_d(vec3 wi, vec3 wo)
{
    float theta_h = usdbrdf_half_difference_thetas(wi, wo).x;
    vec3 d = usdbrdf_difference(wi, normalize(wi + wo));
    return vec2(sqrt(clamp(theta_h / USDBRDF_HALF_PI, 0.0, 1.0)), clamp(abs(atan(d.y, d.x)) / USDBRDF_PI, 0.0, 1.0));
}

// (sqrt(theta_h / (pi/2)), theta_d / (pi/2), |phi_d| / pi): the residual table's cell coordinates.
vec3 usdbrdf_table_uvw(vec3 wi, vec3 wo)
{
    vec2 t = usdbrdf_half_difference_thetas(wi, wo);
    vec3 d = usdbrdf_difference(wi, normalize(wi + wo));
    return vec3(sqrt(clamp(t.x / USDBRDF_HALF_PI, 0.0, 1.0)), clamp(t.y / USDBRDF_HALF_PI, 0.0, 1.0),
                clamp(abs(atan(d.y, d.x)) / USDBRDF_PI, 0.0, 1.0));
}

vec2 usdbrdf_project(int code, vec3 wi, vec3 wo)
{
    if (code == USDBRDF_PROJ_WO) return usdbrdf_st_wo(wi, wo);
    if (code == USDBRDF_PROJ_WI) return usdbrdf_st_wi(wi, wo);
    if (code == USDBRDF_PROJ_WO_RADIAL) return usdbrdf_st_wo_radial(wi, wo);
    if (code == USDBRDF_PROJ_WI_RADIAL) return usdbrdf_st_wi_radial(wi, wo);
    if (code == USDBRDF_PROJ_H) return usdbrdf_st_h(wi, wo);
    if (code == USDBRDF_PROJ_D) return usdbrdf_st_d(wi, wo);
    if (code == USDBRDF_PROJ_THETA_IO) return usdbrdf_st_theta_io(wi, wo);
    if (code == USDBRDF_PROJ_THETA_H_PHI_D) return usdbrdf_st_theta_h_phi_d(wi, wo);
    if (code == USDBRDF_PROJ_THETA_H_ABS_PHI_D) return usdbrdf_st_theta_h_abs_phi_d(wi, wo);
    return usdbrdf_st_theta_hd(wi, wo);
}

// --- the residual table lobe (usdbrdf.factor.table) ------------------------------------

// (NU, NV, NW, COLUMNS) of a table projection (usdbrdf.factor.table.TABLES): NU x NV x NW cells,
// slice k along w in the tile at column k mod COLUMNS, row k div COLUMNS of a square atlas of
// NU * COLUMNS texels per side.
vec4 usdbrdf_table_shape(int code)
{
    if (code == USDBRDF_PROJ_RUSINKIEWICZ_TABLE_W) return vec4(32.0, 16.0, 32.0, 4.0);
    return vec4(56.0, 14.0, 16.0, 2.0);
}

bool usdbrdf_is_table(int code)
{
    return code == USDBRDF_PROJ_RUSINKIEWICZ_TABLE || code == USDBRDF_PROJ_RUSINKIEWICZ_TABLE_W;
}

// Atlas (s, t) of cell coordinate (x, y) (texel units inside a tile) in tile k.
vec2 usdbrdf_table_st(vec4 shape, float x, float y, float k)
{
    float row = floor(k / shape.w);
    float col = k - row * shape.w;
    return vec2(col * shape.x + x + 0.5, row * shape.y + y + 0.5) / (shape.x * shape.w);
}

// Trilinear, clamped at the border cells' centres: two fetches inside two tiles (clamped to the
// tiles' texel centres, so no fetch reads a neighbouring tile), mixed along w.
vec3 usdbrdf_table(int slot, int code, vec3 wi, vec3 wo)
{
    vec4 shape = usdbrdf_table_shape(code);
    vec3 c = usdbrdf_table_uvw(wi, wo);
    float x = clamp(c.x * shape.x - 0.5, 0.0, shape.x - 1.0);
    float y = clamp(c.y * shape.y - 0.5, 0.0, shape.y - 1.0);
    float z = clamp(c.z * shape.z - 0.5, 0.0, shape.z - 1.0);
    float z0 = floor(z);
    float z1 = min(z0 + 1.0, shape.z - 1.0);
    return mix(usdbrdf_texel(slot, usdbrdf_table_st(shape, x, y, z0)),
               usdbrdf_texel(slot, usdbrdf_table_st(shape, x, y, z1)), z - z0);
}

// One term's lookup: a texel at the projection's (s, t), or the table's trilinear read.
vec3 usdbrdf_lookup(int slot, int code, vec3 wi, vec3 wo)
{
    if (usdbrdf_is_table(code)) return usdbrdf_table(slot, code, wi, wo);
    return usdbrdf_texel(slot, usdbrdf_project(code, wi, wo));
}

// --- bindings of our own render context (the moderngl verifier) --------------------

#ifndef USDBRDF_EXTERNAL_BINDINGS

uniform sampler2D usdbrdf_tex0;
uniform sampler2D usdbrdf_tex1;
uniform sampler2D usdbrdf_tex2;
uniform sampler2D usdbrdf_tex3;
uniform sampler2D usdbrdf_tex4;

uniform vec3 usdbrdf_scale;
uniform int usdbrdf_term_count;
uniform int usdbrdf_term_texture[USDBRDF_MAX_TERMS];
uniform int usdbrdf_term_projection[USDBRDF_MAX_TERMS];
uniform int usdbrdf_add_count;
uniform int usdbrdf_add_texture[USDBRDF_MAX_ADDITIVE];
uniform int usdbrdf_add_projection[USDBRDF_MAX_ADDITIVE];
uniform vec3 usdbrdf_add_scale[USDBRDF_MAX_ADDITIVE];

// Level 0 explicitly: the coordinates are functions of direction, not of the
// surface, so screen-space derivatives would pick meaningless mip levels.
vec3 usdbrdf_texel(int slot, vec2 st)
{
    if (slot == 0) return textureLod(usdbrdf_tex0, st, 0.0).rgb;
    if (slot == 1) return textureLod(usdbrdf_tex1, st, 0.0).rgb;
    if (slot == 2) return textureLod(usdbrdf_tex2, st, 0.0).rgb;
    if (slot == 3) return textureLod(usdbrdf_tex3, st, 0.0).rgb;
    return textureLod(usdbrdf_tex4, st, 0.0).rgb;
}

UsdBrdfParams usdbrdf_params()
{
    UsdBrdfParams p;
    p.scale = usdbrdf_scale;
    p.termCount = usdbrdf_term_count;
    for (int k = 0; k < USDBRDF_MAX_TERMS; ++k) {
        p.termTexture[k] = usdbrdf_term_texture[k];
        p.termProjection[k] = usdbrdf_term_projection[k];
    }
    p.addCount = usdbrdf_add_count;
    for (int a = 0; a < USDBRDF_MAX_ADDITIVE; ++a) {
        p.addTexture[a] = usdbrdf_add_texture[a];
        p.addProjection[a] = usdbrdf_add_projection[a];
        p.addScale[a] = usdbrdf_add_scale[a];
    }
    return p;
}

#ifdef USDBRDF_DOME
uniform sampler2D usdbrdf_dome_tex;

// Rows of the asset's dome table, and row `row` at s = theta_o / (pi/2) (linear between bin centres, clamped).
int usdbrdf_dome_rows()
{
    return textureSize(usdbrdf_dome_tex, 0).y;
}

vec3 usdbrdf_dome_table(int row, float s)
{
    return textureLod(usdbrdf_dome_tex, vec2(s, (float(row) + 0.5) / float(usdbrdf_dome_rows())), 0.0).rgb;
}
#endif

#endif // USDBRDF_EXTERNAL_BINDINGS

// --- the factored evaluation ---------------------------------------------------------

// f(wi, wo) in 1/sr, without the cosine, in two parts, so that a lighting loop looks up the factors of
// wo alone once per pixel rather than once per light:
//   view = usdbrdf_factored_view(wo)             before the loop (the scale times the factors of wo alone)
//   f    = usdbrdf_factored_light(view, wi, wo)  per light (the other factors and the additive terms)
// The generic evaluation below hoists nothing (view = scale); a shader specialised to one layout
// defines USDBRDF_SPECIALISED and both functions itself (usdbrdf.usd.shader.specialised_source:
// straight-line lookups with constant slots and projections, no loops or dynamic indexing).
vec3 usdbrdf_factored_view(vec3 wo);
vec3 usdbrdf_factored_light(vec3 view, vec3 wi, vec3 wo);

// The node's terms through its parameters, the product starting at `product`.
vec3 usdbrdf_factored_params(UsdBrdfParams p, vec3 product, vec3 wi, vec3 wo)
{
    for (int k = 0; k < USDBRDF_MAX_TERMS; ++k) {
        if (k >= p.termCount) break;
        product *= usdbrdf_lookup(p.termTexture[k], p.termProjection[k], wi, wo);
    }
    vec3 sum = product;
    for (int a = 0; a < USDBRDF_MAX_ADDITIVE; ++a) {
        if (a >= p.addCount) break;
        vec3 v = usdbrdf_lookup(p.addTexture[a], p.addProjection[a], wi, wo);
        if (usdbrdf_is_table(p.addProjection[a])) {
            sum = (sum + p.addScale[a]) * v - p.addScale[a];
        } else {
            sum += p.addScale[a] * v;
        }
    }
    return max(sum, vec3(0.0));
}

#ifndef USDBRDF_SPECIALISED
vec3 usdbrdf_factored_view(vec3 wo)
{
    return usdbrdf_params().scale;
}

vec3 usdbrdf_factored_light(vec3 view, vec3 wi, vec3 wo)
{
    return usdbrdf_factored_params(usdbrdf_params(), view, wi, wo);
}
#endif

vec3 usdbrdf_factored(vec3 wi, vec3 wo)
{
    return usdbrdf_factored_light(usdbrdf_factored_view(wo), wi, wo);
}

// Reflected radiance of one light of radiance-scale `light` from direction wi.
vec3 usdbrdf_shade(vec3 wi, vec3 wo, vec3 light)
{
    return usdbrdf_factored(wi, wo) * max(0.0, wi.z) * light;
}

// --- image-based light: a DomeLight (usdbrdf.dome) ---------------------------------

// Lat-long texture coordinates of a direction in the dome's frame (+Y the pole, v = 0 the image's
// top row): Storm's ProjectToLatLong, usdbrdf.dome.latlong_uv.
vec2 usdbrdf_latlong(vec3 d)
{
    return vec2((atan(d.z, d.x) + 0.5 * USDBRDF_PI) / (2.0 * USDBRDF_PI), acos(clamp(d.y, -1.0, 1.0)) / USDBRDF_PI);
}


#ifdef USDBRDF_DOME
// Provided by the bindings: the asset's dome table (rows T_d, then per lobe T_k and (r_k, beta_k, 0)) and its
// row count; and, from the lighting, the dome's irradiance / pi and its GGX-prefiltered radiance at roughness r
// (the mip level prefiltered at roughness r, Storm's chain: mip m holds roughness m / (levels - 1)), both at
// lat-long coordinates.
int usdbrdf_dome_rows();
vec3 usdbrdf_dome_table(int row, float s);
vec3 usdbrdf_dome_irradiance(vec2 latlong);
vec3 usdbrdf_dome_prefilter(vec2 latlong, float roughness);

// Reflected radiance of a dome (usdbrdf.dome): max(0, T_d(theta_o) Irr(n) + sum_k T_k(theta_o) Pref(c_k, r_k)),
// c_k = normalize(mix(n, R, beta_k)), R the mirror direction of e; the lobes' weights are signed. n and e
// (towards the viewer) are unit vectors in the render's space; to_dome takes that space into the dome's frame;
// diffuse and specular scale the two parts (the light's colour, as Storm's UsdPreviewSurface uses them).
vec3 usdbrdf_dome_light(vec3 n, vec3 e, mat3 to_dome, vec3 diffuse, vec3 specular)
{
    float cos_o = dot(n, e);
    if (cos_o <= 0.0) return vec3(0.0);
    float s = acos(min(cos_o, 1.0)) / USDBRDF_HALF_PI;
    int lobes = min((usdbrdf_dome_rows() - 1) / 2, USDBRDF_DOME_MAX_LOBES);
    vec3 mirror = 2.0 * cos_o * n - e;
    vec3 irradiance = usdbrdf_dome_irradiance(usdbrdf_latlong(normalize(to_dome * n)));
    vec3 c = usdbrdf_dome_table(0, s) * irradiance * diffuse;
    for (int k = 0; k < lobes; ++k) {
        vec3 t = usdbrdf_dome_table(1 + 2 * k, s);
        vec3 rb = usdbrdf_dome_table(2 + 2 * k, s);
        vec3 centre = normalize(mix(n, mirror, rb.y));
        c += t * usdbrdf_dome_prefilter(usdbrdf_latlong(normalize(to_dome * centre)), rb.x) * specular;
    }
    return max(c, vec3(0.0));
}
#endif

#endif // USDBRDF_FACTORED_BRDF_GLSL
