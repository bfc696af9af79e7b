// The simulated endoscope: what the tip camera sees inside the vessel
// phantom. One full-screen triangle; every pixel intersects its ray with
// the lumen exactly (each vessel is a capsule: the ray leaves the lumen at
// the end of the run of overlapping capsule intervals that starts at the
// camera) and with the clot, and shades what it meets with the light at the
// tip, which falls off with distance. The phantom's own ray cast
// (dissector_core::phantom::Phantom::ray_cast) sphere-traces the same
// geometry; the render test checks that the two agree.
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
    // x, y: image size in pixels; z: unused; w: 1 when
    // the camera is in the lumen's free space (the same for every pixel)
    image: vec4<f32>,
    // xyz: clot centre, w: clot radius (0: no clot)
    clot: vec4<f32>,
    vessels: array<Vessel, 8>,
};

// The phantom's number of vessels, fixed for the pipeline: its loops then
// have constant bounds, are unrolled, and index the vessels statically.
override VESSELS: u32 = 8u;
// The geometry output (tests) rather than the lit image: a pipeline of its own.
override GEOMETRY: bool = false;

// A uniform buffer: on lavapipe (Mesa's software Vulkan) its loads are
// cheap, where a storage buffer's cost every pixel dozens of bounds-checked
// reads (the whole image three times dearer). But lavapipe compiles the
// shader anew, at every draw, when a branch or a loop's end depends on
// uniform values alone (it inlines them): nothing here does. The loops'
// ends are pipeline constants, and what the parameters choose (the
// red-out, the clot) is a `select` or one condition with the pixel's own.
@group(0) @binding(0) var<uniform> u: Uniforms;

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    // a triangle that covers the viewport
    let x = f32(i32(i & 1u) * 4 - 1);
    let y = f32(i32(i >> 1u) * 4 - 1);
    return vec4<f32>(x, y, 0.0, 1.0);
}

// Surface ids in the geometry output: 0 nothing, 1 + k vessel k's wall, 15 the clot.

// The interval of the ray o + t d (d unit) inside a sphere; empty: x > y.
fn sphere_interval(o: vec3<f32>, d: vec3<f32>, c: vec3<f32>, r: f32) -> vec2<f32> {
    let oc = o - c;
    let b = dot(oc, d);
    let h = b * b - (dot(oc, oc) - r * r);
    if (h < 0.0) {
        return vec2<f32>(1.0, -1.0);
    }
    let s = sqrt(h);
    return vec2<f32>(-b - s, -b + s);
}

// The interval of the ray inside vessel k (a capsule: convex, so one
// interval, the union of its cylinder's and its two end spheres').
fn vessel_interval(k: u32, o: vec3<f32>, d: vec3<f32>) -> vec2<f32> {
    let v = u.vessels[k];
    let a = v.a.xyz;
    let r = v.a.w;
    let ba = v.b.xyz - a;
    let l2 = dot(ba, ba);
    let oc = o - a;
    let card = dot(ba, d);
    let caoc = dot(ba, oc);
    var lo = 1e9;
    var hi = -1e9;
    // the cylinder between the two end planes
    let qa = l2 - card * card;
    let qb = l2 * dot(oc, d) - caoc * card;
    let qc = l2 * dot(oc, oc) - caoc * caoc - r * r * l2;
    if (qa > 1e-6 * l2) {
        let h = qb * qb - qa * qc;
        if (h >= 0.0) {
            let s = sqrt(h);
            var c0 = (-qb - s) / qa;
            var c1 = (-qb + s) / qa;
            if (abs(card) > 1e-9) {
                let s0 = (0.0 - caoc) / card;
                let s1 = (l2 - caoc) / card;
                c0 = max(c0, min(s0, s1));
                c1 = min(c1, max(s0, s1));
            } else {
                // parallel to the axis: inside the slab or not. A select,
                // not a branch: a condition on uniforms alone makes lavapipe
                // compile the shader anew for each camera position.
                c1 = select(c0 - 1.0, c1, caoc >= 0.0 && caoc <= l2);
            }
            if (c0 <= c1) {
                lo = min(lo, c0);
                hi = max(hi, c1);
            }
        }
    }
    let sa = sphere_interval(o, d, a, r);
    if (sa.x <= sa.y) {
        lo = min(lo, sa.x);
        hi = max(hi, sa.y);
    }
    let sb = sphere_interval(o, d, v.b.xyz, r);
    if (sb.x <= sb.y) {
        lo = min(lo, sb.x);
        hi = max(hi, sb.y);
    }
    return vec2<f32>(lo, hi);
}

