//! Writes the seed inputs of the gRPC message fuzz target
//! (`fuzz/fuzz_targets/grpc_cloud.rs`; format in `hybridpf_proto::fuzzing`):
//!
//!   cargo build --release --workspace --features wgpu --example fuzz_seeds
//!   target/release/examples/fuzz_seeds fuzz/corpus/grpc_cloud

use hybridpf_proto::cloud::encode_positions;
use hybridpf_proto::pb;
use prost::Message;

fn cloud(points: &[[f64; 3]], f64_positions: bool) -> pb::Cloud {
    let n = points.len();
    pb::Cloud {
        num_points: n as u32,
        positions: encode_positions(points, f64_positions).into(),
        positions_f64: f64_positions,
        attributes: vec![
            pb::Attribute {
                name: "intensity".into(),
                r#type: pb::ScalarType::Uint16 as i32,
                components: 1,
                data: (0..n)
                    .flat_map(|i| (i as u16).to_le_bytes())
                    .collect::<Vec<u8>>()
                    .into(),
            },
            pb::Attribute {
                name: "rgb".into(),
                r#type: pb::ScalarType::Uint8 as i32,
                components: 3,
                data: vec![200u8; 3 * n].into(),
            },
        ],
    }
}

fn request(c: pb::Cloud) -> Vec<u8> {
    let mut out = vec![0u8];
    pb::FilterRequest {
        frame_id: "seed".into(),
        cloud: Some(c),
        options: Some(pb::FilterOptions::default()),
    }
    .encode(&mut out)
    .unwrap();
    out
}

fn chunked(c: pb::Cloud, data_cut: usize) -> Vec<u8> {
    let mut data = c.positions.to_vec();
    for a in &c.attributes {
        data.extend_from_slice(&a.data);
    }
    let mut header = c;
    header.positions = Default::default();
    header
        .attributes
        .iter_mut()
        .for_each(|a| a.data = Default::default());
    let head = pb::ChunkHeader {
        frame_id: "seed".into(),
        cloud: Some(header),
        options: None,
        timings: None,
    }
    .encode_to_vec();
    let mut out = vec![1u8];
    out.extend_from_slice(&(head.len() as u16).to_le_bytes());
    out.extend_from_slice(&head);
    out.extend_from_slice(&data[..data.len() - data_cut]);
    out
}

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("output directory"));
    std::fs::create_dir_all(&dir).unwrap();
    let pts: Vec<[f64; 3]> = (0..24)
        .map(|i| [i as f64 * 0.1, (i % 5) as f64, 512_000.0 + i as f64])
        .collect();
    let mut wrong_count = cloud(&pts, false);
    wrong_count.num_points += 1;
    let mut short_attribute = cloud(&pts, true);
    short_attribute.attributes[0].data = vec![0u8; 5].into();
    let mut untyped = cloud(&pts, false);
    untyped.attributes[1].r#type = 0;
    let mut huge = cloud(&pts, false);
    huge.num_points = u32::MAX;
    let seeds = [
        ("request_f32", request(cloud(&pts, false))),
        ("request_f64", request(cloud(&pts, true))),
        ("request_wrong_count", request(wrong_count)),
        ("request_short_attribute", request(short_attribute)),
        ("request_untyped_attribute", request(untyped)),
        ("request_nan", request(cloud(&[[f64::NAN, 0.0, 1.0]], true))),
        ("request_empty", request(cloud(&[], false))),
        ("chunked_f32", chunked(cloud(&pts, false), 0)),
        ("chunked_f64_truncated", chunked(cloud(&pts, true), 7)),
        ("chunked_huge_header", chunked(huge, 0)),
    ];
    for (name, bytes) in seeds {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}
