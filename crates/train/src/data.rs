//! Training data (model-spec §3.1–3.2): clean clouds sampled once from the
//! training meshes and cached, then one index-paired noisy/clean patch per
//! sample, drawn on the fly.

use std::path::{Path, PathBuf};

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::UnitSphere;
use hybridpf_pointcloud::sampling::sample_blue_noise;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use thiserror::Error;

/// Resolutions every training shape is sampled at.
pub const RESOLUTIONS: [usize; 3] = [10_000, 30_000, 50_000];

/// Meshes held aside for validation (never trained on); named in the model
/// card. Of every kind users bring: seven CAD and mechanical parts (flat
/// faces and sharp edges: `cross`, `part`, `dragknob`, `spool`; teeth:
/// `pinion`; thin walls between holes: `holes`; thin blades: `blade`) and
/// six organic or thin-limbed shapes (`bones`, `cactus`, `helmet`,
/// `lion-head`, `nefertiti`, `tripod`). Until the release model card says
/// otherwise, the shipped model was trained before this split and saw
/// eight of them (all but the first five-mesh split: cactus, helmet,
/// nefertiti, pinion, tripod).
pub const VALIDATION_MESHES: [&str; 13] = [
    "blade",
    "bones",
    "cactus",
    "cross",
    "dragknob",
    "helmet",
    "holes",
    "lion-head",
    "nefertiti",
    "part",
    "pinion",
    "spool",
    "tripod",
];

/// Noise scale of the training pairs, in unit-sphere radii (σ_H).
pub const SIGMA_H: f32 = 0.02;

/// The noise level of each training patch.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseLevels {
    /// One σ for every patch (the paper's σ_H = 2 %).
    Fixed(f32),
    /// σ drawn per patch, log-uniform in [min, max]: a network trained at
    /// one σ treats every cloud as that noisy (it pulls the two sides of
    /// thin parts together at 0.5 %, where 2 % noise would hide them).
    LogUniform { min: f32, max: f32 },
}

impl Default for NoiseLevels {
    fn default() -> Self {
        NoiseLevels::Fixed(SIGMA_H)
    }
}

impl NoiseLevels {
    fn draw(&self, rng: &mut ChaCha8Rng) -> f32 {
        match *self {
            NoiseLevels::Fixed(sigma) => sigma,
            NoiseLevels::LogUniform { min, max } => {
                (min.ln() + rng.random::<f32>() * (max.ln() - min.ln())).exp()
            }
        }
    }
}

/// Seed of the cached blue-noise samples (fixed, so every session sees the same data).
const SAMPLE_SEED: u64 = 0x5eed_c10d;

#[derive(Debug, Error)]
pub enum DataError {
    #[error("cannot read the mesh folder {path}: {message}")]
    Folder { path: PathBuf, message: String },
    #[error("mesh {path}: {message}")]
    Mesh { path: PathBuf, message: String },
    #[error("cache {path}: {message}")]
    Cache { path: PathBuf, message: String },
    #[error("no training meshes left in {0} after holding the validation meshes aside")]
    NoTrainingMeshes(PathBuf),
}

/// A mesh by name, with its path.
#[derive(Clone, Debug)]
pub struct MeshFile {
    pub name: String,
    pub path: PathBuf,
}

/// The meshes of a folder split into training and validation, sorted by name.
pub fn split_meshes(folder: &Path) -> Result<(Vec<MeshFile>, Vec<MeshFile>), DataError> {
    let entries = std::fs::read_dir(folder).map_err(|e| DataError::Folder {
        path: folder.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut meshes: Vec<MeshFile> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase)
                    .as_deref(),
                Some("off" | "ply" | "obj")
            )
        })
        .map(|path| MeshFile {
            name: path
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned(),
            path,
        })
        .collect();
    meshes.sort_by(|a, b| a.name.cmp(&b.name));
    let (val, train): (Vec<_>, Vec<_>) = meshes
        .into_iter()
        .partition(|m| VALIDATION_MESHES.contains(&m.name.as_str()));
    if train.is_empty() {
        return Err(DataError::NoTrainingMeshes(folder.to_path_buf()));
    }
    Ok((train, val))
}

