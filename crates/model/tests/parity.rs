//! Parity with the published StraightPCF VelocityModule (our LongModule),
//! layer by layer and step by step, within the tolerances stated in
//! ../shared/data/pretrained/straightpcf-vm/README.md §4. `cargo test parity`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use burn::prelude::*;
use hybridpf_model::HybridPfConfig;
use hybridpf_model::import::{
    RawIndices, RawTensor, import_straightpcf_long_module, read_safetensors,
};
use hybridpf_model::inference::integrate_velocity;
use hybridpf_model::knn::knn;
use hybridpf_model::network::HybridPf;

struct Fixtures {
    floats: BTreeMap<String, RawTensor>,
    ints: BTreeMap<String, RawIndices>,
    model: HybridPf,
    device: Device,
}

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/pretrained/straightpcf-vm")
}

fn fixtures() -> Fixtures {
    let device = Device::flex();
    let weights = std::fs::read(dir().join("vm.safetensors")).expect("vm.safetensors");
    let model =
        import_straightpcf_long_module(HybridPfConfig::paper().init(&device), &weights, &device)
            .unwrap();
    let (floats, ints) =
        read_safetensors(&std::fs::read(dir().join("parity.safetensors")).unwrap()).unwrap();
    Fixtures {
        floats,
        ints,
        model,
        device,
    }
}

impl Fixtures {
    fn tensor<const D: usize>(&self, key: &str) -> Tensor<D> {
        let t = &self.floats[key];
        Tensor::from_data(
            TensorData::new(t.values.clone(), t.shape.clone()),
            &self.device,
        )
    }

    fn indices(&self, key: &str) -> Tensor<3, Int> {
        let t = &self.ints[key];
        Tensor::from_data(
            TensorData::new(t.values.clone(), t.shape.clone()),
            &self.device,
        )
    }

