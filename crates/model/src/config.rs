//! Architecture configs and presets. A config is saved beside every record,
//! so the trainer and the server always build the same network.

use burn::prelude::*;

/// What the ShortModule's decoder D_S is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShortDecoder {
    /// Dynamic EdgeConv layers whose kNN graph is rebuilt in feature space, then a linear head (HybridPF).
    EdgeConv,
    /// The StraightPCF fully connected decoder instead (the paper's "HybridPFv1" ablation).
    FullyConnected,
}

#[derive(Config, Debug, PartialEq)]
pub struct HybridPfConfig {
    /// Preset name this config came from (`paper`, `lite`, `fast`, or `custom`).
    pub preset: String,
    /// Neighbours per point in every kNN graph.
    #[config(default = 32)]
    pub k: usize,
    /// E_L widths: conv1, conv2, conv3 (conv3 takes conv1 ‖ conv2).
    pub long_widths: [usize; 3],
    /// D_L hidden widths (FC, BatchNorm, ReLU, dropout), then → 3.
    #[config(default = "[256, 64]")]
    pub long_decoder_hidden: [usize; 2],
    /// E_S widths, same topology as E_L.
    pub short_widths: [usize; 3],
    /// D_S kind.
    #[config(default = "ShortDecoder::EdgeConv")]
    pub short_decoder: ShortDecoder,
    /// D_S widths: two dynamic EdgeConv layers (or the FC hidden widths for `FullyConnected`).
    pub short_decoder_widths: [usize; 2],
    /// Feed E_L's final features into E_S (false: the "BaselineScore" ablation, E_S sees xyz only).
    #[config(default = true)]
    pub long_conditioning: bool,
    /// Dropout after the ReLUs of the fully connected decoders (training only).
    #[config(default = 0.1)]
    pub dropout: f64,
    /// E_L's third EdgeConv, made cheaper for serving (distilled from a full
    /// one by `hybridpf-train --teacher`); `None`: the published layer.
    #[config(default = "None")]
    pub long_conv3: Option<CheapConv>,
    /// E_S's third EdgeConv made cheaper the same way; `None`: the full layer on `k`.
    #[config(default = "None")]
    pub short_conv3: Option<CheapConv>,
    /// Neighbours in D_S's two feature-space graphs; `None`: `k`.
    #[config(default = "None")]
    pub short_decoder_k: Option<usize>,
    /// E_S also reads each patch's noise level, one more input channel on
    /// every point; `None`: the network reads the level from the patch
    /// alone (and records written before the option read as `None`).
    #[config(default = "None")]
    pub noise_input: Option<NoiseInput>,
}

/// How E_S reads a patch's noise level σ (unit-sphere units, RMS per
/// coordinate): σ / `unit` on every point.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseInput {
    pub unit: f32,
}

impl NoiseInput {
    /// σ / 1 %: the levels users have (0–3 %) read 0–3, as large as a
    /// patch's coordinates and E_L's features.
    pub const PERCENT: Self = Self { unit: 0.01 };
}

/// A cheaper third EdgeConv: its per-edge c × c Linear factored through
/// `rank` channels (two Linears of c × rank) unless `rank` is `None`, on `k`
/// neighbours.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CheapConv {
    #[serde(default)]
    pub rank: Option<usize>,
    pub k: usize,
}

impl CheapConv {
    pub fn new(rank: Option<usize>, k: usize) -> Self {
        Self { rank, k }
    }
}

impl HybridPfConfig {
    /// The spec's table P: 481,606 parameters with D_L, 398,531 at inference.
    pub fn paper() -> Self {
        Self::new("paper".into(), [32, 64, 256], [32, 64, 256], [64, 64])
    }

    /// The published LongModule (so the StraightPCF weights warm-start it) with
    /// a ShortModule of half the width: about half the paper's serving cost.
    pub fn lite() -> Self {
        Self::new("lite".into(), [32, 64, 256], [16, 32, 128], [32, 32])
    }

