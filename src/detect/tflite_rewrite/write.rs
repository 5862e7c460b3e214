//! The rewritten graph back to TFLite flatbuffer bytes.

use flatbuffers::{FlatBufferBuilder, UnionWIPOffset, WIPOffset};
use tract_tflite::tflite::{self, BuiltinOperator, BuiltinOptions};

use super::{Graph, Options};

/// An operator's options as its flatbuffer union: the type tag and the table, if any.
type WrittenOptions = (BuiltinOptions, Option<WIPOffset<UnionWIPOffset>>);

/// One subgraph's vectors as written, in the order the subgraph table takes them.
struct WrittenOps<'a> {
    /// Per distinct (operator, version), in first-use order: the model's operator codes.
    codes: Vec<(BuiltinOperator, i32)>,
    operators: Vec<WIPOffset<tflite::Operator<'a>>>,
}

pub(super) fn write_graph(g: &Graph) -> Vec<u8> {
    use tflite::*;
    let mut fbb = FlatBufferBuilder::with_capacity(
        g.tensors
            .iter()
            .filter_map(|t| t.data.as_ref())
            .map(Vec::len)
            .sum::<usize>()
            + (1 << 16),
    );
    let WrittenTensors { buffers, tensors } = write_tensors(&mut fbb, g);
    let ops = write_operators(&mut fbb, g);
    let operator_codes = write_operator_codes(&mut fbb, &ops.codes);
    let tensors = Some(fbb.create_vector(&tensors));
    let inputs = Some(fbb.create_vector(&g.inputs));
    let outputs = Some(fbb.create_vector(&g.outputs));
    let operators = Some(fbb.create_vector(&ops.operators));
    let name = Some(fbb.create_string("main"));
    let sub = SubGraph::create(
        &mut fbb,
        &SubGraphArgs {
            tensors,
            inputs,
            outputs,
            operators,
            name,
        },
    );
    let subgraphs = Some(fbb.create_vector(&[sub]));
    let operator_codes = Some(fbb.create_vector(&operator_codes));
    let buffers = Some(fbb.create_vector(&buffers));
    let description = g.description.as_deref().map(|d| fbb.create_string(d));
    let model = Model::create(
        &mut fbb,
        &ModelArgs {
            version: 3,
            operator_codes,
            subgraphs,
            description,
            buffers,
            ..Default::default()
        },
    );
    finish_model_buffer(&mut fbb, model);
    fbb.finished_data().to_vec()
}

/// The model's buffers and the subgraph's tensors.
struct WrittenTensors<'a> {
    buffers: Vec<WIPOffset<tflite::Buffer<'a>>>,
    tensors: Vec<WIPOffset<tflite::Tensor<'a>>>,
}

/// The tensors, each constant one with a buffer of its own.
fn write_tensors<'a>(fbb: &mut FlatBufferBuilder<'a>, g: &Graph) -> WrittenTensors<'a> {
    use tflite::*;
    // Buffer 0 is the empty sentinel every TFLite file starts with.
    let mut buffers = vec![Buffer::create(fbb, &BufferArgs { data: None })];
    let mut tensors = Vec::with_capacity(g.tensors.len());
    for t in &g.tensors {
        let buffer = match &t.data {
            Some(data) => {
                let bytes = fbb.create_vector(data);
                buffers.push(Buffer::create(fbb, &BufferArgs { data: Some(bytes) }));
                buffers.len() as u32 - 1
            }
            None => 0,
        };
        let shape = Some(fbb.create_vector(&t.shape));
        let name = Some(fbb.create_string(&t.name));
        tensors.push(Tensor::create(
            fbb,
            &TensorArgs {
                shape,
                type_: t.dtype,
                buffer,
                name,
                ..Default::default()
            },
        ));
    }
    WrittenTensors { buffers, tensors }
}

/// The subgraph's operators, numbering the distinct (operator, version) pairs as they first
/// occur.
fn write_operators<'a>(fbb: &mut FlatBufferBuilder<'a>, g: &Graph) -> WrittenOps<'a> {
    use tflite::*;
    let mut codes: Vec<(BuiltinOperator, i32)> = Vec::new();
    let mut operators = Vec::with_capacity(g.ops.len());
    for op in &g.ops {
        let key = (op.code, op.version);
        let opcode_index = match codes.iter().position(|c| *c == key) {
            Some(i) => i,
            None => {
                codes.push(key);
                codes.len() - 1
            }
        } as u32;
        let inputs = Some(fbb.create_vector(&op.inputs));
        let outputs = Some(fbb.create_vector(&op.outputs));
        let (builtin_options_type, builtin_options) = write_options(fbb, &op.options);
        operators.push(Operator::create(
            fbb,
            &OperatorArgs {
                opcode_index,
                inputs,
                outputs,
                builtin_options_type,
                builtin_options,
                ..Default::default()
            },
        ));
    }
    WrittenOps { codes, operators }
}

