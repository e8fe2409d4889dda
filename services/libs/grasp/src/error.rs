//! Typed errors: every rejection names what is wrong and where.

use thiserror::Error;

/// Why a grasp could not be synthesised or a query could not be answered.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GraspError {
    #[error(
        "patch {patch}: point range {start}..{end} is invalid for a cloud of {point_count} points"
    )]
    PatchRangeOutOfBounds {
        patch: usize,
        start: u32,
        end: u32,
        point_count: usize,
    },
    #[error(
        "hypothesis member #{position} is patch {patch}, but the cloud has only {patch_count} patches"
    )]
    PatchOutOfRange {
        position: usize,
        patch: u32,
        patch_count: usize,
    },
    #[error(
        "hypothesis members must be strictly increasing patch indices; member #{position} ({patch}) breaks the order"
    )]
    UnsortedMembers { position: usize, patch: u32 },
    #[error("hypothesis has no patches")]
    EmptyHypothesis,
    #[error(
        "hypothesis has {found} finite points ({non_finite} non-finite skipped); at least {required} are needed"
    )]
    TooFewPoints {
        found: usize,
        non_finite: usize,
        required: usize,
    },
    #[error(
        "hypothesis spans {cells_x} x {cells_y} occupancy cells, more than the limit of {limit} per axis (an outlier point?)"
    )]
    ExtentTooLarge {
        cells_x: u64,
        cells_y: u64,
        limit: u32,
    },
    #[error("table height {table_z} is not finite")]
    NonFiniteTable { table_z: f32 },
    #[error("hypothesis #{hypothesis}: {reason}")]
    InvalidHypothesis {
        hypothesis: usize,
        reason: Box<GraspError>,
    },
    #[error("probability #{index} is {value}; probabilities must be finite and >= 0")]
    InvalidProbability { index: usize, value: f64 },
    #[error("{what}: expected {expected} entries, got {found}")]
    LengthMismatch {
        what: &'static str,
        expected: usize,
        found: usize,
    },
}

impl GraspError {
    /// `found` entries of `what` where `expected` are needed.
    pub(crate) fn check_length(
        what: &'static str,
        expected: usize,
        found: usize,
    ) -> Result<(), GraspError> {
        if found == expected {
            Ok(())
        } else {
            Err(GraspError::LengthMismatch {
                what,
                expected,
                found,
            })
        }
    }

    pub(crate) fn check_table(table_z: f32) -> Result<(), GraspError> {
        if table_z.is_finite() {
            Ok(())
        } else {
            Err(GraspError::NonFiniteTable { table_z })
        }
    }
}

/// A configuration value outside its valid domain.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("config field `{field}` = {value} is invalid: must be {requirement}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: f64,
    pub requirement: &'static str,
}
