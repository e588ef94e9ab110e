//! Test-time rotation ensemble: every patch is denoised in several
//! orientations and each point's results are averaged.
//!
//! The network is not rotation-equivariant (its EdgeConv MLPs read raw
//! coordinates; rotations were only a training augmentation), so each
//! orientation makes a somewhat different error; their mean has less of it.
//! The orientations are axis permutations and sign changes with determinant
//! +1: exact in floating point, and well spread.

use hybridpf_model::PatchStep;

use crate::pipeline::{DenoiseError, PatchDenoiser, PatchLevels};

/// A proper rotation that maps axis `i` to `sign[i] · axis[perm[i]]`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct AxisRotation {
    perm: [usize; 3],
    sign: [f32; 3],
}

/// Orientations in the order they are added: identity first, then the two
/// cyclic permutations (rotations by ±120° about (1, 1, 1)), then half turns.
const ORIENTATIONS: [AxisRotation; 6] = [
    AxisRotation {
        perm: [0, 1, 2],
        sign: [1.0, 1.0, 1.0],
    },
    AxisRotation {
        perm: [1, 2, 0],
        sign: [1.0, 1.0, 1.0],
    },
    AxisRotation {
        perm: [2, 0, 1],
        sign: [1.0, 1.0, 1.0],
    },
    AxisRotation {
        perm: [0, 1, 2],
        sign: [-1.0, -1.0, 1.0],
    },
    AxisRotation {
        perm: [1, 2, 0],
        sign: [1.0, -1.0, -1.0],
    },
    AxisRotation {
        perm: [2, 0, 1],
        sign: [-1.0, 1.0, -1.0],
    },
];

/// The most orientations an ensemble can have.
pub const MAX_ORIENTATIONS: usize = ORIENTATIONS.len();

impl AxisRotation {
    fn apply(&self, q: [f32; 3]) -> [f32; 3] {
        [0, 1, 2].map(|i| self.sign[i] * q[self.perm[i]])
    }

    fn invert(&self, q: [f32; 3]) -> [f32; 3] {
        let mut out = [0.0; 3];
        for i in 0..3 {
            out[self.perm[i]] = self.sign[i] * q[i];
        }
        out
    }
}

/// Runs `inner` on every patch in `orientations` orientations (1: `inner`
/// alone) in one batch and returns each point's mean position.
pub struct RotationEnsemble<D> {
    inner: D,
    orientations: usize,
}

impl<D: PatchDenoiser> RotationEnsemble<D> {
    /// `orientations` is clamped to 1..=[`MAX_ORIENTATIONS`].
    pub fn new(inner: D, orientations: usize) -> Self {
        Self {
            inner,
            orientations: orientations.clamp(1, MAX_ORIENTATIONS),
        }
    }

    pub fn orientations(&self) -> usize {
        self.orientations
    }
}

impl<D: PatchDenoiser> PatchDenoiser for RotationEnsemble<D> {
    /// The inner denoiser's: a patch's level does not depend on its orientation.
    fn levels(&self) -> Option<std::sync::Arc<dyn PatchLevels>> {
        self.inner.levels()
    }

