//! Seeds, k-nearest patches and O(N) stitching (model-spec §4.2, §4.4).
//!
//! * The cloud is normalised once to its own unit sphere (bounding-box centre,
//!   largest radius). Patch coordinates are `(p − seed) / radius`, computed in
//!   f64 and only then cast to f32, so clouds far from the origin (UTM) keep
//!   their precision: the network sees small numbers, and results come back as
//!   f64 displacements added to the original f64 positions.
//! * Seeds: exact farthest-point sampling from point 0; ⌊coverage·N/K⌋ patches
//!   of the K nearest points (K = patch size, or N if the cloud is smaller).
//! * Every point is owned by the patch in which it is relatively most central,
//!   d_rel = ‖p − seed‖² / ‖farthest − seed‖², first patch on ties (the
//!   reference rule), tracked as a running minimum per point: O(N) memory
//!   instead of the reference's patches × N matrix.
//! * Unlike the reference, no point is dropped: any point no seed patch covers
//!   gets an extra patch around it, so every point has an owner.

use hybridpf_pointcloud::fps::farthest_point_sampling;
use hybridpf_pointcloud::neighbours::KdIndex;
use hybridpf_pointcloud::{UnitSphere, cloud::dist2};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchConfig {
    /// Points per patch (K).
    pub patch_size: usize,
    /// Average number of patches covering a point (the reference's `seed_k`).
    pub coverage: f64,
}

impl PatchConfig {
    /// Points per patch and seed patches for a cloud of `n > 0` points.
    pub fn seeds(&self, n: usize) -> (usize, usize) {
        let k = self.patch_size.clamp(1, n);
        let count = ((self.coverage * n as f64 / k as f64).floor() as usize).clamp(1, n);
        (k, count)
    }
}

/// The default coverage. The reference uses 6; on the tuning shapes (1–3 %
/// noise) 1.5 filtered within 1 % of 6's Chamfer distance at 10K points and
/// of 2's at 50K. Gap-filling patches keep the count above ⌊coverage·N/K⌋
/// (a 50K cloud: 120 patches at 1.5, 124 at 2, 153 at 3; docs/performance.md).
pub const DEFAULT_COVERAGE: f64 = 1.5;

impl Default for PatchConfig {
    fn default() -> Self {
        Self {
            patch_size: 1000,
            coverage: DEFAULT_COVERAGE,
        }
    }
}

impl PatchConfig {
    /// The reference's patching (StraightPCF / IterativePFN: 1000 points, seed_k = 6).
    pub fn reference() -> Self {
        Self {
            patch_size: 1000,
            coverage: 6.0,
        }
    }
}

/// One patch: its seed and its members, nearest first (the seed is member 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Patch {
    pub seed: u32,
    pub members: Vec<u32>,
}

/// Which patch, and which slot in it, a point takes its result from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Owner {
    pub patch: u32,
    pub slot: u32,
}

/// The patches of one cloud and the stitching rule for their results.
#[derive(Clone, Debug)]
pub struct PatchPlan {
    pub sphere: UnitSphere,
    /// Members per patch; every patch has exactly this many.
    pub patch_size: usize,
    pub patches: Vec<Patch>,
    /// Patches added for points that no seed patch covered.
    pub extra_patches: usize,
    owners: Vec<Owner>,
}

impl PatchPlan {
    /// Plans the patches of `points` (which must be non-empty and finite).
    pub fn new(points: &[[f64; 3]], config: &PatchConfig) -> Self {
        Self::with_core(points, config, points.len())
    }

