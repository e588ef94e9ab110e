//! Scenes larger than memory: the tiles of [`crate::tiles`], planned from
//! the same sample and filtered one at a time, with the points on disk in
//! between. The source is read in blocks five times (count, sample, assign,
//! spill, and by the caller to write the output); each tile's core is one
//! segment of a spill file and its halo is read from the segments of the
//! tiles around it; filtered positions go into a results file, one slot per
//! point in input order. Memory holds the sample, a tile and its halo, and
//! a write buffer per tile, whatever the scene's size; the output is the
//! same as [`filter_positions_tiled`](crate::tiles::filter_positions_tiled)
//! gives for the same cloud in memory (test).

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::patching::PatchConfig;
use crate::pipeline::{
    DenoiseError, PatchDenoiser, PlannedSteps, StepRule, filter_core, filter_positions,
};
use crate::tiles::{TileConfig, TileTree, halo_window, inside, overlaps, sample_stride};

/// A scene read in blocks, from the start again after [`PointSource::rewind`].
pub trait PointSource {
    fn rewind(&mut self) -> Result<(), SceneError>;
    /// The next block of points in input order: `positions` and, for each,
    /// whether it is filtered (`selected`; both replaced). Returns how many,
    /// 0 at the end.
    fn next_block(
        &mut self,
        positions: &mut Vec<[f64; 3]>,
        selected: &mut Vec<bool>,
    ) -> Result<usize, SceneError>;
}

#[derive(Debug, Error)]
pub enum SceneError {
    #[error("reading the input: {0}")]
    Source(String),
    #[error("scratch file {}: {source}", path.display())]
    Scratch {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the input changed between passes ({0})")]
    Changed(String),
    #[error(transparent)]
    Denoise(#[from] DenoiseError),
}

/// One spilled point: its index in the input and its position.
const ENTRY_BYTES: usize = 32;
/// One slot of the results file.
const SLOT_BYTES: usize = 24;
/// Entries buffered per tile while spilling.
const SPILL_BUFFER: usize = 1024;

/// The filtered scene: a position for every point in input order (those not
/// selected as they were read), in a scratch file removed when dropped.
pub struct SceneOutput {
    pub points: u64,
    pub selected: u64,
    /// One per tile, in the order they were filtered.
    pub planned: Vec<PlannedSteps>,
    results: PathBuf,
    _scratch: Scratch,
}

impl SceneOutput {
    /// The positions from the first point on.
    pub fn reader(&self) -> Result<ResultsReader, SceneError> {
        let file = File::open(&self.results).map_err(|source| SceneError::Scratch {
            path: self.results.clone(),
            source,
        })?;
        Ok(ResultsReader {
            path: self.results.clone(),
            file: BufReader::with_capacity(1 << 20, file),
            bytes: Vec::new(),
        })
    }
}

/// Reads the results file in order.
pub struct ResultsReader {
    path: PathBuf,
    file: BufReader<File>,
    bytes: Vec<u8>,
}

impl ResultsReader {
    /// The next `n` positions into `out` (replaced).
    pub fn next_block(&mut self, n: usize, out: &mut Vec<[f64; 3]>) -> Result<(), SceneError> {
        self.bytes.resize(n * SLOT_BYTES, 0);
        self.file
            .read_exact(&mut self.bytes)
            .map_err(|source| SceneError::Scratch {
                path: self.path.clone(),
                source,
            })?;
        out.clear();
        out.extend(self.bytes.chunks_exact(SLOT_BYTES).map(|s| {
            [0, 1, 2].map(|a| f64::from_le_bytes(s[8 * a..8 * a + 8].try_into().expect("8")))
        }));
        Ok(())
    }
}

/// A scratch directory, removed with everything in it when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(parent: &Path) -> Result<Self, SceneError> {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir = parent.join(format!("hybridpf-scene-{}-{stamp}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|source| SceneError::Scratch {
            path: dir.clone(),
            source,
        })?;
        Ok(Scratch(dir))
    }

    fn create(&self, name: &str) -> Result<(PathBuf, File), SceneError> {
        let path = self.0.join(name);
        let file = File::options()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| SceneError::Scratch {
                path: path.clone(),
                source,
            })?;
        Ok((path, file))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Filters a scene tile by tile with its points spilled under `scratch_dir`.
