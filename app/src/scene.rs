//! The 3D view: geometry built on the CPU from the kinematic model, drawn
//! with wgpu into an offscreen target with its own depth buffer and 4x
//! multisampling, then copied into egui's render pass by a paint callback.
//!
//! [`SceneRenderer`] knows wgpu only (no egui): the headless render test
//! drives it directly. [`Scene`] holds no application state, only vertices
//! and a camera.

use bytemuck::{Pod, Zeroable};
use dissector_core::kinematics::{BackbonePoint, Section};
use nalgebra::{Isometry3, Matrix4, Perspective3, Point3, Vector3};

pub const SCENE_WGSL: &str = include_str!("../../shaders/scene.wgsl");
pub const BLIT_WGSL: &str = include_str!("../../shaders/blit.wgsl");

/// Offscreen colour format (display values, as egui's own targets).
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Multisampling used when the adapter offers it.
pub const SAMPLES: u32 = 4;
pub const BACKGROUND: [f64; 4] = [0.07, 0.08, 0.10, 1.0];

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, PartialEq)]
pub struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub color: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Uniforms {
    view_proj: [[f32; 4]; 4],
    light_dir: [f32; 4],
}

/// An orbiting camera around a target point, in base-frame millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitCamera {
    pub target: Point3<f64>,
    /// Azimuth about base x (the handle mark, drawn up), radians.
    pub yaw: f64,
    pub pitch: f64,
    pub distance_mm: f64,
    pub fov_y_rad: f64,
}

impl Default for OrbitCamera {
    fn default() -> Self {
        Self {
            target: Point3::new(0.0, 0.0, 28.0),
            yaw: 0.35,
            pitch: 0.35,
            distance_mm: 150.0,
            fov_y_rad: 40f64.to_radians(),
        }
    }
}

impl OrbitCamera {
    /// Base x is "up" on screen (the handle's top mark).
    #[must_use]
    pub fn eye(&self) -> Point3<f64> {
        // spherical about the target, up = +x
        let dir = Vector3::new(
            self.pitch.sin(),
            self.yaw.cos() * self.pitch.cos(),
            self.yaw.sin() * self.pitch.cos(),
        );
        self.target + dir * self.distance_mm
    }

    /// Clip-from-base matrix for a viewport of `aspect` (w/h), wgpu depth 0..1.
    #[must_use]
    pub fn clip_from_base(&self, aspect: f64) -> Matrix4<f64> {
        let view = Isometry3::look_at_rh(&self.eye(), &self.target, &Vector3::x()).to_homogeneous();
        let proj = Perspective3::new(aspect.max(1e-3), self.fov_y_rad, 1.0, 2000.0).to_homogeneous();
        // OpenGL's z in -1..1 to wgpu's 0..1
        let gl_to_wgpu = Matrix4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0);
        gl_to_wgpu * proj * view
    }

    pub fn orbit(&mut self, dx_px: f64, dy_px: f64) {
        self.yaw += dx_px * 0.01;
        self.pitch = (self.pitch + dy_px * 0.01).clamp(-1.5, 1.5);
    }

    pub fn zoom(&mut self, factor: f64) {
        self.distance_mm = (self.distance_mm * factor).clamp(20.0, 800.0);
    }

    /// Moves the target in the view plane.
    pub fn pan(&mut self, dx_px: f64, dy_px: f64) {
        let eye = self.eye();
        let fwd = (self.target - eye).normalize();
        let right = fwd.cross(&Vector3::x()).normalize();
        let up = right.cross(&fwd);
        let k = self.distance_mm * 0.0015;
        self.target += (-right * dx_px + up * dy_px) * k;
    }
}

/// What one frame draws.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// Opaque triangles.
    pub opaque: Vec<Vertex>,
    /// Translucent triangles (the measured ghost, the workspace), drawn after,
    /// without writing depth.
    pub translucent: Vec<Vertex>,
    /// Line segments, pairs of vertices.
    pub lines: Vec<Vertex>,
    /// Translucent closed surfaces seen through (the vessel phantom): only
    /// their far side is drawn, one layer, so that they cost a software
    /// rasteriser half as much.
    pub backdrop: Vec<Vertex>,
}

