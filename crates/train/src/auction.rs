//! The EMD assignment of a training step, approximately and fast: the auction
//! algorithm with ε-scaling (Bertsekas 1988, "The auction algorithm: a
//! distributed relaxation method for the assignment problem"; Bertsekas &
//! Castañon 1989), on the same non-squared Euclidean costs as the exact
//! solver in [`crate::emd`].
//!
//! Why: the exact shortest-augmenting-path solver spends O(n²) per
//! augmentation on a dense n × n matrix and was half of a training step
//! (0.4 s for one 1000-point patch). An auction never builds the matrix: an
//! unassigned point of the prediction scans the target's points for its best
//! and second-best value (−cost − price), bids the difference plus ε for the
//! best one and takes it from its holder. When every point holds one, the
//! assignment is within ε of optimal per point (ε-complementary slackness),
//! so the mean matched distance is at most `ε_final` above the optimum.
//! ε-scaling (large ε first, prices kept between phases) keeps the number of
//! bids near linear in n.
//!
//! `ε_final` is `tolerance` × a lower bound of the optimal mean distance (the
//! mean distance of every predicted point to its nearest target point), so
//! the relative gap to the exact assignment is at most `tolerance`. Written
//! here: no maintained crate solves dense geometric assignment without
//! taking a full cost matrix.

use crate::emd;

/// Relative gap to the optimal mean matched distance that training accepts.
pub const DEFAULT_TOLERANCE: f64 = 1e-3;

/// Each phase divides ε by this.
const EPSILON_FACTOR: f32 = 6.0;
/// Bids per point and phase after which the auction gives up and the exact
/// solver decides (a safety net; no measured patch came near it).
const BIDS_PER_POINT_LIMIT: usize = 2_000;

/// What one auction did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AuctionStats {
    pub bids: usize,
    pub phases: usize,
    /// The final ε: the matching's mean distance is at most this above the optimum.
    pub epsilon: f32,
    /// The bid limit was hit and the exact solver gave the answer.
    pub exact_fallback: bool,
}

/// A bijection `result[i]` (the point of `b` matched to `a[i]`) whose mean
/// distance is within `tolerance` (relative) of the optimum. Sets of the same size.
pub fn assignment(a: &[[f32; 3]], b: &[[f32; 3]], tolerance: f64) -> (Vec<usize>, AuctionStats) {
    assert_eq!(a.len(), b.len(), "EMD needs sets of the same size");
    let n = a.len();
    let mut stats = AuctionStats::default();
    if n <= 1 {
        return ((0..n).collect(), stats);
    }
    let targets = Soa::of(b);
    let mut values = vec![0.0f32; n];

    // Scale: the largest possible cost (the diagonal of both sets' box), and
    // the lower bound of the optimum that sets ε_final.
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in a.iter().chain(b) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let largest = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt();
    if largest == 0.0 {
        return ((0..n).collect(), stats);
    }
    let zero = vec![0.0f32; n];
    let nearest_mean = a
        .iter()
        .map(|p| {
            targets.values(p, &zero, &mut values);
            -values.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64
        })
        .sum::<f64>()
        / n as f64;
    // Below ~1e-6 of the prices' scale an f32 increment of ε would round away.
    let epsilon_final = ((tolerance * nearest_mean) as f32).max(largest * 1e-6);

    let mut prices = vec![0.0f32; n];
    let mut owner = vec![NONE; n];
    let mut held = vec![NONE; n];
    let mut waiting: Vec<u32> = Vec::with_capacity(n);
    let mut epsilon = (largest / 8.0).max(epsilon_final);
    loop {
        stats.phases += 1;
        owner.fill(NONE);
        held.fill(NONE);
        waiting.clear();
        waiting.extend((0..n as u32).rev());
        let mut bids = 0usize;
        while let Some(i) = waiting.pop() {
            bids += 1;
            if bids > BIDS_PER_POINT_LIMIT * n {
                stats.bids += bids;
                stats.exact_fallback = true;
                return (emd::assignment(a, b), stats);
            }
            let i = i as usize;
            targets.values(&a[i], &prices, &mut values);
            let (mut best, mut at, mut second) = (f32::NEG_INFINITY, 0usize, f32::NEG_INFINITY);
            for (j, &v) in values.iter().enumerate() {
                if v > second {
                    if v > best {
                        second = best;
                        best = v;
                        at = j;
                    } else {
                        second = v;
                    }
                }
            }
            prices[at] += best - second + epsilon;
            let previous = std::mem::replace(&mut owner[at], i as u32);
            held[i] = at as u32;
            if previous != NONE {
                held[previous as usize] = NONE;
                waiting.push(previous);
            }
        }
        stats.bids += bids;
        if epsilon <= epsilon_final {
            break;
        }
        epsilon = (epsilon / EPSILON_FACTOR).max(epsilon_final);
    }
    stats.epsilon = epsilon;
    (held.into_iter().map(|j| j as usize).collect(), stats)
}

