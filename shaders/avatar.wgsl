// AdaMesh avatar shader: head rotation around the neck pivot, per-part materials (the draw's instance index is
// the material id), three-light studio setup with hemispheric ambient, ACES tone mapping.

struct Globals {
    view_proj: mat4x4<f32>,
    eye_pos: vec4<f32>,
    pivot: vec4<f32>,
    // xyz: unit rotation axis, w: angle (radians) of the full head rotation.
    head_rot: vec4<f32>,
    // x: 1 when the target is not sRGB (encode in the shader), y: exposure.
    options: vec4<f32>,
    // x: model-space z of the front of the lips (mm), y: depth over which the mouth interior darkens (mm).
    mouth: vec4<f32>,
    // Eye centre (|x|, y, z) in rest space, w = 1 to paint eyebrows.
    brow: vec4<f32>,
};

@group(0) @binding(0) var<uniform> g: Globals;

struct VIn {
    @location(0) pos: vec3<f32>,
    @location(1) nrm: vec3<f32>,
    @location(2) eye_dir: vec3<f32>,
    // x: lip weight, y: share of the head rotation.
    @location(3) w: vec2<f32>,
    @location(4) rest: vec3<f32>,
};

struct VOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) nrm: vec3<f32>,
    @location(2) eye_dir: vec3<f32>,
    @location(3) lip: f32,
    @location(4) @interpolate(flat) mat: u32,
    // Model-space (unrotated) depth, for the mouth interior's occlusion.
    @location(5) model_z: f32,
    @location(6) rest: vec3<f32>,
};

const SKIN: u32 = 0u;
const MOUTH: u32 = 1u;
const EYE_CAVITY: u32 = 2u;
const EYE: u32 = 3u;
const LASHES: u32 = 4u;
const TEETH: u32 = 5u;
const TONGUE: u32 = 6u;

fn rotate(v: vec3<f32>, axis: vec3<f32>, angle: f32) -> vec3<f32> {
    let c = cos(angle);
    let s = sin(angle);
    return v * c + cross(axis, v) * s + axis * dot(axis, v) * (1.0 - c);
}

@vertex
fn vs_main(v: VIn, @builtin(instance_index) material: u32) -> VOut {
    let a = g.head_rot.w * v.w.y;
    let p = rotate(v.pos - g.pivot.xyz, g.head_rot.xyz, a) + g.pivot.xyz;
    var o: VOut;
    o.clip = g.view_proj * vec4<f32>(p, 1.0);
    o.world = p;
    o.nrm = rotate(v.nrm, g.head_rot.xyz, a);
    o.eye_dir = v.eye_dir;
    o.lip = v.w.x;
    o.mat = material;
    o.model_z = v.pos.z;
    o.rest = v.rest;
    return o;
}

struct Surface {
    albedo: vec3<f32>,
    spec: f32,
    power: f32,
    wrap: f32,
    // Light reaching the surface (cavities are mostly shadowed).
    light: f32,
};

fn iris_surface(dir: vec3<f32>) -> Surface {
    // The eyes look down +z at rest; angle from that axis on the eyeball.
    let c = normalize(dir).z;
    let sclera = vec3<f32>(0.78, 0.74, 0.70);
    let iris_in = vec3<f32>(0.16, 0.10, 0.05);
    let iris_out = vec3<f32>(0.05, 0.035, 0.02);
    let r = sqrt(max(0.0, 1.0 - c * c)); // sin(angle), 0 at the pupil centre
    let iris_r = 0.40;
    let pupil_r = 0.15;
    var col = sclera;
    let t = clamp((r - pupil_r) / (iris_r - pupil_r), 0.0, 1.0);
    let iris = mix(iris_in, iris_out, t * t);
    col = mix(iris, col, smoothstep(iris_r - 0.02, iris_r + 0.02, r));
    col = mix(vec3<f32>(0.005), col, smoothstep(pupil_r - 0.02, pupil_r + 0.02, r));
    if c < 0.0 {
        col = sclera * 0.6;
    }
    return Surface(col, 0.9, 160.0, 0.0, 1.0);
}

// Painted eyebrows in rest space (mm): an arch above each eye that follows the skin's blendshapes.
fn brow_mask(rest: vec3<f32>) -> f32 {
    if g.brow.w < 0.5 || rest.z < g.brow.z - 8.0 {
        return 0.0;
    }
    // Along the brow: u from the inner end (-17 mm) to the outer end (+24 mm), relative to the eye centre.
    let u = abs(rest.x) - g.brow.x;
    let t = clamp((u + 17.0) / 41.0, 0.0, 1.0);
    let centre = g.brow.y + 15.0 + 6.0 * sin(3.14159 * pow(t, 0.8)) - 2.5 * t;
    let half = mix(4.4, 1.8, t);
    let across = 1.0 - smoothstep(half * 0.55, half, abs(rest.y - centre));
    let along = smoothstep(-18.0, -14.0, u) * (1.0 - smoothstep(21.0, 25.0, u));
    return across * along * mix(0.95, 0.7, t);
}

