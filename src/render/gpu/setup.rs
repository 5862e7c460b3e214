//! The renderer's set-up: the model uploaded once, the pipelines and bind groups, and the
//! buffers every batch reuses.

use super::*;
use crate::mesh::Mesh;

/// The bind-group layouts the pipelines are built on and the batches' bind groups are made
/// from: kept together because both the set-up and the later regrowth of buffers need them.
struct Layouts {
    /// The tile's projection (vertex stage).
    tile: wgpu::BindGroupLayout,
    /// One hypothesis' bone matrices, at a dynamic offset (vertex stage).
    bones: wgpu::BindGroupLayout,
    /// The atlas, the observed tile, the parameters and the records (compute stage).
    score: wgpu::BindGroupLayout,
}

impl GpuRenderer {
    /// Uploads the model (rest positions, skin joints and weights, triangles) once.
    pub fn new(ctx: GpuContext, model: &Model) -> Result<GpuRenderer> {
        let (rig, map) = check_rig(model)?;
        let (vertices, indices) = upload_mesh(&ctx, &model.mesh, rig);
        let device = &ctx.device;
        let layouts = create_layouts(device);
        let draw = create_draw_pipelines(device, &layouts);
        let score = create_score_pipeline(device, &layouts.score);
        let (tile_uniform, tile_group) = tile_buffer(device, &layouts.tile);
        let params = uniform_buffer(device, "params", 32);
        let capacity = 64;
        let (bones, bones_group) = bone_buffer(device, &layouts.bones, capacity);
        let observed = observed_buffer(device, 8);
        let (sums, readback) = record_buffers(device, capacity);
        let queries = ctx.timestamps.then(|| create_pass_timers(device));
        Ok(GpuRenderer {
            rig: rig.clone(),
            map,
            globals: Vec::new(),
            draw,
            score,
            bones_layout: layouts.bones,
            score_layout: layouts.score,
            vertices,
            indices,
            index_count: (model.mesh.triangles.len() * 3) as u32,
            tile_uniform,
            tile_group,
            bones,
            bones_group,
            bone_bytes: Vec::new(),
            capacity,
            params,
            observed,
            observed_pixels: 0,
            observed_host: Vec::new(),
            sums,
            readback,
            atlas: None,
            timings: GpuTimings::default(),
            queries,
            ctx,
        })
    }
}

/// The model's rig and the map from poses to its bones.
///
/// note: checked before anything goes to the GPU, because the shader's bone array has a fixed
/// size and a larger skeleton would silently lose its last bones.
fn check_rig(model: &Model) -> Result<(&Rig, PoseMap)> {
    model.validate().context("model to render")?;
    let Some(rig) = &model.rig else {
        bail!("the model to render has no rig");
    };
    let map = PoseMap::new(&rig.skeleton)?;
    if rig.skeleton.len() > BONES {
        bail!(
            "the GPU renderer takes at most {BONES} bones, the skeleton has {}",
            rig.skeleton.len()
        );
    }
    Ok((rig, map))
}

/// The vertex and index buffers: interleaved vertices (position 3 f32, joints 4 u32, weights
/// 4 f32, 44 bytes) and the triangles' u32 indices.
///
/// note: interleaved so that one vertex buffer feeds the skinning shader; the layout must match
/// `VERTEX_ATTRIBUTES` and `depth.wgsl`.
fn upload_mesh(ctx: &GpuContext, mesh: &Mesh, rig: &Rig) -> (wgpu::Buffer, wgpu::Buffer) {
    let mut vbytes = Vec::with_capacity(mesh.positions.len() * 44);
    for (i, p) in mesh.positions.iter().enumerate() {
        vbytes.extend(bytes_of_f32(&[p.x, p.y, p.z]));
        for k in 0..MAX_INFLUENCES {
            vbytes.extend((rig.skin.joints[i][k] as u32).to_le_bytes());
        }
        vbytes.extend(bytes_of_f32(&rig.skin.weights[i]));
    }
    let ibytes: Vec<u8> = mesh
        .triangles
        .iter()
        .flat_map(|t| t.iter().flat_map(|i| i.to_le_bytes()))
        .collect();
    let vertices = buffer_init(
        ctx,
        "vertices",
        &vbytes,
        wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
    );
    let indices = buffer_init(
        ctx,
        "indices",
        &ibytes,
        wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
    );
    (vertices, indices)
}

/// A uniform-buffer entry of a bind-group layout.
fn uniform_entry(
    binding: u32,
    dynamic: bool,
    stage: wgpu::ShaderStages,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: stage,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: dynamic,
            min_binding_size: None,
        },
        count: None,
    }
}

/// A storage-buffer entry of the scoring pass's layout.
fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// The three bind-group layouts.
///
/// note: the bones have their own group with a dynamic offset so that one bind group serves
/// every hypothesis of a batch: each draw only moves the offset.
fn create_layouts(device: &wgpu::Device) -> Layouts {
    let tile = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("tile"),
        entries: &[uniform_entry(0, false, wgpu::ShaderStages::VERTEX)],
    });
    let bones = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("bones"),
        entries: &[uniform_entry(0, true, wgpu::ShaderStages::VERTEX)],
    });
    let score = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("score"),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Uint,
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                count: None,
            },
            storage_entry(1, true),
            uniform_entry(2, false, wgpu::ShaderStages::COMPUTE),
            storage_entry(3, false),
        ],
    });
    Layouts { tile, bones, score }
}

/// Where the skinning shader finds a vertex's position, joints and weights in the interleaved
/// buffer `upload_mesh` writes.
const VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 3] = [
    wgpu::VertexAttribute {
        format: wgpu::VertexFormat::Float32x3,
        offset: 0,
        shader_location: 0,
    },
    wgpu::VertexAttribute {
        format: wgpu::VertexFormat::Uint32x4,
        offset: 12,
        shader_location: 1,
    },
    wgpu::VertexAttribute {
        format: wgpu::VertexFormat::Float32x4,
        offset: 28,
        shader_location: 2,
    },
];

