//! A learned noise level per patch: a small MLP on statistics of the patch
//! that a training run labels for free (the noise it added), instead of a
//! hand-made residual estimator that reads fine geometry as noise.
//!
//! Its input ([`patch_features`]) is, per patch of points in unit-sphere
//! units (the pipeline's patch frame):
//! * the per-channel mean and standard deviation over the points of E_L's
//!   first two layers' outputs (the published VelocityModule's, frozen in
//!   every `paper` and `lite` model this project trains, so one head serves
//!   them; a model of other widths gets no learned levels): the velocity
//!   network's own view of the local geometry and noise;
//! * the log of the patch's RMS radius about its centroid (the point
//!   spacing, against which noise is large or small);
//! * for the 8, 16 and 32 nearest points of every point, the log of the
//!   thickness of the neighbourhood (√ of its covariance's smallest
//!   eigenvalue), pooled as its 10th, 25th and 50th percentiles over the
//!   patch: the classical local-plane residual at three reaches, from which
//!   the network can tell noise (thick at every reach) from curvature and
//!   nearby sheets (thick only at wide reaches).
//!
//! Its output is ln σ of the patch's noise in the patch frame, σ the RMS per
//! coordinate of the noise vectors (so one scale for every noise kind:
//! Gaussian σ, uniform in the ball of radius r r/√5, Laplace b·√2). A clean
//! patch is labelled [`NoiseHead::FLOOR`]; readings at the floor mean clean.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use burn::tensor::activation::relu;
use rayon::prelude::*;

use crate::cpu::Rows;
use crate::cpu_forward::{LongFrontRows, long_first_layers};
use crate::network::HybridPf;

/// Patches read together by [`NoiseEstimator::patch_levels`].
const LEVEL_BATCH: usize = 16;

/// Neighbourhood sizes of the thickness statistics.
pub const THICKNESS_NEIGHBOURS: [usize; 3] = [8, 16, 32];
/// Percentiles of the thickness statistics over a patch's points.
pub const THICKNESS_QUANTILES: [f64; 3] = [0.1, 0.25, 0.5];

/// The length of [`patch_features`]'s row for E_L layers of `c1` and `c2` channels.
pub fn feature_count(c1: usize, c2: usize) -> usize {
    2 * (c1 + c2) + 1 + THICKNESS_NEIGHBOURS.len() * THICKNESS_QUANTILES.len()
}

/// One row of features per patch of `x` ([B, N, 3]), from E_L's first two
/// layers on it (`front`, [`crate::cpu_forward::long_first_layers`]).
/// Needs more than 32 points per patch (the first graph's k).
pub fn patch_features(x: &Rows, front: &LongFrontRows) -> Vec<f32> {
    let (b, n) = (x.b, x.n);
    let k = front.graph1.len() / (b * n);
    // Patch by patch in parallel: the thickness statistics (three
    // covariances per point) are most of a level's cost.
    let rows: Vec<Vec<f32>> = (0..b)
        .into_par_iter()
        .map(|p| {
            let mut out = Vec::with_capacity(feature_count(front.h1.c, front.h2.c));
            for h in [&front.h1, &front.h2] {
                let rows = &h.values[p * n * h.c..(p + 1) * n * h.c];
                let (mean, std) = channel_moments(rows, h.c);
                out.extend(mean);
                out.extend(std);
            }
            let points = &x.values[p * n * 3..(p + 1) * n * 3];
            out.push(rms_radius(points).max(1e-12).ln() as f32);
            let graph = &front.graph1[p * n * k..(p + 1) * n * k];
            out.extend(thickness_quantiles(points, graph, k));
            out
        })
        .collect();
    rows.concat()
}

