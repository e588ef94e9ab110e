//! The per-edge part of an EdgeConv in a training step, forward and
//! backward: the fused kernels of `hybridpf_model::edge_train` against
//! burn's autodiff of the same computation in tensor ops (what training
//! runs today), at the shapes of the live run's trained layers for a batch
//! of 8 patches of 1000 points. Medians of 5 runs, seconds.
//! `cargo bench --workspace --features wgpu --bench edge_train`

use std::time::Instant;

use burn::prelude::*;
use hybridpf_model::edge_train::{
    EdgeMaxWeights, edge_max_backward, edge_max_forward, edge_max_tensor_ops,
};

/// (layer, points, neighbours, channels, rank)
const LAYERS: [(&str, usize, usize, usize, Option<usize>); 3] = [
    ("E_L conv3 (r32, k8)", 8000, 8, 256, Some(32)),
    ("E_S conv3 (r32, k16)", 8000, 16, 128, Some(32)),
    ("E_S conv2 (k32)", 8000, 32, 32, None),
];

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let device = Device::flex().autodiff();
    println!(
        "{:<22} {:>12} {:>14} {:>8}",
        "layer", "fused s", "tensor ops s", "ratio"
    );
    for (name, points, k, c, rank) in LAYERS {
        let r = rank.unwrap_or(c);
        let centre = values(points * c, 1);
        let neighbour = values(points * c, 2);
        let graph: Vec<i32> = values(points * k, 3)
            .iter()
            .enumerate()
            .map(|(e, v)| ((e / k / 1000) * 1000 + ((v + 1.0) * 499.9) as usize) as i32)
            .collect();
        let down = rank.map(|r| values(c * r, 4));
        let out = values(r * c, 5);
        let bias = values(c, 6);
        let upstream = values(points * c, 7);
        let w = EdgeMaxWeights {
            down: down.as_deref(),
            out: &out,
            bias: &bias,
            activation: false,
        };
        let fused: Vec<f64> = (0..5)
            .map(|_| {
                let t = Instant::now();
                let f = edge_max_forward(&centre, &neighbour, &graph, k, &w);
                let g = edge_max_backward(&upstream, &f, &centre, &neighbour, &graph, k, &w);
                std::hint::black_box(g);
                t.elapsed().as_secs_f64()
            })
            .collect();
        let tensor = |v: &[f32], shape: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), shape), &device).require_grad()
        };
        let ops: Vec<f64> = (0..5)
            .map(|_| {
                let a = tensor(&centre, [points, c]);
                let b = tensor(&neighbour, [points, c]);
                let d = down.as_ref().map(|d| tensor(d, [c, r]));
                let o = tensor(&out, [r, c]);
                let bb = tensor(&bias, [1, c]);
                let idx = Tensor::<1, Int>::from_data(
                    TensorData::new(
                        graph.iter().map(|&j| j as i64).collect::<Vec<_>>(),
                        [points * k],
                    ),
                    &device,
                );
                let g =
                    Tensor::<2>::from_data(TensorData::new(upstream.clone(), [points, c]), &device);
                let t = Instant::now();
                let y = edge_max_tensor_ops(a.clone(), b, idx, k, d, o, bb, false);
                let grads = (y * g).sum().backward();
                let grad = a.grad(&grads).expect("a gradient").into_data();
                std::hint::black_box(grad);
                t.elapsed().as_secs_f64()
            })
            .collect();
        let (fused, ops) = (median(fused), median(ops));
        println!("{name:<22} {fused:>12.3} {ops:>14.3} {:>7.1}×", ops / fused);
    }
}
