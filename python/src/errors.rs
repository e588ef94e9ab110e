//! The CLI's errors as Python exceptions: files that cannot be opened are
//! `OSError` (`FileNotFoundError`, `PermissionError`), bad files and
//! options `ValueError`, a failed network run `RuntimeError`, Ctrl-C
//! `KeyboardInterrupt`.

use hybridpf::files::CliError;
use pyo3::PyErr;
use pyo3::exceptions::{
    PyFileNotFoundError, PyKeyboardInterrupt, PyOSError, PyPermissionError, PyRuntimeError,
    PyValueError,
};

pub fn to_py(e: CliError) -> PyErr {
    let message = e.to_string();
    match e {
        CliError::Io { source, .. } => match source.kind() {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
            std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
            _ => PyOSError::new_err(message),
        },
        CliError::Format { .. } | CliError::Mesh(_) | CliError::Usage(_) => {
            PyValueError::new_err(message)
        }
        CliError::Pipeline(_) => PyRuntimeError::new_err(message),
        CliError::Interrupted => PyKeyboardInterrupt::new_err(message),
    }
}
