//! The simulated endoscope, headless on the software rasteriser: from a known
//! pose on the main branch's axis, the shader's geometry matches the
//! phantom's own ray cast pixel by pixel, each branch opening appears where
//! the geometry puts it, and the lit image shows the clot and the falloff;
//! at full resolution, the images are the reference shader's.

use dissector_console::config::video::EndoscopeSettings;
use dissector_console::ui::endoscope::{EndoscopeRenderer, Output};
use dissector_console::ui::gpu::read_rgba;
use dissector_core::phantom::{Phantom, Surface};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn gpu() -> (wgpu::Device, wgpu::Queue) {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("a wgpu adapter (mesa-vulkan-drivers or Mesa GL; make test installs them)");
    pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).expect("a wgpu device")
}

/// A camera at `eye` looking along `forward`, image up as close to `up` as can be.
fn camera(eye: Point3<f64>, forward: Vector3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = forward.normalize();
    let x = (up - z * up.dot(&z)).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(Translation3::from(eye.coords), UnitQuaternion::from_rotation_matrix(&r))
}

fn render(phantom: &Phantom, pose: &Isometry3<f64>, s: &EndoscopeSettings, out: Output) -> Vec<u8> {
    let (device, queue) = gpu();
    let mut r = EndoscopeRenderer::new(&device);
    r.render(&device, &queue, phantom, pose, s, out);
    let (w, h, px) = read_rgba(&device, &queue, r.texture().unwrap()).unwrap();
    assert_eq!((w, h), (s.width_px, s.height_px));
    // DISSECTOR_TEST_PNG=dir keeps the images to look at
    if let Some(dir) = std::env::var_os("DISSECTOR_TEST_PNG") {
        static COUNT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let k = COUNT.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let path = std::path::Path::new(&dir).join(format!("endoscope-{out:?}-{k}.png"));
        image::RgbaImage::from_raw(w, h, px.clone()).unwrap().save(&path).unwrap();
    }
    px
}

/// The ray through the centre of pixel (x, y), in the base frame.
fn ray(pose: &Isometry3<f64>, s: &EndoscopeSettings, x: u32, y: u32) -> Vector3<f64> {
    let tan_half = (s.fov_deg.to_radians() / 2.0).tan();
    let aspect = f64::from(s.width_px) / f64::from(s.height_px);
    let nx = (f64::from(x) + 0.5) / f64::from(s.width_px) * 2.0 - 1.0;
    let ny = 1.0 - (f64::from(y) + 0.5) / f64::from(s.height_px) * 2.0;
    let d = Vector3::new(ny * tan_half, nx * tan_half * aspect, 1.0);
    (pose.rotation * d).normalize()
}

