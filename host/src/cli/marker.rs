//! `quadmark marker`: a printable marker as SVG and PNG (see
//! `quadmark_host::printable`).

use anyhow::{Context, Result};
use clap::Args;
use quadmark_host::printable::{self, PrintSpec};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `quadmark marker`.
#[derive(Debug, Args)]
pub struct MarkerArgs {
    /// Outer diameter of the black ring, millimetres (the marker diameter d of
    /// MARKER.md). The files cover the white quiet zone too: a square of 1.3 d.
    #[arg(long, default_value_t = 40.0, value_name = "MM")]
    pub diameter_mm: f64,
    /// Resolution of the PNG, dots per inch (written into the PNG's pHYs chunk).
    #[arg(long, default_value_t = 300.0)]
    pub dpi: f64,
    /// Turn the marker's u axis by this angle, degrees, clockwise on the page
    /// (from +x toward +y, y down, as theta in images).
    #[arg(
        long,
        default_value_t = 0.0,
        value_name = "DEG",
        allow_negative_numbers = true
    )]
    pub rotation_deg: f64,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out: PathBuf,
    /// File name stem: writes NAME.svg and NAME.png.
    #[arg(long, default_value = "marker")]
    pub name: String,
}

/// Run `quadmark marker`.
pub fn run(args: &MarkerArgs) -> Result<ExitCode> {
    let spec = PrintSpec {
        diameter_mm: args.diameter_mm,
        dpi: args.dpi,
        rotation_deg: args.rotation_deg,
    };
    if let Err(e) = spec.validate() {
        crate::usage_error(e);
    }
    if args.name.is_empty() || args.name.contains(['/', '\\']) {
        crate::usage_error(format!(
            "--name must be a plain file name stem, got {:?}",
            args.name
        ));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output folder {}", args.out.display()))?;
    let svg_path = args.out.join(format!("{}.svg", args.name));
    std::fs::write(&svg_path, printable::svg(&spec))
        .with_context(|| format!("{}: cannot write", svg_path.display()))?;
    let img = printable::render(&spec);
    let png = printable::encode_png(&img, spec.dpi)
        .with_context(|| format!("cannot encode the {}x{} PNG", img.width, img.height))?;
    let png_path = args.out.join(format!("{}.png", args.name));
    std::fs::write(&png_path, png)
        .with_context(|| format!("{}: cannot write", png_path.display()))?;
    eprintln!(
        "marker: ring diameter {} mm, printed square {:.3} mm (quiet zone included), rotation {} deg",
        spec.diameter_mm,
        spec.side_mm(),
        spec.rotation_deg
    );
    eprintln!(
        "wrote {} ({:.3} x {:.3} mm) and {} ({} x {} px at {} dpi, ring diameter {:.2} px)",
        svg_path.display(),
        spec.side_mm(),
        spec.side_mm(),
        png_path.display(),
        img.width,
        img.height,
        spec.dpi,
        2.0 * spec.radius_px()
    );
    eprintln!("print at 100 % scale (no fit-to-page); keep the paper around the square white");
    Ok(ExitCode::SUCCESS)
}
