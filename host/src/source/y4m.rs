//! YUV4MPEG2 (`.y4m`) video as a frame source: the luma plane of each frame,
//! the chroma planes skipped; and a small writer for tests and tools.
//!
//! The format: one stream header line, `YUV4MPEG2` followed by
//! space-separated tags —
//!
//! | tag | meaning | here |
//! |---|---|---|
//! | `W<int>`, `H<int>` | frame width and height, pixels | required, `1..=`[`pgm::MAX_SIDE`] |
//! | `F<n>:<d>` | frame rate `n/d` per second | optional (`0:0` unknown) |
//! | `I<c>` | interlacing: `p`, `t`, `b`, `m` or `?` | optional, not used |
//! | `A<n>:<d>` | pixel aspect ratio | optional (`0:0` unknown), not used |
//! | `C<name>` | colourspace | optional, default `420` (`420jpeg`); 8-bit only: `420jpeg`, `420paldv`, `420mpeg2`, `420`, `411`, `422`, `444`, `444alpha`, `mono` |
//! | `X<text>` | application data | ignored, like any other letter |
//!
//! then per frame a line `FRAME` (optionally followed by space-separated
//! parameters, ignored) and the planes: luma `W*H` bytes, row-major, then the
//! chroma planes whose size the colourspace fixes.
//!
//! A file that ends at a frame boundary ends the stream. One that ends inside
//! the stream header, a frame header or a frame's planes gives
//! [`SourceError::Truncated`] saying where; a bad tag or a missing `FRAME`
//! gives [`SourceError::Malformed`]; a colourspace other than the 8-bit ones
//! above gives [`SourceError::Unsupported`]. Nothing here panics on any input.

use super::{io_error, Frame, FrameSource, SourceError};
use crate::gray::Gray8;
use crate::pgm;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::path::Path;
use std::time::Instant;

/// The stream header's first word.
pub const MAGIC: &[u8] = b"YUV4MPEG2";

/// Bytes of a frame's luma reserved before reading it; more is allocated
/// only as the data arrives.
const MAX_PREALLOC: usize = 1 << 24;

/// Longest accepted header line (stream or frame), bytes: a guard against a
/// file that is not YUV4MPEG2 at all being read whole in search of a newline.
pub const MAX_HEADER: usize = 4096;

/// The layout of the planes after the luma, from the `C` tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chroma {
    /// 4:2:0, two chroma planes of `ceil(W/2) x ceil(H/2)` (`420jpeg`,
    /// `420paldv`, `420mpeg2`, `420`; the siting differs, the sizes do not).
    C420,
    /// 4:1:1, two planes of `ceil(W/4) x H`.
    C411,
    /// 4:2:2, two planes of `ceil(W/2) x H`.
    C422,
    /// 4:4:4, two planes of `W x H`.
    C444,
    /// 4:4:4 with alpha, three planes of `W x H`.
    C444Alpha,
    /// Luma only.
    Mono,
}

impl Chroma {
    /// The colourspace of a `C` tag value; `None` for one this reader does
    /// not take (high bit depths, unknown names).
    pub fn from_tag(tag: &str) -> Option<Chroma> {
        Some(match tag {
            "420jpeg" | "420paldv" | "420mpeg2" | "420" => Chroma::C420,
            "411" => Chroma::C411,
            "422" => Chroma::C422,
            "444" => Chroma::C444,
            "444alpha" => Chroma::C444Alpha,
            "mono" => Chroma::Mono,
            _ => return None,
        })
    }

    /// The `C` tag value the writer uses.
    pub fn tag(self) -> &'static str {
        match self {
            Chroma::C420 => "420jpeg",
            Chroma::C411 => "411",
            Chroma::C422 => "422",
            Chroma::C444 => "444",
            Chroma::C444Alpha => "444alpha",
            Chroma::Mono => "mono",
        }
    }

    /// Bytes of the planes after the luma for a `width x height` frame.
    pub fn extra_bytes(self, width: usize, height: usize) -> usize {
        let half_w = width.div_ceil(2);
        match self {
            Chroma::C420 => 2 * half_w * height.div_ceil(2),
            Chroma::C411 => 2 * width.div_ceil(4) * height,
            Chroma::C422 => 2 * half_w * height,
            Chroma::C444 => 2 * width * height,
            Chroma::C444Alpha => 3 * width * height,
            Chroma::Mono => 0,
        }
    }
}

