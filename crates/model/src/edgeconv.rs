//! Dynamic EdgeConv as StraightPCF computes it (model-spec §1.1):
//! h'_i = max_j MLP_e([h_i ‖ h_j − h_i]) + MLP_s(h_i).

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::knn::gather_neighbours;

#[derive(Config, Debug)]
pub struct EdgeConvConfig {
    pub c_in: usize,
    pub c_out: usize,
    /// ReLU after the edge MLP and on the self branch; off for the last encoder layer.
    #[config(default = true)]
    pub activation: bool,
    /// Factor the second edge Linear through this many channels (c_out → rank → c_out).
    #[config(default = "None")]
    pub rank: Option<usize>,
}

impl EdgeConvConfig {
    pub fn init(&self, device: &Device) -> EdgeConv {
        EdgeConv {
            edge_in: LinearConfig::new(2 * self.c_in, self.c_out).init(device),
            edge_down: self.rank.map(|r| {
                LinearConfig::new(self.c_out, r)
                    .with_bias(false)
                    .init(device)
            }),
            edge_out: LinearConfig::new(self.rank.unwrap_or(self.c_out), self.c_out).init(device),
            node: LinearConfig::new(self.c_in, self.c_out).init(device),
            activation: self.activation,
            c_in: self.c_in,
        }
    }
}

#[derive(Module, Debug)]
pub struct EdgeConv {
    /// First edge Linear, on [h_i ‖ h_j − h_i] (2·c_in → c_out): the reference's `mlp.0`.
    pub edge_in: Linear,
    /// In a factored layer, the second edge Linear's first factor (c_out → rank, no bias).
    pub edge_down: Option<Linear>,
    /// Second edge Linear (c_out → c_out, or rank → c_out when factored): `mlp.2`.
    pub edge_out: Linear,
    /// Self branch (c_in → c_out): `lin`.
    pub node: Linear,
    pub activation: bool,
    pub c_in: usize,
}

impl EdgeConv {
    /// `h`: [B, N, c_in]; `neighbours`: [B, N, K] → [B, N, c_out].
    ///
    /// The first edge Linear is applied as two per-node projections: with
    /// W = [W_a | W_b], W·[h_i ‖ h_j − h_i] + b = (W_a − W_b)·h_i + b + W_b·h_j,
    /// so only the second Linear runs per edge. Inference on the CPU takes
    /// host-array kernels with the per-edge part fused ([`crate::cpu`]);
    /// training on the CPU takes the per-edge part as one autodiff
    /// operation ([`crate::edge_autodiff`]); GPUs take tensor ops.
    pub fn forward(&self, h: Tensor<3>, neighbours: &Tensor<3, Int>) -> Tensor<3> {
        if crate::cpu::fused_available(&h) {
            let device = h.device();
            let h = crate::cpu::Rows::from_tensor(h);
            let graph = crate::cpu::indices(neighbours);
            return crate::cpu::edge_conv_rows(&self.weights(), &h, &graph).into_tensor(&device);
        }
        let (centre, neighbour) = self.projections(h.clone());
        let node = self.node_branch(h);
        if crate::edge_autodiff::available(&centre) {
            return self.edges_fused(centre, neighbour, neighbours) + node;
        }
        let edges = relu(centre.unsqueeze_dim::<4>(2) + gather_neighbours(neighbour, neighbours));
        let edges = match &self.edge_down {
            Some(down) => down.forward(edges),
            None => edges,
        };
        let mut edges = self.edge_out.forward(edges);
        if self.activation {
            edges = relu(edges);
        }
        edges.max_dim(2).squeeze_dim::<3>(2) + node
    }

    /// act(W_node·h_i + b_node): the self branch.
    fn node_branch(&self, h: Tensor<3>) -> Tensor<3> {
        let node = self.node.forward(h);
        if self.activation { relu(node) } else { node }
    }