#[test]
fn from_the_main_axis_the_branch_openings_are_where_the_geometry_says() {
    let phantom = Phantom::default();
    let s = EndoscopeSettings {
        width_px: 160,
        height_px: 120,
        ..EndoscopeSettings::default()
    };
    let pose = camera(Point3::new(0.0, 0.0, 8.0), Vector3::z(), Vector3::x());
    let px = render(&phantom, &pose, &s, Output::Geometry);

    // 1. every pixel: the shader's surface and distance are the phantom's ray cast
    let mut agree = 0;
    let mut per_surface = [0usize; 16];
    let total = (s.width_px * s.height_px) as usize;
    for y in 0..s.height_px {
        for x in 0..s.width_px {
            let i = ((y * s.width_px + x) * 4) as usize;
            let id = px[i] as usize;
            let d_mm = f64::from(u16::from(px[i + 1]) << 8 | u16::from(px[i + 2])) / 100.0;
            let cpu = phantom.ray_cast(&Point3::from(pose.translation.vector), &ray(&pose, &s, x, y), 400.0);
            if let Some(h) = cpu
                && id != 0
                && (h.distance_mm - d_mm).abs() < 0.05 + 0.002 * h.distance_mm
            {
                agree += 1;
            }
            per_surface[id.min(15)] += 1;
        }
    }
    // f32 on the GPU and f64 here part at grazing rays on an opening's rim only
    assert!(agree as f64 > 0.995 * total as f64, "{agree} of {total} pixels agree");

    // 2. each branch opening that faces the camera shows that branch's wall
    // around the pixel where its axis leaves the main branch
    let eye = Point3::from(pose.translation.vector);
    let mut seen = 0;
    for k in 1..phantom.vessels.len() {
        let opening = phantom.opening_in_base(k).unwrap();
        let Some((u, v)) = s.project(&(pose.inverse() * opening).coords) else {
            continue;
        };
        if u < 3.0 || v < 3.0 || u > f64::from(s.width_px) - 3.0 || v > f64::from(s.height_px) - 3.0 {
            continue;
        }
        // the geometry says: the ray through the opening's centre enters branch k
        let cpu = phantom.ray_cast(&eye, &(opening - eye).normalize(), 400.0).unwrap();
        assert!(cpu.distance_mm > (opening - eye).norm(), "branch {k}: the ray passes the opening");
        // the pixels: branch k's wall fills a patch around it
        let (cx, cy) = (u as i64, v as i64);
        let mut ours = 0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let i = (((cy + dy) * i64::from(s.width_px) + cx + dx) * 4) as usize;
                if px[i] as usize == k + 1 {
                    ours += 1;
                }
            }
        }
        let centre = px[((cy * i64::from(s.width_px) + cx) * 4) as usize] as usize;
        assert!(
            centre == k + 1 && ours >= 5,
            "branch {k}: {ours} of 9 pixels around ({u:.1}, {v:.1}) show its wall"
        );
        seen += 1;
    }
    assert!(seen >= 2, "{seen} openings in view");
    // and no branch shows where the geometry has only the main wall: the main
    // wall covers most of the image
    assert!(per_surface[1] > total / 2, "{per_surface:?}");
}

fn luminance(px: &[u8], w: u32, x: u32, y: u32) -> f64 {
    let i = ((y * w + x) * 4) as usize;
    0.299 * f64::from(px[i]) + 0.587 * f64::from(px[i + 1]) + 0.114 * f64::from(px[i + 2])
}

#[test]
fn the_lit_image_falls_off_with_distance_and_shows_the_clot() {
    let phantom = Phantom::default();
    let s = EndoscopeSettings {
        width_px: 96,
        height_px: 96,
        ..EndoscopeSettings::default()
    };
    // on the main axis looking up: the far end (85 mm away) is dark, the
    // near wall at the image's edge lit
    let pose = camera(Point3::new(0.0, 0.0, 10.0), Vector3::z(), Vector3::x());
    let img = render(&phantom, &pose, &s, Output::Image);
    let centre = luminance(&img, 96, 48, 48);
    let edge = luminance(&img, 96, 48, 20);
    assert!(edge > 1.5 * centre.max(1.0), "edge {edge} centre {centre}");
    // red wall: red well above green
    let i = ((20 * 96 + 48) * 4) as usize;
    assert!(f64::from(img[i]) > 1.5 * f64::from(img[i + 1]), "{:?}", &img[i..i + 3]);

    // down branch C towards the clot: the image centre is the pale clot
    let v = &phantom.vessels[3];
    let clot = phantom.clot.unwrap();
    let eye = v.from_in_base + v.direction() * 12.0;
    let pose = camera(eye, clot.center_in_base - eye, Vector3::z());
    let hit = phantom.ray_cast(&eye, &(clot.center_in_base - eye).normalize(), 100.0).unwrap();
    assert_eq!(hit.surface, Surface::Clot);
    let img = render(&phantom, &pose, &s, Output::Image);
    let i = ((48 * 96 + 48) * 4) as usize;
    let (r, g) = (f64::from(img[i]), f64::from(img[i + 1]));
    assert!(g > 0.7 * r && r > 60.0, "clot pixel {:?}", &img[i..i + 3]);
}

