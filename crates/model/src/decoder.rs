//! Decoders: the StraightPCF fully connected decoder (D_L, and D_S in the v1
//! ablation) and HybridPF's dynamic-EdgeConv decoder D_S.

use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::edgeconv::{EdgeConv, EdgeConvConfig};
use crate::knn::knn;

#[derive(Config, Debug)]
pub struct FcDecoderConfig {
    pub c_in: usize,
    pub hidden: [usize; 2],
    #[config(default = 0.1)]
    pub dropout: f64,
}

impl FcDecoderConfig {
    pub fn init(&self, device: &Device) -> FcDecoder {
        let [h1, h2] = self.hidden;
        FcDecoder {
            lin1: LinearConfig::new(self.c_in, h1).init(device),
            bn1: BatchNormConfig::new(h1)
                .with_epsilon(1e-5)
                .with_momentum(0.1)
                .init(device),
            lin2: LinearConfig::new(h1, h2).init(device),
            bn2: BatchNormConfig::new(h2)
                .with_epsilon(1e-5)
                .with_momentum(0.1)
                .init(device),
            lin3: LinearConfig::new(h2, 3).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
        }
    }
}

/// Point-wise: Linear → BatchNorm → ReLU → Dropout, twice, then Linear → 3.
#[derive(Module, Debug)]
pub struct FcDecoder {
    pub lin1: Linear,
    pub bn1: BatchNorm,
    pub lin2: Linear,
    pub bn2: BatchNorm,
    pub lin3: Linear,
    pub dropout: Dropout,
}

impl FcDecoder {
    /// `features`: [B, N, C] → [B, N, 3]. BatchNorm statistics are taken over all B·N points.
    pub fn forward(&self, features: Tensor<3>) -> Tensor<3> {
        let [b, n, c] = features.dims();
        let x = features.reshape([b * n, c]);
        let x = self
            .dropout
            .forward(relu(self.bn1.forward(self.lin1.forward(x))));
        let x = self
            .dropout
            .forward(relu(self.bn2.forward(self.lin2.forward(x))));
        self.lin3.forward(x).reshape([b, n, 3])
    }
}

#[derive(Config, Debug)]
pub struct EdgeConvDecoderConfig {
    pub c_in: usize,
    pub widths: [usize; 2],
    pub k: usize,
}

impl EdgeConvDecoderConfig {
    pub fn init(&self, device: &Device) -> EdgeConvDecoder {
        let [w1, w2] = self.widths;
        EdgeConvDecoder {
            dec1: EdgeConvConfig::new(self.c_in, w1).init(device),
            dec2: EdgeConvConfig::new(w1, w2).init(device),
            head: LinearConfig::new(w2, 3).init(device),
            k: self.k,
        }
    }
}

/// Two dynamic EdgeConv layers whose graphs are rebuilt in feature space, then a linear head.
#[derive(Module, Debug)]
pub struct EdgeConvDecoder {
    pub dec1: EdgeConv,
    pub dec2: EdgeConv,
    pub head: Linear,
    pub k: usize,
}

impl EdgeConvDecoder {
    /// `features`: [B, N, C] → [B, N, 3].
    pub fn forward(&self, features: Tensor<3>) -> Tensor<3> {
        let g1 = knn(features.clone(), self.k);
        let d1 = self.dec1.forward(features, &g1);
        let g2 = knn(d1.clone(), self.k);
        let d2 = self.dec2.forward(d1, &g2);
        self.head.forward(d2)
    }
}
