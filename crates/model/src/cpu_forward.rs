//! The network's inference passes on the CPU, layer to layer on host rows
//! ([`Rows`]) instead of tensors: each conversion between burn-flex tensors
//! and host values copies them, so the score and the velocity convert once
//! in and once out. The same layers and graphs as [`HybridPf::forward`]
//! (tested against the tensor ops to float rounding).

use burn::prelude::*;

use crate::cpu::{Rows, edge_conv_rows, linear_rows};
use crate::decoder::EdgeConvDecoder;
use crate::encoder::FeatureEncoder;
use crate::knn::knn_rows;
use crate::network::HybridPf;

/// The score s(x, E_L(x)) of `x` [B, N, 3].
pub fn score(model: &HybridPf, x: Tensor<3>) -> Tensor<3> {
    let device = x.device();
    let x = Rows::from_tensor(x);
    let (long, graph1) = long_rows(model, &x);
    let input = if model.long_conditioning {
        x.cat(&long)
    } else {
        x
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
    let graph3 = knn_rows(&h2, encoder.k3);
    edge_conv_rows(&encoder.conv3.weights(), &h1.cat(&h2), &graph3)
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
