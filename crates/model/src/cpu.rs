//! CPU kernels for inference: EdgeConv on host rows ([`Rows`]), its
//! per-edge part fused.
//!
//! With tensor ops the edge tensor [B, N, k, C] is materialised three times
//! (gather, add + ReLU, Linear) and reduced once, and flex's gather and
//! broadcast add run memory-bound (~1 GB/s here). This kernel walks a few
//! points at a time instead: gather their neighbours' projections, add the
//! centre projection, ReLU, multiply by the second edge Linear with a GEMM
//! micro-kernel, take the maximum per point and add the self branch — every
//! edge row stays in cache. The per-node projections before it are plain
//! GEMMs on the rows. Only used without autodiff on the CPU device
//! ([`crate::cpu_forward`] walks the network with it); training and GPUs
//! keep the tensor ops (the same results to float rounding, tested).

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

/// A batch of patches on the host, [B, N, C] row-major: what the CPU
/// inference path passes between layers instead of tensors (burn-flex
/// copies a tensor's values on every conversion and zeroes every new one).
#[derive(Clone, Debug, PartialEq)]
pub struct Rows {
    pub values: Vec<f32>,
    pub b: usize,
    pub n: usize,
    pub c: usize,
}

impl Rows {
    pub fn from_tensor(t: Tensor<3>) -> Self {
        let [b, n, c] = t.dims();
        Self {
            values: floats(t),
            b,
            n,
            c,
        }
    }

    pub fn into_tensor(self, device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(self.values, [self.b, self.n, self.c]),
            device,
        )
    }

    /// Each row followed by `other`'s row (channels concatenated).
    pub fn cat(&self, other: &Rows) -> Rows {
        assert_eq!(
            (self.b, self.n),
            (other.b, other.n),
            "concatenated rows differ in shape"
        );
        let c = self.c + other.c;
        let mut values = Vec::with_capacity(self.b * self.n * c);
        for (a, b) in self
            .values
            .chunks_exact(self.c)
            .zip(other.values.chunks_exact(other.c))
        {
            values.extend_from_slice(a);
            values.extend_from_slice(b);
        }
        Rows {
            values,
            b: self.b,
            n: self.n,
            c,
        }
    }

    /// Each patch's channel means, [B, C].
    fn means(&self) -> Vec<f32> {
        let mut means = vec![0.0f32; self.b * self.c];
        for (patch, mean) in self
            .values
            .chunks_exact(self.n * self.c)
            .zip(means.chunks_exact_mut(self.c))
        {
            for row in patch.chunks_exact(self.c) {
                for (m, v) in mean.iter_mut().zip(row) {
                    *m += v;
                }
            }
            mean.iter_mut().for_each(|m| *m /= self.n as f32);
        }
        means
    }

    /// The values with each patch's mean subtracted.
    pub(crate) fn centred(&self) -> Vec<f32> {
        self.centred_by(&self.means())
    }

    /// The values with each patch's `means` ([B, C]) subtracted.
    fn centred_by(&self, means: &[f32]) -> Vec<f32> {
        let mut values = self.values.clone();
        for (patch, mean) in values
            .chunks_exact_mut(self.n * self.c)
            .zip(means.chunks_exact(self.c))
        {
            for row in patch.chunks_exact_mut(self.c) {
                for (v, m) in row.iter_mut().zip(mean) {
                    *v -= m;
                }
            }
        }
        values
    }
}

/// A Linear's weight ([C_in, C_out] row-major) and bias (zeros without one).
fn weight_and_bias(linear: &Linear) -> (Vec<f32>, Vec<f32>) {
    let weight = floats(linear.weight.val());
    let c_out = linear.weight.dims()[1];
    let bias = linear
        .bias
        .as_ref()
        .map(|b| floats(b.val()))
        .unwrap_or_else(|| vec![0.0; c_out]);
    (weight, bias)
}

/// A Linear on every row.
pub fn linear_rows(linear: &Linear, x: &Rows) -> Rows {
    let (weight, bias) = weight_and_bias(linear);
    let c = bias.len();
    let mut values = vec![0.0f32; x.b * x.n * c];
    values
        .par_chunks_mut(PROJECTION_ROWS * c)
        .zip(x.values.par_chunks(PROJECTION_ROWS * x.c))
        .for_each(|(out, input)| {
            row_major_gemm(out.len() / c, x.c, c, input, &weight, out);
            for row in out.chunks_exact_mut(c) {
                row.iter_mut().zip(&bias).for_each(|(v, b)| *v += b);
            }
        });
    Rows {
        values,
        b: x.b,
        n: x.n,
        c,
    }
}

