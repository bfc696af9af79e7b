// Draws the simulated endoscope's image into egui's render pass, over the
// video panel (the callback's viewport): fitted with its aspect, zoomed
// about its centre and turned by the operator's angle. Outside the image the
// panel is left as it is.

@group(0) @binding(0) var image: texture_2d<f32>;
@group(0) @binding(1) var image_sampler: sampler;

struct Params {
    // x, y: the image's size on screen as a fraction of the panel (fit);
    // z: zoom (1 ... 4)
    fit: vec4<f32>,
    // x, y: the panel's size in pixels; z, w: cosine and sine of the turn
    // (clockwise on screen)
    panel: vec4<f32>,
};

@group(0) @binding(2) var<uniform> p: Params;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    // -0.5 ... 0.5 across the panel
    @location(0) q: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VertexOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    var out: VertexOut;
    out.clip = vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 0.0, 1.0);
    out.q = vec2<f32>(x, y) - vec2<f32>(0.5, 0.5);
    return out;
}

@fragment
fn fs_main(v: VertexOut) -> @location(0) vec4<f32> {
    // panel pixels about the centre, turned back by the operator's angle
    let px = v.q * p.panel.xy;
    let c = p.panel.z;
    let s = p.panel.w;
    let back = vec2<f32>(c * px.x + s * px.y, -s * px.x + c * px.y);
    // into the image: fitted size, then zoomed about the centre
    let uv = back / (p.fit.xy * p.panel.xy) / p.fit.z + vec2<f32>(0.5, 0.5);
    if (any(uv < vec2<f32>(0.0)) || any(uv > vec2<f32>(1.0))) {
        discard;
    }
    return textureSample(image, image_sampler, uv);
}
