//! The simulated endoscope: a wgpu render of the vessel phantom from the tip
//! camera (`shaders/endoscope.wgsl`). Knows wgpu and the phantom, no egui:
//! the headless render test drives it directly.

use crate::config::video::EndoscopeSettings;
use crate::ui::gpu;
use bytemuck::{Pod, Zeroable};
use dissector_core::phantom::{MAX_VESSELS, Phantom};
use nalgebra::{Isometry3, Vector3};

pub const ENDOSCOPE_WGSL: &str = include_str!("../../../shaders/endoscope.wgsl");
pub const VIDEO_BLIT_WGSL: &str = include_str!("../../../shaders/video_blit.wgsl");
pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct GpuVessel {
    a: [f32; 4],
    b: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    cam_origin: [f32; 4],
    cam_x: [f32; 4],
    cam_y: [f32; 4],
    cam_z: [f32; 4],
    optics: [f32; 4],
    image: [f32; 4],
    clot: [f32; 4],
    vessels: [GpuVessel; MAX_VESSELS],
}

/// What the renderer draws: the lit image, or (for tests) each pixel's
/// surface and distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    Image,
    /// r = surface id (0 none, 1 + k vessel k, 15 clot), g·256 + b = the
    /// distance along the ray in 0.01 mm.
    Geometry,
}

pub struct EndoscopeRenderer {
    module: wgpu::ShaderModule,
    layout: wgpu::PipelineLayout,
    /// A pipeline for each number of vessels and output drawn so far (the
    /// shader's loops are fixed by pipeline constants).
    pipelines: Vec<((u32, Output), wgpu::RenderPipeline)>,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    /// Two images, drawn in turn: the one the screen may still be showing
    /// is never drawn into (a software rasteriser stalls on that).
    targets: Vec<(wgpu::Texture, wgpu::TextureView)>,
    /// The one drawn last.
    current: usize,
    /// Drawing the image into egui's pass, when made for a screen.
    blit: Option<VideoBlit>,
    /// Its pass's GPU time, where the adapter writes timestamps.
    pub timer: Option<crate::ui::gpu_timing::PassTimer>,
}

/// How the image sits in the video panel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The fitted image's size as a fraction of the panel.
    pub fit: [f32; 2],
    pub zoom: f32,
    /// Clockwise on screen, radians.
    pub turn_rad: f32,
    /// The panel's size in pixels.
    pub panel_px: [f32; 2],
}

struct VideoBlit {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    params: wgpu::Buffer,
    groups: Vec<wgpu::BindGroup>,
}

fn v4(v: &Vector3<f64>, w: f64) -> [f32; 4] {
    [v.x as f32, v.y as f32, v.z as f32, w as f32]
}

