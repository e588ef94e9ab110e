//! The per-edge part of an EdgeConv layer for training on the CPU, forward
//! and backward, without the [B, N, k, C] edge tensors that autodiff's tensor
//! ops build (gather, add, ReLU, one or two Linears, maximum: each a tensor
//! of every edge, kept for the backward, and as many again in the backward).
//!
//! Forward, per point i and channel c:
//! `out_ic = act(max_j z_ijc + b_c)`, `z_ij = W_out · [W_down ·] ReLU(A_i + B_j)`
//! over the point's k neighbours j; it records which neighbour won each
//! (point, channel). The backward recomputes each tile of edges and sends
//! each output gradient through its winner alone (the maximum's gradient),
//! as dense GEMMs on a tile whose other entries are zero: about twice the
//! forward's multiply-adds, and memory for one tile of edges per thread.
//!
//! Layout: row-major f32; `centre` [R, C] (the points' A rows), `neighbour`
//! [M, C] (the B rows the graph indexes), `graph` [R, k] absolute rows of
//! `neighbour`; weights as [`crate::cpu`] reads them ([C_in, C_out]).
//! The layer's node branch and per-node projections stay tensor ops.

use burn::prelude::*;
use burn::tensor::activation::relu;
use rayon::prelude::*;

/// Points per tile: k·POINTS edge rows per GEMM (taller than the inference
/// kernel's 8: the backward's weight-gradient GEMMs sum over the rows).
const POINTS: usize = 32;

/// Tiles are summed in this many contiguous ranges, whatever the thread
/// count, so that the weight gradients' float order (and a run's steps) is
/// the same on every machine.
const RANGES: usize = 8;

/// The second edge Linear, optionally factored, and the activation.
#[derive(Clone, Copy, Debug)]
pub struct EdgeMaxWeights<'a> {
    /// [C, rank]: the factored layer's first factor (no bias).
    pub down: Option<&'a [f32]>,
    /// [rank or C, C].
    pub out: &'a [f32],
    /// [C].
    pub bias: &'a [f32],
    /// ReLU on the result.
    pub activation: bool,
}

impl EdgeMaxWeights<'_> {
    fn channels(&self) -> usize {
        self.bias.len()
    }

    /// The width between the two factors (C when not factored).
    fn rank(&self) -> usize {
        self.out.len() / self.channels()
    }
}

/// What the forward returns and its backward reads.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeMaxForward {
    /// [R, C]: act(max_j z_ij + b).
    pub values: Vec<f32>,
    /// [R, C]: the neighbour slot (0..k) whose edge gave each maximum.
    pub winners: Vec<u16>,
}

/// Gradients of a loss with respect to the forward's inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeMaxGradients {
    pub centre: Vec<f32>,
    pub neighbour: Vec<f32>,
    pub down: Option<Vec<f32>>,
    pub out: Vec<f32>,
    pub bias: Vec<f32>,
}

fn check(centre: &[f32], neighbour: &[f32], graph: &[i32], k: usize, w: &EdgeMaxWeights) {
    let c = w.channels();
    let r = w.rank();
    assert!(k > 0 && k <= u16::MAX as usize, "k = {k}");
    assert_eq!(centre.len() % c, 0, "centre rows of C");
    assert_eq!(neighbour.len() % c, 0, "neighbour rows of C");
    assert_eq!(graph.len(), centre.len() / c * k, "k neighbours per point");
    assert_eq!(w.out.len(), r * c, "the second edge Linear maps rank → C");
    assert!(
        w.down.is_none_or(|d| d.len() == c * r),
        "the first factor maps C → rank"
    );
    assert!(w.down.is_some() || r == c, "an unfactored layer is C → C");
    let m = (neighbour.len() / c) as i32;
    assert!(
        graph.iter().all(|&j| (0..m).contains(&j)),
        "neighbour indices within the rows"
    );
}

