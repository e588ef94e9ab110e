//! A `Cloud` message into positions, checked: the byte counts of positions
//! and attributes against `num_points`, the point limit, finiteness; and the
//! chunked form (`FilterChunked`): a header's declared layout, bounded
//! before anything is allocated from it, then the data split back into a
//! message. Nothing here trusts a count a client sent.

use thiserror::Error;

use crate::pb;

/// Why a message cloud cannot be read.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum MessageError {
    /// Over a limit (gRPC RESOURCE_EXHAUSTED).
    #[error("{0}")]
    TooLarge(String),
    /// Inconsistent or invalid (gRPC INVALID_ARGUMENT).
    #[error("{0}")]
    Malformed(String),
}

/// Bytes of one component of an attribute type (`None`: unspecified or unknown).
pub fn scalar_size(t: i32) -> Option<usize> {
    use pb::ScalarType::*;
    match pb::ScalarType::try_from(t).ok()? {
        Int8 | Uint8 => Some(1),
        Int16 | Uint16 => Some(2),
        Int32 | Uint32 | Float32 => Some(4),
        Float64 => Some(8),
        Unspecified => None,
    }
}

/// Bytes an attribute of `n` points must hold (u64: a hostile header's
/// product cannot wrap).
fn attribute_bytes(a: &pb::Attribute, n: u64) -> Result<u64, MessageError> {
    let size = scalar_size(a.r#type).ok_or_else(|| {
        MessageError::Malformed(format!("attribute '{}' has no scalar type", a.name))
    })?;
    Ok(n * a.components.max(1) as u64 * size as u64)
}

/// Positions of a message cloud, validated: point limit, byte counts,
/// attribute sizes, finiteness.
pub fn decode_positions(
    cloud: &pb::Cloud,
    max_points: usize,
) -> Result<Vec<[f64; 3]>, MessageError> {
    let n = cloud.num_points as usize;
    if n > max_points {
        return Err(MessageError::TooLarge(format!(
            "the cloud has {n} points, over the {max_points}-point limit"
        )));
    }
    let width = if cloud.positions_f64 { 8 } else { 4 };
    if cloud.positions.len() % (3 * width) != 0 {
        return Err(MessageError::Malformed(format!(
            "positions hold {} bytes, not a multiple of {} (x, y, z as float{})",
            cloud.positions.len(),
            3 * width,
            width * 8
        )));
    }
    if cloud.positions.len() / (3 * width) != n {
        return Err(MessageError::Malformed(format!(
            "num_points is {n} but positions hold {} points",
            cloud.positions.len() / (3 * width)
        )));
    }
    for a in &cloud.attributes {
        let want = attribute_bytes(a, n as u64)?;
        if a.data.len() as u64 != want {
            return Err(MessageError::Malformed(format!(
                "attribute '{}' holds {} bytes, expected {want}",
                a.name,
                a.data.len()
            )));
        }
    }
    let points: Vec<[f64; 3]> = if cloud.positions_f64 {
        cloud
            .positions
            .chunks_exact(24)
            .map(|c| [0, 1, 2].map(|i| f64::from_le_bytes(c[i * 8..i * 8 + 8].try_into().unwrap())))
            .collect()
    } else {
        cloud
            .positions
            .chunks_exact(12)
            .map(|c| {
                [0, 1, 2]
                    .map(|i| f32::from_le_bytes(c[i * 4..i * 4 + 4].try_into().unwrap()) as f64)
            })
            .collect()
    };
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(MessageError::Malformed(format!(
            "point {i} has a non-finite coordinate"
        )));
    }
    Ok(points)
}

/// Positions as a message holds them: x, y, z little-endian, float64 or float32.
pub fn encode_positions(points: &[[f64; 3]], f64_out: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * if f64_out { 24 } else { 12 });
    for p in points {
        for c in p {
            if f64_out {
                out.extend_from_slice(&c.to_le_bytes());
            } else {
                out.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
    }
    out
}

/// The data a `FilterChunked` header declares: positions, then each
/// attribute, in order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChunkLayout {
    /// Bytes of the positions, then of each attribute.
    pub sizes: Vec<u64>,
    /// All of them.
    pub total: u64,
}