    fn denoise(
        &mut self,
        patches: &[Vec<[f32; 3]>],
        iterations: usize,
        steps: &[PatchStep],
    ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
        if self.orientations == 1 || patches.is_empty() {
            return self.inner.denoise(patches, iterations, steps);
        }
        let used = &ORIENTATIONS[..self.orientations];
        let rotated: Vec<Vec<[f32; 3]>> = used
            .iter()
            .flat_map(|r| {
                patches
                    .iter()
                    .map(|p| p.iter().map(|&q| r.apply(q)).collect())
            })
            .collect();
        let all_steps: Vec<PatchStep> = used.iter().flat_map(|_| steps.iter().copied()).collect();
        let out = self.inner.denoise(&rotated, iterations, &all_steps)?;
        if out.len() != rotated.len() {
            return Err(DenoiseError::WrongBatch {
                expected: rotated.len(),
                got: out.len(),
            });
        }
        let weight = 1.0 / used.len() as f32;
        let mut mean: Vec<Vec<[f32; 3]>> =
            patches.iter().map(|p| vec![[0.0; 3]; p.len()]).collect();
        for (o, r) in used.iter().enumerate() {
            for (b, sum) in mean.iter_mut().enumerate() {
                let moved = &out[o * patches.len() + b];
                if moved.len() != sum.len() {
                    return Err(DenoiseError::Backend(format!(
                        "a patch of {} points came back with {}",
                        sum.len(),
                        moved.len()
                    )));
                }
                for (s, &q) in sum.iter_mut().zip(moved) {
                    let back = r.invert(q);
                    for c in 0..3 {
                        s[c] += weight * back[c];
                    }
                }
            }
        }
        Ok(mean)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orientations_are_distinct_proper_rotations() {
        for (i, r) in ORIENTATIONS.iter().enumerate() {
            let m: Vec<[f32; 3]> = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                .iter()
                .map(|&e| r.apply(e))
                .collect();
            let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
            assert_eq!(det, 1.0, "orientation {i}");
            let q = [0.3, -1.7, 2.9];
            assert_eq!(r.invert(r.apply(q)), q);
            for other in &ORIENTATIONS[..i] {
                assert_ne!(other.apply(q), r.apply(q));
            }
        }
    }

    /// Moves every point by a fixed vector in the frame it is given: the
    /// ensemble's mean of the moves, rotated back, must be exact.
    struct Push;

    impl PatchDenoiser for Push {
        fn levels(&self) -> Option<std::sync::Arc<dyn PatchLevels>> {
            None
        }

        fn denoise(
            &mut self,
            patches: &[Vec<[f32; 3]>],
            _iterations: usize,
            _steps: &[PatchStep],
        ) -> Result<Vec<Vec<[f32; 3]>>, DenoiseError> {
            Ok(patches
                .iter()
                .map(|p| p.iter().map(|q| [q[0] + 0.5, q[1], q[2]]).collect())
                .collect())
        }
    }

    fn step() -> PatchStep {
        PatchStep {
            alpha: 1.0,
            max_displacement: f32::INFINITY,
            scale: 1.0,
            velocity_steps: 0,
            gain: 1.0,
            level: None,
            level_after_step: 0.5,
        }
    }

    #[test]
    fn the_mean_is_taken_in_the_input_frame_in_point_order() {
        let patches: Vec<Vec<[f32; 3]>> = (0..3)
            .map(|p| (0..5).map(|i| [i as f32, p as f32, -(i as f32)]).collect())
            .collect();
        let steps = vec![step(); 3];
        for k in 1..=MAX_ORIENTATIONS {
            let out = RotationEnsemble::new(Push, k)
                .denoise(&patches, 2, &steps)
                .unwrap();
            // The push, seen from each orientation and rotated back.
            let mean_push = ORIENTATIONS[..k]
                .iter()
                .map(|r| r.invert([0.5, 0.0, 0.0]))
                .fold([0.0f32; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]])
                .map(|v| v / k as f32);
            for (p, o) in patches.iter().zip(&out) {
                assert_eq!(o.len(), p.len());
                for (a, b) in p.iter().zip(o) {
                    for c in 0..3 {
                        assert!(
                            (b[c] - a[c] - mean_push[c]).abs() < 1e-6,
                            "{k}: {a:?} {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn an_identity_denoiser_stays_the_identity() {
        let patches: Vec<Vec<[f32; 3]>> =
            vec![(0..7).map(|i| [i as f32 * 0.1, 0.2, 0.3]).collect()];
        let out = RotationEnsemble::new(crate::Identity, 4)
            .denoise(&patches, 2, &[step()])
            .unwrap();
        assert_eq!(out, patches);
    }
}
