//! Batched kNN graphs on the backend.

use burn::prelude::*;
use rayon::prelude::*;

use crate::cpu::{Rows, row_major_gemm};
use crate::simd::multiversioned;

/// The `k` nearest neighbours of every point of every patch, the point itself
/// excluded (the reference asks for k + 1 and removes the self loop by index;
/// masking the diagonal is the same whenever fewer than k + 1 points coincide
/// with it). `x`: [B, N, C]; returns [B, N, k] indices into each patch, nearest
/// first. Indices carry no gradient: the graph is built on detached values.
pub fn knn(x: Tensor<3>, k: usize) -> Tensor<3, Int> {
    let [b, n, c] = x.dims();
    assert!(
        k > 0 && k < n,
        "kNN with k = {k} needs 0 < k and more than {k} points per patch, got {n}"
    );
    let x = x.detach();
    if x.device() == Device::flex() {
        let device = x.device();
        let idx = knn_rows(&Rows::from_tensor(x), k);
        return Tensor::from_data(TensorData::new(idx, [b, n, k]), &device);
    }
    // Centring per patch changes no distance but keeps the matmul form exact to more digits.
    let x = x.clone() - x.mean_dim(1);
    let d = if c <= 4 {
        // Exact differences for positions: their 32nd-neighbour gaps are as small as 2e-6 relative.
        let mut d: Option<Tensor<3>> = None;
        for axis in 0..c {
            let col = x.clone().narrow(2, axis, 1); // [B, N, 1]
            let diff = col.clone() - col.swap_dims(1, 2); // [B, N, N]
            let sq = diff.clone() * diff;
            d = Some(match d {
                Some(acc) => acc + sq,
                None => sq,
            });
        }
        d.expect("at least one channel")
    } else {
        // ‖a‖² + ‖b‖² − 2·a·bᵀ through one batched matmul.
        let sq = (x.clone() * x.clone()).sum_dim(2); // [B, N, 1]
        let gram = x.clone().matmul(x.swap_dims(1, 2));
        sq.clone() + sq.swap_dims(1, 2) - gram.mul_scalar(2.0)
    };
    let device = d.device();
    let eye: Tensor<3> = Tensor::<2>::eye(n, &device).unsqueeze();
    (d + eye.mul_scalar(SELF_DISTANCE))
        .neg()
        .topk_with_indices(k, 2)
        .1
}

/// Added to a point's distance to itself so it is never its own neighbour.
const SELF_DISTANCE: f32 = 1e30;

/// The CPU path of [`knn`], on host rows ([B, N, k] indices, row-major):
/// the same distance formulas, computed a block of rows at a time and
/// selected at once (feature graphs' Gram values can differ from a batched
/// matmul's in the last bit), without the [B, N, N] distance tensor and its
/// five element-wise passes (memory-bound on the CPU). burn's CPU top-k
/// sorts every row in full (52 ms per 1000-point patch and graph measured
/// here), so rows are selected here instead. The per-row work runs with
/// AVX2 where the CPU has it ([`crate::simd`]); both paths give the same
/// graph.
pub(crate) fn knn_rows(x: &Rows, k: usize) -> Vec<i32> {
    let Rows { b, n, c, .. } = *x;
    assert!(
        k > 0 && k < n,
        "kNN with k = {k} needs 0 < k and more than {k} points per patch, got {n}"
    );
    // Centring per patch changes no distance but keeps the Gram form exact to more digits.
    let xs = x.centred();
    if c <= 4 {
        position_rows(&xs, b, n, c, k)
    } else {
        feature_rows(&xs, b, n, c, k)
    }
}

/// Rows of a graph computed together: a feature graph's block of the Gram
/// matrix (ROW_BLOCK × N floats) stays in L2 while it is selected.
const ROW_BLOCK: usize = 32;

/// A graph of `b` patches of `n` points, `k` neighbours a row, made in
/// parallel blocks of at most `ROW_BLOCK` rows of one patch each:
/// `block(state, patch, first, out)` fills the `k` slots of the rows
/// `first..` (indices within the patch) into `out`; `init` makes each
/// task's reused buffers.
fn graph_in_blocks<S>(
    b: usize,
    n: usize,
    k: usize,
    init: impl Fn() -> S + Sync + Send,
    block: impl Fn(&mut S, usize, usize, &mut [i32]) + Sync + Send,
) -> Vec<i32> {
    let mut idx = vec![0i32; b * n * k];
    let blocks: Vec<(usize, usize, &mut [i32])> = idx
        .chunks_mut(n * k)
        .enumerate()
        .flat_map(|(patch, rows)| {
            rows.chunks_mut(ROW_BLOCK * k)
                .enumerate()
                .map(move |(block, out)| (patch, block * ROW_BLOCK, out))
        })
        .collect();
    blocks
        .into_par_iter()
        .for_each_init(init, |state, (patch, first, out)| {
            block(state, patch, first, out)
        });
    idx
}

