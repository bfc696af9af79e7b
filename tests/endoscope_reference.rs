//! The simulated endoscope's images at full resolution, pixel for pixel
//! against reference images drawn by the shader before it was made cheaper
//! (issue 18: a uniform buffer, loops fixed by pipeline constants, selects
//! for what the parameters choose). Four poses along the tour's places, the
//! lit image and the geometry (each pixel's surface and distance).
//!
//! The references are `assets/reference/endoscope/*.png`; with
//! `DISSECTOR_WRITE_REFERENCE=dir` the test writes its images there instead
//! (how the references were made, by the build before the change).

use dissector_console::config::video::EndoscopeSettings;
use dissector_console::ui::endoscope::{EndoscopeRenderer, Output};
use dissector_console::ui::gpu::read_rgba;
use dissector_core::phantom::Phantom;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::path::PathBuf;

fn camera(eye: Point3<f64>, forward: Vector3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = forward.normalize();
    let x = (up - z * up.dot(&z)).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(Translation3::from(eye.coords), UnitQuaternion::from_rotation_matrix(&r))
}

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

fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/reference/endoscope")
}

#[test]
fn the_full_resolution_images_are_the_reference_shader_s() {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("a wgpu adapter (mesa-vulkan-drivers or Mesa GL; make test installs them)");
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).expect("a wgpu device");
    let phantom = Phantom::default();
    // the console's own size: what the frame budget's finest rung draws
    let s = EndoscopeSettings::default();
    let write = std::env::var_os("DISSECTOR_WRITE_REFERENCE").map(PathBuf::from);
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