impl EndoscopeRenderer {
    #[must_use]
    pub fn new(device: &wgpu::Device) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("endoscope.wgsl"),
            source: wgpu::ShaderSource::Wgsl(ENDOSCOPE_WGSL.into()),
        });
        // A uniform buffer: on lavapipe (the software Vulkan) a storage
        // buffer's loads made the image three times dearer. The shader
        // keeps lavapipe from compiling it anew for new uniform values (its
        // top comment says how).
        let (bgl, uniforms, bind_group) = gpu::buffer_binding(
            device,
            "endoscope parameters",
            std::mem::size_of::<Uniforms>() as u64,
            wgpu::ShaderStages::FRAGMENT,
            false,
        );
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("endoscope"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        Self {
            module,
            layout,
            pipelines: Vec::new(),
            uniforms,
            bind_group,
            targets: Vec::new(),
            current: 0,
            blit: None,
            timer: crate::ui::gpu_timing::PassTimer::new(device, "endoscope timestamps"),
        }
    }

    /// Also draws its image into render passes of `format` (egui's), see
    /// [`Self::paint`].
    #[must_use]
    pub fn with_blit(mut self, device: &wgpu::Device, format: wgpu::TextureFormat) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("video_blit.wgsl"),
            source: wgpu::ShaderSource::Wgsl(VIDEO_BLIT_WGSL.into()),
        });
        let [image, sampler] = gpu::image_entries();
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("video blit"),
            entries: &[
                image,
                sampler,
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("video blit"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = gpu::fullscreen_pipeline(device, &pl, &module, format, "video blit", &[]);
        let sampler = gpu::linear_sampler(device, "video blit");
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("video blit"),
            size: 32,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.blit = Some(VideoBlit {
            pipeline,
            layout,
            sampler,
            params,
            groups: Vec::new(),
        });
        self.rebuild_blit_groups(device);
        self
    }

    fn rebuild_blit_groups(&mut self, device: &wgpu::Device) {
        let Some(b) = &mut self.blit else { return };
        b.groups = self
            .targets
            .iter()
            .map(|(_, view)| {
                device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("video blit"),
                    layout: &b.layout,
                    entries: &[
                        wgpu::BindGroupEntry {
                            binding: 0,
                            resource: wgpu::BindingResource::TextureView(view),
                        },
                        wgpu::BindGroupEntry {
                            binding: 1,
                            resource: wgpu::BindingResource::Sampler(&b.sampler),
                        },
                        wgpu::BindGroupEntry {
                            binding: 2,
                            resource: b.params.as_entire_binding(),
                        },
                    ],
                })
            })
            .collect();
    }

    /// Sets where the image sits in the panel for the next [`Self::paint`].
    pub fn place(&self, queue: &wgpu::Queue, at: &Placement) {
        if let Some(b) = &self.blit {
            // the turn's cosine and sine once here, not per pixel
            let (sin, cos) = at.turn_rad.sin_cos();
            let v = [at.fit[0], at.fit[1], at.zoom, 0.0, at.panel_px[0], at.panel_px[1], cos, sin];
            queue.write_buffer(&b.params, 0, bytemuck::cast_slice(&v));
        }
    }

    /// Draws the last image into a pass whose viewport is the video panel.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'static>) {
        if let Some(b) = &self.blit
            && let Some(g) = b.groups.get(self.current)
        {
            pass.set_pipeline(&b.pipeline);
            pass.set_bind_group(0, g, &[]);
            pass.draw(0..3, 0..1);
        }
    }

    /// Makes the target texture for `settings`' image size; returns `true`
    /// when it was (re)created, so that a screen showing it must register
    /// the new one.
    pub fn ensure_target(&mut self, device: &wgpu::Device, settings: &EndoscopeSettings) -> bool {
        let size = (settings.width_px.max(1), settings.height_px.max(1));
        if self.targets.first().is_some_and(|(t, _)| (t.width(), t.height()) == size) {
            return false;
        }
        let make = || {
            let tex = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("endoscope image"),
                size: wgpu::Extent3d {
                    width: size.0,
                    height: size.1,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: FORMAT,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            });
            let view = tex.create_view(&wgpu::TextureViewDescriptor::default());
            (tex, view)
        };
        self.targets = vec![make(), make()];
        self.current = 0;
        self.rebuild_blit_groups(device);
        true
    }

    /// The pipeline for `vessels` vessels and `output`, made the first time.
    fn pipeline(&mut self, device: &wgpu::Device, vessels: u32, output: Output) -> usize {
        if let Some(k) = self.pipelines.iter().position(|(key, _)| *key == (vessels, output)) {
            return k;
        }
        let geometry = if output == Output::Geometry { 1.0 } else { 0.0 };
        let p = gpu::fullscreen_pipeline(
            device,
            &self.layout,
            &self.module,
            FORMAT,
            "endoscope",
            &[("VESSELS", f64::from(vessels)), ("GEOMETRY", geometry)],
        );
        self.pipelines.push(((vessels, output), p));
        self.pipelines.len() - 1
    }

    /// Records the view of a camera at `base_from_camera` (z the optical
    /// axis, x image up) into image `which` (0 or 1) of `encoder` (the
    /// images must exist, see [`Self::ensure_target`]).
    #[allow(clippy::too_many_arguments)]
    pub fn encode(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        phantom: &Phantom,
        base_from_camera: &Isometry3<f64>,
        settings: &EndoscopeSettings,
        output: Output,
        which: usize,
    ) {
        let count = phantom.vessels.len().min(MAX_VESSELS) as u32;
        let pipeline = self.pipeline(device, count, output);
        let Some((tex, view)) = self.targets.get(which) else { return };
        self.current = which;
        let size = (tex.width(), tex.height());
        let r = base_from_camera.rotation;
        let mut vessels = [GpuVessel::zeroed(); MAX_VESSELS];
        for (g, v) in vessels.iter_mut().zip(&phantom.vessels) {
            *g = GpuVessel {
                a: v4(&v.from_in_base.coords, v.radius_mm),
                b: v4(&v.to_in_base.coords, 0.0),
            };
        }
        let u = Uniforms {
            cam_origin: v4(&base_from_camera.translation.vector, 1.0),
            cam_x: v4(&(r * Vector3::x()), 0.0),
            cam_y: v4(&(r * Vector3::y()), 0.0),
            cam_z: v4(&(r * Vector3::z()), 0.0),
            optics: [
                (settings.fov_deg.to_radians() / 2.0).tan() as f32,
                size.0 as f32 / size.1 as f32,
                settings.light_falloff_mm.max(0.1) as f32,
                400.0,
            ],
            image: [
                size.0 as f32,
                size.1 as f32,
                0.0,
                if phantom.free_mm(&nalgebra::Point3::from(base_from_camera.translation.vector)) > 0.0 {
                    1.0
                } else {
                    0.0
                },
            ],
            clot: phantom.clot.map_or([0.0; 4], |c| v4(&c.center_in_base.coords, c.radius_mm)),
            vessels,
        };
        queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));
        let timestamp_writes = self.timer.as_mut().and_then(crate::ui::gpu_timing::PassTimer::begin);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("endoscope"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.pipelines[pipeline].1);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.draw(0..3, 0..1);
        drop(pass);
        if let Some(t) = &mut self.timer {
            t.end(encoder);
        }
    }

    /// Renders and submits (tests, snapshots): [`Self::ensure_target`] and
    /// [`Self::encode`] on an encoder of its own.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        phantom: &Phantom,
        base_from_camera: &Isometry3<f64>,
        settings: &EndoscopeSettings,
        output: Output,
    ) {
        self.ensure_target(device, settings);
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("endoscope") });
        let next = (self.current + 1) % 2;
        self.encode(device, queue, &mut enc, phantom, base_from_camera, settings, output, next);
        queue.submit([enc.finish()]);
    }

    /// The last image.
    #[must_use]
    pub fn texture(&self) -> Option<&wgpu::Texture> {
        self.targets.get(self.current).map(|(t, _)| t)
    }
}
