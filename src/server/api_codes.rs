//! The API's status codes for the rejections tonic makes itself, before any dojo code runs.
//!
//! dojo's own service decodes with [`super::codec::DojoCodec`], which answers a malformed body
//! INVALID_ARGUMENT. Two rejections stay outside it: the health and reflection services decode
//! with tonic-prost's codec (a malformed body is INTERNAL, which the API keeps for the data
//! directory), and tonic itself refuses a request past the 4 MiB message limit with
//! OUT_OF_RANGE, where gRPC's convention (and the API's) is RESOURCE_EXHAUSTED. Both come back
//! as trailers-only responses, their status in the headers, so this wrapper rewrites those
//! headers and nothing else.

use std::task::{Context, Poll};

use tonic::codegen::http::{HeaderValue, Response};
use tonic::codegen::{BoxFuture, Service};
use tonic::server::NamedService;

/// A service whose tonic-made rejections carry the API's codes.
#[derive(Clone, Debug)]
pub struct ApiCodes<S> {
    inner: S,
}

impl<S> ApiCodes<S> {
    /// Wraps `inner`.
    pub fn new(inner: S) -> Self {
        Self { inner }
    }
}

impl<S: NamedService> NamedService for ApiCodes<S> {
    const NAME: &'static str = S::NAME;
}

/// A rejection tonic makes: its code, the start of its (percent-encoded) message, and the
/// API's code for it.
struct Rewrite {
    code: &'static str,
    message: &'static str,
    to: &'static str,
}

/// tonic-prost's decode failure (INTERNAL) and tonic's message-size limit (OUT_OF_RANGE).
const REWRITES: [Rewrite; 2] = [
    Rewrite {
        code: "13",
        message: "failed%20to%20decode%20Protobuf%20message",
        to: "3",
    },
    Rewrite {
        code: "11",
        message: "Error,%20decoded%20message%20length%20too%20large",
        to: "8",
    },
];

/// Gives a trailers-only rejection of tonic's the API's code.
fn rewrite<B>(mut response: Response<B>) -> Response<B> {
    let headers = response.headers_mut();
    let (Some(code), Some(message)) = (headers.get("grpc-status"), headers.get("grpc-message"))
    else {
        return response;
    };
    let to = REWRITES
        .iter()
        .find(|r| {
            code.as_bytes() == r.code.as_bytes()
                && message.as_bytes().starts_with(r.message.as_bytes())
        })
        .map(|r| r.to);
    if let Some(to) = to {
        headers.insert("grpc-status", HeaderValue::from_static(to));
    }
    response
}

impl<S, Req, B> Service<Req> for ApiCodes<S>
where
    S: Service<Req, Response = Response<B>>,
    S::Future: Send + 'static,
{
    type Response = Response<B>;
    type Error = S::Error;
    type Future = BoxFuture<Response<B>, S::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: Req) -> Self::Future {
        let future = self.inner.call(request);
        Box::pin(async move { future.await.map(rewrite) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rejection(status: tonic::Status) -> Response<()> {
        status.into_http()
    }

    #[test]
    fn tonic_made_rejections_get_the_api_codes_and_others_are_left_alone() {
        let decode = <prost_types::Duration as prost::Message>::decode(&[0u8][..])
            .expect_err("tag 0 is invalid");
        let malformed = rejection(tonic::Status::internal(decode.to_string()));
        assert_eq!(rewrite(malformed).headers()["grpc-status"], "3");
        let big = rejection(tonic::Status::out_of_range(
            "Error, decoded message length too large: found 4194380 bytes, the limit is: \
             4194304 bytes",
        ));
        assert_eq!(rewrite(big).headers()["grpc-status"], "8");
        for other in [
            tonic::Status::internal("store: database or disk is full"),
            tonic::Status::out_of_range("something else"),
            tonic::Status::not_found("no job"),
        ] {
            let code = (other.code() as i32).to_string();
            assert_eq!(
                rewrite(rejection(other)).headers()["grpc-status"],
                code.as_str()
            );
        }
    }
}
