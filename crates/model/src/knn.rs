//! Batched kNN graphs on the backend.

use burn::prelude::*;

/// The `k` nearest neighbours of every point of every patch, the point itself
/// excluded (the reference asks for k + 1 and removes the self loop by index;
/// masking the diagonal is the same whenever fewer than k + 1 points coincide
/// with it). `x`: [B, N, C]; returns [B, N, k] indices into each patch, nearest
/// first. Indices carry no gradient: the graph is built on detached values.
pub fn knn(x: Tensor<3>, k: usize) -> Tensor<3, Int> {
    let [_, n, c] = x.dims();
    assert!(
        k < n,
        "kNN with k = {k} needs more than {k} points per patch, got {n}"
    );
    let x = x.detach();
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
    let d = d + eye.mul_scalar(1e30);
    let (_, idx) = d.neg().topk_with_indices(k, 2);
    idx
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
