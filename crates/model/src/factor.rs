//! Changes to a trained network that start a new one where it stands:
//! low-rank factoring of a trained Linear, to start a cheaper layer
//! ([`crate::CheapConv`]) from the full one it replaces; a noise-level
//! input with zero weights.

use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;

use crate::config::CheapConv;
use crate::cpu::{floats, row_major_gemm};
use crate::encoder::FeatureEncoder;
use crate::network::HybridPf;

/// The best rank-`rank` approximation W ≈ A·B of a row-major `rows × cols`
/// matrix (truncated SVD: A spans the top left singular vectors, B = Aᵀ·W),
/// by orthogonal iteration on W·Wᵀ in f64. Returns (A: rows × rank, B: rank × cols).
pub fn low_rank(w: &[f32], rows: usize, cols: usize, rank: usize) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(w.len(), rows * cols);
    assert!(rank > 0 && rank <= rows.min(cols));
    let w: Vec<f64> = w.iter().map(|&v| v as f64).collect();
    // M = W·Wᵀ (rows × rows).
    let mut m = vec![0.0f64; rows * rows];
    for i in 0..rows {
        for j in 0..=i {
            let dot: f64 = (0..cols).map(|c| w[i * cols + c] * w[j * cols + c]).sum();
            m[i * rows + j] = dot;
            m[j * rows + i] = dot;
        }
    }
    // Q: rows × rank, column-major (column q at q·rows), from a fixed start.
    let mut q: Vec<f64> = (0..rows * rank)
        .map(|i| ((i as f64 + 1.0) * 0.618_033_988_749_895).fract() - 0.5)
        .collect();
    orthonormalise(&mut q, rows, rank);
    for _ in 0..ITERATIONS {
        let mut next = vec![0.0f64; rows * rank];
        for col in 0..rank {
            let v = &q[col * rows..(col + 1) * rows];
            for (i, out) in next[col * rows..(col + 1) * rows].iter_mut().enumerate() {
                *out = m[i * rows..(i + 1) * rows]
                    .iter()
                    .zip(v)
                    .map(|(a, b)| a * b)
                    .sum();
            }
        }
        orthonormalise(&mut next, rows, rank);
        q = next;
    }
    let a: Vec<f32> = (0..rows * rank)
        .map(|i| q[(i % rank) * rows + i / rank] as f32)
        .collect();
    let mut b = vec![0.0f32; rank * cols];
    for r in 0..rank {
        let col = &q[r * rows..(r + 1) * rows];
        for c in 0..cols {
            b[r * cols + c] = (0..rows).map(|i| col[i] * w[i * cols + c]).sum::<f64>() as f32;
        }
    }
    (a, b)
}

/// Orthogonal-iteration steps: enough for the approximation error to settle
/// on the published weights' flat spectrum (checked in the tests).
const ITERATIONS: usize = 300;

/// Modified Gram–Schmidt on the columns of a column-major rows × cols matrix.
fn orthonormalise(q: &mut [f64], rows: usize, cols: usize) {
    for c in 0..cols {
        for p in 0..c {
            let dot: f64 = (0..rows).map(|i| q[p * rows + i] * q[c * rows + i]).sum();
            for i in 0..rows {
                q[c * rows + i] -= dot * q[p * rows + i];
            }
        }
        let norm = (0..rows)
            .map(|i| q[c * rows + i].powi(2))
            .sum::<f64>()
            .sqrt();
        for i in 0..rows {
            q[c * rows + i] /= norm.max(f64::MIN_POSITIVE);
        }
    }
}

fn linear(weight: Vec<f32>, shape: [usize; 2], bias: Option<Tensor<1>>, device: &Device) -> Linear {
    Linear {
        weight: Param::from_tensor(Tensor::from_data(TensorData::new(weight, shape), device)),
        bias: bias.map(Param::from_tensor),
    }
}

