//! `hybridpf._native`: the extension module of the `hybridpf` Python
//! package. Every call runs the CLI's own code (the `hybridpf` library):
//! `denoise` is `hybridpf filter` on a cloud in memory, `filter_file` is
//! `hybridpf filter`, `render` is `hybridpf render`, with the options
//! given as the CLI's flags (`hybridpf/__init__.py` turns keyword
//! arguments into them). The GIL is released while the network runs.

mod arrays;
mod cloud;
mod errors;
mod options;
mod progress;

use hybridpf::commands::filter::{FilterArgs, filter_cloud, run_with};
use hybridpf::commands::render::{RenderArgs, picture};
use hybridpf::models::NoiseEstimatorChoice;
use hybridpf_pointcloud::outliers::OutlierAction;
use hybridpf_pointcloud::{CloudFile, PointCloud};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::errors::to_py;
use crate::progress::PyProgress;

/// Inference frees and reallocates multi-megabyte buffers every layer (as
/// in the CLI, whose allocator this is).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `hybridpf filter` on `xyz` (N × 3 little-endian float64) held in memory;
/// `argv` are the filter's flags. Rows without finite coordinates stay
/// where they are (they are dropped with `--outliers remove`, which returns
/// the inliers only).
#[pyfunction]
#[pyo3(signature = (xyz, argv, progress=None, note=None))]
fn denoise<'py>(
    py: Python<'py>,
    xyz: &[u8],
    argv: Vec<String>,
    progress: Option<Py<PyAny>>,
    note: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyBytes>> {
    let rows = arrays::rows(xyz)?;
    let args: FilterArgs = options::parse("denoise", ["<array>", "<array>"], argv)?;
    if args.outliers == OutlierAction::Classify {
        return Err(PyValueError::new_err(
            "outliers='classify' marks outliers in a file's classification: use filter_file(), or outliers='keep' or 'remove'",
        ));
    }
    if args.classes.is_some() || args.emit.is_some() {
        return Err(PyValueError::new_err(
            "classes and emit need a file's fields: use filter_file()",
        ));
    }
    let remove = args.outliers == OutlierAction::Remove;
    let (finite_rows, finite) = arrays::finite_rows(&rows);
    let mut observer = PyProgress::new(progress, note);
    let (result, observer) = py.detach(move || {
        let mut cloud = CloudFile::Ply(PointCloud::from_positions(finite));
        let result =
            filter_cloud(&args, &mut cloud, &mut observer).map(|()| cloud.take_positions());
        (result, observer)
    });
    let filtered = result.map_err(|e| observer.error_for(e))?;
    let out = if remove {
        filtered
    } else {
        let mut all = rows;
        for (&row, p) in finite_rows.iter().zip(filtered) {
            all[row] = p;
        }
        all
    };
    Ok(arrays::to_bytes(py, &out))
}

/// `hybridpf filter SRC DST` with `argv` its flags.
#[pyfunction]
#[pyo3(signature = (argv, progress=None, note=None))]
fn filter_file(
    py: Python<'_>,
    argv: Vec<String>,
    progress: Option<Py<PyAny>>,
    note: Option<Py<PyAny>>,
) -> PyResult<()> {
    let args: FilterArgs = options::parse("filter_file", [] as [&str; 0], argv)?;
    let mut observer = PyProgress::new(progress, note);
    let (result, observer) = py.detach(move || {
        let result = run_with(&args, &mut observer);
        (result, observer)
    });
    result.map_err(|e| observer.error_for(e))
}

/// The estimated noise level of `points` (the per-axis standard deviation
/// as a fraction of the bounding-sphere radius), or with `per_patch` each
/// patch's seed point and level, as `alpha=auto` plans the filter; read by
/// `estimator` (`None`: as the filter reads them, the embedded noise head
/// where it reads the patches and the residual estimate where not;
/// `learned`: the head, or an error; `residual`: the classical estimator).
#[pyfunction]
#[pyo3(signature = (xyz, per_patch=false, patch_size=1000, estimator=None))]
fn estimate_noise<'py>(
    py: Python<'py>,
    xyz: &[u8],
    per_patch: bool,
    patch_size: usize,
    estimator: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let choice = estimator
        .map(|e| {
            <NoiseEstimatorChoice as clap::ValueEnum>::from_str(e, false).map_err(|_| {
                PyValueError::new_err(format!(
                    "estimator must be 'learned', 'residual' or None, not {e:?}"
                ))
            })
        })
        .transpose()?;
    let (_, finite) = arrays::finite_rows(&arrays::rows(xyz)?);
    let too_few = || {
        PyValueError::new_err(format!(
            "{} finite points are too few to estimate the noise",
            finite.len()
        ))
    };
    if patch_size == 0 || (per_patch && finite.len() < patch_size) {
        return Err(PyValueError::new_err(format!(
            "per_patch needs at least patch_size ({patch_size}) finite points, and patch_size > 0; the cloud has {}",
            finite.len()
        )));
    }
    let residual_cloud =
        || py.detach(|| hybridpf_pointcloud::noise_level::estimate_noise_level(&finite));
    if !per_patch && choice == Some(NoiseEstimatorChoice::Residual) {
        return Ok(residual_cloud()
            .ok_or_else(too_few)?
            .into_pyobject(py)?
            .into_any());
    }
    if finite.is_empty() {
        return Err(too_few());
    }
    let read = py
        .detach(|| hybridpf::models::planned_levels(&finite, patch_size, choice))
        .map_err(to_py)?;
    if !per_patch {
        // The whole cloud's level the filter would use: the learned
        // patches' median, or the residual estimate of the whole cloud.
        let level = match read.used {
            NoiseEstimatorChoice::Learned => Some(read.cloud),
            NoiseEstimatorChoice::Residual => residual_cloud(),
        };
        return Ok(level.ok_or_else(too_few)?.into_pyobject(py)?.into_any());
    }
    let seeds = arrays::to_bytes(py, &read.seeds);
    let levels = arrays::f64s_to_bytes(py, &read.levels);
    Ok((seeds, levels).into_pyobject(py)?.into_any())
}

/// `hybridpf render` of `before` (alone, or beside `after`: the same points
/// in the same order, coloured by how far each moved) as PNG bytes.
#[pyfunction]
#[pyo3(signature = (before, after, argv))]
fn render<'py>(
    py: Python<'py>,
    before: &[u8],
    after: Option<&[u8]>,
    argv: Vec<String>,
) -> PyResult<Bound<'py, PyBytes>> {
    let args: RenderArgs = options::parse("render", ["<array>", "<png>"], argv)?;
    let before = arrays::rows(before)?;
    let after = after.map(arrays::rows).transpose()?;
    let png = py.detach(|| {
        picture(&before, after.as_deref(), &args)?
            .encode_png()
            .map_err(hybridpf::files::CliError::Pipeline)
    });
    let png = png.map_err(to_py)?;
    Ok(PyBytes::new(py, &png))
}

/// The embedded model's description (the JSON beside its weights).
#[pyfunction]
fn model_info() -> String {
    hybridpf::models::DEFAULT_META.to_string()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    hybridpf_engine::allocator::keep_freed_memory();
    m.add_function(wrap_pyfunction!(denoise, m)?)?;
    m.add_function(wrap_pyfunction!(filter_file, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_noise, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(model_info, m)?)?;
    m.add_function(wrap_pyfunction!(cloud::read, m)?)?;
    m.add_function(wrap_pyfunction!(cloud::write_xyz, m)?)?;
    m.add_class::<cloud::CloudFile>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