/// The parsed stream header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Y4mHeader {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Frame rate as `(numerator, denominator)`, when the header gives one.
    pub fps: Option<(u32, u32)>,
    /// Interlacing letter, when given.
    pub interlace: Option<char>,
    /// Pixel aspect ratio, when given and known.
    pub aspect: Option<(u32, u32)>,
    /// The `C` tag as written (`420jpeg` when absent).
    pub colourspace: String,
    /// The plane layout it means.
    pub chroma: Chroma,
}

impl Y4mHeader {
    /// Parse a stream header line (without its newline); `name` names the
    /// source in errors.
    ///
    /// # Errors
    /// [`SourceError::Malformed`] for a wrong magic word, a bad or missing
    /// `W`/`H`, a bad `F`/`A`/`I` value or non-ASCII text;
    /// [`SourceError::Unsupported`] for a colourspace this reader does not
    /// take.
    pub fn parse(line: &[u8], name: &str) -> Result<Self, SourceError> {
        let bad = |detail: String| SourceError::Malformed {
            source_name: name.to_string(),
            detail,
        };
        if !line.starts_with(MAGIC) || !matches!(line.get(MAGIC.len()), None | Some(b' ')) {
            return Err(bad(format!(
                "not a YUV4MPEG2 file: it starts with {:?}, not \"YUV4MPEG2 \"",
                String::from_utf8_lossy(&line[..line.len().min(16)])
            )));
        }
        let rest = std::str::from_utf8(&line[MAGIC.len()..])
            .ok()
            .filter(|s| s.bytes().all(|b| b.is_ascii_graphic() || b == b' '))
            .ok_or_else(|| bad("the stream header holds non-ASCII or control bytes".into()))?;
        let (mut width, mut height, mut fps, mut interlace, mut aspect, mut colour) =
            (None, None, None, None, None, None);
        for tok in rest.split(' ').filter(|t| !t.is_empty()) {
            let (tag, value) = tok.split_at(1);
            match tag {
                "W" | "H" => {
                    let v: usize = value
                        .parse()
                        .ok()
                        .filter(|v| (1..=pgm::MAX_SIDE).contains(v))
                        .ok_or_else(|| {
                            bad(format!(
                                "tag {tok:?}: the {} must be an integer in 1..={}",
                                if tag == "W" { "width" } else { "height" },
                                pgm::MAX_SIDE
                            ))
                        })?;
                    if tag == "W" {
                        width = Some(v);
                    } else {
                        height = Some(v);
                    }
                }
                "F" => {
                    fps = ratio(value)
                        .ok_or_else(|| bad(format!("tag {tok:?}: the frame rate must be N:D")))?;
                    if matches!(fps, Some((n, d)) if n == 0 || d == 0) {
                        return Err(bad(format!(
                            "tag {tok:?}: a frame rate needs a positive numerator and denominator (or 0:0, unknown)"
                        )));
                    }
                }
                "A" => {
                    aspect = ratio(value)
                        .ok_or_else(|| bad(format!("tag {tok:?}: the pixel aspect must be N:D")))?;
                }
                "I" => {
                    let mut c = value.chars();
                    match (c.next(), c.next()) {
                        (Some(l @ ('p' | 't' | 'b' | 'm' | '?')), None) => interlace = Some(l),
                        _ => {
                            return Err(bad(format!(
                                "tag {tok:?}: interlacing must be one of p, t, b, m, ?"
                            )))
                        }
                    }
                }
                "C" => colour = Some(value.to_string()),
                // X (application data) and letters of later versions.
                _ => {}
            }
        }
        let width = width.ok_or_else(|| bad("the stream header has no W (width) tag".into()))?;
        let height = height.ok_or_else(|| bad("the stream header has no H (height) tag".into()))?;
        let colourspace = colour.unwrap_or_else(|| "420jpeg".to_string());
        let chroma = Chroma::from_tag(&colourspace).ok_or_else(|| SourceError::Unsupported {
            source_name: name.to_string(),
            detail: format!(
                "colourspace C{colourspace}: only the 8-bit ones are read \
                 (420jpeg, 420paldv, 420mpeg2, 420, 411, 422, 444, 444alpha, mono)"
            ),
        })?;
        Ok(Y4mHeader {
            width,
            height,
            fps,
            interlace,
            aspect,
            colourspace,
            chroma,
        })
    }

