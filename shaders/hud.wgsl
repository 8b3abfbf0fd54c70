// The HUD: one quad at the top left of the target, coloured from an R8 text mask (1 = glyph pixel, 0 = box),
// premultiplied alpha, drawn over the resolved avatar frame (blend One, OneMinusSrcAlpha).

struct Hud {
    // Top-left corner in target pixels, integer scale, unused.
    origin_scale: vec4<f32>,
    // Target size in pixels, box size in mask texels.
    target_box: vec4<f32>,
};

@group(0) @binding(0) var<uniform> hud: Hud;
@group(0) @binding(1) var mask: texture_2d<f32>;

struct VOut {
    @builtin(position) pos: vec4<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VOut {
    // Two triangles: (0,0) (1,0) (0,1) / (0,1) (1,0) (1,1).
    var corners = array<vec2<f32>, 6>(
        vec2(0.0, 0.0), vec2(1.0, 0.0), vec2(0.0, 1.0),
        vec2(0.0, 1.0), vec2(1.0, 0.0), vec2(1.0, 1.0),
    );
    let c = corners[i];
    let px = hud.origin_scale.xy + c * hud.target_box.zw * hud.origin_scale.z;
    let ndc = vec2(px.x / hud.target_box.x * 2.0 - 1.0, 1.0 - px.y / hud.target_box.y * 2.0);
    var o: VOut;
    o.pos = vec4(ndc, 0.0, 1.0);
    return o;
}

@fragment
fn fs_main(v: VOut) -> @location(0) vec4<f32> {
    let texel = vec2<i32>(floor((v.pos.xy - hud.origin_scale.xy) / hud.origin_scale.z));
    let size = vec2<i32>(textureDimensions(mask));
    let t = clamp(texel, vec2<i32>(0, 0), size - vec2<i32>(1, 1));
    let m = textureLoad(mask, t, 0).r;
    let box = vec4(0.0, 0.0, 0.0, 0.62);
    let text = vec4(0.92, 1.0, 0.92, 1.0);
    return mix(box, text, m);
}
