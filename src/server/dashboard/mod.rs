//! The web dashboard: a page and its scripts, embedded in the binary and served on the gRPC
//! listener itself. Every GET is answered here (a file or 404) and never reaches the gRPC
//! routes; every other request (gRPC's and gRPC-Web's POSTs) passes through untouched. The page
//! holds no data: it calls the same `DojoService` RPCs as every client, over gRPC-Web, so the
//! bearer token guards what it shows exactly as it guards the API.

use std::task::{Context, Poll};

use http_body_util::Full;
use tonic::body::Body;
use tonic::codegen::http::{HeaderValue, Method, Request, Response, StatusCode, header};
use tonic::codegen::{BoxFuture, Bytes, Service};
use tower_layer::Layer;

/// One embedded file: where the page asks for it, its media type and its bytes.
struct Asset {
    path: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

/// The dashboard's files. The proto is the API's own source, parsed by protobufjs in the page,
/// so the page cannot drift from the service it calls.
const ASSETS: &[Asset] = &[
    Asset {
        path: "/",
        content_type: "text/html; charset=utf-8",
        body: include_bytes!("index.html"),
    },
    Asset {
        path: "/dashboard.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_bytes!("dashboard.js"),
    },
    Asset {
        path: "/dashboard.css",
        content_type: "text/css; charset=utf-8",
        body: include_bytes!("dashboard.css"),
    },
    Asset {
        path: "/dojo/v1/dojo.proto",
        content_type: "text/plain; charset=utf-8",
        body: include_bytes!("../../../proto/dojo/v1/dojo.proto"),
    },
    Asset {
        path: "/vendor/protobuf.min.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_bytes!("vendor/protobuf.min.js"),
    },
    Asset {
        path: "/vendor/protobufjs-LICENSE",
        content_type: "text/plain; charset=utf-8",
        body: include_bytes!("vendor/protobufjs-LICENSE"),
    },
];

/// Scripts only from this server (protobufjs compiles its codecs with `new Function`, hence
/// 'unsafe-eval'), connections only back to it, and no framing by other sites (clickjacking
/// the stop buttons).
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; script-src 'self' 'unsafe-eval'; \
     style-src 'self'; img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; \
     base-uri 'none'; form-action 'none'";

/// The response to `GET path`: the file, or 404 for any other path.
fn respond(path: &str) -> Response<Body> {
    let path = if path == "/index.html" { "/" } else { path };
    let Some(asset) = ASSETS.iter().find(|a| a.path == path) else {
        return with_headers(
            StatusCode::NOT_FOUND,
            "text/plain; charset=utf-8",
            b"not found: the dashboard is at /\n",
        );
    };
    with_headers(StatusCode::OK, asset.content_type, asset.body)
}

/// A response carrying `body`, with the headers every dashboard response has.
fn with_headers(
    status: StatusCode,
    content_type: &'static str,
    body: &'static [u8],
) -> Response<Body> {
    let mut response = Response::new(Body::new(Full::new(Bytes::from_static(body))));
    *response.status_mut() = status;
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // The files change with the binary; revalidating costs little on a local page.
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    headers.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    response
}

/// Puts the dashboard in front of a service (the gRPC-Web layer and the gRPC routes).
#[derive(Clone, Copy, Debug, Default)]
pub struct DashboardLayer;

impl<S> Layer<S> for DashboardLayer {
    type Service = Dashboard<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Dashboard { inner }
    }
}

/// Answers GETs with the dashboard's files and passes every other request to `inner`.
#[derive(Clone, Debug)]
pub struct Dashboard<S> {
    inner: S,
}

impl<S> Service<Request<Body>> for Dashboard<S>
where
    S: Service<Request<Body>, Response = Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Self::Response, Self::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: Request<Body>) -> Self::Future {
        // gRPC and gRPC-Web are always POST, so a GET is never an RPC.
        if request.method() == Method::GET {
            let response = respond(request.uri().path());
            return Box::pin(async move { Ok(response) });
        }
        Box::pin(self.inner.call(request))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_and_not_found() {
        for (path, status, content_type) in [
            ("/", StatusCode::OK, "text/html; charset=utf-8"),
            ("/index.html", StatusCode::OK, "text/html; charset=utf-8"),
            (
                "/dojo/v1/dojo.proto",
                StatusCode::OK,
                "text/plain; charset=utf-8",
            ),
            (
                "/vendor/protobuf.min.js",
                StatusCode::OK,
                "text/javascript; charset=utf-8",
            ),
            (
                "/dojo.v1.DojoService/ListJobs",
                StatusCode::NOT_FOUND,
                "text/plain; charset=utf-8",
            ),
            (
                "/../Cargo.toml",
                StatusCode::NOT_FOUND,
                "text/plain; charset=utf-8",
            ),
        ] {
            let response = respond(path);
            assert_eq!(response.status(), status, "{path}");
            assert_eq!(
                response.headers()[header::CONTENT_TYPE],
                content_type,
                "{path}"
            );
            assert!(
                response
                    .headers()
                    .contains_key(header::CONTENT_SECURITY_POLICY)
            );
        }
    }

    #[test]
    fn the_served_proto_is_the_api_source() {
        let proto = ASSETS.iter().find(|a| a.path == "/dojo/v1/dojo.proto");
        let proto = proto.map(|a| std::str::from_utf8(a.body));
        assert!(matches!(proto, Some(Ok(text)) if text.contains("service DojoService")));
    }
}
