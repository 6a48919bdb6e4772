//! The headless GPU context: instance (no display), adapter (no surface), device, both pipelines, the
//! unit meshes, the GENIMA stripe texture, per-size render targets and per-frame readback slots, all
//! created once and reused. Readback copies rows padded to 256 bytes
//! (`COPY_BYTES_PER_ROW_ALIGNMENT`) and strips the padding; every wait is bounded by a timeout.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use image::{RgbImage, RgbaImage};
use nalgebra::{Isometry3, Matrix3, Matrix4};
use wgpu::util::DeviceExt;

use super::geometry::{GeometryFrame, GeometryJob, MAX_LABEL};
use super::mesh::{MeshKind, MeshRange, MeshSet, TriangleMesh, Vertex};
use super::scene::{push_instances, Light, MeshId, MeshInstance, Scene};
use super::skeleton::{build_skeleton, ArmSide, ArmSkeleton, SkeletonOptions, SkeletonPart};
use super::tile::{overlay, TileOrder};
use super::{clip_from_camera, linear_depth, Camera, DepthImage, RenderError, Result};

/// Default bound on any wait for the GPU.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30);

const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Skeleton images are antialiased with 4× MSAA.
const MSAA_SAMPLES: u32 = 4;
/// Skeleton frames kept in flight by [`RenderContext::render_skeleton_batch`].
const FRAMES_IN_FLIGHT: usize = 3;
/// Render-target sizes kept alive at once.
const TARGET_CACHE: usize = 4;
/// GENIMA stripe texture: 256×256, stripes 24 px wide starting every 48 px, up to x = 216.
const STRIPE_SIZE: u32 = 256;

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct SkeletonInstance {
    clip_from_mesh: [[f32; 4]; 4],
    colour: [f32; 4],
    params: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ShadedInstance {
    camera_from_mesh: [[f32; 4]; 4],
    normal_matrix: [[f32; 4]; 3],
    colour: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GeometryInstance {
    clip_from_mesh: [[f32; 4]; 4],
    camera_from_mesh: [[f32; 4]; 4],
    normal_matrix: [[f32; 4]; 3],
    label: [u32; 4],
}

/// The geometry pass's colour target: normal xyz and the label, per pixel.
const GEOMETRY_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuLight {
    position: [f32; 4],
    intensity: [f32; 4],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameUniform {
    clip_from_camera: [[f32; 4]; 4],
    ambient: [f32; 4],
    light_count: [u32; 4],
    lights: [GpuLight; Scene::MAX_LIGHTS],
}

/// The stripe texture's value at column `x`: 255 inside a stripe, 0 elsewhere.
pub(crate) fn stripe_texel(x: u32) -> u8 {
    if x < 216 && (x % 48) < 24 {
        255
    } else {
        0
    }
}

fn columns(m: &Matrix4<f64>) -> [[f32; 4]; 4] {
    let mut out = [[0.0f32; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = m[(r, c)] as f32;
        }
    }
    out
}

fn rgba(colour: [u8; 3]) -> [f32; 4] {
    [
        f32::from(colour[0]) / 255.0,
        f32::from(colour[1]) / 255.0,
        f32::from(colour[2]) / 255.0,
        1.0,
    ]
}

fn padded_row_bytes(width: u32) -> u32 {
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    (width * 4).div_ceil(align) * align
}

/// Copy `height` rows of `width` 4-byte texels out of a buffer whose rows are `padded` bytes long.
pub(crate) fn unpad_rows(data: &[u8], width: u32, height: u32, padded: u32) -> Vec<u8> {
    let row = (width * 4) as usize;
    let mut out = Vec::with_capacity(row * height as usize);
    for y in 0..height as usize {
        let start = y * padded as usize;
        out.extend_from_slice(&data[start..start + row]);
    }
    out
}

/// `camera` placed by the TCP of the arm it is mounted on (unchanged when it is not mounted).
pub fn place(camera: &Camera, arms: &[ArmSkeleton]) -> Result<Camera> {
    let Some(m) = &camera.mount else {
        return Ok(camera.clone());
    };
    let side = match m.arm.as_str() {
        "left" => ArmSide::Left,
        "right" => ArmSide::Right,
        other => {
            return Err(RenderError::Geometry {
                what: format!("camera {:?} mount", camera.name),
                reason: format!("arm {other:?}: \"left\" or \"right\" expected"),
            })
        }
    };
    let Some(arm) = arms.iter().find(|a| a.side == side) else {
        return Err(RenderError::Geometry {
            what: format!("camera {:?}", camera.name),
            reason: format!(
                "mounted on the {} arm, which the frame does not hold",
                m.arm
            ),
        });
    };
    Ok(camera.placed(&arm.tcp))
}

/// What one skeleton frame shows: one camera, or four cameras tiled 2×2.
#[derive(Debug, Clone, Copy)]
pub enum SkeletonView<'a> {
    /// One camera: an image of exactly its size.
    Single(&'a Camera),
    /// Four cameras of one size tiled 2×2 (quadrant q shows `cameras[order.0[q]]`).
    Tiled(&'a [Camera], TileOrder),
}

/// One skeleton frame of a batch.
#[derive(Debug, Clone, Copy)]
pub struct SkeletonFrame<'a> {
    /// Camera(s).
    pub view: SkeletonView<'a>,
    /// Arms to draw.
    pub arms: &'a [ArmSkeleton],
}

/// Per-call inputs of the unlit (skeleton) pass.
struct UnlitJob<'a> {
    view: SkeletonView<'a>,
    parts: Vec<SkeletonPart>,
    background: [u8; 3],
}

/// The output of the shaded mode.
#[derive(Debug, Clone)]
pub struct ShadedFrame {
    /// Colour image.
    pub rgb: RgbImage,
    /// Camera-frame z in metres, 0.0 where nothing was drawn.
    pub depth: DepthImage,
}

struct SkeletonTargets {
    size: (u32, u32),
    msaa_colour: wgpu::TextureView,
    msaa_depth: wgpu::TextureView,
    resolve: wgpu::Texture,
    resolve_view: wgpu::TextureView,
}

struct ShadedTargets {
    size: (u32, u32),
    colour: wgpu::Texture,
    colour_view: wgpu::TextureView,
    depth: wgpu::Texture,
    depth_view: wgpu::TextureView,
}

#[derive(Default)]
struct Slot {
    instances: Option<wgpu::Buffer>,
    readback: Option<wgpu::Buffer>,
}

struct Draw {
    viewport: [u32; 4],
    /// (mesh, first instance, instance count), one entry per mesh drawn
    ranges: Vec<(u32, u32, u32)>,
}

/// Serial number of the next context: a [`MeshId`] is valid in its own context only.
static NEXT_CONTEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

/// Instances sorted by mesh, as (mesh, first, count) runs.
fn runs(meshes: &[u32]) -> Vec<(u32, u32, u32)> {
    let mut out: Vec<(u32, u32, u32)> = Vec::new();
    for (i, &m) in meshes.iter().enumerate() {
        match out.last_mut() {
            Some(run) if run.0 == m => run.2 += 1,
            _ => out.push((m, i as u32, 1)),
        }
    }
    out
}

struct Pending {
    slot: usize,
    submission: wgpu::SubmissionIndex,
    receiver: mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
    width: u32,
    height: u32,
    padded: u32,
}

/// Headless renderer: create once, render many frames.
pub struct RenderContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    skeleton_pipeline: wgpu::RenderPipeline,
    shaded_pipeline: wgpu::RenderPipeline,
    stripes_bind_group: wgpu::BindGroup,
    shaded_bind_group: wgpu::BindGroup,
    frame_uniform: wgpu::Buffer,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    /// Every mesh (unit meshes first), CPU side: the GPU buffers are rebuilt when meshes are added.
    meshes: MeshSet,
    meshes_dirty: bool,
    ranges: Vec<MeshRange>,
    /// This context's serial number (see [`MeshId`]).
    id: u64,
    /// Meshes added under a key ([`RenderContext::add_mesh_once`]).
    mesh_keys: std::collections::HashMap<String, MeshId>,
    skeleton_targets: Vec<SkeletonTargets>,
    shaded_targets: Option<ShadedTargets>,
    slots: Vec<Slot>,
    shaded_slot: Slot,
    geometry_pipeline: wgpu::RenderPipeline,
    geometry_targets: Vec<ShadedTargets>,
    geometry_slots: Vec<Slot>,
    timeout: Duration,
}

/// A submitted geometry frame.
struct GeometryPending {
    slot: usize,
    submission: wgpu::SubmissionIndex,
    receiver: mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
    camera: Camera,
    /// Row pitch of the label/normal plane and of the depth plane, bytes.
    padded: (u32, u32),
}

impl RenderContext {
    /// Create the context on the adapter chosen by wgpu: backends from `WGPU_BACKEND` (default: all
    /// native backends), power preference from `WGPU_POWER_PREF` (default: high performance). On a
    /// machine without a GPU this is lavapipe (software Vulkan, `mesa-vulkan-drivers`).
    pub fn new() -> Result<Self> {
        let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let adapter =
            pollster::block_on(
                instance.request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::from_env()
                        .unwrap_or(wgpu::PowerPreference::HighPerformance),
                    force_fallback_adapter: false,
                    compatible_surface: None,
                    ..Default::default()
                }),
            )
            .map_err(|err| RenderError::NoAdapter {
                backends: format!("{backends:?}"),
                detail: err.to_string(),
            })?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("ropa render"),
            required_features: wgpu::Features::empty(),
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|source| RenderError::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        Ok(Self::build(device, queue, info))
    }

    fn build(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Self {
        let meshes = MeshSet::build();
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("unit mesh vertices"),
            contents: bytemuck::cast_slice(&meshes.vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("unit mesh indices"),
            contents: bytemuck::cast_slice(&meshes.indices),
            usage: wgpu::BufferUsages::INDEX,
        });

        // GENIMA stripe texture
        let stripes = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("stripes"),
            size: wgpu::Extent3d {
                width: STRIPE_SIZE,
                height: STRIPE_SIZE,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let texels: Vec<u8> = (0..STRIPE_SIZE * STRIPE_SIZE)
            .map(|i| stripe_texel(i % STRIPE_SIZE))
            .collect();
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &stripes,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            &texels,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(STRIPE_SIZE),
                rows_per_image: Some(STRIPE_SIZE),
            },
            wgpu::Extent3d {
                width: STRIPE_SIZE,
                height: STRIPE_SIZE,
                depth_or_array_layers: 1,
            },
        );
        let stripes_view = stripes.create_view(&wgpu::TextureViewDescriptor::default());
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("stripes"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            address_mode_w: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let stripes_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("stripes"),
            entries: &[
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
            ],
        });
        let stripes_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("stripes"),
            layout: &stripes_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&stripes_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&sampler),
                },
            ],
        });

        let frame_uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame uniform"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let shaded_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("frame"),
            layout: &frame_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: frame_uniform.as_entire_binding(),
            }],
        });

        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        };
        let skeleton_instance_attrs = wgpu::vertex_attr_array![
            2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
            6 => Float32x4, 7 => Float32x4
        ];
        let shaded_instance_attrs = wgpu::vertex_attr_array![
            2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
            6 => Float32x4, 7 => Float32x4, 8 => Float32x4, 9 => Float32x4
        ];

        let skeleton_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("skeleton.wgsl"),
            source: wgpu::ShaderSource::Wgsl(super::SKELETON_WGSL.into()),
        });
        let shaded_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("shaded.wgsl"),
            source: wgpu::ShaderSource::Wgsl(super::SHADED_WGSL.into()),
        });
        let depth_state = wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Greater), // reversed-z
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        let pipeline = |label: &str,
                        module: &wgpu::ShaderModule,
                        layout: &wgpu::BindGroupLayout,
                        instance_layout: wgpu::VertexBufferLayout<'_>,
                        cull_mode: Option<wgpu::Face>,
                        samples: u32| {
            let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(label),
                bind_group_layouts: &[Some(layout)],
                immediate_size: 0,
            });
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[Some(vertex_layout.clone()), Some(instance_layout)],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    front_face: wgpu::FrontFace::Ccw,
                    cull_mode,
                    ..Default::default()
                },
                depth_stencil: Some(depth_state.clone()),
                multisample: wgpu::MultisampleState {
                    count: samples,
                    mask: !0,
                    alpha_to_coverage_enabled: false,
                },
                fragment: Some(wgpu::FragmentState {
                    module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: COLOUR_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let skeleton_pipeline = pipeline(
            "skeleton",
            &skeleton_module,
            &stripes_layout,
            wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<SkeletonInstance>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &skeleton_instance_attrs,
            },
            Some(wgpu::Face::Back),
            MSAA_SAMPLES,
        );
        // planes are two-sided: no culling in the shaded mode
        let shaded_pipeline = pipeline(
            "shaded",
            &shaded_module,
            &frame_layout,
            wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<ShadedInstance>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &shaded_instance_attrs,
            },
            None,
            1,
        );

        let geometry_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("geometry.wgsl"),
            source: wgpu::ShaderSource::Wgsl(super::GEOMETRY_WGSL.into()),
        });
        let geometry_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("geometry"),
            bind_group_layouts: &[],
            immediate_size: 0,
        });
        let geometry_instance_attrs = wgpu::vertex_attr_array![
            2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4,
            6 => Float32x4, 7 => Float32x4, 8 => Float32x4, 9 => Float32x4,
            10 => Float32x4, 11 => Float32x4, 12 => Float32x4, 13 => Uint32x4
        ];
        let geometry_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("geometry"),
            layout: Some(&geometry_layout),
            vertex: wgpu::VertexState {
                module: &geometry_module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[
                    Some(vertex_layout.clone()),
                    Some(wgpu::VertexBufferLayout {
                        array_stride: std::mem::size_of::<GeometryInstance>() as u64,
                        step_mode: wgpu::VertexStepMode::Instance,
                        attributes: &geometry_instance_attrs,
                    }),
                ],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                front_face: wgpu::FrontFace::Ccw,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(depth_state.clone()),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &geometry_module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: GEOMETRY_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });

        Self {
            device,
            queue,
            info,
            skeleton_pipeline,
            shaded_pipeline,
            stripes_bind_group,
            shaded_bind_group,
            frame_uniform,
            vertices,
            indices,
            ranges: meshes.ranges.clone(),
            meshes,
            meshes_dirty: false,
            mesh_keys: std::collections::HashMap::new(),
            id: NEXT_CONTEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            skeleton_targets: Vec::new(),
            shaded_targets: None,
            slots: (0..FRAMES_IN_FLIGHT).map(|_| Slot::default()).collect(),
            shaded_slot: Slot::default(),
            geometry_pipeline,
            geometry_targets: Vec::new(),
            geometry_slots: (0..FRAMES_IN_FLIGHT).map(|_| Slot::default()).collect(),
            timeout: DEFAULT_TIMEOUT,
        }
    }

    /// Bound every wait for the GPU by `timeout` (default [`DEFAULT_TIMEOUT`]).
    pub fn with_timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// This context's serial number: [`MeshId`]s (and what holds them) belong to one context.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// The adapter in use (name, backend, device type: `Cpu` for lavapipe).
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Add a triangle mesh (in its own frame, metres) for [`super::Shape::Mesh`]; `what` names it in
    /// errors. The mesh stays for the context's lifetime.
    pub fn add_mesh(&mut self, mesh: &TriangleMesh, what: &str) -> Result<MeshId> {
        mesh.validate(what)?;
        let index = self.meshes.push(mesh);
        self.ranges = self.meshes.ranges.clone();
        self.meshes_dirty = true;
        Ok(MeshId {
            context: self.id,
            index,
        })
    }

    /// [`RenderContext::add_mesh`] once per `key` (e.g. a mesh file's path and part): a later call with
    /// the same key returns the first call's mesh without adding it again.
    /// `mesh` is called only when the key is new.
    pub fn add_mesh_once(
        &mut self,
        key: &str,
        mesh: impl FnOnce() -> TriangleMesh,
    ) -> Result<MeshId> {
        if let Some(id) = self.mesh_keys.get(key) {
            return Ok(*id);
        }
        let id = self.add_mesh(&mesh(), key)?;
        self.mesh_keys.insert(key.to_string(), id);
        Ok(id)
    }

    /// Rebuild the GPU vertex and index buffers after meshes were added.
    fn upload_meshes(&mut self) {
        if !self.meshes_dirty {
            return;
        }
        self.vertices = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh vertices"),
                contents: bytemuck::cast_slice(&self.meshes.vertices),
                usage: wgpu::BufferUsages::VERTEX,
            });
        self.indices = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh indices"),
                contents: bytemuck::cast_slice(&self.meshes.indices),
                usage: wgpu::BufferUsages::INDEX,
            });
        self.meshes_dirty = false;
    }

    fn check_size(&self, width: u32, height: u32) -> Result<()> {
        let max = self.device.limits().max_texture_dimension_2d;
        if width == 0 || height == 0 || width > max || height > max {
            return Err(RenderError::CameraSize { width, height, max });
        }
        Ok(())
    }

    /// Skeleton image of `arms` seen by `camera`: RGB of exactly the camera's size.
    pub fn render_skeleton(
        &mut self,
        camera: &Camera,
        arms: &[ArmSkeleton],
        options: &SkeletonOptions,
    ) -> Result<RgbImage> {
        Ok(rgba_to_rgb(
            &self.render_skeleton_rgba(camera, arms, options)?,
        ))
    }

    /// Like [`Self::render_skeleton`], with the pixel coverage (0 = background only) in alpha.
    pub fn render_skeleton_rgba(
        &mut self,
        camera: &Camera,
        arms: &[ArmSkeleton],
        options: &SkeletonOptions,
    ) -> Result<RgbaImage> {
        let frame = SkeletonFrame {
            view: SkeletonView::Single(camera),
            arms,
        };
        let pending = self.submit_skeleton(0, &frame, options)?;
        self.finish(pending)
    }

    /// Unlit, antialiased render of arbitrary parts (the skeleton pipeline without the skeleton
    /// builder): RGBA with the coverage in alpha. Build parts with [`super::skeleton_parts`] to
    /// customise a skeleton, or from plain primitives.
    pub fn render_parts(
        &mut self,
        camera: &Camera,
        parts: &[SkeletonPart],
        background: [u8; 3],
    ) -> Result<RgbaImage> {
        let job = UnlitJob {
            view: SkeletonView::Single(camera),
            parts: parts.to_vec(),
            background,
        };
        let pending = self.submit_unlit(0, &job)?;
        self.finish(pending)
    }

    /// Four cameras of one size rendered in one pass into a 2W×2H image, quadrant `q` showing
    /// `cameras[order.0[q]]` (the same layout as [`super::tile_2x2`]).
    pub fn render_skeleton_tiled(
        &mut self,
        cameras: &[Camera],
        arms: &[ArmSkeleton],
        options: &SkeletonOptions,
        order: TileOrder,
    ) -> Result<RgbImage> {
        let frame = SkeletonFrame {
            view: SkeletonView::Tiled(cameras, order),
            arms,
        };
        let pending = self.submit_skeleton(0, &frame, options)?;
        Ok(rgba_to_rgb(&self.finish(pending)?))
    }

    /// The skeleton blended over `source` with opacity `alpha` (see [`super::overlay`]).
    pub fn render_skeleton_overlay(
        &mut self,
        camera: &Camera,
        arms: &[ArmSkeleton],
        options: &SkeletonOptions,
        source: &RgbImage,
        alpha: f64,
    ) -> Result<RgbImage> {
        let skeleton = self.render_skeleton_rgba(camera, arms, options)?;
        overlay(&skeleton, options.background, source, alpha)
    }

    /// Render many skeleton frames, keeping up to three in flight (encode frame i+1 while the GPU
    /// draws frame i); images come back in order.
    pub fn render_skeleton_batch(
        &mut self,
        frames: &[SkeletonFrame<'_>],
        options: &SkeletonOptions,
    ) -> Result<Vec<RgbImage>> {
        let mut out = Vec::with_capacity(frames.len());
        let mut in_flight: std::collections::VecDeque<Pending> = Default::default();
        for (i, frame) in frames.iter().enumerate() {
            if in_flight.len() == FRAMES_IN_FLIGHT {
                if let Some(p) = in_flight.pop_front() {
                    out.push(rgba_to_rgb(&self.finish(p)?));
                }
            }
            in_flight.push_back(self.submit_skeleton(i % FRAMES_IN_FLIGHT, frame, options)?);
        }
        while let Some(p) = in_flight.pop_front() {
            out.push(rgba_to_rgb(&self.finish(p)?));
        }
        Ok(out)
    }

    fn skeleton_targets(&mut self, size: (u32, u32)) -> usize {
        if let Some(i) = self.skeleton_targets.iter().position(|t| t.size == size) {
            return i;
        }
        if self.skeleton_targets.len() >= TARGET_CACHE {
            self.skeleton_targets.remove(0);
        }
        let extent = wgpu::Extent3d {
            width: size.0,
            height: size.1,
            depth_or_array_layers: 1,
        };
        let texture = |label, samples, format, usage| {
            self.device.create_texture(&wgpu::TextureDescriptor {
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
        let view = |t: &wgpu::Texture| t.create_view(&wgpu::TextureViewDescriptor::default());
        let msaa_colour = texture(
            "skeleton msaa colour",
            MSAA_SAMPLES,
            COLOUR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let msaa_depth = texture(
            "skeleton msaa depth",
            MSAA_SAMPLES,
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let resolve = texture(
            "skeleton resolve",
            1,
            COLOUR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        self.skeleton_targets.push(SkeletonTargets {
            size,
            msaa_colour: view(&msaa_colour),
            msaa_depth: view(&msaa_depth),
            resolve_view: view(&resolve),
            resolve,
        });
        self.skeleton_targets.len() - 1
    }

    fn submit_skeleton(
        &mut self,
        slot: usize,
        frame: &SkeletonFrame<'_>,
        options: &SkeletonOptions,
    ) -> Result<Pending> {
        // a camera mounted on an arm (a wrist camera) sees from where that arm's TCP is
        let placed: Vec<Camera>;
        let view = match frame.view {
            SkeletonView::Single(c) if c.mount.is_some() => {
                placed = vec![place(c, frame.arms)?];
                SkeletonView::Single(&placed[0])
            }
            SkeletonView::Tiled(cs, order) if cs.iter().any(|c| c.mount.is_some()) => {
                placed = cs
                    .iter()
                    .map(|c| place(c, frame.arms))
                    .collect::<Result<_>>()?;
                SkeletonView::Tiled(&placed, order)
            }
            v => v,
        };
        let job = UnlitJob {
            view,
            parts: build_skeleton(frame.arms, options)?,
            background: options.background,
        };
        self.submit_unlit(slot, &job)
    }

    /// Validate, build instances for every view, encode the pass and the readback copy, submit.
    fn submit_unlit(&mut self, slot: usize, job: &UnlitJob<'_>) -> Result<Pending> {
        // views: (camera, viewport offset)
        let views: Vec<(&Camera, (u32, u32))> = match job.view {
            SkeletonView::Single(camera) => vec![(camera, (0, 0))],
            SkeletonView::Tiled(cameras, order) => {
                order.validate()?;
                if cameras.len() != 4 {
                    return Err(RenderError::Tiling {
                        what: format!("need 4 cameras, got {}", cameras.len()),
                    });
                }
                let size = (cameras[0].width, cameras[0].height);
                for (i, c) in cameras.iter().enumerate() {
                    if (c.width, c.height) != size {
                        return Err(RenderError::Tiling {
                            what: format!(
                                "camera {i} is {}x{}, camera 0 is {}x{}",
                                c.width, c.height, size.0, size.1
                            ),
                        });
                    }
                }
                order
                    .0
                    .iter()
                    .enumerate()
                    .map(|(q, &view)| (&cameras[view], TileOrder::offset(q, size.0, size.1)))
                    .collect()
            }
        };
        let tiles = if views.len() == 4 { 2 } else { 1 };
        let (tw, th) = (views[0].0.width, views[0].0.height);
        let (width, height) = (tw.saturating_mul(tiles), th.saturating_mul(tiles));
        for (camera, _) in &views {
            camera.validate()?;
        }
        self.check_size(width, height)?;

        let mut meshes: Vec<MeshInstance> = Vec::with_capacity(job.parts.len() + 8);
        for (i, part) in job.parts.iter().enumerate() {
            push_instances(i, &part.primitive, part.textured, self.id, &mut meshes)?;
        }
        meshes.sort_by_key(|m| m.mesh);
        self.upload_meshes();
        let order: Vec<u32> = meshes.iter().map(|m| m.mesh).collect();
        let mut instances = Vec::with_capacity(meshes.len() * views.len());
        let mut draws = Vec::with_capacity(views.len());
        for (camera, (x0, y0)) in &views {
            let clip_from_world =
                clip_from_camera(camera) * camera.world_from_camera.inverse().to_homogeneous();
            let first = instances.len() as u32;
            for m in &meshes {
                instances.push(SkeletonInstance {
                    clip_from_mesh: columns(&(clip_from_world * m.world_from_mesh)),
                    colour: rgba(m.colour),
                    params: [if m.textured { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0],
                });
            }
            draws.push(Draw {
                viewport: [*x0, *y0, tw, th],
                ranges: runs(&order)
                    .into_iter()
                    .map(|(m, f, c)| (m, f + first, c))
                    .collect(),
            });
        }

        let padded = padded_row_bytes(width);
        let readback_size = u64::from(padded) * u64::from(height);
        let instance_bytes: &[u8] = bytemuck::cast_slice(&instances);
        let instance_buffer = ensure_buffer(
            &self.device,
            &mut self.slots[slot].instances,
            instance_bytes.len().max(16) as u64,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            "skeleton instances",
        );
        let readback = ensure_buffer(
            &self.device,
            &mut self.slots[slot].readback,
            readback_size,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            "skeleton readback",
        );
        if !instance_bytes.is_empty() {
            self.queue.write_buffer(&instance_buffer, 0, instance_bytes);
        }
        let t = self.skeleton_targets((width, height));
        let targets = &self.skeleton_targets[t];
        let bg = job.background;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("skeleton"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("skeleton"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &targets.msaa_colour,
                    depth_slice: None,
                    resolve_target: Some(&targets.resolve_view),
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: f64::from(bg[0]) / 255.0,
                            g: f64::from(bg[1]) / 255.0,
                            b: f64::from(bg[2]) / 255.0,
                            a: 0.0,
                        }),
                        store: wgpu::StoreOp::Discard,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.msaa_depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.skeleton_pipeline);
            pass.set_bind_group(0, &self.stripes_bind_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_vertex_buffer(1, instance_buffer.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            for draw in &draws {
                let [x, y, w, h] = draw.viewport;
                pass.set_viewport(x as f32, y as f32, w as f32, h as f32, 0.0, 1.0);
                pass.set_scissor_rect(x, y, w, h);
                for &(mesh, first, count) in &draw.ranges {
                    let r = self.ranges[mesh as usize];
                    pass.draw_indexed(
                        r.first_index..r.first_index + r.index_count,
                        r.base_vertex,
                        first..first + count,
                    );
                }
            }
        }
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &targets.resolve,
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
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        let submission = self.queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, 0..readback_size, move |result| {
            let _ = sender.send(result);
        });
        Ok(Pending {
            slot,
            submission,
            receiver,
            width,
            height,
            padded,
        })
    }

    /// Wait (bounded) for a submitted frame's readback and return its RGBA pixels.
    fn finish(&mut self, pending: Pending) -> Result<RgbaImage> {
        let Some(buffer) = self.slots[pending.slot].readback.clone() else {
            return Err(RenderError::Map("readback buffer missing".into()));
        };
        let size = u64::from(pending.padded) * u64::from(pending.height);
        self.wait_mapped(&pending.submission, &pending.receiver, "skeleton frame")?;
        let pixels = {
            let view = buffer
                .get_mapped_range(0..size)
                .map_err(|e| RenderError::Map(e.to_string()))?;
            unpad_rows(&view, pending.width, pending.height, pending.padded)
        };
        buffer.unmap();
        RgbaImage::from_raw(pending.width, pending.height, pixels)
            .ok_or_else(|| RenderError::Map("readback has the wrong size".into()))
    }

    fn wait_mapped(
        &self,
        submission: &wgpu::SubmissionIndex,
        receiver: &mpsc::Receiver<std::result::Result<(), wgpu::BufferAsyncError>>,
        what: &'static str,
    ) -> Result<()> {
        let deadline = Instant::now() + self.timeout;
        let timeout = || RenderError::Timeout {
            what,
            seconds: self.timeout.as_secs_f64(),
        };
        match self.device.poll(wgpu::PollType::Wait {
            submission_index: Some(submission.clone()),
            timeout: Some(self.timeout),
        }) {
            Ok(_) => {}
            Err(wgpu::PollError::Timeout) => return Err(timeout()),
            Err(e) => {
                return Err(RenderError::Poll {
                    what,
                    detail: e.to_string(),
                })
            }
        }
        loop {
            match receiver.try_recv() {
                Ok(Ok(())) => return Ok(()),
                Ok(Err(e)) => return Err(RenderError::Map(e.to_string())),
                Err(mpsc::TryRecvError::Disconnected) => {
                    return Err(RenderError::Map("map callback dropped".into()))
                }
                Err(mpsc::TryRecvError::Empty) => {
                    if Instant::now() > deadline {
                        return Err(timeout());
                    }
                    self.device
                        .poll(wgpu::PollType::Poll)
                        .map_err(|e| RenderError::Poll {
                            what,
                            detail: e.to_string(),
                        })?;
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
        }
    }

    /// Lambert-shaded image and metric depth (camera z, metres; 0.0 = background) of `scene` seen by
    /// `camera`. Not antialiased, so that each depth value is the surface at the pixel centre.
    pub fn render_scene(&mut self, camera: &Camera, scene: &Scene) -> Result<ShadedFrame> {
        camera.validate()?;
        let (width, height) = (camera.width, camera.height);
        self.check_size(width, height)?;
        if scene.lights.len() > Scene::MAX_LIGHTS {
            return Err(RenderError::TooManyLights {
                count: scene.lights.len(),
                max: Scene::MAX_LIGHTS,
            });
        }
        let mut meshes = Vec::with_capacity(scene.primitives.len());
        for (i, p) in scene.primitives.iter().enumerate() {
            push_instances(i, p, false, self.id, &mut meshes)?;
        }
        for m in &mut meshes {
            if m.mesh == MeshKind::Sphere as u32 {
                m.mesh = MeshKind::SphereFine as u32;
            }
        }
        meshes.sort_by_key(|m| m.mesh);
        self.upload_meshes();
        let camera_from_world: Isometry3<f64> = camera.world_from_camera.inverse();
        let camera_from_world_h = camera_from_world.to_homogeneous();
        let mut instances = Vec::with_capacity(meshes.len());
        for m in &meshes {
            let camera_from_mesh = camera_from_world_h * m.world_from_mesh;
            instances.push(ShadedInstance {
                camera_from_mesh: columns(&camera_from_mesh),
                normal_matrix: normal_matrix(&camera_from_mesh, m.mesh)?,
                colour: rgba(m.colour),
            });
        }
        let ranges = runs(&meshes.iter().map(|m| m.mesh).collect::<Vec<_>>());
        let mut lights = [GpuLight {
            position: [0.0; 4],
            intensity: [0.0; 4],
        }; Scene::MAX_LIGHTS];
        for (i, light) in scene.lights.iter().enumerate() {
            let (position, intensity) = match light {
                Light::Directional {
                    direction_in_world,
                    intensity,
                } => {
                    let to_light = -(camera_from_world.rotation * direction_in_world);
                    ([to_light.x, to_light.y, to_light.z, 0.0], intensity)
                }
                Light::Point {
                    position_in_world,
                    intensity,
                } => {
                    let p = camera_from_world * nalgebra::Point3::from(*position_in_world);
                    ([p.x, p.y, p.z, 1.0], intensity)
                }
            };
            if position
                .iter()
                .chain(intensity.iter())
                .any(|v| !v.is_finite())
            {
                return Err(RenderError::Geometry {
                    what: format!("light {i}"),
                    reason: "not finite".into(),
                });
            }
            lights[i] = GpuLight {
                position: position.map(|v| v as f32),
                intensity: [
                    intensity[0] as f32,
                    intensity[1] as f32,
                    intensity[2] as f32,
                    0.0,
                ],
            };
        }
        let uniform = FrameUniform {
            clip_from_camera: columns(&clip_from_camera(camera)),
            ambient: [
                scene.ambient[0] as f32,
                scene.ambient[1] as f32,
                scene.ambient[2] as f32,
                0.0,
            ],
            light_count: [scene.lights.len() as u32, 0, 0, 0],
            lights,
        };
        self.queue
            .write_buffer(&self.frame_uniform, 0, bytemuck::bytes_of(&uniform));

        let padded = padded_row_bytes(width);
        let plane_bytes = u64::from(padded) * u64::from(height);
        let instance_bytes: &[u8] = bytemuck::cast_slice(&instances);
        let instance_buffer = ensure_buffer(
            &self.device,
            &mut self.shaded_slot.instances,
            instance_bytes.len().max(16) as u64,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            "shaded instances",
        );
        let readback = ensure_buffer(
            &self.device,
            &mut self.shaded_slot.readback,
            2 * plane_bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            "shaded readback",
        );
        if !instance_bytes.is_empty() {
            self.queue.write_buffer(&instance_buffer, 0, instance_bytes);
        }
        if self.shaded_targets.as_ref().map(|t| t.size) != Some((width, height)) {
            self.shaded_targets = Some(self.create_shaded_targets(width, height));
        }
        let Some(targets) = self.shaded_targets.as_ref() else {
            return Err(RenderError::Map("shaded targets missing".into()));
        };
        let bg = scene.background;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("shaded"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("shaded"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &targets.colour_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: f64::from(bg[0]) / 255.0,
                            g: f64::from(bg[1]) / 255.0,
                            b: f64::from(bg[2]) / 255.0,
                            a: 0.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.shaded_pipeline);
            pass.set_bind_group(0, &self.shaded_bind_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_vertex_buffer(1, instance_buffer.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            for &(mesh, first, count) in &ranges {
                let r = self.ranges[mesh as usize];
                pass.draw_indexed(
                    r.first_index..r.first_index + r.index_count,
                    r.base_vertex,
                    first..first + count,
                );
            }
        }
        let extent = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        for (texture, aspect, offset) in [
            (&targets.colour, wgpu::TextureAspect::All, 0),
            (&targets.depth, wgpu::TextureAspect::DepthOnly, plane_bytes),
        ] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(padded),
                        rows_per_image: Some(height),
                    },
                },
                extent,
            );
        }
        let submission = self.queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, 0..2 * plane_bytes, move |result| {
            let _ = sender.send(result);
        });
        self.wait_mapped(&submission, &receiver, "shaded frame")?;
        let (colour, depth_raw) = {
            let view = readback
                .get_mapped_range(0..2 * plane_bytes)
                .map_err(|e| RenderError::Map(e.to_string()))?;
            let split = plane_bytes as usize;
            (
                unpad_rows(&view[..split], width, height, padded),
                unpad_rows(&view[split..], width, height, padded),
            )
        };
        readback.unmap();
        let rgba = RgbaImage::from_raw(width, height, colour)
            .ok_or_else(|| RenderError::Map("colour readback has the wrong size".into()))?;
        let depth: Vec<f32> = depth_raw
            .chunks_exact(4)
            .map(|b| {
                let d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                linear_depth(d, camera.near_m, camera.far_m).map_or(0.0, |z| z as f32)
            })
            .collect();
        let depth = DepthImage::from_raw(width, height, depth)
            .ok_or_else(|| RenderError::Map("depth readback has the wrong size".into()))?;
        Ok(ShadedFrame {
            rgb: rgba_to_rgb(&rgba),
            depth,
        })
    }

    /// Labels, depth and normals of `parts` seen by `camera` (see [`super::geometry`]).
    pub fn render_geometry(&mut self, job: GeometryJob<'_>) -> Result<GeometryFrame> {
        let pending = self.submit_geometry(0, &job)?;
        self.finish_geometry(pending)
    }

    /// Many geometry frames, up to three in flight; frames come back in order.
    pub fn render_geometry_batch(
        &mut self,
        jobs: &[GeometryJob<'_>],
    ) -> Result<Vec<GeometryFrame>> {
        let mut out = Vec::with_capacity(jobs.len());
        let mut in_flight: std::collections::VecDeque<GeometryPending> = Default::default();
        for (i, job) in jobs.iter().enumerate() {
            if in_flight.len() == FRAMES_IN_FLIGHT {
                if let Some(p) = in_flight.pop_front() {
                    out.push(self.finish_geometry(p)?);
                }
            }
            in_flight.push_back(self.submit_geometry(i % FRAMES_IN_FLIGHT, job)?);
        }
        while let Some(p) = in_flight.pop_front() {
            out.push(self.finish_geometry(p)?);
        }
        Ok(out)
    }

    fn geometry_target(&mut self, size: (u32, u32)) -> usize {
        if let Some(i) = self.geometry_targets.iter().position(|t| t.size == size) {
            return i;
        }
        if self.geometry_targets.len() >= TARGET_CACHE {
            self.geometry_targets.remove(0);
        }
        let t = self.create_targets(size.0, size.1, GEOMETRY_FORMAT, "geometry");
        self.geometry_targets.push(t);
        self.geometry_targets.len() - 1
    }

    fn submit_geometry(&mut self, slot: usize, job: &GeometryJob<'_>) -> Result<GeometryPending> {
        let camera = job.camera;
        camera.validate()?;
        let (width, height) = (camera.width, camera.height);
        self.check_size(width, height)?;
        let mut meshes: Vec<MeshInstance> = Vec::with_capacity(job.parts.len());
        let mut labels: Vec<u32> = Vec::with_capacity(job.parts.len());
        for (i, part) in job.parts.iter().enumerate() {
            if part.label == 0 || part.label > MAX_LABEL {
                return Err(RenderError::Geometry {
                    what: format!("geometry part {i}"),
                    reason: format!("label {} must be 1..={MAX_LABEL}", part.label),
                });
            }
            let before = meshes.len();
            push_instances(i, &part.primitive, false, self.id, &mut meshes)?;
            labels.extend(std::iter::repeat_n(part.label, meshes.len() - before));
        }
        let mut order: Vec<usize> = (0..meshes.len()).collect();
        order.sort_by_key(|&i| meshes[i].mesh);
        self.upload_meshes();
        let camera_from_world_h = camera.world_from_camera.inverse().to_homogeneous();
        let clip_from_world = clip_from_camera(camera) * camera_from_world_h;
        let mut instances = Vec::with_capacity(meshes.len());
        for &i in &order {
            let m = &meshes[i];
            let camera_from_mesh = camera_from_world_h * m.world_from_mesh;
            instances.push(GeometryInstance {
                clip_from_mesh: columns(&(clip_from_world * m.world_from_mesh)),
                camera_from_mesh: columns(&camera_from_mesh),
                normal_matrix: normal_matrix(&camera_from_mesh, m.mesh)?,
                label: [labels[i], 0, 0, 0],
            });
        }
        let ranges = runs(&order.iter().map(|&i| meshes[i].mesh).collect::<Vec<_>>());
        let padded_gn = (width * 16).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let padded_d = padded_row_bytes(width);
        let plane_gn = u64::from(padded_gn) * u64::from(height);
        let plane_d = u64::from(padded_d) * u64::from(height);
        let instance_bytes: &[u8] = bytemuck::cast_slice(&instances);
        let instance_buffer = ensure_buffer(
            &self.device,
            &mut self.geometry_slots[slot].instances,
            instance_bytes.len().max(16) as u64,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            "geometry instances",
        );
        let readback = ensure_buffer(
            &self.device,
            &mut self.geometry_slots[slot].readback,
            plane_gn + plane_d,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            "geometry readback",
        );
        if !instance_bytes.is_empty() {
            self.queue.write_buffer(&instance_buffer, 0, instance_bytes);
        }
        let t = self.geometry_target((width, height));
        let targets = &self.geometry_targets[t];
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("geometry"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("geometry"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &targets.colour_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &targets.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.geometry_pipeline);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_vertex_buffer(1, instance_buffer.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            for &(mesh, first, count) in &ranges {
                let r = self.ranges[mesh as usize];
                pass.draw_indexed(
                    r.first_index..r.first_index + r.index_count,
                    r.base_vertex,
                    first..first + count,
                );
            }
        }
        let extent = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        for (texture, aspect, offset, pitch) in [
            (&targets.colour, wgpu::TextureAspect::All, 0, padded_gn),
            (
                &targets.depth,
                wgpu::TextureAspect::DepthOnly,
                plane_gn,
                padded_d,
            ),
        ] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(pitch),
                        rows_per_image: Some(height),
                    },
                },
                extent,
            );
        }
        let submission = self.queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, 0..plane_gn + plane_d, move |result| {
            let _ = sender.send(result);
        });
        Ok(GeometryPending {
            slot,
            submission,
            receiver,
            camera: camera.clone(),
            padded: (padded_gn, padded_d),
        })
    }

    fn finish_geometry(&mut self, pending: GeometryPending) -> Result<GeometryFrame> {
        let Some(buffer) = self.geometry_slots[pending.slot].readback.clone() else {
            return Err(RenderError::Map("geometry readback buffer missing".into()));
        };
        let camera = &pending.camera;
        let (width, height) = (camera.width, camera.height);
        let (pitch_gn, pitch_d) = pending.padded;
        let plane_gn = u64::from(pitch_gn) * u64::from(height);
        let size = plane_gn + u64::from(pitch_d) * u64::from(height);
        self.wait_mapped(&pending.submission, &pending.receiver, "geometry frame")?;
        let n = (width as usize) * (height as usize);
        let mut frame = GeometryFrame {
            width,
            height,
            label: Vec::with_capacity(n),
            depth_m: Vec::with_capacity(n),
            normal: Vec::with_capacity(n),
        };
        {
            let view = buffer
                .get_mapped_range(0..size)
                .map_err(|e| RenderError::Map(e.to_string()))?;
            let f32_at =
                |b: &[u8], k: usize| f32::from_le_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
            for y in 0..height as usize {
                let row = &view[y * pitch_gn as usize..y * pitch_gn as usize + 16 * width as usize];
                let drow_start = plane_gn as usize + y * pitch_d as usize;
                let drow = &view[drow_start..drow_start + 4 * width as usize];
                for x in 0..width as usize {
                    let label = f32_at(row, 16 * x + 12);
                    let d = f32_at(drow, 4 * x);
                    let z = linear_depth(d, camera.near_m, camera.far_m);
                    if label >= 0.5 && z.is_some() {
                        frame.label.push(label.round() as u32);
                        frame.depth_m.push(z.map_or(0.0, |z| z as f32));
                        frame.normal.push([
                            f32_at(row, 16 * x),
                            f32_at(row, 16 * x + 4),
                            f32_at(row, 16 * x + 8),
                        ]);
                    } else {
                        frame.label.push(0);
                        frame.depth_m.push(0.0);
                        frame.normal.push([0.0; 3]);
                    }
                }
            }
        }
        buffer.unmap();
        Ok(frame)
    }

    fn create_targets(
        &self,
        width: u32,
        height: u32,
        colour_format: wgpu::TextureFormat,
        label: &str,
    ) -> ShadedTargets {
        let texture = |label: &str, format| {
            self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            })
        };
        let colour = texture(&format!("{label} colour"), colour_format);
        let depth = texture(&format!("{label} depth"), DEPTH_FORMAT);
        ShadedTargets {
            size: (width, height),
            colour_view: colour.create_view(&wgpu::TextureViewDescriptor::default()),
            depth_view: depth.create_view(&wgpu::TextureViewDescriptor::default()),
            colour,
            depth,
        }
    }

    fn create_shaded_targets(&self, width: u32, height: u32) -> ShadedTargets {
        self.create_targets(width, height, COLOUR_FORMAT, "shaded")
    }
}

