//! Reading and writing clouds and meshes on disk for the CLI.

use std::path::{Path, PathBuf};

use hybridpf_pointcloud::las::QuantisationReport;
use hybridpf_pointcloud::mesh::MeshError;
use hybridpf_pointcloud::ply::{PlyError, ReadLimits, write_ply};
use hybridpf_pointcloud::{CloudFile, Encoding, Format, FormatError, PointCloud};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CliError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Format { path: PathBuf, source: FormatError },
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Pipeline(String),
    /// The caller stopped the run (the Python extension, on Ctrl-C).
    #[error("interrupted")]
    Interrupted,
}

/// The `--input-format` / `--output-format` values.
pub fn parse_format(s: &str) -> Result<Format, String> {
    Format::parse(s).ok_or_else(|| format!("'{s}' is not ply, las, laz or pcd"))
}

/// Reads a PLY, LAS, LAZ or PCD cloud: the format `declared`, else the one
/// the bytes show (the extension is only a hint for error messages). Files
/// over `limits` are refused before they are read whole.
pub fn read_cloud(
    path: &Path,
    limits: &ReadLimits,
    declared: Option<Format>,
) -> Result<CloudFile, CliError> {
    let io = |source| CliError::Io {
        path: path.to_path_buf(),
        source,
    };
    let format_error = |source| CliError::Format {
        path: path.to_path_buf(),
        source,
    };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > limits.max_bytes as u64 {
        return Err(format_error(FormatError::Ply(PlyError::TooLarge {
            len: len as usize,
            limit: limits.max_bytes,
        })));
    }
    let bytes = std::fs::read(path).map_err(io)?;
    let declared = declared.or_else(|| {
        // An extension decides only where the bytes do not (a PCD header may
        // start with anything).
        Format::sniff(&bytes)
            .is_none()
            .then(|| Format::from_path(path))
            .flatten()
    });
    CloudFile::read(&bytes, limits, declared).map_err(format_error)
}

/// Writes `cloud` as `format` (else the output path's extension, else its
/// own format); `encoding` applies to PLY.
pub fn write_cloud(
    path: &Path,
    cloud: &CloudFile,
    format: Option<Format>,
    encoding: Option<Encoding>,
) -> Result<Option<QuantisationReport>, CliError> {
    let format = format.or_else(|| Format::from_path(path));
    let written = cloud
        .write(format, encoding)
        .map_err(|source| CliError::Format {
            path: path.to_path_buf(),
            source,
        })?;
    std::fs::write(path, &written.bytes).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(written.quantisation)
}

/// Writes a bare PLY cloud (generated positions).
pub fn write_ply_file(path: &Path, cloud: &PointCloud) -> Result<(), CliError> {
    std::fs::write(path, write_ply(cloud, None)).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })
}
