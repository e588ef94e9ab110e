//! A fused CPU kernel for EdgeConv's per-edge part at inference.
//!
//! With tensor ops the edge tensor [B, N, k, C] is materialised three times
//! (gather, add + ReLU, Linear) and reduced once, and flex's gather and
//! broadcast add run memory-bound (~1 GB/s here). This kernel walks a few
//! points at a time instead: gather their neighbours' projections, add the
//! centre projection, ReLU, multiply by the second edge Linear with a GEMM
//! micro-kernel, take the maximum per point and add the self branch — every
//! edge row stays in cache. Only used without autodiff on the CPU device;
//! training and GPUs keep the tensor ops (same results to float rounding,
//! tested).

use std::cell::Cell;

use burn::nn::Linear;
use burn::prelude::*;
use rayon::prelude::*;

use crate::simd::multiversioned;

/// Points per GEMM tile: k·POINTS rows keep the tile in L2 and the GEMM efficient.
const POINTS: usize = 8;

thread_local! {
    static FUSED: Cell<bool> = const { Cell::new(true) };
}

/// Runs `f` with the fused kernel switched off on this thread (tests and benchmarks compare both).
pub fn without_fused<T>(f: impl FnOnce() -> T) -> T {
    let before = FUSED.with(|c| c.replace(false));
    let out = f();
    FUSED.with(|c| c.set(before));
    out
}

/// Whether `h`'s layer can take the fused kernel: plain (no autodiff) tensors on the CPU device.
pub fn fused_available(h: &Tensor<3>) -> bool {
    FUSED.with(Cell::get) && !h.is_autodiff() && h.device() == Device::flex()
}

/// A tensor's values as `f32`s, row-major (shared with the CPU kNN).
pub(crate) fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float32 values")
}

/// max_j act(W₂·ReLU(centre_i + neighbour_j) + b₂) + node_i for every point i,
/// j over its `neighbours` row. `centre`, `neighbour`, `node`: [B, N, C];
/// `neighbours`: [B, N, k] indices into each patch. With `edge_down`, W₂ is
/// the product of its two factors (C → rank → C), applied one after the other.
pub fn edge_max(
    centre: Tensor<3>,
    neighbour: Tensor<3>,
    neighbours: &Tensor<3, Int>,
    edge_down: Option<&Linear>,
    edge_out: &Linear,
    activation: bool,
    node: Tensor<3>,
) -> Tensor<3> {
    let [b, n, c] = centre.dims();
    let k = neighbours.dims()[2];
    let device = centre.device();
    let centre = floats(centre);
    let neighbour = floats(neighbour);
    let node = floats(node);
    let idx: Vec<i64> = neighbours
        .to_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("integer indices");
    // Row-major [C_in, C_out] weights: C × C, or C × rank and rank × C.
    let down = edge_down.map(|d| floats(d.weight.val()));
    let rank = down.as_ref().map_or(c, |d| d.len() / c);
    let weight = floats(edge_out.weight.val());
    assert_eq!(
        weight.len(),
        rank * c,
        "the second edge Linear maps rank → C"
    );
    assert!(down.as_ref().is_none_or(|d| d.len() == c * rank));
    let bias = edge_out
        .bias
        .as_ref()
        .map(|b| floats(b.val()))
        .unwrap_or_else(|| vec![0.0; c]);

    let level = crate::simd::level();
    let mut out = vec![0.0f32; b * n * c];
    out.par_chunks_mut(POINTS * c).enumerate().for_each_init(
        || {
            let rows = POINTS * k;
            let mid = if down.is_some() { rows * rank } else { 0 };
            (
                vec![0.0f32; rows * c],
                vec![0.0f32; mid],
                vec![0.0f32; rows * c],
            )
        },
        |(edges, mid, product), (chunk, out)| {
            let first = chunk * POINTS;
            let points = out.len() / c;
            let rows = points * k;
            let edges = &mut edges[..rows * c];
            gather_edges(level, &centre, &neighbour, &idx, first, n, k, c, edges);
            match &down {
                Some(down) => {
                    row_major_gemm(rows, c, rank, edges, down, mid);
                    row_major_gemm(rows, rank, c, mid, &weight, product);
                }
                None => row_major_gemm(rows, c, c, edges, &weight, product),
            }
            let node = &node[first * c..(first + points) * c];
            max_over_edges(level, &product[..rows * c], k, &bias, node, activation, out);
        },
    );
    Tensor::from_data(TensorData::new(out, [b, n, c]), &device)
}

