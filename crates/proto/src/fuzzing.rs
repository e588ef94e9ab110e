//! The properties every gRPC cloud message must satisfy, shared by the
//! cargo-fuzz target (fuzz/fuzz_targets/grpc_cloud.rs) and the corpus replay
//! in `cargo test` (tests/message_corpus.rs).
//!
//! An input is a mode byte, then:
//! - even: the bytes of a `FilterRequest` (what `Filter` and `StreamFrames`
//!   receive), whose cloud is decoded;
//! - odd: a little-endian u16 length, that many bytes of a `ChunkHeader`,
//!   and the rest as the data chunks of `FilterChunked`.

use prost::Message;

use crate::cloud::{ChunkLayout, MessageError, decode_positions, encode_positions};
use crate::pb;

/// The limits the server applies, scaled down so the fuzzer reaches them.
pub const MAX_POINTS: usize = 100_000;
pub const MAX_BYTES_PER_POINT: u64 = 1024;

/// Never panics, never allocates from a count it was not given the bytes
/// for; what decodes has one finite point per declared point, and encodes
/// back to the very bytes it came from.
pub fn check_message(data: &[u8]) {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    if mode % 2 == 0 {
        let Ok(request) = pb::FilterRequest::decode(rest) else {
            return;
        };
        if let Some(cloud) = request.cloud {
            check_cloud(&cloud);
        }
        return;
    }
    if rest.len() < 2 {
        return;
    }
    let len = u16::from_le_bytes([rest[0], rest[1]]) as usize;
    let rest = &rest[2..];
    let (head, body) = rest.split_at(len.min(rest.len()));
    let Ok(header) = pb::ChunkHeader::decode(head) else {
        return;
    };
    let Some(mut cloud) = header.cloud else {
        return;
    };
    let layout = match ChunkLayout::of(&cloud, MAX_POINTS, MAX_BYTES_PER_POINT) {
        Ok(layout) => layout,
        Err(_) => return,
    };
    assert!(layout.total <= cloud.num_points as u64 * MAX_BYTES_PER_POINT);
    match layout.assemble(&mut cloud, body) {
        Ok(()) => {
            assert_eq!(body.len() as u64, layout.total);
            check_cloud(&cloud);
        }
        Err(e) => assert!(body.len() as u64 != layout.total, "{e}"),
    }
}

fn check_cloud(cloud: &pb::Cloud) {
    match decode_positions(cloud, MAX_POINTS) {
        Ok(points) => {
            assert_eq!(points.len(), cloud.num_points as usize);
            assert!(points.iter().flatten().all(|c| c.is_finite()));
            assert!(
                encode_positions(&points, cloud.positions_f64)[..] == cloud.positions[..],
                "decoded positions encode back to their bytes"
            );
        }
        Err(MessageError::TooLarge(_)) => assert!(cloud.num_points as usize > MAX_POINTS),
        Err(MessageError::Malformed(m)) => assert!(!m.is_empty()),
    }
}