impl ChunkLayout {
    /// The layout of a header's cloud, refused before any allocation where
    /// it is over the point limit or over `max_bytes_per_point` in all.
    pub fn of(
        cloud: &pb::Cloud,
        max_points: usize,
        max_bytes_per_point: u64,
    ) -> Result<Self, MessageError> {
        let n = cloud.num_points as usize;
        if n > max_points {
            return Err(MessageError::TooLarge(format!(
                "the cloud has {n} points, over the {max_points}-point limit"
            )));
        }
        let width = if cloud.positions_f64 { 24 } else { 12 };
        let mut sizes = vec![n as u64 * width];
        for a in &cloud.attributes {
            sizes.push(attribute_bytes(a, n as u64)?);
        }
        let total: u64 = sizes.iter().sum();
        if total > n as u64 * max_bytes_per_point {
            return Err(MessageError::TooLarge(format!(
                "the header declares {total} bytes for {n} points, over {max_bytes_per_point} bytes a point"
            )));
        }
        Ok(Self { sizes, total })
    }

    /// Puts the received data back into the header's cloud (positions and
    /// each attribute's bytes); `data` must be exactly [`ChunkLayout::total`] bytes.
    pub fn assemble(&self, cloud: &mut pb::Cloud, data: &[u8]) -> Result<(), MessageError> {
        if data.len() as u64 != self.total || self.sizes.len() != cloud.attributes.len() + 1 {
            return Err(MessageError::Malformed(format!(
                "got {} data bytes, the header declares {}",
                data.len(),
                self.total
            )));
        }
        let mut offset = self.sizes[0] as usize;
        cloud.positions = data[..offset].to_vec().into();
        for (a, size) in cloud.attributes.iter_mut().zip(&self.sizes[1..]) {
            a.data = data[offset..offset + *size as usize].to_vec().into();
            offset += *size as usize;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(points: &[[f64; 3]], f64_positions: bool) -> pb::Cloud {
        pb::Cloud {
            num_points: points.len() as u32,
            positions: encode_positions(points, f64_positions).into(),
            positions_f64: f64_positions,
            attributes: vec![pb::Attribute {
                name: "intensity".into(),
                r#type: pb::ScalarType::Uint16 as i32,
                components: 1,
                data: vec![0u8; 2 * points.len()].into(),
            }],
        }
    }

    #[test]
    fn positions_round_trip_in_both_widths() {
        let pts = [[1.0, -2.5, 3.25], [512_000.125, 4_100_000.5, 35.0]];
        assert_eq!(decode_positions(&cloud(&pts, true), 10).unwrap(), pts);
        let f32s = decode_positions(&cloud(&pts, false), 10).unwrap();
        assert_eq!(f32s[0], pts[0]);
    }

    #[test]
    fn inconsistent_messages_are_refused_with_the_reason() {
        let pts = [[0.0; 3]; 4];
        assert!(matches!(
            decode_positions(&cloud(&pts, false), 3),
            Err(MessageError::TooLarge(_))
        ));
        let mut c = cloud(&pts, false);
        c.num_points = 5;
        assert!(
            matches!(decode_positions(&c, 10), Err(MessageError::Malformed(m)) if m.contains("num_points"))
        );
        let mut c = cloud(&pts, false);
        c.attributes[0].data = vec![0u8; 7].into();
        assert!(
            matches!(decode_positions(&c, 10), Err(MessageError::Malformed(m)) if m.contains("intensity"))
        );
        let mut c = cloud(&pts, false);
        c.attributes[0].r#type = 99;
        assert!(decode_positions(&c, 10).is_err());
        let c = cloud(&[[f64::NAN, 0.0, 0.0]], true);
        assert!(
            matches!(decode_positions(&c, 10), Err(MessageError::Malformed(m)) if m.contains("non-finite"))
        );
    }

    #[test]
    fn a_chunk_header_is_bounded_before_allocation_and_reassembles() {
        let pts = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let full = cloud(&pts, false);
        let mut header = full.clone();
        header.positions = Default::default();
        header.attributes[0].data = Default::default();
        let layout = ChunkLayout::of(&header, 10, 1024).unwrap();
        assert_eq!(layout.sizes, vec![24, 4]);
        let mut data = full.positions.to_vec();
        data.extend_from_slice(&full.attributes[0].data);
        layout.assemble(&mut header, &data).unwrap();
        assert_eq!(header, full);
        assert!(layout.assemble(&mut header, &data[1..]).is_err());

        // Four billion points of 200 float64 components (1,612 bytes a
        // point): refused from the header, before any data is taken.
        let mut huge = header.clone();
        huge.num_points = u32::MAX;
        huge.attributes[0].components = 200;
        huge.attributes[0].r#type = pb::ScalarType::Float64 as i32;
        assert!(matches!(
            ChunkLayout::of(&huge, usize::MAX, 1024),
            Err(MessageError::TooLarge(_))
        ));
    }
}
