//! Reading and writing clouds and meshes on disk for the CLI.

use std::path::{Path, PathBuf};

use hybridpf_pointcloud::PointCloud;
use hybridpf_pointcloud::mesh::MeshError;
use hybridpf_pointcloud::ply::{PlyError, ReadLimits, read_ply, write_ply};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CliError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Ply { path: PathBuf, source: PlyError },
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Pipeline(String),
}

/// Reads a PLY cloud, refusing files over `limits` before reading them whole.
pub fn read_cloud(path: &Path, limits: &ReadLimits) -> Result<PointCloud, CliError> {
    let io = |source| CliError::Io {
        path: path.to_path_buf(),
        source,
    };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > limits.max_bytes as u64 {
        return Err(CliError::Ply {
            path: path.to_path_buf(),
            source: PlyError::TooLarge {
                len: len as usize,
                limit: limits.max_bytes,
            },
        });
    }
    let bytes = std::fs::read(path).map_err(io)?;
    read_ply(&bytes, limits).map_err(|source| CliError::Ply {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes a cloud as PLY in `encoding` (or its own).
pub fn write_cloud(
    path: &Path,
    cloud: &PointCloud,
    encoding: Option<hybridpf_pointcloud::Encoding>,
) -> Result<(), CliError> {
    std::fs::write(path, write_ply(cloud, encoding)).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })
}