/// The depth pipelines: without culling (index 0) and culling back faces (index 1), as
/// `View::culls_backfaces` picks.
///
/// note: two pipelines because the cull mode is fixed in a pipeline; both share one shader
/// module and one layout.
fn create_draw_pipelines(device: &wgpu::Device, layouts: &Layouts) -> [wgpu::RenderPipeline; 2] {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("depth.wgsl"),
        source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/depth.wgsl").into()),
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("draw"),
        bind_group_layouts: &[Some(&layouts.tile), Some(&layouts.bones)],
        immediate_size: 0,
    });
    [None, Some(wgpu::Face::Back)].map(|cull| create_draw_pipeline(device, &layout, &module, cull))
}

/// One depth pipeline: the skinned triangles, depth-tested, their linear depth written as f32
/// bits into the R32Uint atlas.
///
/// note: an R32Uint colour target because GL refuses R32Float ones; the depth attachment only
/// orders the triangles.
fn create_draw_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::PipelineLayout,
    module: &wgpu::ShaderModule,
    cull: Option<wgpu::Face>,
) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("depth"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: 44,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &VERTEX_ATTRIBUTES,
            })],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: cull,
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: wgpu::TextureFormat::R32Uint,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}

/// The scoring pipeline: one workgroup per tile compares it with the observed tile and reduces
/// the sums.
///
/// note: reduced on the GPU so that only one small record per hypothesis comes back.
fn create_score_pipeline(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("score.wgsl"),
        source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/score.wgsl").into()),
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("score"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("score"),
        layout: Some(&pipeline_layout),
        module: &module,
        entry_point: Some("cs_main"),
        compilation_options: Default::default(),
        cache: None,
    })
}

/// The tile's projection uniform and its bind group.
fn tile_buffer(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
) -> (wgpu::Buffer, wgpu::BindGroup) {
    let b = uniform_buffer(device, "tile", 32);
    let g = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("tile"),
        layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: b.as_entire_binding(),
        }],
    });
    (b, g)
}

/// A uniform buffer the host rewrites (`COPY_DST`).
fn uniform_buffer(device: &wgpu::Device, label: &str, size: u64) -> wgpu::Buffer {
    buffer(
        device,
        label,
        size,
        wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    )
}

/// The observed tile's buffer: `size` bytes of (depth bits, class) pairs.
///
/// note: made again, larger, when a larger observation arrives, hence its own function.
pub(super) fn observed_buffer(device: &wgpu::Device, size: u64) -> wgpu::Buffer {
    buffer(
        device,
        "observed",
        size,
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    )
}

/// The timestamp queries (render begin/end, score begin/end) and the buffer they resolve to.
///
/// note: only where the adapter has timestamp queries; the times then ride back behind the
/// records, so timing costs no extra readback.
fn create_pass_timers(device: &wgpu::Device) -> (wgpu::QuerySet, wgpu::Buffer) {
    (
        device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("pass times"),
            ty: wgpu::QueryType::Timestamp,
            count: 4,
        }),
        buffer(
            device,
            "pass times",
            32,
            wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
        ),
    )
}

pub(super) fn bytes_of_f32(v: &[f32]) -> impl Iterator<Item = u8> + '_ {
    v.iter().flat_map(|x| x.to_le_bytes())
}

pub(super) fn buffer(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16).div_ceil(16) * 16,
        usage,
        mapped_at_creation: false,
    })
}

pub(super) fn buffer_init(
    ctx: &GpuContext,
    label: &str,
    bytes: &[u8],
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    let b = buffer(&ctx.device, label, bytes.len() as u64, usage);
    ctx.queue.write_buffer(&b, 0, bytes);
    b
}

pub(super) fn bone_buffer(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    capacity: u32,
) -> (wgpu::Buffer, wgpu::BindGroup) {
    let b = buffer(
        device,
        "bones",
        capacity as u64 * BONE_STRIDE,
        wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    );
    let g = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("bones"),
        layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &b,
                offset: 0,
                size: wgpu::BufferSize::new((BONES * 64) as u64),
            }),
        }],
    });
    (b, g)
}

pub(super) fn record_buffers(device: &wgpu::Device, capacity: u32) -> (wgpu::Buffer, wgpu::Buffer) {
    let bytes = capacity as u64 * SUMS_BYTES;
    (
        buffer(
            device,
            "sums",
            bytes,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        ),
        buffer(
            device,
            "sums readback",
            bytes + 32,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        ),
    )
}

/// Maps `slice` for reading and waits until it is mapped, that is until the GPU finished the
/// work that writes it.
///
/// note: apart from the copy out, so that the scoring can wait only after the caller's
/// overlapped work and read the records in place.
pub(super) fn wait_mapped(ctx: &GpuContext, slice: wgpu::BufferSlice) -> Result<()> {
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| anyhow!("GPU wait failed: {e}"))?;
    rx.recv()
        .map_err(|_| anyhow!("GPU readback was dropped"))?
        .map_err(|e| anyhow!("GPU readback failed: {e}"))?;
    Ok(())
}

/// Maps a buffer the GPU wrote and copies it out.
pub(super) fn read_buffer(ctx: &GpuContext, b: &wgpu::Buffer) -> Result<Vec<u8>> {
    let slice = b.slice(..);
    wait_mapped(ctx, slice)?;
    let out = slice
        .get_mapped_range()
        .map_err(|e| anyhow!("GPU readback failed: {e}"))?
        .to_vec();
    b.unmap();
    Ok(out)
}
