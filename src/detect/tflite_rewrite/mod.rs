//! MediaPipe's BlazePose models as shipped cannot be loaded by tract: their weights are stored as
//! fp16 behind DEQUANTIZE, some of them sparse behind DENSIFY, and the detector upsamples with
//! DEPTH_TO_SPACE. All three are constant or layout work, so the rewrite folds the weights into
//! plain fp32 constants and spells DEPTH_TO_SPACE as reshape-transpose-reshape, which leaves a
//! graph of ops tract implements and computes the same numbers.

use anyhow::{Context, Result, bail, ensure};
use tract_tflite::tflite::{self, BuiltinOperator, TensorType};

mod write;
use write::write_graph;

/// One tensor of the graph, its constant data (if any) already dense and owned.
#[derive(Clone, Debug)]
struct TensorDef {
    name: String,
    shape: Vec<i32>,
    dtype: TensorType,
    data: Option<Vec<u8>>,
    sparsity: Option<Sparsity>,
}

/// TFLite's sparse storage: per traversal level either a dense run or CSR segments/indices.
#[derive(Clone, Debug)]
struct Sparsity {
    traversal_order: Vec<usize>,
    levels: Vec<Level>,
}

#[derive(Clone, Debug)]
enum Level {
    Dense(usize),
    Csr {
        segments: Vec<usize>,
        indices: Vec<usize>,
    },
}

/// The builtin options of the ops these models use; anything else is refused by name.
#[derive(Clone, Debug)]
enum Options {
    None,
    Conv2D {
        padding: tflite::Padding,
        stride: (i32, i32),
        act: tflite::ActivationFunctionType,
        dilation: (i32, i32),
    },
    Depthwise {
        padding: tflite::Padding,
        stride: (i32, i32),
        multiplier: i32,
        act: tflite::ActivationFunctionType,
        dilation: (i32, i32),
    },
    Pool2D {
        padding: tflite::Padding,
        stride: (i32, i32),
        filter: (i32, i32),
        act: tflite::ActivationFunctionType,
    },
    Add {
        act: tflite::ActivationFunctionType,
    },
    Concat {
        axis: i32,
        act: tflite::ActivationFunctionType,
    },
    ResizeBilinear {
        align_corners: bool,
        half_pixel_centers: bool,
    },
    Reshape {
        new_shape: Option<Vec<i32>>,
    },
    Pad,
    Transpose,
    DepthToSpace {
        block: i32,
    },
}

#[derive(Clone, Debug)]
struct OpDef {
    code: BuiltinOperator,
    version: i32,
    inputs: Vec<i32>,
    outputs: Vec<i32>,
    options: Options,
}

#[derive(Clone, Debug)]
struct Graph {
    tensors: Vec<TensorDef>,
    ops: Vec<OpDef>,
    inputs: Vec<i32>,
    outputs: Vec<i32>,
    description: Option<String>,
}

/// What the rewrite changed, for the install log and the tests.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RewriteStats {
    pub ops_in: usize,
    pub ops_out: usize,
    pub densified: usize,
    pub dequantized: usize,
    pub depth_to_space: usize,
}

/// Rewrites a TFLite flatbuffer into the fp32 form tract loads (see the module note).
pub fn rewrite_tflite(bytes: &[u8]) -> Result<(Vec<u8>, RewriteStats)> {
    let mut graph = read_graph(bytes)?;
    let mut stats = RewriteStats {
        ops_in: graph.ops.len(),
        ..Default::default()
    };
    fold_constants(&mut graph, &mut stats)?;
    expand_depth_to_space(&mut graph, &mut stats)?;
    compact_tensors(&mut graph);
    stats.ops_out = graph.ops.len();
    Ok((write_graph(&graph), stats))
}

fn opcode_of(code: &tflite::OperatorCode) -> BuiltinOperator {
    // note: codes above 127 live only in `builtin_code`; the deprecated i8 then holds a sentinel.
    let deprecated = code.deprecated_builtin_code() as i32;
    if deprecated == BuiltinOperator::PLACEHOLDER_FOR_GREATER_OP_CODES.0 {
        code.builtin_code()
    } else {
        BuiltinOperator(deprecated.max(code.builtin_code().0))
    }
}