impl FeatureEncoder {
    /// This encoder with its third EdgeConv made cheap: the per-edge Linear
    /// (already factored or not) replaced by its best rank-`cheap.rank`
    /// factoring, or by the full product when `cheap.rank` is `None`, and its
    /// graph on `cheap.k` neighbours.
    pub fn with_cheap_conv3(mut self, cheap: CheapConv) -> Self {
        let conv3 = &mut self.conv3;
        let out = floats(conv3.edge_out.weight.val());
        let device = conv3.edge_out.weight.val().device();
        let [inner, c_out] = conv3.edge_out.weight.dims();
        // The layer's per-edge Linear as one c_out × c_out matrix.
        let (w, c_in) = match &conv3.edge_down {
            Some(down) => {
                let [c_in, _] = down.weight.dims();
                let mut w = vec![0.0f32; c_in * c_out];
                row_major_gemm(c_in, inner, c_out, &floats(down.weight.val()), &out, &mut w);
                (w, c_in)
            }
            None => (out, inner),
        };
        let bias = conv3.edge_out.bias.as_ref().map(|b| b.val());
        match cheap.rank {
            Some(rank) => {
                let (a, b) = low_rank(&w, c_in, c_out, rank);
                conv3.edge_down = Some(linear(a, [c_in, rank], None, &device));
                conv3.edge_out = linear(b, [rank, c_out], bias, &device);
            }
            None => {
                conv3.edge_down = None;
                conv3.edge_out = linear(w, [c_in, c_out], bias, &device);
            }
        }
        self.k3 = cheap.k;
        self
    }
}

impl HybridPf {
    /// This model with cheaper layers where asked: E_L's and E_S's third
    /// EdgeConvs ([`FeatureEncoder::with_cheap_conv3`]) and D_S's graphs.
    /// Everything else is kept; the result is where a distillation starts
    /// (`hybridpf-train --teacher`).
    pub fn with_cheap_layers(
        mut self,
        long: Option<CheapConv>,
        short: Option<CheapConv>,
        short_decoder_k: Option<usize>,
    ) -> Self {
        if let Some(cheap) = long {
            self.long_encoder = self.long_encoder.with_cheap_conv3(cheap);
        }
        if let Some(cheap) = short {
            self.short_encoder = self.short_encoder.with_cheap_conv3(cheap);
        }
        if let (Some(k), Some(decoder)) = (short_decoder_k, self.short_edge_decoder.as_mut()) {
            decoder.k = k;
        }
        self
    }
}

impl HybridPf {
    /// This model reading each patch's noise level as one more E_S input
    /// channel ([`crate::HybridPfConfig::noise_input`]), the channel's
    /// weights zero: the same scores at every level, so that a run forked
    /// with `hybridpf-train train --fork RUN --noise-input` starts where
    /// RUN stopped, until training gives the level weight.
    pub fn with_noise_input(mut self, input: crate::config::NoiseInput) -> Self {
        if self.noise_input {
            return self;
        }
        let conv = &mut self.short_encoder.conv1;
        let device = conv.edge_in.weight.val().device();
        let c_in = conv.c_in;
        let [_, c_out] = conv.edge_in.weight.dims();
        let zero = vec![0.0f32; c_out];
        // The first edge Linear reads [h_i ‖ h_j − h_i]: a zero row at the
        // end of each half (the level is the same at every point of a
        // patch, so its difference half stays zero on any graph).
        let edge = floats(conv.edge_in.weight.val());
        let (centre, neighbour) = edge.split_at(c_in * c_out);
        let widened = [centre, &zero, neighbour, &zero].concat();
        let bias = conv.edge_in.bias.as_ref().map(|b| b.val());
        conv.edge_in = linear(widened, [2 * (c_in + 1), c_out], bias, &device);
        let node = [floats(conv.node.weight.val()).as_slice(), &zero].concat();
        let bias = conv.node.bias.as_ref().map(|b| b.val());
        conv.node = linear(node, [c_in + 1, c_out], bias, &device);
        conv.c_in = c_in + 1;
        self.noise_input = true;
        self.noise_unit = input.unit;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HybridPfConfig;

    /// A rows × cols matrix with the given singular values in a scrambled basis.
    fn with_spectrum(rows: usize, cols: usize, singular: &[f64]) -> Vec<f32> {
        let basis = |n: usize, salt: f64| {
            let mut q: Vec<f64> = (0..n * n)
                .map(|i| ((i as f64 * 0.754_877_666 + salt) * 12.9898).sin())
                .collect();
            orthonormalise(&mut q, n, n);
            q
        };
        let (u, v) = (basis(rows, 0.3), basis(cols, 0.7));
        let mut w = vec![0.0f32; rows * cols];
        for (i, w_row) in w.chunks_mut(cols).enumerate() {
            for (j, out) in w_row.iter_mut().enumerate() {
                *out = singular
                    .iter()
                    .enumerate()
                    .map(|(s, sv)| u[s * rows + i] * sv * v[s * cols + j])
                    .sum::<f64>() as f32;
            }
        }
        w
    }

    #[test]
    fn the_factoring_is_the_truncated_svd() {
        let (rows, cols, rank) = (48, 40, 12);
        // A slowly falling spectrum (the hard case for orthogonal iteration).
        let singular: Vec<f64> = (0..40).map(|i| 1.0 / (1.0 + 0.05 * i as f64)).collect();
        let w = with_spectrum(rows, cols, &singular);
        let (a, b) = low_rank(&w, rows, cols, rank);
        let mut error = 0.0f64;
        for i in 0..rows {
            for j in 0..cols {
                let approx: f64 = (0..rank)
                    .map(|r| a[i * rank + r] as f64 * b[r * cols + j] as f64)
                    .sum();
                error += (w[i * cols + j] as f64 - approx).powi(2);
            }
        }
        // Eckart–Young: the best possible error is the discarded singular values.
        let best: f64 = singular[rank..].iter().map(|s| s * s).sum();
        assert!(
            error.sqrt() <= best.sqrt() * 1.01,
            "{} vs {}",
            error.sqrt(),
            best.sqrt()
        );
    }

    /// The largest difference between two score vectors.
    fn worst(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max)
    }