/// [`knn_rows`] for positions (`c` ≤ 4): exact squared differences, summed
/// axis by axis. Each patch is laid out axis by axis first, so that one
/// row's distances are a plain loop over contiguous coordinates.
fn position_rows(xs: &[f32], b: usize, n: usize, c: usize, k: usize) -> Vec<i32> {
    let axes = transposed(xs, b, n, c);
    let level = crate::simd::level();
    graph_in_blocks(
        b,
        n,
        k,
        || (vec![0.0f32; n], Selection::default()),
        |(row, selection), patch, first, out| {
            let axes = &axes[patch * n * c..(patch + 1) * n * c];
            position_block(level, axes, first, row, k, selection, out);
        },
    )
}

multiversioned! {
    /// The rows `first..` of one patch's position graph (`axes`: C × N).
    fn position_block(
        level: Level,
        axes: &[f32],
        first: usize,
        row: &mut [f32],
        k: usize,
        selection: &mut Selection,
        out: &mut [i32],
    ) {
        let n = row.len();
        for (r, out) in out.chunks_exact_mut(k).enumerate() {
            let i = first + r;
            row.fill(0.0);
            for axis in axes.chunks_exact(n) {
                let xi = axis[i];
                for (d, xj) in row.iter_mut().zip(axis) {
                    let diff = xi - xj;
                    *d += diff * diff;
                }
            }
            row[i] += SELF_DISTANCE;
            smallest_k(row, k, selection, out);
        }
    }
}

/// [`knn_rows`] for features (`c` > 4): ‖a‖² + ‖b‖² − 2·a·b from the Gram
/// matrix, as the tensor definition, but a block of rows at a time into a
/// reused buffer. The whole [B, N, N] Gram tensor (4 MB per 1000-point
/// patch) cost more to allocate, zero, fault in and copy out than its
/// GEMM (a third of the kNN time in a filter run's profile).
fn feature_rows(xs: &[f32], b: usize, n: usize, c: usize, k: usize) -> Vec<i32> {
    let sq: Vec<f32> = xs
        .chunks_exact(c)
        .map(|v| v.iter().map(|a| a * a).sum())
        .collect();
    // The GEMM packs the patch's features for every block of rows, and packs
    // them fastest contiguous as the C × N operand.
    let features = transposed(xs, b, n, c);
    let level = crate::simd::level();
    graph_in_blocks(
        b,
        n,
        k,
        || (vec![0.0f32; ROW_BLOCK * n], Selection::default()),
        |(gram, selection), patch, first, out| {
            let rows = out.len() / k;
            let gram = &mut gram[..rows * n];
            let start = patch * n + first;
            row_major_gemm(
                rows,
                c,
                n,
                &xs[start * c..(start + rows) * c],
                &features[patch * n * c..(patch + 1) * n * c],
                gram,
            );
            let sq = &sq[patch * n..(patch + 1) * n];
            feature_block(level, gram, sq, first, k, selection, out);
        },
    )
}

multiversioned! {
    /// The rows `first..` of one patch's feature graph from their Gram rows.
    fn feature_block(
        level: Level,
        gram: &mut [f32],
        sq: &[f32],
        first: usize,
        k: usize,
        selection: &mut Selection,
        out: &mut [i32],
    ) {
        let n = sq.len();
        for ((r, out), row) in out.chunks_exact_mut(k).enumerate().zip(gram.chunks_exact_mut(n)) {
            let i = first + r;
            let sq_i = sq[i];
            for (g, sq_j) in row.iter_mut().zip(sq) {
                *g = sq_i + sq_j - *g * 2.0;
            }
            row[i] += SELF_DISTANCE;
            smallest_k(row, k, selection, out);
        }
    }
}

/// Each of `b` patches of `n` rows of `c` values, transposed to `c` rows of `n`.
fn transposed(xs: &[f32], b: usize, n: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; b * n * c];
    for (patch, out) in out.chunks_exact_mut(n * c).enumerate() {
        for (j, v) in xs[patch * n * c..(patch + 1) * n * c]
            .chunks_exact(c)
            .enumerate()
        {
            for (l, &value) in v.iter().enumerate() {
                out[l * n + j] = value;
            }
        }
    }
    out
}

