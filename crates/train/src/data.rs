//! Training data (model-spec §3.1–3.2): clean clouds sampled once from the
//! training meshes and cached, then one index-paired noisy/clean patch per
//! sample, drawn on the fly.

use std::path::{Path, PathBuf};

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::UnitSphere;
use hybridpf_pointcloud::noise::{NoiseKind, noise_vector};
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
    /// The regime users have: a share `clean` of the patches without noise
    /// (the network learns to leave a clean surface alone), the rest at σ
    /// log-uniform in [min, max] of one kind per patch, drawn from Gaussian,
    /// uniform (in the ball of radius σ) and Laplace as the field defines
    /// them ([`NoiseKind`]), and a share `graded` of those with a level that
    /// changes across the patch (scanners' noise grows with range and
    /// incidence).
    Mixed {
        clean: f32,
        min: f32,
        max: f32,
        graded: f32,
    },
}

/// The kinds of noise a [`NoiseLevels::Mixed`] patch is drawn with.
const MIXED_KINDS: [NoiseKind; 3] = [NoiseKind::Gaussian, NoiseKind::Uniform, NoiseKind::Laplace];

/// A graded patch's level doubles every this distance (unit-sphere radii,
/// about a training patch's radius at 10K points) along its direction,
/// times a factor in [0, 1] drawn per patch.
const GRADED_DOUBLING: f32 = 0.1;

/// One patch's noise, drawn from [`NoiseLevels`].
#[derive(Clone, Copy, Debug, PartialEq)]
struct PatchNoise {
    sigma: f32,
    kind: NoiseKind,
    /// σ(p) = σ · 2^(g · (p − seed)): the gradient g (per unit length), or zero.
    gradient: [f32; 3],
}

impl Default for NoiseLevels {
    fn default() -> Self {
        NoiseLevels::Fixed(SIGMA_H)
    }
}

fn log_uniform(min: f32, max: f32, rng: &mut ChaCha8Rng) -> f32 {
    (min.ln() + rng.random::<f32>() * (max.ln() - min.ln())).exp()
}

impl NoiseLevels {
    /// One σ for the old kinds (Gaussian, constant over the patch): their
    /// random stream is kept as it was, so older runs resume on their data.
    fn draw(&self, rng: &mut ChaCha8Rng) -> f32 {
        match *self {
            NoiseLevels::Fixed(sigma) => sigma,
            NoiseLevels::LogUniform { min, max } => log_uniform(min, max, rng),
            NoiseLevels::Mixed { .. } => unreachable!("mixed noise is drawn per patch"),
        }
    }

    fn draw_mixed(&self, rng: &mut ChaCha8Rng) -> Option<PatchNoise> {
        let NoiseLevels::Mixed {
            clean,
            min,
            max,
            graded,
        } = *self
        else {
            return None;
        };
        let mut noise = PatchNoise {
            sigma: 0.0,
            kind: NoiseKind::Gaussian,
            gradient: [0.0; 3],
        };
        if rng.random::<f32>() < clean {
            return Some(noise);
        }
        noise.sigma = log_uniform(min, max, rng);
        noise.kind = MIXED_KINDS[rng.random_range(0..MIXED_KINDS.len())];
        if rng.random::<f32>() < graded {
            let direction = random_unit(rng);
            let rate = rng.random::<f32>() / GRADED_DOUBLING;
            noise.gradient = direction.map(|d| d * rate);
        }
        Some(noise)
    }

    /// What a model record says of its training noise.
    pub fn describe(&self) -> String {
        match *self {
            NoiseLevels::Fixed(s) => format!("noise σ = {s}"),
            NoiseLevels::LogUniform { min, max } => {
                format!("noise σ log-uniform in [{min}, {max}] per patch")
            }
            NoiseLevels::Mixed {
                clean,
                min,
                max,
                graded,
            } => format!(
                "{:.0} % of patches clean, the rest Gaussian, uniform or Laplace noise at σ \
                 log-uniform in [{min}, {max}], {:.0} % of those graded across the patch",
                clean * 100.0,
                graded * 100.0
            ),
        }
    }
}

