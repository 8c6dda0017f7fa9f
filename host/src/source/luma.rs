//! Pixel formats a camera may deliver and how to take their luma: the pure
//! part of the V4L2 source, compiled without the `v4l2` feature so that the
//! default `cargo test` covers it.
//!
//! A V4L2 driver reports, for the format it agreed to, the width and height,
//! `bytesperline` (the stride of the first plane, often larger than the
//! width asks for: drivers pad rows to their DMA alignment) and `sizeimage`
//! (the buffer size of one frame). [`FrameLayout`] holds those numbers,
//! checks them ([`FrameLayout::new`]) and copies the luma of one buffer into
//! a tightly packed [`Gray8`] row by row with the driver's stride
//! ([`FrameLayout::extract_luma`]). Only the luma is read:
//!
//! - `GREY`: every byte.
//! - packed 4:2:2 (`YUYV`, `YVYU`, `UYVY`, `VYUY`): every second byte, from
//!   byte 0 of a row for `Y...` orders and from byte 1 for `UYVY`/`VYUY`.
//! - planar and semi-planar (`NV12`, `NV21`, `NV16`, `NV61`, `NV24`, `NV42`,
//!   `YU12`, `YV12`, `422P`), in the single-buffer layout: the luma plane
//!   first, `height` rows of `bytesperline` bytes; the chroma planes after it
//!   are only counted, to tell a short frame from a whole one.

use crate::gray::Gray8;
use std::fmt;
use std::str::FromStr;

/// An 8-bit pixel format whose luma this program can read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// `GREY`: 8-bit luma only.
    Grey,
    /// `YUYV`: packed 4:2:2, Y0 U Y1 V.
    Yuyv,
    /// `YVYU`: packed 4:2:2, Y0 V Y1 U.
    Yvyu,
    /// `UYVY`: packed 4:2:2, U Y0 V Y1.
    Uyvy,
    /// `VYUY`: packed 4:2:2, V Y0 U Y1.
    Vyuy,
    /// `NV12`: luma plane, then interleaved CbCr at half width and height.
    Nv12,
    /// `NV21`: luma plane, then interleaved CrCb at half width and height.
    Nv21,
    /// `NV16`: luma plane, then interleaved CbCr at half width, full height.
    Nv16,
    /// `NV61`: luma plane, then interleaved CrCb at half width, full height.
    Nv61,
    /// `NV24`: luma plane, then interleaved CbCr at full resolution.
    Nv24,
    /// `NV42`: luma plane, then interleaved CrCb at full resolution.
    Nv42,
    /// `YU12` (I420): luma, Cb, Cr planes, chroma at half width and height.
    Yu12,
    /// `YV12`: luma, Cr, Cb planes, chroma at half width and height.
    Yv12,
    /// `422P`: luma, Cb, Cr planes, chroma at half width, full height.
    Yuv422p,
}

/// Where the luma samples sit in a row of the first plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LumaLayout {
    /// One luma byte per pixel, contiguous (GREY and the planar formats).
    Plane,
    /// Packed 4:2:2: two bytes per pixel, the luma at byte `2 * x + phase`.
    Packed {
        /// 0 for `YUYV`/`YVYU`, 1 for `UYVY`/`VYUY`.
        phase: usize,
    },
}

