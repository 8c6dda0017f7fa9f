//! Frame sources: everything `quadmark stream` and `quadmark check` read
//! frames from, behind one trait — PGM files and folders, YUV4MPEG2 video
//! (the luma plane), synthetic moving markers and, with the `v4l2` cargo
//! feature, V4L2 cameras.
//!
//! A source hands out 8-bit greyscale frames with a sequence number and the
//! time the frame was captured, so that the caller can measure latency from
//! capture to result and count dropped frames.

use crate::gray::Gray8;
use crate::reference::model::Params;
use std::path::Path;
use std::time::Instant;

pub mod files;
pub mod luma;
pub mod synthetic;
pub mod timing;
#[cfg(feature = "v4l2")]
pub mod v4l2;
pub mod v4l2_spec;
pub mod y4m;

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
    /// A frame's width and height differ from the first frame's (a folder of
    /// PGM files of mixed sizes): the stream stops at that frame.
    #[error(
        "{frame}: frame {sequence} is {width}x{height}, the stream's frames are {expected_width}x{expected_height}"
    )]
    WrongDimensions {
        /// The frame (its file name).
        frame: String,
        /// The frame's sequence number.
        sequence: u64,
        /// Its width.
        width: usize,
        /// Its height.
        height: usize,
        /// The width of the stream's first frame.
        expected_width: usize,
        /// The height of the stream's first frame.
        expected_height: usize,
    },
    /// The source holds no frame at all (an empty folder).
    #[error("{source_name}: no frames: {detail}")]
    Empty {
        /// Which source.
        source_name: String,
        /// Why (what was looked for).
        detail: String,
    },
    /// The source specification given on the command line is not valid.
    #[error("source {spec:?}: {detail}")]
    BadSpec {
        /// The specification as given.
        spec: String,
        /// What is wrong with it.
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

    /// The true markers of frame `sequence`, for sources that know them (the
    /// synthetic one); `None` otherwise.
    fn truth(&self, sequence: u64) -> Option<Vec<Params>> {
        let _ = sequence;
        None
    }
}

impl<S: FrameSource + ?Sized> FrameSource for Box<S> {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        (**self).next_frame()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn dropped(&self) -> u64 {
        (**self).dropped()
    }
    fn truth(&self, sequence: u64) -> Option<Vec<Params>> {
        (**self).truth(sequence)
    }
}

/// The I/O error of `path` as a [`SourceError`]: [`SourceError::NotFound`]
/// when the path does not exist, [`SourceError::Io`] naming it otherwise.
pub fn io_error(path: &Path, error: std::io::Error) -> SourceError {
    if error.kind() == std::io::ErrorKind::NotFound {
        SourceError::NotFound(path.display().to_string())
    } else {
        SourceError::Io {
            context: path.display().to_string(),
            error,
        }
    }
}

/// Open a frame source from its command-line specification:
///
/// | spec | source |
/// |---|---|
/// | `FILE.pgm` | one binary PGM image ([`files::FilesSource`]) |
/// | `DIR` | every `*.pgm` of the folder, sorted by name ([`files::FilesSource`]) |
/// | `FILE.y4m` | YUV4MPEG2 video, the luma plane ([`y4m::Y4mSource`]) |
/// | `synthetic[:N][,key=value...]` | moving synthetic markers ([`synthetic::SyntheticSource`], keys in [`synthetic::SyntheticConfig::parse`]) |
/// | `/dev/videoN` | a V4L2 camera (cargo feature `v4l2` only) |
///
/// # Errors
/// [`SourceError::NotFound`] for a path that does not exist,
/// [`SourceError::Empty`] for a folder without PGM files,
/// [`SourceError::BadSpec`] for a malformed `synthetic` spec or a device path
/// in a build without the `v4l2` feature, and the errors of each source's
/// `open`.
pub fn open(spec: &str) -> Result<Box<dyn FrameSource>, SourceError> {
    if spec == "synthetic" || spec.starts_with("synthetic:") || spec.starts_with("synthetic,") {
        let cfg = synthetic::SyntheticConfig::parse(spec)?;
        return Ok(Box::new(synthetic::SyntheticSource::new(cfg)));
    }
    if spec.starts_with("/dev/") {
        return open_device(spec);
    }
    let path = Path::new(spec);
    let meta = std::fs::metadata(path).map_err(|e| io_error(path, e))?;
    if meta.is_dir() {
        return Ok(Box::new(files::FilesSource::folder(path)?));
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("y4m") => Ok(Box::new(y4m::Y4mSource::open(path)?)),
        _ => Ok(Box::new(files::FilesSource::file(path))),
    }
}

// V4L2 devices: the `v4l2` module (cargo feature `v4l2`) opens them.
#[cfg(feature = "v4l2")]
fn open_device(spec: &str) -> Result<Box<dyn FrameSource>, SourceError> {
    Ok(Box::new(v4l2::open(spec, &v4l2::V4l2Options::default())?))
}

#[cfg(not(feature = "v4l2"))]
fn open_device(spec: &str) -> Result<Box<dyn FrameSource>, SourceError> {
    // The device path is what comes before the first `,key=value`.
    let device = spec.split(',').next().unwrap_or(spec);
    let path = Path::new(device);
    std::fs::metadata(path).map_err(|e| io_error(path, e))?;
    Err(SourceError::BadSpec {
        spec: spec.to_string(),
        detail: "V4L2 devices need a build with the `v4l2` cargo feature \
                 (cargo build --release -p quadmark-host --features v4l2)"
            .to_string(),
    })
}