    /// Bytes of one frame's planes (luma and the rest).
    pub fn frame_bytes(&self) -> usize {
        self.width * self.height + self.chroma.extra_bytes(self.width, self.height)
    }
}

/// `N:D` as `Some(Some((N, D)))`, `0:0` as `Some(None)` (unknown), anything
/// else `None`.
#[allow(clippy::option_option)]
fn ratio(v: &str) -> Option<Option<(u32, u32)>> {
    let (n, d) = v.split_once(':')?;
    let (n, d): (u32, u32) = (n.parse().ok()?, d.parse().ok()?);
    Some(((n, d) != (0, 0)).then_some((n, d)))
}

/// Read up to and without the next `\n`, at most [`MAX_HEADER`] bytes.
/// `Ok((line, true))` when a newline ended it, `(line, false)` at end of file.
fn read_line<R: BufRead>(
    r: &mut R,
    what: &str,
    name: &str,
) -> Result<(Vec<u8>, bool), SourceError> {
    let mut line = Vec::new();
    let limit = (MAX_HEADER + 1) as u64;
    r.by_ref()
        .take(limit)
        .read_until(b'\n', &mut line)
        .map_err(|error| SourceError::Io {
            context: format!("{name}: reading the {what}"),
            error,
        })?;
    if line.last() == Some(&b'\n') {
        line.pop();
        return Ok((line, true));
    }
    if line.len() > MAX_HEADER {
        return Err(SourceError::Malformed {
            source_name: name.to_string(),
            detail: format!("the {what} has no newline within {MAX_HEADER} bytes"),
        });
    }
    Ok((line, false))
}

/// A YUV4MPEG2 stream reader over any buffered input.
#[derive(Debug)]
pub struct Y4mReader<R> {
    input: R,
    header: Y4mHeader,
    name: String,
    frames: u64,
}

impl<R: BufRead> Y4mReader<R> {
    /// Read and parse the stream header; `name` names the source in errors.
    ///
    /// # Errors
    /// [`SourceError::Truncated`] when the input ends before the header's
    /// newline, and the errors of [`Y4mHeader::parse`].
    pub fn new(mut input: R, name: &str) -> Result<Self, SourceError> {
        let (line, complete) = read_line(&mut input, "stream header", name)?;
        if !complete {
            // Say "not YUV4MPEG2" rather than "truncated" for a short file
            // of another kind.
            if !line.is_empty() && !MAGIC.starts_with(&line[..line.len().min(MAGIC.len())]) {
                Y4mHeader::parse(&line, name)?;
            }
            return Err(SourceError::Truncated {
                source_name: name.to_string(),
                detail: if line.is_empty() {
                    "the file is empty: no YUV4MPEG2 stream header".to_string()
                } else {
                    format!(
                        "the stream header ends after {} bytes, without its newline",
                        line.len()
                    )
                },
            });
        }
        let header = Y4mHeader::parse(&line, name)?;
        Ok(Y4mReader {
            input,
            header,
            name: name.to_string(),
            frames: 0,
        })
    }

    /// The stream header.
    pub fn header(&self) -> &Y4mHeader {
        &self.header
    }

    /// Frames read so far.
    pub fn frames_read(&self) -> u64 {
        self.frames
    }

