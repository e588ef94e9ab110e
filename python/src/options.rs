//! The CLI's own option parsers for a Python call: its flags, defaults and
//! checks, with the environment left out (a library call is configured by
//! its arguments, not by `HYBRIDPF_*` variables).

use clap::error::ErrorKind;
use clap::{Args, ColorChoice, Command, FromArgMatches};
use pyo3::PyErr;
use pyo3::exceptions::{PyTypeError, PyValueError};

/// Parses `positional` then `flags` as the CLI parses `T`'s arguments.
pub fn parse<T: Args + FromArgMatches, const N: usize>(
    function: &'static str,
    positional: [&str; N],
    flags: Vec<String>,
) -> Result<T, PyErr> {
    let command = T::augment_args(
        Command::new(function)
            .no_binary_name(true)
            .color(ColorChoice::Never)
            .disable_help_flag(true),
    )
    .mut_args(|a| a.env(None::<&'static str>));
    let argv = positional.iter().map(|s| s.to_string()).chain(flags);
    let matches = command.try_get_matches_from(argv).map_err(|e| {
        let text = e.render().to_string();
        let line = text.lines().next().unwrap_or("invalid options").trim();
        let line = line.strip_prefix("error: ").unwrap_or(line);
        match e.kind() {
            ErrorKind::UnknownArgument => {
                PyTypeError::new_err(format!("{function}() got an unexpected option: {line}"))
            }
            _ => PyValueError::new_err(format!("{function}(): {line}")),
        }
    })?;
    T::from_arg_matches(&matches).map_err(|e| PyValueError::new_err(e.to_string()))
}
