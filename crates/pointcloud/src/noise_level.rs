//! Blind, local noise-level estimation, for `alpha=auto`: a user does not
//! know how noisy their scan is, the step size should follow the noise, and
//! the noise of a real scan varies across it (LiDAR noise grows with range;
//! merged stations differ), so the level is estimated per region, not once
//! per cloud.
//!
//! Estimator ([`NoiseField`]): the cloud is normalised to its unit sphere.
//! At evenly strided sample points a quadric height field h = a·u² + b·uv +
//! c·v² + d·u + e·v + f is fitted to the neighbourhood in the PCA frame of
//! its nearer half, robustly: least trimmed squares, starting from the
//! plane through the sample point and refitted five times on the half of
//! the points with the smallest residuals. Where a neighbourhood straddles
//! an edge, a corner or both sides of a thin wall or wing, the fit keeps to
//! the sheet the sample is on instead of reading the other sheet as noise
//! (a clean airliner whose wings are thinner than the point spacing read as
//! 1.1 % noise with a 60 % trim started from the nearer half's fit, 0.00 %
//! with this one); on one noisy
//! sheet the steps walk back to its middle. The trimmed residual variance,
//! divided by what trimming leaves of a unit Gaussian's, estimates σ² along
//! the normal.
//!
//! Neighbourhoods must be wide compared with σ, or choosing them by distance
//! cuts the noise off; but wide neighbourhoods span holes and walls. So each
//! sample is fitted at a ladder of scales: the same neighbour count in
//! nested random subsets of the cloud (all points, ¼, 1/16, 1/64), which
//! doubles the reach per rung at constant cost. A region (a patch's samples,
//! or the whole cloud) takes the lowest rung whose median reach spans
//! `REACH` estimated σ, and the lower quartile of its samples' values there
//! (neighbourhoods that still straddle structure only ever add residual).
//! A neighbourhood that reaches only a few σ cuts the noise's tails off and
//! reads low; that loss depends only on how many σ it reaches, so it is
//! undone by a correction measured as a function of reach / level
//! (`TRUNCATION`). With it the neighbourhoods need to reach 3.5 σ instead
//! of 6 (they then take in half as much structure: flanges, teeth, the far
//! side of a tube). A calibration constant measured on noisy samples of
//! training meshes maps the result to σ (the `calibrate_noise_level`
//! example).

use crate::cloud::UnitSphere;
use crate::mesh::{cross, dot};
use crate::neighbours::{KdIndex, Neighbour};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Neighbours per fit, on every rung.
const NEIGHBOURS: usize = 48;
/// Each rung keeps one point in `RUNG_RATIO` of the one below.
const RUNG_RATIO: u64 = 4;
const RUNGS: usize = 4;
/// Fewest points a rung's subset needs to be used.
const MIN_RUNG_POINTS: usize = 4 * NEIGHBOURS;
/// Samples: every `stride`-th point, with the stride chosen so that a cloud
/// has about `TARGET_SAMPLES` samples but a 1000-point patch at least 80.
const TARGET_SAMPLES: usize = 8000;
const MAX_STRIDE: usize = 12;
/// A region with fewer samples than this takes the level of the whole cloud.
pub const MIN_REGION_SAMPLES: usize = 12;
/// Neighbourhoods reach this many estimated σ.
const REACH: f64 = 3.5;
/// σ / level over the plateau's, against reach / level, for neighbourhoods
/// too narrow to hold the whole noise: the median over the rungs of noisy
/// (0.5–3 %) 10K and 50K samples of nine smooth *training* meshes (sphere966,
/// ellipsoid, geosphere, blobby, pig, head, mushroom, lion, oblong), where
/// structure adds nothing; linear between, flat outside.
const TRUNCATION: [(f64, f64); 10] = [
    (3.0, 2.0),
    (3.5, 1.67),
    (4.0, 1.355),
    (4.5, 1.23),
    (5.0, 1.19),
    (5.5, 1.115),
    (6.0, 1.09),
    (7.0, 1.055),
    (8.0, 1.03),
    (10.0, 1.0),
];
/// Share of a neighbourhood kept by the trimmed fit: half, so that of two
/// equal sheets one can be kept whole.
const KEEP: f64 = 0.5;
/// Concentration steps of the trimmed fit.
const STEPS: usize = 5;
/// E[z² | z among the central half of N(0, 1)]: 1 − 2·z₀φ(z₀)/0.5, z₀ = Φ⁻¹(0.75).
const TRIMMED_VARIANCE: f64 = 0.1426;
/// Calibration: σ ≈ CALIBRATION · (the region's residual level, corrected
/// for truncation), the median over 29 training meshes' noisy samples.
const CALIBRATION: f64 = 1.27;
/// Which quantile of the samples' residual levels a region takes.
pub const QUANTILE: f64 = 0.25;