/// The weights of one EdgeConv layer as the kernel reads them: the layer,
/// [`crate::edgeconv::EdgeConv`], lends them (this module sits below it).
pub struct EdgeWeights<'a> {
    /// On [h_i ‖ h_j − h_i] (2·c_in → c).
    pub edge_in: &'a Linear,
    /// The second edge Linear's first factor, in a factored layer.
    pub edge_down: Option<&'a Linear>,
    pub edge_out: &'a Linear,
    /// The self branch (c_in → c).
    pub node: &'a Linear,
    pub activation: bool,
}

/// One EdgeConv layer at inference on the CPU (see `EdgeConv::forward`):
/// the first edge Linear's two per-node halves as GEMMs on the
/// patch-mean-shifted features, the self branch as one on the features as
/// they are (the tensor ops' float order, which the parity tests hold to),
/// then the per-edge part fused.
/// `graph`: [B, N, k] neighbour indices into each patch. burn-flex ran the
/// projections as a dozen tensor ops, each allocating and zeroing its
/// output (a fifth of a 10K filter run's profile).
pub fn edge_conv_rows(conv: &EdgeWeights, h: &Rows, graph: &[i32]) -> Rows {
    edge_conv_rows_at(conv, h, graph, None)
}

/// [`edge_conv_rows`] for the points `at` alone (indices into all of `h`'s
/// B·N rows, `b · N + i`), as one patch of `at.len()` rows in that order:
/// the per-node projections of every point (neighbours need them), the
/// per-edge part, nearly all of the cost, only at the points asked for.
/// `None`: every point, `h`'s shape.
pub fn edge_conv_rows_at(
    conv: &EdgeWeights,
    h: &Rows,
    graph: &[i32],
    at: Option<&[usize]>,
) -> Rows {
    let Rows { b, n, c: c_in, .. } = *h;
    let k = graph.len() / (b * n);
    assert_eq!(graph.len(), b * n * k, "one graph row per point");
    let (w, edge_bias) = weight_and_bias(conv.edge_in); // [2·c_in, c]
    let c = edge_bias.len();
    let (w_centre, w_neighbour) = w.split_at(c_in * c);
    let w_difference: Vec<f32> = w_centre
        .iter()
        .zip(w_neighbour)
        .map(|(a, b)| a - b)
        .collect();
    let (w_node, node_bias) = weight_and_bias(conv.node); // [c_in, c]

    // Each patch's features shifted by its mean m (the shift cancels:
    // W_a·h_i + W_b·(h_j − h_i) = (W_a − W_b)·(h_i − m) + W_b·(h_j − m) + W_a·m),
    // which keeps the per-edge sum from cancelling large common terms in f32.
    let means = h.means();
    let shifted = h.centred_by(&means);
    let mut centre_offset = vec![0.0f32; b * c];
    row_major_gemm(b, c_in, c, &means, w_centre, &mut centre_offset);
    with_projection_buffers(|[centre, neighbour, node]| {
        for buffer in [&mut *centre, &mut *neighbour, &mut *node] {
            buffer.resize(b * n * c, 0.0);
        }
        let rows = b * n * c;
        let (centre, neighbour, node) = (
            &mut centre[..rows],
            &mut neighbour[..rows],
            &mut node[..rows],
        );
        centre
            .par_chunks_mut(PROJECTION_ROWS * c)
            .zip(neighbour.par_chunks_mut(PROJECTION_ROWS * c))
            .zip(node.par_chunks_mut(PROJECTION_ROWS * c))
            .enumerate()
            .for_each(|(chunk, ((centre, neighbour), node))| {
                let first = chunk * PROJECTION_ROWS;
                let rows = centre.len() / c;
                let input = &shifted[first * c_in..(first + rows) * c_in];
                row_major_gemm(rows, c_in, c, input, &w_difference, centre);
                row_major_gemm(rows, c_in, c, input, w_neighbour, neighbour);
                let input = &h.values[first * c_in..(first + rows) * c_in];
                row_major_gemm(rows, c_in, c, input, &w_node, node);
                for (r, (centre, node)) in centre
                    .chunks_exact_mut(c)
                    .zip(node.chunks_exact_mut(c))
                    .enumerate()
                {
                    let patch = (first + r) / n;
                    let offsets = &centre_offset[patch * c..(patch + 1) * c];
                    for ((v, o), bias) in centre.iter_mut().zip(offsets).zip(&edge_bias) {
                        *v = *v + o + bias;
                    }
                    for (v, bias) in node.iter_mut().zip(&node_bias) {
                        *v += bias;
                        if conv.activation {
                            *v = v.max(0.0);
                        }
                    }
                }
            });
        let Some(at) = at else {
            let values = edge_max(
                centre,
                neighbour,
                graph,
                [b, n, k, c],
                conv.edge_down,
                conv.edge_out,
                conv.activation,
                node,
            );
            return Rows { values, b, n, c };
        };
        // The chosen points as one patch over all of the batch's rows: their
        // centre and self rows gathered, their neighbours' indices made
        // absolute (patch · N + j).
        let rows_of = |values: &[f32], width: usize| -> Vec<f32> {
            at.iter()
                .flat_map(|&r| &values[r * width..(r + 1) * width])
                .copied()
                .collect()
        };
        let absolute: Vec<i32> = at
            .iter()
            .flat_map(|&r| {
                let patch = (r / n * n) as i32;
                graph[r * k..(r + 1) * k].iter().map(move |&j| patch + j)
            })
            .collect();
        let values = edge_max(
            &rows_of(centre, c),
            neighbour,
            &absolute,
            [1, at.len(), k, c],
            conv.edge_down,
            conv.edge_out,
            conv.activation,
            &rows_of(node, c),
        );
        Rows {
            values,
            b: 1,
            n: at.len(),
            c,
        }
    })
}

