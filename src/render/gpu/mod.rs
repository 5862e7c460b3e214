//! The GPU path of the tracker's batch rendering and scoring (wgpu), as the method did with
//! OpenGL + CUDA (its section 5.1.3.4): the model is uploaded once; per batch only the
//! hypotheses' bone matrices go up; all hypotheses are rendered in one pass into a tile atlas
//! (one viewport per tile, the CPU renderer's zoomed projection, linear depth in mm); a compute
//! pass compares every tile with the observed tile and reduces the sums per tile on the GPU, so
//! only one small record per hypothesis comes back.
//!
//! Runs on any adapter wgpu finds (`WGPU_BACKEND=vulkan|gl` picks the backend), Mesa's software
//! lavapipe and llvmpipe included, so CI checks it without a GPU. Depth goes through an R32Uint
//! target as f32 bits (GL refuses R32Float colour targets).

use super::batch::EvalJoints;
use super::view::View;
use crate::body::human::{Pose, PoseMap};
use crate::body::skin::MAX_INFLUENCES;
use crate::body::{Model, Rig};
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Matrix4;
use std::time::Instant;

mod context;
mod setup;
pub use context::*;
use setup::*;

/// Observed pixel classes as the scoring shader reads them.
pub const CLASS_UNKNOWN: u32 = 0;
pub const CLASS_SUBJECT: u32 = 1;
pub const CLASS_BACKGROUND: u32 = 2;
pub const CLASS_FLOOR: u32 = 3;

/// Bones of the tracker skeleton: the shader's fixed array size.
const BONES: usize = 21;
/// Bytes of one hypothesis' bone matrices, padded to the dynamic-offset alignment.
const BONE_STRIDE: u64 = 1536;
/// Bytes of one record the scoring shader writes.
const SUMS_BYTES: u64 = 32;

/// What the hypotheses are compared with: the observed tile over `view` (depth in mm, 0 where
/// unknown, and the `CLASS_*` of each pixel, row-major) and the clamp of a difference (mm).
#[derive(Debug, Clone, Copy)]
pub struct ObservedTile<'a> {
    pub view: &'a View,
    pub depth_mm: &'a [f32],
    pub class: &'a [u32],
    pub clamp_mm: f32,
}

/// The depth comparison of one hypothesis, as the CPU's `compare_tile` sums it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TileSums {
    pub matched_mm: f64,
    pub matched: u32,
    pub rendered_only: u32,
    pub floor_mm: f64,
    pub observed_only: u32,
    pub rendered: u32,
}

impl TileSums {
    /// One record as `score.wgsl` writes it: six little-endian words, f32 or u32 in the
    /// fields' order.
    ///
    /// note: the shader sums in f32 (no f64 in WGSL); they widen here to the CPU's type.
    fn from_record(r: &[u8]) -> TileSums {
        let word =
            |k: usize| u32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
        TileSums {
            matched_mm: f32::from_bits(word(0)) as f64,
            matched: word(1),
            rendered_only: word(2),
            floor_mm: f32::from_bits(word(3)) as f64,
            observed_only: word(4),
            rendered: word(5),
        }
    }
}

/// Where the time of the batches went (seconds, summed over batches), measured on the host:
/// upload (forward kinematics and buffer writes), render (encoding and submitting both passes),
/// overlap (the caller's host work while the GPU runs, `score_batch_overlapped`), wait (until
/// the GPU finished, after that work), readback (mapping and copying the records out).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GpuTimings {
    pub batches: u64,
    pub hypotheses: u64,
    pub upload_s: f64,
    pub render_s: f64,
    pub overlap_s: f64,
    pub wait_s: f64,
    pub readback_s: f64,
    /// Measured on the GPU by timestamp queries, where the adapter has them: the render pass
    /// and the scoring pass (0 without them).
    pub gpu_render_s: f64,
    pub gpu_score_s: f64,
    pub gpu_timed: bool,
}

