//! Blind noise-level estimation, for `alpha=auto`: a service user does not know
//! how noisy their scan is, and the step size should follow the noise.
//!
//! Estimator: normalise the cloud to its unit sphere; at up to 3 000 evenly
//! strided points take the k nearest neighbours, find the local normal by PCA
//! and fit a quadric height field h = a·u² + b·uv + c·v² + d·u + e·v + f in
//! that frame (least squares); the residual variance RSS/(k − 6) estimates the
//! noise variance along the normal, which is σ² for isotropic noise of
//! per-axis deviation σ, with the surface's curvature fitted away. The lower
//! quartile over the sampled points is robust to edges and corners, which
//! only add residual. Neighbourhoods must
//! be wide compared with σ, or choosing them by distance cuts the noise off:
//! the estimate is repeated with k grown until the k-th neighbour lies beyond
//! six estimated σ (k at most 1024). A calibration constant measured on noisy
//! samples of the training meshes maps the result to σ (measure it with the
//! `calibrate_noise_level` example); the tests check it from 0.5 % to 3 % at
//! 10K and 50K points on smooth and on sharp-edged shapes. Known limit: on
//! gear-like shapes at 3 % the neighbourhoods grow wide enough to span teeth
//! and the estimate reads up to about 2.5× high.

use crate::cloud::UnitSphere;
use crate::mesh::{cross, dot};
use crate::neighbours::{KdIndex, Neighbour};
use rayon::prelude::*;

const MIN_NEIGHBOURS: usize = 32;
const MAX_NEIGHBOURS: usize = 1024;
const SAMPLES: usize = 3000;
/// Neighbourhoods reach this many estimated σ.
const REACH: f64 = 6.0;
/// Calibration: σ ≈ CALIBRATION · √(median quadric residual variance).
const CALIBRATION: f64 = 1.10;
/// Which quantile of the per-neighbourhood residual variances is used: a low
/// one, because neighbourhoods that straddle edges, corners or gear teeth
/// only ever inflate the residual (the median read 2–3× too high on sharp
/// shapes at 2 % noise; the lower quartile reads within 25 % there).
const QUANTILE: f64 = 0.25;

/// The estimated per-axis noise standard deviation as a fraction of the
/// cloud's bounding-sphere radius; `None` below `MIN_NEIGHBOURS + 1` points.
pub fn estimate_noise_level(points: &[[f64; 3]]) -> Option<f64> {
    estimate_at_quantile(points, QUANTILE, CALIBRATION)
}

/// The estimator with the quantile of the residual variances and the
/// calibration given (for calibrating them).
pub fn estimate_at_quantile(points: &[[f64; 3]], quantile: f64, calibration: f64) -> Option<f64> {
    if points.len() <= MIN_NEIGHBOURS {
        return None;
    }
    let sphere = UnitSphere::of(points)?;
    let unit = sphere.apply_all(points);
    let index = KdIndex::new(&unit);
    let stride = (unit.len() / SAMPLES).max(1);
    let samples: Vec<usize> = (0..unit.len()).step_by(stride).collect();
    let mut k = MIN_NEIGHBOURS;
    let mut sigma = 0.0;
    for _ in 0..4 {
        let fits: Vec<(f64, f64)> = samples
            .par_iter()
            .map(|&i| {
                let nbrs = index.knn(&unit[i], k);
                let reach = nbrs.last().map_or(0.0, |n| n.dist2.sqrt());
                (quadric_residual_variance(&unit, &nbrs), reach)
            })
            .collect();
        let mut variances: Vec<f64> = fits.iter().map(|f| f.0).collect();
        let mut reaches: Vec<f64> = fits.iter().map(|f| f.1).collect();
        // Neighbourhoods are sized from the uncalibrated value, so the
        // calibration does not feed back into how much edge they take in.
        let raw = quantile_of(&mut variances, quantile).max(0.0).sqrt();
        sigma = calibration * raw;
        let reach = median(&mut reaches);
        if reach >= REACH * raw || k == MAX_NEIGHBOURS || k >= unit.len() - 1 {
            break;
        }
        // Neighbour count grows with the square of the radius on a surface.
        let grow = (REACH * raw / reach.max(1e-12)).powi(2);
        k = ((k as f64 * grow).ceil() as usize)
            .clamp(k + 1, MAX_NEIGHBOURS)
            .min(unit.len() - 1);
    }
    Some(sigma)
}

fn quantile_of(values: &mut [f64], q: f64) -> f64 {
    let at = ((values.len() - 1) as f64 * q).round() as usize;
    *values.select_nth_unstable_by(at, f64::total_cmp).1
}

fn median(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Residual variance of a least-squares quadric height field over the
/// neighbourhood, in its PCA frame (∞ where the fit is degenerate).
fn quadric_residual_variance(points: &[[f64; 3]], nbrs: &[Neighbour]) -> f64 {
    let m = nbrs.len();
    if m <= 6 {
        return f64::INFINITY;
    }
    let mut mean = [0.0; 3];
    for nb in nbrs {
        for a in 0..3 {
            mean[a] += points[nb.index][a] / m as f64;
        }
    }
    let mut cov = [[0.0; 3]; 3];
    for nb in nbrs {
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
    // Normal equations AᵀA·c = Aᵀh for the basis (u², uv, v², u, v, 1).
    let mut ata = [[0.0f64; 6]; 6];
    let mut ath = [0.0f64; 6];
    let rows: Vec<([f64; 6], f64)> = nbrs
        .iter()
        .map(|nb| {
            let d = [0, 1, 2].map(|a| points[nb.index][a] - mean[a]);
            let (u, v, h) = (dot(&d, &tu), dot(&d, &tv), dot(&d, &normal));
            ([u * u, u * v, v * v, u, v, 1.0], h)
        })
        .collect();
    for (basis, h) in &rows {
        for i in 0..6 {
            ath[i] += basis[i] * h;
            for j in 0..6 {
                ata[i][j] += basis[i] * basis[j];
            }
        }
    }
    let Some(c) = solve6(ata, ath) else {
        return f64::INFINITY;
    };
    let rss: f64 = rows
        .iter()
        .map(|(basis, h)| {
            let fit: f64 = (0..6).map(|i| basis[i] * c[i]).sum();
            (h - fit).powi(2)
        })
        .sum();
    rss / (m - 6) as f64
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
        assert!(quadric_residual_variance(&plane, &nbrs) < 1e-24);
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
        let quadric = quadric_residual_variance(&bowl, &nbrs);
        assert!(
            quadric < plane_variance * 1e-2,
            "{quadric} vs {plane_variance}"
        );
    }

    #[test]
    fn too_small_clouds_have_no_estimate() {
        assert!(estimate_noise_level(&[[0.0; 3]; 10]).is_none());
    }
}