pub fn load_mesh(file: &MeshFile) -> Result<TriangleMesh, DataError> {
    TriangleMesh::load(&file.path).map_err(|e| DataError::Mesh {
        path: file.path.clone(),
        message: e.to_string(),
    })
}

/// A blue-noise sample of `mesh` with `n` points in the mesh's own coordinates,
/// read from `cache` or made and written there.
pub fn cached_sample(cache: &Path, file: &MeshFile, n: usize) -> Result<Vec<[f64; 3]>, DataError> {
    let path = cache.join(format!("{}-{n}-{SAMPLE_SEED:x}.xyz64", file.name));
    let err = |message: String| DataError::Cache {
        path: path.clone(),
        message,
    };
    if let Ok(bytes) = std::fs::read(&path) {
        if bytes.len() == n * 24 {
            return Ok(bytes
                .chunks_exact(24)
                .map(|c| {
                    let f = |o: usize| f64::from_le_bytes(c[o..o + 8].try_into().expect("8 bytes"));
                    [f(0), f(8), f(16)]
                })
                .collect());
        }
    }
    let mesh = load_mesh(file)?;
    let points = sample_blue_noise(&mesh, n, SAMPLE_SEED ^ n as u64);
    std::fs::create_dir_all(cache).map_err(|e| err(e.to_string()))?;
    let bytes: Vec<u8> = points
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| err(e.to_string()))?;
    std::fs::rename(&tmp, &path).map_err(|e| err(e.to_string()))?;
    Ok(points)
}

/// One training shape: its clean clouds at every resolution, on the unit sphere.
pub struct TrainingShape {
    pub name: String,
    pub clouds: Vec<Vec<[f32; 3]>>,
}

/// Loads (sampling on first use) every training shape at every resolution, in parallel.
pub fn load_training_shapes(
    cache: &Path,
    meshes: &[MeshFile],
) -> Result<Vec<TrainingShape>, DataError> {
    meshes
        .par_iter()
        .map(|file| {
            let clouds = RESOLUTIONS
                .iter()
                .map(|&n| {
                    let points = cached_sample(cache, file, n)?;
                    let sphere = UnitSphere::of(&points).expect("a sample has points");
                    Ok(points
                        .iter()
                        .map(|p| sphere.apply(p).map(|c| c as f32))
                        .collect())
                })
                .collect::<Result<Vec<_>, DataError>>()?;
            Ok(TrainingShape {
                name: file.name.clone(),
                clouds,
            })
        })
        .collect()
}

/// A batch of index-paired patches, each [patch_size × 3] row-major and
/// centred on its seed's interpolated position (spec §3.2 step 7).
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub patches: usize,
    pub patch_size: usize,
    /// x0: the noisy points.
    pub noisy: Vec<f32>,
    /// x1: the same points, clean.
    pub clean: Vec<f32>,
    /// x_t = t·x1 + (1 − t)·x0, one t per patch.
    pub interpolated: Vec<f32>,
}

/// Draws batch number `index` of a run seeded with `seed`: the same batch
/// every time, so a resumed run continues the same data stream.
pub fn draw_batch(
    shapes: &[TrainingShape],
    patches: usize,
    patch_size: usize,
    noise: NoiseLevels,
    seed: u64,
    index: u64,
) -> Batch {
    let per_patch: Vec<[Vec<f32>; 3]> = (0..patches)
        .into_par_iter()
        .map(|p| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(index.wrapping_mul(1 << 16).wrapping_add(p as u64));
            draw_patch(shapes, patch_size, noise, &mut rng)
        })
        .collect();
    let mut batch = Batch {
        patches,
        patch_size,
        noisy: Vec::with_capacity(patches * patch_size * 3),
        clean: Vec::with_capacity(patches * patch_size * 3),
        interpolated: Vec::with_capacity(patches * patch_size * 3),
    };
    for [noisy, clean, interpolated] in per_patch {
        batch.noisy.extend(noisy);
        batch.clean.extend(clean);
        batch.interpolated.extend(interpolated);
    }
    batch
}