impl GpuTimings {
    /// Adds one batch of `n` hypotheses, from the instants that bound its stages: start,
    /// uploaded, submitted, the caller's work done, the GPU done, read back.
    fn add_batch(&mut self, n: usize, [t0, t1, t2, t2b, t3, t4]: [Instant; 6]) {
        self.batches += 1;
        self.hypotheses += n as u64;
        self.upload_s += (t1 - t0).as_secs_f64();
        self.render_s += (t2 - t1).as_secs_f64();
        self.overlap_s += (t2b - t2).as_secs_f64();
        self.wait_s += (t3 - t2b).as_secs_f64();
        self.readback_s += (t4 - t3).as_secs_f64();
    }

    /// Adds the GPU's own times of a batch: `ticks` holds the four resolved timestamps
    /// (render begin/end, score begin/end, u64 each), `period_s` the seconds of a tick.
    ///
    /// note: saturating, so that a pair out of order (a timestamp not written, or reset) adds
    /// nothing rather than a wrapped, huge time.
    fn add_pass_times(&mut self, ticks: &[u8], period_s: f64) {
        let tick = |k: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&ticks[8 * k..8 * k + 8]);
            u64::from_le_bytes(b)
        };
        self.gpu_timed = true;
        self.gpu_render_s += tick(1).saturating_sub(tick(0)) as f64 * period_s;
        self.gpu_score_s += tick(3).saturating_sub(tick(2)) as f64 * period_s;
    }
}

/// The atlas the hypotheses render into, sized for a tile and a batch.
struct Atlas {
    tile_w: u32,
    tile_h: u32,
    columns: u32,
    rows: u32,
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    score_group: Option<wgpu::BindGroup>,
}

impl Atlas {
    fn capacity(&self) -> u32 {
        self.columns * self.rows
    }
}

/// A rigged body on the GPU, rendered and scored under many poses at once.
pub struct GpuRenderer {
    ctx: GpuContext,
    rig: Rig,
    map: PoseMap,
    globals: Vec<Matrix4<f32>>,
    draw: [wgpu::RenderPipeline; 2],
    score: wgpu::ComputePipeline,
    bones_layout: wgpu::BindGroupLayout,
    score_layout: wgpu::BindGroupLayout,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    tile_uniform: wgpu::Buffer,
    tile_group: wgpu::BindGroup,
    bones: wgpu::Buffer,
    bones_group: wgpu::BindGroup,
    bone_bytes: Vec<u8>,
    /// Hypotheses the bone, record and readback buffers hold.
    capacity: u32,
    params: wgpu::Buffer,
    observed: wgpu::Buffer,
    observed_pixels: u32,
    /// The observation last uploaded (depth bits, class), so a frame's goes up once.
    observed_host: Vec<[u32; 2]>,
    sums: wgpu::Buffer,
    readback: wgpu::Buffer,
    atlas: Option<Atlas>,
    timings: GpuTimings,
    /// Timestamp queries (render begin/end, score begin/end) and where they resolve to.
    queries: Option<(wgpu::QuerySet, wgpu::Buffer)>,
}

/// The sizes `score_batch_overlapped` relies on: the observed tile's, and one record and one
/// joint set per pose.
///
/// # Panics
/// If a length does not match: a caller's bug, not the user's data.
fn check_batch_sizes(
    poses: &[Pose],
    observed: &ObservedTile,
    sums: &[TileSums],
    joints: &[EvalJoints],
) {
    let px = observed.view.pixels();
    assert_eq!(
        observed.depth_mm.len(),
        px,
        "observed depth size != tile pixels"
    );
    assert_eq!(
        observed.class.len(),
        px,
        "observed classes size != tile pixels"
    );
    assert_eq!(sums.len(), poses.len(), "one record per pose");
    assert_eq!(joints.len(), poses.len(), "one joint set per pose");
}