multiversioned! {
    /// ReLU(centre_i + neighbour_j) for the k edges of each point i from
    /// `first` on, one row of C per edge (`edges` holds points × k rows);
    /// `idx` holds each point's k neighbours, indices into its patch of `n`.
    #[allow(clippy::too_many_arguments)]
    fn gather_edges(
        level: Level,
        centre: &[f32],
        neighbour: &[f32],
        idx: &[i64],
        first: usize,
        n: usize,
        k: usize,
        c: usize,
        edges: &mut [f32],
    ) {
        for (p, point_edges) in edges.chunks_exact_mut(k * c).enumerate() {
            let i = first + p;
            let patch = i / n;
            let ci = &centre[i * c..(i + 1) * c];
            for (slot, row) in point_edges.chunks_exact_mut(c).enumerate() {
                let j = patch * n + idx[i * k + slot] as usize;
                let nj = &neighbour[j * c..(j + 1) * c];
                for ((e, a), b) in row.iter_mut().zip(ci).zip(nj) {
                    *e = (a + b).max(0.0);
                }
            }
        }
    }
}

multiversioned! {
    /// For each point: the maximum over its k edge rows of `product`, plus
    /// the bias, through the activation, plus the point's `node` row.
    fn max_over_edges(
        level: Level,
        product: &[f32],
        k: usize,
        bias: &[f32],
        node: &[f32],
        activation: bool,
        out: &mut [f32],
    ) {
        let c = bias.len();
        for ((o, edges), self_branch) in out
            .chunks_exact_mut(c)
            .zip(product.chunks_exact(k * c))
            .zip(node.chunks_exact(c))
        {
            o.fill(f32::NEG_INFINITY);
            for row in edges.chunks_exact(c) {
                for (m, v) in o.iter_mut().zip(row) {
                    *m = m.max(*v);
                }
            }
            // The bias and the (monotone) activation commute with the maximum.
            for ((m, bias), self_branch) in o.iter_mut().zip(bias).zip(self_branch) {
                let edge = *m + bias;
                *m = if activation { edge.max(0.0) } else { edge } + self_branch;
            }
        }
    }
}

/// out[..rows × n] = a[..rows × inner] · b (inner × n), all row-major.
pub(crate) fn row_major_gemm(
    rows: usize,
    inner: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    out: &mut [f32],
) {
    assert!(a.len() >= rows * inner && b.len() == inner * n && out.len() >= rows * n);
    // SAFETY: the assertion bounds every access: `a` holds rows × inner
    // floats, `b` inner × n, `out` rows × n, all row-major (column stride 1,
    // row stride = width); `out` is a unique borrow, so it overlaps neither.
    unsafe {
        gemm::gemm(
            rows,
            n,
            inner,
            out.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            inner as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HybridPfConfig;
    use burn::tensor::Distribution;

    #[test]
    fn the_fused_kernel_matches_the_tensor_ops() {
        let device = Device::flex();
        let cheap = HybridPfConfig::lite()
            .with_long_conv3(Some(crate::CheapConv::new(Some(24), 12)))
            .with_short_conv3(Some(crate::CheapConv::new(Some(16), 10)))
            .with_short_decoder_k(Some(12));
        for config in [HybridPfConfig::fast(), HybridPfConfig::lite(), cheap] {
            let model = config.init(&device);
            let x = Tensor::<3>::random([3, 200, 3], Distribution::Normal(0.0, 0.1), &device);
            let fused = floats(model.score(x.clone()));
            let plain = floats(without_fused(|| model.score(x)));
            let scale = plain.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let worst = fused
                .iter()
                .zip(&plain)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-5 * scale.max(1.0), "{worst} (scale {scale})");
        }
    }

    #[test]
    fn both_simd_levels_give_the_same_scores() {
        use crate::simd::{Level, with_level};
        let device = Device::flex();
        let model = HybridPfConfig::lite()
            .with_long_conv3(Some(crate::CheapConv::new(Some(24), 12)))
            .init(&device);
        let x = Tensor::<3>::random([2, 203, 3], Distribution::Normal(0.0, 0.1), &device);
        let portable = floats(with_level(Level::Portable, || model.score(x.clone())));
        let best = floats(with_level(Level::Avx2, || model.score(x)));
        assert_eq!(portable, best, "the variants differ");
    }

    #[test]
    fn autodiff_tensors_keep_the_tensor_ops() {
        let device = Device::flex().autodiff();
        let h = Tensor::<3>::zeros([1, 4, 3], &device);
        assert!(!fused_available(&h));
        assert!(fused_available(&Tensor::<3>::zeros(
            [1, 4, 3],
            &Device::flex()
        )));
        assert!(!without_fused(|| fused_available(&Tensor::<3>::zeros(
            [1, 4, 3],
            &Device::flex()
        ))));
    }
}