fn surface_of(v: VOut, front: bool) -> Surface {
    switch v.mat {
        case SKIN: {
            if !front {
                // The inside of the head, seen through the open mouth.
                return Surface(vec3<f32>(0.10, 0.02, 0.02), 0.0, 1.0, 0.0, 1.0);
            }
            let skin = vec3<f32>(0.53, 0.25, 0.155);
            let lips = vec3<f32>(0.36, 0.06, 0.06);
            let k = smoothstep(0.1, 0.6, v.lip);
            let brow = brow_mask(v.rest);
            let albedo = mix(mix(skin, lips, k), vec3<f32>(0.045, 0.028, 0.02), brow);
            return Surface(albedo, mix(0.06, 0.16, k) * (1.0 - brow), mix(24.0, 48.0, k), 0.35 * (1.0 - brow), 1.0);
        }
        case MOUTH: {
            return Surface(vec3<f32>(0.30, 0.05, 0.05), 0.05, 20.0, 0.3, 0.8);
        }
        case EYE_CAVITY: {
            return Surface(vec3<f32>(0.08, 0.03, 0.03), 0.0, 1.0, 0.0, 0.4);
        }
        case EYE: {
            return iris_surface(v.eye_dir);
        }
        case LASHES: {
            return Surface(vec3<f32>(0.025, 0.016, 0.012), 0.02, 8.0, 0.0, 1.0);
        }
        case TEETH: {
            return Surface(vec3<f32>(0.74, 0.70, 0.60), 0.25, 40.0, 0.2, 1.0);
        }
        case TONGUE: {
            return Surface(vec3<f32>(0.42, 0.10, 0.10), 0.12, 30.0, 0.3, 1.0);
        }
        default: {
            return Surface(vec3<f32>(1.0, 0.0, 1.0), 0.0, 1.0, 0.0, 1.0);
        }
    }
}

fn light(n: vec3<f32>, v: vec3<f32>, l: vec3<f32>, col: vec3<f32>, s: Surface) -> vec3<f32> {
    let ndl = dot(n, l);
    let diff = max(0.0, (ndl + s.wrap) / (1.0 + s.wrap));
    // A little red where the wrap reaches past the terminator (cheap subsurface look).
    let sss = s.wrap * max(0.0, diff - max(ndl, 0.0)) * vec3<f32>(0.6, 0.15, 0.1);
    let h = normalize(l + v);
    let spec = s.spec * pow(max(dot(n, h), 0.0), s.power) * step(0.0, ndl);
    return col * (s.albedo * diff + sss + spec);
}

fn aces(x: vec3<f32>) -> vec3<f32> {
    let a = 2.51;
    let b = 0.03;
    let c = 2.43;
    let d = 0.59;
    let e = 0.14;
    return clamp((x * (a * x + b)) / (x * (c * x + d) + e), vec3<f32>(0.0), vec3<f32>(1.0));
}

fn to_srgb(c: vec3<f32>) -> vec3<f32> {
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

@fragment
fn fs_main(v: VOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    var n = normalize(v.nrm);
    if !front {
        n = -n;
    }
    let s = surface_of(v, front);
    let view = normalize(g.eye_pos.xyz - v.world);
    let key = normalize(vec3<f32>(-0.6, 0.5, 0.62));
    let fill = normalize(vec3<f32>(0.75, 0.05, 0.55));
    let rim = normalize(vec3<f32>(0.35, 0.45, -0.85));
    var c = light(n, view, key, vec3<f32>(2.1, 1.95, 1.75), s);
    c += light(n, view, fill, vec3<f32>(0.35, 0.40, 0.52), s);
    c += light(n, view, rim, vec3<f32>(1.1, 1.1, 1.2), s) * 0.8;
    let hemi = mix(vec3<f32>(0.05, 0.04, 0.035), vec3<f32>(0.17, 0.18, 0.22), 0.5 + 0.5 * n.y);
    c += hemi * s.albedo;
    var occl = 1.0;
    if v.mat == MOUTH || v.mat == TEETH || v.mat == TONGUE || (v.mat == SKIN && !front) {
        let t = clamp((g.mouth.x - v.model_z) / g.mouth.y, 0.0, 1.0);
        occl = mix(1.0, 0.08, sqrt(t));
    }
    c *= s.light * occl * g.options.y;
    var out = aces(c);
    if g.options.x > 0.5 {
        out = to_srgb(out);
    }
    return vec4<f32>(out, 1.0);
}
