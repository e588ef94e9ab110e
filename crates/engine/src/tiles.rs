//! Spatial tiles for clouds larger than one: the cloud is split at medians
//! (along each box's longest axis) into cores of at most `max_points`; each
//! tile is filtered with its core plus a halo of every point within a margin
//! of the core's box, and only the core's results are kept, so no patch of a
//! core point is cut at a tile edge.
//!
//! Why tiles and not one plan over everything: the network sees patches in
//! units of the cloud's bounding radius, and its training clouds had
//! 10K–50K points; a patch of a 10M-point scene in the scene's units is
//! hundreds of times smaller than anything it was trained on. A tile of
//! about 50K points looks to it like a training cloud. Planning is also
//! linear in the number of tiles, where farthest-point sampling over a whole
//! scene grows with N × seeds.

use hybridpf_pointcloud::KdIndex;
use hybridpf_pointcloud::cloud::bounds;

use crate::patching::PatchConfig;
use crate::pipeline::{
    DenoiseError, PatchDenoiser, PlannedSteps, StepRule, filter_core, filter_positions,
};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TileConfig {
    /// Most core points per tile; a cloud of at most this many is one tile
    /// and takes exactly the untiled path. 0 turns tiling off.
    pub max_points: usize,
    /// The halo's width in multiples of the patch radius (the distance from a
    /// core point to its K-th nearest neighbour, the largest of a sample).
    pub halo: f64,
}

impl Default for TileConfig {
    fn default() -> Self {
        Self {
            max_points: 50_000,
            halo: 1.5,
        }
    }
}

/// One tile: the points it answers for and the points it only reads.
#[derive(Clone, Debug, PartialEq)]
pub struct Tile {
    pub core: Vec<u32>,
    pub halo: Vec<u32>,
}

impl Tile {
    /// The tile's points, core first then halo: what a tile is filtered as
    /// (with `core.len()` as the core).
    pub fn members(&self, points: &[[f64; 3]]) -> Vec<[f64; 3]> {
        self.core
            .iter()
            .chain(&self.halo)
            .map(|&i| points[i as usize])
            .collect()
    }

    /// Writes a filtered tile's core results (the first `core.len()` of
    /// `filtered`, as [`Tile::members`] ordered them) into `out`.
    pub fn scatter(&self, filtered: &[[f64; 3]], out: &mut [[f64; 3]]) {
        for (&i, p) in self.core.iter().zip(filtered) {
            out[i as usize] = *p;
        }
    }
}

/// Splits `points` into tiles (a single tile when they fit in one).
pub fn plan_tiles(points: &[[f64; 3]], tiles: &TileConfig, patch: &PatchConfig) -> Vec<Tile> {
    let all: Vec<u32> = (0..points.len() as u32).collect();
    if tiles.max_points == 0 || points.len() <= tiles.max_points {
        return vec![Tile {
            core: all,
            halo: Vec::new(),
        }];
    }
    let mut leaves = Vec::new();
    split(points, all, tiles.max_points, &mut leaves);
    let boxes: Vec<([f64; 3], [f64; 3])> = leaves
        .iter()
        .map(|l| {
            let pts: Vec<[f64; 3]> = l.iter().map(|&i| points[i as usize]).collect();
            bounds(&pts).expect("leaves are not empty")
        })
        .collect();
    leaves
        .iter()
        .enumerate()
        .map(|(t, core)| {
            let margin = patch_radius(points, core, patch.patch_size) * tiles.halo;
            let (lo, hi) = boxes[t];
            let (lo, hi) = (lo.map(|v| v - margin), hi.map(|v| v + margin));
            let inside = |p: &[f64; 3]| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
            let mut halo = Vec::new();
            for (u, other) in leaves.iter().enumerate() {
                let (olo, ohi) = boxes[u];
                let overlaps = (0..3).all(|a| olo[a] <= hi[a] && ohi[a] >= lo[a]);
                if u != t && overlaps {
                    halo.extend(
                        other
                            .iter()
                            .copied()
                            .filter(|&i| inside(&points[i as usize])),
                    );
                }
            }
            Tile {
                core: core.clone(),
                halo,
            }
        })
        .collect()
}

/// Median splits along the longest axis until every leaf fits.
fn split(points: &[[f64; 3]], mut idx: Vec<u32>, max: usize, out: &mut Vec<Vec<u32>>) {
    if idx.len() <= max {
        out.push(idx);
        return;
    }
    let pts: Vec<[f64; 3]> = idx.iter().map(|&i| points[i as usize]).collect();
    let (lo, hi) = bounds(&pts).expect("not empty");
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .expect("three axes");
    let mid = idx.len() / 2;
    idx.select_nth_unstable_by(mid, |&a, &b| {
        points[a as usize][axis].total_cmp(&points[b as usize][axis])
    });
    let right = idx.split_off(mid);
    split(points, idx, max, out);
    split(points, right, max, out);
}

