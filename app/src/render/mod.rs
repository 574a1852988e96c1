//! The product's renderer (wgpu): the head, shaded; hair strips as alpha-textured, double-sided
//! U-shaped cards with Kajiya–Kay highlights (alpha-to-coverage under 4× MSAA); guide strips as green
//! tubes; a suggestion as a transparent hint over accepted hair. Renders offscreen to RGBA pixels and
//! PNG, with or without a GPU (Mesa's lavapipe). The desktop editor and the VR mode will drive the same
//! `Renderer` with their own targets.

pub mod camera;
pub mod geometry;

use anyhow::{Context as _, Result, anyhow, bail};
use bytemuck::{Pod, Zeroable};
use camera::Camera;
use geometry::{GpuVertex, head_vertices, strip_vertices, tube_vertices};
use hairbrush_core::export::texture::{Rgba8Image, hair_texture};
use hairbrush_core::mesh::Mesh;
use hairbrush_core::strip::Strip;
use wgpu::util::DeviceExt;

/// MSAA sample count.
pub const SAMPLES: u32 = 4;
const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Neutral background (linear).
pub const BACKGROUND: wgpu::Color = wgpu::Color {
    r: 0.30,
    g: 0.31,
    b: 0.33,
    a: 1.0,
};

/// What to draw.
#[derive(Debug, Default)]
pub struct Scene<'a> {
    /// The head mesh (opaque).
    pub head: Option<&'a Mesh>,
    /// Any other mesh, drawn solid in a hair colour (e.g. original hair cards next to their import).
    pub extra: Option<&'a Mesh>,
    /// Accepted hair (opaque cards).
    pub hair: &'a [Strip],
    /// Suggested hair, drawn as a transparent hint.
    pub hint: &'a [Strip],
    /// Opacity of the hint.
    pub hint_opacity: f32,
    /// Guide strips (green tubes).
    pub guides: &'a [Strip],
    /// Hair tint (linear RGB multiplier on the texture).
    pub hair_tint: [f32; 3],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    eye: [f32; 4],
    light_dir: [f32; 4],
    fill_dir: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct LayerUniform {
    color: [f32; 4],
    params: [f32; 4],
}

/// A headless renderer: device, pipelines and the hair texture.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_info: wgpu::AdapterInfo,
    globals_layout: wgpu::BindGroupLayout,
    layer_layout: wgpu::BindGroupLayout,
    opaque: wgpu::RenderPipeline,
    cards: wgpu::RenderPipeline,
    hint: wgpu::RenderPipeline,
    texture_view: wgpu::TextureView,
    sampler: wgpu::Sampler,
}

