//! Low-rank factoring of a trained Linear, to start a cheaper layer
//! ([`crate::CheapConv`]) from the full one it replaces.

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

    #[test]
    fn a_full_rank_factoring_keeps_the_network() {
        let device = Device::flex();
        let model = HybridPfConfig::fast().init(&device);
        let x = Tensor::<3>::random(
            [1, 100, 3],
            burn::tensor::Distribution::Normal(0.0, 0.1),
            &device,
        );
        let before = floats(model.score(x.clone()));
        let close = |m: &HybridPf| {
            let after = floats(m.score(x.clone()));
            before
                .iter()
                .zip(&after)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max)
        };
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
}
