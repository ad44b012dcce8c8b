//! The protobuf codec of the generated `dojo.v1` code: tonic-prost's `ProstCodec`, except that
//! a body that does not decode is INVALID_ARGUMENT. tonic-prost makes it INTERNAL, which the API
//! reserves for a failing data directory; a malformed request is the client's to fix.
//! `build.rs` names this codec with `codec_path`.

use std::marker::PhantomData;

use prost::{Message, Name};
use tonic::Status;
use tonic::codec::{Codec, DecodeBuf, Decoder};
use tonic_prost::ProstEncoder;

/// `ProstCodec` with decode errors as INVALID_ARGUMENT; `T` is encoded, `U` decoded.
#[derive(Debug, Clone)]
pub struct DojoCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for DojoCodec<T, U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T, U> Codec for DojoCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Name + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = DojoDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::default()
    }

    fn decoder(&mut self) -> Self::Decoder {
        DojoDecoder(PhantomData)
    }
}

/// Decodes a `U`, naming the message type when the bytes are not one.
#[derive(Debug, Clone)]
pub struct DojoDecoder<U>(PhantomData<U>);

impl<U: Message + Name + Default> Decoder for DojoDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf).map(Some).map_err(|e| {
            // The server decodes requests; the generated client (used by tests) shares the codec
            // and decodes replies, whose names do not end in "Request".
            let what = if U::NAME.ends_with("Request") {
                "request"
            } else {
                "response"
            };
            Status::invalid_argument(format!(
                "the {what} body is not a valid {}: {e}",
                U::full_name()
            ))
        })
    }
}