#[test]
fn a_lens_against_the_wall_is_a_red_out() {
    let phantom = Phantom::default();
    let s = EndoscopeSettings {
        width_px: 32,
        height_px: 32,
        ..EndoscopeSettings::default()
    };
    let pose = camera(Point3::new(20.0, 0.0, 10.0), Vector3::z(), Vector3::x());
    let img = render(&phantom, &pose, &s, Output::Image);
    assert!(img.chunks(4).all(|p| p[0] > 100 && p[0] > 2 * p[1]), "{:?}", &img[..8]);
}

/// Not a test: the cost of one simulated-endoscope frame on this adapter,
/// along a path down the main branch (`cargo test --release --test
/// endoscope -- --ignored --nocapture`). Speed is looked at, never asserted.
#[test]
#[ignore = "a benchmark: prints milliseconds per frame"]
fn frame_time() {
    let phantom = Phantom::default();
    let s = EndoscopeSettings::default();
    let (device, queue) = gpu();
    let mut r = EndoscopeRenderer::new(&device);
    let pose = |k: u32| {
        let a = f64::from(k) * 0.05;
        camera(
            Point3::new(2.0 * a.cos(), 2.0 * a.sin(), 10.0 + f64::from(k % 100) * 0.2),
            Vector3::new(0.3 * a.sin(), 0.3 * a.cos(), 1.0),
            Vector3::x(),
        )
    };
    for k in 0..20 {
        r.render(&device, &queue, &phantom, &pose(k), &s, Output::Image);
    }
    let _ = device.poll(wgpu::PollType::wait_indefinitely());
    let n = 200;
    let t = std::time::Instant::now();
    for k in 0..n {
        r.render(&device, &queue, &phantom, &pose(k), &s, Output::Image);
        let _ = device.poll(wgpu::PollType::wait_indefinitely());
    }
    let ms = t.elapsed().as_secs_f64() * 1e3 / f64::from(n);
    eprintln!("simulated endoscope {}x{}: {ms:.2} ms a frame", s.width_px, s.height_px);
}

/// Where the adapter writes timestamps (lavapipe does), the endoscope's
/// pass is timed: a figure comes back a few frames later, without waiting
/// on the GPU, and a larger image takes longer.
#[test]
fn the_endoscope_pass_is_timed_by_the_adapter_s_timestamps() {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).expect("a wgpu adapter");
    if !adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
        eprintln!("skipped: {} writes no timestamps", adapter.get_info().name);
        return;
    }
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_features: wgpu::Features::TIMESTAMP_QUERY,
        ..wgpu::DeviceDescriptor::default()
    }))
    .expect("a wgpu device");
    let phantom = Phantom::default();
    let pose = camera(Point3::new(0.0, 0.0, 10.0), Vector3::z(), Vector3::x());
    let mut r = EndoscopeRenderer::new(&device);
    assert!(r.timer.is_some(), "a timer where the device writes timestamps");
    let median = |r: &mut EndoscopeRenderer, px: u32| {
        let s = EndoscopeSettings {
            width_px: px,
            height_px: px,
            ..EndoscopeSettings::default()
        };
        let mut ms = Vec::new();
        for _ in 0..40 {
            let t = r.timer.as_mut().unwrap();
            t.collect(&device, &queue);
            ms.extend(t.take_ms());
            r.render(&device, &queue, &phantom, &pose, &s, Output::Image);
        }
        device.poll(wgpu::PollType::wait_indefinitely()).unwrap();
        for _ in 0..3 {
            let t = r.timer.as_mut().unwrap();
            t.collect(&device, &queue);
            device.poll(wgpu::PollType::wait_indefinitely()).unwrap();
            ms.extend(t.take_ms());
        }
        assert!(ms.len() >= 10, "{} passes timed of 40", ms.len());
        assert!(ms.iter().all(|&m| m > 0.0 && m < 2000.0), "{ms:?}");
        ms.sort_by(f64::total_cmp);
        ms[ms.len() / 2]
    };
    let small = median(&mut r, 64);
    let large = median(&mut r, 256);
    eprintln!("endoscope pass on the GPU: {small:.2} ms at 64x64, {large:.2} ms at 256x256");
    assert!(large > 2.0 * small, "sixteen times the pixels: {small} -> {large} ms");
}