/// ReLU(A_i + B_j) for the k edges of `points` points from `first` on.
fn gather(
    centre: &[f32],
    neighbour: &[f32],
    graph: &[i32],
    first: usize,
    points: usize,
    k: usize,
    c: usize,
    edges: &mut [f32],
) {
    for p in 0..points {
        let i = first + p;
        let a = &centre[i * c..(i + 1) * c];
        for s in 0..k {
            let j = graph[i * k + s] as usize;
            let b = &neighbour[j * c..(j + 1) * c];
            let row = &mut edges[(p * k + s) * c..(p * k + s + 1) * c];
            for ((e, a), b) in row.iter_mut().zip(a).zip(b) {
                *e = (a + b).max(0.0);
            }
        }
    }
}

/// Row-major `dst (m × n) [+]= lhs (m × inner) · rhs (inner × n)`, either
/// operand stored transposed (`lhs` as inner × m, `rhs` as n × inner).
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    n: usize,
    inner: usize,
    dst: &mut [f32],
    accumulate: bool,
    lhs: &[f32],
    lhs_transposed: bool,
    rhs: &[f32],
    rhs_transposed: bool,
) {
    assert!(dst.len() >= m * n && lhs.len() >= m * inner && rhs.len() >= inner * n);
    let (lhs_cs, lhs_rs) = if lhs_transposed { (m, 1) } else { (1, inner) };
    let (rhs_cs, rhs_rs) = if rhs_transposed { (inner, 1) } else { (1, n) };
    // SAFETY: the assertion bounds every access of the three row-major (or,
    // as the strides say, transposed) matrices; `dst` is a unique borrow.
    unsafe {
        gemm::gemm(
            m,
            n,
            inner,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// A tile's edges, their factored middle (when factored) and products.
struct Tile {
    edges: Vec<f32>,
    mid: Vec<f32>,
    product: Vec<f32>,
}

impl Tile {
    fn new(k: usize, c: usize, rank: usize, factored: bool) -> Self {
        let rows = POINTS * k;
        Tile {
            edges: vec![0.0; rows * c],
            mid: if factored {
                vec![0.0; rows * rank]
            } else {
                Vec::new()
            },
            product: vec![0.0; rows * c],
        }
    }

    /// Gathers the tile's edges and runs the second Linear on them.
    #[allow(clippy::too_many_arguments)]
    fn compute(
        &mut self,
        centre: &[f32],
        neighbour: &[f32],
        graph: &[i32],
        first: usize,
        points: usize,
        k: usize,
        w: &EdgeMaxWeights,
    ) {
        let (c, r, rows) = (w.channels(), w.rank(), points * k);
        gather(
            centre,
            neighbour,
            graph,
            first,
            points,
            k,
            c,
            &mut self.edges,
        );
        match w.down {
            Some(down) => {
                gemm(
                    rows,
                    r,
                    c,
                    &mut self.mid,
                    false,
                    &self.edges,
                    false,
                    down,
                    false,
                );
                gemm(
                    rows,
                    c,
                    r,
                    &mut self.product,
                    false,
                    &self.mid,
                    false,
                    w.out,
                    false,
                );
            }
            None => gemm(
                rows,
                c,
                c,
                &mut self.product,
                false,
                &self.edges,
                false,
                w.out,
                false,
            ),
        }
    }

    /// What the second Linear read: the middle when factored, else the edges.
    fn linear_input(&self, factored: bool) -> &[f32] {
        if factored { &self.mid } else { &self.edges }
    }
}

/// The forward: act(max_j z_ij + b) for every point, and the winners.
pub fn edge_max_forward(
    centre: &[f32],
    neighbour: &[f32],
    graph: &[i32],
    k: usize,
    w: &EdgeMaxWeights,
) -> EdgeMaxForward {
    check(centre, neighbour, graph, k, w);
    let c = w.channels();
    let rows = centre.len() / c;
    let mut values = vec![0.0f32; rows * c];
    let mut winners = vec![0u16; rows * c];
    values
        .par_chunks_mut(POINTS * c)
        .zip(winners.par_chunks_mut(POINTS * c))
        .enumerate()
        .for_each_init(
            || Tile::new(k, c, w.rank(), w.down.is_some()),
            |tile, (t, (values, winners))| {
                let points = values.len() / c;
                tile.compute(centre, neighbour, graph, t * POINTS, points, k, w);
                for p in 0..points {
                    let best = &mut values[p * c..(p + 1) * c];
                    let slot = &mut winners[p * c..(p + 1) * c];
                    best.fill(f32::NEG_INFINITY);
                    for s in 0..k {
                        let row = &tile.product[(p * k + s) * c..(p * k + s + 1) * c];
                        for ((m, at), &v) in best.iter_mut().zip(slot.iter_mut()).zip(row) {
                            if v > *m {
                                *m = v;
                                *at = s as u16;
                            }
                        }
                    }
                    // The bias and the (monotone) activation commute with the maximum.
                    for (m, b) in best.iter_mut().zip(w.bias) {
                        *m += b;
                        if w.activation {
                            *m = m.max(0.0);
                        }
                    }
                }
            },
        );
    EdgeMaxForward { values, winners }
}

/// One range of tiles' share of the weight and neighbour gradients.
struct Partial {
    neighbour: Vec<f32>,
    down: Vec<f32>,
    out: Vec<f32>,
}

/// The backward of [`edge_max_forward`]: `grad` [R, C] is the loss's
/// gradient with respect to its values.
pub fn edge_max_backward(
    grad: &[f32],
    forward: &EdgeMaxForward,
    centre: &[f32],
    neighbour: &[f32],
    graph: &[i32],
    k: usize,
    w: &EdgeMaxWeights,
) -> EdgeMaxGradients {
    check(centre, neighbour, graph, k, w);
    let (c, r) = (w.channels(), w.rank());
    let factored = w.down.is_some();
    let rows = centre.len() / c;
    assert_eq!(grad.len(), rows * c, "one gradient per value");
    assert_eq!(forward.values.len(), rows * c, "the forward of these rows");
    // Through the activation: its gradient is 0 where it clipped.
    let through: Vec<f32> = grad
        .iter()
        .zip(&forward.values)
        .map(|(g, v)| if w.activation && *v <= 0.0 { 0.0 } else { *g })
        .collect();
    let mut bias = vec![0.0f32; c];
    for row in through.chunks_exact(c) {
        bias.iter_mut().zip(row).for_each(|(b, g)| *b += g);
    }

    let tiles = rows.div_ceil(POINTS);
    let per_range = tiles.div_ceil(RANGES).max(1);
    let mut centre_grad = vec![0.0f32; rows * c];
    let partials: Vec<Partial> = centre_grad
        .par_chunks_mut(per_range * POINTS * c)
        .enumerate()
        .map(|(range, centre_grad)| {
            let mut partial = Partial {
                neighbour: vec![0.0; neighbour.len()],
                down: vec![0.0; if factored { c * r } else { 0 }],
                out: vec![0.0; r * c],
            };
            let mut tile = Tile::new(k, c, r, factored);
            let mut d_product = vec![0.0f32; POINTS * k * c];
            let mut d_mid = vec![0.0f32; POINTS * k * r];
            let mut d_edges = vec![0.0f32; POINTS * k * c];
            for (t, centre_grad) in centre_grad.chunks_mut(POINTS * c).enumerate() {
                let first = (range * per_range + t) * POINTS;
                let points = centre_grad.len() / c;
                let edge_rows = points * k;
                tile.compute(centre, neighbour, graph, first, points, k, w);
                // Each (point, channel) gradient goes to its winning edge.
                let d_product = &mut d_product[..edge_rows * c];
                d_product.fill(0.0);
                for p in 0..points {
                    let i = first + p;
                    for ch in 0..c {
                        let s = forward.winners[i * c + ch] as usize;
                        d_product[(p * k + s) * c + ch] = through[i * c + ch];
                    }
                }
                // z = x · W_out (x: the middle, or the edges): dW_out += xᵀ · dz, dx = dz · W_outᵀ.
                let x = &tile.linear_input(factored)[..edge_rows * r];
                gemm(
                    r,
                    c,
                    edge_rows,
                    &mut partial.out,
                    true,
                    x,
                    true,
                    d_product,
                    false,
                );
                let d_x = if factored {
                    &mut d_mid[..edge_rows * r]
                } else {
                    &mut d_edges[..edge_rows * c]
                };
                gemm(edge_rows, r, c, d_x, false, d_product, false, w.out, true);
                if let Some(down) = w.down {
                    // mid = e · W_down: dW_down += eᵀ · dmid, de = dmid · W_downᵀ.
                    let e = &tile.edges[..edge_rows * c];
                    let d_mid = &d_mid[..edge_rows * r];
                    gemm(
                        c,
                        r,
                        edge_rows,
                        &mut partial.down,
                        true,
                        e,
                        true,
                        d_mid,
                        false,
                    );
                    gemm(
                        edge_rows,
                        c,
                        r,
                        &mut d_edges[..edge_rows * c],
                        false,
                        d_mid,
                        false,
                        down,
                        true,
                    );
                }
                // Through the edge ReLU, to A_i and B_j.
                for p in 0..points {
                    let i = first + p;
                    let a = &mut centre_grad[p * c..(p + 1) * c];
                    for s in 0..k {
                        let e = (p * k + s) * c;
                        let j = graph[i * k + s] as usize;
                        let b = &mut partial.neighbour[j * c..(j + 1) * c];
                        for ch in 0..c {
                            let d = if tile.edges[e + ch] > 0.0 {
                                d_edges[e + ch]
                            } else {
                                0.0
                            };
                            a[ch] += d;
                            b[ch] += d;
                        }
                    }
                }
            }
            partial
        })
        .collect();

    let mut total = Partial {
        neighbour: vec![0.0; neighbour.len()],
        down: vec![0.0; if factored { c * r } else { 0 }],
        out: vec![0.0; r * c],
    };
    for partial in &partials {
        for (into, from) in [
            (&mut total.neighbour, &partial.neighbour),
            (&mut total.down, &partial.down),
            (&mut total.out, &partial.out),
        ] {
            into.iter_mut().zip(from).for_each(|(a, b)| *a += b);
        }
    }
    EdgeMaxGradients {
        centre: centre_grad,
        neighbour: total.neighbour,
        down: factored.then_some(total.down),
        out: total.out,
        bias,
    }
}

/// The same computation with burn tensor ops, as autodiff trains it
/// today (the reference of the tests and `benches/edge_train.rs`):
/// `centre` [R, C], `neighbour` [M, C], `graph` [R·k] rows of `neighbour`,
/// `down` [C, rank], `out` [rank or C, C], `bias` [1, C] → [R, C].
#[allow(clippy::too_many_arguments)]
pub fn edge_max_tensor_ops(
    centre: Tensor<2>,
    neighbour: Tensor<2>,
    graph: Tensor<1, Int>,
    k: usize,
    down: Option<Tensor<2>>,
    out: Tensor<2>,
    bias: Tensor<2>,
    activation: bool,
) -> Tensor<2> {
    let [points, c] = centre.dims();
    let edges =
        relu(centre.unsqueeze_dim::<3>(1) + neighbour.select(0, graph).reshape([points, k, c]))
            .reshape([points * k, c]);
    let x = match down {
        Some(d) => edges.matmul(d),
        None => edges,
    };
    let mut z = x.matmul(out) + bias;
    if activation {
        z = relu(z);
    }
    z.reshape([points, k, c]).max_dim(1).reshape([points, c])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small deterministic generator (xorshift64*) for test values.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }

        /// Uniform in [-1, 1).
        fn value(&mut self) -> f32 {
            (self.next() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        }

        fn below(&mut self, n: usize) -> i32 {
            (self.next() % n as u64) as i32
        }
    }

    fn random(rng: &mut Rng, len: usize) -> Vec<f32> {
        (0..len).map(|_| rng.value()).collect()
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// Every value within 1e-4 of the largest |want| (at least 1) of its reference.
    pub(crate) fn close(what: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{what}");
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
        let worst = got
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4 * scale, "{what}: {worst} (scale {scale})");
    }

    /// The forward and every gradient against burn's autodiff of the same
    /// layer written with tensor ops (gather, add, ReLU, Linears, maximum).
    #[test]
    fn forward_and_gradients_match_autodiff_of_the_tensor_ops() {
        let device = Device::flex().autodiff();
        let (points, m, k, c) = (21, 30, 5, 12);
        for (rank, activation) in [
            (None, true),
            (None, false),
            (Some(4), true),
            (Some(4), false),
        ] {
            let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
            let r = rank.unwrap_or(c);
            let centre = random(&mut rng, points * c);
            let neighbour = random(&mut rng, m * c);
            let graph: Vec<i32> = (0..points * k).map(|_| rng.below(m)).collect();
            let down = rank.map(|r| random(&mut rng, c * r));
            let out = random(&mut rng, r * c);
            let bias = random(&mut rng, c);
            let upstream = random(&mut rng, points * c);
            let w = EdgeMaxWeights {
                down: down.as_deref(),
                out: &out,
                bias: &bias,
                activation,
            };
            let forward = edge_max_forward(&centre, &neighbour, &graph, k, &w);
            let got = edge_max_backward(&upstream, &forward, &centre, &neighbour, &graph, k, &w);

            let tensor = |v: &[f32], shape: [usize; 2]| {
                Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), &device).require_grad()
            };
            let a = tensor(&centre, [points, c]);
            let b = tensor(&neighbour, [m, c]);
            let w_down = down.as_ref().map(|d| tensor(d, [c, r]));
            let w_out = tensor(&out, [r, c]);
            let w_bias = tensor(&bias, [1, c]);
            let idx = Tensor::<1, Int>::from_data(
                TensorData::new(
                    graph.iter().map(|&j| j as i64).collect::<Vec<_>>(),
                    [points * k],
                ),
                &device,
            );
            let want = edge_max_tensor_ops(
                a.clone(),
                b.clone(),
                idx,
                k,
                w_down.clone(),
                w_out.clone(),
                w_bias.clone(),
                activation,
            );
            close("values", &forward.values, &values(want.clone().inner()));
            let loss = (want
                * Tensor::<2>::from_data(TensorData::new(upstream, [points, c]), &device))
            .sum();
            let grads = loss.backward();
            let grad = |t: &Tensor<2>| values(t.grad(&grads).expect("a gradient"));
            close("centre", &got.centre, &grad(&a));
            close("neighbour", &got.neighbour, &grad(&b));
            close("out", &got.out, &grad(&w_out));
            close("bias", &got.bias, &grad(&w_bias));
            if let Some(d) = &w_down {
                close("down", got.down.as_deref().expect("factored"), &grad(d));
            }
        }
    }

    /// Tiles split across ranges sum to the same gradients whatever the thread count.
    #[test]
    fn gradients_do_not_depend_on_the_thread_count() {
        let (points, m, k, c) = (200, 200, 6, 8);
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        let centre = random(&mut rng, points * c);
        let neighbour = random(&mut rng, m * c);
        let graph: Vec<i32> = (0..points * k).map(|_| rng.below(m)).collect();
        let out = random(&mut rng, c * c);
        let bias = random(&mut rng, c);
        let upstream = random(&mut rng, points * c);
        let w = EdgeMaxWeights {
            down: None,
            out: &out,
            bias: &bias,
            activation: true,
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let f = edge_max_forward(&centre, &neighbour, &graph, k, &w);
                    edge_max_backward(&upstream, &f, &centre, &neighbour, &graph, k, &w)
                })
        };
        assert_eq!(run(1), run(3));
    }
}