impl Renderer {
    /// Finds an adapter (a GPU, or lavapipe on the CPU) and builds the pipelines.
    pub fn new() -> Result<Self> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| {
            anyhow!(
                "no graphics adapter found ({e}); on a machine without a GPU install Mesa's software \
                 Vulkan driver: apt-get install mesa-vulkan-drivers libvulkan1"
            )
        })?;
        let adapter_info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("hairbrush device"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .context("creating the graphics device")?;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("hairbrush shaders"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shaders.wgsl").into()),
        });
        let globals_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("globals layout"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let layer_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("layer layout"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("hairbrush pipeline layout"),
            bind_group_layouts: &[Some(&globals_layout), Some(&layer_layout)],
            immediate_size: 0,
        });
        let make = |label: &str,
                    blend: Option<wgpu::BlendState>,
                    depth_write: bool,
                    alpha_to_coverage: bool| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[Some(GpuVertex::layout())],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(depth_write),
                    depth_compare: Some(wgpu::CompareFunction::LessEqual),
                    stencil: wgpu::StencilState::default(),
                    bias: wgpu::DepthBiasState::default(),
                }),
                multisample: wgpu::MultisampleState {
                    count: SAMPLES,
                    mask: !0,
                    alpha_to_coverage_enabled: alpha_to_coverage,
                },
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: COLOR_FORMAT,
                        blend,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let opaque = make("opaque pipeline", None, true, false);
        let cards = make("hair card pipeline", None, true, true);
        let hint = make(
            "hint pipeline",
            Some(wgpu::BlendState::ALPHA_BLENDING),
            false,
            false,
        );
        let image: Rgba8Image = hair_texture(128, 512, 7);
        let texture = device.create_texture_with_data(
            &queue,
            &wgpu::TextureDescriptor {
                label: Some("hair texture"),
                size: wgpu::Extent3d {
                    width: image.width,
                    height: image.height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba8UnormSrgb,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            &image.pixels,
        );
        let texture_view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("hair sampler"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        Ok(Self {
            device,
            queue,
            adapter_info,
            globals_layout,
            layer_layout,
            opaque,
            cards,
            hint,
            texture_view,
            sampler,
        })
    }

    /// The adapter in use, e.g. `Vulkan llvmpipe (Cpu)`.
    pub fn adapter_description(&self) -> String {
        format!(
            "{:?} {} ({:?})",
            self.adapter_info.backend, self.adapter_info.name, self.adapter_info.device_type
        )
    }

    fn layer(&self, color: [f32; 4], kind: f32) -> wgpu::BindGroup {
        let uniform = LayerUniform {
            color,
            params: [kind, 0.3, 0.0, 0.0],
        };
        let buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("layer uniform"),
                contents: bytemuck::bytes_of(&uniform),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("layer bind group"),
            layout: &self.layer_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: buffer.as_entire_binding(),
            }],
        })
    }

    fn buffers(
        &self,
        label: &str,
        vertices: &[GpuVertex],
        indices: &[u32],
    ) -> Option<(wgpu::Buffer, wgpu::Buffer, u32)> {
        if indices.is_empty() {
            return None;
        }
        let vb = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(vertices),
                usage: wgpu::BufferUsages::VERTEX,
            });
        let ib = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(indices),
                usage: wgpu::BufferUsages::INDEX,
            });
        Some((vb, ib, indices.len() as u32))
    }

    /// Renders `scene` from `camera` at `width × height`; returns tightly packed sRGB RGBA8 rows.
    pub fn render(
        &self,
        scene: &Scene<'_>,
        camera: &Camera,
        width: u32,
        height: u32,
    ) -> Result<Vec<u8>> {
        if !(16..=8192).contains(&width) || !(16..=8192).contains(&height) {
            bail!("image size {width}x{height} is out of range (16..=8192)");
        }
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let target = |label: &str, format, samples, usage| {
            self.device
                .create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size,
                    mip_level_count: 1,
                    sample_count: samples,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                })
                .create_view(&wgpu::TextureViewDescriptor::default())
        };
        let msaa = target(
            "msaa color",
            COLOR_FORMAT,
            SAMPLES,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let depth = target(
            "depth",
            DEPTH_FORMAT,
            SAMPLES,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let resolved_texture = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("resolved color"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: COLOR_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let resolved = resolved_texture.create_view(&wgpu::TextureViewDescriptor::default());

        let (view_proj, eye) = camera.matrices(width as f32 / height as f32);
        let light = camera.light_direction();
        let globals = Globals {
            view_proj: view_proj.to_cols_array_2d(),
            eye: [eye.x, eye.y, eye.z, 1.0],
            light_dir: [light.x, light.y, light.z, 0.0],
            fill_dir: [-light.x, 0.3, light.z, 0.0],
        };
        let globals_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("globals"),
                contents: bytemuck::bytes_of(&globals),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let globals_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("globals bind group"),
            layout: &self.globals_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: globals_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&self.texture_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });

        let tint = scene.hair_tint;
        let mut draws: Vec<(
            &wgpu::RenderPipeline,
            wgpu::BindGroup,
            (wgpu::Buffer, wgpu::Buffer, u32),
        )> = Vec::new();
        if let Some(head) = scene.head {
            let (v, i) = head_vertices(head);
            if let Some(b) = self.buffers("head", &v, &i) {
                draws.push((&self.opaque, self.layer([0.78, 0.58, 0.47, 1.0], 0.0), b));
            }
        }
        if let Some(extra) = scene.extra {
            let (v, i) = head_vertices(extra);
            if let Some(b) = self.buffers("extra", &v, &i) {
                draws.push((&self.opaque, self.layer([0.42, 0.27, 0.16, 1.0], 0.0), b));
            }
        }
        let (v, i) = strip_vertices(scene.hair, 5);
        if let Some(b) = self.buffers("hair", &v, &i) {
            draws.push((
                &self.cards,
                self.layer([tint[0], tint[1], tint[2], 1.0], 1.0),
                b,
            ));
        }
        let (v, i) = tube_vertices(scene.guides, camera.guide_radius());
        if let Some(b) = self.buffers("guides", &v, &i) {
            draws.push((&self.opaque, self.layer([0.15, 0.95, 0.25, 1.0], 2.0), b));
        }
        let (v, i) = strip_vertices(scene.hint, 5);
        if let Some(b) = self.buffers("hint", &v, &i) {
            let opacity = scene.hint_opacity.clamp(0.0, 1.0);
            draws.push((&self.hint, self.layer([0.55, 1.0, 0.6, opacity], 1.0), b));
        }

        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("render encoder"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("main pass"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &msaa,
                    depth_slice: None,
                    resolve_target: Some(&resolved),
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(BACKGROUND),
                        store: wgpu::StoreOp::Discard,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth,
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
            pass.set_bind_group(0, &globals_group, &[]);
            for (pipeline, group, (vb, ib, count)) in &draws {
                pass.set_pipeline(pipeline);
                pass.set_bind_group(1, group, &[]);
                pass.set_vertex_buffer(0, vb.slice(..));
                pass.set_index_buffer(ib.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..*count, 0, 0..1);
            }
        }
        let row = width * 4;
        let padded =
            row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: u64::from(padded) * u64::from(height),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &resolved_texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded),
                    rows_per_image: Some(height),
                },
            },
            size,
        );
        self.queue.submit([encoder.finish()]);
        let (sender, receiver) = std::sync::mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = sender.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow!("waiting for the GPU: {e}"))?;
        receiver
            .recv()
            .context("the GPU never answered the readback")?
            .map_err(|e| anyhow!("reading the image back: {e}"))?;
        let mapped = readback
            .get_mapped_range(..)
            .map_err(|e| anyhow!("mapping the readback: {e:?}"))?;
        let mut pixels = Vec::with_capacity((row * height) as usize);
        for y in 0..height as usize {
            let start = y * padded as usize;
            pixels.extend_from_slice(&mapped[start..start + row as usize]);
        }
        drop(mapped);
        readback.unmap();
        Ok(pixels)
    }
}

/// Encodes RGBA8 pixels as PNG.
pub fn encode_png(pixels: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let image = Rgba8Image {
        width,
        height,
        pixels: pixels.to_vec(),
    };
    Ok(hairbrush_core::export::texture::encode_png(&image)?)
}