impl PixelFormat {
    /// Every format, in the order the automatic choice prefers them: GREY
    /// (no chroma to skip), then the planar formats (contiguous luma, least
    /// bandwidth), then packed 4:2:2.
    pub const PREFERENCE: [PixelFormat; 14] = [
        PixelFormat::Grey,
        PixelFormat::Nv12,
        PixelFormat::Nv21,
        PixelFormat::Yu12,
        PixelFormat::Yv12,
        PixelFormat::Nv16,
        PixelFormat::Nv61,
        PixelFormat::Yuv422p,
        PixelFormat::Nv24,
        PixelFormat::Nv42,
        PixelFormat::Yuyv,
        PixelFormat::Yvyu,
        PixelFormat::Uyvy,
        PixelFormat::Vyuy,
    ];

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Grey => *b"GREY",
            PixelFormat::Yuyv => *b"YUYV",
            PixelFormat::Yvyu => *b"YVYU",
            PixelFormat::Uyvy => *b"UYVY",
            PixelFormat::Vyuy => *b"VYUY",
            PixelFormat::Nv12 => *b"NV12",
            PixelFormat::Nv21 => *b"NV21",
            PixelFormat::Nv16 => *b"NV16",
            PixelFormat::Nv61 => *b"NV61",
            PixelFormat::Nv24 => *b"NV24",
            PixelFormat::Nv42 => *b"NV42",
            PixelFormat::Yu12 => *b"YU12",
            PixelFormat::Yv12 => *b"YV12",
            PixelFormat::Yuv422p => *b"422P",
        }
    }

    /// The format with this four-character code, if this program reads it.
    pub fn from_fourcc(code: [u8; 4]) -> Option<PixelFormat> {
        PixelFormat::PREFERENCE
            .into_iter()
            .find(|f| f.fourcc() == code)
    }

    /// Where the luma is in a row of the first plane.
    pub fn luma_layout(self) -> LumaLayout {
        match self {
            PixelFormat::Yuyv | PixelFormat::Yvyu => LumaLayout::Packed { phase: 0 },
            PixelFormat::Uyvy | PixelFormat::Vyuy => LumaLayout::Packed { phase: 1 },
            _ => LumaLayout::Plane,
        }
    }

    /// Bytes per pixel in the first plane (1, or 2 for packed 4:2:2).
    pub fn first_plane_bytes_per_pixel(self) -> usize {
        match self.luma_layout() {
            LumaLayout::Plane => 1,
            LumaLayout::Packed { .. } => 2,
        }
    }

    /// Whether the width must be even (packed 4:2:2 carries pixel pairs).
    fn needs_even_width(self) -> bool {
        matches!(self.luma_layout(), LumaLayout::Packed { .. })
    }

    /// Bytes of a whole frame in the single-buffer layout with a first-plane
    /// stride of `bpl`: the luma plane plus the chroma planes after it
    /// (whose stride follows the luma stride as the V4L2 formats define it).
    /// `None` on overflow.
    pub fn frame_bytes(self, bpl: usize, height: usize) -> Option<usize> {
        let luma = bpl.checked_mul(height)?;
        let half_h = height.div_ceil(2);
        let chroma = match self {
            PixelFormat::Grey
            | PixelFormat::Yuyv
            | PixelFormat::Yvyu
            | PixelFormat::Uyvy
            | PixelFormat::Vyuy => 0,
            // One interleaved plane, the luma stride, half the rows.
            PixelFormat::Nv12 | PixelFormat::Nv21 => bpl.checked_mul(half_h)?,
            // One interleaved plane, the luma stride, all rows.
            PixelFormat::Nv16 | PixelFormat::Nv61 => luma,
            // One interleaved plane, twice the luma stride, all rows.
            PixelFormat::Nv24 | PixelFormat::Nv42 => luma.checked_mul(2)?,
            // Two planes of half the stride and half the rows.
            PixelFormat::Yu12 | PixelFormat::Yv12 => {
                (bpl / 2).checked_mul(half_h)?.checked_mul(2)?
            }
            // Two planes of half the stride, all rows.
            PixelFormat::Yuv422p => (bpl / 2).checked_mul(height)?.checked_mul(2)?,
        };
        luma.checked_add(chroma)
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&fourcc_string(self.fourcc()))
    }
}

/// A four-character code as text, non-printable bytes as `?`.
pub fn fourcc_string(code: [u8; 4]) -> String {
    code.iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                char::from(b)
            } else {
                '?'
            }
        })
        .collect()
}

/// The error of [`PixelFormat::from_str`]: a name that is no format this
/// program reads.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown pixel format {0:?} (known: GREY, YUYV, YVYU, UYVY, VYUY, NV12, NV21, NV16, NV61, NV24, NV42, YU12, YV12, 422P)")]
pub struct UnknownFormat(pub String);

impl FromStr for PixelFormat {
    type Err = UnknownFormat;

    /// A four-character code, case-insensitive, or one of the aliases
    /// `GRAY`/`Y8`/`Y800` (GREY), `I420`/`YUV420` (YU12), `YVU420` (YV12),
    /// `YUV422P` (422P).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let upper = s.trim().to_ascii_uppercase();
        let alias = match upper.as_str() {
            "GRAY" | "Y8" | "Y800" => Some(PixelFormat::Grey),
            "I420" | "YUV420" => Some(PixelFormat::Yu12),
            "YVU420" => Some(PixelFormat::Yv12),
            "YUV422P" => Some(PixelFormat::Yuv422p),
            _ => None,
        };
        if let Some(f) = alias {
            return Ok(f);
        }
        let bytes = upper.as_bytes();
        if bytes.len() == 4 {
            if let Some(f) = PixelFormat::from_fourcc([bytes[0], bytes[1], bytes[2], bytes[3]]) {
                return Ok(f);
            }
        }
        Err(UnknownFormat(s.to_string()))
    }
}