fn random_unit(rng: &mut ChaCha8Rng) -> [f32; 3] {
    loop {
        let v: [f32; 3] = [0, 1, 2].map(|_| rng.random_range(-1.0f32..1.0));
        let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if norm > 1e-3 && norm <= 1.0 {
            return v.map(|c| c / norm);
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
    #[error("filtering {shape}: {message}")]
    Filter { shape: String, message: String },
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
    cached(
        cache,
        &format!("{}-{n}-{SAMPLE_SEED:x}", file.name),
        n,
        || {
            let mesh = load_mesh(file)?;
            Ok(sample_blue_noise(&mesh, n, SAMPLE_SEED ^ n as u64))
        },
    )
}

/// `n` points read from `cache/KEY.xyz64`, or made by `make` and written there.
fn cached(
    cache: &Path,
    key: &str,
    n: usize,
    make: impl FnOnce() -> Result<Vec<[f64; 3]>, DataError>,
) -> Result<Vec<[f64; 3]>, DataError> {
    let path = cache.join(format!("{key}.xyz64"));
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
    let points = make()?;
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
    /// Made by [`crate::procedural`], not read from a mesh.
    pub procedural: bool,
}

fn on_unit_sphere(points: &[[f64; 3]]) -> Vec<[f32; 3]> {
    let sphere = UnitSphere::of(points).expect("a sample has points");
    points
        .iter()
        .map(|p| sphere.apply(p).map(|c| c as f32))
        .collect()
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
                .map(|&n| Ok(on_unit_sphere(&cached_sample(cache, file, n)?)))
                .collect::<Result<Vec<_>, DataError>>()?;
            Ok(TrainingShape {
                name: file.name.clone(),
                clouds,
                procedural: false,
            })
        })
        .collect()
}

/// Procedural shapes beside the meshes (`--procedural`): how many, from
/// which pool; they give [`PROCEDURAL_SHARE`] of the patches.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProceduralShapes {
    pub count: usize,
    pub seed: u64,
}

/// Version of the procedural generators in cache keys: bump it when a
/// generator changes, so that no stale cloud is read.
const PROCEDURAL_VERSION: u32 = 1;

/// A blue-noise sample of a procedural shape with `n` points, read from
/// `cache` (under `key`, which names the shape) or made and written there.
pub fn cached_procedural_sample(
    cache: &Path,
    key: &str,
    csg: &crate::procedural::Csg,
    n: usize,
) -> Result<Vec<[f64; 3]>, DataError> {
    cached(
        cache,
        &format!("{key}-v{PROCEDURAL_VERSION}-{n}"),
        n,
        || Ok(csg.sample_blue_noise(n, SAMPLE_SEED ^ n as u64)),
    )
}

/// The procedural pool's shapes at every resolution (cached like the meshes').
pub fn load_procedural_shapes(
    cache: &Path,
    pool: &ProceduralShapes,
) -> Result<Vec<TrainingShape>, DataError> {
    (0..pool.count)
        .into_par_iter()
        .map(|index| {
            let (name, csg) = crate::procedural::pool_shape(index, pool.seed);
            let clouds = RESOLUTIONS
                .iter()
                .map(|&n| {
                    let key = format!("{name}-{:x}", pool.seed);
                    Ok(on_unit_sphere(&cached_procedural_sample(
                        cache, &key, &csg, n,
                    )?))
                })
                .collect::<Result<Vec<_>, DataError>>()?;
            Ok(TrainingShape {
                name,
                clouds,
                procedural: true,
            })
        })
        .collect()
}

/// A run's training shapes: its training meshes (those `training` names)
/// and, where it has one, its procedural pool.
pub fn load_run_shapes(
    cache: &Path,
    training: &[MeshFile],
    procedural: Option<&ProceduralShapes>,
) -> Result<Vec<TrainingShape>, DataError> {
    let mut shapes = load_training_shapes(cache, training)?;
    if let Some(pool) = procedural {
        shapes.extend(load_procedural_shapes(cache, pool)?);
    }
    Ok(shapes)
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
    /// What each patch was drawn as, for the log and `probe`.
    pub drawn: Vec<DrawnPatch>,
}

/// One patch's draw: its shape and noise level.
#[derive(Clone, Debug, PartialEq)]
pub struct DrawnPatch {
    /// Index into the shapes the batch was drawn from.
    pub shape: usize,
    /// The noise level σ at the patch's seed (0: clean).
    pub sigma: f32,
    /// The noise's kind (Gaussian for the fixed and log-uniform levels).
    pub kind: NoiseKind,
    /// The patch's scale factor after selection (in [0.8, 1.2]).
    pub scale: f32,
    /// Where x_t lies between the noisy patch (0) and the clean one (1).
    pub t: f32,
    /// Points of the clean cloud the patch was cut from (its resolution).
    pub points: usize,
}