/// Residual level (√ of the trimmed residual variance over the trimming
/// factor; not yet calibrated) and reach (distance to the farthest
/// neighbour) of one sample's fit on one rung.
#[derive(Clone, Copy, Debug)]
struct Fit {
    level: f32,
    reach: f32,
}

/// Local noise levels of one cloud, for any region of it.
pub struct NoiseField {
    stride: usize,
    points: usize,
    /// The usable rungs, lowest (the whole cloud) first.
    rungs: Vec<Rung>,
    cloud: f64,
    settings: EstimatorSettings,
}

/// One rung of the scale ladder.
struct Rung {
    /// Its subset of the cloud, in the cloud's unit sphere (rung 0: the
    /// whole cloud, whose points are the samples' queries on every rung).
    points: Vec<[f64; 3]>,
    index: KdIndex,
    /// One fit per sample (point `i · stride`), made the first time a
    /// region asks for this rung: a region stops at the lowest rung that
    /// spans enough σ, so at low and moderate noise most clouds never need
    /// the upper rungs (half to three quarters of the estimator's time,
    /// which was a seventh of a 10K filter run's).
    fits: OnceLock<Vec<Fit>>,
}

/// The estimator's tunable constants (the shipped ones are the default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorSettings {
    /// Which quantile of its samples' levels a region takes.
    pub quantile: f64,
    /// σ ≈ calibration · (the region's residual level).
    pub calibration: f64,
    /// A region's neighbourhoods must reach this many estimated σ.
    pub reach: f64,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        Self {
            quantile: QUANTILE,
            calibration: CALIBRATION,
            reach: REACH,
        }
    }
}

impl NoiseField {
    /// Samples the cloud and builds each rung's index (the fits are made
    /// as regions ask for them); `None` for clouds too small to fit
    /// (`MIN_RUNG_POINTS` points or fewer).
    pub fn estimate(points: &[[f64; 3]]) -> Option<Self> {
        Self::estimate_with(points, EstimatorSettings::default())
    }

    /// The estimator with other constants (for calibrating them).
    pub fn estimate_with(points: &[[f64; 3]], settings: EstimatorSettings) -> Option<Self> {
        let n = points.len();
        if n <= MIN_RUNG_POINTS {
            return None;
        }
        let sphere = UnitSphere::of(points)?;
        let unit = sphere.apply_all(points);
        // Nested random subsets: a point is on rung r if its hash is
        // divisible by RUNG_RATIOʳ. A hash, not a stride, because scans are
        // stored in scan-line or grid order, where strides are not uniform.
        let mut subsets: Vec<Vec<[f64; 3]>> = Vec::new();
        for r in 1..RUNGS {
            let every = RUNG_RATIO.pow(r as u32);
            let subset: Vec<[f64; 3]> = (0..n)
                .filter(|&i| mix(i as u64) % every == 0)
                .map(|i| unit[i])
                .collect();
            if subset.len() < MIN_RUNG_POINTS {
                break;
            }
            subsets.push(subset);
        }
        let rungs = std::iter::once(unit)
            .chain(subsets)
            .map(|points| Rung {
                index: KdIndex::new(&points),
                points,
                fits: OnceLock::new(),
            })
            .collect();
        let mut field = Self {
            stride: (n / TARGET_SAMPLES).clamp(1, MAX_STRIDE),
            points: n,
            rungs,
            cloud: 0.0,
            settings,
        };
        let all: Vec<usize> = (0..field.samples()).collect();
        field.cloud = field.level_of_samples(&all);
        Some(field)
    }

