//! Earth mover's distance between two equally sized point sets from an exact
//! assignment (model-spec §5.2): the shortest-augmenting-path form of
//! Jonker–Volgenant (Crouse 2016, the algorithm behind SciPy's
//! `linear_sum_assignment`), on non-squared Euclidean costs.
//!
//! Written here rather than taken from a crate: the available ones copy the
//! cost matrix into their own types or pull a matrix library, and the solver
//! is short; its optimality is checked by a dual certificate in the tests.

/// The optimal bijection: `result[i]` is the point of `b` matched to `a[i]`,
/// minimising Σ‖a_i − b_result[i]‖. Both sets must have the same length.
pub fn assignment(a: &[[f32; 3]], b: &[[f32; 3]]) -> Vec<usize> {
    assert_eq!(a.len(), b.len(), "EMD needs sets of the same size");
    let n = a.len();
    let mut cost = vec![0.0f64; n * n];
    for (i, p) in a.iter().enumerate() {
        for (j, q) in b.iter().enumerate() {
            let d: f64 = (0..3).map(|k| (p[k] as f64 - q[k] as f64).powi(2)).sum();
            cost[i * n + j] = d.sqrt();
        }
    }
    solve(&cost, n).col_for_row
}

/// The EMD itself: the mean matched distance of the optimal bijection.
#[cfg(test)]
pub fn distance(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    mean_matched_distance(a, b, &assignment(a, b))
}

