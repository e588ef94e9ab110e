//! Surface sampling of triangle meshes: uniform by area, and blue noise by
//! weighted sample elimination (Yuksel 2015, "Sample Elimination for
//! Generating Poisson Disk Sample Sets"), which returns exactly the number of
//! points asked for. Both are deterministic for a seed.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mesh::TriangleMesh;
use crate::neighbours::KdIndex;

/// How many uniform candidates blue-noise sampling starts from, per output point.
const CANDIDATES_PER_POINT: usize = 5;
/// Exponent of the elimination weight (the paper's α).
const WEIGHT_EXPONENT: i32 = 8;

/// `n` points uniformly distributed over the mesh surface (by area).
pub fn sample_uniform(mesh: &TriangleMesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    sample_uniform_with(mesh, n, &mut rng)
}

fn sample_uniform_with(mesh: &TriangleMesh, n: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for a in mesh.triangle_areas() {
        total += a;
        cumulative.push(total);
    }
    if n == 0 || total <= 0.0 {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            let t = cumulative
                .partition_point(|&c| c <= u)
                .min(cumulative.len() - 1);
            let [a, b, c] = mesh.corners(&mesh.triangles[t]);
            // Uniform barycentric coordinates via the square-root trick.
            let r1 = rng.random::<f64>().sqrt();
            let r2 = rng.random::<f64>();
            let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
            [
                wa * a[0] + wb * b[0] + wc * c[0],
                wa * a[1] + wb * b[1] + wc * c[1],
                wa * a[2] + wb * b[2] + wc * c[2],
            ]
        })
        .collect()
}

#[derive(PartialEq)]
struct Weighted(f64, usize);

impl Eq for Weighted {}

impl PartialOrd for Weighted {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Weighted {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(other.1.cmp(&self.1))
    }
}

/// Exactly `n` well-spaced points on the surface (Poisson-disk-like).
///
/// Draws 5·n uniform candidates and keeps `n` of them by [`eliminate_to`].
pub fn sample_blue_noise(mesh: &TriangleMesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let candidates = sample_uniform_with(mesh, n * CANDIDATES_PER_POINT, &mut rng);
    let area: f64 = mesh.triangle_areas().iter().sum();
    eliminate_to(candidates, n, area)
}

/// Keeps `n` well-spaced points of `candidates`, uniform samples of a
/// surface of `area` (about 5·n of them; any surface, not only a mesh's).
///
/// Gives each candidate a weight from its neighbours within 2·r_max (r_max
/// the densest-packing radius for n points on the surface area,
/// √(A / (2√3·n))), and removes the heaviest one at a time, updating its
/// neighbours, until n remain. Cost O(n log n).
pub fn eliminate_to(candidates: Vec<[f64; 3]>, n: usize, area: f64) -> Vec<[f64; 3]> {
    if candidates.len() <= n {
        return candidates;
    }
    let r_max = (area / (2.0 * 3f64.sqrt() * n as f64)).sqrt();
    let reach = 2.0 * r_max;
    let weight = |d2: f64| (1.0 - d2.sqrt() / reach).max(0.0).powi(WEIGHT_EXPONENT);

    let index = KdIndex::new(&candidates);
    let neighbours: Vec<Vec<(u32, f64)>> = candidates
        .iter()
        .enumerate()
        .map(|(i, p)| {
            index
                .within(p, reach)
                .into_iter()
                .filter(|nb| nb.index != i)
                .map(|nb| (nb.index as u32, weight(nb.dist2)))
                .collect()
        })
        .collect();
    let mut weights: Vec<f64> = neighbours
        .iter()
        .map(|nbs| nbs.iter().map(|(_, w)| w).sum())
        .collect();
    let mut heap: BinaryHeap<Weighted> = weights
        .iter()
        .enumerate()
        .map(|(i, &w)| Weighted(w, i))
        .collect();
    let mut removed = vec![false; candidates.len()];
    let mut remaining = candidates.len();
    while remaining > n {
        let Some(Weighted(w, i)) = heap.pop() else {
            break;
        };
        if removed[i] || w != weights[i] {
            continue; // stale entry
        }
        removed[i] = true;
        remaining -= 1;
        for &(j, wij) in &neighbours[i] {
            let j = j as usize;
            if !removed[j] {
                weights[j] -= wij;
                heap.push(Weighted(weights[j], j));
            }
        }
    }
    candidates
        .into_iter()
        .zip(removed)
        .filter(|(_, r)| !r)
        .map(|(p, _)| p)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::dist2;

    fn square() -> TriangleMesh {
        TriangleMesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn min_spacing(points: &[[f64; 3]]) -> f64 {
        let index = KdIndex::new(points);
        points
            .iter()
            .map(|p| index.knn(p, 2)[1].dist2)
            .fold(f64::INFINITY, f64::min)
            .sqrt()
    }

    #[test]
    fn uniform_samples_lie_on_the_surface_and_cover_it_by_area() {
        let mut m = square();
        // Make the second triangle three times larger by moving a vertex.
        m.vertices.push([0.0, 3.0, 0.0]);
        m.triangles[1] = [0, 2, 4];
        let pts = sample_uniform(&m, 40_000, 1);
        assert!(pts.iter().all(|p| p[2] == 0.0));
        let areas = m.triangle_areas();
        let in_first = pts.iter().filter(|p| p[0] >= p[1]).count() as f64 / pts.len() as f64;
        let want = areas[0] / (areas[0] + areas[1]);
        assert!((in_first - want).abs() < 0.01, "{in_first} vs {want}");
        assert_eq!(pts, sample_uniform(&m, 40_000, 1));
    }

    #[test]
    fn blue_noise_is_exact_deterministic_and_well_spaced() {
        let m = square();
        let pts = sample_blue_noise(&m, 2000, 9);
        assert_eq!(pts.len(), 2000);
        assert_eq!(pts, sample_blue_noise(&m, 2000, 9));
        assert_ne!(pts, sample_blue_noise(&m, 2000, 10));
        let uniform = sample_uniform(&m, 2000, 9);
        let r_max = (1.0 / (2.0 * 3f64.sqrt() * 2000.0)).sqrt();
        // Uniform sampling puts some pairs nearly on top of each other; sample
        // elimination keeps a spacing near the Poisson-disk radius.
        assert!(
            min_spacing(&pts) > 0.4 * r_max,
            "{} vs r_max {r_max}",
            min_spacing(&pts)
        );
        assert!(min_spacing(&uniform) < 0.1 * r_max);
        assert!(
            pts.iter()
                .all(|p| (0.0..=1.0).contains(&p[0]) && (0.0..=1.0).contains(&p[1]))
        );
        let _ = dist2(&pts[0], &pts[1]);
    }
}
