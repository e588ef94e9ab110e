//! The StraightPCF feature encoder topology (model-spec §1.2), used for both
//! E_L and E_S: three dynamic EdgeConv layers, the first two outputs
//! concatenated into the third, whose graph is built on the second's output.

use burn::prelude::*;

use crate::config::CheapConv;
use crate::edgeconv::{EdgeConv, EdgeConvConfig};
use crate::knn::knn;

#[derive(Config, Debug)]
pub struct FeatureEncoderConfig {
    pub c_in: usize,
    pub widths: [usize; 3],
    pub k: usize,
    /// A cheaper third layer (factored edge Linear, its own k).
    #[config(default = "None")]
    pub conv3: Option<CheapConv>,
}

impl FeatureEncoderConfig {
    pub fn init(&self, device: &Device) -> FeatureEncoder {
        let [w1, w2, w3] = self.widths;
        FeatureEncoder {
            conv1: EdgeConvConfig::new(self.c_in, w1).init(device),
            conv2: EdgeConvConfig::new(w1, w2).init(device),
            conv3: EdgeConvConfig::new(w1 + w2, w3)
                .with_activation(false)
                .with_rank(self.conv3.and_then(|c| c.rank))
                .init(device),
            k: self.k,
            k3: self.conv3.map_or(self.k, |c| c.k),
        }
    }
}

#[derive(Module, Debug)]
pub struct FeatureEncoder {
    pub conv1: EdgeConv,
    pub conv2: EdgeConv,
    pub conv3: EdgeConv,
    /// Neighbours in the first two layers' graphs.
    pub k: usize,
    /// Neighbours in the third layer's graph.
    pub k3: usize,
}

/// Every intermediate of one encoder pass (the parity test checks each).
pub struct EncoderOutput {
    pub h1: Tensor<3>,
    pub h2: Tensor<3>,
    pub features: Tensor<3>,
    pub graph2: Tensor<3, Int>,
    pub graph3: Tensor<3, Int>,
}

impl FeatureEncoder {
    /// `input`: [B, N, c_in]; `graph1`: conv1's neighbours (built on xyz).
    pub fn forward(&self, input: Tensor<3>, graph1: &Tensor<3, Int>) -> EncoderOutput {
        let h1 = self.conv1.forward(input, graph1);
        let graph2 = knn(h1.clone(), self.k);
        self.forward_from(h1, graph2, None)
    }

    /// From conv1's output on, with conv2's graph given and conv3's graph given or built.
    pub fn forward_from(
        &self,
        h1: Tensor<3>,
        graph2: Tensor<3, Int>,
        graph3: Option<Tensor<3, Int>>,
    ) -> EncoderOutput {
        let h2 = self.conv2.forward(h1.clone(), &graph2);
        let graph3 = graph3.unwrap_or_else(|| knn(h2.clone(), self.k3));
        self.forward_third(h1, h2, graph2, graph3)
    }

    /// The third layer on the first two layers' outputs, with its graph.
    pub fn forward_third(
        &self,
        h1: Tensor<3>,
        h2: Tensor<3>,
        graph2: Tensor<3, Int>,
        graph3: Tensor<3, Int>,
    ) -> EncoderOutput {
        let features = self
            .conv3
            .forward(Tensor::cat(vec![h1.clone(), h2.clone()], 2), &graph3);
        EncoderOutput {
            h1,
            h2,
            features,
            graph2,
            graph3,
        }
    }
}