/// Per channel, the mean and standard deviation over the rows.
fn channel_moments(rows: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (rows.len() / c).max(1) as f64;
    let mut sum = vec![0.0f64; c];
    let mut sq = vec![0.0f64; c];
    for row in rows.chunks_exact(c) {
        for (j, &v) in row.iter().enumerate() {
            sum[j] += v as f64;
            sq[j] += (v as f64) * (v as f64);
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| ((q / n - m * m).max(0.0)).sqrt() as f32)
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

fn rms_radius(points: &[f32]) -> f64 {
    let n = (points.len() / 3).max(1) as f64;
    let mut centre = [0.0f64; 3];
    for p in points.chunks_exact(3) {
        for a in 0..3 {
            centre[a] += p[a] as f64 / n;
        }
    }
    let ms: f64 = points
        .chunks_exact(3)
        .map(|p| {
            (0..3)
                .map(|a| (p[a] as f64 - centre[a]).powi(2))
                .sum::<f64>()
        })
        .sum::<f64>()
        / n;
    ms.sqrt()
}

/// For each size in [`THICKNESS_NEIGHBOURS`], the [`THICKNESS_QUANTILES`] of
/// ln √λ_min of every point's nearest points (from its `k`-neighbour graph
/// row, ordered here by distance).
fn thickness_quantiles(points: &[f32], graph: &[i32], k: usize) -> Vec<f32> {
    let n = points.len() / 3;
    let at = |i: usize| [0, 1, 2].map(|a| points[i * 3 + a] as f64);
    let mut per_size: Vec<Vec<f64>> = vec![Vec::with_capacity(n); THICKNESS_NEIGHBOURS.len()];
    let mut order: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
    for i in 0..n {
        let centre = at(i);
        order.clear();
        order.push((0.0, i));
        for &j in &graph[i * k..(i + 1) * k] {
            let j = j as usize;
            if j != i {
                let q = at(j);
                order.push(((0..3).map(|a| (q[a] - centre[a]).powi(2)).sum(), j));
            }
        }
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (s, &size) in THICKNESS_NEIGHBOURS.iter().enumerate() {
            let members: Vec<[f64; 3]> = order.iter().take(size).map(|&(_, j)| at(j)).collect();
            let thickness = smallest_eigenvalue(&covariance(&members)).max(0.0).sqrt();
            per_size[s].push(thickness.max(1e-9).ln());
        }
    }
    let mut out = Vec::with_capacity(THICKNESS_NEIGHBOURS.len() * THICKNESS_QUANTILES.len());
    for mut values in per_size {
        values.sort_by(f64::total_cmp);
        for q in THICKNESS_QUANTILES {
            let idx = ((values.len() - 1) as f64 * q).round() as usize;
            out.push(values[idx] as f32);
        }
    }
    out
}

/// Upper triangle (xx, xy, xz, yy, yz, zz) of the points' covariance.
fn covariance(points: &[[f64; 3]]) -> [f64; 6] {
    let n = points.len().max(1) as f64;
    let mut m = [0.0f64; 3];
    for p in points {
        for a in 0..3 {
            m[a] += p[a] / n;
        }
    }
    let mut c = [0.0f64; 6];
    for p in points {
        let d = [p[0] - m[0], p[1] - m[1], p[2] - m[2]];
        c[0] += d[0] * d[0];
        c[1] += d[0] * d[1];
        c[2] += d[0] * d[2];
        c[3] += d[1] * d[1];
        c[4] += d[1] * d[2];
        c[5] += d[2] * d[2];
    }
    c.map(|v| v / n)
}

/// The smallest eigenvalue of a symmetric 3 × 3 matrix (its upper
/// triangle), in closed form (the trigonometric solution of the
/// characteristic cubic).
fn smallest_eigenvalue(c: &[f64; 6]) -> f64 {
    let [a00, a01, a02, a11, a12, a22] = *c;
    let off = a01 * a01 + a02 * a02 + a12 * a12;
    let trace = a00 + a11 + a22;
    if off <= 1e-30 * trace.abs().max(1e-300) {
        return a00.min(a11).min(a22);
    }
    let q = trace / 3.0;
    let (b00, b11, b22) = (a00 - q, a11 - q, a22 - q);
    let p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off;
    let p = (p2 / 6.0).sqrt();
    let det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02);
    let r = (det / (2.0 * p * p * p)).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    // The three roots are q + 2p·cos(φ + 2πj/3); j = 1 is the smallest.
    q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
}

#[derive(Config, Debug, PartialEq)]
pub struct NoiseHeadConfig {
    /// Length of a feature row ([`feature_count`]).
    pub features: usize,
    /// Widths of the hidden layers (ReLU after each).
    pub hidden: Vec<usize>,
}

impl NoiseHeadConfig {
    pub fn init(&self, device: &Device) -> NoiseHead {
        let mut widths = vec![self.features];
        widths.extend(&self.hidden);
        widths.push(1);
        NoiseHead {
            layers: widths
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
        }
    }
}

/// The MLP: standardised features → ln σ.
#[derive(Module, Debug)]
pub struct NoiseHead {
    pub layers: Vec<Linear>,
}

impl NoiseHead {
    /// The lowest σ the head is trained to read (0.05 % of the unit
    /// sphere's radius): the label of clean patches, and of noisy ones
    /// quieter than that.
    pub const FLOOR: f64 = 5e-4;

    /// `x`: [B, F] standardised features → [B] ln σ.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<1> {
        let last = self.layers.len() - 1;
        let mut h = x;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(h);
            if i < last {
                h = relu(h);
            }
        }
        let [b, _] = h.dims();
        h.reshape([b])
    }
}