impl std::fmt::Debug for GpuRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuRenderer")
            .field("device", &self.ctx.describe())
            .field("triangles", &(self.index_count / 3))
            .finish()
    }
}

impl GpuRenderer {
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    pub fn timings(&self) -> GpuTimings {
        self.timings
    }

    /// The largest batch one pass renders for this view's tile.
    fn batch_limit(&self, view: &View) -> u32 {
        let cols = (self.ctx.max_texture / view.tile_w()).max(1);
        let rows = (self.ctx.max_texture / view.tile_h()).max(1);
        (cols * rows).min(1024)
    }

    /// Grows the per-hypothesis buffers and the atlas to hold `n` tiles of `view`'s size.
    fn prepare(&mut self, n: u32, view: &View) {
        let device = &self.ctx.device;
        if n > self.capacity {
            let cap = n.next_power_of_two();
            (self.bones, self.bones_group) = bone_buffer(device, &self.bones_layout, cap);
            (self.sums, self.readback) = record_buffers(device, cap);
            self.capacity = cap;
            if let Some(a) = &mut self.atlas {
                a.score_group = None;
            }
        }
        let fits = self.atlas.as_ref().is_some_and(|a| {
            a.tile_w == view.tile_w() && a.tile_h == view.tile_h() && a.capacity() >= n
        });
        if !fits {
            let (tw, th) = (view.tile_w(), view.tile_h());
            let max_cols = (self.ctx.max_texture / tw).max(1);
            let columns = ((n as f64).sqrt().ceil() as u32).clamp(1, max_cols);
            let rows = n.div_ceil(columns);
            let size = wgpu::Extent3d {
                width: columns * tw,
                height: rows * th,
                depth_or_array_layers: 1,
            };
            let color = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("atlas"),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::R32Uint,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                    | wgpu::TextureUsages::TEXTURE_BINDING
                    | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            });
            let depth = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("atlas depth"),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Depth32Float,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            });
            self.atlas = Some(Atlas {
                tile_w: tw,
                tile_h: th,
                columns,
                rows,
                color_view: color.create_view(&Default::default()),
                depth_view: depth.create_view(&Default::default()),
                color,
                score_group: None,
            });
        }
    }

    /// Forward kinematics of every pose, its skinning matrices into the bone buffer, and its
    /// evaluation joints into `joints` when given.
    fn upload_bones(&mut self, poses: &[Pose], mut joints: Option<&mut [EvalJoints]>) {
        self.bone_bytes.clear();
        self.bone_bytes
            .resize(poses.len() * BONE_STRIDE as usize, 0);
        for (i, pose) in poses.iter().enumerate() {
            self.map
                .globals_into(&self.rig.skeleton, pose, &mut self.globals);
            if let Some(j) = joints.as_deref_mut() {
                j[i] = self.map.eval_positions(&self.globals);
            }
            let at = i * BONE_STRIDE as usize;
            for (b, (g, ib)) in self.globals.iter().zip(&self.rig.inverse_bind).enumerate() {
                let m = g * ib;
                for (k, x) in m.as_slice().iter().enumerate() {
                    let o = at + (b * 16 + k) * 4;
                    self.bone_bytes[o..o + 4].copy_from_slice(&x.to_le_bytes());
                }
            }
        }
        self.ctx
            .queue
            .write_buffer(&self.bones, 0, &self.bone_bytes);
    }

    fn upload_tile(&self, view: &View) {
        let k = view.tile_intrinsics();
        let v = [
            k.fx as f32,
            k.fy as f32,
            k.cx as f32,
            k.cy as f32,
            view.tile_w() as f32,
            view.tile_h() as f32,
            view.near_mm(),
            view.far_mm(),
        ];
        let bytes: Vec<u8> = bytes_of_f32(&v).collect();
        self.ctx.queue.write_buffer(&self.tile_uniform, 0, &bytes);
    }

    /// Records the render pass of `n` hypotheses (bones already uploaded) into `encoder`.
    fn encode_draw(&self, encoder: &mut wgpu::CommandEncoder, n: u32, view: &View, timed: bool) {
        let atlas = self.atlas.as_ref().expect("atlas prepared");
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("hypotheses"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &atlas.color_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &atlas.depth_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: self.queries.as_ref().filter(|_| timed).map(|(q, _)| {
                wgpu::RenderPassTimestampWrites {
                    query_set: q,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }
            }),
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.draw[view.culls_backfaces() as usize]);
        pass.set_bind_group(0, &self.tile_group, &[]);
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        let (tw, th) = (atlas.tile_w, atlas.tile_h);
        for i in 0..n {
            let (x, y) = ((i % atlas.columns) * tw, (i / atlas.columns) * th);
            pass.set_viewport(x as f32, y as f32, tw as f32, th as f32, 0.0, 1.0);
            pass.set_scissor_rect(x, y, tw, th);
            pass.set_bind_group(1, &self.bones_group, &[(i as u64 * BONE_STRIDE) as u32]);
            pass.draw_indexed(0..self.index_count, 0, 0..1);
        }
    }

    /// Renders each pose's depth (mm, 0 = background) into `out`: `poses.len()` tiles of
    /// `view.pixels()` values, row-major, as the CPU `BatchRenderer` lays them out.
    ///
    /// # Panics
    /// If `out.len() != poses.len() * view.pixels()`.
    pub fn render_depth_batch(
        &mut self,
        poses: &[Pose],
        view: &View,
        out: &mut [f32],
    ) -> Result<()> {
        let px = view.pixels();
        assert_eq!(
            out.len(),
            poses.len() * px,
            "depth buffer size != poses x tile pixels"
        );
        let limit = self.batch_limit(view) as usize;
        for (chunk, tiles) in poses.chunks(limit).zip(out.chunks_mut(limit * px)) {
            let n = chunk.len() as u32;
            self.prepare(n, view);
            self.upload_bones(chunk, None);
            self.upload_tile(view);
            let atlas = self.atlas.as_ref().expect("atlas prepared");
            let (width, height) = (atlas.columns * atlas.tile_w, atlas.rows * atlas.tile_h);
            let row_bytes = (width * 4).div_ceil(256) * 256;
            let staging = buffer(
                &self.ctx.device,
                "atlas readback",
                row_bytes as u64 * height as u64,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            );
            let mut encoder =
                self.ctx
                    .device
                    .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some("depth"),
                    });
            self.encode_draw(&mut encoder, n, view, false);
            let atlas = self.atlas.as_ref().expect("atlas prepared");
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &atlas.color,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &staging,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(row_bytes),
                        rows_per_image: Some(height),
                    },
                },
                wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
            );
            self.ctx.queue.submit([encoder.finish()]);
            let bytes = read_buffer(&self.ctx, &staging)?;
            let (tw, th, cols) = (
                atlas.tile_w as usize,
                atlas.tile_h as usize,
                atlas.columns as usize,
            );
            for (i, tile) in tiles.chunks_mut(px).enumerate() {
                let (x0, y0) = ((i % cols) * tw, (i / cols) * th);
                for y in 0..th {
                    for x in 0..tw {
                        let o = (y0 + y) * row_bytes as usize + (x0 + x) * 4;
                        let bits = u32::from_le_bytes([
                            bytes[o],
                            bytes[o + 1],
                            bytes[o + 2],
                            bytes[o + 3],
                        ]);
                        tile[y * tw + x] = f32::from_bits(bits);
                    }
                }
            }
        }
        Ok(())
    }

    /// Renders every pose and compares it with the observed tile: `sums[i]` and `joints[i]`
    /// (the pose's evaluation joints, camera frame, mm) for every `poses[i]`.
    ///
    /// # Panics
    /// If the lengths do not match.
    pub fn score_batch(
        &mut self,
        poses: &[Pose],
        observed: &ObservedTile,
        sums: &mut [TileSums],
        joints: &mut [EvalJoints],
    ) -> Result<()> {
        self.score_batch_overlapped(poses, observed, sums, joints, &mut |_, _| {})
    }

    /// [`score_batch`](Self::score_batch), handing each chunk's joints to `while_rendering`
    /// (with the chunk's range of `poses`) once its passes are submitted and before waiting for
    /// the GPU: the host's share of the objective (the joint terms need only the joints) runs
    /// while the GPU renders and scores.
    ///
    /// # Panics
    /// If the lengths do not match.
    pub fn score_batch_overlapped(
        &mut self,
        poses: &[Pose],
        observed: &ObservedTile,
        sums: &mut [TileSums],
        joints: &mut [EvalJoints],
        while_rendering: &mut dyn FnMut(std::ops::Range<usize>, &[EvalJoints]),
    ) -> Result<()> {
        check_batch_sizes(poses, observed, sums, joints);
        if poses.is_empty() {
            return Ok(());
        }
        self.upload_observation(observed.depth_mm, observed.class);
        let limit = self.batch_limit(observed.view) as usize;
        let mut done = 0;
        for chunk in poses.chunks(limit) {
            let range = done..done + chunk.len();
            let t0 = Instant::now();
            self.stage_chunk(chunk, &mut joints[range.clone()], observed);
            let t1 = Instant::now();
            let bytes = self.submit_scoring(chunk.len() as u32, observed.view);
            let t2 = Instant::now();
            while_rendering(range.clone(), &joints[range.clone()]);
            let t2b = Instant::now();
            wait_mapped(&self.ctx, self.readback.slice(..bytes))?;
            let t3 = Instant::now();
            self.read_records(&mut sums[range.clone()], bytes)?;
            let t4 = Instant::now();
            self.timings
                .add_batch(chunk.len(), [t0, t1, t2, t2b, t3, t4]);
            done = range.end;
        }
        Ok(())
    }

    /// Everything a chunk's passes read: the atlas and buffers grown to fit, the bones (and
    /// the chunk's evaluation joints into `joints`), the tile's projection, the scoring
    /// parameters, and the scoring bind group.
    ///
    /// note: the bind group is made again only where `prepare` or `upload_observation` replaced
    /// a buffer or the atlas it names; otherwise the previous chunk's serves.
    fn stage_chunk(&mut self, chunk: &[Pose], joints: &mut [EvalJoints], observed: &ObservedTile) {
        let (view, n) = (observed.view, chunk.len() as u32);
        self.prepare(n, view);
        self.upload_bones(chunk, Some(joints));
        self.upload_tile(view);
        let atlas = self.atlas.as_ref().expect("atlas prepared");
        let p = [
            view.tile_w(),
            view.tile_h(),
            atlas.columns,
            n,
            observed.clamp_mm.to_bits(),
            0,
            0,
            0,
        ];
        let pbytes: Vec<u8> = p.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.ctx.queue.write_buffer(&self.params, 0, &pbytes);
        if self.atlas.as_ref().is_some_and(|a| a.score_group.is_none()) {
            let group = self.score_group();
            if let Some(a) = &mut self.atlas {
                a.score_group = Some(group);
            }
        }
    }

    /// Encodes and submits a chunk of `n` staged hypotheses: the render pass, the scoring pass,
    /// and the copy of the records (and of the pass times, where timed) into the readback
    /// buffer. Returns how many bytes of it to read back.
    ///
    /// note: one submission, and no wait, so that the caller's host work overlaps the GPU's.
    fn submit_scoring(&self, n: u32, view: &View) -> u64 {
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("score"),
            });
        self.encode_draw(&mut encoder, n, view, true);
        self.encode_score(&mut encoder, n);
        let records = n as u64 * SUMS_BYTES;
        encoder.copy_buffer_to_buffer(&self.sums, 0, &self.readback, 0, records);
        let mut bytes = records;
        if let Some((q, resolved)) = &self.queries {
            // The four timestamps ride back behind the records.
            encoder.resolve_query_set(q, 0..4, resolved, 0);
            encoder.copy_buffer_to_buffer(resolved, 0, &self.readback, records, 32);
            bytes += 32;
        }
        self.ctx.queue.submit([encoder.finish()]);
        bytes
    }

    /// Records the scoring pass of `n` rendered tiles into `encoder`: one workgroup per tile.
    fn encode_score(&self, encoder: &mut wgpu::CommandEncoder, n: u32) {
        let atlas = self.atlas.as_ref().expect("atlas prepared");
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("score"),
            timestamp_writes: self.queries.as_ref().map(|(q, _)| {
                wgpu::ComputePassTimestampWrites {
                    query_set: q,
                    beginning_of_pass_write_index: Some(2),
                    end_of_pass_write_index: Some(3),
                }
            }),
        });
        pass.set_pipeline(&self.score);
        pass.set_bind_group(0, atlas.score_group.as_ref(), &[]);
        pass.dispatch_workgroups(n, 1, 1);
    }

    /// Copies the chunk's records out of the mapped readback buffer (its first `bytes`) into
    /// `sums`, adds the pass times where timed, and unmaps the buffer.
    ///
    /// note: the records and the pass times share one mapping, so that one wait serves both.
    fn read_records(&mut self, sums: &mut [TileSums], bytes: u64) -> Result<()> {
        let slice = self.readback.slice(..bytes);
        {
            let data = slice
                .get_mapped_range()
                .map_err(|e| anyhow!("GPU readback failed: {e}"))?;
            for (s, r) in sums.iter_mut().zip(data.chunks_exact(SUMS_BYTES as usize)) {
                *s = TileSums::from_record(r);
            }
        }
        if self.queries.is_some() {
            let data = slice
                .get_mapped_range()
                .map_err(|e| anyhow!("GPU readback failed: {e}"))?;
            let period_s = self.ctx.queue.get_timestamp_period() as f64 * 1e-9;
            let times = &data[sums.len() * SUMS_BYTES as usize..];
            self.timings.add_pass_times(times, period_s);
        }
        self.readback.unmap();
        Ok(())
    }

    /// Uploads the observed tile unless it is the one already there (once a frame).
    fn upload_observation(&mut self, depth: &[f32], class: &[u32]) {
        let same = self.observed_host.len() == depth.len()
            && self
                .observed_host
                .iter()
                .zip(depth.iter().zip(class))
                .all(|(h, (d, c))| h[0] == d.to_bits() && h[1] == *c);
        if same {
            return;
        }
        self.observed_host.clear();
        self.observed_host
            .extend(depth.iter().zip(class).map(|(d, c)| [d.to_bits(), *c]));
        let bytes: Vec<u8> = self
            .observed_host
            .iter()
            .flat_map(|[d, c]| d.to_le_bytes().into_iter().chain(c.to_le_bytes()))
            .collect();
        if self.observed_pixels < depth.len() as u32 || self.observed.size() < bytes.len() as u64 {
            self.observed = observed_buffer(&self.ctx.device, bytes.len() as u64);
            self.observed_pixels = depth.len() as u32;
            if let Some(a) = &mut self.atlas {
                a.score_group = None;
            }
        }
        self.ctx.queue.write_buffer(&self.observed, 0, &bytes);
    }

    fn score_group(&self) -> wgpu::BindGroup {
        let atlas = self.atlas.as_ref().expect("atlas prepared");
        self.ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("score"),
                layout: &self.score_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&atlas.color_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: self.observed.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: self.params.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: self.sums.as_entire_binding(),
                    },
                ],
            })
    }

    /// The evaluation joints of one pose (forward kinematics on the host).
    pub fn joints(&mut self, pose: &Pose) -> EvalJoints {
        self.map
            .globals_into(&self.rig.skeleton, pose, &mut self.globals);
        self.map.eval_positions(&self.globals)
    }
}
