//! The 3D view's shaders and renderer, headless: every `.wgsl` in shaders/
//! validates with naga, and wgpu on the software rasteriser draws the tube
//! where the camera says it is.

use dissector_console::ui::gpu::read_rgba;
use dissector_console::ui::scene::{self, OrbitCamera, Scene};
use dissector_console::ui::scene_renderer::{SceneRenderer, sample_count};
use dissector_core::kinematics::Section;
use dissector_core::{Joints, Robot};
use nalgebra::Point3;

#[test]
fn every_shader_validates_with_naga() {
    use wgpu::naga;
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let src = std::fs::read_to_string(&path).unwrap();
            let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 2, "found {n} shaders");
}

fn gpu() -> (wgpu::Adapter, wgpu::Device, wgpu::Queue) {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("a wgpu adapter (mesa-vulkan-drivers or Mesa GL; make test installs them)");
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).expect("a wgpu device");
    (adapter, device, queue)
}

#[test]
fn the_tube_is_drawn_where_the_camera_projects_it() {
    let (adapter, device, queue) = gpu();
    let robot = Robot::default();
    let joints = Joints {
        q_p_mm: 5.0,
        d_p_mm: 2.0,
        phi_p_rad: 0.0,
        q_d_mm: 2.0,
        d_d_mm: 1.5,
        phi_d_rad: 0.0,
    };
    let mut scene = Scene::default();
    scene.tube(
        &robot.backbone(&joints, 0.5),
        |s| if s == Section::Distal { 1.45 } else { 1.75 },
        |s| {
            if s == Section::Distal {
                scene::DISTAL_COLOR
            } else {
                scene::PROXIMAL_COLOR
            }
        },
        false,
    );
    let camera = OrbitCamera::default();
    let size = (320, 240);
    let mut r = SceneRenderer::new(&device, sample_count(&adapter), None);
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
    r.render(&device, &queue, &mut enc, &scene, &camera, size);
    queue.submit([enc.finish()]);
    let (w, h, px) = read_rgba(&device, &queue, r.image().unwrap()).unwrap();
    assert_eq!((w, h), size);
    let at = |x: f64, y: f64| {
        let i = ((y.round() as usize) * w as usize + x.round() as usize) * 4;
        [px[i], px[i + 1], px[i + 2]]
    };
    // a point on the distal backbone, just before the tip: tube-coloured
    // (orange: red high, blue low), lit somewhere between 35 % and 100 %
    let bb = robot.backbone(&joints, 0.5);
    let mid_distal = bb.iter().filter(|p| p.section == Section::Distal).nth(20).unwrap();
    let p = Point3::from(mid_distal.base_from_point.translation.vector);
    let (x, y) = scene::project(&camera, size, &p).unwrap();
    let c = at(x, y);
    assert!(c[0] > 80 && c[0] > c[2] + 40, "distal tube at ({x:.0}, {y:.0}) is {c:?}");
    // a proximal point: grey (channels close)
    let mid_prox = bb.iter().filter(|p| p.section == Section::Proximal).nth(40).unwrap();
    let (x, y) = scene::project(&camera, size, &Point3::from(mid_prox.base_from_point.translation.vector)).unwrap();
    let c = at(x, y);
    assert!(
        c[0] > 60 && (i32::from(c[0]) - i32::from(c[2])).abs() < 40,
        "proximal tube at ({x:.0}, {y:.0}) is {c:?}"
    );
    // the corners are background
    let bg = scene::BACKGROUND.map(|v| (v * 255.0).round() as i32);
    for (x, y) in [(2.0, 2.0), (317.0, 2.0), (2.0, 237.0), (317.0, 237.0)] {
        let c = at(x, y);
        for k in 0..3 {
            assert!(
                (i32::from(c[k]) - bg[k]).abs() <= 2,
                "corner ({x}, {y}) is {c:?}, background {bg:?}"
            );
        }
    }
    // and depth works: a tube in front hides the one behind
    let near = Point3::new(0.0, 0.0, 20.0);
    let mut two = Scene::default();
    let far_bb = robot.backbone(&Joints::default(), 0.5);
    two.tube(&far_bb, |_| 1.5, |_| [0.0, 0.0, 1.0, 1.0], false);
    // a red tube shifted towards the camera, drawn first
    let eye = camera.eye();
    let towards = (eye - near).normalize() * 10.0;
    let shifted: Vec<_> = far_bb
        .iter()
        .map(|p| {
            let mut q = *p;
            q.base_from_point.translation.vector += towards;
            q
        })
        .collect();
    let mut front = Scene::default();
    front.tube(&shifted, |_| 1.5, |_| [1.0, 0.0, 0.0, 1.0], false);
    let mut both = Scene {
        opaque: front.opaque.clone(),
        ..Scene::default()
    };
    both.opaque.extend(two.opaque);
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
    r.render(&device, &queue, &mut enc, &both, &camera, size);
    queue.submit([enc.finish()]);
    let (_, _, px2) = read_rgba(&device, &queue, r.image().unwrap()).unwrap();
    let (x, y) = scene::project(&camera, size, &(near + towards)).unwrap();
    let i = ((y.round() as usize) * w as usize + x.round() as usize) * 4;
    assert!(px2[i] > 60 && px2[i + 2] < 30, "the near tube is in front: {:?}", &px2[i..i + 3]);
}