/// One sample (spec §3.2): a random shape and resolution, Gaussian noise
/// of the patch's σ (σ_H, or drawn from `noise`) on every point, the patch_size nearest noisy points of a random noisy
/// seed, t ~ U(0, 1), centring on the seed's interpolated position, then a
/// random scale in [0.8, 1.2] and a random rotation about x, y and z.
/// Scaling and rotating after selecting is the same as before (kNN and the
/// centring commute with similarities) and only touches the patch.
fn draw_patch(
    shapes: &[TrainingShape],
    patch_size: usize,
    noise: NoiseLevels,
    rng: &mut ChaCha8Rng,
) -> [Vec<f32>; 3] {
    let shape = &shapes[rng.random_range(0..shapes.len())];
    let clean = &shape.clouds[rng.random_range(0..shape.clouds.len())];
    let n = clean.len();
    let k = patch_size.min(n);
    let sigma = noise.draw(rng);
    let noisy: Vec<[f32; 3]> = clean
        .iter()
        .map(|p| {
            let e: [f32; 3] = [
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
                rng.sample(StandardNormal),
            ];
            [0, 1, 2].map(|a| p[a] + sigma * e[a])
        })
        .collect();
    let seed = rng.random_range(0..n);
    let s = noisy[seed];
    let mut order: Vec<(f32, u32)> = noisy
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let d: f32 = (0..3).map(|a| (p[a] - s[a]).powi(2)).sum();
            (d, i as u32)
        })
        .collect();
    let cmp = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if k < n {
        order.select_nth_unstable_by(k - 1, cmp);
    }
    order.truncate(k);
    order.sort_unstable_by(cmp);

    let t: f32 = rng.random_range(1e-8..1.0);
    let centre = [0, 1, 2].map(|a| t * clean[seed][a] + (1.0 - t) * s[a]);
    let scale: f32 = rng.random_range(0.8..1.2);
    let rotation = random_rotation(rng);
    let place = |p: [f32; 3]| {
        let c = [0, 1, 2].map(|a| (p[a] - centre[a]) * scale);
        [0, 1, 2].map(|r| (0..3).map(|a| rotation[r][a] * c[a]).sum::<f32>())
    };
    let mut out = [
        Vec::with_capacity(k * 3),
        Vec::with_capacity(k * 3),
        Vec::with_capacity(k * 3),
    ];
    for &(_, i) in &order {
        let x0 = place(noisy[i as usize]);
        let x1 = place(clean[i as usize]);
        let xt = [0, 1, 2].map(|a| t * x1[a] + (1.0 - t) * x0[a]);
        out[0].extend(x0);
        out[1].extend(x1);
        out[2].extend(xt);
    }
    out
}