    /// Everything at half width and k = 16: the cheapest preset for CPU serving.
    pub fn fast() -> Self {
        let mut c = Self::new("fast".into(), [16, 32, 128], [16, 32, 128], [32, 32]).with_k(16);
        c.long_decoder_hidden = [128, 32];
        c
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "lite" => Some(Self::lite()),
            "fast" => Some(Self::fast()),
            _ => None,
        }
    }

    pub const PRESETS: [&'static str; 3] = ["paper", "lite", "fast"];

    /// The HybridPFv1 ablation of this config.
    pub fn v1(mut self) -> Self {
        self.short_decoder = ShortDecoder::FullyConnected;
        self.short_decoder_widths = self.long_decoder_hidden;
        self
    }

    /// The BaselineScore ablation of this config.
    pub fn baseline_score(mut self) -> Self {
        self.long_conditioning = false;
        self
    }

    /// E_S's input channels: xyz, E_L's features (unless the BaselineScore
    /// ablation), the noise level (where read).
    pub fn short_input_width(&self) -> usize {
        3 + if self.long_conditioning {
            self.long_widths[2]
        } else {
            0
        } + usize::from(self.noise_input.is_some())
    }

    /// Trainable parameters (BatchNorm γ and β counted, running statistics
    /// not), with and without D_L, from the layer table alone.
    pub fn parameter_counts(&self) -> ParameterCounts {
        fn edge_conv(c_in: usize, c_out: usize) -> usize {
            // Edge MLP (2·c_in → c_out → c_out) and the self branch (c_in → c_out).
            3 * c_in * c_out + c_out * c_out + 3 * c_out
        }
        fn encoder(c_in: usize, w: [usize; 3], cheap: Option<CheapConv>) -> usize {
            let conv3 = match cheap.and_then(|c| c.rank) {
                // The c × c Linear becomes c × rank (no bias) and rank × c (bias).
                Some(rank) => edge_conv(w[0] + w[1], w[2]) - w[2] * w[2] + 2 * w[2] * rank,
                None => edge_conv(w[0] + w[1], w[2]),
            };
            edge_conv(c_in, w[0]) + edge_conv(w[0], w[1]) + conv3
        }
        fn fc_decoder(c_in: usize, h: [usize; 2]) -> usize {
            (c_in * h[0] + h[0]) + 2 * h[0] + (h[0] * h[1] + h[1]) + 2 * h[1] + (h[1] * 3 + 3)
        }
        let long_encoder = encoder(3, self.long_widths, self.long_conv3);
        let long_decoder = fc_decoder(self.long_widths[2], self.long_decoder_hidden);
        let short_in = self.short_input_width();
        let short_encoder = encoder(short_in, self.short_widths, self.short_conv3);
        let [d1, d2] = self.short_decoder_widths;
        let short_decoder = match self.short_decoder {
            ShortDecoder::EdgeConv => {
                edge_conv(self.short_widths[2], d1) + edge_conv(d1, d2) + (d2 * 3 + 3)
            }
            ShortDecoder::FullyConnected => {
                fc_decoder(self.short_widths[2], self.short_decoder_widths)
            }
        };
        let inference = long_encoder + short_encoder + short_decoder;
        ParameterCounts {
            total: inference + long_decoder,
            inference,
        }
    }
}