/// A head and what it reads: its config and the standardisation of its
/// features (mean and scale per feature, from its training set).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseHeadMeta {
    pub architecture: String,
    pub features: usize,
    pub hidden: Vec<usize>,
    pub input_mean: Vec<f32>,
    pub input_scale: Vec<f32>,
    /// Where the head comes from, in words.
    pub provenance: String,
    /// [`front_fingerprint`] of the model whose E_L layers it was fitted
    /// on: another front gives other features, which the head would
    /// misread. `None` in a description that predates it (then only the
    /// widths are checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front: Option<String>,
    /// The patch size it was fitted on: its features (E_L's statistics,
    /// the RMS radius) depend on it, so patches of another size get no
    /// learned level. `None`: any size.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patch_points: Option<usize>,
}

impl NoiseHeadMeta {
    pub const ARCHITECTURE: &'static str = "noise-head";

    pub fn config(&self) -> NoiseHeadConfig {
        NoiseHeadConfig::new(self.features, self.hidden.clone())
    }

    /// Standardises feature rows in place.
    pub fn standardise(&self, rows: &mut [f32]) {
        for row in rows.chunks_exact_mut(self.features) {
            for ((v, m), s) in row.iter_mut().zip(&self.input_mean).zip(&self.input_scale) {
                *v = (*v - m) / s;
            }
        }
    }
}

/// A loaded head with its description.
#[derive(Clone, Debug)]
pub struct NoiseEstimator {
    pub head: NoiseHead,
    pub meta: NoiseHeadMeta,
}

impl NoiseEstimator {
    /// σ per patch (patch-frame units) from [`patch_features`] rows; none
    /// where the rows are not whole rows of the head's width.
    pub fn levels(&self, features: &[f32], device: &Device) -> Vec<f64> {
        let mut rows = features.to_vec();
        self.meta.standardise(&mut rows);
        let b = rows.len() / self.meta.features;
        if b == 0 || rows.len() != b * self.meta.features {
            return Vec::new();
        }
        let x = Tensor::<2>::from_data(TensorData::new(rows, [b, self.meta.features]), device);
        self.head
            .forward(x)
            .into_data()
            .iter::<f32>()
            .map(|v| (v as f64).exp())
            .collect()
    }