/// Choose the format to ask the driver for among the four-character codes
/// it offers (in its enumeration order): `requested` if given and offered,
/// otherwise the first of [`PixelFormat::PREFERENCE`] that is offered.
///
/// # Errors
/// A message naming what was asked for and what the driver offers.
pub fn choose_format(
    offered: &[[u8; 4]],
    requested: Option<PixelFormat>,
) -> Result<PixelFormat, String> {
    let offered_list = || {
        if offered.is_empty() {
            "none".to_string()
        } else {
            offered
                .iter()
                .map(|&c| fourcc_string(c))
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    match requested {
        Some(f) if offered.contains(&f.fourcc()) => Ok(f),
        Some(f) => Err(format!(
            "{f} requested, the driver offers {}",
            offered_list()
        )),
        None => PixelFormat::PREFERENCE
            .into_iter()
            .find(|f| offered.contains(&f.fourcc()))
            .ok_or_else(|| {
                format!(
                    "no GREY or 8-bit YUV format: the driver offers {}",
                    offered_list()
                )
            }),
    }
}

/// Why a frame layout or one frame's buffer cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LumaError {
    /// The negotiated format itself is unusable (a zero size, a stride
    /// shorter than a row, an odd width for 4:2:2, a buffer size smaller than
    /// the luma plane).
    #[error("{0}")]
    BadLayout(String),
    /// This frame carries fewer bytes than the format needs.
    #[error("frame is {got} bytes, expected {expected}")]
    WrongSize {
        /// Bytes the format needs.
        expected: usize,
        /// Bytes the frame holds.
        got: usize,
    },
}

/// The geometry of the frames a driver agreed to deliver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// The pixel format.
    pub format: PixelFormat,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes from the start of one row of the first plane to the next, as
    /// the driver reports it (at least a row's worth of bytes).
    pub bytes_per_line: usize,
    /// The buffer size of one frame the driver reports.
    pub size_image: usize,
}

impl FrameLayout {
    /// Check the driver's numbers.
    ///
    /// # Errors
    /// [`LumaError::BadLayout`] when the width or height is 0, the width is
    /// odd for a packed 4:2:2 format, `bytesperline` is shorter than a row,
    /// or `sizeimage` cannot hold the luma plane.
    pub fn new(
        format: PixelFormat,
        width: usize,
        height: usize,
        bytes_per_line: usize,
        size_image: usize,
    ) -> Result<FrameLayout, LumaError> {
        let bad = |m: String| Err(LumaError::BadLayout(m));
        if width == 0 || height == 0 {
            return bad(format!("{format} frame size {width}x{height}"));
        }
        if format.needs_even_width() && width % 2 != 0 {
            return bad(format!("{format} needs an even width, got {width}"));
        }
        let Some(row) = width.checked_mul(format.first_plane_bytes_per_pixel()) else {
            return bad(format!("{format} width {width} overflows"));
        };
        if bytes_per_line < row {
            return bad(format!(
                "{format} {width}x{height}: bytesperline {bytes_per_line} is shorter than a row ({row} bytes)"
            ));
        }
        let layout = FrameLayout {
            format,
            width,
            height,
            bytes_per_line,
            size_image,
        };
        let Some(luma) = layout.luma_bytes() else {
            return bad(format!("{format} {width}x{height} overflows"));
        };
        if size_image < luma {
            return bad(format!(
                "{format} {width}x{height}, bytesperline {bytes_per_line}: sizeimage {size_image} cannot hold the luma plane ({luma} bytes)"
            ));
        }
        Ok(layout)
    }

    /// Bytes from the start of the buffer to the end of the last luma
    /// sample: `bytes_per_line * (height - 1)` plus one row.
    fn luma_bytes(&self) -> Option<usize> {
        let row = self.width * self.format.first_plane_bytes_per_pixel();
        self.bytes_per_line
            .checked_mul(self.height - 1)?
            .checked_add(row)
    }

    /// The bytes a whole frame needs: what the format takes with this
    /// stride ([`PixelFormat::frame_bytes`]), but no more than the
    /// `sizeimage` the driver reports (some drivers pack the chroma tighter
    /// than the luma stride suggests) and never less than the luma plane.
    pub fn needed_bytes(&self) -> usize {
        let luma = self.luma_bytes().unwrap_or(usize::MAX);
        let frame = self
            .format
            .frame_bytes(self.bytes_per_line, self.height)
            .unwrap_or(usize::MAX);
        frame.min(self.size_image).max(luma)
    }