/// A flatbuffer list of tensor indices (absent: empty).
fn list(v: Option<flatbuffers::Vector<i32>>) -> Vec<i32> {
    v.map(|v| v.iter().collect()).unwrap_or_default()
}

fn read_graph(bytes: &[u8]) -> Result<Graph> {
    let model = tflite::root_as_model(bytes).context("not a TFLite flatbuffer")?;
    let subgraphs = model.subgraphs().context("the model has no subgraphs")?;
    ensure!(
        subgraphs.len() == 1,
        "expected one subgraph, found {}",
        subgraphs.len()
    );
    let sub = subgraphs.get(0);
    let buffers = model.buffers().context("the model has no buffers")?;
    let codes = model
        .operator_codes()
        .context("the model has no operator codes")?;
    let mut tensors = Vec::new();
    for t in sub.tensors().context("the subgraph has no tensors")?.iter() {
        let shape: Vec<i32> = t.shape().map(|s| s.iter().collect()).unwrap_or_default();
        let data = match t.buffer() as usize {
            0 => None,
            ix if ix < buffers.len() => buffers
                .get(ix)
                .data()
                .map(|d| d.bytes().to_vec())
                .filter(|d| !d.is_empty()),
            ix => bail!(
                "tensor {:?} names buffer {ix} of {}",
                t.name(),
                buffers.len()
            ),
        };
        if let Some(q) = t.quantization()
            && q.scale().is_some_and(|s| !s.is_empty())
        {
            bail!(
                "tensor {:?} is quantized; only fp16 and fp32 weights are supported",
                t.name()
            );
        }
        let sparsity = t
            .sparsity()
            .map(read_sparsity)
            .transpose()
            .with_context(|| format!("tensor {:?}", t.name()))?;
        tensors.push(TensorDef {
            name: t.name().unwrap_or("").to_string(),
            shape,
            dtype: t.type_(),
            data,
            sparsity,
        });
    }
    let mut ops = Vec::new();
    for op in sub
        .operators()
        .context("the subgraph has no operators")?
        .iter()
    {
        let ix = op.opcode_index() as usize;
        ensure!(
            ix < codes.len(),
            "an operator names opcode {ix} of {}",
            codes.len()
        );
        let oc = codes.get(ix);
        let code = opcode_of(&oc);
        let options = read_options(&op, code)?;
        let def = OpDef {
            code,
            version: oc.version(),
            inputs: list(op.inputs()),
            outputs: list(op.outputs()),
            options,
        };
        for &t in def.inputs.iter().chain(&def.outputs) {
            ensure!(
                t >= -1 && (t as i64) < tensors.len() as i64,
                "operator {:?} names tensor {t}",
                code.variant_name()
            );
        }
        ops.push(def);
    }
    Ok(Graph {
        tensors,
        ops,
        inputs: list(sub.inputs()),
        outputs: list(sub.outputs()),
        description: model.description().map(str::to_string),
    })
}

fn read_sparsity(sp: tflite::SparsityParameters) -> Result<Sparsity> {
    if sp.block_map().is_some_and(|b| !b.is_empty()) {
        bail!("block-sparse weights are not supported");
    }
    let traversal_order: Vec<usize> = sp
        .traversal_order()
        .context("sparse tensor without traversal order")?
        .iter()
        .map(|d| d as usize)
        .collect();
    let mut levels = Vec::new();
    for dim in sp
        .dim_metadata()
        .context("sparse tensor without dimension metadata")?
        .iter()
    {
        levels.push(match dim.format() {
            tflite::DimensionType::DENSE => Level::Dense(dim.dense_size().max(0) as usize),
            tflite::DimensionType::SPARSE_CSR => Level::Csr {
                segments: index_vector(&dim, true)?,
                indices: index_vector(&dim, false)?,
            },
            other => bail!("unknown sparse dimension format {}", other.0),
        });
    }
    ensure!(
        levels.len() == traversal_order.len(),
        "sparsity: {} levels for {} dims",
        levels.len(),
        traversal_order.len()
    );
    Ok(Sparsity {
        traversal_order,
        levels,
    })
}

