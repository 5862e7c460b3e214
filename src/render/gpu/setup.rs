//! The renderer's set-up: the model uploaded once, the pipelines and bind groups, and the
//! buffers every batch reuses.

use super::*;

impl GpuRenderer {
    /// Uploads the model (rest positions, skin joints and weights, triangles) once.
    pub fn new(ctx: GpuContext, model: &Model) -> Result<GpuRenderer> {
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
        let device = &ctx.device;
        let mesh = &model.mesh;
        // Interleaved vertices: position (3 f32), joints (4 u32), weights (4 f32).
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
            &ctx,
            "vertices",
            &vbytes,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        );
        let indices = buffer_init(
            &ctx,
            "indices",
            &ibytes,
            wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
        );

        let uniform_entry = |binding, dynamic, stage| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: stage,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: dynamic,
                min_binding_size: None,
            },
            count: None,
        };
        let tile_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("tile"),
            entries: &[uniform_entry(0, false, wgpu::ShaderStages::VERTEX)],
        });
        let bones_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("bones"),
            entries: &[uniform_entry(0, true, wgpu::ShaderStages::VERTEX)],
        });
        let storage = |binding, read_only| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let score_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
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
                storage(1, true),
                uniform_entry(2, false, wgpu::ShaderStages::COMPUTE),
                storage(3, false),
            ],
        });

        let depth_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("depth.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/depth.wgsl").into()),
        });
        let score_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("score.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../../shaders/score.wgsl").into()),
        });
        let draw_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("draw"),
            bind_group_layouts: &[Some(&tile_layout), Some(&bones_layout)],
            immediate_size: 0,
        });
        let attributes = [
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
        let make_draw = |cull: Option<wgpu::Face>| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("depth"),
                layout: Some(&draw_layout),
                vertex: wgpu::VertexState {
                    module: &depth_module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[Some(wgpu::VertexBufferLayout {
                        array_stride: 44,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &attributes,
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
                    module: &depth_module,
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
        };
        let draw = [make_draw(None), make_draw(Some(wgpu::Face::Back))];
        let score_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("score"),
                bind_group_layouts: &[Some(&score_layout)],
                immediate_size: 0,
            });
        let score = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("score"),
            layout: Some(&score_pipeline_layout),
            module: &score_module,
            entry_point: Some("cs_main"),
            compilation_options: Default::default(),
            cache: None,
        });

        let tile_uniform = buffer(
            device,
            "tile",
            32,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let tile_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("tile"),
            layout: &tile_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: tile_uniform.as_entire_binding(),
            }],
        });
        let params = buffer(
            device,
            "params",
            32,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let capacity = 64;
        let (bones, bones_group) = bone_buffer(device, &bones_layout, capacity);
        let observed = buffer(
            device,
            "observed",
            8,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let (sums, readback) = record_buffers(device, capacity);
        let queries = ctx.timestamps.then(|| {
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
        });
        Ok(GpuRenderer {
            rig: rig.clone(),
            map,
            globals: Vec::new(),
            draw,
            score,
            bones_layout,
            score_layout,
            vertices,
            indices,
            index_count: (mesh.triangles.len() * 3) as u32,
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

/// Maps a buffer the GPU wrote and copies it out.
pub(super) fn read_buffer(ctx: &GpuContext, b: &wgpu::Buffer) -> Result<Vec<u8>> {
    let slice = b.slice(..);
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
    let out = slice
        .get_mapped_range()
        .map_err(|e| anyhow!("GPU readback failed: {e}"))?
        .to_vec();
    b.unmap();
    Ok(out)
}