/// The model's operator codes. note: codes past 127 do not fit the deprecated `i8` field,
/// which then holds the placeholder that tells readers to look at `builtin_code`.
fn write_operator_codes<'a>(
    fbb: &mut FlatBufferBuilder<'a>,
    codes: &[(BuiltinOperator, i32)],
) -> Vec<WIPOffset<tflite::OperatorCode<'a>>> {
    use tflite::*;
    codes
        .iter()
        .map(|(code, version)| {
            let deprecated_builtin_code =
                if code.0 < BuiltinOperator::PLACEHOLDER_FOR_GREATER_OP_CODES.0 {
                    code.0 as i8
                } else {
                    BuiltinOperator::PLACEHOLDER_FOR_GREATER_OP_CODES.0 as i8
                };
            OperatorCode::create(
                fbb,
                &OperatorCodeArgs {
                    deprecated_builtin_code,
                    custom_code: None,
                    version: *version,
                    builtin_code: *code,
                },
            )
        })
        .collect()
}

/// An operator's options as the flatbuffer union its operator table holds.
fn write_options(fbb: &mut FlatBufferBuilder<'_>, options: &Options) -> WrittenOptions {
    use tflite::*;
    match options {
        Options::None | Options::Pad | Options::Transpose => (BuiltinOptions::NONE, None),
        Options::Conv2D { .. } | Options::Depthwise { .. } | Options::Pool2D { .. } => {
            write_window_options(fbb, options)
        }
        Options::Add { act } => {
            let args = AddOptionsArgs {
                fused_activation_function: *act,
                pot_scale_int16: true,
            };
            (
                BuiltinOptions::AddOptions,
                Some(AddOptions::create(fbb, &args).as_union_value()),
            )
        }
        Options::Concat { axis, act } => {
            let args = ConcatenationOptionsArgs {
                axis: *axis,
                fused_activation_function: *act,
            };
            (
                BuiltinOptions::ConcatenationOptions,
                Some(ConcatenationOptions::create(fbb, &args).as_union_value()),
            )
        }
        Options::ResizeBilinear {
            align_corners,
            half_pixel_centers,
        } => {
            let args = ResizeBilinearOptionsArgs {
                align_corners: *align_corners,
                half_pixel_centers: *half_pixel_centers,
            };
            (
                BuiltinOptions::ResizeBilinearOptions,
                Some(ResizeBilinearOptions::create(fbb, &args).as_union_value()),
            )
        }
        Options::Reshape { new_shape } => match new_shape {
            Some(s) => {
                let new_shape = Some(fbb.create_vector(s));
                (
                    BuiltinOptions::ReshapeOptions,
                    Some(
                        ReshapeOptions::create(fbb, &ReshapeOptionsArgs { new_shape })
                            .as_union_value(),
                    ),
                )
            }
            None => (BuiltinOptions::NONE, None),
        },
        Options::DepthToSpace { block } => {
            let args = DepthToSpaceOptionsArgs { block_size: *block };
            (
                BuiltinOptions::DepthToSpaceOptions,
                Some(DepthToSpaceOptions::create(fbb, &args).as_union_value()),
            )
        }
    }
}

/// The options of the sliding-window operators (convolutions and pooling).
fn write_window_options(fbb: &mut FlatBufferBuilder<'_>, options: &Options) -> WrittenOptions {
    use tflite::*;
    match options {
        Options::Conv2D {
            padding,
            stride,
            act,
            dilation,
        } => {
            let args = Conv2DOptionsArgs {
                padding: *padding,
                stride_w: stride.0,
                stride_h: stride.1,
                fused_activation_function: *act,
                dilation_w_factor: dilation.0,
                dilation_h_factor: dilation.1,
            };
            (
                BuiltinOptions::Conv2DOptions,
                Some(Conv2DOptions::create(fbb, &args).as_union_value()),
            )
        }
        Options::Depthwise {
            padding,
            stride,
            multiplier,
            act,
            dilation,
        } => {
            let args = DepthwiseConv2DOptionsArgs {
                padding: *padding,
                stride_w: stride.0,
                stride_h: stride.1,
                depth_multiplier: *multiplier,
                fused_activation_function: *act,
                dilation_w_factor: dilation.0,
                dilation_h_factor: dilation.1,
            };
            (
                BuiltinOptions::DepthwiseConv2DOptions,
                Some(DepthwiseConv2DOptions::create(fbb, &args).as_union_value()),
            )
        }
        Options::Pool2D {
            padding,
            stride,
            filter,
            act,
        } => {
            let args = Pool2DOptionsArgs {
                padding: *padding,
                stride_w: stride.0,
                stride_h: stride.1,
                filter_width: filter.0,
                filter_height: filter.1,
                fused_activation_function: *act,
            };
            (
                BuiltinOptions::Pool2DOptions,
                Some(Pool2DOptions::create(fbb, &args).as_union_value()),
            )
        }
        _ => unreachable!("not a sliding-window operator"),
    }
}