const NONE: u32 = u32::MAX;

/// The target points as three coordinate arrays, so the scan vectorises.
struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Soa {
    fn of(points: &[[f32; 3]]) -> Self {
        Soa {
            x: points.iter().map(|p| p[0]).collect(),
            y: points.iter().map(|p| p[1]).collect(),
            z: points.iter().map(|p| p[2]).collect(),
        }
    }

    /// `out[j] = −‖p − b_j‖ − prices[j]` for every target point.
    fn values(&self, p: &[f32; 3], prices: &[f32], out: &mut [f32]) {
        let n = out.len();
        let (x, y, z, prices) = (&self.x[..n], &self.y[..n], &self.z[..n], &prices[..n]);
        for j in 0..n {
            let (dx, dy, dz) = (x[j] - p[0], y[j] - p[1], z[j] - p[2]);
            out[j] = -(dx * dx + dy * dy + dz * dz).sqrt() - prices[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn is_permutation(m: &[usize]) -> bool {
        let mut seen = vec![false; m.len()];
        m.iter()
            .all(|&j| j < m.len() && !std::mem::replace(&mut seen[j], true))
    }

    /// A 2-D patch of clean points and the same points displaced by `sigma`.
    fn noisy_patch(n: usize, sigma: f32, seed: u64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let clean: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.01..0.01),
                ]
            })
            .collect();
        let noisy = clean
            .iter()
            .map(|p| p.map(|c| c + sigma * rng.random_range(-1.0f32..1.0)))
            .collect();
        (noisy, clean)
    }

    proptest! {
        #[test]
        fn small_problems_are_within_the_tolerance_of_the_optimum(
            n in 1usize..40, sigma in 0.0f32..0.1, seed in any::<u64>()
        ) {
            let (a, b) = noisy_patch(n, sigma, seed);
            let (m, stats) = assignment(&a, &b, 1e-3);
            prop_assert!(is_permutation(&m));
            let got = emd::mean_matched_distance(&a, &b, &m);
            let optimum = emd::distance(&a, &b);
            prop_assert!(got >= optimum - 1e-6);
            prop_assert!(got <= optimum * (1.0 + 1e-3) + stats.epsilon as f64 + 1e-6,
                "{got} vs {optimum}, eps {}", stats.epsilon);
        }
    }

    #[test]
    fn training_sized_patches_are_within_the_tolerance_at_every_noise_level() {
        for (seed, sigma) in [(1, 0.0005f32), (2, 0.005), (3, 0.02), (4, 0.06)] {
            let (a, b) = noisy_patch(1000, sigma, seed);
            let (m, stats) = assignment(&a, &b, DEFAULT_TOLERANCE);
            assert!(is_permutation(&m));
            assert!(!stats.exact_fallback);
            let got = emd::mean_matched_distance(&a, &b, &m);
            let optimum = emd::distance(&a, &b);
            assert!(
                got >= optimum - 1e-7 && got <= optimum * (1.0 + DEFAULT_TOLERANCE) + 1e-7,
                "σ {sigma}: {got} vs {optimum} ({stats:?})"
            );
        }
    }

    #[test]
    fn identical_and_degenerate_sets() {
        let pts: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32 * 0.01, (i * i) as f32 * 1e-4, 0.0])
            .collect();
        let (m, _) = assignment(&pts, &pts, DEFAULT_TOLERANCE);
        assert_eq!(emd::mean_matched_distance(&pts, &pts, &m), 0.0);
        // Every point in one place: any bijection is optimal.
        let same = vec![[0.5f32; 3]; 30];
        let (m, _) = assignment(&same, &same, DEFAULT_TOLERANCE);
        assert!(is_permutation(&m));
        assert_eq!(
            assignment(&[], &[], DEFAULT_TOLERANCE).0,
            Vec::<usize>::new()
        );
    }
}