impl DrawnPatch {
    /// The noise at the seed as the RMS per coordinate of its vectors, in
    /// the patch's frame (its scale applied): one number for every kind.
    pub fn rms_sigma(&self) -> f32 {
        let per_coordinate = match self.kind {
            NoiseKind::Gaussian | NoiseKind::NonIsotropic => 1.0,
            // Uniform in the ball of radius σ: E‖n‖² = 3σ²/5.
            NoiseKind::Uniform => 0.2f32.sqrt(),
            // Laplace of scale b per coordinate: variance 2b².
            NoiseKind::Laplace => 2.0f32.sqrt(),
        };
        self.sigma * per_coordinate * self.scale
    }

    /// The noise level a network that reads it is told for x_t: the RMS
    /// noise left in it ((1 − t) of [`Self::rms_sigma`]) times a factor
    /// log-normal with a spread of 20 %, so that it learns to take the
    /// level as the estimate the filter gives it (the learned head's,
    /// within about ±25 %), not as the truth. The factor is a hash of the
    /// patch's draws: a resumed run tells the same levels, and the data
    /// stream's generator is not drawn from.
    pub fn told_level(&self) -> f32 {
        let mut h = u64::from(self.sigma.to_bits())
            ^ u64::from(self.t.to_bits()) << 32
            ^ u64::from(self.scale.to_bits()).rotate_left(17)
            ^ (self.shape as u64).rotate_left(47);
        let mut uniform = || {
            // splitmix64
            h = h.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = h;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let (u1, u2) = (uniform().max(f64::MIN_POSITIVE), uniform());
        let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        self.residual_level() * (TOLD_LEVEL_SPREAD * normal).exp() as f32
    }

    /// The RMS noise left in x_t: (1 − t) of [`Self::rms_sigma`].
    pub fn residual_level(&self) -> f32 {
        self.rms_sigma() * (1.0 - self.t)
    }
}

/// The log-normal spread of [`DrawnPatch::told_level`]'s factor.
const TOLD_LEVEL_SPREAD: f64 = 0.2;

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
    let per_patch: Vec<([Vec<f32>; 3], DrawnPatch)> = (0..patches)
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
        drawn: Vec::with_capacity(patches),
    };
    for ([noisy, clean, interpolated], drawn) in per_patch {
        batch.noisy.extend(noisy);
        batch.clean.extend(clean);
        batch.interpolated.extend(interpolated);
        batch.drawn.push(drawn);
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
) -> ([Vec<f32>; 3], DrawnPatch) {
    let shape = pick_shape(shapes, rng);
    let mut drawn = DrawnPatch {
        shape: shapes
            .iter()
            .position(|s| std::ptr::eq(s, shape))
            .expect("picked from the shapes"),
        sigma: 0.0,
        kind: NoiseKind::Gaussian,
        scale: 1.0,
        t: 0.0,
        points: 0,
    };
    let clean = &shape.clouds[rng.random_range(0..shape.clouds.len())];
    let n = clean.len();
    drawn.points = n;
    let k = patch_size.min(n);
    let (noisy, seed) = match noise.draw_mixed(rng) {
        Some(patch) => {
            drawn.sigma = patch.sigma;
            drawn.kind = patch.kind;
            // The seed first: a graded level is centred on it.
            let seed = rng.random_range(0..n);
            (mixed_noise(clean, clean[seed], patch, rng), seed)
        }
        None => {
            let sigma = noise.draw(rng);
            drawn.sigma = sigma;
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
            (noisy, rng.random_range(0..n))
        }
    };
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
    drawn.t = t;
    let centre = [0, 1, 2].map(|a| t * clean[seed][a] + (1.0 - t) * s[a]);
    let scale: f32 = rng.random_range(0.8..1.2);
    drawn.scale = scale;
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
    (out, drawn)
}

/// The procedural shapes' share of patches when a run mixes both kinds
/// (the rest from the meshes; a draw only then, so older runs keep their stream).
pub const PROCEDURAL_SHARE: f32 = 0.5;

