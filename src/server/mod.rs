//! The gRPC server: the `dojo.v1.DojoService` handlers, health, reflection (v1 and v1alpha),
//! bearer-token authentication, TLS, and on the same listener gRPC-Web and the web dashboard
//! that calls it. This layer only converts between protobuf and the
//! [`crate::job`] domain and maps [`JobError`] to status codes.

mod api_codes;
pub mod codec;
mod convert;
mod dashboard;
mod service;

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;

use thiserror::Error;
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::service::{Interceptor, interceptor::InterceptedService};
use tonic::transport::{Identity, Server, ServerTlsConfig};
use tonic::{Code, Request, Status};

use crate::job::{JobError, Limits, Manager};

use api_codes::ApiCodes;
use dashboard::DashboardLayer;
pub use service::Api;

/// The generated protobuf types and gRPC stubs of `dojo.v1`.
#[allow(missing_docs, clippy::all)]
pub mod pb {
    tonic::include_proto!("dojo.v1");

    /// The encoded file descriptor set, for reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("dojo_descriptor");
}

/// What can stop the server from starting or serving.
#[derive(Debug, Error)]
pub enum ServerError {
    /// The job layer failed to open the data directory.
    #[error(transparent)]
    Job(#[from] JobError),
    /// A TLS file could not be read.
    #[error("{path}: {source}")]
    Tls {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The transport failed (bad TLS material, socket errors).
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// Reflection could not be built from the descriptor set.
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
}

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Data directory (SQLite store and checkpoints).
    pub data_dir: PathBuf,
    /// Job limits.
    pub limits: Limits,
    /// Require `authorization: Bearer <token>` on every RPC but health.
    pub token: Option<String>,
    /// PEM certificate chain and private key files, to serve TLS.
    pub tls: Option<(PathBuf, PathBuf)>,
}

/// Longest status message, in bytes. The message travels in the `grpc-message` header,
/// percent-encoded (up to 3 bytes a byte), and clients refuse headers past 8-16 kB (grpc-core
/// at random between its soft and hard limits). Messages quote at most
/// [`dojo_envs::QUOTE_LIMIT`] characters of a value; this bound is the last line of defence.
pub const MAX_MESSAGE_BYTES: usize = 2048;

/// Maps the job layer's error to a status code; this is the only place that does.
pub fn status(e: JobError) -> Status {
    let code = match e {
        JobError::InvalidArgument { .. } => Code::InvalidArgument,
        JobError::NotFound(_) => Code::NotFound,
        JobError::AlreadyExists(_) => Code::AlreadyExists,
        JobError::FailedPrecondition(_) => Code::FailedPrecondition,
        JobError::ResourceExhausted(_) => Code::ResourceExhausted,
        JobError::ShuttingDown { .. } => Code::Unavailable,
        JobError::Store(_)
        | JobError::Unrecorded(_)
        | JobError::Io { .. }
        | JobError::Learn(_)
        | JobError::Restore { .. }
        | JobError::Corrupt(_)
        | JobError::Internal(_) => Code::Internal,
    };
    Status::new(code, bounded(e.to_string()))
}

/// `message` cut to [`MAX_MESSAGE_BYTES`] on a character boundary, ending in "..." when cut.
fn bounded(mut message: String) -> String {
    if message.len() > MAX_MESSAGE_BYTES {
        let mut end = MAX_MESSAGE_BYTES - "...".len();
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        message.truncate(end);
        message.push_str("...");
    }
    message
}

/// Checks the bearer token when one is configured.
#[derive(Clone)]
struct Auth(Option<Arc<str>>);

impl Interceptor for Auth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(token) = &self.0 else {
            return Ok(request);
        };
        let given = request
            .metadata()
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        match given {
            Some(g) if constant_time_eq(g.as_bytes(), token.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("invalid bearer token")),
            None => Err(Status::unauthenticated(
                "this server requires the header `authorization: Bearer <token>`",
            )),
        }
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Accepted connections with Nagle's algorithm off: replies are small and latency matters.
fn incoming(
    listener: TcpListener,
) -> impl tokio_stream::Stream<Item = std::io::Result<tokio::net::TcpStream>> {
    use tokio_stream::StreamExt;
    TcpListenerStream::new(listener).map(|accepted| {
        let stream = accepted?;
        stream.set_nodelay(true)?;
        Ok(stream)
    })
}

/// Opens the data directory, resumes its jobs, calls `ready`, and serves on `listener` until
/// `shutdown` completes; then ends every stream, has running jobs checkpoint, and returns.
pub async fn serve(
    config: ServeConfig,
    listener: TcpListener,
    ready: impl FnOnce(),
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let data_dir = config.data_dir.clone();
    let limits = config.limits.clone();
    let manager = tokio::task::spawn_blocking(move || Manager::open(&data_dir, limits))
        .await
        .map_err(|e| JobError::Internal(format!("startup task failed: {e}")))??;
    let api = Api::new(manager.clone())?;
    let auth = Auth(config.token.map(Arc::from));

    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<pb::dojo_service_server::DojoServiceServer<Api>>()
        .await;
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;

    let mut builder = Server::builder();
    if let Some((cert, key)) = &config.tls {
        let read = |p: &PathBuf| {
            std::fs::read(p).map_err(|source| ServerError::Tls {
                path: p.display().to_string(),
                source,
            })
        };
        let identity = Identity::from_pem(read(cert)?, read(key)?);
        builder = builder.tls_config(ServerTlsConfig::new().identity(identity))?;
    }
    // HTTP/1.1 besides HTTP/2: browsers speak gRPC-Web over HTTP/1.1 to a plaintext server
    // (h2c is not available to them) and fetch the dashboard's page the same way. The
    // dashboard answers GETs first; gRPC-Web POSTs become gRPC for the routes below, whose
    // interceptors check the token as for any client; HTTP/2 gRPC passes both unchanged.
    let mut builder = builder
        .accept_http1(true)
        .layer(DashboardLayer)
        .layer(tonic_web::GrpcWebLayer::new());
    ready();
    let stopping = manager.clone();
    let signal = async move {
        shutdown.await;
        health_reporter
            .set_not_serving::<pb::dojo_service_server::DojoServiceServer<Api>>()
            .await;
        // Ends every stream so the graceful shutdown does not wait for watchers.
        stopping.begin_shutdown();
    };
    let served = builder
        .add_service(ApiCodes::new(health))
        .add_service(ApiCodes::new(InterceptedService::new(
            pb::dojo_service_server::DojoServiceServer::new(api),
            auth.clone(),
        )))
        .add_service(ApiCodes::new(InterceptedService::new(
            reflection_v1,
            auth.clone(),
        )))
        .add_service(ApiCodes::new(InterceptedService::new(
            reflection_v1alpha,
            auth,
        )))
        .serve_with_incoming_shutdown(incoming(listener), signal)
        .await;
    let stopping = manager.clone();
    let _ = tokio::task::spawn_blocking(move || stopping.shutdown()).await;
    served?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_messages_are_bounded() {
        let short = status(JobError::invalid("spec.name", "at most 200 characters"));
        assert_eq!(short.code(), Code::InvalidArgument);
        assert_eq!(short.message(), "spec.name: at most 200 characters");
        // Two-byte characters, so the cut falls inside one unless it looks for a boundary.
        for reason in ["x".repeat(100_000), "\u{e9}".repeat(50_001)] {
            let s = status(JobError::FailedPrecondition(reason));
            assert_eq!(s.code(), Code::FailedPrecondition);
            assert!(
                s.message().len() <= MAX_MESSAGE_BYTES,
                "{}",
                s.message().len()
            );
            assert!(s.message().len() > MAX_MESSAGE_BYTES - 8);
            assert!(s.message().ends_with("..."));
        }
    }
}
