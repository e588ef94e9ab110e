//! Farthest-point sampling.
//!
//! Exact FPS: the same seeds, in the same order, as the O(N·P) textbook loop
//! with first-index tie-breaking (tested against it), but accelerated by a
//! bounding-volume tree over the points in Morton (Z-curve) order, 32 points a
//! leaf. Every node keeps its box and the largest current point-to-seed
//! distance below it (with that point's index), so the root names the next
//! seed. Adding a seed s visits only nodes that can change: a node whose
//! largest distance is at most its box's distance to s holds no point that s
//! would bring closer, and is skipped whole. On surface samples a new seed
//! touches about c·N/k points (k seeds so far), so the total work is
//! O(N log P) point updates plus O(N log N) for the Morton sort, instead of
//! O(N·P): at 1M points and 6 000 seeds, tens of millions of operations rather
//! than six billion. Memory: one reordered copy of the points and O(N/32)
//! nodes.

use crate::cloud::{bounds, box_dist2, dist2};

const LEAF: usize = 32;

#[derive(Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Largest squared distance to the nearest seed below this node, and the
    /// smallest original index that has it.
    best: (f64, u32),
}

const EMPTY: Node = Node {
    lo: [f64::INFINITY; 3],
    hi: [f64::NEG_INFINITY; 3],
    best: (f64::NEG_INFINITY, u32::MAX),
};

/// The better candidate: farther, then lower index (the brute-force loop's tie rule).
#[inline]
fn better(a: (f64, u32), b: (f64, u32)) -> (f64, u32) {
    if a.0 > b.0 || (a.0 == b.0 && a.1 < b.1) {
        a
    } else {
        b
    }
}

struct Tree {
    /// Points in Morton order with their original indices.
    points: Vec<[f64; 3]>,
    ids: Vec<u32>,
    min_d2: Vec<f64>,
    nodes: Vec<Node>,
    /// Index of the first leaf in `nodes` (a power of two).
    first_leaf: usize,
}

impl Tree {
    fn new(points: &[[f64; 3]]) -> Self {
        let (lo, hi) = bounds(points).expect("non-empty");
        let scale = [0, 1, 2].map(|a| {
            if hi[a] > lo[a] {
                ((1u64 << 21) - 1) as f64 / (hi[a] - lo[a])
            } else {
                0.0
            }
        });
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = [0, 1, 2].map(|a| ((p[a] - lo[a]) * scale[a]) as u64);
                (
                    spread(q[0]) | spread(q[1]) << 1 | spread(q[2]) << 2,
                    i as u32,
                )
            })
            .collect();
        keyed.sort_unstable();
        let ids: Vec<u32> = keyed.iter().map(|k| k.1).collect();
        let sorted: Vec<[f64; 3]> = ids.iter().map(|&i| points[i as usize]).collect();
        let leaves = sorted.len().div_ceil(LEAF);
        let first_leaf = leaves.next_power_of_two();
        let mut nodes = vec![EMPTY; 2 * first_leaf];
        for l in 0..leaves {
            let (lo, hi) = bounds(&sorted[l * LEAF..((l + 1) * LEAF).min(sorted.len())])
                .expect("non-empty leaf");
            nodes[first_leaf + l] = Node {
                lo,
                hi,
                best: (f64::INFINITY, u32::MAX),
            };
        }
        for i in (1..first_leaf).rev() {
            let (a, b) = (nodes[2 * i], nodes[2 * i + 1]);
            nodes[i].lo = [0, 1, 2].map(|k| a.lo[k].min(b.lo[k]));
            nodes[i].hi = [0, 1, 2].map(|k| a.hi[k].max(b.hi[k]));
            nodes[i].best = better(a.best, b.best);
        }
        let n = sorted.len();
        Self {
            points: sorted,
            ids,
            min_d2: vec![f64::INFINITY; n],
            nodes,
            first_leaf,
        }
    }

    /// Lowers every point's distance to the nearest seed by the new seed `s`,
    /// returning the node's updated best.
    fn add_seed(&mut self, node: usize, s: &[f64; 3]) -> (f64, u32) {
        let n = self.nodes[node];
        if n.best.0 <= box_dist2(s, &n.lo, &n.hi) {
            return n.best; // nothing below can get closer to s than it already is
        }
        let best = if node >= self.first_leaf {
            let start = (node - self.first_leaf) * LEAF;
            let end = (start + LEAF).min(self.points.len());
            let mut best = (f64::NEG_INFINITY, u32::MAX);
            for i in start..end {
                let d = dist2(&self.points[i], s);
                if d < self.min_d2[i] {
                    self.min_d2[i] = d;
                }
                best = better(best, (self.min_d2[i], self.ids[i]));
            }
            best
        } else {
            better(self.add_seed(2 * node, s), self.add_seed(2 * node + 1, s))
        };
        self.nodes[node].best = best;
        best
    }
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x1f00000000ffff;
    x = (x | x << 16) & 0x1f0000ff0000ff;
    x = (x | x << 8) & 0x100f00f00f00f00f;
    x = (x | x << 4) & 0x10c30c30c30c30c3;
    (x | x << 2) & 0x1249249249249249
}

/// Picks `count` seeds (at most `points.len()`), starting at `start`.
pub fn farthest_point_sampling(points: &[[f64; 3]], count: usize, start: usize) -> Vec<usize> {
    let count = count.min(points.len());
    if count == 0 {
        return Vec::new();
    }
    let mut tree = Tree::new(points);
    let mut seeds = Vec::with_capacity(count);
    seeds.push(start);
    tree.add_seed(1, &points[start]);
    while seeds.len() < count {
        let (_, next) = tree.nodes[1].best;
        seeds.push(next as usize);
        tree.add_seed(1, &points[next as usize]);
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
            for count in [1, 5, n / 3 + 1, n] {
                assert_eq!(
                    farthest_point_sampling(&pts, count, 0),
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
        let seeds = farthest_point_sampling(&pts, 3, 0);
        assert_eq!(seeds, farthest_point_sampling_brute_force(&pts, 3, 0));
        assert_eq!(seeds[1], 10);
    }
}
