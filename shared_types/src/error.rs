//! The typed error every payload validation returns.

/// What is wrong with a payload that came from another process (or a file).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("wire version {got} (this build speaks {want})")]
    Version { got: u32, want: u32 },
    #[error("bad image dimensions {width}x{height}")]
    Dimensions { width: u32, height: u32 },
    #[error("{what}: length {got}, expected {want}")]
    Length {
        what: &'static str,
        got: usize,
        want: usize,
    },
    #[error("{what}: {got} exceeds the capacity {max}")]
    Capacity {
        what: &'static str,
        got: usize,
        max: usize,
    },
    #[error("field `{field}`: {reason}")]
    Field {
        field: &'static str,
        reason: &'static str,
    },
    #[error("section `{section}`: {reason}")]
    Section {
        section: &'static str,
        reason: &'static str,
    },
    #[error("{what} #{index}: {reason}")]
    Item {
        what: &'static str,
        index: usize,
        reason: &'static str,
    },
}

/// `Err(WireError::Field { field, reason })` when `bad`.
pub(crate) fn fail_if(
    bad: bool,
    field: &'static str,
    reason: &'static str,
) -> Result<(), WireError> {
    if bad {
        Err(WireError::Field { field, reason })
    } else {
        Ok(())
    }
}

/// `Err(WireError::Item { what, index, reason })` when `bad`.
pub(crate) fn item_fails_if(
    bad: bool,
    what: &'static str,
    index: usize,
    reason: &'static str,
) -> Result<(), WireError> {
    if bad {
        Err(WireError::Item {
            what,
            index,
            reason,
        })
    } else {
        Ok(())
    }
}