fn v3(p: &Vector3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

pub const PROXIMAL_COLOR: [f32; 4] = [0.80, 0.82, 0.86, 1.0];
pub const DISTAL_COLOR: [f32; 4] = [0.95, 0.70, 0.25, 1.0];
pub const TOOL_COLOR: [f32; 4] = [0.6, 0.9, 0.6, 1.0];
pub const GHOST_COLOR: [f32; 4] = [0.35, 0.75, 1.0, 0.35];

impl Scene {
    /// A tube swept along a backbone, at each section's outer radius.
    pub fn tube(
        &mut self,
        backbone: &[BackbonePoint],
        radius_mm: impl Fn(Section) -> f64,
        color: impl Fn(Section) -> [f32; 4],
        translucent: bool,
    ) {
        const SIDES: usize = 16;
        let out = if translucent { &mut self.translucent } else { &mut self.opaque };
        for w in backbone.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let section = b.section;
            let r = radius_mm(section);
            let c = color(section);
            let ring = |p: &BackbonePoint, k: usize| {
                let ang = k as f64 / SIDES as f64 * std::f64::consts::TAU;
                let local = Vector3::new(ang.cos(), ang.sin(), 0.0);
                let n = p.base_from_point.rotation * local;
                (p.base_from_point.translation.vector + n * r, n)
            };
            for k in 0..SIDES {
                let (pa0, na0) = ring(a, k);
                let (pa1, na1) = ring(a, k + 1);
                let (pb0, nb0) = ring(b, k);
                let (pb1, nb1) = ring(b, k + 1);
                for (p, n) in [(pa0, na0), (pb0, nb0), (pb1, nb1), (pa0, na0), (pb1, nb1), (pa1, na1)] {
                    out.push(Vertex {
                        position: v3(&p),
                        normal: v3(&n),
                        color: c,
                    });
                }
            }
        }
    }

    pub fn line(&mut self, a: Point3<f64>, b: Point3<f64>, color: [f32; 4]) {
        self.lines.push(Vertex {
            position: v3(&a.coords),
            normal: [0.0; 3],
            color,
        });
        self.lines.push(Vertex {
            position: v3(&b.coords),
            normal: [0.0; 3],
            color,
        });
    }

    /// A millimetre grid in the plane x = `x_mm` (below the tube), 5 mm apart.
    pub fn grid(&mut self, x_mm: f64) {
        let c = [0.25, 0.27, 0.30, 1.0];
        let c10 = [0.38, 0.40, 0.44, 1.0];
        for k in -8..=8 {
            let y = f64::from(k) * 5.0;
            self.line(
                Point3::new(x_mm, y, -20.0),
                Point3::new(x_mm, y, 80.0),
                if k % 2 == 0 { c10 } else { c },
            );
        }
        for k in -4..=16 {
            let z = f64::from(k) * 5.0;
            self.line(
                Point3::new(x_mm, -40.0, z),
                Point3::new(x_mm, 40.0, z),
                if k % 2 == 0 { c10 } else { c },
            );
        }
    }

    /// A frame's axes: x red, y green, z blue.
    pub fn axes(&mut self, frame: &Isometry3<f64>, len_mm: f64) {
        let o = Point3::from(frame.translation.vector);
        for (axis, color) in [
            (Vector3::x(), [1.0, 0.3, 0.3, 1.0]),
            (Vector3::y(), [0.3, 1.0, 0.3, 1.0]),
            (Vector3::z(), [0.4, 0.6, 1.0, 1.0]),
        ] {
            self.line(o, o + frame.rotation * axis * len_mm, color);
        }
    }

    /// The tip camera's view cone (`fov_rad` wide, `depth_mm` deep).
    pub fn frustum(&mut self, frame: &Isometry3<f64>, fov_rad: f64, depth_mm: f64) {
        let o = Point3::from(frame.translation.vector);
        let h = (fov_rad / 2.0).tan() * depth_mm;
        let c = [0.9, 0.9, 0.5, 1.0];
        let corners: Vec<Point3<f64>> = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
            .iter()
            .map(|&(a, b)| o + frame.rotation * Vector3::new(a * h, b * h, depth_mm))
            .collect();
        for k in 0..4 {
            self.line(o, corners[k], c);
            self.line(corners[k], corners[(k + 1) % 4], c);
        }
    }

    /// The vessel phantom: each vessel a translucent tube, the clot a sphere
    /// (into [`Scene::backdrop`]).
    pub fn phantom(&mut self, phantom: &dissector_core::phantom::Phantom) {
        const SIDES: usize = 24;
        let wall = [0.95, 0.45, 0.45, 0.12];
        for v in &phantom.vessels {
            let axis = v.direction();
            let helper = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
            let u = axis.cross(&helper).normalize();
            let w = axis.cross(&u);
            let len = (v.to_in_base - v.from_in_base).norm();
            // straight: one ring of quads end to end (a software rasteriser
            // pays per triangle)
            let rings = 1;
            for i in 0..rings {
                let (t0, t1) = (i as f64 / rings as f64 * len, (i + 1) as f64 / rings as f64 * len);
                for k in 0..SIDES {
                    let a0 = k as f64 / SIDES as f64 * std::f64::consts::TAU;
                    let a1 = (k + 1) as f64 / SIDES as f64 * std::f64::consts::TAU;
                    let n0 = u * a0.cos() + w * a0.sin();
                    let n1 = u * a1.cos() + w * a1.sin();
                    let p = |t: f64, n: &Vector3<f64>| v.from_in_base.coords + axis * t + n * v.radius_mm;
                    // wound so that the geometric normal points inwards: the
                    // far wall is the front face
                    for (pt, n) in [
                        (p(t0, &n0), n0),
                        (p(t1, &n0), n0),
                        (p(t1, &n1), n1),
                        (p(t0, &n0), n0),
                        (p(t1, &n1), n1),
                        (p(t0, &n1), n1),
                    ] {
                        self.backdrop.push(Vertex {
                            position: v3(&pt),
                            normal: v3(&n),
                            color: wall,
                        });
                    }
                }
            }
        }
        if let Some(c) = phantom.clot {
            let (st, sl) = (12usize, 24usize);
            let pt = |i: usize, k: usize| {
                let th = i as f64 / st as f64 * std::f64::consts::PI;
                let ph = k as f64 / sl as f64 * std::f64::consts::TAU;
                Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
            };
            for i in 0..st {
                for k in 0..sl {
                    for n in [pt(i, k), pt(i + 1, k + 1), pt(i + 1, k), pt(i, k), pt(i, k + 1), pt(i + 1, k + 1)] {
                        self.backdrop.push(Vertex {
                            position: v3(&(c.center_in_base.coords + n * c.radius_mm)),
                            normal: v3(&n),
                            color: [0.9, 0.82, 0.55, 0.8],
                        });
                    }
                }
            }
        }
    }

    /// A small cross at a target.
    pub fn marker(&mut self, p: Point3<f64>, size_mm: f64, color: [f32; 4]) {
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            self.line(p - axis * size_mm, p + axis * size_mm, color);
        }
    }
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