    /// How many samples the cloud has (points `0, stride, 2·stride, …`).
    fn samples(&self) -> usize {
        self.points.div_ceil(self.stride)
    }

    /// Every sample's fit on `rung`, made on first use.
    fn fits_on(&self, rung: usize) -> &[Fit] {
        let Rung {
            points,
            index,
            fits,
        } = &self.rungs[rung];
        fits.get_or_init(|| {
            let queries = &self.rungs[0].points;
            (0..self.samples())
                .into_par_iter()
                .map(|s| {
                    let query = &queries[s * self.stride];
                    let nbrs = index.knn(query, NEIGHBOURS);
                    let reach = nbrs.last().map_or(0.0, |nb| nb.dist2.sqrt());
                    Fit {
                        level: trimmed_residual_level(points, &nbrs, query) as f32,
                        reach: reach as f32,
                    }
                })
                .collect()
        })
    }

    /// The noise level of the whole cloud.
    pub fn cloud_level(&self) -> f64 {
        self.cloud
    }

    /// The noise level of the region made of `members` (point indices), or
    /// of the whole cloud if the region holds fewer than
    /// `MIN_REGION_SAMPLES` samples.
    pub fn level_of(&self, members: impl IntoIterator<Item = usize>) -> f64 {
        let samples = self.samples_of(members);
        if samples.len() < MIN_REGION_SAMPLES {
            return self.cloud;
        }
        self.level_of_samples(&samples)
    }

    /// Per rung, the uncalibrated level (the region's quantile) and the
    /// median reach of the region made of `members`, or of the whole cloud
    /// (`None`): what a region's level is chosen from, for calibrating
    /// the choice.
    pub fn rungs_of(&self, members: Option<&[usize]>) -> Vec<(f64, f64)> {
        let samples = match members {
            None => (0..self.samples()).collect(),
            Some(m) => self.samples_of(m.iter().copied()),
        };
        if samples.is_empty() {
            return Vec::new();
        }
        (0..self.rungs.len())
            .map(|rung| self.rung_of(&samples, rung))
            .collect()
    }

    /// The samples among `members` (point indices).
    fn samples_of(&self, members: impl IntoIterator<Item = usize>) -> Vec<usize> {
        members
            .into_iter()
            .filter(|&i| i < self.points && i % self.stride == 0)
            .map(|i| i / self.stride)
            .collect()
    }

    /// The uncalibrated level (the quantile) and the median reach of
    /// `samples` on one rung.
    fn rung_of(&self, samples: &[usize], rung: usize) -> (f64, f64) {
        let fits = self.fits_on(rung);
        let fits = samples.iter().map(|&s| fits[s]);
        let mut levels: Vec<f64> = fits.clone().map(|f| f.level as f64).collect();
        let mut reaches: Vec<f64> = fits.map(|f| f.reach as f64).collect();
        (
            quantile_of(&mut levels, self.settings.quantile),
            median(&mut reaches),
        )
    }

    fn level_of_samples(&self, samples: &[usize]) -> f64 {
        // (reach / REACH·level, corrected level) of the rung that came closest.
        let mut closest = (f64::NEG_INFINITY, 0.0);
        for rung in 0..self.rungs.len() {
            let (raw, reach) = self.rung_of(samples, rung);
            // Sized from the uncalibrated value, so the calibration does not
            // feed back into how much structure the neighbourhoods take in.
            let spans = reach / (self.settings.reach * raw);
            let corrected = raw * truncation(reach / raw);
            if spans >= 1.0 {
                closest = (spans, corrected);
                break;
            }
            // No rung spans enough: wider ones took in structure (gear
            // teeth, both sides of a thin part) faster than they reached
            // further; the one that came closest reads least of it.
            if spans > closest.0 {
                closest = (spans, corrected);
            }
        }
        let sigma = self.settings.calibration * closest.1;
        if sigma.is_finite() { sigma } else { 0.0 }
    }
}