    /// The luma plane of the next frame; `Ok(None)` when the input ends at a
    /// frame boundary.
    ///
    /// # Errors
    /// [`SourceError::Truncated`] when the input ends inside a frame header
    /// or a frame's planes (saying how many bytes of how many arrived),
    /// [`SourceError::Malformed`] when a frame does not start with `FRAME`,
    /// [`SourceError::Io`] when reading fails.
    pub fn read_frame(&mut self) -> Result<Option<Gray8>, SourceError> {
        let k = self.frames;
        let name = self.name.clone();
        let what = format!("header of frame {k}");
        let (line, complete) = read_line(&mut self.input, &what, &name)?;
        if line.is_empty() && !complete {
            return Ok(None);
        }
        let is_frame = line.starts_with(b"FRAME") && matches!(line.get(5), None | Some(b' '));
        if !complete && (is_frame || b"FRAME".starts_with(&line)) {
            return Err(SourceError::Truncated {
                source_name: name,
                detail: format!("the file ends inside the header of frame {k}"),
            });
        }
        if !is_frame {
            return Err(SourceError::Malformed {
                source_name: name,
                detail: format!(
                    "frame {k} does not start with FRAME (found {:?})",
                    String::from_utf8_lossy(&line[..line.len().min(16)])
                ),
            });
        }
        let (w, h) = (self.header.width, self.header.height);
        let io = |error| SourceError::Io {
            context: format!("{name}: reading frame {k}"),
            error,
        };
        // Grow with the data that arrives: a header promising a huge frame
        // in a short file allocates no more than the file holds.
        let luma = w * h;
        let mut data = Vec::with_capacity(luma.min(MAX_PREALLOC));
        let got = self
            .input
            .by_ref()
            .take(luma as u64)
            .read_to_end(&mut data)
            .map_err(io)?;
        let total = self.header.frame_bytes();
        if got < luma {
            return Err(SourceError::Truncated {
                source_name: name.clone(),
                detail: format!(
                    "frame {k} ends after {got} of its {total} bytes (in the luma plane of {w}x{h})"
                ),
            });
        }
        let extra = self.header.chroma.extra_bytes(w, h) as u64;
        let skipped =
            io::copy(&mut self.input.by_ref().take(extra), &mut io::sink()).map_err(io)?;
        if skipped < extra {
            return Err(SourceError::Truncated {
                source_name: name.clone(),
                detail: format!(
                    "frame {k} ends after {} of its {total} bytes (in the chroma planes)",
                    luma + skipped as usize
                ),
            });
        }
        self.frames += 1;
        Ok(Some(Gray8 {
            width: w,
            height: h,
            data,
        }))
    }
}

/// A `.y4m` file as a [`FrameSource`]: frame `k` is named `PATH#k`.
#[derive(Debug)]
pub struct Y4mSource {
    reader: Y4mReader<BufReader<File>>,
    path: String,
}

impl Y4mSource {
    /// Open a `.y4m` file and read its stream header.
    ///
    /// # Errors
    /// [`SourceError::NotFound`] when the file does not exist,
    /// [`SourceError::Io`] when it cannot be opened, and the errors of
    /// [`Y4mReader::new`].
    pub fn open(path: &Path) -> Result<Self, SourceError> {
        let file = File::open(path).map_err(|e| io_error(path, e))?;
        let name = path.display().to_string();
        let reader = Y4mReader::new(BufReader::with_capacity(1 << 16, file), &name)?;
        Ok(Y4mSource { reader, path: name })
    }

    /// The stream header.
    pub fn header(&self) -> &Y4mHeader {
        self.reader.header()
    }
}

impl FrameSource for Y4mSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let sequence = self.reader.frames_read();
        Ok(self.reader.read_frame()?.map(|image| Frame {
            image,
            sequence,
            captured: Instant::now(),
            name: format!("{}#{sequence}", self.path),
        }))
    }

    fn describe(&self) -> String {
        let h = self.reader.header();
        let fps = h.fps.map_or(String::new(), |(n, d)| {
            format!(", {:.3} fps", f64::from(n) / f64::from(d))
        });
        format!(
            "{}: YUV4MPEG2 {}x{} C{}{fps}",
            self.path, h.width, h.height, h.colourspace
        )
    }
}

/// Writes a YUV4MPEG2 stream of greyscale frames (chroma planes neutral, 128).
#[derive(Debug)]
pub struct Y4mWriter<W: Write> {
    out: W,
    width: usize,
    height: usize,
    chroma: Chroma,
}

impl<W: Write> Y4mWriter<W> {
    /// Write the stream header: `width x height`, `fps` as `(n, d)`,
    /// progressive, square pixels, colourspace `chroma`.
    ///
    /// # Errors
    /// The output's write error.
    pub fn new(
        mut out: W,
        width: usize,
        height: usize,
        fps: (u32, u32),
        chroma: Chroma,
    ) -> io::Result<Self> {
        writeln!(
            out,
            "YUV4MPEG2 W{width} H{height} F{}:{} Ip A1:1 C{}",
            fps.0,
            fps.1,
            chroma.tag()
        )?;
        Ok(Y4mWriter {
            out,
            width,
            height,
            chroma,
        })
    }