fn index_vector(dim: &tflite::DimensionMetadata, segments: bool) -> Result<Vec<usize>> {
    use tflite::SparseIndexVector as V;
    let kind = if segments {
        dim.array_segments_type()
    } else {
        dim.array_indices_type()
    };
    let values: Option<Vec<usize>> = match (kind, segments) {
        (V::Int32Vector, true) => dim
            .array_segments_as_int_32_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(|x| x.max(0) as usize).collect()),
        (V::Uint16Vector, true) => dim
            .array_segments_as_uint_16_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(usize::from).collect()),
        (V::Uint8Vector, true) => dim
            .array_segments_as_uint_8_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(usize::from).collect()),
        (V::Int32Vector, false) => dim
            .array_indices_as_int_32_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(|x| x.max(0) as usize).collect()),
        (V::Uint16Vector, false) => dim
            .array_indices_as_uint_16_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(usize::from).collect()),
        (V::Uint8Vector, false) => dim
            .array_indices_as_uint_8_vector()
            .and_then(|v| v.values())
            .map(|v| v.iter().map(usize::from).collect()),
        _ => None,
    };
    values.with_context(|| {
        format!(
            "a CSR dimension without {}",
            if segments { "segments" } else { "indices" }
        )
    })
}

fn read_options(op: &tflite::Operator, code: BuiltinOperator) -> Result<Options> {
    let name = code.variant_name().unwrap_or("?");
    let missing = || format!("{name} without its options");
    Ok(match code {
        BuiltinOperator::CONV_2D => {
            let o = op
                .builtin_options_as_conv_2_doptions()
                .with_context(missing)?;
            Options::Conv2D {
                padding: o.padding(),
                stride: (o.stride_w(), o.stride_h()),
                act: o.fused_activation_function(),
                dilation: (o.dilation_w_factor(), o.dilation_h_factor()),
            }
        }
        BuiltinOperator::DEPTHWISE_CONV_2D => {
            let o = op
                .builtin_options_as_depthwise_conv_2_doptions()
                .with_context(missing)?;
            Options::Depthwise {
                padding: o.padding(),
                stride: (o.stride_w(), o.stride_h()),
                multiplier: o.depth_multiplier(),
                act: o.fused_activation_function(),
                dilation: (o.dilation_w_factor(), o.dilation_h_factor()),
            }
        }
        BuiltinOperator::MAX_POOL_2D | BuiltinOperator::AVERAGE_POOL_2D => {
            let o = op
                .builtin_options_as_pool_2_doptions()
                .with_context(missing)?;
            Options::Pool2D {
                padding: o.padding(),
                stride: (o.stride_w(), o.stride_h()),
                filter: (o.filter_width(), o.filter_height()),
                act: o.fused_activation_function(),
            }
        }
        BuiltinOperator::ADD => Options::Add {
            act: op
                .builtin_options_as_add_options()
                .map(|o| o.fused_activation_function())
                .unwrap_or_default(),
        },
        BuiltinOperator::CONCATENATION => {
            let o = op
                .builtin_options_as_concatenation_options()
                .with_context(missing)?;
            Options::Concat {
                axis: o.axis(),
                act: o.fused_activation_function(),
            }
        }
        BuiltinOperator::RESIZE_BILINEAR => {
            let o = op
                .builtin_options_as_resize_bilinear_options()
                .with_context(missing)?;
            Options::ResizeBilinear {
                align_corners: o.align_corners(),
                half_pixel_centers: o.half_pixel_centers(),
            }
        }
        BuiltinOperator::RESHAPE => Options::Reshape {
            new_shape: op
                .builtin_options_as_reshape_options()
                .and_then(|o| o.new_shape())
                .map(|s| s.iter().collect()),
        },
        BuiltinOperator::PAD => Options::Pad,
        BuiltinOperator::TRANSPOSE => Options::Transpose,
        BuiltinOperator::DEPTH_TO_SPACE => {
            let o = op
                .builtin_options_as_depth_to_space_options()
                .with_context(missing)?;
            Options::DepthToSpace {
                block: o.block_size(),
            }
        }
        BuiltinOperator::DEQUANTIZE
        | BuiltinOperator::DENSIFY
        | BuiltinOperator::LOGISTIC
        | BuiltinOperator::RELU
        | BuiltinOperator::RELU6 => Options::None,
        other => bail!(
            "operator {} is not supported by the model rewrite",
            other.variant_name().unwrap_or("?")
        ),
    })
}

