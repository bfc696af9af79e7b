//! What one console frame costs the adapter at hand: the whole demo screen
//! (status strip, controls, plots, log, 3D view, simulated endoscope) drawn
//! offscreen through egui_wgpu at 1280x800, with what egui hands the GPU.
//!
//! A benchmark, not a check (ignored):
//! `cargo test --release -p dissector-console --test it -- --ignored --nocapture --test-threads 1 frame_cost::`

use dissector_console::control::controller::{ControlConfig, Controller};
use dissector_console::control::stepped::{SteppedControl, tick_until_homed};
use dissector_console::ui::app::ConsoleApp;
use dissector_console::unit::open::demo_device;
use dissector_core::Robot;
use egui_kittest::Harness;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

#[test]
#[ignore = "benchmark: prints milliseconds per frame"]
fn milliseconds_per_console_frame() {
    let robot = Robot::default();
    // homed before the screen opens, as every demo power-up is
    let mut c = Controller::new(demo_device(robot.clone(), 3), ControlConfig::default(), true);
    let mut t = 0;
    assert!(tick_until_homed(&mut c, &mut t, 30_000_000));
    let control = SteppedControl::starting_at(c, t, 10_000);
    // 40 ms of video clock per frame: every frame draws a new endoscope image
    let now = Arc::new(AtomicU64::new(0));
    let clock: dissector_console::video::feed::Clock = {
        let now = now.clone();
        Arc::new(move || now.fetch_add(40_000, Ordering::SeqCst))
    };
    // the console's own renderer options (not kittest's predictable filtering)
    let options = egui_wgpu::RendererOptions {
        dithering: false,
        ..Default::default()
    };
    let rs = egui_kittest::wgpu::create_render_state(egui_kittest::wgpu::default_wgpu_setup(), options);
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(rs.clone()))
        .build_eframe(move |cc| {
            ConsoleApp::with_video(
                Box::new(control),
                robot,
                cc.wgpu_render_state.as_ref(),
                Default::default(),
                true,
                clock,
            )
        });
    h.run_steps(40);
    let view = frame_view(&rs);
    // the views' resolutions side by side: rung 0 the full resolution, rung 2
    // where a software rasteriser starts, rung 6 the coarsest
    for rung in [0, 2, 4, 6] {
        h.state_mut().set_resolution_rung(rung);
        h.run_steps(3);
        let mut ms = Vec::new();
        for _ in 0..20 {
            h.step();
            // pinned: the harness's frames come faster than any budget
            h.state_mut().set_resolution_rung(rung);
            let t = Instant::now();
            draw(&rs, &h.ctx, h.output(), &view);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        let r = dissector_console::ui::budget::LADDER[rung];
        println!(
            "rung {rung} (3D view {:.0} %, endoscope {:.0} %): GPU median {:.1} ms, p90 {:.1} ms: {:.0} frames a second at most",
            r.view3d * 100.0,
            r.endoscope * 100.0,
            ms[ms.len() / 2],
            ms[ms.len() * 9 / 10],
            1000.0 / ms[ms.len() / 2]
        );
    }
    // the frame's parts at full resolution: egui alone, then with each
    // view's paint callback (the 3D view's right of the video panel's)
    let parts = [
        ("egui alone", Part::Egui),
        ("egui and the 3D view", Part::With3d),
        ("egui and the simulated endoscope", Part::WithEndoscope),
        ("the whole frame", Part::All),
    ];
    // in turn, frame by frame, so that a slow spell of the machine falls on each part alike
    let mut ms = vec![Vec::new(); parts.len()];
    for _ in 0..40 {
        for (k, (_, part)) in parts.iter().enumerate() {
            h.step();
            h.state_mut().set_resolution_rung(0);
            let t = Instant::now();
            draw_part(&rs, &h.ctx, h.output(), &view, *part);
            ms[k].push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let medians: Vec<(&str, f64)> = parts
        .iter()
        .zip(&mut ms)
        .map(|((what, _), v)| {
            v.sort_by(f64::total_cmp);
            (*what, v[v.len() / 2])
        })
        .collect();
    let egui_ms = medians[0].1;
    println!(
        "frame parts at rung 0: egui alone {egui_ms:.1} ms; the 3D view's callback +{:.1} ms; the simulated endoscope's +{:.1} ms; the whole frame {:.1} ms: {:.0} frames a second at most",
        medians[1].1 - egui_ms,
        medians[2].1 - egui_ms,
        medians[3].1,
        1000.0 / medians[3].1
    );
    h.state_mut().set_resolution_rung(2);
    let (mut ui_ms, mut ms) = (Vec::new(), Vec::new());
    for _ in 0..40 {
        let t = Instant::now();
        h.step();
        ui_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        draw(&rs, &h.ctx, h.output(), &view);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    ui_ms.sort_by(f64::total_cmp);
    let prims = h.ctx.tessellate(h.output().shapes.clone(), 1.0);
    let (mut meshes, mut callbacks, mut vertices, mut triangles, mut area) = (0, 0, 0, 0, 0.0);
    for p in &prims {
        match &p.primitive {
            egui::epaint::Primitive::Mesh(m) => {
                meshes += 1;

                vertices += m.vertices.len();
                triangles += m.indices.len() / 3;
                for t in m.indices.chunks(3) {
                    let [a, b, c] = [t[0], t[1], t[2]].map(|i| m.vertices[i as usize].pos);
                    area += ((b - a).x * (c - a).y - (b - a).y * (c - a).x).abs() as f64 / 2.0;
                }
            }
            egui::epaint::Primitive::Callback(_) => callbacks += 1,
        }
    }
    println!(
        "console frame 1280x800: GPU median {:.1} ms, p90 {:.1} ms; UI (egui, CPU) median {:.1} ms ({} frames)",
        ms[ms.len() / 2],
        ms[ms.len() * 9 / 10],
        ui_ms[ui_ms.len() / 2],
        ms.len()
    );
    println!(
        "egui hands the GPU {meshes} meshes, {callbacks} paint callbacks, {vertices} vertices, {triangles} triangles covering {:.2} screens",
        area / (1280.0 * 800.0)
    );
}

/// What of a frame [`draw_part`] draws.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Part {
    /// egui's meshes, no paint callback
    Egui,
    /// and the 3D view's callback (the one right of the other)
    With3d,
    /// and the simulated endoscope's
    WithEndoscope,
    All,
}

/// Tessellates and draws one frame into `view` as eframe would, and waits for the adapter.
fn draw(rs: &egui_wgpu::RenderState, ctx: &egui::Context, output: &egui::FullOutput, view: &wgpu::TextureView) {
    draw_part(rs, ctx, output, view, Part::All);
}

/// [`draw`], of `part` of the frame only.
fn draw_part(rs: &egui_wgpu::RenderState, ctx: &egui::Context, output: &egui::FullOutput, view: &wgpu::TextureView, part: Part) {
    let screen = egui_wgpu::ScreenDescriptor {
        pixels_per_point: 1.0,
        size_in_pixels: [1280, 800],
    };
    let mut prims = ctx.tessellate(output.shapes.clone(), 1.0);
    let rightmost = prims
        .iter()
        .filter_map(|p| match &p.primitive {
            egui::epaint::Primitive::Callback(c) => Some(c.rect.left()),
            egui::epaint::Primitive::Mesh(_) => None,
        })
        .fold(f32::MIN, f32::max);
    prims.retain(|p| match &p.primitive {
        egui::epaint::Primitive::Mesh(_) => true,
        egui::epaint::Primitive::Callback(c) => {
            let is_3d = c.rect.left() == rightmost;
            match part {
                Part::Egui => false,
                Part::With3d => is_3d,
                Part::WithEndoscope => !is_3d,
                Part::All => true,
            }
        }
    });
    let mut renderer = rs.renderer.write();
    let mut encoder = rs.device.create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
    let user = renderer.update_buffers(&rs.device, &rs.queue, &mut encoder, &prims, &screen);
    {
        let mut pass = encoder
            .begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("frame"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                    depth_slice: None,
                })],
                ..Default::default()
            })
            .forget_lifetime();
        renderer.render(&mut pass, &prims, &screen);
    }
    rs.queue.submit(user.into_iter().chain(std::iter::once(encoder.finish())));
    rs.device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .expect("the adapter finishes the frame");
}

