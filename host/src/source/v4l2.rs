//! V4L2 cameras (cargo feature `v4l2`): negotiate GREY or an 8-bit YUV
//! format, stream through mmap buffers, hand out the luma.
//!
//! [`open`] opens the device, checks it can capture and stream, chooses the
//! pixel format ([`luma::choose_format`]), asks for the size, stride and
//! rate of the [`V4l2Options`], and keeps what the driver answers: the
//! width, height, `bytesperline` and `sizeimage` it reports are what every
//! frame is read with ([`FrameLayout`]), so a driver that pads rows is read
//! correctly. Frames come from the `v4l` crate's mmap stream; each dequeued
//! buffer is checked against the layout (a short one is
//! [`SourceError::WrongSize`]) and its luma copied out row by row.
//!
//! - **Newest frame** (default, `latest=1`): when processing is slower than
//!   the camera, the queued buffers hold ever older frames; the source then
//!   takes the newest filled buffer and skips the older ones, so latency
//!   stays about one frame. Skipped frames count as dropped.
//! - **Sequence numbers**: the driver's `sequence` field, extended to 64
//!   bits; gaps are counted as dropped frames ([`SequenceCounter`]).
//! - **Timestamps**: a buffer flagged `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`
//!   carries the `CLOCK_MONOTONIC` time the driver captured it. `Instant` on
//!   Linux is that clock, but opaque: right after dequeuing, the source
//!   reads `clock_gettime(CLOCK_MONOTONIC)` (rustix, no `unsafe`) and
//!   `Instant::now()`, and maps the timestamp to `now - (monotonic - ts)`
//!   ([`monotonic_to_instant`]). Buffers without a monotonic timestamp are
//!   stamped with the time they were dequeued.
//! - **Errors**: a missing device is [`SourceError::NotFound`], `EBUSY` (the
//!   queue belongs to another process) [`SourceError::Busy`], a device that
//!   cannot capture or offers no usable format [`SourceError::Unsupported`],
//!   `ENODEV`/`EIO`/`ENXIO` while streaming (unplugged)
//!   [`SourceError::Disconnected`], no frame within the timeout
//!   [`SourceError::Io`] with `ErrorKind::TimedOut`.
//!
//! The `v4l` crate panics in a few places (`Drop` of its stream when
//! `VIDIOC_STREAMOFF` fails with anything but `ENODEV`, conversions of
//! enumeration values it does not know): the calls that convert driver
//! structures run under `catch_unwind` and report a panic as an error, and
//! this source stops the stream itself before dropping it, leaking the
//! buffers instead of panicking when even that fails.

use super::luma::{self, fourcc_string, FrameLayout, LumaError, PixelFormat};
use super::timing::{monotonic_to_instant, SequenceCounter};
pub use super::v4l2_spec::{parse_spec, V4l2Options};
use super::{Frame, FrameSource, SourceError};
use std::io;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};
use v4l::buffer::Type;
use v4l::capability::Flags as CapFlags;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::{CaptureStream, Stream};
use v4l::video::capture::Parameters;
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

/// `V4L2_BUF_FLAG_TIMESTAMP_MASK`.
const TIMESTAMP_MASK: u32 = 0x0000_e000;
/// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`.
const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
/// `V4L2_BUF_FLAG_ERROR`: the driver filled the buffer with corrupt data.
const BUF_FLAG_ERROR: u32 = 0x0000_0040;
/// Give up after this many buffers in a row flagged as errors.
const MAX_ERROR_BUFFERS: u64 = 100;

/// A V4L2 capture device streaming through mmap buffers.
pub struct V4l2Source {
    // Declared before `device`: dropped first.
    stream: Option<MmapStream<'static>>,
    device: Device,
    path: String,
    driver: String,
    card: String,
    layout: FrameLayout,
    fps: Option<f64>,
    buffers: u32,
    timeout: Duration,
    latest: bool,
    counter: SequenceCounter,
    error_buffers: u64,
    frames: u64,
    disconnected: Option<String>,
}

impl std::fmt::Debug for V4l2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Source")
            .field("path", &self.path)
            .field("card", &self.card)
            .field("layout", &self.layout)
            .field("fps", &self.fps)
            .finish_non_exhaustive()
    }
}