    /// Plans patches that answer for `points[..core]` only: seeds are drawn
    /// from the core (as many as the core's size calls for), patches take
    /// their members from every point, and points past the core may have no
    /// owner (they keep their position). A tile's halo is such a tail.
    pub fn with_core(points: &[[f64; 3]], config: &PatchConfig, core: usize) -> Self {
        assert!(
            core > 0 && core <= points.len(),
            "cannot patch an empty core"
        );
        let n = points.len();
        let (k, _) = config.seeds(n);
        let (_, count) = config.seeds(core);
        let sphere = UnitSphere::of(points).expect("non-empty");
        let index = KdIndex::new(points);
        let seeds = farthest_point_sampling(&points[..core], count, 0);
        let mut patches: Vec<Patch> = seeds
            .par_iter()
            .map(|&s| knn_patch(points, &index, s as u32, k))
            .collect();

        let mut best = vec![f64::INFINITY; n];
        let mut owners = vec![
            Owner {
                patch: u32::MAX,
                slot: 0
            };
            n
        ];
        for (pi, patch) in patches.iter().enumerate() {
            claim(points, pi, patch, &mut best, &mut owners);
        }
        let seed_patches = patches.len();
        for i in 0..core {
            if owners[i].patch == u32::MAX {
                let patch = knn_patch(points, &index, i as u32, k);
                claim(points, patches.len(), &patch, &mut best, &mut owners);
                patches.push(patch);
            }
        }
        let extra_patches = patches.len() - seed_patches;
        Self {
            sphere,
            patch_size: k,
            patches,
            extra_patches,
            owners,
        }
    }

    pub fn len(&self) -> usize {
        self.owners.len()
    }

    pub fn is_empty(&self) -> bool {
        self.owners.is_empty()
    }

    pub fn owner(&self, point: usize) -> Owner {
        self.owners[point]
    }

    /// The network input of one patch: members relative to the seed, in unit-sphere units.
    pub fn patch_input(&self, points: &[[f64; 3]], patch: usize) -> Vec<[f32; 3]> {
        let p = &self.patches[patch];
        let seed = points[p.seed as usize];
        let r = self.sphere.radius;
        p.members
            .iter()
            .map(|&m| {
                let q = points[m as usize];
                [
                    ((q[0] - seed[0]) / r) as f32,
                    ((q[1] - seed[1]) / r) as f32,
                    ((q[2] - seed[2]) / r) as f32,
                ]
            })
            .collect()
    }

    /// Stitches denoised patches back: each point moves by the displacement its
    /// owner patch computed for it (output − input, in unit-sphere units), added
    /// to its original f64 position. `outputs[p]` is the denoised `patch_input(p)`.
    pub fn stitch(
        &self,
        points: &[[f64; 3]],
        inputs: &[Vec<[f32; 3]>],
        outputs: &[Vec<[f32; 3]>],
    ) -> Vec<[f64; 3]> {
        assert_eq!(points.len(), self.len());
        assert_eq!(outputs.len(), self.patches.len());
        let r = self.sphere.radius;
        points
            .iter()
            .zip(&self.owners)
            .map(|(p, o)| {
                if o.patch == u32::MAX {
                    return *p; // past the core, not covered: not answered for
                }
                let (i, out) = (
                    inputs[o.patch as usize][o.slot as usize],
                    outputs[o.patch as usize][o.slot as usize],
                );
                if i == out {
                    return *p; // bit-exact when nothing moved
                }
                [
                    p[0] + (out[0] - i[0]) as f64 * r,
                    p[1] + (out[1] - i[1]) as f64 * r,
                    p[2] + (out[2] - i[2]) as f64 * r,
                ]
            })
            .collect()
    }
}

fn knn_patch(points: &[[f64; 3]], index: &KdIndex, seed: u32, k: usize) -> Patch {
    let mut members: Vec<u32> = index
        .knn(&points[seed as usize], k)
        .into_iter()
        .map(|n| n.index as u32)
        .collect();
    // The seed leads its patch even when duplicates tie with it at distance 0.
    if let Some(pos) = members.iter().position(|&m| m == seed) {
        members[..=pos].rotate_right(1);
    }
    Patch { seed, members }
}