/// A uniform buffer of `size` bytes at binding 0 of group 0: its layout, the
/// buffer and the bind group.
#[must_use]
pub fn uniform_binding(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    visibility: wgpu::ShaderStages,
) -> (wgpu::BindGroupLayout, wgpu::Buffer, wgpu::BindGroup) {
    buffer_binding(device, label, size, visibility, false)
}

/// As [`uniform_binding`], or a read-only storage buffer with `storage`.
#[must_use]
pub fn buffer_binding(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    visibility: wgpu::ShaderStages,
    storage: bool,
) -> (wgpu::BindGroupLayout, wgpu::Buffer, wgpu::BindGroup) {
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility,
            ty: wgpu::BindingType::Buffer {
                ty: if storage {
                    wgpu::BufferBindingType::Storage { read_only: true }
                } else {
                    wgpu::BufferBindingType::Uniform
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }],
    });
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: if storage {
            wgpu::BufferUsages::STORAGE
        } else {
            wgpu::BufferUsages::UNIFORM
        } | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout: &layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: buffer.as_entire_binding(),
        }],
    });
    (layout, buffer, group)
}

/// Bindings 0 and 1 of a pass that samples one image: the texture and a
/// filtering sampler, in the fragment stage.
#[must_use]
pub fn image_entries() -> [wgpu::BindGroupLayoutEntry; 2] {
    [
        wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Float { filterable: true },
                view_dimension: wgpu::TextureViewDimension::D2,
                multisampled: false,
            },
            count: None,
        },
        wgpu::BindGroupLayoutEntry {
            binding: 1,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
            count: None,
        },
    ]
}