/// The truncation correction at `reach_levels` = reach / level (NaN for a
/// level of 0 gives the flat end: nothing to correct).
fn truncation(reach_levels: f64) -> f64 {
    let (first, last) = (TRUNCATION[0], TRUNCATION[TRUNCATION.len() - 1]);
    if !(reach_levels > first.0) {
        return if reach_levels.is_nan() {
            last.1
        } else {
            first.1
        };
    }
    if reach_levels >= last.0 {
        return last.1;
    }
    let at = TRUNCATION.partition_point(|&(t, _)| t <= reach_levels);
    let ((a, fa), (b, fb)) = (TRUNCATION[at - 1], TRUNCATION[at]);
    fa + (fb - fa) * (reach_levels - a) / (b - a)
}

/// The estimated per-axis noise standard deviation of the whole cloud as a
/// fraction of its bounding-sphere radius; `None` for clouds too small.
pub fn estimate_noise_level(points: &[[f64; 3]]) -> Option<f64> {
    NoiseField::estimate(points).map(|f| f.cloud_level())
}

/// SplitMix64's finaliser: a well-mixed hash of a point's index.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn quantile_of(values: &mut [f64], q: f64) -> f64 {
    let at = ((values.len() - 1) as f64 * q).round() as usize;
    *values.select_nth_unstable_by(at, f64::total_cmp).1
}

