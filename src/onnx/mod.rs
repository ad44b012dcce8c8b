//! ONNX models written from Rust: the message types of the vendored `proto/onnx/onnx.proto`
//! (compiled by `build.rs` with prost) and [`Graph`], a builder of small inference graphs
//! over float tensors. What a graph computes is the caller's (`algo::onnx_export` builds a
//! policy's); this module only knows the file format.

/// The ONNX protobuf messages (`onnx.ModelProto` and the rest), as prost generates them.
#[allow(missing_docs, clippy::all)]
pub mod pb {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

use prost::Message;

use pb::tensor_proto::DataType;
use pb::tensor_shape_proto::{Dimension, dimension::Value as DimValue};
use pb::type_proto::{Tensor, Value as TypeValue};

/// The IR version the models declare: 8, the one of opset 17 (ONNX 1.12), which every
/// onnxruntime since 1.12 reads.
pub const IR_VERSION: i64 = 8;

/// The operator set of the default domain the graphs use.
pub const OPSET: i64 = 17;

/// One dimension of a tensor's declared shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(i64),
    /// A size chosen at run time, named (the batch).
    Named(&'static str),
}

/// A graph under construction: nodes in order, their constant inputs as initializers.
#[derive(Debug, Default)]
pub struct Graph {
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    names: usize,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// A constant float tensor of shape `dims` (row-major `values`; `[]` for a scalar),
    /// returned by the name nodes refer to it by.
    pub fn constant(&mut self, hint: &str, dims: &[i64], values: Vec<f32>) -> String {
        debug_assert_eq!(dims.iter().product::<i64>() as usize, values.len());
        let name = self.fresh(hint);
        self.initializers.push(pb::TensorProto {
            name: Some(name.clone()),
            dims: dims.to_vec(),
            data_type: Some(DataType::Float as i32),
            float_data: values,
            ..Default::default()
        });
        name
    }

    /// Appends a node of operator `op` (default domain) on `inputs`, with `attributes`;
    /// returns the name of its one output, `output` if given.
    pub fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        attributes: Vec<pb::AttributeProto>,
        output: Option<&str>,
    ) -> String {
        let out = match output {
            Some(name) => name.to_owned(),
            None => self.fresh(&op.to_ascii_lowercase()),
        };
        let name = self.fresh(op);
        self.nodes.push(pb::NodeProto {
            name: Some(name),
            op_type: Some(op.to_owned()),
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![out.clone()],
            attribute: attributes,
            ..Default::default()
        });
        out
    }

    /// The model: this graph between float input `input` and output `output` of the given
    /// shapes, with `metadata` as the model's metadata properties, serialised.
    pub fn into_model(
        self,
        name: &str,
        (input, input_shape): (&str, &[Dim]),
        (output, output_shape): (&str, &[Dim]),
        doc: &str,
        metadata: &[(&str, String)],
    ) -> Vec<u8> {
        let graph = pb::GraphProto {
            name: Some(name.to_owned()),
            node: self.nodes,
            initializer: self.initializers,
            input: vec![float_value(input, input_shape)],
            output: vec![float_value(output, output_shape)],
            ..Default::default()
        };
        let model = pb::ModelProto {
            ir_version: Some(IR_VERSION),
            opset_import: vec![pb::OperatorSetIdProto {
                domain: Some(String::new()),
                version: Some(OPSET),
            }],
            producer_name: Some("dojo".to_owned()),
            producer_version: Some(env!("CARGO_PKG_VERSION").to_owned()),
            doc_string: Some(doc.to_owned()),
            graph: Some(graph),
            metadata_props: metadata
                .iter()
                .map(|(k, v)| pb::StringStringEntryProto {
                    key: Some((*k).to_owned()),
                    value: Some(v.clone()),
                })
                .collect(),
            ..Default::default()
        };
        model.encode_to_vec()
    }

    /// A name not used before in this graph, from `hint`.
    fn fresh(&mut self, hint: &str) -> String {
        self.names += 1;
        format!("{hint}_{}", self.names)
    }
}

/// An integer attribute.
pub fn int_attribute(name: &str, value: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: Some(name.to_owned()),
        r#type: Some(pb::attribute_proto::AttributeType::Int as i32),
        i: Some(value),
        ..Default::default()
    }
}

/// The declaration of a float tensor graph input or output.
fn float_value(name: &str, shape: &[Dim]) -> pb::ValueInfoProto {
    let dim = shape
        .iter()
        .map(|d| Dimension {
            value: Some(match *d {
                Dim::Fixed(n) => DimValue::DimValue(n),
                Dim::Named(s) => DimValue::DimParam(s.to_owned()),
            }),
            ..Default::default()
        })
        .collect();
    pb::ValueInfoProto {
        name: Some(name.to_owned()),
        r#type: Some(pb::TypeProto {
            value: Some(TypeValue::TensorType(Tensor {
                elem_type: Some(DataType::Float as i32),
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}