/// A bilinear sampler.
#[must_use]
pub fn linear_sampler(device: &wgpu::Device, label: &str) -> wgpu::Sampler {
    device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some(label),
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        ..wgpu::SamplerDescriptor::default()
    })
}

/// A pipeline that draws one full-screen triangle (`vs_main` with no vertex
/// buffer, `fs_main`) into a target of `format`, no depth, no blending.
#[must_use]
pub fn fullscreen_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    module: &wgpu::ShaderModule,
    format: wgpu::TextureFormat,
    label: &str,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(label),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs_main"),
            buffers: &[],
            compilation_options: wgpu::PipelineCompilationOptions::default(),
        },
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: None,
        multisample: wgpu::MultisampleState::default(),
        fragment: Some(wgpu::FragmentState {
            module,
            entry_point: Some("fs_main"),
            targets: &[Some(wgpu::ColorTargetState {
                format,
                blend: None,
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
            let pipeline = fullscreen_pipeline(device, &pl, &module, format, "blit");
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
            timestamp_writes: None,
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

/// Reads a texture of [`COLOR_FORMAT`] back as RGBA rows (for tests and
/// screenshots of the view alone).
///
/// # Errors
/// A message when the GPU could not map the buffer.
pub fn read_rgba(device: &wgpu::Device, queue: &wgpu::Queue, texture: &wgpu::Texture) -> Result<(u32, u32, Vec<u8>), String> {
    let (w, h) = (texture.width(), texture.height());
    let row = (w * 4).div_ceil(256) * 256;
    let buf = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: u64::from(row * h),
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
    enc.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer: &buf,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(row),
                rows_per_image: Some(h),
            },
        },
        wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        },
    );
    queue.submit([enc.finish()]);
    let slice = buf.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| e.to_string())?;
    rx.recv().map_err(|e| e.to_string())?.map_err(|e| e.to_string())?;
    let data = slice.get_mapped_range().map_err(|e| format!("{e:?}"))?;
    let mut out = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        let start = (y * row) as usize;
        out.extend_from_slice(&data[start..start + (w * 4) as usize]);
    }
    Ok((w, h, out))
}

/// Projects a base-frame point to pixel coordinates of a `size` view.
#[must_use]
pub fn project(camera: &OrbitCamera, size: (u32, u32), p: &Point3<f64>) -> Option<(f64, f64)> {
    let m = camera.clip_from_base(f64::from(size.0) / f64::from(size.1));
    let c = m * p.to_homogeneous();
    if c.w <= 0.0 {
        return None;
    }
    let (x, y) = (c.x / c.w, c.y / c.w);
    Some(((x + 1.0) * 0.5 * f64::from(size.0), (1.0 - y) * 0.5 * f64::from(size.1)))
}