/// A patch's reach in the core: the upper quartile of the distances from a
/// sample of its points to their K-th nearest core neighbour (edge points,
/// whose neighbourhoods the core cuts, inflate the largest ones).
fn patch_radius(points: &[[f64; 3]], core: &[u32], k: usize) -> f64 {
    let pts: Vec<[f64; 3]> = core.iter().map(|&i| points[i as usize]).collect();
    let index = KdIndex::new(&pts);
    let k = k.clamp(1, pts.len());
    let step = (pts.len() / 32).max(1);
    let mut reach: Vec<f64> = pts
        .iter()
        .step_by(step)
        .map(|p| index.knn(p, k).last().map_or(0.0, |n| n.dist2.sqrt()))
        .collect();
    reach.sort_by(f64::total_cmp);
    reach[reach.len() * 3 / 4]
}

/// [`filter_positions`] tile by tile. One tile (a cloud within
/// `tiles.max_points`) is exactly the untiled path. Returns one position per
/// point in input order and the steps of every tile's plan.
pub fn filter_positions_tiled(
    points: &[[f64; 3]],
    config: &PatchConfig,
    tiles: &TileConfig,
    denoiser: &mut dyn PatchDenoiser,
    rule: &StepRule,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<[f64; 3]>, Vec<PlannedSteps>), DenoiseError> {
    let plan = plan_tiles(points, tiles, config);
    if plan.len() == 1 {
        let (out, steps) = filter_positions(points, config, denoiser, rule, batch, progress)?;
        return Ok((out, vec![steps]));
    }
    // Progress in points of cores done, out of all points.
    let total = points.len();
    let mut done = 0;
    let mut out = points.to_vec();
    let mut planned = Vec::with_capacity(plan.len());
    for tile in &plan {
        let members = tile.members(&points);
        let core = tile.core.len();
        let (filtered, steps) = filter_core(
            &members,
            core,
            config,
            denoiser,
            rule,
            batch,
            &mut |d, t| progress(done + core * d / t.max(1), total),
        )?;
        tile.scatter(&filtered, &mut out);
        done += core;
        progress(done, total);
        planned.push(steps);
    }
    Ok((out, planned))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::Identity;
    use hybridpf_model::StepSchedule;

    fn grid(n: usize) -> Vec<[f64; 3]> {
        (0..n * n)
            .map(|i| [(i % n) as f64, (i / n) as f64, ((i * 7) % 13) as f64 * 0.01])
            .collect()
    }

    #[test]
    fn tiles_cover_every_point_once_and_halos_reach_across_edges() {
        let pts = grid(100); // 10K points
        let patch = PatchConfig {
            patch_size: 50,
            coverage: 1.5,
        };
        let tiles = plan_tiles(
            &pts,
            &TileConfig {
                max_points: 1200,
                halo: 1.5,
            },
            &patch,
        );
        assert!(tiles.len() >= 8);
        let mut seen = vec![0; pts.len()];
        for t in &tiles {
            assert!(t.core.len() <= 1200);
            for &i in &t.core {
                seen[i as usize] += 1;
            }
            assert!(!t.halo.is_empty());
            for &h in &t.halo {
                assert!(!t.core.contains(&h));
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
        // The 50th neighbour of a grid point is about 4 spacings away: the
        // halo must reach at least that far past the core's box.
        let t = &tiles[0];
        let core: Vec<[f64; 3]> = t.core.iter().map(|&i| pts[i as usize]).collect();
        let (lo, hi) = bounds(&core).unwrap();
        let reach = t
            .halo
            .iter()
            .map(|&h| {
                let p = pts[h as usize];
                (0..2)
                    .map(|a| (lo[a] - p[a]).max(p[a] - hi[a]).max(0.0))
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(reach >= 4.0, "halo reaches {reach}");
    }

    #[test]
    fn one_tile_is_the_untiled_path_and_identity_keeps_every_point() {
        let pts = grid(60);
        let patch = PatchConfig {
            patch_size: 64,
            coverage: 1.5,
        };
        let rule = StepRule::Fixed(StepSchedule {
            iterations: 0,
            ..StepSchedule::default()
        });
        for max in [0, 100_000, 500] {
            let (out, _) = filter_positions_tiled(
                &pts,
                &patch,
                &TileConfig {
                    max_points: max,
                    halo: 1.5,
                },
                &mut Identity,
                &rule,
                8,
                &mut |_, _| {},
            )
            .unwrap();
            assert_eq!(out, pts, "max_points {max}");
        }
        assert_eq!(
            plan_tiles(
                &pts,
                &TileConfig {
                    max_points: 3600,
                    halo: 1.5
                },
                &patch
            )
            .len(),
            1
        );
    }
}
