//! `hybridpf filter` on LAS/LAZ scenes read and written in blocks: the
//! engine's out-of-core tiles (`hybridpf_engine::scene`) between a
//! block reader and a block writer, so memory does not grow with the scene.
//! The output is the same file the in-memory path writes (a test holds
//! them to it).

use std::path::{Path, PathBuf};

use hybridpf_engine::scene::{PointSource, SceneError, filter_scene};
use hybridpf_pointcloud::Format as CloudFormat;
use hybridpf_pointcloud::FormatError;
use hybridpf_pointcloud::las::{LasError, LasFileReader, LasFileWriter};
use hybridpf_pointcloud::outliers::OutlierAction;

use super::filter::{FilterArgs, Progress, Stream, plans_summary, run_stoppable};
use crate::files::CliError;

/// Clouds above this many points stream under `--stream auto`.
pub const STREAM_ABOVE: u64 = 2_000_000;
/// Records per block read or written.
const BLOCK_POINTS: usize = 1 << 16;

fn las_error(path: &Path, e: LasError) -> CliError {
    CliError::Format {
        path: path.to_path_buf(),
        source: FormatError::Las(e),
    }
}

/// The input opened for streaming, where `--stream` and the input ask for
/// it; None for the in-memory path. `--stream always` with an input or
/// options that cannot stream is a usage error that says why.
pub fn streamed_input(args: &FilterArgs) -> Result<Option<LasFileReader>, CliError> {
    if args.stream == Stream::Never {
        return Ok(None);
    }
    let always = args.stream == Stream::Always;
    let refuse = |why: String| {
        if always {
            Err(CliError::Usage(format!("--stream always: {why}")))
        } else {
            Ok(None)
        }
    };
    let declared = args.input_format;
    let is_las = match declared {
        Some(f) => matches!(f, CloudFormat::Las | CloudFormat::Laz),
        None => starts_with_lasf(&args.input)?,
    };
    if !is_las {
        return refuse("only LAS and LAZ input streams".into());
    }
    let reader = LasFileReader::open(&args.input).map_err(|e| las_error(&args.input, e))?;
    if !always && reader.point_count() <= STREAM_ABOVE {
        return Ok(None);
    }
    if args.outliers != OutlierAction::Keep {
        return refuse("the outlier test needs the whole cloud in memory (--outliers keep)".into());
    }
    if args.emit.is_some() {
        return refuse("--emit changes the record layout, which is done in memory".into());
    }
    if args.tile_points == 0 {
        return refuse("--tile-points 0 filters the cloud in one piece, in memory".into());
    }
    match output_format(args, &reader) {
        Some(CloudFormat::Las | CloudFormat::Laz) => {}
        _ => return refuse("the output must be LAS or LAZ".into()),
    }
    Ok(Some(reader))
}

fn starts_with_lasf(path: &Path) -> Result<bool, CliError> {
    use std::io::Read;
    let mut magic = [0u8; 4];
    let mut file = std::fs::File::open(path).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let n = file.read(&mut magic).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(n == 4 && &magic == b"LASF")
}

fn output_format(args: &FilterArgs, reader: &LasFileReader) -> Option<CloudFormat> {
    args.output_format
        .or_else(|| CloudFormat::from_path(&args.output))
        .or(Some(if reader.is_compressed() {
            CloudFormat::Laz
        } else {
            CloudFormat::Las
        }))
}

/// The reader as the engine's point source: X/Y/Z of every record, selected
/// by class where `--classes` asks.
struct LasSource<'a> {
    reader: &'a mut LasFileReader,
    classes: Option<&'a [u8]>,
    records: Vec<u8>,
}

impl PointSource for LasSource<'_> {
    fn rewind(&mut self) -> Result<(), SceneError> {
        self.reader
            .rewind()
            .map_err(|e| SceneError::Source(e.to_string()))
    }

    fn next_block(
        &mut self,
        positions: &mut Vec<[f64; 3]>,
        selected: &mut Vec<bool>,
    ) -> Result<usize, SceneError> {
        let n = self
            .reader
            .read_records(BLOCK_POINTS, &mut self.records)
            .map_err(|e| SceneError::Source(e.to_string()))?;
        let h = self.reader.header();
        let len = h.record_length as usize;
        positions.clear();
        selected.clear();
        for record in self.records.chunks_exact(len) {
            positions.push(h.position(record));
            selected.push(
                self.classes
                    .is_none_or(|c| c.contains(&h.classification(record))),
            );
        }
        Ok(n)
    }
}

pub fn run(
    args: &FilterArgs,
    mut reader: LasFileReader,
    progress: &mut dyn Progress,
) -> Result<(), CliError> {
    let config = args.patch_config();
    let tiles = args.tile_config();
    let (mut denoiser, rule) = args.denoiser(progress)?;
    let scratch: PathBuf = match &args.scratch_dir {
        Some(d) => d.clone(),
        None => match args.output.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    };
    let total = reader.point_count();
    progress.note(format!(
        "streaming {total} points in tiles of at most {} (scratch files in {})",
        tiles.max_points,
        scratch.display()
    ));
    progress.start("points", total as usize);
    let mut source = LasSource {
        reader: &mut reader,
        classes: args.classes.as_deref(),
        records: Vec::new(),
    };
    let scene = run_stoppable(denoiser.as_mut(), progress, |denoiser, advance| {
        filter_scene(
            &mut source,
            &scratch,
            &config,
            &tiles,
            denoiser,
            &rule,
            args.batch,
            advance,
        )
        .map_err(|e| match e {
            SceneError::Source(m) => CliError::Format {
                path: args.input.clone(),
                source: FormatError::Las(LasError::Io(m)),
            },
            e => CliError::Pipeline(e.to_string()),
        })
    })?;
    if args.classes.is_some() {
        progress.note(format!(
            "classes {:?}: {} of {} points selected",
            args.classes.as_deref().unwrap_or_default(),
            scene.selected,
            scene.points
        ));
    }
    if let Some(line) = plans_summary(&scene.planned) {
        progress.note(line);
    }

    let compressed = output_format(args, &reader) == Some(CloudFormat::Laz);
    reader.rewind().map_err(|e| las_error(&args.input, e))?;
    let mut writer = LasFileWriter::create(&args.output, &reader, compressed)
        .map_err(|e| las_error(&args.output, e))?;
    let mut results = scene
        .reader()
        .map_err(|e| CliError::Pipeline(e.to_string()))?;
    let mut records = Vec::new();
    let mut positions = Vec::new();
    loop {
        let n = reader
            .read_records(BLOCK_POINTS, &mut records)
            .map_err(|e| las_error(&args.input, e))?;
        if n == 0 {
            break;
        }
        results
            .next_block(n, &mut positions)
            .map_err(|e| CliError::Pipeline(e.to_string()))?;
        writer
            .write_block(&mut records, &positions)
            .map_err(|e| las_error(&args.output, e))?;
    }
    let q = writer.finish().map_err(|e| las_error(&args.output, e))?;
    if q.unmovable > 0 {
        progress.note(format!(
            "{} of {} points moved by less than half the file's scale and kept their coordinates",
            q.unmovable, total
        ));
    }
    Ok(())
}