// The images at full resolution, pixel for pixel against reference images
// drawn by the shader before it was made cheaper (issue 18: a uniform
// buffer, loops fixed by pipeline constants, selects for what the
// parameters choose). Four poses along the tour's places, the lit image and
// the geometry. The references are `assets/reference/endoscope/*.png`; with
// `DISSECTOR_WRITE_REFERENCE=dir` the test writes its images there instead
// (how the references were made, by the build before the change).

/// The poses: on the main axis looking up; off the axis, obliquely at the
/// wall and the openings; in branch C at the clot; in branch A looking back
/// into the main branch.
fn poses(phantom: &Phantom) -> Vec<(&'static str, Isometry3<f64>)> {
    let c = &phantom.vessels[3];
    let clot = phantom.clot.expect("the shipped phantom has a clot");
    let in_c = c.from_in_base + c.direction() * 12.0;
    let a = &phantom.vessels[1];
    let in_a = a.from_in_base + a.direction() * 14.0;
    vec![
        ("main-axis", camera(Point3::new(0.0, 0.0, 10.0), Vector3::z(), Vector3::x())),
        (
            "oblique",
            camera(Point3::new(5.0, -3.0, 30.0), Vector3::new(0.5, 0.3, 1.0), Vector3::x()),
        ),
        ("clot", camera(in_c, clot.center_in_base - in_c, Vector3::z())),
        ("branch-a", camera(in_a, -a.direction(), Vector3::z())),
    ]
}

fn reference_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/reference/endoscope")
}

#[test]
fn the_full_resolution_images_are_the_reference_shader_s() {
    let (device, queue) = gpu();
    let phantom = Phantom::default();
    // the console's own size: what the frame budget's finest rung draws
    let s = EndoscopeSettings::default();
    let write = std::env::var_os("DISSECTOR_WRITE_REFERENCE").map(std::path::PathBuf::from);
    let mut r = EndoscopeRenderer::new(&device);
    for (name, pose) in poses(&phantom) {
        for out in [Output::Image, Output::Geometry] {
            r.render(&device, &queue, &phantom, &pose, &s, out);
            let (w, h, px) = read_rgba(&device, &queue, r.texture().expect("drawn")).expect("read back");
            let file = format!("{name}-{}.png", if out == Output::Image { "image" } else { "geometry" });
            if let Some(dir) = &write {
                image::RgbaImage::from_raw(w, h, px)
                    .expect("sized")
                    .save(dir.join(&file))
                    .expect("written");
                continue;
            }
            let reference = image::open(reference_dir().join(&file)).expect("the reference image").into_rgba8();
            assert_eq!((w, h), reference.dimensions(), "{file}");
            // f32 rounding may part the two shaders at a grazing ray on an
            // opening's rim: a pixel in a thousand may differ, the rest by at
            // most 2 of 255 a channel
            let mut off = 0usize;
            let mut worst = 0u8;
            for (a, b) in px.chunks(4).zip(reference.as_raw().chunks(4)) {
                let d = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
                worst = worst.max(d);
                if d > 1 {
                    off += 1;
                }
            }
            let total = (w * h) as usize;
            assert!(
                off * 1000 <= total,
                "{file}: {off} of {total} pixels differ by more than 1 (worst {worst})"
            );
            println!("{file}: {off} of {total} pixels differ by more than 1 (worst {worst})");
        }
    }
}