    /// Check that a dequeued buffer of which the driver says `bytes_used`
    /// bytes are filled (and `buf.len()` are mapped) holds a whole frame.
    ///
    /// # Errors
    /// [`LumaError::WrongSize`] when either is less than
    /// [`needed_bytes`](Self::needed_bytes).
    pub fn check_size(&self, buf_len: usize, bytes_used: usize) -> Result<(), LumaError> {
        let expected = self.needed_bytes();
        let got = bytes_used.min(buf_len);
        if got < expected {
            Err(LumaError::WrongSize { expected, got })
        } else {
            Ok(())
        }
    }

    /// Copy the luma of one frame into a tightly packed image, row by row
    /// with the driver's stride.
    ///
    /// # Errors
    /// [`LumaError::WrongSize`] as [`check_size`](Self::check_size).
    pub fn extract_luma(&self, buf: &[u8], bytes_used: usize) -> Result<Gray8, LumaError> {
        self.check_size(buf.len(), bytes_used)?;
        let mut data = Vec::with_capacity(self.width * self.height);
        let row_len = self.width * self.format.first_plane_bytes_per_pixel();
        for y in 0..self.height {
            let start = y * self.bytes_per_line;
            // In bounds: check_size saw at least luma_bytes() bytes.
            let Some(row) = buf.get(start..start + row_len) else {
                return Err(LumaError::WrongSize {
                    expected: start + row_len,
                    got: buf.len(),
                });
            };
            match self.format.luma_layout() {
                LumaLayout::Plane => data.extend_from_slice(row),
                LumaLayout::Packed { phase } => {
                    data.extend(row.iter().skip(phase).step_by(2).copied());
                }
            }
        }
        Ok(Gray8 {
            width: self.width,
            height: self.height,
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame buffer in `format` whose luma at `(x, y)` is `luma(x, y)`, with
    /// the first-plane stride `bpl`, stride padding and chroma filled with
    /// values no luma takes (0xEE padding, 0x80.. chroma) so a wrong phase or
    /// stride shows.
    fn encode(
        format: PixelFormat,
        w: usize,
        h: usize,
        bpl: usize,
        luma: impl Fn(usize, usize) -> u8,
    ) -> Vec<u8> {
        let total = format.frame_bytes(bpl, h).unwrap();
        let mut buf = vec![0xEE; total];
        for y in 0..h {
            for x in 0..w {
                let row = &mut buf[y * bpl..];
                match format.luma_layout() {
                    LumaLayout::Plane => row[x] = luma(x, y),
                    LumaLayout::Packed { phase } => {
                        row[2 * x + phase] = luma(x, y);
                        row[2 * x + 1 - phase] = 0x80 + (x % 2) as u8;
                    }
                }
            }
        }
        for b in &mut buf[bpl * h..] {
            *b = 0x81;
        }
        buf
    }

    fn pattern(x: usize, y: usize) -> u8 {
        ((x * 7 + y * 13) % 120) as u8
    }

    #[test]
    fn every_format_with_and_without_stride_padding() {
        for format in PixelFormat::PREFERENCE {
            for (w, h) in [(2, 1), (6, 4), (64, 3), (320, 9)] {
                let row = w * format.first_plane_bytes_per_pixel();
                for pad in [0, 1, 32, 64] {
                    let bpl = row + pad;
                    let size = format.frame_bytes(bpl, h).unwrap();
                    let buf = encode(format, w, h, bpl, pattern);
                    let layout = FrameLayout::new(format, w, h, bpl, size).unwrap();
                    let img = layout.extract_luma(&buf, buf.len()).unwrap();
                    assert_eq!((img.width, img.height), (w, h));
                    for y in 0..h {
                        for x in 0..w {
                            assert_eq!(
                                img.data[y * w + x],
                                pattern(x, y),
                                "{format} {w}x{h} bpl {bpl} at ({x}, {y})"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn packed_phase() {
        // Y0 U Y1 V against U Y0 V Y1.
        let yuyv = [10, 200, 20, 210, 30, 220, 40, 230];
        let l = FrameLayout::new(PixelFormat::Yuyv, 4, 1, 8, 8).unwrap();
        assert_eq!(l.extract_luma(&yuyv, 8).unwrap().data, [10, 20, 30, 40]);
        let l = FrameLayout::new(PixelFormat::Uyvy, 4, 1, 8, 8).unwrap();
        assert_eq!(l.extract_luma(&yuyv, 8).unwrap().data, [200, 210, 220, 230]);
    }

    #[test]
    fn short_frames_are_wrong_size() {
        let (w, h, bpl) = (640, 480, 704);
        for format in [PixelFormat::Grey, PixelFormat::Nv12, PixelFormat::Yuyv] {
            let bpl = bpl * format.first_plane_bytes_per_pixel();
            let size = format.frame_bytes(bpl, h).unwrap();
            let layout = FrameLayout::new(format, w, h, bpl, size).unwrap();
            assert_eq!(layout.needed_bytes(), size);
            let buf = vec![0u8; size];
            assert!(layout.extract_luma(&buf, size).is_ok());
            // bytesused one short.
            assert_eq!(
                layout.extract_luma(&buf, size - 1),
                Err(LumaError::WrongSize {
                    expected: size,
                    got: size - 1
                })
            );
            // A mapped buffer shorter than bytesused claims.
            assert_eq!(
                layout.extract_luma(&buf[..size / 2], size),
                Err(LumaError::WrongSize {
                    expected: size,
                    got: size / 2
                })
            );
            // An empty buffer.
            assert!(matches!(
                layout.extract_luma(&buf, 0),
                Err(LumaError::WrongSize { got: 0, .. })
            ));
        }
    }

    #[test]
    fn needed_bytes_follow_sizeimage_but_cover_the_luma() {
        // A driver that packs NV12 chroma tighter than bpl * h / 2.
        let l = FrameLayout::new(PixelFormat::Nv12, 640, 480, 768, 768 * 480 + 640 * 240).unwrap();
        assert_eq!(l.needed_bytes(), 768 * 480 + 640 * 240);
        // Larger sizeimage than the format needs (page rounding): the format's size.
        let l = FrameLayout::new(PixelFormat::Grey, 640, 480, 640, 4096 * 76).unwrap();
        assert_eq!(l.needed_bytes(), 640 * 480);
        // The last luma row need not be padded.
        let l = FrameLayout::new(PixelFormat::Grey, 640, 2, 700, 1340).unwrap();
        assert_eq!(l.needed_bytes(), 1340);
    }

    #[test]
    fn bad_layouts() {
        use PixelFormat::*;
        let bad = |r: Result<FrameLayout, LumaError>| matches!(r, Err(LumaError::BadLayout(_)));
        assert!(bad(FrameLayout::new(Grey, 0, 480, 640, 640 * 480)));
        assert!(bad(FrameLayout::new(Grey, 640, 0, 640, 0)));
        assert!(bad(FrameLayout::new(Grey, 640, 480, 639, 640 * 480)));
        assert!(bad(FrameLayout::new(Yuyv, 640, 480, 640, 640 * 480)));
        assert!(bad(FrameLayout::new(Yuyv, 641, 480, 1282, 1282 * 480)));
        assert!(bad(FrameLayout::new(Grey, 640, 480, 640, 640 * 479)));
        assert!(bad(FrameLayout::new(
            Grey,
            usize::MAX,
            2,
            usize::MAX,
            usize::MAX
        )));
        assert!(bad(FrameLayout::new(Grey, 8, usize::MAX, 8, usize::MAX)));
        assert!(FrameLayout::new(Yuyv, 640, 480, 1280, 1280 * 480).is_ok());
    }

    #[test]
    fn format_choice() {
        use PixelFormat::*;
        let vivid_like = [*b"YUYV", *b"UYVY", *b"NV12", *b"GREY", *b"RGB3"];
        assert_eq!(choose_format(&vivid_like, None), Ok(Grey));
        assert_eq!(choose_format(&vivid_like, Some(Yuyv)), Ok(Yuyv));
        assert_eq!(choose_format(&[*b"MJPG", *b"YUYV"], None), Ok(Yuyv));
        assert_eq!(choose_format(&[*b"UYVY", *b"NV12"], None), Ok(Nv12));
        let e = choose_format(&[*b"MJPG", *b"RGB3"], None).unwrap_err();
        assert!(e.contains("MJPG, RGB3"), "{e}");
        let e = choose_format(&[*b"MJPG"], Some(Grey)).unwrap_err();
        assert!(e.contains("GREY requested") && e.contains("MJPG"), "{e}");
        assert!(choose_format(&[], None).unwrap_err().contains("none"));
    }

    #[test]
    fn names() {
        for f in PixelFormat::PREFERENCE {
            assert_eq!(f.to_string().parse::<PixelFormat>(), Ok(f));
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!("grey".parse(), Ok(PixelFormat::Grey));
        assert_eq!("Y8".parse(), Ok(PixelFormat::Grey));
        assert_eq!("i420".parse(), Ok(PixelFormat::Yu12));
        assert!("MJPG".parse::<PixelFormat>().is_err());
        assert!("".parse::<PixelFormat>().is_err());
        assert_eq!(fourcc_string([b'A', 0, b'B', 0xff]), "A?B?");
    }
}