    /// Append one frame.
    ///
    /// # Errors
    /// [`io::ErrorKind::InvalidInput`] when the image is not `width x height`,
    /// and the output's write error.
    pub fn write_frame(&mut self, img: &Gray8) -> io::Result<()> {
        if (img.width, img.height) != (self.width, self.height)
            || img.data.len() != img.width * img.height
        {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "frame is {}x{}, the stream's are {}x{}",
                    img.width, img.height, self.width, self.height
                ),
            ));
        }
        self.out.write_all(b"FRAME\n")?;
        self.out.write_all(&img.data)?;
        let extra = self.chroma.extra_bytes(self.width, self.height);
        self.out.write_all(&vec![128u8; extra])
    }

    /// Flush and hand back the output.
    ///
    /// # Errors
    /// The output's flush error.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Encode frames as a complete YUV4MPEG2 stream in memory.
///
/// # Errors
/// [`io::ErrorKind::InvalidInput`] when a frame's size is not the first's.
pub fn encode(frames: &[Gray8], fps: (u32, u32), chroma: Chroma) -> io::Result<Vec<u8>> {
    let (w, h) = frames.first().map_or((1, 1), |f| (f.width, f.height));
    let mut wr = Y4mWriter::new(Vec::new(), w, h, fps, chroma)?;
    for f in frames {
        wr.write_frame(f)?;
    }
    wr.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(w: usize, h: usize, n: usize) -> Vec<Gray8> {
        (0..n)
            .map(|k| Gray8 {
                width: w,
                height: h,
                data: (0..w * h).map(|i| ((i * 7 + k * 31) % 256) as u8).collect(),
            })
            .collect()
    }

    fn read_all(bytes: &[u8]) -> Result<Vec<Gray8>, SourceError> {
        let mut r = Y4mReader::new(bytes, "t.y4m")?;
        let mut out = Vec::new();
        while let Some(f) = r.read_frame()? {
            out.push(f);
        }
        Ok(out)
    }

    #[test]
    fn round_trip_every_colourspace_odd_sizes() {
        for chroma in [
            Chroma::C420,
            Chroma::C411,
            Chroma::C422,
            Chroma::C444,
            Chroma::C444Alpha,
            Chroma::Mono,
        ] {
            for (w, h) in [(1, 1), (3, 5), (7, 2)] {
                let f = frames(w, h, 3);
                let bytes = encode(&f, (30, 1), chroma).unwrap();
                let back = read_all(&bytes).unwrap();
                assert_eq!(back, f, "{chroma:?} {w}x{h}");
            }
        }
        // 3x5 in 4:2:0: two 2x3 chroma planes.
        assert_eq!(Chroma::C420.extra_bytes(3, 5), 12);
        assert_eq!(Chroma::C411.extra_bytes(5, 2), 8);
    }

    #[test]
    fn header_tags_defaults_and_frame_params() {
        let h = Y4mHeader::parse(
            b"YUV4MPEG2 W640 H480 F30000:1001 It A0:0 XYSCSS=420JPEG",
            "a",
        )
        .unwrap();
        assert_eq!((h.width, h.height), (640, 480));
        assert_eq!(h.fps, Some((30000, 1001)));
        assert_eq!(h.interlace, Some('t'));
        assert_eq!(h.aspect, None);
        assert_eq!(
            (h.colourspace.as_str(), h.chroma),
            ("420jpeg", Chroma::C420)
        );
        assert_eq!(h.frame_bytes(), 640 * 480 * 3 / 2);
        // Frame parameters after FRAME are accepted and ignored.
        let mut b = b"YUV4MPEG2 W2 H1 Cmono\nFRAME Ixyz XFOO=1\n\x01\x02FRAME\n\x03\x04".to_vec();
        let f = read_all(&b).unwrap();
        assert_eq!(
            (f[0].data.clone(), f[1].data.clone()),
            (vec![1, 2], vec![3, 4])
        );
        // Largest side accepted, one more refused.
        b = format!("YUV4MPEG2 W{} H1 Cmono\n", pgm::MAX_SIDE).into_bytes();
        assert!(read_all(&b).unwrap().is_empty());
        b = format!("YUV4MPEG2 W{} H1 Cmono\n", pgm::MAX_SIDE + 1).into_bytes();
        assert!(read_all(&b).unwrap_err().to_string().contains("width"));
    }

    #[test]
    fn truncations_say_where() {
        let full = encode(&frames(4, 2, 2), (25, 1), Chroma::C420).unwrap();
        let one = 6 + 8 + 4; // FRAME\n, luma, two 2x1 chroma planes
        let header = full.len() - 2 * one;
        for (cut, want) in [
            (0, "empty"),
            (5, "stream header ends after 5 bytes"),
            (header + 3, "inside the header of frame 0"),
            (
                header + 6 + 5,
                "frame 0 ends after 5 of its 12 bytes (in the luma",
            ),
            (
                header + 6 + 9,
                "frame 0 ends after 9 of its 12 bytes (in the chroma",
            ),
            (header + one + 7, "frame 1 ends after 1 of its 12"),
        ] {
            let e = read_all(&full[..cut]).unwrap_err();
            assert!(matches!(e, SourceError::Truncated { .. }), "{cut}: {e}");
            let msg = e.to_string();
            assert!(msg.contains("t.y4m") && msg.contains(want), "{cut}: {msg}");
        }
        // The largest frame the header allows, in a short file: an error,
        // not a gigabyte allocated up front.
        let mut huge = format!("YUV4MPEG2 W{0} H{0} C444\nFRAME\n", pgm::MAX_SIDE).into_bytes();
        huge.extend_from_slice(&[7; 10]);
        let msg = read_all(&huge).unwrap_err().to_string();
        assert!(
            msg.contains("frame 0 ends after 10 of its 3221225472 bytes"),
            "{msg}"
        );
        // At a frame boundary the stream just ends.
        assert_eq!(read_all(&full[..header + one]).unwrap().len(), 1);
        assert_eq!(read_all(&full[..header]).unwrap().len(), 0);
    }

    #[test]
    fn malformed_and_unsupported_headers() {
        for (bytes, want) in [
            (&b"YUV4MPEG W2 H2\n"[..], "not a YUV4MPEG2"),
            (&b"P5\n2 2\n255\n0000"[..], "not a YUV4MPEG2"),
            (&b"YUV4MPEG2W2 H2\n"[..], "not a YUV4MPEG2"),
            (&b"YUV4MPEG2 H2\n"[..], "no W"),
            (&b"YUV4MPEG2 W2\n"[..], "no H"),
            (&b"YUV4MPEG2 W0 H2\n"[..], "width"),
            (&b"YUV4MPEG2 W-3 H2\n"[..], "width"),
            (&b"YUV4MPEG2 W2 Hx\n"[..], "height"),
            (&b"YUV4MPEG2 W99999999999999999999999 H2\n"[..], "width"),
            (&b"YUV4MPEG2 W2 H2 F30\n"[..], "frame rate"),
            (&b"YUV4MPEG2 W2 H2 F30:0\n"[..], "frame rate"),
            (&b"YUV4MPEG2 W2 H2 Ix\n"[..], "interlacing"),
            (&b"YUV4MPEG2 W2 H2 A1\n"[..], "aspect"),
            (&b"YUV4MPEG2 W2 H2 \xff\n"[..], "non-ASCII"),
            (
                &b"YUV4MPEG2 W2 H1 Cmono\nFRAMES\n00"[..],
                "does not start with FRAME",
            ),
            (
                &b"YUV4MPEG2 W2 H1 Cmono\nFRAME\n00junk"[..],
                "frame 1 does not start",
            ),
        ] {
            let e = read_all(bytes).unwrap_err();
            assert!(matches!(e, SourceError::Malformed { .. }), "{e}");
            assert!(e.to_string().contains(want), "{want}: {e}");
        }
        for c in ["420p10", "444p16", "mono16", "yuyv", ""] {
            let line = format!("YUV4MPEG2 W2 H2 C{c}\n");
            let e = read_all(line.as_bytes()).unwrap_err();
            assert!(matches!(e, SourceError::Unsupported { .. }), "{e}");
            assert!(e.to_string().contains(&format!("C{c}:")), "{e}");
        }
        // A header line without end is refused after MAX_HEADER bytes.
        let mut long = b"YUV4MPEG2 W2 H2 X".to_vec();
        long.resize(MAX_HEADER + 10, b'a');
        long.push(b'\n');
        assert!(read_all(&long)
            .unwrap_err()
            .to_string()
            .contains("no newline"));
    }

    #[test]
    fn writer_refuses_a_frame_of_another_size() {
        let mut w = Y4mWriter::new(Vec::new(), 2, 2, (1, 1), Chroma::Mono).unwrap();
        let e = w.write_frame(&Gray8::filled(3, 2, 0)).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
    }
}