/// What egui's own pipeline costs per pixel: a translucent rectangle over
/// the whole screen, then a screenful of 20 px text. On Mesa's lavapipe the
/// published egui-wgpu 0.37.0 took ~32 ms for the rectangle; the patched copy
/// in vendor/egui-wgpu ~6 ms (see its PATCHED.md).
#[test]
#[ignore = "benchmark: prints milliseconds per frame"]
fn egui_fill_rate() {
    for text in [false, true] {
        let rs = egui_kittest::wgpu::create_render_state(
            egui_kittest::wgpu::default_wgpu_setup(),
            egui_wgpu::RendererOptions {
                dithering: false,
                ..Default::default()
            },
        );
        let mut h = Harness::builder()
            .with_size(egui::vec2(1280.0, 800.0))
            .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(rs.clone()))
            .build_ui(move |ui| {
                if text {
                    for _ in 0..30 {
                        ui.label(egui::RichText::new("MODE SEGMENT DISTAL deadman released 0123456789 ".repeat(3)).size(20.0));
                    }
                } else {
                    let r = ui.max_rect();
                    ui.painter()
                        .rect_filled(r, 0.0, egui::Color32::from_rgba_unmultiplied(200, 100, 50, 128));
                }
            });
        h.run_steps(3);
        let view = frame_view(&rs);
        let mut ms = Vec::new();
        for _ in 0..30 {
            h.step();
            let t = Instant::now();
            draw(&rs, &h.ctx, h.output(), &view);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        let what = if text {
            "a screenful of 20 px text"
        } else {
            "one translucent rectangle over the screen"
        };
        println!("egui pipeline, {what}: median {:.1} ms", ms[ms.len() / 2]);
    }
}

