//! Why a model cannot be simplified. Every case is the input's fault (the model or the options),
//! so a caller can refuse it with a clear message, test for the case instead of the wording,
//! and exit as for bad input.

use std::fmt;

#[derive(Debug)]
pub enum DecimateError {
    /// The model fails its own checks (non-finite values, indices out of range).
    InvalidModel(anyhow::Error),
    EmptyMesh,
    /// Every one of the `input` triangles repeats a vertex: there is no area to keep.
    NoDistinctTriangles {
        input: usize,
    },
    /// More triangles than the loop's u32 face lists and queue can index.
    TooManyTriangles {
        count: usize,
        max: usize,
    },
    /// An option outside its range: its name in `Options` (or `Target`) and its value.
    BadOption {
        option: &'static str,
        value: f32,
    },
}

impl fmt::Display for DecimateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecimateError::InvalidModel(_) => write!(f, "cannot simplify an invalid model"),
            DecimateError::EmptyMesh => {
                write!(f, "cannot simplify an empty mesh: it has no triangles")
            }
            DecimateError::NoDistinctTriangles { input } => write!(
                f,
                "cannot simplify: none of the {input} triangles has three distinct vertices"
            ),
            DecimateError::TooManyTriangles { count, max } => {
                write!(f, "cannot simplify {count} triangles: at most {max} fit")
            }
            DecimateError::BadOption { option, value } => {
                write!(f, "{option} {value} is not a non-negative number")
            }
        }
    }
}

impl std::error::Error for DecimateError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            DecimateError::InvalidModel(e) => Some(e.as_ref()),
            _ => None,
        }
    }
}