    /// The per-edge part as one autodiff operation on the CPU
    /// ([`crate::edge_autodiff`]): the same values and gradients as the
    /// tensor ops, without the edge tensors.
    fn edges_fused(
        &self,
        centre: Tensor<3>,
        neighbour: Tensor<3>,
        neighbours: &Tensor<3, Int>,
    ) -> Tensor<3> {
        let [b, n, c] = centre.dims();
        let k = neighbours.dims()[2];
        // The graph's patch-local indices as rows of the whole batch.
        let mut graph = crate::cpu::indices(neighbours);
        for (row, j) in graph.iter_mut().enumerate() {
            *j += (row / (n * k) * n) as i32;
        }
        let bias = match &self.edge_out.bias {
            Some(bias) => bias.val(),
            None => Tensor::zeros([c], &centre.device()),
        };
        crate::edge_autodiff::edge_max(
            centre.reshape([b * n, c]),
            neighbour.reshape([b * n, c]),
            graph,
            k,
            self.edge_down.as_ref().map(|d| d.weight.val()),
            self.edge_out.weight.val(),
            bias,
            self.activation,
        )
        .reshape([b, n, c])
    }

    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.node.weight.val().dims()[1]
    }

    /// Every Linear of the layer, in a fixed order (edge in, the factor if
    /// any, edge out, self branch).
    pub fn linears(&self) -> impl Iterator<Item = &Linear> {
        [
            Some(&self.edge_in),
            self.edge_down.as_ref(),
            Some(&self.edge_out),
            Some(&self.node),
        ]
        .into_iter()
        .flatten()
    }

    /// The weights as the CPU kernel reads them.
    pub fn weights(&self) -> crate::cpu::EdgeWeights<'_> {
        crate::cpu::EdgeWeights {
            edge_in: &self.edge_in,
            edge_down: self.edge_down.as_ref(),
            edge_out: &self.edge_out,
            node: &self.node,
            activation: self.activation,
        }
    }

    /// The per-node halves of the first edge Linear: (W_a − W_b)·h_i + b and W_b·h_j.
    fn projections(&self, h: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        let c = self.c_in;
        let w = self.edge_in.weight.val(); // [2·c_in, c_out]
        let c_out = w.dims()[1];
        let w_centre = w.clone().narrow(0, 0, c);
        let w_neighbour = w.narrow(0, c, c);
        // Projections of features shifted by their per-patch mean m (the shift
        // cancels: W_a·h_i + W_b·(h_j − h_i) = (W_a − W_b)·(h_i − m) + W_b·(h_j − m) + W_a·m),
        // which keeps the per-edge sum from cancelling large common terms in f32.
        let mean = h.clone().mean_dim(1); // [B, 1, c_in]
        let shifted = h - mean.clone();
        let mut centre = shifted
            .clone()
            .matmul((w_centre.clone() - w_neighbour.clone()).unsqueeze::<3>())
            + mean.matmul(w_centre.unsqueeze::<3>());
        if let Some(b) = &self.edge_in.bias {
            centre = centre + b.val().reshape([1, 1, c_out]);
        }
        let neighbour = shifted.matmul(w_neighbour.unsqueeze::<3>());
        (centre, neighbour)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::floats;
    use crate::edge_autodiff::{available, with_tensor_ops};
    use crate::edge_train::tests::close;

    /// Training on the CPU: the layer's values and the gradients of its input
    /// and every parameter are the tensor ops' with the per-edge operation.
    #[test]
    fn per_edge_operation_trains_as_the_tensor_ops() {
        let device = Device::flex().autodiff();
        let (b, n, k, c_in, c_out) = (2, 12, 4, 5, 8);
        let wave =
            |len: usize, f: f32| -> Vec<f32> { (0..len).map(|i| (i as f32 * f).sin()).collect() };
        let h = Tensor::<3>::from_data(
            TensorData::new(wave(b * n * c_in, 0.7), [b, n, c_in]),
            &device,
        );
        let graph: Vec<i64> = (0..b * n * k)
            .map(|i| ((i / k % n + 1 + i % k * 3) % n) as i64)
            .collect();
        let neighbours = Tensor::<3, Int>::from_data(TensorData::new(graph, [b, n, k]), &device);
        let upstream = Tensor::<3>::from_data(
            TensorData::new(wave(b * n * c_out, 1.3), [b, n, c_out]),
            &device,
        );
        for (rank, activation) in [(None, true), (None, false), (Some(3), true)] {
            let layer = EdgeConvConfig::new(c_in, c_out)
                .with_rank(rank)
                .with_activation(activation)
                .init(&device);
            let run = || {
                let x = h.clone().require_grad();
                let out = layer.forward(x.clone(), &neighbours);
                let grads = (out.clone() * upstream.clone()).sum().backward();
                let grad = |t: Tensor<2>| floats(t.grad(&grads).expect("a gradient"));
                let mut all = vec![
                    ("values", floats(out.inner())),
                    ("input", floats(x.grad(&grads).expect("a gradient"))),
                    ("edge_in", grad(layer.edge_in.weight.val())),
                    ("edge_out", grad(layer.edge_out.weight.val())),
                    ("node", grad(layer.node.weight.val())),
                    (
                        "edge_out bias",
                        floats(
                            layer
                                .edge_out
                                .bias
                                .as_ref()
                                .unwrap()
                                .val()
                                .grad(&grads)
                                .unwrap(),
                        ),
                    ),
                ];
                if let Some(down) = &layer.edge_down {
                    all.push(("edge_down", grad(down.weight.val())));
                }
                all
            };
            assert!(available(&h));
            let fused = run();
            let reference = with_tensor_ops(run);
            for ((what, got), (_, want)) in fused.iter().zip(&reference) {
                close(what, got, want);
            }
        }
    }
}
