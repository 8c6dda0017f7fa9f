//! The firmware's one error type.

/// Why a firmware operation did not complete. Small and `Copy`, so that it can
/// be returned from every stage and logged without allocation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// A row did not have the configured width.
    RowLength {
        /// Samples expected.
        expected: u16,
        /// Samples given.
        got: u32,
    },
    /// More rows were pushed than the configured frame height.
    TooManyRows,
    /// The configuration is outside what the build supports.
    BadConfig,
    /// A region of rows was asked for that is no longer (or not yet) buffered.
    NotBuffered,
    /// The marker model could not be fitted: too few of its pixels lie in
    /// the frame, or they show no contrast.
    NoFit,
}

impl Error {
    /// A short, stable name of the error kind.
    pub const fn kind(&self) -> &'static str {
        match self {
            Error::RowLength { .. } => "row length",
            Error::TooManyRows => "too many rows",
            Error::BadConfig => "bad configuration",
            Error::NotBuffered => "rows not buffered",
            Error::NoFit => "no fit",
        }
    }
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Error::RowLength { expected, got } => {
                write!(f, "row has {got} samples, the frame is {expected} wide")
            }
            other => f.write_str(other.kind()),
        }
    }
}

impl core::error::Error for Error {}