/// The normal matrix (inverse transpose of the 3×3 part) of `camera_from_mesh`, as shader columns.
fn normal_matrix(camera_from_mesh: &Matrix4<f64>, mesh: u32) -> Result<[[f32; 4]; 3]> {
    let linear: Matrix3<f64> = camera_from_mesh.fixed_view::<3, 3>(0, 0).into();
    let normal = linear
        .try_inverse()
        .map(|inv| inv.transpose())
        .ok_or_else(|| RenderError::Geometry {
            what: format!("an instance of mesh {mesh}"),
            reason: "singular transform".into(),
        })?;
    let mut n = [[0.0f32; 4]; 3];
    for (c, col) in n.iter_mut().enumerate() {
        for r in 0..3 {
            col[r] = normal[(r, c)] as f32;
        }
    }
    Ok(n)
}

/// Return the slot's buffer, (re)creating it when it is missing or smaller than `size`.
fn ensure_buffer(
    device: &wgpu::Device,
    slot: &mut Option<wgpu::Buffer>,
    size: u64,
    usage: wgpu::BufferUsages,
    label: &str,
) -> wgpu::Buffer {
    if let Some(buffer) = slot {
        if buffer.size() >= size {
            return buffer.clone();
        }
    }
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.next_power_of_two().max(256),
        usage,
        mapped_at_creation: false,
    });
    *slot = Some(buffer.clone());
    buffer
}