    fn patches(b: usize) -> Tensor<3> {
        Tensor::<3>::random(
            [b, 100, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &Device::flex(),
        )
    }

    #[test]
    fn a_full_rank_factoring_keeps_the_network() {
        let device = Device::flex();
        let model = HybridPfConfig::fast().init(&device);
        let x = patches(1);
        let before = floats(model.score(x.clone()));
        let close = |m: &HybridPf| worst(&before, &floats(m.score(x.clone())));
        // Factored at full rank (the fast preset is 128 wide on k = 16)...
        let full_rank = Some(CheapConv::new(Some(128), 16));
        let cheap = model.with_cheap_layers(full_rank, full_rank, Some(16));
        assert!(cheap.short_encoder.conv3.edge_down.is_some());
        assert!(close(&cheap) < 1e-4, "{}", close(&cheap));
        // ... and multiplied back out into one Linear.
        let unfactored = Some(CheapConv::new(None, 16));
        let full = cheap.with_cheap_layers(unfactored, unfactored, None);
        assert!(full.long_encoder.conv3.edge_down.is_none());
        assert!(close(&full) < 1e-4, "{}", close(&full));
    }

    /// The widened network is the one its config builds, gives the same
    /// scores at any level on the fused CPU kernels and on tensor ops, and
    /// reads the level once the channel has weight.
    #[test]
    fn a_noise_input_starts_with_the_same_scores() {
        let device = Device::flex();
        let model = HybridPfConfig::fast().init(&device);
        let x = patches(2);
        let before = floats(model.score(x.clone()));
        let widened = model.with_noise_input(crate::config::NoiseInput::PERCENT);
        let built = HybridPfConfig::fast()
            .with_noise_input(Some(crate::config::NoiseInput::PERCENT))
            .init(&device);
        assert_eq!(widened.num_params(), built.num_params());
        assert_eq!(
            widened.short_encoder.conv1.edge_in.weight.dims(),
            built.short_encoder.conv1.edge_in.weight.dims()
        );
        for levels in [[0.0, 0.0], [0.005, 0.03]] {
            let fused = floats(widened.score_at(x.clone(), Some(&levels)));
            let tensors =
                crate::cpu::without_fused(|| floats(widened.score_at(x.clone(), Some(&levels))));
            assert!(worst(&before, &fused) < 1e-5, "{}", worst(&before, &fused));
            assert!(
                worst(&before, &tensors) < 1e-4,
                "{}",
                worst(&before, &tensors)
            );
        }
        let mut trained = widened;
        let conv = &mut trained.short_encoder.conv1;
        let [rows, cols] = conv.node.weight.dims();
        let mut node = floats(conv.node.weight.val());
        node[(rows - 1) * cols..].fill(0.5);
        conv.node = linear(
            node,
            [rows, cols],
            conv.node.bias.as_ref().map(|b| b.val()),
            &device,
        );
        let quiet = floats(trained.score_at(x.clone(), Some(&[0.0, 0.0])));
        let noisy = floats(trained.score_at(x.clone(), Some(&[0.03, 0.03])));
        assert!(worst(&quiet, &noisy) > 1e-4, "the level changes the score");
        let tensors =
            crate::cpu::without_fused(|| floats(trained.score_at(x.clone(), Some(&[0.03, 0.03]))));
        assert!(
            worst(&noisy, &tensors) < 1e-4,
            "{}",
            worst(&noisy, &tensors)
        );
    }
}