/// `tiles.max_points` must be positive (a scene in one piece is the
/// in-memory path). Progress is in points of finished cores.
#[allow(clippy::too_many_arguments)]
pub fn filter_scene(
    source: &mut dyn PointSource,
    scratch_dir: &Path,
    config: &PatchConfig,
    tiles: &TileConfig,
    denoiser: &mut dyn PatchDenoiser,
    rule: &StepRule,
    batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SceneOutput, SceneError> {
    assert!(
        tiles.max_points > 0,
        "a streamed scene is filtered in tiles"
    );
    let mut positions = Vec::new();
    let mut selected = Vec::new();
    let mut each = |source: &mut dyn PointSource,
                    f: &mut dyn FnMut(&[[f64; 3]], &[bool]) -> Result<(), SceneError>|
     -> Result<(), SceneError> {
        source.rewind()?;
        while source.next_block(&mut positions, &mut selected)? > 0 {
            f(&positions, &selected)?;
        }
        Ok(())
    };

    // Pass 1: how many points, how many of them filtered.
    let (mut points, mut chosen) = (0u64, 0u64);
    each(source, &mut |_, sel| {
        points += sel.len() as u64;
        chosen += sel.iter().filter(|&&s| s).count() as u64;
        Ok(())
    })?;

    // Pass 2: the planning sample, every `stride`-th selected point.
    let stride = sample_stride(chosen as usize);
    let mut sample = Vec::new();
    let mut ordinal = 0usize;
    each(source, &mut |pos, sel| {
        for (p, _) in pos.iter().zip(sel).filter(|(_, s)| **s) {
            if ordinal.is_multiple_of(stride) {
                sample.push(*p);
            }
            ordinal += 1;
        }
        Ok(())
    })?;
    let tree = if chosen as usize <= tiles.max_points {
        TileTree::build(Vec::new(), 1, tiles.max_points)
    } else {
        TileTree::build(sample, stride, tiles.max_points)
    };

    // Pass 3: each tile's size and box.
    let mut counts = vec![0u64; tree.leaves()];
    let mut boxes = vec![([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]); tree.leaves()];
    let mut seen = 0u64;
    each(source, &mut |pos, sel| {
        for (p, _) in pos.iter().zip(sel).filter(|(_, s)| **s) {
            let l = tree.leaf(p);
            counts[l] += 1;
            for a in 0..3 {
                boxes[l].0[a] = boxes[l].0[a].min(p[a]);
                boxes[l].1[a] = boxes[l].1[a].max(p[a]);
            }
            seen += 1;
        }
        Ok(())
    })?;
    if seen != chosen {
        return Err(SceneError::Changed(format!(
            "{chosen} points selected, then {seen}"
        )));
    }
    let mut starts = Vec::with_capacity(counts.len());
    let mut at = 0u64;
    for &c in &counts {
        starts.push(at);
        at += c;
    }

    // Pass 4: the points into their tiles' segments, and every position into
    // the results file (those not filtered stay as they are).
    let scratch = Scratch::new(scratch_dir)?;
    let (spill_path, spill) = scratch.create("tiles.bin")?;
    let (results_path, results) = scratch.create("positions.bin")?;
    let spill_err = |source| SceneError::Scratch {
        path: spill_path.clone(),
        source,
    };
    let results_err = |source| SceneError::Scratch {
        path: results_path.clone(),
        source,
    };
    {
        let mut out = BufWriter::with_capacity(1 << 20, &results);
        let mut buffers: Vec<Vec<u8>> = vec![Vec::new(); counts.len()];
        let mut filled = starts.clone();
        let mut index = 0u64;
        each(source, &mut |pos, sel| {
            for (p, &s) in pos.iter().zip(sel) {
                for v in p {
                    out.write_all(&v.to_le_bytes()).map_err(results_err)?;
                }
                if s {
                    let l = tree.leaf(p);
                    let b = &mut buffers[l];
                    b.extend_from_slice(&index.to_le_bytes());
                    for v in p {
                        b.extend_from_slice(&v.to_le_bytes());
                    }
                    if b.len() >= SPILL_BUFFER * ENTRY_BYTES {
                        spill
                            .write_all_at(b, filled[l] * ENTRY_BYTES as u64)
                            .map_err(spill_err)?;
                        filled[l] += (b.len() / ENTRY_BYTES) as u64;
                        b.clear();
                    }
                }
                index += 1;
            }
            Ok(())
        })?;
        for (l, b) in buffers.iter().enumerate() {
            spill
                .write_all_at(b, filled[l] * ENTRY_BYTES as u64)
                .map_err(spill_err)?;
            filled[l] += (b.len() / ENTRY_BYTES) as u64;
        }
        out.flush().map_err(results_err)?;
        if index != points || (0..counts.len()).any(|l| filled[l] != starts[l] + counts[l]) {
            return Err(SceneError::Changed(format!(
                "{points} points, then {index}"
            )));
        }
    }

    // The tiles, in the order the in-memory planner gives them.
    let order: Vec<usize> = (0..counts.len()).filter(|&l| counts[l] > 0).collect();
    let read_segment = |l: usize| -> Result<(Vec<u64>, Vec<[f64; 3]>), SceneError> {
        let mut bytes = vec![0u8; counts[l] as usize * ENTRY_BYTES];
        spill
            .read_exact_at(&mut bytes, starts[l] * ENTRY_BYTES as u64)
            .map_err(spill_err)?;
        let mut idx = Vec::with_capacity(counts[l] as usize);
        let mut pts = Vec::with_capacity(counts[l] as usize);
        for e in bytes.chunks_exact(ENTRY_BYTES) {
            let f = |o: usize| f64::from_le_bytes(e[o..o + 8].try_into().expect("8"));
            idx.push(u64::from_le_bytes(e[..8].try_into().expect("8")));
            pts.push([f(8), f(16), f(24)]);
        }
        Ok((idx, pts))
    };
    let total = chosen as usize;
    let mut done = 0usize;
    let mut planned = Vec::with_capacity(order.len());
    for &t in &order {
        let (core_idx, core) = read_segment(t)?;
        let n = core.len();
        let report = &mut |d: usize, all: usize| progress(done + n * d / all.max(1), total);
        let (filtered, steps) = if order.len() == 1 {
            filter_positions(&core, config, denoiser, rule, batch, report)?
        } else {
            let window = halo_window(&core, boxes[t], config.patch_size, tiles.halo);
            let mut members = core;
            for &u in &order {
                if u != t && overlaps(boxes[u], window) {
                    let (_, pts) = read_segment(u)?;
                    members.extend(pts.into_iter().filter(|p| inside(p, window)));
                }
            }
            filter_core(&members, n, config, denoiser, rule, batch, report)?
        };
        write_slots(&results, &core_idx, &filtered[..n]).map_err(results_err)?;
        done += n;
        progress(done, total);
        planned.push(steps);
    }
    drop(spill);
    let _ = std::fs::remove_file(&spill_path);
    Ok(SceneOutput {
        points,
        selected: chosen,
        planned,
        results: results_path,
        _scratch: scratch,
    })
}

/// Writes `positions` into the slots `index` (ascending), one write per run
/// of consecutive indices.
fn write_slots(file: &File, index: &[u64], positions: &[[f64; 3]]) -> std::io::Result<()> {
    let mut run = Vec::new();
    let mut i = 0;
    while i < index.len() {
        let first = index[i];
        run.clear();
        while i < index.len() && index[i] == first + (run.len() / SLOT_BYTES) as u64 {
            for v in positions[i] {
                run.extend_from_slice(&v.to_le_bytes());
            }
            i += 1;
        }
        file.write_all_at(&run, first * SLOT_BYTES as u64)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::filter_positions_tiled;
    use hybridpf_model::PatchStep;
    use hybridpf_model::StepSchedule;

    /// Points in memory, served in blocks of `block`, every `skip`-th one
    /// not selected.
    struct Memory {
        points: Vec<[f64; 3]>,
        block: usize,
        skip: usize,
        at: usize,
    }

    impl PointSource for Memory {
        fn rewind(&mut self) -> Result<(), SceneError> {
            self.at = 0;
            Ok(())
        }

        fn next_block(
            &mut self,
            positions: &mut Vec<[f64; 3]>,
            selected: &mut Vec<bool>,
        ) -> Result<usize, SceneError> {
            let end = (self.at + self.block).min(self.points.len());
            positions.clear();
            positions.extend_from_slice(&self.points[self.at..end]);
            selected.clear();
            selected.extend((self.at..end).map(|i| i % self.skip != self.skip - 1));
            let n = end - self.at;
            self.at = end;
            Ok(n)
        }
    }

    /// Pulls each patch halfway to its mean: the result depends on which
    /// points share a patch, so tiles and halos must match exactly.
    struct Contract;

    impl PatchDenoiser for Contract {
        fn levels(&self) -> Option<std::sync::Arc<dyn crate::pipeline::PatchLevels>> {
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
                .map(|p| {
                    let n = p.len() as f32;
                    let m = [0, 1, 2].map(|a| p.iter().map(|q| q[a]).sum::<f32>() / n);
                    p.iter()
                        .map(|q| [0, 1, 2].map(|a| 0.5 * (q[a] + m[a])))
                        .collect()
                })
                .collect())
        }
    }

    fn surface(n: usize) -> Vec<[f64; 3]> {
        // A wavy sheet, in a scrambled order (as scans come).
        (0..n)
            .map(|i| {
                let j = (i * 7919) % n;
                let (x, y) = ((j % 200) as f64 * 0.01, (j / 200) as f64 * 0.01);
                [
                    x,
                    y,
                    0.05 * (7.0 * x).sin() * (5.0 * y).cos() + 1e-4 * ((i * 13) % 7) as f64,
                ]
            })
            .collect()
    }

    /// `pts` (every `skip`-th one not selected) filtered as a streamed scene
    /// and as the selected points tiled in memory, with [`Contract`]:
    /// (streamed positions, in-memory positions put back in place, streamed
    /// tiles, in-memory tiles).
    fn both_ways(
        pts: &[[f64; 3]],
        skip: usize,
        patch: &PatchConfig,
        tiles: &TileConfig,
        block: usize,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, usize, usize) {
        let rule = StepRule::Fixed(StepSchedule {
            iterations: 1,
            ..StepSchedule::default()
        });
        let mut source = Memory {
            points: pts.to_vec(),
            block,
            skip,
            at: 0,
        };
        let scene = filter_scene(
            &mut source,
            &std::env::temp_dir(),
            patch,
            tiles,
            &mut Contract,
            &rule,
            16,
            &mut |_, _| {},
        )
        .unwrap();
        let mut streamed = Vec::new();
        scene
            .reader()
            .unwrap()
            .next_block(pts.len(), &mut streamed)
            .unwrap();
        let chosen: Vec<usize> = (0..pts.len()).filter(|i| i % skip != skip - 1).collect();
        assert_eq!(scene.selected as usize, chosen.len());
        let subset: Vec<[f64; 3]> = chosen.iter().map(|&i| pts[i]).collect();
        let (filtered, planned) = filter_positions_tiled(
            &subset,
            patch,
            tiles,
            &mut Contract,
            &rule,
            16,
            &mut |_, _| {},
        )
        .unwrap();
        let mut expected = pts.to_vec();
        for (&i, p) in chosen.iter().zip(filtered) {
            expected[i] = p;
        }
        (streamed, expected, scene.planned.len(), planned.len())
    }

    #[test]
    fn a_streamed_scene_equals_the_same_cloud_tiled_in_memory() {
        let pts = surface(24_000);
        let patch = PatchConfig {
            patch_size: 200,
            coverage: 1.5,
        };
        for (max, skip) in [(3_000, usize::MAX), (5_000, 5), (100_000, usize::MAX)] {
            let tiles = TileConfig {
                max_points: max,
                halo: 1.5,
            };
            let (streamed, expected, n_streamed, n_memory) =
                both_ways(&pts, skip, &patch, &tiles, 4_096);
            assert_eq!(n_streamed, n_memory, "max {max}");
            assert!(max > pts.len() || n_memory >= 4, "{n_memory} tiles");
            assert_eq!(streamed, expected, "max {max}, skip {skip}");
            assert_ne!(streamed, pts);
        }
    }

    #[test]
    fn a_scene_past_the_planning_sample_is_planned_as_in_memory() {
        // More selected points than PLAN_SAMPLE: both paths plan from every
        // other selected point.
        let pts = surface(crate::tiles::PLAN_SAMPLE * 8 / 7 + 70_000);
        let skip = 8;
        assert_eq!(sample_stride(pts.len() - pts.len() / skip), 2);
        let patch = PatchConfig {
            patch_size: 100,
            coverage: 1.0,
        };
        let tiles = TileConfig {
            max_points: 200_000,
            halo: 1.5,
        };
        let (streamed, expected, n_streamed, n_memory) =
            both_ways(&pts, skip, &patch, &tiles, 65_536);
        assert!(n_memory >= 4, "{n_memory} tiles");
        assert_eq!(n_streamed, n_memory);
        assert!(streamed == expected, "the streamed scene differs");
        for i in (skip - 1..pts.len()).step_by(skip) {
            assert_eq!(streamed[i], pts[i], "point {i} is not selected");
        }
    }
}