fn rgba_to_rgb(image: &RgbaImage) -> RgbImage {
    let (w, h) = image.dimensions();
    let data: Vec<u8> = image
        .as_raw()
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    RgbImage::from_raw(w, h, data).unwrap_or_else(|| RgbImage::new(w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stripe_texture_matches_genima() {
        let on: Vec<u32> = (0..STRIPE_SIZE)
            .filter(|&x| stripe_texel(x) == 255)
            .collect();
        let mut expected = Vec::new();
        for start in [0, 48, 96, 144, 192] {
            expected.extend(start..start + 24);
        }
        assert_eq!(on, expected);
    }

    #[test]
    fn row_padding_is_256_bytes_and_unpadding_drops_it() {
        assert_eq!(padded_row_bytes(1), 256);
        assert_eq!(padded_row_bytes(64), 256);
        assert_eq!(padded_row_bytes(65), 512);
        assert_eq!(padded_row_bytes(100), 512);
        let (w, h, p) = (3u32, 2u32, 256u32);
        let mut data = vec![0xEEu8; (p * h) as usize];
        for y in 0..h {
            for b in 0..w * 4 {
                data[(y * p + b) as usize] = (y * 100 + b) as u8;
            }
        }
        let out = unpad_rows(&data, w, h, p);
        assert_eq!(out.len(), 24);
        assert_eq!(out[12], 100);
        assert!(!out.contains(&0xEE));
    }
}