fn median(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// (u², uv, v², u, v, 1) and h of each neighbour, in the PCA frame of the
/// nearer half of the neighbourhood (its own sheet where it has two).
fn local_rows(
    points: &[[f64; 3]],
    nbrs: &[Neighbour],
    query: &[f64; 3],
) -> (Vec<([f64; 6], f64)>, f64) {
    let core = &nbrs[..nbrs.len().div_ceil(2).max(8).min(nbrs.len())];
    let m = core.len() as f64;
    let mut mean = [0.0; 3];
    for nb in core {
        for a in 0..3 {
            mean[a] += points[nb.index][a] / m;
        }
    }
    let mut cov = [[0.0; 3]; 3];
    for nb in core {
        let d = [0, 1, 2].map(|a| points[nb.index][a] - mean[a]);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    let lambda = smallest_eigenvalue(&cov);
    let normal = eigenvector(&cov, lambda);
    let (tu, tv) = tangent_frame(&normal);
    let rows = nbrs
        .iter()
        .map(|nb| {
            let d = [0, 1, 2].map(|a| points[nb.index][a] - mean[a]);
            let (u, v, h) = (dot(&d, &tu), dot(&d, &tv), dot(&d, &normal));
            ([u * u, u * v, v * v, u, v, 1.0], h)
        })
        .collect();
    let q = [0, 1, 2].map(|a| query[a] - mean[a]);
    (rows, dot(&q, &normal))
}

/// Least-squares quadric coefficients over the rows named by `use_rows`.
fn fit_quadric(rows: &[([f64; 6], f64)], use_rows: &[usize]) -> Option<[f64; 6]> {
    let mut ata = [[0.0f64; 6]; 6];
    let mut ath = [0.0f64; 6];
    for &r in use_rows {
        let (basis, h) = &rows[r];
        for i in 0..6 {
            ath[i] += basis[i] * h;
            for j in 0..6 {
                ata[i][j] += basis[i] * basis[j];
            }
        }
    }
    solve6(ata, ath)
}

fn residual(row: &([f64; 6], f64), c: &[f64; 6]) -> f64 {
    row.1 - (0..6).map(|i| row.0[i] * c[i]).sum::<f64>()
}

/// Trimmed quadric residual level of one neighbourhood: least trimmed
/// squares by concentration steps from a fit to the nearer half; ∞ where
/// the fit is degenerate.
fn trimmed_residual_level(points: &[[f64; 3]], nbrs: &[Neighbour], query: &[f64; 3]) -> f64 {
    let m = nbrs.len();
    if m < 16 {
        return f64::INFINITY;
    }
    let (rows, query_height) = local_rows(points, nbrs, query);
    let keep = ((m as f64 * KEEP).ceil() as usize).clamp(10, m);
    // Start from the plane through the query point: where the neighbourhood
    // holds two sheets (a thin wall, a wing), the query's own sheet is the
    // one the concentration steps then lock onto; on one noisy sheet they
    // walk back to its middle, as a trimmed mean walks to the mode.
    let mut order: Vec<(f64, usize)> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| ((r.1 - query_height).powi(2), i))
        .collect();
    order.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
    let mut chosen: Vec<usize> = order[..keep].iter().map(|o| o.1).collect();
    let mut coefficients = None;
    for _ in 0..STEPS {
        let Some(c) = fit_quadric(&rows, &chosen) else {
            break;
        };
        coefficients = Some(c);
        order.clear();
        order.extend(
            rows.iter()
                .enumerate()
                .map(|(i, r)| (residual(r, &c).powi(2), i)),
        );
        order.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
        chosen.clear();
        chosen.extend(order[..keep].iter().map(|o| o.1));
    }
    let Some(c) = fit_quadric(&rows, &chosen).or(coefficients) else {
        return f64::INFINITY;
    };
    let rss: f64 = chosen.iter().map(|&r| residual(&rows[r], &c).powi(2)).sum();
    (rss / (keep - 6) as f64 / TRIMMED_VARIANCE).sqrt()
}

fn normalised(v: [f64; 3]) -> [f64; 3] {
    let n = dot(&v, &v).sqrt();
    if n > 0.0 {
        v.map(|x| x / n)
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// A unit eigenvector of symmetric `m` for eigenvalue `lambda`: the largest
/// cross product of two rows of m − λI.
fn eigenvector(m: &[[f64; 3]; 3], lambda: f64) -> [f64; 3] {
    let r = [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[i][j] - if i == j { lambda } else { 0.0 }));
    let candidates = [
        cross(&r[0], &r[1]),
        cross(&r[0], &r[2]),
        cross(&r[1], &r[2]),
    ];
    let best = candidates
        .iter()
        .max_by(|a, b| dot(a, a).total_cmp(&dot(b, b)))
        .unwrap();
    normalised(*best)
}

fn tangent_frame(n: &[f64; 3]) -> ([f64; 3], [f64; 3]) {
    let helper = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = normalised(cross(n, &helper));
    let v = cross(n, &u);
    (u, v)
}

/// Gaussian elimination with partial pivoting; `None` if singular.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = (0..6)
        .map(|i| a[i][i].abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    for col in 0..6 {
        let pivot = (col..6).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-14 * scale {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..6 {
            let f = a[row][col] / a[col][col];
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Smallest eigenvalue of a symmetric 3×3 matrix (closed form, Smith 1961).
fn smallest_eigenvalue(m: &[[f64; 3]; 3]) -> f64 {
    let p1 = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
    let q = (m[0][0] + m[1][1] + m[2][2]) / 3.0;
    if p1 == 0.0 {
        return m[0][0].min(m[1][1]).min(m[2][2]);
    }
    let p2 = (m[0][0] - q).powi(2) + (m[1][1] - q).powi(2) + (m[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (m[i][j] - if i == j { q } else { 0.0 }) / p));
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    // Eigenvalues q + 2p·cos(φ + 2πk/3); k = 1 gives the smallest.
    q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_truncation_correction_is_continuous_and_flat_outside_its_table() {
        assert_eq!(truncation(1.0), 2.0);
        assert_eq!(truncation(3.0), 2.0);
        assert_eq!(truncation(10.0), 1.0);
        assert_eq!(truncation(f64::INFINITY), 1.0);
        assert_eq!(truncation(f64::NAN), 1.0);
        assert!((truncation(3.75) - (1.67 + 1.355) / 2.0).abs() < 1e-12);
        // Falling as neighbourhoods reach further, with no jump at a knot.
        let mut last = truncation(2.5);
        for i in 0..=1000 {
            let t = 2.5 + i as f64 * 0.01;
            let g = truncation(t);
            assert!(
                g <= last + 1e-12 && last - g < 0.02,
                "{t}: {g} after {last}"
            );
            last = g;
        }
    }

    #[test]
    fn eigenvalue_of_a_diagonal_and_a_rotated_matrix() {
        assert_eq!(
            smallest_eigenvalue(&[[3.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]),
            1.0
        );
        // [[2,1,0],[1,2,0],[0,0,5]] has eigenvalues 1, 3, 5.
        assert!(
            (smallest_eigenvalue(&[[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 5.0]]) - 1.0).abs()
                < 1e-12
        );
    }

    #[test]
    fn quadric_fit_removes_curvature_that_a_plane_fit_keeps() {
        let grid = |f: &dyn Fn(f64, f64) -> f64| -> Vec<[f64; 3]> {
            (0..400)
                .map(|i| {
                    let (u, v) = (
                        (i % 20) as f64 * 0.005 - 0.05,
                        (i / 20) as f64 * 0.005 - 0.05,
                    );
                    [u, v, f(u, v)]
                })
                .collect()
        };
        let nbrs: Vec<Neighbour> = (0..400)
            .map(|index| Neighbour { index, dist2: 0.0 })
            .collect();
        // A tilted plane fits exactly.
        let plane = grid(&|u, v| 0.3 * u - 0.2 * v);
        assert!(trimmed_residual_level(&plane, &nbrs, &plane[210]) < 1e-12);
        // A curved patch: the plane-fit variance (smallest covariance eigenvalue) is
        // dominated by the curvature, the quadric residual is orders of magnitude smaller.
        let bowl = grid(&|u, v| 2.0 * u * u + v * v);
        let plane_variance = {
            let mut mean = [0.0; 3];
            for p in &bowl {
                for a in 0..3 {
                    mean[a] += p[a] / 400.0;
                }
            }
            let mut c = [[0.0; 3]; 3];
            for p in &bowl {
                for i in 0..3 {
                    for j in 0..3 {
                        c[i][j] += (p[i] - mean[i]) * (p[j] - mean[j]) / 400.0;
                    }
                }
            }
            smallest_eigenvalue(&c)
        };
        let quadric = trimmed_residual_level(&bowl, &nbrs, &bowl[210]).powi(2);
        assert!(
            quadric < plane_variance * 1e-2,
            "{quadric} vs {plane_variance}"
        );
    }

    /// A unit sphere of `n` points (Fibonacci spiral) with Gaussian noise
    /// of `sigma` along each axis.
    fn noisy_sphere(n: usize, sigma: f64) -> Vec<[f64; 3]> {
        let mut state = 11u64;
        let mut gaussian = || {
            let mut uniform = || {
                state = mix(state);
                ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (uniform(), uniform());
            (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
        };
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = i as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
                [r * phi.cos(), r * phi.sin(), z].map(|v| v + sigma * gaussian())
            })
            .collect()
    }

    #[test]
    fn rungs_are_fitted_only_when_a_region_needs_them() {
        // A smooth 10K sphere at 1 % is read on the first rung alone (so are
        // 50K spheres up to 5 % and 10K ones up to 8 %); at 20 % the first
        // rung's neighbourhoods span too few σ.
        for (sigma, needs_upper) in [(0.01, false), (0.2, true)] {
            let points = noisy_sphere(10_000, sigma);
            let lazy = NoiseField::estimate(&points).unwrap();
            let fitted = lazy.rungs.iter().filter(|r| r.fits.get().is_some()).count();
            assert_eq!(fitted > 1, needs_upper, "σ {sigma}: {fitted} rungs fitted");
            // The same levels as with every rung fitted first.
            let eager = NoiseField::estimate(&points).unwrap();
            eager.rungs_of(None);
            assert!(eager.rungs.iter().all(|r| r.fits.get().is_some()));
            for region in [0..2000, 5000..5100] {
                assert_eq!(lazy.level_of(region.clone()), eager.level_of(region));
            }
            assert_eq!(lazy.cloud_level(), eager.cloud_level());
        }
        let estimate = NoiseField::estimate(&noisy_sphere(10_000, 0.01))
            .unwrap()
            .cloud_level();
        assert!((estimate / 0.01 - 1.0).abs() < 0.25, "estimated {estimate}");
    }

    #[test]
    fn too_small_clouds_have_no_estimate() {
        assert!(estimate_noise_level(&[[0.0; 3]; 10]).is_none());
    }
}
