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
    /// training and GPUs take tensor ops.
    pub fn forward(&self, h: Tensor<3>, neighbours: &Tensor<3, Int>) -> Tensor<3> {
        if crate::cpu::fused_available(&h) {
            let device = h.device();
            let h = crate::cpu::Rows::from_tensor(h);
            let graph = crate::cpu::indices(neighbours);
            return crate::cpu::edge_conv_rows(&self.weights(), &h, &graph).into_tensor(&device);
        }
        let (centre, neighbour) = self.projections(h.clone());
        let mut node = self.node.forward(h);
        if self.activation {
            node = relu(node);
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
