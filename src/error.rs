//! Telling the user's mistakes from the tool's failures: a command that stops on bad input (a
//! file that cannot be read or makes no sense, a setting out of range) exits with
//! [`EXIT_BAD_INPUT`], any other failure with [`EXIT_FAILURE`], so that scripts and workflow
//! engines can tell "fix the input" from "retry or report a bug".

use std::error::Error;
use std::fmt;

/// Any failure that is not the input's fault (a device, the disk, a bug).
pub const EXIT_FAILURE: i32 = 1;
/// The input is at fault. The same code as clap's usage errors, which are bad input too.
pub const EXIT_BAD_INPUT: i32 = 2;

/// Marks an error as caused by the user's input.
/// note: it prints exactly as the error it wraps (its message, then that error's causes), so
/// marking an error changes no message.
#[derive(Debug)]
pub struct BadInput(anyhow::Error);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl Error for BadInput {
    fn source(&self) -> Option<&(dyn Error + 'static)> {
        self.0.source()
    }
}

/// `e`, marked as the input's fault.
pub fn bad_input(e: anyhow::Error) -> anyhow::Error {
    anyhow::Error::new(BadInput(e))
}

/// `bail!` for bad input: returns an error marked as the input's fault.
#[macro_export]
macro_rules! bail_input {
    ($($arg:tt)*) => {
        return Err($crate::error::bad_input(anyhow::anyhow!($($arg)*)))
    };
}

/// Marks the error of a result that reads or checks user input.
pub trait InputResult<T> {
    fn bad_input(self) -> anyhow::Result<T>;
}

impl<T> InputResult<T> for anyhow::Result<T> {
    fn bad_input(self) -> anyhow::Result<T> {
        self.map_err(bad_input)
    }
}

/// Whether anything in `e`'s chain says the input is at fault: a [`BadInput`] mark, or a file
/// that is not there or may not be read. The stages' typed refusals (`DecimateError`,
/// `InvalidOption`) are bad input too; `cli::exit_code`, above the stages, adds them.
pub fn is_bad_input(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.is::<BadInput>()
            || c.downcast_ref::<std::io::Error>().is_some_and(|io| {
                matches!(
                    io.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::PermissionDenied
                )
            })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::{Context, anyhow};

    /// A mark changes neither the message nor its causes, and survives context added later.
    #[test]
    fn a_marked_error_prints_as_before_and_is_found_under_context() {
        let plain = || Err::<(), _>(anyhow!("bad header")).context("mesh.ply: not a PLY file");
        let before = format!("{:#}", plain().unwrap_err());
        let marked = plain().bad_input().context("reading the scan").unwrap_err();
        assert_eq!(format!("{marked:#}"), format!("reading the scan: {before}"));
        assert!(is_bad_input(&marked));
        assert!(!is_bad_input(&plain().unwrap_err()));
    }

    #[test]
    fn a_missing_file_is_bad_input() {
        let e = std::fs::read("/nonexistent/avatar/input.ply")
            .context("input.ply")
            .unwrap_err();
        assert!(is_bad_input(&e));
    }
}
