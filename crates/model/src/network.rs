//! HybridPF (model-spec §2): LongModule (E_L + D_L) and ShortModule (E_S + D_S).
//!
//! ```text
//! h_L = E_L(x);  v = D_L(h_L) (training only);  s = D_S(E_S([x ‖ h_L]))
//! ```
//!
//! E_S's first graph is E_L's first graph (both on xyz), so it is built once.

use burn::prelude::*;

use crate::config::{HybridPfConfig, ShortDecoder};
use crate::decoder::{EdgeConvDecoder, EdgeConvDecoderConfig, FcDecoder, FcDecoderConfig};
use crate::encoder::{EncoderOutput, FeatureEncoder, FeatureEncoderConfig};
use crate::knn::knn;

#[derive(Module, Debug)]
pub struct HybridPf {
    pub long_encoder: FeatureEncoder,
    pub long_decoder: FcDecoder,
    pub short_encoder: FeatureEncoder,
    /// D_S for HybridPF; `None` in the v1 ablation.
    pub short_edge_decoder: Option<EdgeConvDecoder>,
    /// D_S for the v1 ablation.
    pub short_fc_decoder: Option<FcDecoder>,
    pub long_conditioning: bool,
    /// E_S reads each patch's noise level ([`HybridPfConfig::noise_input`]).
    pub noise_input: bool,
    /// The level's unit on that input ([`crate::config::NoiseInput::unit`]).
    pub noise_unit: f32,
    pub k: usize,
}

impl HybridPfConfig {
    pub fn init(&self, device: &Device) -> HybridPf {
        let short_in = self.short_input_width();
        let (edge, fc) = match self.short_decoder {
            ShortDecoder::EdgeConv => (
                Some(
                    EdgeConvDecoderConfig::new(
                        self.short_widths[2],
                        self.short_decoder_widths,
                        self.short_decoder_k.unwrap_or(self.k),
                    )
                    .init(device),
                ),
                None,
            ),
            ShortDecoder::FullyConnected => (
                None,
                Some(
                    FcDecoderConfig::new(self.short_widths[2], self.short_decoder_widths)
                        .with_dropout(self.dropout)
                        .init(device),
                ),
            ),
        };
        HybridPf {
            long_encoder: FeatureEncoderConfig::new(3, self.long_widths, self.k)
                .with_conv3(self.long_conv3)
                .init(device),
            long_decoder: FcDecoderConfig::new(self.long_widths[2], self.long_decoder_hidden)
                .with_dropout(self.dropout)
                .init(device),
            short_encoder: FeatureEncoderConfig::new(short_in, self.short_widths, self.k)
                .with_conv3(self.short_conv3)
                .init(device),
            short_edge_decoder: edge,
            short_fc_decoder: fc,
            long_conditioning: self.long_conditioning,
            noise_input: self.noise_input.is_some(),
            noise_unit: self.noise_input.map_or(1.0, |n| n.unit),
            k: self.k,
        }
    }
}

/// One forward pass: the LongModule's features and the ShortModule's score.
pub struct HybridPfOutput {
    pub long: EncoderOutput,
    pub score: Tensor<3>,
}

/// E_L's first two layers' outputs on `x` and the graphs around them: what
/// a training run that freezes those layers computes ahead of the step,
/// without autodiff ([`crate::cpu_forward::long_front_rows`]).
pub struct LongFront {
    /// On xyz: E_L's first graph and E_S's.
    pub graph1: Tensor<3, Int>,
    pub h1: Tensor<3>,
    pub graph2: Tensor<3, Int>,
    pub h2: Tensor<3>,
    /// E_L's third layer's graph (on `h2`, its own k).
    pub graph3: Tensor<3, Int>,
}

impl HybridPf {
    /// E_L on `x` [B, N, 3], with its xyz graph.
    pub fn long_features(&self, x: Tensor<3>) -> (EncoderOutput, Tensor<3, Int>) {
        let graph1 = knn(x.clone(), self.k);
        (self.long_encoder.forward(x, &graph1), graph1)
    }

