//! Noise models of the field (model-spec §6.5), with σ = level × the cloud's
//! bounding-sphere radius (centre = bounding-box centre).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::cloud::UnitSphere;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseKind {
    /// n = σ·ξ, ξ ~ N(0, I₃).
    Gaussian,
    /// n ~ N(0, σ²Σ₀), Σ₀ = [[1, −½, −¼], [−½, 1, −¼], [−¼, −¼, 1]].
    NonIsotropic,
    /// Uniform in the ball of radius σ.
    Uniform,
    /// Each coordinate ~ Laplace(0, b = σ).
    Laplace,
}

impl std::str::FromStr for NoiseKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "gaussian" => Ok(Self::Gaussian),
            "nonisotropic" => Ok(Self::NonIsotropic),
            "uniform" => Ok(Self::Uniform),
            "laplace" => Ok(Self::Laplace),
            _ => Err(format!(
                "unknown noise kind '{s}' (gaussian, nonisotropic, uniform, laplace)"
            )),
        }
    }
}

/// Cholesky factor of Σ₀ (lower triangular).
const CHOLESKY: [[f64; 3]; 3] = [
    [1.0, 0.0, 0.0],
    [-0.5, 0.866_025_403_784_438_6, 0.0],
    [-0.25, -0.433_012_701_892_219_3, 0.866_025_403_784_438_6],
];

/// One noise vector of scale `sigma`.
pub fn noise_vector(kind: NoiseKind, sigma: f64, rng: &mut impl Rng) -> [f64; 3] {
    match kind {
        NoiseKind::Gaussian => [0, 1, 2].map(|_| sigma * rng.sample::<f64, _>(StandardNormal)),
        NoiseKind::NonIsotropic => {
            let xi: [f64; 3] = [0, 1, 2].map(|_| rng.sample::<f64, _>(StandardNormal));
            let l = CHOLESKY;
            [
                sigma * (l[0][0] * xi[0]),
                sigma * (l[1][0] * xi[0] + l[1][1] * xi[1]),
                sigma * (l[2][0] * xi[0] + l[2][1] * xi[1] + l[2][2] * xi[2]),
            ]
        }
        NoiseKind::Uniform => {
            let phi = rng.random::<f64>() * std::f64::consts::TAU;
            let cos_theta = rng.random::<f64>() * 2.0 - 1.0;
            let sin_theta = (1.0 - cos_theta * cos_theta).max(0.0).sqrt();
            let r = sigma * rng.random::<f64>().cbrt();
            [
                r * sin_theta * phi.cos(),
                r * sin_theta * phi.sin(),
                r * cos_theta,
            ]
        }
        NoiseKind::Laplace => [0, 1, 2].map(|_| {
            // Inverse CDF; u ∈ (−½, ½), kept off the endpoints so ln stays finite.
            let u = rng.random::<f64>() - 0.5;
            let u = u.clamp(-0.5 + 1e-16, 0.5 - 1e-16);
            -sigma * u.signum() * (1.0 - 2.0 * u.abs()).ln()
        }),
    }
}

/// Adds noise of `level` × the cloud's bounding-sphere radius to every point.
pub fn add_noise(points: &[[f64; 3]], kind: NoiseKind, level: f64, seed: u64) -> Vec<[f64; 3]> {
    let Some(sphere) = UnitSphere::of(points) else {
        return Vec::new();
    };
    let sigma = level * sphere.radius;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    points
        .iter()
        .map(|p| {
            let n = noise_vector(kind, sigma, &mut rng);
            [p[0] + n[0], p[1] + n[1], p[2] + n[2]]
        })
        .collect()
}

/// Adds noise whose level varies over the cloud: `level(u)` at the point
/// whose unit-sphere position is `u` (× the bounding-sphere radius), as in
/// a LiDAR scan whose noise grows with range.
pub fn add_noise_varying(
    points: &[[f64; 3]],
    kind: NoiseKind,
    level: &dyn Fn(&[f64; 3]) -> f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    let Some(sphere) = UnitSphere::of(points) else {
        return Vec::new();
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    points
        .iter()
        .map(|p| {
            let n = noise_vector(kind, level(&sphere.apply(p)) * sphere.radius, &mut rng);
            [p[0] + n[0], p[1] + n[1], p[2] + n[2]]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn covariance(kind: NoiseKind, sigma: f64) -> [[f64; 3]; 3] {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 200_000;
        let mut c = [[0.0; 3]; 3];
        for _ in 0..n {
            let v = noise_vector(kind, sigma, &mut rng);
            for i in 0..3 {
                for j in 0..3 {
                    c[i][j] += v[i] * v[j] / n as f64;
                }
            }
        }
        c
    }

    fn assert_close(got: [[f64; 3]; 3], want: [[f64; 3]; 3], tol: f64) {
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (got[i][j] - want[i][j]).abs() < tol,
                    "[{i}][{j}] {} vs {}",
                    got[i][j],
                    want[i][j]
                );
            }
        }
    }

    #[test]
    fn covariances_match_the_models() {
        let s2 = 4.0; // σ = 2
        assert_close(
            covariance(NoiseKind::Gaussian, 2.0),
            [[s2, 0.0, 0.0], [0.0, s2, 0.0], [0.0, 0.0, s2]],
            0.06,
        );
        let sigma0 = [[1.0, -0.5, -0.25], [-0.5, 1.0, -0.25], [-0.25, -0.25, 1.0]];
        assert_close(
            covariance(NoiseKind::NonIsotropic, 2.0),
            sigma0.map(|r| r.map(|v| v * s2)),
            0.06,
        );
        // Uniform in a ball of radius σ: per-axis variance σ²/5.
        let u = s2 / 5.0;
        assert_close(
            covariance(NoiseKind::Uniform, 2.0),
            [[u, 0.0, 0.0], [0.0, u, 0.0], [0.0, 0.0, u]],
            0.02,
        );
        // Laplace(0, b): per-axis variance 2b².
        let l = 2.0 * s2;
        assert_close(
            covariance(NoiseKind::Laplace, 2.0),
            [[l, 0.0, 0.0], [0.0, l, 0.0], [0.0, 0.0, l]],
            0.15,
        );
    }

    #[test]
    fn uniform_noise_stays_in_the_ball() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let v = noise_vector(NoiseKind::Uniform, 0.3, &mut rng);
            assert!((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() <= 0.3 + 1e-12);
        }
    }

    #[test]
    fn level_is_relative_to_the_bounding_sphere() {
        let pts: Vec<[f64; 3]> = (0..20_000)
            .map(|i| [if i % 2 == 0 { -10.0 } else { 10.0 }, 0.0, 0.0])
            .collect();
        let noisy = add_noise(&pts, NoiseKind::Gaussian, 0.02, 3);
        let var_y = noisy.iter().map(|p| p[1] * p[1]).sum::<f64>() / pts.len() as f64;
        assert!((var_y.sqrt() - 0.2).abs() < 0.005, "{}", var_y.sqrt());
        assert_eq!(noisy, add_noise(&pts, NoiseKind::Gaussian, 0.02, 3));
    }
}