    /// `trajectory[t]` as a [3, 1000, 3] tensor.
    fn step(&self, t: usize) -> Tensor<3> {
        let all = &self.floats["inference_trajectory"];
        let per = 3 * 1000 * 3;
        Tensor::from_data(
            TensorData::new(all.values[t * per..(t + 1) * per].to_vec(), [3, 1000, 3]),
            &self.device,
        )
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn rows(t: Tensor<3, Int>) -> Vec<BTreeSet<i64>> {
    let k = t.dims()[2];
    let v = t.into_data().try_to_vec_as::<i64>().unwrap();
    v.chunks_exact(k)
        .map(|r| r.iter().copied().collect())
        .collect()
}

/// Per row, (d₃₃ − d₃₂)/d₃₂ of the reference's own distances in `space` (f64):
/// how close the row's neighbour set is to flipping.
fn boundary_gaps(space: &RawTensor) -> Vec<f64> {
    let (b, n, c) = (space.shape[0], space.shape[1], space.shape[2]);
    let mut gaps = Vec::with_capacity(b * n);
    for p in 0..b {
        let base = &space.values[p * n * c..(p + 1) * n * c];
        for i in 0..n {
            let mut d: Vec<f64> = (0..n)
                .filter(|&j| j != i)
                .map(|j| {
                    (0..c)
                        .map(|a| (base[i * c + a] as f64 - base[j * c + a] as f64).powi(2))
                        .sum()
                })
                .collect();
            d.select_nth_unstable_by(32, f64::total_cmp);
            let d33 = d[32];
            let d32 = d[..32].iter().copied().fold(f64::NEG_INFINITY, f64::max);
            gaps.push((d33 - d32) / d32.max(1e-30));
        }
    }
    gaps
}

#[test]
fn parity_layer_outputs_with_the_reference_graphs() {
    let f = fixtures();
    let x = f.tensor::<3>("patches");
    let enc = &f.model.long_encoder;
    let h1 = enc.conv1.forward(x, &f.indices("knn1_idx"));
    let out = enc.forward_from(
        h1.clone(),
        f.indices("knn2_idx"),
        Some(f.indices("knn3_idx")),
    );
    let d1 = max_abs_diff(&values(h1), &f.floats["conv1_out"].values);
    let d2 = max_abs_diff(&values(out.h2), &f.floats["conv2_out"].values);
    let d3 = max_abs_diff(&values(out.features.clone()), &f.floats["features"].values);
    let v = f.model.long_decoder.forward(out.features);
    let dv = max_abs_diff(&values(v), &f.floats["velocity"].values);
    println!("conv1 {d1:e}, conv2 {d2:e}, features {d3:e}, velocity {dv:e}");
    assert!(d1 < 1e-6, "conv1_out off by {d1}");
    assert!(d2 < 5e-6, "conv2_out off by {d2}");
    assert!(d3 < 2e-5, "features off by {d3}");
    assert!(dv < 1e-6, "velocity off by {dv}");
}

#[test]
fn parity_knn_graphs() {
    let f = fixtures();
    // Layer 1 (xyz): the same neighbour set in every row.
    let ours = rows(knn(f.tensor("patches"), 32));
    let theirs = rows(f.indices("knn1_idx"));
    let differing = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
    assert_eq!(
        differing, 0,
        "layer-1 neighbour sets differ in {differing} rows"
    );
    // Layers 2 and 3 (feature space), from the reference features: equal sets
    // except where the reference row itself sits within 1e-5 of a flip.
    for (space, key) in [("conv1_out", "knn2_idx"), ("conv2_out", "knn3_idx")] {
        let ours = rows(knn(f.tensor(space), 32));
        let theirs = rows(f.indices(key));
        let gaps = boundary_gaps(&f.floats[space]);
        let mut near_ties = 0;
        for (row, (a, b)) in ours.iter().zip(&theirs).enumerate() {
            if a != b {
                assert!(
                    gaps[row] < 1e-5,
                    "{key} row {row} differs with a gap of {}",
                    gaps[row]
                );
                near_ties += 1;
            }
        }
        println!("{key}: {near_ties} rows differ, all at near-ties");
        assert!(near_ties <= 3, "{key}: {near_ties} rows differ");
    }
}

#[test]
fn parity_full_velocity_with_our_own_graphs() {
    let f = fixtures();
    let v = values(f.model.velocity(f.tensor("patches")));
    let d = max_abs_diff(&v, &f.floats["velocity"].values);
    println!("velocity with our graphs: {d:e}");
    assert!(d < 1e-6, "velocity off by {d}");
}

#[test]
fn parity_each_step_and_end_to_end() {
    let f = fixtures();
    // Step by step from the stored trajectory: within 1e-6, but for the odd
    // point whose feature-space neighbour set flips.
    for t in 0..4 {
        let next = values(
            integrate_velocity(&f.model, f.step(t), 1, 0.25)
                .pop()
                .unwrap(),
        );
        let want = values(f.step(t + 1));
        let off: Vec<f32> = next.iter().zip(&want).map(|(a, b)| (a - b).abs()).collect();
        let beyond = off.iter().filter(|&&d| d > 1e-6).count();
        let worst = off.iter().copied().fold(0.0, f32::max);
        println!("step {t}: {beyond} coordinates beyond 1e-6, worst {worst:e}");
        assert!(beyond <= 9, "step {t}: {beyond} coordinates beyond 1e-6");
        assert!(worst < 1e-3, "step {t}: worst {worst}");
    }
    // End to end, four steps from the patches.
    let out = values(
        integrate_velocity(&f.model, f.tensor("patches"), 4, 0.25)
            .pop()
            .unwrap(),
    );
    let want = &f.floats["inference_out"].values;
    let mut per_point: Vec<f32> = out
        .chunks_exact(3)
        .zip(want.chunks_exact(3))
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0, f32::max))
        .collect();
    per_point.sort_by(f32::total_cmp);
    let p99 = per_point[per_point.len() * 99 / 100];
    let worst = *per_point.last().unwrap();
    println!("end to end: p99 {p99:e}, worst {worst:e}");
    assert!(p99 < 5e-5, "p99 {p99}");
    assert!(worst < 2e-3, "worst {worst}");
}
