//! Frame sources: everything `quadmark stream` and `quadmark check` read
//! frames from, behind one trait — PGM files and folders, YUV4MPEG2 video
//! (the luma plane), synthetic moving markers and, with the `v4l2` cargo
//! feature, V4L2 cameras.
//!
//! A source hands out 8-bit greyscale frames with a sequence number and the
//! time the frame was captured, so that the caller can measure latency from
//! capture to result and count dropped frames.

use crate::gray::Gray8;
use std::time::Instant;

/// One frame from a source.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The luma samples, row-major, tightly packed (`width` bytes per row:
    /// sources remove any stride padding).
    pub image: Gray8,
    /// The source's sequence number of this frame (for V4L2 the driver's
    /// `sequence`; for files the index). A gap between consecutive frames
    /// means dropped frames.
    pub sequence: u64,
    /// When the frame was captured, on this process's monotonic clock: the
    /// driver timestamp mapped onto [`Instant`] for V4L2, the moment the
    /// frame was read or rendered otherwise. Latency is measured from here.
    pub captured: Instant,
    /// A name for the frame in the output (`image` of MARKER.md §5): the
    /// file path, `video.y4m#17`, `/dev/video0#123`, `synthetic#5`.
    pub name: String,
}

/// Why a source could not deliver a frame. Each variant names its cause;
/// none is a panic.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The device or file does not exist.
    #[error("{0}: not found")]
    NotFound(String),
    /// The device is in use by another process.
    #[error("{0}: device busy (in use by another process?)")]
    Busy(String),
    /// The source offers no pixel format this program reads.
    #[error("{source_name}: unsupported format: {detail}")]
    Unsupported {
        /// Which source.
        source_name: String,
        /// What it offers or what is wrong with it.
        detail: String,
    },
    /// A frame does not have the size the stream announced.
    #[error("{source_name}: frame {sequence} is {got} bytes, expected {expected}")]
    WrongSize {
        /// Which source.
        source_name: String,
        /// The frame's sequence number.
        sequence: u64,
        /// Bytes the format needs.
        expected: usize,
        /// Bytes delivered.
        got: usize,
    },
    /// A file ended in the middle of a header or a frame.
    #[error("{source_name}: truncated: {detail}")]
    Truncated {
        /// Which source.
        source_name: String,
        /// Where it ended.
        detail: String,
    },
    /// The file is not in the format it claims to be.
    #[error("{source_name}: malformed: {detail}")]
    Malformed {
        /// Which source.
        source_name: String,
        /// What is wrong.
        detail: String,
    },
    /// The device went away while streaming.
    #[error("{source_name}: disconnected: {detail}")]
    Disconnected {
        /// Which source.
        source_name: String,
        /// The driver's error.
        detail: String,
    },
    /// Any other I/O error, with what was being done.
    #[error("{context}: {error}")]
    Io {
        /// What was being done (the path, the ioctl).
        context: String,
        /// The underlying error.
        error: std::io::Error,
    },
}

/// A stream of greyscale frames.
pub trait FrameSource {
    /// The next frame; `Ok(None)` at the end of a finite source (a folder, a
    /// video file, a synthetic sequence of set length). Blocks until a frame
    /// is available on a live source.
    ///
    /// # Errors
    /// [`SourceError`]: the stream cannot go on (a truncated file, a
    /// disconnected device). A caller keeps the results it already has.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;

    /// A one-line description for the status line: device or path, size,
    /// pixel format, frame rate where known.
    fn describe(&self) -> String;

    /// Frames the source knows it lost so far (sequence gaps reported by the
    /// driver); 0 for sources that cannot drop frames.
    fn dropped(&self) -> u64 {
        0
    }
}