/// Run a `v4l` call that may panic on driver values it does not know.
fn guarded<T>(what: &str, f: impl FnOnce() -> io::Result<T>) -> io::Result<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "panic".to_string());
            Err(io::Error::other(format!("{what}: v4l: {msg}")))
        }
    }
}

/// An I/O error of `ioctl` on `path` as a [`SourceError`].
fn device_error(path: &str, ioctl: &str, e: io::Error) -> SourceError {
    match e.raw_os_error() {
        Some(libc_errno::ENOENT) => SourceError::NotFound(path.to_string()),
        Some(libc_errno::EBUSY) => SourceError::Busy(path.to_string()),
        Some(libc_errno::ENODEV | libc_errno::ENXIO | libc_errno::EIO | libc_errno::EPIPE) => {
            SourceError::Disconnected {
                source_name: path.to_string(),
                detail: format!("{ioctl}: {e}"),
            }
        }
        _ => SourceError::Io {
            context: format!("{path}: {ioctl}"),
            error: e,
        },
    }
}

/// The errno values the source tells apart (Linux, every architecture
/// these numbers are the same on).
mod libc_errno {
    pub const ENOENT: i32 = 2;
    pub const EIO: i32 = 5;
    pub const ENXIO: i32 = 6;
    pub const EBUSY: i32 = 16;
    pub const ENODEV: i32 = 19;
    pub const EPIPE: i32 = 32;
}

/// `CLOCK_MONOTONIC` now, as a duration since its epoch.
fn monotonic_now() -> Duration {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    Duration::new(
        u64::try_from(ts.tv_sec).unwrap_or(0),
        u32::try_from(ts.tv_nsec).unwrap_or(0),
    )
}

/// Open a V4L2 capture device and negotiate its format.
///
/// `spec` is `/dev/videoN`, another device path, or an index `N`, with
/// optional `,key=value` settings that override `opts` (see
/// [`super::v4l2_spec`]). Streaming starts at the first
/// [`FrameSource::next_frame`].
///
/// # Errors
/// [`SourceError::NotFound`] naming the device when it does not exist,
/// [`SourceError::Busy`] when another process holds it,
/// [`SourceError::Unsupported`] when it cannot capture, cannot stream,
/// offers no GREY or 8-bit YUV format (or not the one asked for), or reports
/// an unusable layout, [`SourceError::BadSpec`] for a bad spec,
/// [`SourceError::Io`] for other failures, naming the ioctl.
pub fn open(spec: &str, opts: &V4l2Options) -> Result<V4l2Source, SourceError> {
    let (path, opts) = parse_spec(spec, opts).map_err(|detail| SourceError::BadSpec {
        spec: spec.to_string(),
        detail,
    })?;
    let unsupported = |detail: String| SourceError::Unsupported {
        source_name: path.clone(),
        detail,
    };

    let device = Device::with_path(&path).map_err(|e| match e.raw_os_error() {
        Some(libc_errno::ENODEV | libc_errno::ENXIO) => SourceError::NotFound(path.clone()),
        _ => device_error(&path, "open", e),
    })?;
    let caps = guarded("VIDIOC_QUERYCAP", || device.query_caps())
        .map_err(|e| device_error(&path, "VIDIOC_QUERYCAP", e))?;
    let flags = caps.capabilities;
    if !flags.contains(CapFlags::VIDEO_CAPTURE) {
        let why = if flags.contains(CapFlags::VIDEO_CAPTURE_MPLANE) {
            "multi-planar capture only (the single-planar API is not offered)".to_string()
        } else {
            format!("not a video capture device (capabilities {flags})")
        };
        return Err(unsupported(format!(
            "{} ({}): {why}",
            caps.card, caps.driver
        )));
    }
    if !flags.contains(CapFlags::STREAMING) {
        return Err(unsupported(format!(
            "{} ({}): no streaming I/O (read() only)",
            caps.card, caps.driver
        )));
    }

    let offered: Vec<[u8; 4]> = guarded("VIDIOC_ENUM_FMT", || device.enum_formats())
        .map_err(|e| device_error(&path, "VIDIOC_ENUM_FMT", e))?
        .iter()
        .map(|d| d.fourcc.repr)
        .collect();
    let format = luma::choose_format(&offered, opts.format).map_err(unsupported)?;

    let current = guarded("VIDIOC_G_FMT", || device.format())
        .map_err(|e| device_error(&path, "VIDIOC_G_FMT", e))?;
    let mut want = Format::new(
        opts.width.unwrap_or(current.width),
        opts.height.unwrap_or(current.height),
        FourCC::new(&format.fourcc()),
    );
    want.field_order = v4l::format::FieldOrder::Progressive;
    if let Some(bpl) = opts.bytes_per_line {
        want.stride = bpl;
    }
    let got = guarded("VIDIOC_S_FMT", || device.set_format(&want))
        .map_err(|e| device_error(&path, "VIDIOC_S_FMT", e))?;
    if got.fourcc.repr != format.fourcc() {
        return Err(unsupported(format!(
            "asked for {format}, the driver set {}",
            fourcc_string(got.fourcc.repr)
        )));
    }
    let layout = FrameLayout::new(
        format,
        got.width as usize,
        got.height as usize,
        got.stride as usize,
        got.size as usize,
    )
    .map_err(|e| unsupported(e.to_string()))?;

    if let Some(fps) = opts.fps {
        // Not every driver can set a rate (ENOTTY, EINVAL): keep its own.
        let _ = guarded("VIDIOC_S_PARM", || {
            device.set_params(&Parameters::with_fps(fps))
        });
    }
    let fps = guarded("VIDIOC_G_PARM", || device.params())
        .ok()
        .and_then(|p| {
            let i = p.interval;
            (i.numerator > 0 && i.denominator > 0)
                .then(|| f64::from(i.denominator) / f64::from(i.numerator))
        });

    let mut stream = MmapStream::with_buffers(&device, Type::VideoCapture, opts.buffers)
        .map_err(|e| device_error(&path, "VIDIOC_REQBUFS/mmap", e))?;
    stream.set_timeout(opts.timeout);

    Ok(V4l2Source {
        stream: Some(stream),
        device,
        path,
        driver: caps.driver,
        card: caps.card,
        layout,
        fps,
        buffers: opts.buffers,
        timeout: opts.timeout,
        latest: opts.latest,
        counter: SequenceCounter::new(),
        error_buffers: 0,
        frames: 0,
        disconnected: None,
    })
}