    /// σ of each patch (lists of equally many points in unit-sphere units,
    /// the pipeline's patch frame), with E_L's first two layers of `front`
    /// (run with the CPU kernels whatever `device` the head is on). `None`
    /// where a patch has too few points for the first graph, is not of the
    /// size the head was fitted on, or `front`'s layers are not the widths
    /// the head was fitted on.
    pub fn patch_levels(
        &self,
        front: &HybridPf,
        patches: &[Vec<[f32; 3]>],
        device: &Device,
    ) -> Option<Vec<f64>> {
        let n = patches.first()?.len();
        if n <= front.k
            || patches.iter().any(|p| p.len() != n)
            || self.meta.patch_points.is_some_and(|fitted| fitted != n)
        {
            return None;
        }
        let mut levels = Vec::with_capacity(patches.len());
        for chunk in patches.chunks(LEVEL_BATCH) {
            let x = Rows {
                values: chunk
                    .iter()
                    .flat_map(|p| p.iter().flatten().copied())
                    .collect(),
                b: chunk.len(),
                n,
                c: 3,
            };
            let layers = long_first_layers(front, &x);
            if feature_count(layers.h1.c, layers.h2.c) != self.meta.features {
                return None;
            }
            levels.extend(self.levels(&patch_features(&x, &layers), device));
        }
        Some(levels)
    }

    /// Writes the record (`.bpk`) and its description (`.json` beside it).
    pub fn save(&self, record: &std::path::Path) -> Result<(), String> {
        self.head
            .clone()
            .save_file(record)
            .map_err(|e| format!("{}: {e}", record.display()))?;
        let json = serde_json::to_string_pretty(&self.meta).expect("meta serialises");
        std::fs::write(record.with_extension("json"), json + "\n")
            .map_err(|e| format!("{}: {e}", record.display()))
    }

    /// Reads a record and its description.
    pub fn load(record: &std::path::Path, device: &Device) -> Result<Self, String> {
        let meta_file = record.with_extension("json");
        let json = std::fs::read_to_string(&meta_file)
            .map_err(|e| format!("{}: {e}", meta_file.display()))?;
        let bytes = std::fs::read(record).map_err(|e| format!("{}: {e}", record.display()))?;
        Self::from_bytes(&bytes, &json, &record.display().to_string(), device)
    }

    /// A record's bytes and its description's JSON (`origin` names them in errors).
    pub fn from_bytes(
        record: &[u8],
        meta_json: &str,
        origin: &str,
        device: &Device,
    ) -> Result<Self, String> {
        let meta: NoiseHeadMeta =
            serde_json::from_str(meta_json).map_err(|e| format!("{origin} (description): {e}"))?;
        if meta.architecture != NoiseHeadMeta::ARCHITECTURE
            || meta.input_mean.len() != meta.features
            || meta.input_scale.len() != meta.features
        {
            return Err(format!("{origin}: not a noise head description"));
        }
        let loaded = ModuleRecord::from_bytes(Bytes::from_bytes_vec(record.to_vec()))
            .map_err(|e| format!("{origin}: {e}"))?;
        let head = meta
            .config()
            .init(device)
            .try_load_record(loaded)
            .map_err(|e| format!("{origin}: {e}"))?;
        Ok(Self { head, meta })
    }

    /// Whether the head reads `front`'s E_L layers: their widths give its
    /// feature count, and their weights are the ones it was fitted on
    /// (where its description records them). Else why not.
    pub fn check_front(&self, front: &HybridPf) -> Result<(), String> {
        let encoder = &front.long_encoder;
        let widths = (encoder.conv1.c_out(), encoder.conv2.c_out());
        let features = feature_count(widths.0, widths.1);
        if features != self.meta.features {
            return Err(format!(
                "the noise head reads {} features; this model's E_L layers ({} and {} channels) give {features}",
                self.meta.features, widths.0, widths.1
            ));
        }
        match &self.meta.front {
            Some(fitted) if *fitted != front_fingerprint(front) => Err(format!(
                "the noise head was fitted on other E_L weights (fingerprint {fitted}, this model's {})",
                front_fingerprint(front)
            )),
            _ => Ok(()),
        }
    }
}