    /// The LongModule's velocity v = D_L(E_L(x)) (StraightPCF's VelocityModule).
    pub fn velocity(&self, x: Tensor<3>) -> Tensor<3> {
        if crate::cpu::fused_available(&x) {
            return self
                .long_decoder
                .forward(crate::cpu_forward::long_features(self, x));
        }
        self.long_decoder.forward(self.long_features(x).0.features)
    }

    /// E_L's first two layers on `x` [B, N, 3] and their graphs.
    pub fn long_front(&self, x: Tensor<3>) -> LongFront {
        let encoder = &self.long_encoder;
        let graph1 = knn(x.clone(), self.k);
        let h1 = encoder.conv1.forward(x, &graph1);
        let graph2 = knn(h1.clone(), encoder.k);
        let h2 = encoder.conv2.forward(h1.clone(), &graph2);
        let graph3 = knn(h2.clone(), encoder.k3);
        LongFront {
            graph1,
            h1,
            graph2,
            h2,
            graph3,
        }
    }

    /// The score s(x, E_L(x)) and E_L's intermediates; `levels`: each
    /// patch's noise level, for a network that reads it
    /// ([`Self::noise_input`]; panics without them), unused otherwise.
    pub fn forward(&self, x: Tensor<3>, levels: Option<&[f32]>) -> HybridPfOutput {
        let front = self.long_front(x.clone());
        self.forward_from_long_front(x, front, levels)
    }

    /// [`Self::forward`] from E_L's first two layers' outputs on `x`
    /// (computed by [`Self::long_front`], here or ahead).
    pub fn forward_from_long_front(
        &self,
        x: Tensor<3>,
        front: LongFront,
        levels: Option<&[f32]>,
    ) -> HybridPfOutput {
        let LongFront {
            graph1,
            h1,
            graph2,
            h2,
            graph3,
        } = front;
        let level = self.level_channel(&x, levels);
        let long = self.long_encoder.forward_third(h1, h2, graph2, graph3);
        let mut input = vec![x];
        if self.long_conditioning {
            input.push(long.features.clone());
        }
        input.extend(level);
        let input = if input.len() == 1 {
            input.pop().expect("one part")
        } else {
            Tensor::cat(input, 2)
        };
        let short = self.short_encoder.forward(input, &graph1);
        let score = match (&self.short_edge_decoder, &self.short_fc_decoder) {
            (Some(d), _) => d.forward(short.features),
            (None, Some(d)) => d.forward(short.features),
            (None, None) => unreachable!("a HybridPf always has a short decoder"),
        };
        HybridPfOutput { long, score }
    }

    /// The score alone, of a network that does not read the noise level.
    pub fn score(&self, x: Tensor<3>) -> Tensor<3> {
        self.score_at(x, None)
    }

    /// The score at each patch's noise level `levels` (unit-sphere units,
    /// RMS per coordinate), which a network that reads the level requires
    /// and any other ignores.
    pub fn score_at(&self, x: Tensor<3>, levels: Option<&[f32]>) -> Tensor<3> {
        if crate::cpu::fused_available(&x) {
            return crate::cpu_forward::score(self, x, levels);
        }
        self.forward(x, levels).score
    }

    /// The noise-level channel of E_S's input for patches `x` [B, N, 3]:
    /// [B, N, 1], each patch's level on every point; `None` for a network
    /// that does not read it.
    fn level_channel(&self, x: &Tensor<3>, levels: Option<&[f32]>) -> Option<Tensor<3>> {
        let [b, n, _] = x.dims();
        let values = self.level_values(b, n, levels)?;
        Some(Tensor::from_data(
            TensorData::new(values, [b, n, 1]),
            &x.device(),
        ))
    }

