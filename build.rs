//! Generates the gRPC code from `proto/dojo/v1/*.proto` (and the ONNX message types from the
//! vendored `proto/onnx/onnx.proto`) with the vendored `protoc`, so a fresh machine needs
//! nothing installed. The file descriptor set is kept for server reflection. The
//! service uses dojo's codec (`src/server/codec.rs`), which names the message type of a body
//! that does not decode, so messages carry their protobuf names (`enable_type_names`).

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY: build scripts are single-threaded; nothing else reads the environment here.
    unsafe { std::env::set_var("PROTOC", protoc) };
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let mut config = prost_build::Config::new();
    config.enable_type_names();
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("dojo_descriptor.bin"))
        .codec_path("crate::server::codec::DojoCodec")
        .compile_with_config(config, &["proto/dojo/v1/dojo.proto"], &["proto"])?;
    // The ONNX schema, for writing policies as ONNX models (no service, plain prost types).
    prost_build::Config::new().compile_protos(&["proto/onnx/onnx.proto"], &["proto"])?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