/// Reused buffers of [`smallest_k`].
#[derive(Default)]
struct Selection {
    keys: Vec<i32>,
    minima: Vec<i32>,
    /// The minima, reordered by the selection of the bound.
    order: Vec<i32>,
    /// Candidates, (key as an unsigned order) · 2³² + index.
    best: Vec<u64>,
}

/// Writes the indices of the `out.len()` smallest entries of `row` into
/// `out`, smallest first, ties by index (as a stable sort would order them).
///
/// The row is dealt into G ≥ 4k groups (entry j to group j mod G); the k-th
/// smallest group minimum bounds the k-th smallest entry from above (k
/// distinct entries lie at or below it), so every entry of the answer, ties
/// at the k-th included, is at or below that bound and in one of the k
/// groups (more on ties) whose minimum is too; only those groups are scanned
/// and only their entries under the bound sorted. Dealing the row out
/// makes the minima one element-wise pass over its G-wide slices (it
/// vectorises, with no reduction across lanes). Keeping the k best in order
/// while scanning instead shifts most of the first few hundred entries in
/// (16 % of a filter run's profile that way).
#[inline(always)]
fn smallest_k(row: &[f32], k: usize, s: &mut Selection, out: &mut [i32]) {
    let k = k.min(row.len());
    if k == 0 {
        return;
    }
    let groups = (4 * k).next_multiple_of(LANES).min(row.len());
    s.keys.resize(row.len(), 0);
    s.minima.clear();
    s.minima.resize(groups, i32::MAX);
    for (keys, distances) in s.keys.chunks_mut(groups).zip(row.chunks(groups)) {
        for ((key, &d), minimum) in keys.iter_mut().zip(distances).zip(s.minima.iter_mut()) {
            *key = order_key(d);
            *minimum = (*minimum).min(*key);
        }
    }
    s.order.clear();
    s.order.extend_from_slice(&s.minima);
    let bound = *s.order.select_nth_unstable(k - 1).1;
    // Candidates are written unconditionally and kept by advancing the end
    // (about one scanned entry in seven is kept: a branch on it mispredicts),
    // packed as key · 2³² + index, which sorts as (distance, index).
    let n = row.len();
    s.best.resize(n, 0);
    let mut kept = 0;
    for (g, &minimum) in s.minima.iter().enumerate() {
        if minimum > bound {
            continue;
        }
        let mut j = g;
        while j < n {
            let key = s.keys[j];
            s.best[kept] = u64::from(key as u32 ^ 0x8000_0000) << 32 | j as u64;
            kept += usize::from(key <= bound);
            j += groups;
        }
    }
    let best = &mut s.best[..kept];
    best.sort_unstable();
    for (o, &packed) in out.iter_mut().zip(best.iter()) {
        *o = packed as u32 as i32;
    }
}

/// Lanes of an AVX2 register of i32s: the group count is a multiple of it.
const LANES: usize = 8;

/// An integer that orders as `f32::total_cmp` orders the distance, with NaN
/// (from non-finite features) mapped to +∞ so it is never a neighbour
/// (total_cmp alone would put negative NaNs first).
#[inline(always)]
fn order_key(d: f32) -> i32 {
    let d = if d.is_nan() { f32::INFINITY } else { d };
    let bits = d.to_bits() as i32;
    bits ^ (((bits >> 31) as u32) >> 1) as i32
}