fn element_size(dtype: TensorType) -> Result<usize> {
    Ok(match dtype {
        TensorType::FLOAT16 => 2,
        TensorType::FLOAT32 | TensorType::INT32 => 4,
        TensorType::INT64 => 8,
        TensorType::UINT8 | TensorType::INT8 | TensorType::BOOL => 1,
        other => bail!("tensor type {} is not supported", other.0),
    })
}

/// Expands TFLite's sparse storage to a dense row-major array of the tensor's shape.
fn densify(t: &TensorDef, sp: &Sparsity) -> Result<Vec<u8>> {
    let size = element_size(t.dtype)?;
    let dims: Vec<usize> = t.shape.iter().map(|&d| d.max(0) as usize).collect();
    ensure!(
        sp.traversal_order.len() == dims.len(),
        "sparsity of rank {} on a tensor of rank {}",
        sp.traversal_order.len(),
        dims.len()
    );
    ensure!(
        sp.traversal_order.iter().all(|&d| d < dims.len()),
        "sparsity names a dimension beyond the tensor's rank"
    );
    let values = t.data.as_deref().context("sparse tensor without data")?;
    let count: usize = dims.iter().product();
    let mut dense = vec![0u8; count * size];
    let mut strides = vec![1usize; dims.len()];
    for d in (0..dims.len().saturating_sub(1)).rev() {
        strides[d] = strides[d + 1] * dims[d + 1];
    }
    struct Walk<'a> {
        sp: &'a Sparsity,
        dims: &'a [usize],
        strides: &'a [usize],
        values: &'a [u8],
        dense: &'a mut [u8],
        size: usize,
        next_value: usize,
    }
    fn walk(w: &mut Walk, level: usize, parent: usize, offset: usize) -> Result<()> {
        if level == w.sp.levels.len() {
            let src = w.next_value * w.size;
            ensure!(
                src + w.size <= w.values.len(),
                "sparse tensor has fewer values than its indices name"
            );
            w.dense[offset * w.size..(offset + 1) * w.size]
                .copy_from_slice(&w.values[src..src + w.size]);
            w.next_value += 1;
            return Ok(());
        }
        let dim = w.sp.traversal_order[level];
        match &w.sp.levels[level] {
            Level::Dense(n) => {
                ensure!(
                    *n == w.dims[dim],
                    "dense level of {n} on a dimension of {}",
                    w.dims[dim]
                );
                for i in 0..*n {
                    walk(w, level + 1, parent * n + i, offset + i * w.strides[dim])?;
                }
            }
            Level::Csr { segments, indices } => {
                ensure!(
                    parent + 1 < segments.len(),
                    "CSR segments shorter than their parent level"
                );
                for k in segments[parent]..segments[parent + 1] {
                    let i = *indices.get(k).context("CSR segment beyond its indices")?;
                    ensure!(
                        i < w.dims[dim],
                        "CSR index {i} beyond dimension {}",
                        w.dims[dim]
                    );
                    walk(w, level + 1, k, offset + i * w.strides[dim])?;
                }
            }
        }
        Ok(())
    }
    let mut w = Walk {
        sp,
        dims: &dims,
        strides: &strides,
        values,
        dense: &mut dense,
        size,
        next_value: 0,
    };
    walk(&mut w, 0, 0, 0)?;
    Ok(dense)
}

fn f16_to_f32_bytes(data: &[u8]) -> Vec<u8> {
    data.chunks_exact(2)
        .flat_map(|c| {
            half::f16::from_le_bytes([c[0], c[1]])
                .to_f32()
                .to_le_bytes()
        })
        .collect()
}