/// A 1280x800 render target in the renderer's format.
fn frame_view(rs: &egui_wgpu::RenderState) -> wgpu::TextureView {
    rs.device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("frame"),
            size: wgpu::Extent3d {
                width: 1280,
                height: 800,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: rs.target_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&wgpu::TextureViewDescriptor::default())
}

/// What each costly view costs the adapter by itself, at each resolution
/// the frame budget may choose: the 3D view (the demo's scene at its pose
/// after homing) and the simulated endoscope (the phantom from the tip),
/// each drawn offscreen and waited for.
#[test]
#[ignore = "benchmark: prints milliseconds per view"]
fn milliseconds_per_view_and_resolution() {
    use dissector_console::ui::endoscope::{EndoscopeRenderer, Output};
    use dissector_console::ui::scene_renderer::{SceneRenderer, sample_count};
    use dissector_console::ui::view3d::View3d;
    let robot = Robot::default();
    let mut c = Controller::new(demo_device(robot.clone(), 3), ControlConfig::default(), true);
    let mut t = 0;
    assert!(tick_until_homed(&mut c, &mut t, 30_000_000));
    let snapshot = c.snapshot(t);
    let rs = egui_kittest::wgpu::create_render_state(egui_kittest::wgpu::default_wgpu_setup(), Default::default());
    let video = dissector_console::config::video::VideoConfig::default();
    let view = View3d::new(robot.clone(), None, &video.phantom, video.simulated.fov_deg.to_radians(), true);
    let scene = view.scene(&snapshot);
    let mut scene_r = SceneRenderer::new(&rs.device, sample_count(&rs.adapter), None);
    let mut endo = EndoscopeRenderer::new(&rs.device);
    let pose = robot.forward(&snapshot.device.measured.expect("measured joints")).base_from_tip;
    // the 3D view's place on the 1280x800 screen: 375 x 610 points
    let full = (375.0f32, 610.0f32);
    let wait = |rs: &egui_wgpu::RenderState| {
        let _ = rs.device.poll(wgpu::PollType::wait_indefinitely());
    };
    println!("adapter: {:?}", rs.adapter.get_info().name);
    for (k, r) in dissector_console::ui::budget::LADDER.iter().enumerate() {
        let size = ((full.0 * r.view3d).round() as u32, (full.1 * r.view3d).round() as u32);
        let mut ms3 = Vec::new();
        for _ in 0..15 {
            let t = Instant::now();
            let mut enc = rs.device.create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            scene_r.render(&rs.device, &rs.queue, &mut enc, &scene, &view.camera(), size);
            rs.queue.submit([enc.finish()]);
            wait(&rs);
            ms3.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let mut settings = video.simulated;
        settings.width_px = ((settings.width_px as f32 * r.endoscope).round() as u32).max(16);
        settings.height_px = ((settings.height_px as f32 * r.endoscope).round() as u32).max(16);
        let mut mse = Vec::new();
        for _ in 0..15 {
            let t = Instant::now();
            endo.render(&rs.device, &rs.queue, &video.phantom, &pose, &settings, Output::Image);
            wait(&rs);
            mse.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms3.sort_by(f64::total_cmp);
        mse.sort_by(f64::total_cmp);
        println!(
            "rung {k}: 3D view {}x{} px median {:.1} ms; simulated endoscope {}x{} px median {:.1} ms",
            size.0,
            size.1,
            ms3[ms3.len() / 2],
            settings.width_px,
            settings.height_px,
            mse[mse.len() / 2]
        );
    }
}
