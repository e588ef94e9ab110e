//! Farthest-point sampling.
//!
//! Exact FPS (the same seeds, in the same order, as the O(N·P) textbook loop
//! with first-index tie-breaking), accelerated by a kd-tree: when a seed s is
//! chosen at distance D (the current largest point-to-seed distance), only
//! points closer to s than D can have their distance lowered, and those lie in
//! the ball of radius D around s. A max-heap with lazy deletion yields the next
//! farthest point. On surface samples the ball around the k-th seed holds about
//! c·N/k points, so the total work is O(N·log P) distance updates plus the heap
//! (O(N log N)) instead of O(N·P): at 1M points and 6 000 seeds that is tens of
//! millions of operations rather than six billion.

use std::cmp::{Ordering, Reverse};
use std::collections::BinaryHeap;

use crate::cloud::dist2;
use crate::neighbours::KdIndex;

#[derive(PartialEq)]
struct Entry(f64, Reverse<usize>);

impl Eq for Entry {}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

/// Picks `count` seeds (at most `points.len()`), starting at `start`.
/// `index` must be built over `points`.
pub fn farthest_point_sampling(
    points: &[[f64; 3]],
    count: usize,
    start: usize,
    index: &KdIndex,
) -> Vec<usize> {
    let n = points.len();
    let count = count.min(n);
    if count == 0 {
        return Vec::new();
    }
    assert_eq!(index.len(), n, "index built over another point set");
    let mut seeds = Vec::with_capacity(count);
    let mut min_d2: Vec<f64> = points.iter().map(|p| dist2(p, &points[start])).collect();
    seeds.push(start);
    let mut heap: BinaryHeap<Entry> = min_d2
        .iter()
        .enumerate()
        .map(|(i, &d)| Entry(d, Reverse(i)))
        .collect();
    while seeds.len() < count {
        let Some(Entry(d, Reverse(s))) = heap.pop() else {
            break;
        };
        if d != min_d2[s] {
            continue; // stale entry
        }
        seeds.push(s);
        // Slightly widened so a point at exactly distance D is never missed by rounding.
        for nb in index.within_dist2(&points[s], d * (1.0 + 1e-9)) {
            let e = dist2(&points[nb.index], &points[s]);
            if e < min_d2[nb.index] {
                min_d2[nb.index] = e;
                heap.push(Entry(e, Reverse(nb.index)));
            }
        }
    }
    seeds
}

/// The textbook O(N·P) loop; kept as the reference the fast version is tested against.
pub fn farthest_point_sampling_brute_force(
    points: &[[f64; 3]],
    count: usize,
    start: usize,
) -> Vec<usize> {
    let count = count.min(points.len());
    if count == 0 {
        return Vec::new();
    }
    let mut min_d2 = vec![f64::INFINITY; points.len()];
    let mut seeds = vec![start];
    while seeds.len() < count {
        let last = points[*seeds.last().unwrap()];
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (i, p) in points.iter().enumerate() {
            min_d2[i] = min_d2[i].min(dist2(p, &last));
            if min_d2[i] > best.0 {
                best = (min_d2[i], i);
            }
        }
        seeds.push(best.1);
    }
    seeds
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn matches_brute_force_exactly() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for n in [1usize, 2, 50, 3000] {
            let pts: Vec<[f64; 3]> = (0..n)
                .map(|_| [rng.random(), rng.random(), rng.random::<f64>() * 0.1])
                .collect();
            let index = KdIndex::new(&pts);
            for count in [1, 5, n / 3 + 1, n] {
                assert_eq!(
                    farthest_point_sampling(&pts, count, 0, &index),
                    farthest_point_sampling_brute_force(&pts, count, 0),
                    "n={n} count={count}"
                );
            }
        }
    }

    #[test]
    fn duplicate_points_match_brute_force() {
        let mut pts = vec![[0.0, 0.0, 0.0]; 10];
        pts.extend(vec![[1.0, 0.0, 0.0]; 10]);
        let index = KdIndex::new(&pts);
        let seeds = farthest_point_sampling(&pts, 3, 0, &index);
        assert_eq!(seeds, farthest_point_sampling_brute_force(&pts, 3, 0));
        assert_eq!(seeds[1], 10);
    }
}
