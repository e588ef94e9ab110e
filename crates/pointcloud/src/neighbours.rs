//! Nearest-neighbour queries over a fixed point set (kiddo's immutable kd-tree,
//! which copes with many equal coordinates, unlike its mutable tree).

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A kd-tree over a point set; items are indices into that set.
pub struct KdIndex {
    tree: Option<ImmutableKdTree<f64, 3>>,
    len: usize,
}

/// One neighbour: its index and squared distance to the query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub dist2: f64,
}

impl KdIndex {
    pub fn new(points: &[[f64; 3]]) -> Self {
        let tree = (!points.is_empty()).then(|| ImmutableKdTree::new_from_slice(points));
        Self {
            tree,
            len: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `k` nearest points (fewer if the set is smaller), sorted by squared
    /// distance, ties broken by index so results are deterministic.
    pub fn knn(&self, query: &[f64; 3], k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (&self.tree, NonZero::new(k.min(self.len))) else {
            return Vec::new();
        };
        let mut out: Vec<Neighbour> = tree
            .nearest_n::<SquaredEuclidean>(query, k)
            .into_iter()
            .map(|n| Neighbour {
                index: n.item as usize,
                dist2: n.distance,
            })
            .collect();
        out.sort_unstable_by(|a, b| a.dist2.total_cmp(&b.dist2).then(a.index.cmp(&b.index)));
        out
    }

    /// The nearest point, if any.
    pub fn nearest(&self, query: &[f64; 3]) -> Option<Neighbour> {
        let n = self.tree.as_ref()?.nearest_one::<SquaredEuclidean>(query);
        Some(Neighbour {
            index: n.item as usize,
            dist2: n.distance,
        })
    }

    /// All points within `radius` (inclusive), in no particular order.
    pub fn within(&self, query: &[f64; 3], radius: f64) -> Vec<Neighbour> {
        self.within_dist2(query, radius * radius)
    }

    /// All points whose squared distance is at most `dist2`, in no particular order.
    pub fn within_dist2(&self, query: &[f64; 3], dist2: f64) -> Vec<Neighbour> {
        let Some(tree) = &self.tree else {
            return Vec::new();
        };
        tree.within_unsorted::<SquaredEuclidean>(query, dist2)
            .into_iter()
            .map(|n| Neighbour {
                index: n.item as usize,
                dist2: n.distance,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::dist2;
    use rand::{Rng, SeedableRng};

    fn random_points(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.random(), rng.random(), rng.random()])
            .collect()
    }

    #[test]
    fn knn_matches_brute_force() {
        let pts = random_points(2000, 1);
        let index = KdIndex::new(&pts);
        for q in random_points(20, 2) {
            let got = index.knn(&q, 17);
            let mut brute: Vec<_> = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (dist2(p, &q), i))
                .collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = brute[..17].iter().map(|b| b.1).collect();
            assert_eq!(got.iter().map(|n| n.index).collect::<Vec<_>>(), want);
            assert_eq!(index.nearest(&q).unwrap().index, want[0]);
        }
    }

    #[test]
    fn radius_matches_brute_force() {
        let pts = random_points(2000, 3);
        let index = KdIndex::new(&pts);
        let q = [0.5, 0.5, 0.5];
        let mut got: Vec<usize> = index.within(&q, 0.2).iter().map(|n| n.index).collect();
        got.sort();
        let want: Vec<usize> = (0..pts.len())
            .filter(|&i| dist2(&pts[i], &q) <= 0.04)
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn duplicates_and_tiny_sets_are_fine() {
        let pts = vec![[1.0, 1.0, 1.0]; 500];
        let index = KdIndex::new(&pts);
        assert_eq!(index.knn(&[0.0; 3], 1000).len(), 500);
        let empty = KdIndex::new(&[]);
        assert!(empty.knn(&[0.0; 3], 3).is_empty());
        assert!(empty.nearest(&[0.0; 3]).is_none());
        assert!(empty.within(&[0.0; 3], 1.0).is_empty());
    }
}
