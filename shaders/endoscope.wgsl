// The simulated endoscope: what the tip camera sees inside the vessel
// phantom. One full-screen triangle; every pixel marches its ray through the
// lumen (sphere tracing on the phantom's clearance, the same function as
// dissector_core::phantom::Phantom::free_mm) and shades the wall it meets
// with the light at the tip, which falls off with distance.
//
// Image convention (the console's): the camera looks along the tip's z;
// image up is the tip's x (the handle mark), image right the tip's y.

struct Vessel {
    // xyz: axis start (base frame, mm); w: radius (mm)
    a: vec4<f32>,
    // xyz: axis end
    b: vec4<f32>,
};

struct Uniforms {
    cam_origin: vec4<f32>,
    // the camera's axes in the base frame
    cam_x: vec4<f32>,
    cam_y: vec4<f32>,
    cam_z: vec4<f32>,
    // x: tan(vertical fov / 2), y: aspect (w / h), z: light falloff (mm), w: far (mm)
    optics: vec4<f32>,
    // x, y: image size in pixels; z: 1 = geometry output (tests); w: unused
    image: vec4<f32>,
    // xyz: clot centre, w: clot radius (0: no clot)
    clot: vec4<f32>,
    // x: number of vessels
    counts: vec4<u32>,
    vessels: array<Vessel, 8>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    // a triangle that covers the viewport
    let x = f32(i32(i & 1u) * 4 - 1);
    let y = f32(i32(i >> 1u) * 4 - 1);
    return vec4<f32>(x, y, 0.0, 1.0);
}

// clearance to vessel k's wall (positive inside it)
fn vessel_clearance(k: u32, p: vec3<f32>) -> f32 {
    let v = u.vessels[k];
    let ab = v.b.xyz - v.a.xyz;
    let t = clamp(dot(p - v.a.xyz, ab) / dot(ab, ab), 0.0, 1.0);
    return v.a.w - length(p - (v.a.xyz + ab * t));
}

fn wall(p: vec3<f32>) -> f32 {
    var m = -1e9;
    for (var k = 0u; k < u.counts.x; k++) {
        m = max(m, vessel_clearance(k, p));
    }
    return m;
}

fn clot_distance(p: vec3<f32>) -> f32 {
    if (u.clot.w <= 0.0) {
        return 1e9;
    }
    return length(p - u.clot.xyz) - u.clot.w;
}

fn free_space(p: vec3<f32>) -> f32 {
    return min(wall(p), clot_distance(p));
}

// 0: nothing, 1 + k: vessel k's wall, 15: the clot
fn surface_id(p: vec3<f32>) -> u32 {
    if (clot_distance(p) < wall(p)) {
        return 15u;
    }
    var best = 0u;
    var m = -1e9;
    for (var k = 0u; k < u.counts.x; k++) {
        let c = vessel_clearance(k, p);
        if (c > m) {
            m = c;
            best = k;
        }
    }
    return best + 1u;
}

fn gamma(c: vec3<f32>) -> vec3<f32> {
    return pow(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(1.0 / 2.2));
}

@fragment
fn fs_main(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let ndc = vec2<f32>(
        frag.x / u.image.x * 2.0 - 1.0,
        1.0 - frag.y / u.image.y * 2.0,
    );
    let tan_half = u.optics.x;
    let dir = normalize(
        u.cam_z.xyz + u.cam_y.xyz * (ndc.x * tan_half * u.optics.y) + u.cam_x.xyz * (ndc.y * tan_half),
    );
    let o = u.cam_origin.xyz;
    let geometry = u.image.z > 0.5;

    if (free_space(o) <= 0.0) {
        // the lens against the wall (or in the clot): a red-out
        if (geometry) {
            return vec4<f32>(0.0, 0.0, 0.0, 1.0);
        }
        return vec4<f32>(gamma(vec3<f32>(0.30, 0.03, 0.03)), 1.0);
    }

    var t = 0.0;
    var hit = false;
    for (var i = 0; i < 192; i++) {
        let s = free_space(o + dir * t);
        if (s < 0.01) {
            hit = true;
            break;
        }
        t += s;
        if (t > u.optics.w) {
            break;
        }
    }
    if (!hit) {
        if (geometry) {
            return vec4<f32>(0.0, 1.0, 1.0, 1.0);
        }
        return vec4<f32>(0.0, 0.0, 0.0, 1.0);
    }
    let p = o + dir * t;
    let id = surface_id(p);
    if (geometry) {
        // r: surface id / 255; g, b: distance in 0.01 mm, high and low byte
        let d = u32(clamp(t * 100.0, 0.0, 65535.0));
        return vec4<f32>(f32(id) / 255.0, f32(d >> 8u) / 255.0, f32(d & 255u) / 255.0, 1.0);
    }

    // the normal: the clearance grows into the lumen, towards the camera
    let e = 0.02;
    let n = normalize(vec3<f32>(
        free_space(p + vec3<f32>(e, 0.0, 0.0)) - free_space(p - vec3<f32>(e, 0.0, 0.0)),
        free_space(p + vec3<f32>(0.0, e, 0.0)) - free_space(p - vec3<f32>(0.0, e, 0.0)),
        free_space(p + vec3<f32>(0.0, 0.0, e)) - free_space(p - vec3<f32>(0.0, 0.0, e)),
    ));
    let lambert = max(dot(n, -dir), 0.0);
    let falloff = u.optics.z;
    let light = 1.0 / (1.0 + (t / falloff) * (t / falloff));

    var albedo: vec3<f32>;
    if (id == 15u) {
        // organised thrombus: pale yellow-white
        albedo = vec3<f32>(0.80, 0.72, 0.50);
    } else {
        // intima: red, with a faint mottling so that motion is visible
        // (faded with distance, where it would only alias)
        let m = sin(p.x * 0.9 + 2.0 * sin(p.y * 0.5)) * sin(p.z * 0.7 + 1.5 * sin(p.x * 0.45));
        let fade = 1.0 / (1.0 + t / 15.0);
        albedo = vec3<f32>(0.78, 0.20, 0.17) * (1.0 + 0.12 * m * fade);
    }
    let r = reflect(dir, n);
    let spec = pow(max(dot(r, -dir), 0.0), 30.0) * 0.35 * light;
    var c = albedo * (0.01 + 2.0 * lambert * light) + vec3<f32>(spec);
    // the lens' vignette
    let v = length(ndc * vec2<f32>(u.optics.y, 1.0)) / max(u.optics.y, 1.0);
    c *= 1.0 - 0.55 * smoothstep(0.6, 1.42, v);
    return vec4<f32>(gamma(c), 1.0);
}
