//! The filter's progress reported to Python: a callback per network batch
//! (with the GIL taken for it only), notes to a logger, and Ctrl-C, which
//! stops the run before its next batch.

use hybridpf::commands::filter::Progress;
use hybridpf::files::CliError;
use pyo3::prelude::*;

use crate::errors::to_py;

pub struct PyProgress {
    /// `callback(done, total, unit)`.
    callback: Option<Py<PyAny>>,
    /// `note(line)`, e.g. a `logging.Logger.info`.
    note: Option<Py<PyAny>>,
    unit: &'static str,
    /// What stopped the run: the signal handler's exception
    /// (KeyboardInterrupt) or the callback's.
    error: Option<PyErr>,
}

impl PyProgress {
    pub fn new(callback: Option<Py<PyAny>>, note: Option<Py<PyAny>>) -> Self {
        Self {
            callback,
            note,
            unit: "patches",
            error: None,
        }
    }

    /// The exception for the run's error: the one that stopped it, if it was stopped.
    pub fn error_for(mut self, e: CliError) -> PyErr {
        match (e, self.error.take()) {
            (CliError::Interrupted, Some(raised)) => raised,
            (e, _) => to_py(e),
        }
    }
}

impl Progress for PyProgress {
    fn start(&mut self, unit: &'static str, _points: usize) {
        self.unit = unit;
    }

    fn advance(&mut self, done: usize, total: usize) -> bool {
        if self.error.is_some() {
            return false;
        }
        Python::attach(|py| {
            let result = py.check_signals().and_then(|()| match &self.callback {
                Some(cb) => cb.call1(py, (done, total, self.unit)).map(|_| ()),
                None => Ok(()),
            });
            match result {
                Ok(()) => true,
                Err(e) => {
                    self.error = Some(e);
                    false
                }
            }
        })
    }

    fn finish(&mut self) {}

    fn note(&mut self, line: String) {
        if let Some(note) = &self.note {
            Python::attach(|py| {
                // A logger that fails must not fail the filter.
                if let Err(e) = note.call1(py, (line,)) {
                    e.write_unraisable(py, None);
                }
            });
        }
    }
}
