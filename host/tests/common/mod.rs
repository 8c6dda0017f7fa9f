//! Helpers shared by the tests that run the `quadmark` binary.

#![allow(dead_code)] // each test crate uses its own subset

use std::path::PathBuf;
use std::process::{Command, Output};

/// A folder under the system temp dir, unique to this process and test,
/// removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `quadmark-<suite>-<pid>-<test>` under the temp dir, emptied first.
    pub fn new(suite: &str, test: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("quadmark-{suite}-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    /// A path inside the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Run the `quadmark` binary with `args`.
pub fn quadmark(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_quadmark"))
        .args(args)
        .output()
        .expect("cannot run the quadmark binary")
}

/// Bytes as text, lossily.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}