/// An identity of the layers [`patch_features`] reads: FNV-1a (64-bit) over
/// the neighbour counts of E_L's first two graphs and the bits of every
/// parameter of its first two EdgeConv layers, as 16 hex digits. Written
/// here because it must be the same on every machine and Rust version
/// (std's `DefaultHasher` promises neither) and is ten lines.
pub fn front_fingerprint(model: &HybridPf) -> String {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut hash = OFFSET;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            hash = (hash ^ b as u64).wrapping_mul(PRIME);
        }
    };
    let encoder = &model.long_encoder;
    eat(&(model.k as u64).to_le_bytes());
    eat(&(encoder.k as u64).to_le_bytes());
    for conv in [&encoder.conv1, &encoder.conv2] {
        for linear in conv.linears() {
            let weight = linear.weight.val().into_data();
            for v in weight.iter::<f32>() {
                eat(&v.to_bits().to_le_bytes());
            }
            if let Some(bias) = &linear.bias {
                for v in bias.val().into_data().iter::<f32>() {
                    eat(&v.to_bits().to_le_bytes());
                }
            }
        }
        eat(&[conv.activation as u8]);
    }
    format!("{hash:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smallest_eigenvalue_of_known_matrices() {
        // diag(3, 1, 2) rotated 45° about z: eigenvalues 3, 1, 2.
        let (c, s) = (0.5f64.sqrt(), 0.5f64.sqrt());
        let d = [3.0, 1.0, 2.0];
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let m = |i: usize, j: usize| (0..3).map(|k| r[i][k] * d[k] * r[j][k]).sum::<f64>();
        let upper = [m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2)];
        assert!((smallest_eigenvalue(&upper) - 1.0).abs() < 1e-12);
        assert_eq!(smallest_eigenvalue(&[2.0, 0.0, 0.0, 5.0, 0.0, 0.5]), 0.5);
        // diag(0.3, 2, 5) under a rotation with every off-diagonal term.
        let (a, b, g) = (0.4f64, -1.1f64, 2.3f64);
        let rx = [
            [1.0, 0.0, 0.0],
            [0.0, a.cos(), -a.sin()],
            [0.0, a.sin(), a.cos()],
        ];
        let ry = [
            [b.cos(), 0.0, b.sin()],
            [0.0, 1.0, 0.0],
            [-b.sin(), 0.0, b.cos()],
        ];
        let rz = [
            [g.cos(), -g.sin(), 0.0],
            [g.sin(), g.cos(), 0.0],
            [0.0, 0.0, 1.0],
        ];
        let mul = |p: [[f64; 3]; 3], q: [[f64; 3]; 3]| {
            [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| p[i][k] * q[k][j]).sum::<f64>()))
        };
        let r = mul(rz, mul(ry, rx));
        let d = [0.3, 2.0, 5.0];
        let m = |i: usize, j: usize| (0..3).map(|k| r[i][k] * d[k] * r[j][k]).sum::<f64>();
        let upper = [m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2)];
        assert!(upper[1].abs() > 0.1 && upper[2].abs() > 0.1 && upper[4].abs() > 0.1);
        assert!((smallest_eigenvalue(&upper) - 0.3).abs() < 1e-12);
        // A flat neighbourhood has no thickness.
        let flat: Vec<[f64; 3]> = (0..16)
            .map(|i| [(i % 4) as f64, (i / 4) as f64, 0.0])
            .collect();
        assert!(smallest_eigenvalue(&covariance(&flat)).abs() < 1e-12);
    }

    #[test]
    fn thickness_reads_the_noise_of_a_plane() {
        // A 40 × 40 grid plane of spacing 0.01 with a ±0.002 checkerboard
        // offset: every neighbourhood is about 0.002 thick.
        let mut points = Vec::new();
        for i in 0..1600 {
            let z = if (i % 40 + i / 40) % 2 == 0 {
                0.002
            } else {
                -0.002
            };
            points.extend([(i % 40) as f32 * 0.01, (i / 40) as f32 * 0.01, z]);
        }
        let k = 32;
        let graph: Vec<i32> = (0..1600)
            .flat_map(|i: usize| {
                let mut by: Vec<(f32, i32)> = (0..1600)
                    .map(|j: usize| {
                        let d: f32 = (0..3)
                            .map(|a| (points[i * 3 + a] - points[j * 3 + a]).powi(2))
                            .sum();
                        (d, j as i32)
                    })
                    .collect();
                by.sort_by(|a, b| a.0.total_cmp(&b.0));
                by.into_iter().take(k).map(|(_, j)| j).collect::<Vec<_>>()
            })
            .collect();
        let q = thickness_quantiles(&points, &graph, k);
        assert_eq!(q.len(), 9);
        for v in q {
            assert!((v.exp() - 0.002).abs() < 0.0005, "{}", v.exp());
        }
    }

    #[test]
    fn a_head_round_trips_through_its_files() {
        let device = Device::flex();
        let features = feature_count(4, 5);
        let head = NoiseHeadConfig::new(features, vec![8]).init(&device);
        let meta = NoiseHeadMeta {
            architecture: NoiseHeadMeta::ARCHITECTURE.into(),
            features,
            hidden: vec![8],
            input_mean: vec![0.5; features],
            input_scale: vec![2.0; features],
            provenance: "test".into(),
            front: None,
            patch_points: None,
        };
        let estimator = NoiseEstimator { head, meta };
        let dir = std::env::temp_dir().join(format!("noise-head-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("head.bpk");
        estimator.save(&path).unwrap();
        let loaded = NoiseEstimator::load(&path, &device).unwrap();
        assert_eq!(loaded.meta, estimator.meta);
        let rows: Vec<f32> = (0..2 * features).map(|i| i as f32 * 0.01).collect();
        assert_eq!(
            loaded.levels(&rows, &device),
            estimator.levels(&rows, &device)
        );
        assert_eq!(loaded.levels(&rows, &device).len(), 2);
        // Rows of another width are not read.
        assert!(loaded.levels(&rows[1..], &device).is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_head_reads_only_the_front_it_was_fitted_on() {
        let device = Device::flex();
        let fitted = crate::HybridPfConfig::fast().init(&device);
        let other = crate::HybridPfConfig::fast().init(&device);
        assert_eq!(
            front_fingerprint(&fitted),
            front_fingerprint(&fitted.clone())
        );
        assert_ne!(front_fingerprint(&fitted), front_fingerprint(&other));
        let encoder = &fitted.long_encoder;
        let features = feature_count(encoder.conv1.c_out(), encoder.conv2.c_out());
        let meta = |front: Option<String>, features: usize| NoiseHeadMeta {
            architecture: NoiseHeadMeta::ARCHITECTURE.into(),
            features,
            hidden: vec![4],
            input_mean: vec![0.0; features],
            input_scale: vec![1.0; features],
            provenance: "test".into(),
            front,
            patch_points: None,
        };
        let estimator = |meta: NoiseHeadMeta| NoiseEstimator {
            head: meta.config().init(&device),
            meta,
        };
        let pinned = estimator(meta(Some(front_fingerprint(&fitted)), features));
        assert!(pinned.check_front(&fitted).is_ok());
        assert!(
            pinned
                .check_front(&other)
                .unwrap_err()
                .contains("other E_L weights")
        );
        // A description without a fingerprint is checked on the widths alone.
        assert!(estimator(meta(None, features)).check_front(&other).is_ok());
        let wider = estimator(meta(None, features + 2));
        assert!(wider.check_front(&fitted).unwrap_err().contains("features"));
    }
}