/// R = Rz·Ry·Rx, each angle uniform in [−π, π).
fn random_rotation(rng: &mut ChaCha8Rng) -> [[f32; 3]; 3] {
    let pi = std::f32::consts::PI;
    let [a, b, c]: [f32; 3] = [0, 1, 2].map(|_| rng.random_range(-pi..pi));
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
        [c.cos(), -c.sin(), 0.0],
        [c.sin(), c.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    mul(rz, mul(ry, rx))
}

fn mul(a: [[f32; 3]; 3], b: [[f32; 3]; 3]) -> [[f32; 3]; 3] {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_shape() -> TrainingShape {
        let cloud: Vec<[f32; 3]> = (0..2500)
            .map(|i| {
                [
                    (i % 50) as f32 / 50.0 - 0.5,
                    (i / 50) as f32 / 50.0 - 0.5,
                    0.0,
                ]
            })
            .collect();
        TrainingShape {
            name: "grid".into(),
            clouds: vec![cloud],
        }
    }

    #[test]
    fn batches_are_reproducible_and_differ_by_index() {
        let shapes = vec![grid_shape()];
        let fixed = NoiseLevels::default();
        let a = draw_batch(&shapes, 3, 100, fixed, 1, 5);
        assert_eq!(a, draw_batch(&shapes, 3, 100, fixed, 1, 5));
        assert_ne!(a, draw_batch(&shapes, 3, 100, fixed, 1, 6));
        assert_eq!(a.noisy.len(), 3 * 100 * 3);
    }

    #[test]
    fn pairs_share_indices_and_x_t_lies_between() {
        let shapes = vec![grid_shape()];
        let b = draw_batch(&shapes, 4, 200, NoiseLevels::default(), 9, 0);
        for p in 0..4 {
            let r = p * 600..(p + 1) * 600;
            let (x0, x1, xt) = (&b.noisy[r.clone()], &b.clean[r.clone()], &b.interpolated[r]);
            // One t per patch: x_t − x1 = (1 − t)(x0 − x1) with the same factor at every point.
            let ratios: Vec<f32> = (0..600)
                .filter(|&i| (x0[i] - x1[i]).abs() > 1e-3)
                .map(|i| (xt[i] - x1[i]) / (x0[i] - x1[i]))
                .collect();
            let first = ratios[0];
            assert!((0.0..=1.0).contains(&first));
            assert!(
                ratios.iter().all(|r| (r - first).abs() < 1e-2),
                "{ratios:?}"
            );
            // Noise of σ_H scaled by at most 1.2: mean offset per coordinate of about 0.8·σ.
            let mean_abs: f32 = (0..600).map(|i| (x0[i] - x1[i]).abs()).sum::<f32>() / 600.0;
            assert!(
                mean_abs > 0.5 * 0.8 * SIGMA_H && mean_abs < 1.5 * 1.2 * SIGMA_H,
                "{mean_abs}"
            );
            // Centred on the seed: the patch's points are near the origin.
            let max_norm = (0..200)
                .map(|i| (0..3).map(|a| x1[i * 3 + a].powi(2)).sum::<f32>().sqrt())
                .fold(0.0f32, f32::max);
            assert!(max_norm < 0.3, "{max_norm}");
        }
    }

    #[test]
    fn rotations_are_orthonormal() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let r = random_rotation(&mut rng);
            for i in 0..3 {
                for j in 0..3 {
                    let d: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn a_noise_range_draws_one_level_per_patch_within_it() {
        let shapes = vec![grid_shape()];
        let noise = NoiseLevels::LogUniform {
            min: 0.005,
            max: 0.03,
        };
        let b = draw_batch(&shapes, 64, 200, noise, 3, 0);
        // Per patch, the per-coordinate offset's RMS over the scale (≤ 1.2)
        // and rotation (RMS-preserving over all coordinates) is its σ.
        let levels: Vec<f32> = (0..64)
            .map(|p| {
                let r = p * 600..(p + 1) * 600;
                let ms: f32 = b.noisy[r.clone()]
                    .iter()
                    .zip(&b.clean[r])
                    .map(|(a, c)| (a - c).powi(2))
                    .sum::<f32>()
                    / 600.0;
                ms.sqrt()
            })
            .collect();
        let lo = levels.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = levels.iter().copied().fold(0.0, f32::max);
        assert!(lo > 0.005 * 0.8 * 0.8 && hi < 0.03 * 1.2 * 1.2, "{lo} {hi}");
        // Spread over the range, not one level.
        assert!(hi > 3.0 * lo, "{lo} {hi}");
        assert_eq!(
            serde_json::from_str::<NoiseLevels>(&serde_json::to_string(&noise).unwrap()).unwrap(),
            noise
        );
    }

    #[test]
    fn the_validation_meshes_exist_and_are_held_aside() {
        let folder =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/train-meshes");
        let (train, val) = split_meshes(&folder).unwrap();
        assert_eq!(val.len(), VALIDATION_MESHES.len());
        assert!(
            train
                .iter()
                .all(|m| !VALIDATION_MESHES.contains(&m.name.as_str()))
        );
        // 42 meshes: 29 to train on, 13 held aside.
        assert_eq!(train.len() + val.len(), 42);
        assert_eq!(train.len(), 29);
    }
}