/// Runs DENSIFY and DEQUANTIZE on their constant inputs now, so their outputs become constants.
fn fold_constants(g: &mut Graph, stats: &mut RewriteStats) -> Result<()> {
    let mut kept = Vec::with_capacity(g.ops.len());
    for op in std::mem::take(&mut g.ops) {
        let foldable = matches!(
            op.code,
            BuiltinOperator::DENSIFY | BuiltinOperator::DEQUANTIZE
        );
        if !foldable {
            kept.push(op);
            continue;
        }
        ensure!(
            op.inputs.len() == 1 && op.outputs.len() == 1,
            "{:?} with {} inputs",
            op.code.variant_name(),
            op.inputs.len()
        );
        let src = g.tensors[op.inputs[0] as usize].clone();
        let Some(data) = src.data.as_ref() else {
            bail!(
                "{} of a computed tensor {:?} cannot be folded",
                op.code.variant_name().unwrap_or("?"),
                src.name
            )
        };
        let out = &mut g.tensors[op.outputs[0] as usize];
        if op.code == BuiltinOperator::DENSIFY {
            let sp = src
                .sparsity
                .as_ref()
                .with_context(|| format!("DENSIFY of a dense tensor {:?}", src.name))?;
            out.data =
                Some(densify(&src, sp).with_context(|| format!("densifying {:?}", src.name))?);
            out.dtype = src.dtype;
            stats.densified += 1;
        } else {
            ensure!(
                src.sparsity.is_none(),
                "DEQUANTIZE of the sparse tensor {:?}",
                src.name
            );
            ensure!(
                src.dtype == TensorType::FLOAT16,
                "DEQUANTIZE of {:?} (type {}); only fp16 is supported",
                src.name,
                src.dtype.0
            );
            out.data = Some(f16_to_f32_bytes(data));
            out.dtype = TensorType::FLOAT32;
            stats.dequantized += 1;
        }
        out.sparsity = None;
    }
    g.ops = kept;
    Ok(())
}

fn add_const_i32(g: &mut Graph, name: String, values: &[i32]) -> i32 {
    g.tensors.push(TensorDef {
        name,
        shape: vec![values.len() as i32],
        dtype: TensorType::INT32,
        data: Some(values.iter().flat_map(|v| v.to_le_bytes()).collect()),
        sparsity: None,
    });
    g.tensors.len() as i32 - 1
}

/// DEPTH_TO_SPACE on NHWC in TensorFlow's order: the channel index splits as (row, column, c).
fn expand_depth_to_space(g: &mut Graph, stats: &mut RewriteStats) -> Result<()> {
    let mut out_ops = Vec::with_capacity(g.ops.len());
    for op in std::mem::take(&mut g.ops) {
        let Options::DepthToSpace { block } = op.options else {
            out_ops.push(op);
            continue;
        };
        let input = &g.tensors[op.inputs[0] as usize];
        ensure!(
            input.shape.len() == 4,
            "DEPTH_TO_SPACE of rank {}",
            input.shape.len()
        );
        let (n, h, w, c) = (
            input.shape[0],
            input.shape[1],
            input.shape[2],
            input.shape[3],
        );
        ensure!(
            block > 0 && c % (block * block) == 0,
            "DEPTH_TO_SPACE block {block} on {c} channels"
        );
        let cb = c / (block * block);
        let name = input.name.clone();
        let split = [n, h, w, block, block, cb];
        let swapped = [n, h, block, w, block, cb];
        let mid = |g: &mut Graph, suffix: &str, shape: &[i32]| {
            g.tensors.push(TensorDef {
                name: format!("{name}/{suffix}"),
                shape: shape.to_vec(),
                dtype: TensorType::FLOAT32,
                data: None,
                sparsity: None,
            });
            g.tensors.len() as i32 - 1
        };
        let t_split = mid(g, "d2s_split", &split);
        let t_swapped = mid(g, "d2s_swapped", &swapped);
        let s_split = add_const_i32(g, format!("{name}/d2s_split_shape"), &split);
        let perm = add_const_i32(g, format!("{name}/d2s_perm"), &[0, 1, 3, 2, 4, 5]);
        let s_out = add_const_i32(
            g,
            format!("{name}/d2s_out_shape"),
            &[n, h * block, w * block, cb],
        );
        let reshape = |input: i32, shape: i32, output: i32| OpDef {
            code: BuiltinOperator::RESHAPE,
            version: 1,
            inputs: vec![input, shape],
            outputs: vec![output],
            options: Options::Reshape { new_shape: None },
        };
        out_ops.push(reshape(op.inputs[0], s_split, t_split));
        out_ops.push(OpDef {
            code: BuiltinOperator::TRANSPOSE,
            version: 1,
            inputs: vec![t_split, perm],
            outputs: vec![t_swapped],
            options: Options::Transpose,
        });
        out_ops.push(reshape(t_swapped, s_out, op.outputs[0]));
        stats.depth_to_space += 1;
    }
    g.ops = out_ops;
    Ok(())
}

