//! The 3D view's renderer: the scene drawn with wgpu into an offscreen
//! target with its own depth buffer and multisampling (where the adapter
//! offers it), then copied into egui's render pass. Knows wgpu only (no
//! egui): the headless render test drives it directly.

use crate::ui::gpu::{fullscreen_pipeline, image_entries, linear_sampler, uniform_binding};
use crate::ui::scene::{BACKGROUND, OrbitCamera, Scene, Vertex};
use bytemuck::{Pod, Zeroable};
use nalgebra::Vector3;

pub const SCENE_WGSL: &str = include_str!("../../../shaders/scene.wgsl");
pub const BLIT_WGSL: &str = include_str!("../../../shaders/blit.wgsl");

/// Offscreen colour format (display values, as egui's own targets).
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Multisampling used when the adapter offers it.
pub const SAMPLES: u32 = 4;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    view_proj: [[f32; 4]; 4],
    light_dir: [f32; 4],
}

/// Offscreen targets of one size.
struct Targets {
    size: (u32, u32),
    /// The multisampled target, when multisampling.
    msaa: Option<wgpu::TextureView>,
    resolved: wgpu::Texture,
    resolved_view: wgpu::TextureView,
    depth: wgpu::TextureView,
}

/// wgpu pipelines and buffers of the 3D view.
pub struct SceneRenderer {
    opaque: wgpu::RenderPipeline,
    translucent: wgpu::RenderPipeline,
    backdrop: wgpu::RenderPipeline,
    lines: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    vertices: Option<(wgpu::Buffer, u64)>,
    targets: Option<Targets>,
    counts: (u32, u32, u32, u32),
    samples: u32,
    // blit into egui's pass
    blit: Option<Blit>,
    /// Its pass's GPU time, where the adapter writes timestamps.
    pub timer: Option<crate::ui::gpu_timing::PassTimer>,
}

struct Blit {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    bind_group: Option<wgpu::BindGroup>,
}

/// 4x multisampling if the adapter offers it for the view's format and is
/// a GPU; 1 on a software rasteriser (lavapipe, llvmpipe), where four
/// samples a pixel cost the frame rate the console needs.
#[must_use]
pub fn sample_count(adapter: &wgpu::Adapter) -> u32 {
    if adapter.get_info().device_type == wgpu::DeviceType::Cpu && std::env::var_os("DISSECTOR_MSAA").is_none() {
        return 1;
    }
    let f = adapter.get_texture_format_features(COLOR_FORMAT).flags;
    let d = adapter.get_texture_format_features(DEPTH_FORMAT).flags;
    if f.sample_count_supported(SAMPLES) && d.sample_count_supported(SAMPLES) {
        SAMPLES
    } else {
        1
    }
}

#[allow(clippy::too_many_arguments)]
fn pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    module: &wgpu::ShaderModule,
    topology: wgpu::PrimitiveTopology,
    depth_write: bool,
    cull_mode: Option<wgpu::Face>,
    samples: u32,
    label: &str,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(label),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs_main"),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x4],
            })],
            compilation_options: wgpu::PipelineCompilationOptions::default(),
        },
        primitive: wgpu::PrimitiveState {
            topology,
            cull_mode,
            ..wgpu::PrimitiveState::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(depth_write),
            depth_compare: Some(wgpu::CompareFunction::LessEqual),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        }),
        multisample: wgpu::MultisampleState {
            count: samples,
            mask: !0,
            alpha_to_coverage_enabled: false,
        },
        fragment: Some(wgpu::FragmentState {
            module,
            entry_point: Some("fs_main"),
            targets: &[Some(wgpu::ColorTargetState {
                format: COLOR_FORMAT,
                blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                write_mask: wgpu::ColorWrites::ALL,
            })],
            compilation_options: wgpu::PipelineCompilationOptions::default(),
        }),
        multiview_mask: None,
        cache: None,
    })
}

