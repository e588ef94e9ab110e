//! Spatial tiles for clouds larger than one: the cloud is split at medians
//! (along each box's longest axis, from a sample of at most [`PLAN_SAMPLE`]
//! points, so that `scene` plans a scene on disk the same way) into cores of
//! at most about `max_points`; each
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

/// At most this many points are looked at to place the splits; a larger
/// cloud is planned from every k-th point (so a scene streamed from disk is
/// planned exactly as the same cloud in memory).
pub const PLAN_SAMPLE: usize = 1 << 20;

/// Every how many points the planning sample takes one.
pub fn sample_stride(points: usize) -> usize {
    points.div_ceil(PLAN_SAMPLE).max(1)
}

/// Splits `points` into tiles (a single tile when they fit in one).
pub fn plan_tiles(points: &[[f64; 3]], tiles: &TileConfig, patch: &PatchConfig) -> Vec<Tile> {
    if tiles.max_points == 0 || points.len() <= tiles.max_points {
        return vec![Tile {
            core: (0..points.len() as u32).collect(),
            halo: Vec::new(),
        }];
    }
    let stride = sample_stride(points.len());
    let sample: Vec<[f64; 3]> = points.iter().step_by(stride).copied().collect();
    let tree = TileTree::build(sample, stride, tiles.max_points);
    let mut leaves = vec![Vec::new(); tree.leaves()];
    for (i, p) in points.iter().enumerate() {
        leaves[tree.leaf(p)].push(i as u32);
    }
    leaves.retain(|l| !l.is_empty());
    let gather =
        |idx: &[u32]| -> Vec<[f64; 3]> { idx.iter().map(|&i| points[i as usize]).collect() };
    let boxes: Vec<([f64; 3], [f64; 3])> = leaves
        .iter()
        .map(|l| bounds(&gather(l)).expect("leaves are not empty"))
        .collect();
    leaves
        .iter()
        .enumerate()
        .map(|(t, core)| {
            let window = halo_window(&gather(core), boxes[t], patch.patch_size, tiles.halo);
            let mut halo = Vec::new();
            for (u, other) in leaves.iter().enumerate() {
                if u != t && overlaps(boxes[u], window) {
                    halo.extend(
                        other
                            .iter()
                            .copied()
                            .filter(|&i| inside(&points[i as usize], window)),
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

/// The box a tile reads: its core's box grown by `halo` patch radii.
pub(crate) fn halo_window(
    core: &[[f64; 3]],
    (lo, hi): ([f64; 3], [f64; 3]),
    patch_size: usize,
    halo: f64,
) -> ([f64; 3], [f64; 3]) {
    let margin = patch_radius(core, patch_size) * halo;
    (lo.map(|v| v - margin), hi.map(|v| v + margin))
}

pub(crate) fn overlaps(a: ([f64; 3], [f64; 3]), b: ([f64; 3], [f64; 3])) -> bool {
    (0..3).all(|k| a.0[k] <= b.1[k] && a.1[k] >= b.0[k])
}

pub(crate) fn inside(p: &[f64; 3], (lo, hi): ([f64; 3], [f64; 3])) -> bool {
    (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])
}

/// Axis-aligned splits at the sample's medians (along each box's longest
/// axis), down to leaves of at most `max_points` points (a sample point
/// stands for `stride` points): which tile's core each point is in.
#[derive(Clone, Debug)]
pub struct TileTree {
    nodes: Vec<Node>,
    leaves: usize,
}

#[derive(Clone, Copy, Debug)]
enum Node {
    Leaf(usize),
    /// Points with `p[axis] < at` go left.
    Split {
        axis: usize,
        at: f64,
        left: usize,
        right: usize,
    },
}

impl TileTree {
    pub fn build(sample: Vec<[f64; 3]>, stride: usize, max_points: usize) -> Self {
        let mut tree = TileTree {
            nodes: Vec::new(),
            leaves: 0,
        };
        tree.grow(sample, stride.max(1), max_points.max(1));
        tree
    }

    pub fn leaves(&self) -> usize {
        self.leaves
    }

    /// The leaf `p` falls in.
    pub fn leaf(&self, p: &[f64; 3]) -> usize {
        let mut at = 0;
        loop {
            match self.nodes[at] {
                Node::Leaf(l) => return l,
                Node::Split {
                    axis,
                    at: v,
                    left,
                    right,
                } => at = if p[axis] < v { left } else { right },
            }
        }
    }

    fn grow(&mut self, pts: Vec<[f64; 3]>, stride: usize, max: usize) -> usize {
        let id = self.nodes.len();
        self.nodes.push(Node::Leaf(0));
        if pts.len().saturating_mul(stride) > max
            && let Some((axis, at)) = median_split(&pts)
        {
            let (l, r): (Vec<[f64; 3]>, Vec<[f64; 3]>) =
                pts.into_iter().partition(|p| p[axis] < at);
            let left = self.grow(l, stride, max);
            let right = self.grow(r, stride, max);
            self.nodes[id] = Node::Split {
                axis,
                at,
                left,
                right,
            };
        } else {
            self.nodes[id] = Node::Leaf(self.leaves);
            self.leaves += 1;
        }
        id
    }
}

/// The median of the longest axis that has two values, moved up past ties
/// where needed so that both sides are non-empty; None if every point is
/// the same.
fn median_split(pts: &[[f64; 3]]) -> Option<(usize, f64)> {
    let (lo, hi) = bounds(pts)?;
    let mut axes = [0, 1, 2];
    axes.sort_by(|&a, &b| (hi[b] - lo[b]).total_cmp(&(hi[a] - lo[a])));
    for axis in axes {
        if !(hi[axis] > lo[axis]) {
            continue;
        }
        let mut values: Vec<f64> = pts.iter().map(|p| p[axis]).collect();
        let mid = values.len() / 2;
        let (_, &mut median, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
        let at = if values.iter().any(|&v| v < median) {
            median
        } else {
            values
                .iter()
                .copied()
                .filter(|&v| v > median)
                .fold(f64::INFINITY, f64::min)
        };
        return Some((axis, at));
    }
    None
}

/// A patch's reach in the core: the upper quartile of the distances from a
/// sample of its points to their K-th nearest core neighbour (edge points,
/// whose neighbourhoods the core cuts, inflate the largest ones).
fn patch_radius(core: &[[f64; 3]], k: usize) -> f64 {
    let index = KdIndex::new(core);
    let k = k.clamp(1, core.len());
    let step = (core.len() / 32).max(1);
    let mut reach: Vec<f64> = core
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
        let members = tile.members(points);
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