/// Offers every member of `patch` to the running per-point minimum of d_rel.
fn claim(points: &[[f64; 3]], pi: usize, patch: &Patch, best: &mut [f64], owners: &mut [Owner]) {
    let seed = points[patch.seed as usize];
    let far = dist2(
        &points[*patch.members.last().expect("patches are non-empty") as usize],
        &seed,
    );
    for (slot, &m) in patch.members.iter().enumerate() {
        let d = dist2(&points[m as usize], &seed);
        let rel = if far > 0.0 { d / far } else { 0.0 };
        if rel < best[m as usize] {
            best[m as usize] = rel;
            owners[m as usize] = Owner {
                patch: pi as u32,
                slot: slot as u32,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.random(), rng.random(), rng.random::<f64>() * 0.05])
            .collect()
    }

    #[test]
    fn patch_counts_follow_the_reference() {
        let pts = cloud(10_000, 1);
        let plan = PatchPlan::new(&pts, &PatchConfig::reference());
        assert_eq!(plan.patches.len() - plan.extra_patches, 60);
        assert!(
            plan.patches
                .iter()
                .all(|p| p.members.len() == 1000 && p.members[0] == p.seed)
        );
        assert_eq!(plan.patches[0].seed, 0);
    }

    #[test]
    fn every_point_has_an_owner_that_contains_it() {
        // Low coverage leaves gaps that the extra patches must fill.
        let pts = cloud(5000, 2);
        let plan = PatchPlan::new(
            &pts,
            &PatchConfig {
                patch_size: 100,
                coverage: 1.0,
            },
        );
        assert!(plan.extra_patches > 0);
        for i in 0..pts.len() {
            let o = plan.owner(i);
            assert_eq!(
                plan.patches[o.patch as usize].members[o.slot as usize],
                i as u32
            );
        }
    }

    #[test]
    fn owner_is_the_most_central_patch() {
        let pts = cloud(3000, 3);
        let plan = PatchPlan::new(
            &pts,
            &PatchConfig {
                patch_size: 200,
                coverage: 4.0,
            },
        );
        for i in (0..pts.len()).step_by(37) {
            let mut best = (f64::INFINITY, usize::MAX);
            for (pi, p) in plan.patches.iter().enumerate() {
                if p.members.contains(&(i as u32)) {
                    let seed = pts[p.seed as usize];
                    let rel = dist2(&pts[i], &seed)
                        / dist2(&pts[*p.members.last().unwrap() as usize], &seed);
                    if rel < best.0 {
                        best = (rel, pi);
                    }
                }
            }
            assert_eq!(plan.owner(i).patch as usize, best.1);
        }
    }

    #[test]
    fn a_million_points_are_all_covered_and_stitched_in_order() {
        let pts = cloud(1_000_000, 6);
        let plan = PatchPlan::new(&pts, &PatchConfig::reference());
        assert!(plan.patches.len() >= 6000);
        let inputs: Vec<_> = (0..plan.patches.len())
            .map(|p| plan.patch_input(&pts, p))
            .collect();
        assert_eq!(plan.stitch(&pts, &inputs, &inputs), pts);
    }

    #[test]
    fn small_clouds_make_one_patch_of_everything() {
        let pts = cloud(10, 4);
        let plan = PatchPlan::new(&pts, &PatchConfig::reference());
        assert_eq!(plan.patch_size, 10);
        assert_eq!(plan.patches.len(), 6); // ⌊6·10/10⌋ seeds, each holding every point
        let one = PatchPlan::new(&[[1.0, 2.0, 3.0]], &PatchConfig::reference());
        assert_eq!(one.patches.len(), 1);
    }

    #[test]
    fn stitching_applies_the_owner_displacement_in_f64() {
        // UTM-like coordinates: a 1 mm move must survive the round trip through f32.
        let pts: Vec<[f64; 3]> = cloud(4000, 5)
            .iter()
            .map(|p| {
                [
                    500_000.0 + p[0] * 50.0,
                    4_000_000.0 + p[1] * 50.0,
                    100.0 + p[2],
                ]
            })
            .collect();
        let plan = PatchPlan::new(
            &pts,
            &PatchConfig {
                patch_size: 300,
                coverage: 3.0,
            },
        );
        let inputs: Vec<_> = (0..plan.patches.len())
            .map(|p| plan.patch_input(&pts, p))
            .collect();
        let step = (0.001 / plan.sphere.radius) as f32;
        let outputs: Vec<Vec<[f32; 3]>> = inputs
            .iter()
            .map(|ps| ps.iter().map(|q| [q[0] + step, q[1], q[2]]).collect())
            .collect();
        let out = plan.stitch(&pts, &inputs, &outputs);
        for (a, b) in pts.iter().zip(&out) {
            assert!(((b[0] - a[0]) - 0.001).abs() < 1e-6, "{}", b[0] - a[0]);
            assert_eq!((a[1], a[2]), (b[1], b[2]));
        }
        assert_eq!(plan.stitch(&pts, &inputs, &inputs), pts);
    }
}