impl V4l2Source {
    /// The device path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The negotiated format, size, `bytesperline` and `sizeimage`, as the
    /// driver reported them.
    pub fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// The frame rate the driver reports, if it reports one.
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// The driver's and the card's names (`VIDIOC_QUERYCAP`).
    pub fn driver_card(&self) -> (&str, &str) {
        (&self.driver, &self.card)
    }

    /// The underlying `v4l` device, for controls.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Frames delivered so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}

impl V4l2Source {
    /// Whether the driver has another filled buffer ready (poll, no wait).
    fn ready(&self) -> bool {
        /// `POLLIN`.
        const POLLIN: i16 = 0x001;
        self.stream
            .as_ref()
            .is_some_and(|s| s.handle().poll(POLLIN, 0).is_ok_and(|n| n > 0))
    }

    /// Requeue the buffer handed out last, wait for the next filled one
    /// (skipping buffers the driver flags as corrupt) and copy its luma out.
    fn dequeue_one(&mut self) -> Result<Frame, SourceError> {
        loop {
            let Some(stream) = self.stream.as_mut() else {
                return Err(SourceError::Disconnected {
                    source_name: self.path.clone(),
                    detail: "the stream is closed".to_string(),
                });
            };
            let (buf, meta) = match CaptureStream::next(stream) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                    return Err(SourceError::Io {
                        context: format!("{}: no frame within {:?}", self.path, self.timeout),
                        error: e,
                    });
                }
                Err(e) => {
                    let err = device_error(&self.path, "VIDIOC_QBUF/DQBUF", e);
                    if let SourceError::Disconnected { detail, .. } = &err {
                        self.disconnected = Some(detail.clone());
                    }
                    return Err(err);
                }
            };
            let instant_now = Instant::now();
            let mono_now = monotonic_now();
            let flags = u32::from(meta.flags);
            if flags & BUF_FLAG_ERROR != 0 {
                self.error_buffers += 1;
                if self.error_buffers >= MAX_ERROR_BUFFERS {
                    return Err(SourceError::Malformed {
                        source_name: self.path.clone(),
                        detail: format!(
                            "{} buffers in a row flagged V4L2_BUF_FLAG_ERROR",
                            self.error_buffers
                        ),
                    });
                }
                continue;
            }
            self.error_buffers = 0;
            let step = self.counter.observe(meta.sequence);
            let captured = if flags & TIMESTAMP_MASK == TIMESTAMP_MONOTONIC {
                let ts = meta.timestamp;
                u64::try_from(ts.sec)
                    .ok()
                    .zip(u32::try_from(ts.usec).ok().filter(|&us| us < 1_000_000))
                    .and_then(|(s, us)| {
                        monotonic_to_instant(Duration::new(s, us * 1000), mono_now, instant_now)
                    })
                    .unwrap_or(instant_now)
            } else {
                instant_now
            };
            let image = self
                .layout
                .extract_luma(buf, meta.bytesused as usize)
                .map_err(|e| match e {
                    LumaError::WrongSize { expected, got } => SourceError::WrongSize {
                        source_name: self.path.clone(),
                        sequence: step.sequence,
                        expected,
                        got,
                    },
                    LumaError::BadLayout(detail) => SourceError::Unsupported {
                        source_name: self.path.clone(),
                        detail,
                    },
                })?;
            return Ok(Frame {
                image,
                sequence: step.sequence,
                captured,
                name: format!("{}#{}", self.path, step.sequence),
            });
        }
    }
}

