//! What one console frame costs the adapter at hand: the whole demo screen
//! (status strip, controls, plots, log, 3D view, simulated endoscope) drawn
//! offscreen through egui_wgpu at 1280x800, with what egui hands the GPU.
//!
//! A benchmark, not a check (ignored):
//! `cargo test --release -p dissector-console --test frame_cost -- --ignored --nocapture --test-threads 1`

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
    // the views' resolutions side by side: rung 2 is what the screen drew on
    // a software rasteriser before the frame budget (3D view at half
    // resolution, endoscope at its size), rung 6 the coarsest it goes to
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

/// Tessellates and draws one frame into `view` as eframe would, and waits for the adapter.
fn draw(rs: &egui_wgpu::RenderState, ctx: &egui::Context, output: &egui::FullOutput, view: &wgpu::TextureView) {
    let screen = egui_wgpu::ScreenDescriptor {
        pixels_per_point: 1.0,
        size_in_pixels: [1280, 800],
    };
    let prims = ctx.tessellate(output.shapes.clone(), 1.0);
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