fn pick_shape<'a>(shapes: &'a [TrainingShape], rng: &mut ChaCha8Rng) -> &'a TrainingShape {
    let procedural = shapes.iter().filter(|s| s.procedural).count();
    if procedural == 0 || procedural == shapes.len() {
        return &shapes[rng.random_range(0..shapes.len())];
    }
    let want = rng.random::<f32>() < PROCEDURAL_SHARE;
    let count = if want {
        procedural
    } else {
        shapes.len() - procedural
    };
    let nth = rng.random_range(0..count);
    shapes
        .iter()
        .filter(|s| s.procedural == want)
        .nth(nth)
        .expect("within the count")
}

/// The cloud with one patch's noise: σ(p) = σ · 2^(g · (p − centre)),
/// capped at 4σ so that a steep gradient far from the patch stays bounded.
fn mixed_noise(
    clean: &[[f32; 3]],
    centre: [f32; 3],
    noise: PatchNoise,
    rng: &mut ChaCha8Rng,
) -> Vec<[f32; 3]> {
    if noise.sigma == 0.0 {
        return clean.to_vec();
    }
    let g = noise.gradient;
    clean
        .iter()
        .map(|p| {
            let exponent: f32 = (0..3).map(|a| g[a] * (p[a] - centre[a])).sum();
            let sigma = noise.sigma * exponent.min(2.0).exp2();
            let e = noise_vector(noise.kind, sigma as f64, rng);
            [0, 1, 2].map(|a| p[a] + e[a] as f32)
        })
        .collect()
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
            procedural: false,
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

    /// Per patch, the RMS offset of noisy from clean points.
    fn patch_rms(b: &Batch, p: usize) -> f32 {
        let r = p * b.patch_size * 3..(p + 1) * b.patch_size * 3;
        let ms: f32 = b.noisy[r.clone()]
            .iter()
            .zip(&b.clean[r])
            .map(|(a, c)| (a - c).powi(2))
            .sum::<f32>()
            / (b.patch_size * 3) as f32;
        ms.sqrt()
    }

    #[test]
    fn mixed_noise_has_clean_patches_every_kind_and_graded_levels() {
        let shapes = vec![grid_shape()];
        let noise = NoiseLevels::Mixed {
            clean: 0.2,
            min: 0.001,
            max: 0.03,
            graded: 0.5,
        };
        let b = draw_batch(&shapes, 200, 200, noise, 4, 0);
        assert_eq!(b, draw_batch(&shapes, 200, 200, noise, 4, 0));
        let levels: Vec<f32> = (0..200).map(|p| patch_rms(&b, p)).collect();
        let clean = levels.iter().filter(|&&l| l == 0.0).count();
        // About a fifth clean (binomial: 40 ± 6).
        assert!((20..=60).contains(&clean), "{clean}");
        // A clean patch's x_t is its clean points, whatever t (to rounding).
        let p = levels.iter().position(|&l| l == 0.0).unwrap();
        let r = p * 600..(p + 1) * 600;
        assert!(
            b.interpolated[r.clone()]
                .iter()
                .zip(&b.clean[r])
                .all(|(a, c)| (a - c).abs() < 1e-6)
        );
        // The rest spread over the range: well below 0.5 % and above 1.5 %.
        let noisy: Vec<f32> = levels.iter().copied().filter(|&l| l > 0.0).collect();
        assert!(noisy.iter().any(|&l| l < 0.002), "{noisy:?}");
        assert!(noisy.iter().any(|&l| l > 0.015), "{noisy:?}");
        // Every point of a noisy patch moved, none by more than a bounded
        // number of σ_max (graded levels are capped at 4σ; Laplace tails).
        for (p, _) in levels.iter().enumerate().filter(|(_, l)| **l > 0.0) {
            let r = p * 600..(p + 1) * 600;
            let worst = b.noisy[r.clone()]
                .iter()
                .zip(&b.clean[r])
                .map(|(a, c)| (a - c).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 2.5, "{worst}");
        }
        assert_eq!(
            serde_json::from_str::<NoiseLevels>(&serde_json::to_string(&noise).unwrap()).unwrap(),
            noise
        );
    }

    #[test]
    fn a_patch_records_its_noise_as_the_rms_of_its_vectors() {
        // Quiet noise on a wide plane: the nearest-point selection keeps
        // every kind's vectors whole, so the recorded level is what the
        // vectors of each patch measure, whatever the kind and scale.
        let shapes = vec![grid_shape()];
        let noise = NoiseLevels::Mixed {
            clean: 0.0,
            min: 0.001,
            max: 0.004,
            graded: 0.0,
        };
        let b = draw_batch(&shapes, 60, 400, noise, 8, 0);
        let mut kinds = std::collections::HashSet::new();
        for (p, drawn) in b.drawn.iter().enumerate() {
            kinds.insert(format!("{:?}", drawn.kind));
            assert!((0.8..1.2).contains(&drawn.scale), "{}", drawn.scale);
            let ratio = patch_rms(&b, p) / drawn.rms_sigma();
            // 1200 coordinates: the RMS of Laplace vectors varies by about
            // ±3 % (one standard deviation), Gaussian ±2 %; tighter than the
            // scale's spread, so a level without its scale fails.
            assert!((0.88..1.12).contains(&ratio), "{drawn:?}: {ratio}");
        }
        assert_eq!(kinds.len(), 3);
        assert!(b.drawn.iter().any(|d| d.scale < 0.85) && b.drawn.iter().any(|d| d.scale > 1.15));
    }

    #[test]
    fn graded_noise_grows_along_its_direction() {
        let clean: Vec<[f32; 3]> = (0..20_000)
            .map(|i| {
                [
                    (i % 200) as f32 / 100.0 - 1.0,
                    (i / 200) as f32 / 100.0 - 0.5,
                    0.0,
                ]
            })
            .collect();
        let noise = PatchNoise {
            sigma: 0.01,
            kind: NoiseKind::Gaussian,
            gradient: [1.0 / GRADED_DOUBLING, 0.0, 0.0],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let noisy = mixed_noise(&clean, [0.0; 3], noise, &mut rng);
        let rms_near = |x0: f32| {
            let (sum, count) = clean
                .iter()
                .zip(&noisy)
                .filter(|(c, _)| (c[0] - x0).abs() < 0.02)
                .fold((0.0f32, 0usize), |(s, n), (c, p)| {
                    (
                        s + (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f32>() / 3.0,
                        n + 1,
                    )
                });
            (sum / count as f32).sqrt()
        };
        // σ at the centre, doubled one doubling distance on, halved one back,
        // capped at 4σ far out.
        assert!(
            (rms_near(0.0) / 0.01 - 1.0).abs() < 0.1,
            "{}",
            rms_near(0.0)
        );
        assert!(
            (rms_near(0.1) / 0.02 - 1.0).abs() < 0.1,
            "{}",
            rms_near(0.1)
        );
        assert!(
            (rms_near(-0.1) / 0.005 - 1.0).abs() < 0.1,
            "{}",
            rms_near(-0.1)
        );
        assert!(
            (rms_near(0.9) / 0.04 - 1.0).abs() < 0.1,
            "{}",
            rms_near(0.9)
        );
    }

    #[test]
    fn procedural_shapes_take_half_the_patches() {
        let mut shapes = vec![grid_shape()];
        for i in 0..5 {
            let mut s = grid_shape();
            s.name = format!("proc-{i}");
            s.procedural = true;
            shapes.push(s);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let picked = (0..2000)
            .filter(|_| pick_shape(&shapes, &mut rng).procedural)
            .count();
        assert!((900..=1100).contains(&picked), "{picked}");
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

    #[test]
    fn a_told_level_is_the_noise_left_in_x_t_blurred_the_same_every_time() {
        let patch = |sigma: f32, t: f32| DrawnPatch {
            shape: 3,
            sigma,
            kind: NoiseKind::Gaussian,
            scale: 1.1,
            t,
            points: 10_000,
        };
        assert_eq!(patch(0.0, 0.3).told_level(), 0.0);
        let p = patch(0.02, 0.25);
        assert!((p.residual_level() - 0.02 * 1.1 * 0.75).abs() < 1e-7);
        assert_eq!(p.told_level(), p.told_level());
        // The factor: log-normal, centred, of the stated spread.
        let logs: Vec<f64> = (0..4000)
            .map(|i| {
                let p = patch(0.02, i as f32 / 4000.0 * 0.9);
                (p.told_level() as f64 / p.residual_level() as f64).ln()
            })
            .collect();
        let mean = logs.iter().sum::<f64>() / logs.len() as f64;
        let spread =
            (logs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / logs.len() as f64).sqrt();
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((spread - TOLD_LEVEL_SPREAD).abs() < 0.02, "{spread}");
    }
}
