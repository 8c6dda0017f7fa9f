//! PGM files as a frame source: one file, or every `*.pgm` of a folder in
//! name order.
//!
//! Every frame must have the size of the first one; a frame of another size
//! stops the stream with [`SourceError::WrongDimensions`] naming the file (the
//! frames before it have been handed out and processed). A file that is not a
//! valid PGM stops it with [`SourceError::Malformed`] or
//! [`SourceError::Truncated`] naming the file.

use super::{io_error, Frame, FrameSource, SourceError};
use crate::pgm::{self, PgmError};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A list of PGM files read one per frame.
#[derive(Debug, Clone)]
pub struct FilesSource {
    /// What the source was opened on (a file or a folder), for messages.
    origin: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    /// Width and height of the first frame read.
    size: Option<(usize, usize)>,
}

impl FilesSource {
    /// One PGM file (read when the first frame is asked for).
    pub fn file(path: &Path) -> Self {
        FilesSource {
            origin: path.to_path_buf(),
            files: vec![path.to_path_buf()],
            next: 0,
            size: None,
        }
    }

    /// The `*.pgm` files of a folder (extension in any case), sorted by name.
    /// Sub-folders and other files are ignored.
    ///
    /// # Errors
    /// [`SourceError::NotFound`] when the folder does not exist,
    /// [`SourceError::Io`] when it cannot be listed, [`SourceError::Empty`]
    /// when it holds no PGM file.
    pub fn folder(dir: &Path) -> Result<Self, SourceError> {
        let entries = std::fs::read_dir(dir).map_err(|e| io_error(dir, e))?;
        let mut files = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| io_error(dir, e))?;
            let path = entry.path();
            let is_pgm = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("pgm"));
            if is_pgm && path.is_file() {
                files.push(path);
            }
        }
        if files.is_empty() {
            return Err(SourceError::Empty {
                source_name: dir.display().to_string(),
                detail: "the folder holds no *.pgm file".to_string(),
            });
        }
        files.sort();
        Ok(FilesSource {
            origin: dir.to_path_buf(),
            files,
            next: 0,
            size: None,
        })
    }

    /// The files, in the order they are read.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

/// A PGM error as a source error naming the file.
fn pgm_error(e: PgmError) -> SourceError {
    match e {
        PgmError::Io { path, source } => io_error(&path, source),
        PgmError::BadHeader { path, why } => SourceError::Malformed {
            source_name: path.display().to_string(),
            detail: format!("not a binary PGM (P5) image: {why}"),
        },
        PgmError::Truncated {
            path,
            width,
            height,
            want,
            have,
        } => SourceError::Truncated {
            source_name: path.display().to_string(),
            detail: format!(
                "header says {width}x{height} = {want} bytes of pixels, file has {have}"
            ),
        },
    }
}

impl FrameSource for FilesSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let Some(path) = self.files.get(self.next) else {
            return Ok(None);
        };
        let sequence = self.next as u64;
        self.next += 1;
        let image = pgm::read(path).map_err(pgm_error)?;
        match self.size {
            None => self.size = Some((image.width, image.height)),
            Some((w, h)) if (w, h) != (image.width, image.height) => {
                return Err(SourceError::WrongDimensions {
                    frame: path.display().to_string(),
                    sequence,
                    width: image.width,
                    height: image.height,
                    expected_width: w,
                    expected_height: h,
                })
            }
            Some(_) => {}
        }
        Ok(Some(Frame {
            image,
            sequence,
            captured: Instant::now(),
            name: path.display().to_string(),
        }))
    }

    fn describe(&self) -> String {
        let n = self.files.len();
        let size = self
            .size
            .map_or(String::new(), |(w, h)| format!(", {w}x{h}"));
        format!(
            "{}: {n} PGM file{}{size}",
            self.origin.display(),
            if n == 1 { "" } else { "s" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gray::Gray8;

    fn temp(test: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("quadmark-files-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn folder_frames_come_in_name_order_and_sizes_must_agree() {
        let dir = temp("order");
        for (name, w, v) in [("b.pgm", 4, 2), ("a.PGM", 4, 1), ("c.pgm", 5, 3)] {
            pgm::write(&dir.join(name), &Gray8::filled(w, 3, v)).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), "not a frame").unwrap();
        std::fs::create_dir_all(dir.join("sub.pgm")).unwrap();
        let mut src = FilesSource::folder(&dir).unwrap();
        assert_eq!(src.files().len(), 3);
        let f0 = src.next_frame().unwrap().unwrap();
        let f1 = src.next_frame().unwrap().unwrap();
        assert_eq!((f0.sequence, f0.image.data[0]), (0, 1));
        assert_eq!((f1.sequence, f1.image.data[0]), (1, 2));
        assert!(f0.name.ends_with("a.PGM"), "{}", f0.name);
        assert!(src.describe().contains("3 PGM files, 4x3"));
        let e = src.next_frame().unwrap_err().to_string();
        assert!(
            e.contains("c.pgm") && e.contains("5x3") && e.contains("4x3"),
            "{e}"
        );
        assert!(src.next_frame().unwrap().is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn empty_and_missing_folders_are_named() {
        let dir = temp("empty");
        let e = FilesSource::folder(&dir).unwrap_err();
        assert!(matches!(e, SourceError::Empty { .. }), "{e}");
        assert!(e.to_string().contains(&dir.display().to_string()));
        let gone = dir.join("nope");
        let e = FilesSource::folder(&gone).unwrap_err();
        assert!(matches!(e, SourceError::NotFound(_)), "{e}");
        assert!(e.to_string().contains("nope"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_files_map_to_named_errors() {
        let dir = temp("bad");
        let t = dir.join("t.pgm");
        std::fs::write(&t, b"P5\n4 4\n255\n01").unwrap();
        let e = FilesSource::file(&t).next_frame().unwrap_err();
        assert!(matches!(e, SourceError::Truncated { .. }), "{e}");
        assert!(e.to_string().contains("t.pgm"));
        let m = dir.join("m.pgm");
        std::fs::write(&m, b"P6\n1 1\n255\n000").unwrap();
        let e = FilesSource::file(&m).next_frame().unwrap_err();
        assert!(matches!(e, SourceError::Malformed { .. }), "{e}");
        let e = FilesSource::file(&dir.join("x.pgm"))
            .next_frame()
            .unwrap_err();
        assert!(matches!(e, SourceError::NotFound(_)), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
