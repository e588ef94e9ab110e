//! Batched kNN graphs on the backend.

use burn::prelude::*;
use rayon::prelude::*;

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
    smallest_k(d + eye.mul_scalar(1e30), k)
}

/// Indices of the `k` smallest entries of each row of `d` [B, N, M], smallest first.
///
/// GPU backends have a native top-k. burn's CPU backend implements top-k by
/// sorting every row in full, which measured 52 ms per 1000-point patch and
/// graph here — most of a forward pass; on the CPU the rows are instead
/// partially selected (O(M) each, in parallel), ties broken by index.
fn smallest_k(d: Tensor<3>, k: usize) -> Tensor<3, Int> {
    let device = d.device();
    if device != Device::flex() {
        return d.neg().topk_with_indices(k, 2).1;
    }
    let [b, n, m] = d.dims();
    let values: Vec<f32> = d
        .into_data()
        .try_to_vec::<f32>()
        .expect("float32 distances");
    let mut idx = vec![0i32; b * n * k];
    idx.par_chunks_mut(k)
        .zip(values.par_chunks(m))
        .for_each_init(
            || Vec::with_capacity(m),
            |order: &mut Vec<u32>, (out, row)| {
                order.clear();
                order.extend(0..m as u32);
                let cmp =
                    |a: &u32, b: &u32| row[*a as usize].total_cmp(&row[*b as usize]).then(a.cmp(b));
                if k < m {
                    order.select_nth_unstable_by(k - 1, cmp);
                }
                order[..k].sort_unstable_by(cmp);
                for (o, &i) in out.iter_mut().zip(order.iter()) {
                    *o = i as i32;
                }
            },
        );
    Tensor::from_data(TensorData::new(idx, [b, n, k]), &device)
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