impl HybridPfConfig {
    /// Multiply-accumulates of one score evaluation s(x) on a patch of `n`
    /// points (E_L, E_S, D_S; kNN distance matmuls included), with the first
    /// edge Linear applied per node.
    pub fn inference_macs(&self, n: usize) -> u64 {
        let n = n as u64;
        let edge_conv_on = |k: usize, c_in: usize, c_out: usize| {
            let (k, c_in, c_out) = (k as u64, c_in as u64, c_out as u64);
            // Two per-node projections and the self branch, then the per-edge Linear.
            3 * n * c_in * c_out + n * k * c_out * c_out
        };
        let edge_conv = |c_in: usize, c_out: usize| edge_conv_on(self.k, c_in, c_out);
        let knn = |c: usize| n * n * c as u64;
        let encoder = |c_in: usize, w: [usize; 3], first_graph: bool, cheap: Option<CheapConv>| {
            let conv3 = match cheap {
                Some(CheapConv { rank: Some(r), k }) => {
                    let (c_in, c_out, r) = ((w[0] + w[1]) as u64, w[2] as u64, r as u64);
                    3 * n * c_in * c_out + n * k as u64 * 2 * c_out * r
                }
                Some(CheapConv { rank: None, k }) => edge_conv_on(k, w[0] + w[1], w[2]),
                None => edge_conv(w[0] + w[1], w[2]),
            };
            edge_conv(c_in, w[0])
                + edge_conv(w[0], w[1])
                + conv3
                + if first_graph { knn(3) } else { 0 }
                + knn(w[0])
                + knn(w[1])
        };
        let short_in = self.short_input_width();
        let [d1, d2] = self.short_decoder_widths;
        let short_decoder = match self.short_decoder {
            ShortDecoder::EdgeConv => {
                let k = self.short_decoder_k.unwrap_or(self.k);
                edge_conv_on(k, self.short_widths[2], d1)
                    + edge_conv_on(k, d1, d2)
                    + knn(self.short_widths[2])
                    + knn(d1)
                    + n * d2 as u64 * 3
            }
            ShortDecoder::FullyConnected => {
                n * (self.short_widths[2] * d1 + d1 * d2 + d2 * 3) as u64
            }
        };
        encoder(3, self.long_widths, true, self.long_conv3)
            + encoder(short_in, self.short_widths, false, self.short_conv3)
            + short_decoder
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ParameterCounts {
    /// Everything trained, D_L included.
    pub total: usize,
    /// What inference runs (no D_L).
    pub inference: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_matches_the_spec_table() {
        let c = HybridPfConfig::paper().parameter_counts();
        assert_eq!(
            c,
            ParameterCounts {
                total: 481_606,
                inference: 398_531
            }
        );
        assert_eq!(
            HybridPfConfig::paper().v1().parameter_counts().total,
            494_470
        );
    }

    #[test]
    fn configs_round_trip_through_json() {
        for name in HybridPfConfig::PRESETS {
            let plain = HybridPfConfig::preset(name).unwrap();
            let cheap = plain
                .clone()
                .with_long_conv3(Some(CheapConv::new(Some(64), 16)))
                .with_short_conv3(Some(CheapConv::new(None, 16)))
                .with_short_decoder_k(Some(16));
            for c in [plain.v1().baseline_score(), cheap] {
                let json = serde_json::to_string(&c).unwrap();
                let back: HybridPfConfig = serde_json::from_str(&json).unwrap();
                assert_eq!(back, c);
            }
        }
        // Configs written before the cheaper third layer existed still load.
        let mut json = serde_json::to_value(HybridPfConfig::lite()).unwrap();
        for field in ["long_conv3", "short_conv3", "short_decoder_k"] {
            json.as_object_mut().unwrap().remove(field);
        }
        let old: HybridPfConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old, HybridPfConfig::lite());
        // A cheap layer without a rank keeps the full Linear.
        let conv: CheapConv = serde_json::from_str(r#"{"k": 16}"#).unwrap();
        assert_eq!(conv, CheapConv::new(None, 16));
    }

    #[test]
    fn a_cheap_third_layer_cuts_the_counted_work() {
        let lite = HybridPfConfig::lite();
        let cheap = lite
            .clone()
            .with_long_conv3(Some(CheapConv::new(Some(64), 16)));
        // E_L conv3's per-edge Linear: 32 · 256 · 256 per point, now 16 · 2 · 256 · 64.
        let saved = 1000 * (32 * 256 * 256 - 16 * 2 * 256 * 64);
        assert_eq!(
            lite.inference_macs(1000) - cheap.inference_macs(1000),
            saved
        );
        assert_eq!(
            lite.parameter_counts().inference - cheap.parameter_counts().inference,
            256 * 256 - 2 * 256 * 64
        );
        // E_S's third layer on 16 neighbours and factored to rank 32; D_S's
        // two graphs on 16 (kNN distances cost the same on any k).
        let short = cheap
            .clone()
            .with_short_conv3(Some(CheapConv::new(Some(32), 16)))
            .with_short_decoder_k(Some(16));
        let saved = 1000 * (32 * 128 * 128 - 16 * 2 * 128 * 32) + 1000 * 16 * (32 * 32 + 32 * 32);
        assert_eq!(
            cheap.inference_macs(1000) - short.inference_macs(1000),
            saved
        );
        assert_eq!(
            cheap.parameter_counts().inference - short.parameter_counts().inference,
            128 * 128 - 2 * 128 * 32
        );
        let neighbours_only = cheap.with_short_conv3(Some(CheapConv::new(None, 16)));
        assert_eq!(
            short.parameter_counts().inference + 128 * 128 - 2 * 128 * 32,
            neighbours_only.parameter_counts().inference
        );
    }
}