/// Drops the tensors no op or graph boundary names any more (the fp16 and sparse originals).
fn compact_tensors(g: &mut Graph) {
    let mut used = vec![false; g.tensors.len()];
    for &t in g
        .ops
        .iter()
        .flat_map(|o| o.inputs.iter().chain(&o.outputs))
        .chain(&g.inputs)
        .chain(&g.outputs)
    {
        if t >= 0 {
            used[t as usize] = true;
        }
    }
    let mut remap = vec![-1i32; g.tensors.len()];
    let mut tensors = Vec::new();
    for (i, t) in std::mem::take(&mut g.tensors).into_iter().enumerate() {
        if used[i] {
            remap[i] = tensors.len() as i32;
            tensors.push(t);
        }
    }
    g.tensors = tensors;
    let map = |v: &mut Vec<i32>| {
        v.iter_mut()
            .filter(|t| **t >= 0)
            .for_each(|t| *t = remap[*t as usize])
    };
    for op in &mut g.ops {
        map(&mut op.inputs);
        map(&mut op.outputs);
    }
    map(&mut g.inputs);
    map(&mut g.outputs);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_csr_tensor_densifies_to_its_row_major_values() {
        // [[0, 5, 0], [7, 0, 9]] as f32: rows dense, columns CSR.
        let values: Vec<u8> = [5f32, 7.0, 9.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let t = TensorDef {
            name: "w".into(),
            shape: vec![2, 3],
            dtype: TensorType::FLOAT32,
            data: Some(values),
            sparsity: None,
        };
        let sp = Sparsity {
            traversal_order: vec![0, 1],
            levels: vec![
                Level::Dense(2),
                Level::Csr {
                    segments: vec![0, 1, 3],
                    indices: vec![1, 0, 2],
                },
            ],
        };
        let dense = densify(&t, &sp).unwrap();
        let got: Vec<f32> = dense
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(got, vec![0.0, 5.0, 0.0, 7.0, 0.0, 9.0]);
        // An index past the dimension is an error, not a write out of bounds.
        let bad = Sparsity {
            traversal_order: vec![0, 1],
            levels: vec![
                Level::Dense(2),
                Level::Csr {
                    segments: vec![0, 1, 3],
                    indices: vec![1, 0, 3],
                },
            ],
        };
        assert!(densify(&t, &bad).is_err());
    }

    #[test]
    fn fp16_weights_expand_to_the_same_numbers() {
        let half: Vec<u8> = [1.5f32, -0.25, 1024.0]
            .iter()
            .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            .collect();
        let out = f16_to_f32_bytes(&half);
        let got: Vec<f32> = out
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(got, vec![1.5, -0.25, 1024.0]);
    }

    #[test]
    fn garbage_is_refused_with_a_reason() {
        let e = rewrite_tflite(b"definitely not a model").unwrap_err();
        assert!(
            format!("{e:#}").contains("not a TFLite flatbuffer"),
            "{e:#}"
        );
    }
}