/// Gathers neighbour rows: `values` [B, N, C], `idx` [B, N, K] → [B, N, K, C].
pub fn gather_neighbours(values: Tensor<3>, idx: &Tensor<3, Int>) -> Tensor<4> {
    let [b, n, c] = values.dims();
    let k = idx.dims()[2];
    let device = values.device();
    let offsets = Tensor::<1, Int>::arange(0..b as i64, &device)
        .mul_scalar(n as i64)
        .reshape([b, 1, 1]);
    let flat = (idx.clone() + offsets).reshape([b * n * k]);
    values
        .reshape([b * n, c])
        .select(0, flat)
        .reshape([b, n, k, c])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::floats;

    /// The reference: a full stable sort of every row by (distance, index).
    fn sorted_k(row: &[f32], k: usize) -> Vec<i32> {
        let mut order: Vec<usize> = (0..row.len()).collect();
        order.sort_by(|&a, &b| row[a].total_cmp(&row[b]));
        order[..k].iter().map(|&j| j as i32).collect()
    }

    #[test]
    fn selection_matches_a_full_sort_ties_included() {
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for (m, k, levels) in [
            (1000, 32, 0),
            (1000, 8, 7),
            (1001, 16, 0),
            (200, 16, 5),
            (50, 49, 3),
            (33, 32, 0),
        ] {
            for _ in 0..20 {
                // `levels` > 0 quantises the values so that many tie.
                let row: Vec<f32> = (0..m)
                    .map(|_| {
                        let v = next();
                        if levels > 0 {
                            (v * levels as f32).floor()
                        } else {
                            v
                        }
                    })
                    .collect();
                let mut out = vec![0i32; k];
                smallest_k(&row, k, &mut Selection::default(), &mut out);
                assert_eq!(out, sorted_k(&row, k), "m = {m}, k = {k}");
            }
        }
    }

    #[test]
    fn nan_distances_are_never_neighbours() {
        let mut row: Vec<f32> = (0..100).map(|j| j as f32).collect();
        row[3] = f32::NAN;
        row[5] = -f32::NAN;
        row[60] = -0.0;
        let mut out = vec![0i32; 4];
        smallest_k(&row, 4, &mut Selection::default(), &mut out);
        // -0.0 orders before +0.0, as total_cmp orders them.
        assert_eq!(out, vec![60, 0, 1, 2]);
        let mut all = vec![0i32; 99];
        smallest_k(&row, 99, &mut Selection::default(), &mut all);
        assert_eq!(&all[97..], &[99, 3], "NaNs come last, by index");
    }

    #[test]
    fn both_simd_levels_build_the_same_graph() {
        use crate::simd::{Level, with_level};
        let device = Device::flex();
        // Positions and features; rows not a multiple of the block; k up to n − 1.
        for (c, n, k) in [
            (3, 301, 16),
            (3, 40, 39),
            (24, 300, 8),
            (64, 257, 32),
            (5, 33, 1),
        ] {
            let x = Tensor::<3>::random(
                [2, n, c],
                burn::tensor::Distribution::Normal(0.0, 1.0),
                &device,
            );
            let graph = |level| {
                with_level(level, || knn(x.clone(), k))
                    .into_data()
                    .convert::<i64>()
                    .try_to_vec::<i64>()
                    .unwrap()
            };
            assert_eq!(
                graph(Level::Portable),
                graph(Level::Avx2),
                "c = {c}, n = {n}, k = {k}"
            );
        }
    }

    #[test]
    fn graphs_match_the_tensor_definition() {
        let device = Device::flex();
        for c in [3usize, 24] {
            let x = Tensor::<3>::random(
                [2, 300, c],
                burn::tensor::Distribution::Normal(0.0, 1.0),
                &device,
            );
            let graph = knn(x.clone(), 16)
                .into_data()
                .convert::<i64>()
                .try_to_vec::<i64>()
                .unwrap();
            let centred = x.clone() - x.clone().mean_dim(1);
            let values = floats(centred);
            for (r, got) in graph.chunks(16).enumerate() {
                let (patch, i) = (r / 300, r % 300);
                let points = &values[patch * 300 * c..(patch + 1) * 300 * c];
                let xi = &points[i * c..(i + 1) * c];
                let mut row: Vec<f32> = points
                    .chunks(c)
                    .map(|xj| {
                        xi.iter()
                            .zip(xj)
                            .map(|(a, b)| ((a - b) as f64).powi(2))
                            .sum::<f64>() as f32
                    })
                    .collect();
                row[i] = f32::INFINITY;
                // Exact f64 distances may order near-ties differently from the
                // f32 formula: compare the sets' k-th distances instead of the indices.
                let want = sorted_k(&row, 16);
                let kth = |ids: &[i32]| ids.iter().map(|&j| row[j as usize]).fold(0f32, f32::max);
                let got: Vec<i32> = got.iter().map(|&j| j as i32).collect();
                assert!(!got.contains(&(i as i32)), "row {r} contains itself");
                let mut distinct = got.clone();
                distinct.sort_unstable();
                distinct.dedup();
                assert_eq!(distinct.len(), 16, "row {r} repeats a neighbour");
                assert!(
                    got.windows(2)
                        .all(|w| row[w[0] as usize] <= row[w[1] as usize] * (1.0 + 1e-5) + 1e-7),
                    "row {r} is not nearest first"
                );
                let (a, b) = (kth(&got), kth(&want));
                assert!(
                    (a - b).abs() <= 1e-4 * b.max(1.0),
                    "row {r}: {a} vs {b}, c = {c}"
                );
            }
        }
    }
}
