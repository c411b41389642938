//! Errors: every bad input is named, never turned into a NaN in a report.

/// What was wrong with a metric's input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    /// A series has no frames (or a set no samples).
    #[error("{what}: empty input")]
    Empty {
        /// Which input.
        what: &'static str,
    },
    /// Two series that are compared frame by frame differ in length.
    #[error("{what}: lengths differ ({left} vs {right}); reference frame k is compared with executed frame k")]
    LengthMismatch {
        /// Which inputs.
        what: &'static str,
        /// Length of the first.
        left: usize,
        /// Length of the second.
        right: usize,
    },
    /// A value is NaN or infinite.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Frame (or sample) index.
        index: usize,
    },
    /// A quaternion is not of unit norm.
    #[error("{what}: quaternion {index} has norm {norm}, expected 1")]
    NonUnitQuaternion {
        /// Which input.
        what: &'static str,
        /// Frame index.
        index: usize,
        /// Its norm.
        norm: f64,
    },
    /// A parameter is out of range.
    #[error("{what}: {message}")]
    Invalid {
        /// Which parameter.
        what: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// Result of a metric.
pub type Result<T> = std::result::Result<T, MetricError>;

pub(crate) fn check_len(what: &'static str, left: usize, right: usize) -> Result<()> {
    if left == 0 || right == 0 {
        return Err(MetricError::Empty { what });
    }
    if left != right {
        return Err(MetricError::LengthMismatch { what, left, right });
    }
    Ok(())
}

pub(crate) fn check_finite<'a>(
    what: &'static str,
    values: impl IntoIterator<Item = &'a f64>,
    per_item: usize,
) -> Result<()> {
    for (i, v) in values.into_iter().enumerate() {
        if !v.is_finite() {
            return Err(MetricError::NonFinite {
                what,
                index: i / per_item.max(1),
            });
        }
    }
    Ok(())
}

pub(crate) fn check_fps(fps: f64) -> Result<()> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(MetricError::Invalid {
            what: "fps",
            message: format!("must be positive, got {fps}"),
        });
    }
    Ok(())
}