/// Mean of ‖a_i − b_matching[i]‖ (in f64).
pub fn mean_matched_distance(a: &[[f32; 3]], b: &[[f32; 3]], matching: &[usize]) -> f64 {
    a.iter()
        .zip(matching)
        .map(|(p, &j)| {
            (0..3)
                .map(|k| (p[k] as f64 - b[j][k] as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / a.len().max(1) as f64
}

/// The assignment and the dual variables that prove it optimal.
pub struct Solution {
    pub col_for_row: Vec<usize>,
    #[allow(dead_code)] // read by the optimality certificate in the tests
    /// Row and column potentials: u_i + v_j ≤ c_ij everywhere, with equality on the assignment.
    pub u: Vec<f64>,
    #[allow(dead_code)]
    pub v: Vec<f64>,
}

const NONE: usize = usize::MAX;

/// Solves the square assignment problem for the row-major `cost` (n × n, finite).
pub fn solve(cost: &[f64], n: usize) -> Solution {
    assert_eq!(cost.len(), n * n);
    let mut u = vec![0.0f64; n];
    let mut v = vec![0.0f64; n];
    let mut col_for_row = vec![NONE; n];
    let mut row_for_col = vec![NONE; n];
    let mut path = vec![NONE; n];
    let mut shortest = vec![f64::INFINITY; n];
    let mut row_seen = vec![false; n];
    let mut col_seen = vec![false; n];
    let mut remaining: Vec<usize> = Vec::with_capacity(n);

    // Jonker–Volgenant's initialisation: column reduction v_j = min_i c_ij,
    // then u_i = min_j (c_ij − v_j); a row whose best column is still free
    // takes it (a tight pair). The duals stay feasible, so the augmenting
    // searches below only run for the rows left over — on point sets most
    // rows are settled here.
    for j in 0..n {
        v[j] = (0..n)
            .map(|i| cost[i * n + j])
            .fold(f64::INFINITY, f64::min);
    }
    for i in 0..n {
        let row = &cost[i * n..(i + 1) * n];
        let (mut best, mut at) = (f64::INFINITY, NONE);
        for j in 0..n {
            let reduced = row[j] - v[j];
            if reduced < best
                || (reduced == best
                    && row_for_col[j] == NONE
                    && at != NONE
                    && row_for_col[at] != NONE)
            {
                best = reduced;
                at = j;
            }
        }
        u[i] = best;
        if row_for_col[at] == NONE {
            row_for_col[at] = i;
            col_for_row[i] = at;
        }
    }

    for current in 0..n {
        if col_for_row[current] != NONE {
            continue;
        }
        // Dijkstra over reduced costs from `current` to the nearest free column.
        shortest.fill(f64::INFINITY);
        row_seen.fill(false);
        col_seen.fill(false);
        remaining.clear();
        remaining.extend((0..n).rev());
        let mut min_value = 0.0f64;
        let mut i = current;
        let sink = loop {
            row_seen[i] = true;
            let mut lowest = f64::INFINITY;
            let mut at = NONE;
            let row = &cost[i * n..(i + 1) * n];
            for (slot, &j) in remaining.iter().enumerate() {
                let reduced = min_value + row[j] - u[i] - v[j];
                if reduced < shortest[j] {
                    path[j] = i;
                    shortest[j] = reduced;
                }
                // Prefer a free column on ties: it ends the search sooner.
                if shortest[j] < lowest || (shortest[j] == lowest && row_for_col[j] == NONE) {
                    lowest = shortest[j];
                    at = slot;
                }
            }
            assert!(at != NONE && lowest.is_finite(), "costs must be finite");
            min_value = lowest;
            let j = remaining.swap_remove(at);
            col_seen[j] = true;
            if row_for_col[j] == NONE {
                break j;
            }
            i = row_for_col[j];
        };

        // Update the potentials along the search tree.
        u[current] += min_value;
        for r in 0..n {
            if row_seen[r] && r != current {
                u[r] += min_value - shortest[col_for_row[r]];
            }
        }
        for c in 0..n {
            if col_seen[c] {
                v[c] -= min_value - shortest[c];
            }
        }

        // Augment along the path back to `current`.
        let mut j = sink;
        loop {
            let r = path[j];
            row_for_col[j] = r;
            std::mem::swap(&mut col_for_row[r], &mut j);
            if r == current {
                break;
            }
        }
    }
    Solution { col_for_row, u, v }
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

    /// Feasible duals with equality on the assignment prove optimality (LP duality).
    fn assert_certified(cost: &[f64], n: usize, s: &Solution) {
        assert!(is_permutation(&s.col_for_row));
        let scale = cost.iter().fold(1.0f64, |m, c| m.max(c.abs()));
        let tol = 1e-9 * scale * n as f64;
        for i in 0..n {
            for j in 0..n {
                assert!(
                    s.u[i] + s.v[j] <= cost[i * n + j] + tol,
                    "dual infeasible at {i},{j}"
                );
            }
            let j = s.col_for_row[i];
            assert!(
                (s.u[i] + s.v[j] - cost[i * n + j]).abs() <= tol,
                "slack on the match of {i}"
            );
        }
    }

    fn brute_force(cost: &[f64], n: usize) -> f64 {
        fn go(cost: &[f64], n: usize, row: usize, used: &mut Vec<bool>, acc: f64, best: &mut f64) {
            if row == n {
                *best = best.min(acc);
                return;
            }
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    go(cost, n, row + 1, used, acc + cost[row * n + j], best);
                    used[j] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        go(cost, n, 0, &mut vec![false; n], 0.0, &mut best);
        best
    }

    proptest! {
        #[test]
        fn small_problems_match_brute_force(n in 1usize..7, seed in any::<u64>()) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            // Integer costs make ties common, which exercises the tie rule.
            let cost: Vec<f64> = (0..n * n).map(|_| rng.random_range(0..5) as f64).collect();
            let s = solve(&cost, n);
            assert_certified(&cost, n, &s);
            let got: f64 = (0..n).map(|i| cost[i * n + s.col_for_row[i]]).sum();
            prop_assert!((got - brute_force(&cost, n)).abs() < 1e-9);
        }
    }

    #[test]
    fn noisy_patches_get_certified_optimal_matchings() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 400;
        let clean: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    0.0,
                ]
            })
            .collect();
        let noisy: Vec<[f32; 3]> = clean
            .iter()
            .map(|p| p.map(|c| c + rng.random_range(-0.02..0.02)))
            .collect();
        let mut cost = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let d: f64 = (0..3)
                    .map(|k| (noisy[i][k] as f64 - clean[j][k] as f64).powi(2))
                    .sum();
                cost[i * n + j] = d.sqrt();
            }
        }
        let s = solve(&cost, n);
        assert_certified(&cost, n, &s);
        let m = assignment(&noisy, &clean);
        assert_eq!(m, s.col_for_row);
        let optimum: f64 = (0..n).map(|i| cost[i * n + m[i]]).sum::<f64>() / n as f64;
        assert!((distance(&noisy, &clean) - optimum).abs() < 1e-9);
        // The optimum is never worse than the index pairing it could have kept.
        let identity: Vec<usize> = (0..n).collect();
        assert!(
            mean_matched_distance(&noisy, &clean, &m)
                <= mean_matched_distance(&noisy, &clean, &identity) + 1e-12
        );
    }

    #[test]
    fn identical_sets_match_themselves() {
        let pts: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32, (i * i) as f32 * 0.01, 0.0])
            .collect();
        let m = assignment(&pts, &pts);
        assert_eq!(m, (0..50).collect::<Vec<_>>());
        assert_eq!(mean_matched_distance(&pts, &pts, &m), 0.0);
    }
}