    /// The channel's values, patch after patch, `n` per patch.
    pub(crate) fn level_values(
        &self,
        b: usize,
        n: usize,
        levels: Option<&[f32]>,
    ) -> Option<Vec<f32>> {
        if !self.noise_input {
            return None;
        }
        let levels = levels.expect("this network reads each patch's noise level: pass the levels");
        assert_eq!(levels.len(), b, "one noise level per patch");
        Some(
            levels
                .iter()
                .flat_map(|&l| std::iter::repeat_n(l / self.noise_unit, n))
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CheapConv;

    /// A preset, its ablations, and versions with cheaper layers.
    fn variants(name: &str) -> [HybridPfConfig; 5] {
        let preset = HybridPfConfig::preset(name).unwrap();
        [
            preset.clone(),
            preset.clone().v1(),
            preset.clone().baseline_score(),
            preset
                .clone()
                .with_long_conv3(Some(CheapConv::new(Some(8), 8))),
            preset
                .with_long_conv3(Some(CheapConv::new(None, 8)))
                .with_short_conv3(Some(CheapConv::new(Some(8), 8)))
                .with_short_decoder_k(Some(8)),
        ]
    }

    #[test]
    fn built_networks_have_the_counted_parameters() {
        let device = Device::flex();
        for name in HybridPfConfig::PRESETS {
            for config in variants(name) {
                let model = config.init(&device);
                // burn also counts BatchNorm running mean and variance: 2 per channel.
                let bn_channels: usize = config.long_decoder_hidden.iter().sum::<usize>()
                    + if config.short_decoder == ShortDecoder::FullyConnected {
                        config.short_decoder_widths.iter().sum::<usize>()
                    } else {
                        0
                    };
                assert_eq!(
                    model.num_params(),
                    config.parameter_counts().total + 2 * bn_channels,
                    "{config:?}"
                );
            }
        }
    }

    #[test]
    fn every_preset_and_ablation_runs_forward() {
        let device = Device::flex();
        let x = Tensor::<3>::random(
            [2, 40, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &device,
        );
        for name in HybridPfConfig::PRESETS {
            for config in variants(name) {
                let model = config.init(&device);
                let out = model.forward(x.clone(), None);
                assert_eq!(out.score.dims(), [2, 40, 3]);
                assert_eq!(out.long.features.dims(), [2, 40, config.long_widths[2]]);
                assert_eq!(model.velocity(x.clone()).dims(), [2, 40, 3]);
                let v: Vec<f32> = out.score.into_data().try_to_vec::<f32>().unwrap();
                assert!(v.iter().all(|s| s.is_finite()));
            }
        }
    }

    /// What a training step takes: E_L's first two layers computed ahead by
    /// the CPU kernels, the rest with autodiff.
    #[test]
    fn a_long_front_computed_ahead_gives_the_same_pass() {
        let plain = Device::flex();
        let autodiff = plain.clone().autodiff();
        let model = HybridPfConfig::lite().init(&plain).with_cheap_layers(
            Some(CheapConv::new(Some(8), 8)),
            None,
            None,
        );
        let x = Tensor::<3>::random(
            [2, 96, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &plain,
        );
        let front =
            crate::cpu_forward::long_front_rows(&model, &crate::cpu::Rows::from_tensor(x.clone()));
        let want = crate::cpu::without_fused(|| model.forward(x.clone(), None));
        let got = model.to_device(&autodiff).forward_from_long_front(
            Tensor::from_inner(x),
            front.to_tensors(&autodiff),
            None,
        );
        for (got, want) in [
            (got.score.inner(), want.score),
            (got.long.features.inner(), want.long.features),
        ] {
            let got: Vec<f32> = got.into_data().try_to_vec::<f32>().unwrap();
            let want: Vec<f32> = want.into_data().try_to_vec::<f32>().unwrap();
            assert_eq!(got.len(), want.len());
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{worst}");
        }
    }

    #[test]
    fn patches_in_a_batch_do_not_see_each_other() {
        let device = Device::flex();
        let model = HybridPfConfig::fast().init(&device);
        let a = Tensor::<3>::random(
            [1, 40, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &device,
        );
        let b = Tensor::<3>::random(
            [1, 40, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &device,
        );
        let alone: Vec<f32> = model
            .score(a.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let batched = model.score(Tensor::cat(vec![a, b], 0));
        let first: Vec<f32> = batched
            .narrow(0, 0, 1)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let worst = alone
            .iter()
            .zip(&first)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{worst}");
    }
}
