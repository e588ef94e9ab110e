//! The network's inference passes on the CPU, layer to layer on host rows
//! ([`Rows`]) instead of tensors: each conversion between burn-flex tensors
//! and host values copies them, so the score and the velocity convert once
//! in and once out. The same layers and graphs as [`HybridPf::forward`]
//! (tested against the tensor ops to float rounding).

use burn::prelude::*;

use crate::cpu::{Rows, edge_conv_rows, edge_conv_rows_at, linear_rows};
use crate::decoder::EdgeConvDecoder;
use crate::encoder::FeatureEncoder;
use crate::knn::knn_rows;
use crate::network::{HybridPf, LongFront};

/// The score s(x, E_L(x)) of `x` [B, N, 3] (at each patch's noise
/// level `levels`, for a network that reads it: [`HybridPf::score_at`]).
pub fn score(model: &HybridPf, x: Tensor<3>, levels: Option<&[f32]>) -> Tensor<3> {
    let device = x.device();
    let x = Rows::from_tensor(x);
    let level = model.level_values(x.b, x.n, levels).map(|values| Rows {
        values,
        b: x.b,
        n: x.n,
        c: 1,
    });
    let (long, graph1) = long_rows(model, &x);
    let input = if model.long_conditioning {
        x.cat(&long)
    } else {
        x
    };
    let input = match level {
        Some(level) => input.cat(&level),
        None => input,
    };
    let short = encoder(&model.short_encoder, &input, &graph1);
    match (&model.short_edge_decoder, &model.short_fc_decoder) {
        (Some(d), _) => edge_decoder(d, &short).into_tensor(&device),
        (None, Some(d)) => d.forward(short.into_tensor(&device)),
        (None, None) => unreachable!("a HybridPf always has a short decoder"),
    }
}

/// E_L's features of `x` [B, N, 3].
pub fn long_features(model: &HybridPf, x: Tensor<3>) -> Tensor<3> {
    let device = x.device();
    long_rows(model, &Rows::from_tensor(x))
        .0
        .into_tensor(&device)
}

/// E_L's features of `x` and its xyz graph (E_S's first graph too).
fn long_rows(model: &HybridPf, x: &Rows) -> (Rows, Vec<i32>) {
    let graph1 = knn_rows(x, model.k);
    (encoder(&model.long_encoder, x, &graph1), graph1)
}

/// [`FeatureEncoder::forward`]: `graph1` is conv1's graph.
fn encoder(encoder: &FeatureEncoder, input: &Rows, graph1: &[i32]) -> Rows {
    let h1 = edge_conv_rows(&encoder.conv1.weights(), input, graph1);
    let h2 = edge_conv_rows(&encoder.conv2.weights(), &h1, &knn_rows(&h1, encoder.k));
    third_layer_rows(encoder, &h1, &h2, None)
}

/// An encoder's third layer on its first two layers' outputs, its graph
/// built on `h2`; at the points `at` alone where given ([`edge_conv_rows_at`]).
pub fn third_layer_rows(
    encoder: &FeatureEncoder,
    h1: &Rows,
    h2: &Rows,
    at: Option<&[usize]>,
) -> Rows {
    let graph3 = knn_rows(h2, encoder.k3);
    edge_conv_rows_at(&encoder.conv3.weights(), &h1.cat(h2), &graph3, at)
}

/// [`LongFront`] on host rows: what a training step whose E_L first two
/// layers are frozen takes from the batch producer's thread.
pub struct LongFrontRows {
    pub graph1: Vec<i32>,
    pub h1: Rows,
    pub graph2: Vec<i32>,
    pub h2: Rows,
    pub graph3: Vec<i32>,
}

/// [`HybridPf::long_front`] with the CPU kernels (`x` [B, N, 3] on host rows).
pub fn long_front_rows(model: &HybridPf, x: &Rows) -> LongFrontRows {
    let mut front = long_first_layers(model, x);
    front.graph3 = knn_rows(&front.h2, model.long_encoder.k3);
    front
}

/// [`long_front_rows`] without the third layer's graph (empty): E_L's first
/// two layers and their graphs, all a learned noise level reads. The third
/// graph, a kNN search among 64-channel features, is a third of the cost.
pub fn long_first_layers(model: &HybridPf, x: &Rows) -> LongFrontRows {
    let encoder = &model.long_encoder;
    let graph1 = knn_rows(x, model.k);
    let h1 = edge_conv_rows(&encoder.conv1.weights(), x, &graph1);
    let graph2 = knn_rows(&h1, encoder.k);
    let h2 = edge_conv_rows(&encoder.conv2.weights(), &h1, &graph2);
    LongFrontRows {
        graph1,
        h1,
        graph2,
        h2,
        graph3: Vec::new(),
    }
}

impl LongFrontRows {
    /// The tensors of [`HybridPf::forward_from_long_front`] on `device`.
    pub fn to_tensors(&self, device: &Device) -> LongFront {
        let (b, n) = (self.h1.b, self.h1.n);
        let graph = |idx: &[i32]| {
            let k = idx.len() / (b * n);
            Tensor::<3, Int>::from_data(TensorData::new(idx.to_vec(), [b, n, k]), device)
        };
        LongFront {
            graph1: graph(&self.graph1),
            h1: self.h1.clone().into_tensor(device),
            graph2: graph(&self.graph2),
            h2: self.h2.clone().into_tensor(device),
            graph3: graph(&self.graph3),
        }
    }
}

/// [`EdgeConvDecoder::forward`].
fn edge_decoder(decoder: &EdgeConvDecoder, features: &Rows) -> Rows {
    let d1 = edge_conv_rows(
        &decoder.dec1.weights(),
        features,
        &knn_rows(features, decoder.k),
    );
    let d2 = edge_conv_rows(&decoder.dec2.weights(), &d1, &knn_rows(&d1, decoder.k));
    linear_rows(&decoder.head, &d2)
}
