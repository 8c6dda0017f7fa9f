//! Grab frames from a V4L2 device and write their luma as PGM files, with
//! what the driver negotiated: the vivid VM test (`tools/vivid-vm`) uses it
//! to check the luma extraction of each pixel format against the driver's
//! test pattern.
//!
//! ```text
//! cargo run --release -p quadmark-host --features v4l2 --example v4l2_grab -- \
//!     /dev/video0,format=YUYV,bytesperline=1344 OUT_PREFIX [FRAMES]
//! ```
//!
//! Writes `OUT_PREFIX.pgm` (the last frame) and prints one line on stdout:
//! `format=.. width=.. height=.. bytesperline=.. sizeimage=.. frames=.. dropped=..`.

use quadmark_host::pgm;
use quadmark_host::source::v4l2::{self, V4l2Options};
use quadmark_host::source::FrameSource;
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(spec), Some(prefix)) = (args.first(), args.get(1)) else {
        eprintln!("usage: v4l2_grab DEVICE[,key=value...] OUT_PREFIX [FRAMES]");
        return ExitCode::from(2);
    };
    let frames: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let mut src = match v4l2::open(spec, &V4l2Options::default()) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("v4l2_grab: {e}");
            return ExitCode::FAILURE;
        }
    };
    eprintln!("v4l2_grab: {}", src.describe());
    let mut last = None;
    for _ in 0..frames {
        match src.next_frame() {
            Ok(Some(f)) => last = Some(f),
            Ok(None) => break,
            Err(e) => {
                eprintln!("v4l2_grab: {e}");
                return ExitCode::FAILURE;
            }
        }
    }
    let Some(frame) = last else {
        eprintln!("v4l2_grab: no frame");
        return ExitCode::FAILURE;
    };
    let path = PathBuf::from(format!("{prefix}.pgm"));
    if let Err(e) = pgm::write(&path, &frame.image) {
        eprintln!("v4l2_grab: {e}");
        return ExitCode::FAILURE;
    }
    let l = src.layout();
    println!(
        "format={} width={} height={} bytesperline={} sizeimage={} frames={} dropped={}",
        l.format,
        l.width,
        l.height,
        l.bytes_per_line,
        l.size_image,
        src.frames(),
        src.dropped()
    );
    ExitCode::SUCCESS
}
