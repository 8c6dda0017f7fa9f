//! Binary PGM (`P5`, maxval 255) reading and writing, with errors that say what
//! is wrong with which file.

use crate::gray::Gray8;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a PGM could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PgmError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The header is not a binary 8-bit PGM header.
    #[error("{path}: not a binary PGM (P5) image: {why}")]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        why: String,
    },
    /// Fewer pixel bytes than the header promises.
    #[error(
        "{path}: truncated: header says {width}x{height} = {want} bytes of pixels, file has {have}"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Declared width.
        width: usize,
        /// Declared height.
        height: usize,
        /// Bytes needed.
        want: usize,
        /// Bytes present.
        have: usize,
    },
}

/// Largest accepted side, a guard against absurd headers allocating gigabytes.
pub const MAX_SIDE: usize = 1 << 15;

/// Parse a binary PGM from memory; `path` only names the source in errors.
///
/// # Errors
/// [`PgmError::BadHeader`] for anything but `P5` with maxval 255 and sane sizes,
/// [`PgmError::Truncated`] when the pixel data is short.
pub fn parse(bytes: &[u8], path: &Path) -> Result<Gray8, PgmError> {
    let bad = |why: &str| PgmError::BadHeader {
        path: path.to_path_buf(),
        why: why.to_string(),
    };
    let mut pos = 0usize;
    let mut fields = [0usize; 3];
    if bytes.len() < 2 || &bytes[..2] != b"P5" {
        return Err(bad("magic number is not P5"));
    }
    pos += 2;
    for (k, field) in fields.iter_mut().enumerate() {
        // Skip whitespace and comments.
        loop {
            match bytes.get(pos) {
                Some(b'#') => {
                    while let Some(&c) = bytes.get(pos) {
                        pos += 1;
                        if c == b'\n' {
                            break;
                        }
                    }
                }
                Some(c) if c.is_ascii_whitespace() => pos += 1,
                Some(_) => break,
                None => return Err(bad("header ends early")),
            }
        }
        let start = pos;
        while bytes.get(pos).is_some_and(u8::is_ascii_digit) {
            pos += 1;
        }
        if start == pos {
            return Err(bad(["width", "height", "maxval"][k]));
        }
        let text = std::str::from_utf8(&bytes[start..pos]).map_err(|_| bad("non-ASCII header"))?;
        *field = text.parse().map_err(|_| bad("number out of range"))?;
    }
    // Exactly one whitespace byte separates the header from the pixels.
    match bytes.get(pos) {
        Some(c) if c.is_ascii_whitespace() => pos += 1,
        _ => return Err(bad("no whitespace after maxval")),
    }
    let [width, height, maxval] = fields;
    if maxval != 255 {
        return Err(bad(&format!(
            "maxval {maxval}, only 255 (8-bit) is supported"
        )));
    }
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(bad(&format!(
            "size {width}x{height} outside 1..={MAX_SIDE}"
        )));
    }
    let want = width * height;
    let have = bytes.len() - pos;
    if have < want {
        return Err(PgmError::Truncated {
            path: path.to_path_buf(),
            width,
            height,
            want,
            have,
        });
    }
    Ok(Gray8 {
        width,
        height,
        data: bytes[pos..pos + want].to_vec(),
    })
}

/// Read a binary PGM file.
///
/// # Errors
/// As [`parse`], plus [`PgmError::Io`] when the file cannot be read.
pub fn read(path: &Path) -> Result<Gray8, PgmError> {
    let bytes = std::fs::read(path).map_err(|source| PgmError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&bytes, path)
}

/// Encode an image as binary PGM.
pub fn encode(img: &Gray8) -> Vec<u8> {
    let mut out = format!("P5\n{} {}\n255\n", img.width, img.height).into_bytes();
    out.extend_from_slice(&img.data);
    out
}

/// Write an image as a binary PGM file.
///
/// # Errors
/// [`PgmError::Io`] when the file cannot be written.
pub fn write(path: &Path, img: &Gray8) -> Result<(), PgmError> {
    let io = |source| PgmError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::File::create(path).map_err(io)?;
    f.write_all(&encode(img)).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let img = Gray8 {
            width: 3,
            height: 2,
            data: vec![0, 1, 2, 253, 254, 255],
        };
        let back = parse(&encode(&img), Path::new("x")).unwrap();
        assert_eq!(back, img);
    }

    #[test]
    fn comments_in_header() {
        let b = b"P5\n# made by hand\n2 1\n# max\n255\n\x07\x08";
        let img = parse(b, Path::new("c.pgm")).unwrap();
        assert_eq!(img.data, vec![7, 8]);
    }

    #[test]
    fn truncated_file_says_how_short() {
        let b = b"P5\n4 4\n255\n0123";
        let e = parse(b, Path::new("t.pgm")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("t.pgm") && msg.contains("16") && msg.contains("4"),
            "{msg}"
        );
    }

    #[test]
    fn rejects_other_formats() {
        for (b, what) in [
            (&b"P2\n1 1\n255\n0"[..], "P5"),
            (&b"P5\n1 1\n65535\n00"[..], "maxval"),
            (&b"P5\n0 7\n255\n"[..], "size"),
            (&b"P5\n99999999999999999999999 1\n255\n"[..], "range"),
            (&b"P5\n12"[..], "early"),
            (&b""[..], "P5"),
        ] {
            let e = parse(b, Path::new("bad.pgm")).unwrap_err().to_string();
            assert!(e.contains("bad.pgm") && e.contains(what), "{e}");
        }
    }

    #[test]
    fn missing_file_names_the_file() {
        let e = read(Path::new("/nonexistent/q.pgm"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/q.pgm"), "{e}");
    }
}
