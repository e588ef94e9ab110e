//! The cloud a load test sends, in each protocol's form, with a `loadtest_index`
//! attribute (the point's row number, uint32) so that every answer can be
//! checked for order and for attributes coming back byte for byte.

use std::path::Path;

use hybridpf_pointcloud::cloud::{Column, PropertyKind};
use hybridpf_pointcloud::noise::{NoiseKind, add_noise};
use hybridpf_pointcloud::ply::{ReadLimits, ScalarType, Spelling, TypeName, read_ply, write_ply};
use hybridpf_pointcloud::sampling::sample_blue_noise;
use hybridpf_pointcloud::{Encoding, PointCloud, TriangleMesh, UnitSphere};

use crate::pb;

pub const INDEX_ATTRIBUTE: &str = "loadtest_index";

/// One request body, ready for every protocol.
pub struct Payload {
    pub points: usize,
    /// The PLY body of `POST /filter`.
    pub ply: Vec<u8>,
    /// The same cloud as a gRPC message.
    pub cloud: pb::Cloud,
    /// Scalar attributes as sent (name, little-endian bytes), the index among them.
    pub attributes: Vec<(String, Vec<u8>)>,
    /// Radius of the cloud's bounding sphere (positions tolerances are relative to it).
    pub radius: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PayloadError {
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    #[error("{0}: {1}")]
    Ply(String, hybridpf_pointcloud::ply::PlyError),
    #[error("{0}")]
    Other(String),
}

/// Reads a PLY (only scalar vertex attributes are carried over to gRPC).
pub fn from_ply_file(path: &Path) -> Result<Payload, PayloadError> {
    let bytes = std::fs::read(path).map_err(|e| PayloadError::Io(path.display().to_string(), e))?;
    let limits = ReadLimits {
        max_bytes: usize::MAX,
        max_header_bytes: 1 << 20,
        max_points: 50_000_000,
    };
    let cloud =
        read_ply(&bytes, &limits).map_err(|e| PayloadError::Ply(path.display().to_string(), e))?;
    from_cloud(cloud)
}

/// Samples `points` from a mesh and adds Gaussian noise of `level` × radius.
pub fn from_mesh(
    path: &Path,
    points: usize,
    level: f64,
    seed: u64,
) -> Result<Payload, PayloadError> {
    let mesh = TriangleMesh::load(path)
        .map_err(|e| PayloadError::Other(format!("{}: {e}", path.display())))?;
    let clean = sample_blue_noise(&mesh, points, seed);
    let noisy = add_noise(&clean, NoiseKind::Gaussian, level, seed + 1);
    let mut cloud = PointCloud::from_positions(noisy);
    cloud.encoding = Encoding::BinaryLittleEndian;
    from_cloud(cloud)
}

fn from_cloud(mut cloud: PointCloud) -> Result<Payload, PayloadError> {
    let n = cloud.len();
    if n == 0 {
        return Err(PayloadError::Other("the cloud has no points".into()));
    }
    if cloud.vertex().property(INDEX_ATTRIBUTE).is_none() {
        let index: Vec<u8> = (0..n as u32).flat_map(u32::to_le_bytes).collect();
        cloud
            .push_attribute(
                INDEX_ATTRIBUTE,
                TypeName::new(ScalarType::U32, Spelling::Classic),
                index,
            )
            .map_err(PayloadError::Other)?;
    }
    let mut attributes = Vec::new();
    let mut messages = Vec::new();
    for p in cloud.attributes() {
        if let (PropertyKind::Scalar(t), Column::Scalar(bytes)) = (&p.kind, &p.column) {
            attributes.push((p.name.clone(), bytes.clone()));
            messages.push(pb::Attribute {
                name: p.name.clone(),
                r#type: scalar_type(t.scalar) as i32,
                components: 1,
                data: bytes.clone().into(),
            });
        }
    }
    let f64_positions = cloud.position_type().scalar == ScalarType::F64;
    let positions: Vec<u8> = if f64_positions {
        cloud
            .positions
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    } else {
        cloud
            .positions
            .iter()
            .flatten()
            .flat_map(|&v| (v as f32).to_le_bytes())
            .collect()
    };
    let radius = UnitSphere::of(&cloud.positions)
        .expect("a non-empty cloud has a bounding sphere")
        .radius;
    Ok(Payload {
        points: n,
        ply: write_ply(&cloud, None),
        cloud: pb::Cloud {
            num_points: n as u32,
            positions: positions.into(),
            positions_f64: f64_positions,
            attributes: messages,
        },
        attributes,
        radius,
    })
}

fn scalar_type(s: ScalarType) -> pb::ScalarType {
    match s {
        ScalarType::I8 => pb::ScalarType::Int8,
        ScalarType::U8 => pb::ScalarType::Uint8,
        ScalarType::I16 => pb::ScalarType::Int16,
        ScalarType::U16 => pb::ScalarType::Uint16,
        ScalarType::I32 => pb::ScalarType::Int32,
        ScalarType::U32 => pb::ScalarType::Uint32,
        ScalarType::F32 => pb::ScalarType::Float32,
        ScalarType::F64 => pb::ScalarType::Float64,
    }
}