// Where the ray from o (inside the lumen) first leaves it: the end of the
// run of overlapping vessel intervals that starts at t = 0, and the vessel
// whose wall that is. Exact, no march.
fn lumen_exit(o: vec3<f32>, d: vec3<f32>) -> vec2<f32> {
    var iv: array<vec2<f32>, 8>;
    for (var k = 0u; k < VESSELS; k++) {
        iv[k] = vessel_interval(k, o, d);
    }
    var t = 0.0;
    var wall_of = 0u;
    for (var round = 0u; round < VESSELS; round++) {
        var best = t;
        for (var k = 0u; k < VESSELS; k++) {
            if (iv[k].x <= t + 1e-4 && iv[k].y > best) {
                best = iv[k].y;
                wall_of = k;
            }
        }
        if (best <= t) {
            break;
        }
        t = best;
    }
    return vec2<f32>(t, f32(wall_of));
}

// The closest point of vessel k's axis to p.
fn axis_point(k: u32, p: vec3<f32>) -> vec3<f32> {
    let v = u.vessels[k];
    let ab = v.b.xyz - v.a.xyz;
    let t = clamp(dot(p - v.a.xyz, ab) / dot(ab, ab), 0.0, 1.0);
    return v.a.xyz + ab * t;
}

fn gamma(c: vec3<f32>) -> vec3<f32> {
    // sqrt: within a few percent of the 1/2.2 power, and far cheaper on a
    // software rasteriser
    return sqrt(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)));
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
    // the lens against the wall (or in the clot): a red-out, chosen at the
    // end (a branch on the parameters alone would have lavapipe compile the
    // shader again, see the top of this file)
    let red_out = u.image.w < 0.5;

    let exit = lumen_exit(o, dir);
    var t = exit.x;
    var id = u32(exit.y) + 1u;
    // no clot: its radius is 0 (`&`, not `&&`: one condition of the pixel's)
    let ci = sphere_interval(o, dir, u.clot.xyz, u.clot.w);
    if ((u.clot.w > 0.0) & (ci.x <= ci.y) & (ci.x > 0.0) & (ci.x < t)) {
        t = ci.x;
        id = 15u;
    }
    let hit = t < u.optics.w;
    let p = o + dir * t;
    if (GEOMETRY) {
        // r: surface id / 255; g, b: distance in 0.01 mm, high and low byte
        let d = u32(clamp(t * 100.0, 0.0, 65535.0));
        let g = vec4<f32>(f32(id) / 255.0, f32(d >> 8u) / 255.0, f32(d & 255u) / 255.0, 1.0);
        return select(select(vec4<f32>(0.0, 1.0, 1.0, 1.0), g, hit), vec4<f32>(0.0, 0.0, 0.0, 1.0), red_out);
    }

    // the normal, into the lumen: towards the vessel's axis, or out of the clot
    var n: vec3<f32>;
    if (id == 15u) {
        n = normalize(p - u.clot.xyz);
    } else {
        n = normalize(axis_point(id - 1u, p) - p);
    }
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
        let m = sin(p.x * 0.9 + 2.0 * sin(p.y * 0.5)) * sin(p.z * 0.7 + p.y * 0.3);
        let fade = 1.0 / (1.0 + t / 15.0);
        albedo = vec3<f32>(0.78, 0.20, 0.17) * (1.0 + 0.12 * m * fade);
    }
    let r = reflect(dir, n);
    // the highlight: cos^32 by five squarings
    var h = max(dot(r, -dir), 0.0);
    h = h * h;
    h = h * h;
    h = h * h;
    h = h * h;
    h = h * h;
    let spec = h * 0.35 * light;
    var c = albedo * (0.01 + 2.0 * lambert * light) + vec3<f32>(spec);
    // the lens' vignette
    let v = length(ndc * vec2<f32>(u.optics.y, 1.0)) / max(u.optics.y, 1.0);
    c *= 1.0 - 0.55 * smoothstep(0.6, 1.42, v);
    let lit = select(vec3<f32>(0.0), gamma(c), hit);
    return vec4<f32>(select(lit, gamma(vec3<f32>(0.30, 0.03, 0.03)), red_out), 1.0);
}
