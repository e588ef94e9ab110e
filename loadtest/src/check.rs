//! Every accepted answer is checked: point count, attributes byte for byte
//! (so order too, through the index attribute), and positions against a
//! reference answer for the same input within a tolerance.

use hybridpf_pointcloud::ply::{ReadLimits, read_ply};

use crate::payload::Payload;
use crate::pb;

/// A decoded answer.
#[derive(Clone, Debug)]
pub struct Answer {
    pub positions: Vec<[f64; 3]>,
    pub attributes: Vec<(String, Vec<u8>)>,
}

impl Answer {
    pub fn from_ply(bytes: &[u8]) -> Result<Self, String> {
        let limits = ReadLimits {
            max_bytes: usize::MAX,
            max_header_bytes: 1 << 20,
            max_points: 50_000_000,
        };
        let cloud =
            read_ply(bytes, &limits).map_err(|e| format!("the answer is not a PLY: {e}"))?;
        let attributes = cloud
            .attributes()
            .filter_map(|p| match &p.column {
                hybridpf_pointcloud::cloud::Column::Scalar(b) => Some((p.name.clone(), b.clone())),
                _ => None,
            })
            .collect();
        Ok(Self {
            positions: cloud.positions,
            attributes,
        })
    }

    pub fn from_message(cloud: &pb::Cloud) -> Result<Self, String> {
        let width = if cloud.positions_f64 { 8 } else { 4 };
        let bytes: &[u8] = &cloud.positions;
        if bytes.len() != cloud.num_points as usize * 3 * width {
            return Err(format!(
                "{} position bytes for {} points",
                bytes.len(),
                cloud.num_points
            ));
        }
        let values: Vec<f64> = if cloud.positions_f64 {
            bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        } else {
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
                .collect()
        };
        Ok(Self {
            positions: values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            attributes: cloud
                .attributes
                .iter()
                .map(|a| (a.name.clone(), a.data.to_vec()))
                .collect(),
        })
    }
}

/// Checks `answer` against what was sent and the reference answer; returns
/// the largest position deviation from the reference, relative to the radius.
pub fn check(
    answer: &Answer,
    sent: &Payload,
    reference: &Answer,
    tolerance: f64,
) -> Result<f64, String> {
    if answer.positions.len() != sent.points {
        return Err(format!(
            "{} points came back for {} sent",
            answer.positions.len(),
            sent.points
        ));
    }
    for (name, bytes) in &sent.attributes {
        match answer.attributes.iter().find(|(n, _)| n == name) {
            None => return Err(format!("attribute '{name}' did not come back")),
            Some((_, got)) if got != bytes => {
                let row = got.iter().zip(bytes).position(|(a, b)| a != b).unwrap_or(0);
                return Err(format!(
                    "attribute '{name}' differs (from byte {row}: order or values changed)"
                ));
            }
            Some(_) => {}
        }
    }
    let mut worst = 0.0f64;
    for (a, r) in answer.positions.iter().zip(&reference.positions) {
        let d = ((a[0] - r[0]).powi(2) + (a[1] - r[1]).powi(2) + (a[2] - r[2]).powi(2)).sqrt();
        if !d.is_finite() {
            return Err("a position is not finite".into());
        }
        worst = worst.max(d / sent.radius);
    }
    if worst > tolerance {
        return Err(format!(
            "positions differ from the reference answer by up to {worst:.3e} of the radius (tolerance {tolerance:.1e})"
        ));
    }
    Ok(worst)
}