impl FrameSource for V4l2Source {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        if let Some(detail) = &self.disconnected {
            return Err(SourceError::Disconnected {
                source_name: self.path.clone(),
                detail: detail.clone(),
            });
        }
        if self.stream.is_none() {
            return Ok(None);
        }
        let mut frame = self.dequeue_one()?;
        if self.latest {
            // Newer frames waiting: take the newest (at most one round of
            // the buffers); the skipped ones show as sequence gaps.
            let mut skipped = 0;
            while skipped < self.buffers && self.ready() {
                frame = self.dequeue_one()?;
                skipped += 1;
            }
        }
        self.frames += 1;
        Ok(Some(frame))
    }

    fn describe(&self) -> String {
        let l = &self.layout;
        let fps = self
            .fps
            .map(|f| format!(", {f:.3} fps"))
            .unwrap_or_default();
        format!(
            "{} ({} {}): {}x{} {}, bytesperline {}, sizeimage {}{fps}, {} mmap buffers{}",
            self.path,
            self.driver,
            self.card,
            l.width,
            l.height,
            l.format,
            l.bytes_per_line,
            l.size_image,
            self.buffers,
            if self.latest { ", newest frame" } else { "" }
        )
    }

    fn dropped(&self) -> u64 {
        self.counter.dropped()
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        if let Some(mut stream) = self.stream.take() {
            match stream.stop() {
                // The stream's own Drop stops it again (a no-op) and frees
                // the buffers; ENODEV is the one error it tolerates.
                Ok(()) => drop(stream),
                Err(e) if e.raw_os_error() == Some(libc_errno::ENODEV) => drop(stream),
                // Its Drop would panic: leak the buffers instead (the
                // kernel frees them when the process exits).
                Err(_) => std::mem::forget(stream),
            }
        }
    }
}

/// The pixel formats a device offers, as four-character codes.
///
/// # Errors
/// As [`open`] for the device itself.
pub fn offered_formats(path: &str) -> Result<Vec<String>, SourceError> {
    let device = Device::with_path(path).map_err(|e| device_error(path, "open", e))?;
    let formats = guarded("VIDIOC_ENUM_FMT", || device.enum_formats())
        .map_err(|e| device_error(path, "VIDIOC_ENUM_FMT", e))?;
    Ok(formats
        .iter()
        .map(|d| {
            let code = fourcc_string(d.fourcc.repr);
            match PixelFormat::from_fourcc(d.fourcc.repr) {
                Some(_) => code,
                None => format!("{code} (not read)"),
            }
        })
        .collect())
}