thread_local! {
    /// The per-node projections' buffers, kept between layers and calls:
    /// allocated afresh, each layer's (up to 8 MB apiece) was faulted in
    /// and cleared by the kernel again.
    static PROJECTIONS: std::cell::RefCell<[Vec<f32>; 3]> = Default::default();
}

/// Runs `f` on this thread's projection buffers, or on fresh ones where
/// they are in use (a rayon worker that stole another layer's work while
/// waiting inside this one).
fn with_projection_buffers<T>(f: impl FnOnce(&mut [Vec<f32>; 3]) -> T) -> T {
    PROJECTIONS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buffers) => f(&mut buffers),
        Err(_) => f(&mut Default::default()),
    })
}

/// A graph tensor's indices, row-major.
pub(crate) fn indices(graph: &Tensor<3, Int>) -> Vec<i32> {
    graph
        .to_data()
        .convert::<i32>()
        .try_into_vec::<i32>()
        .expect("integer indices")
}

/// Rows of the per-node projections per GEMM (and per parallel task).
const PROJECTION_ROWS: usize = 256;

/// max_j act(W₂·ReLU(centre_i + neighbour_j) + b₂) + node_i for every point i,
/// j over its `neighbours` row. `centre`, `neighbour`, `node`: [B, N, C];
/// `idx`: [B, N, k] indices into each patch. With `edge_down`, W₂ is the
/// product of its two factors (C → rank → C), applied one after the other.
#[allow(clippy::too_many_arguments)]
fn edge_max(
    centre: &[f32],
    neighbour: &[f32],
    idx: &[i32],
    [b, n, k, c]: [usize; 4],
    edge_down: Option<&Linear>,
    edge_out: &Linear,
    activation: bool,
    node: &[f32],
) -> Vec<f32> {
    // Row-major [C_in, C_out] weights: C × C, or C × rank and rank × C.
    let down = edge_down.map(|d| floats(d.weight.val()));
    let (weight, bias) = weight_and_bias(edge_out);
    let rank = down.as_ref().map_or(c, |d| d.len() / c);
    assert_eq!(
        weight.len(),
        rank * c,
        "the second edge Linear maps rank → C"
    );
    assert!(down.as_ref().is_none_or(|d| d.len() == c * rank));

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
            gather_edges(level, centre, neighbour, idx, first, n, k, c, edges);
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
    out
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
        idx: &[i32],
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
    use crate::{HybridPf, HybridPfConfig};
    use burn::tensor::Distribution;

    #[test]
    fn a_layer_at_some_points_is_those_rows_of_the_layer() {
        let device = Device::flex();
        let model = HybridPfConfig::lite().init(&device);
        let conv = &model.long_encoder.conv2;
        let h = Rows::from_tensor(Tensor::<3>::random(
            [3, 60, 32],
            Distribution::Normal(0.0, 1.0),
            &device,
        ));
        let graph = crate::knn::knn_rows(&h, 10);
        let all = edge_conv_rows(&conv.weights(), &h, &graph);
        let at = [0, 59, 60, 61, 125, 179, 7, 7];
        let some = edge_conv_rows_at(&conv.weights(), &h, &graph, Some(&at));
        assert_eq!((some.b, some.n, some.c), (1, at.len(), all.c));
        for (got, &r) in some.values.chunks_exact(all.c).zip(&at) {
            let want = &all.values[r * all.c..(r + 1) * all.c];
            for (a, b) in got.iter().zip(want) {
                assert!(
                    (a - b).abs() <= 1e-5 * b.abs().max(1.0),
                    "row {r}: {a} vs {b}"
                );
            }
        }
    }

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
            // The score and the velocity (D_L on E_L's features), each walked on host rows.
            for pass in [HybridPf::score, HybridPf::velocity] {
                let fused = floats(pass(&model, x.clone()));
                let plain = floats(without_fused(|| pass(&model, x.clone())));
                let scale = plain.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let worst = fused
                    .iter()
                    .zip(&plain)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(worst <= 1e-5 * scale.max(1.0), "{worst} (scale {scale})");
            }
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