impl SceneRenderer {
    /// Pipelines for the offscreen image with `samples` per pixel (see
    /// [`sample_count`]); with `blit_format`, also the copy into a render
    /// pass of that format (egui's).
    #[must_use]
    pub fn new(device: &wgpu::Device, samples: u32, blit_format: Option<wgpu::TextureFormat>) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SCENE_WGSL.into()),
        });
        let (bgl, uniforms, bind_group) = uniform_binding(
            device,
            "scene uniforms",
            std::mem::size_of::<Uniforms>() as u64,
            wgpu::ShaderStages::VERTEX_FRAGMENT,
        );
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let blit = blit_format.map(|format| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("blit.wgsl"),
                source: wgpu::ShaderSource::Wgsl(BLIT_WGSL.into()),
            });
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("blit"),
                entries: &image_entries(),
            });
            let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("blit"),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let pipeline = fullscreen_pipeline(device, &pl, &module, format, "blit", &[]);
            let sampler = linear_sampler(device, "blit");
            Blit {
                pipeline,
                layout,
                sampler,
                bind_group: None,
            }
        });
        Self {
            opaque: pipeline(
                device,
                &layout,
                &module,
                wgpu::PrimitiveTopology::TriangleList,
                true,
                None,
                samples,
                "scene opaque",
            ),
            translucent: pipeline(
                device,
                &layout,
                &module,
                wgpu::PrimitiveTopology::TriangleList,
                false,
                None,
                samples,
                "scene translucent",
            ),
            backdrop: pipeline(
                device,
                &layout,
                &module,
                wgpu::PrimitiveTopology::TriangleList,
                false,
                Some(wgpu::Face::Back),
                samples,
                "scene backdrop",
            ),
            lines: pipeline(
                device,
                &layout,
                &module,
                wgpu::PrimitiveTopology::LineList,
                true,
                None,
                samples,
                "scene lines",
            ),
            samples,
            uniforms,
            bind_group,
            vertices: None,
            targets: None,
            counts: (0, 0, 0, 0),
            blit,
            timer: crate::ui::gpu_timing::PassTimer::new(device, "scene timestamps"),
        }
    }

    fn ensure_targets(&mut self, device: &wgpu::Device, size: (u32, u32)) {
        if self.targets.as_ref().is_some_and(|t| t.size == size) {
            return;
        }
        let extent = wgpu::Extent3d {
            width: size.0.max(1),
            height: size.1.max(1),
            depth_or_array_layers: 1,
        };
        let tex = |label, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: extent,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let msaa = (self.samples > 1).then(|| tex("scene msaa", COLOR_FORMAT, self.samples, wgpu::TextureUsages::RENDER_ATTACHMENT));
        let resolved = tex(
            "scene image",
            COLOR_FORMAT,
            1,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_SRC,
        );
        let depth = tex("scene depth", DEPTH_FORMAT, self.samples, wgpu::TextureUsages::RENDER_ATTACHMENT);
        let resolved_view = resolved.create_view(&wgpu::TextureViewDescriptor::default());
        if let Some(b) = &mut self.blit {
            b.bind_group = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("blit"),
                layout: &b.layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&resolved_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::Sampler(&b.sampler),
                    },
                ],
            }));
        }
        self.targets = Some(Targets {
            size,
            msaa: msaa.map(|m| m.create_view(&wgpu::TextureViewDescriptor::default())),
            resolved,
            resolved_view,
            depth: depth.create_view(&wgpu::TextureViewDescriptor::default()),
        });
    }

    /// Renders `scene` seen by `camera` into the offscreen image of `size`.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        scene: &Scene,
        camera: &OrbitCamera,
        size: (u32, u32),
    ) {
        self.ensure_targets(device, size);
        let aspect = f64::from(size.0.max(1)) / f64::from(size.1.max(1));
        let m = camera.clip_from_base(aspect);
        let view_proj: [[f32; 4]; 4] = std::array::from_fn(|c| std::array::from_fn(|r| m[(r, c)] as f32));
        let eye = camera.eye();
        let l = (eye - camera.target).normalize() + Vector3::new(0.6, 0.0, 0.0);
        queue.write_buffer(
            &self.uniforms,
            0,
            bytemuck::bytes_of(&Uniforms {
                view_proj,
                light_dir: [l.x as f32, l.y as f32, l.z as f32, 0.0],
            }),
        );
        let all: Vec<Vertex> = scene
            .opaque
            .iter()
            .chain(&scene.translucent)
            .chain(&scene.lines)
            .chain(&scene.backdrop)
            .copied()
            .collect();
        let bytes = bytemuck::cast_slice::<Vertex, u8>(&all);
        let need = (bytes.len() as u64).max(64);
        if self.vertices.as_ref().is_none_or(|(_, cap)| *cap < need) {
            let cap = need.next_power_of_two();
            let buf = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("scene vertices"),
                size: cap,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.vertices = Some((buf, cap));
        }
        let (vb, _) = self.vertices.as_ref().expect("just made");
        if !bytes.is_empty() {
            queue.write_buffer(vb, 0, bytes);
        }
        self.counts = (
            scene.opaque.len() as u32,
            scene.translucent.len() as u32,
            scene.lines.len() as u32,
            scene.backdrop.len() as u32,
        );
        let timestamp_writes = self.timer.as_mut().and_then(crate::ui::gpu_timing::PassTimer::begin);
        let t = self.targets.as_ref().expect("just made");
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("scene"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: t.msaa.as_ref().unwrap_or(&t.resolved_view),
                depth_slice: None,
                resolve_target: t.msaa.as_ref().map(|_| &t.resolved_view),
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: BACKGROUND[0],
                        g: BACKGROUND[1],
                        b: BACKGROUND[2],
                        a: BACKGROUND[3],
                    }),
                    store: if t.msaa.is_some() {
                        wgpu::StoreOp::Discard
                    } else {
                        wgpu::StoreOp::Store
                    },
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &t.depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_vertex_buffer(0, vb.slice(..));
        let (o, tr, li, bd) = self.counts;
        if o > 0 {
            pass.set_pipeline(&self.opaque);
            pass.draw(0..o, 0..1);
        }
        if li > 0 {
            pass.set_pipeline(&self.lines);
            pass.draw(o + tr..o + tr + li, 0..1);
        }
        if bd > 0 {
            pass.set_pipeline(&self.backdrop);
            pass.draw(o + tr + li..o + tr + li + bd, 0..1);
        }
        if tr > 0 {
            pass.set_pipeline(&self.translucent);
            pass.draw(o..o + tr, 0..1);
        }
        drop(pass);
        if let Some(t) = &mut self.timer {
            t.end(encoder);
        }
    }

    /// The last rendered image.
    #[must_use]
    pub fn image(&self) -> Option<&wgpu::Texture> {
        self.targets.as_ref().map(|t| &t.resolved)
    }

    /// Copies the image into a render pass whose viewport is the view's rect.
    pub fn blit(&self, pass: &mut wgpu::RenderPass<'static>) {
        if let Some(Blit {
            pipeline,
            bind_group: Some(bg),
            ..
        }) = &self.blit
        {
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, bg, &[]);
            pass.draw(0..3, 0..1);
        }
    }
}
