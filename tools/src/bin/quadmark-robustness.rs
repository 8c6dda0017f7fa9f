//! `quadmark-robustness`: the robustness scenes (camera effects, clutter,
//! look-alikes, the frame border) on the fixed-point pipeline and the f64
//! reference, scored against the ground truth, as one markdown table.

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use quadmark_tools::robustness::{run, standard, table, Engine};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Which {
    /// The firmware pipeline only.
    Fixed,
    /// The f64 reference only.
    Float,
    /// Both, one row each.
    Both,
}

/// Run the robustness scenes and print (or write) the table.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Frames per scene (frame k has seed k); 8 markers, 20 clutter objects
    /// and 8 look-alikes each unless the scene says otherwise.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Which engine runs the scenes.
    #[arg(long, value_enum, default_value_t = Which::Fixed)]
    engine: Which,
    /// Only the scenes whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// Also write the table (with the command line) to this file.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() -> Result<()> {
    let a = Args::parse();
    anyhow::ensure!(a.frames > 0, "--frames must be at least 1");
    let engines: &[Engine] = match a.engine {
        Which::Fixed => &[Engine::Fixed],
        Which::Float => &[Engine::Float],
        Which::Both => &[Engine::Fixed, Engine::Float],
    };
    let mut outcomes = Vec::new();
    for sc in standard() {
        if a.only.as_deref().is_some_and(|o| !sc.name.contains(o)) {
            continue;
        }
        for &e in engines {
            let o = run(&sc, e, a.frames)?;
            eprintln!(
                "{} / {}: {}/{} found, {} false positives",
                o.scenario,
                e.name(),
                o.found,
                o.markers,
                o.false_positives
            );
            outcomes.push(o);
        }
    }
    let t = table(&outcomes);
    print!("{t}");
    if let Some(path) = a.out {
        let cmd = std::env::args().collect::<Vec<_>>().join(" ");
        let text = format!(
            "# quadmark robustness scenes\n\n```\n{cmd}\n```\n\n640x480 frames, 8 markers of 24–48 px each (diameter `sx + sy`; fewer where the larger ones do not fit), engines looking for 20–56 px (16–96 px in the large-marker scene, 16–56 px in the small-marker ones); an estimate within 2 px of a marker's centre finds it, any other is a false positive. Frames run in parallel, so the times are contended. In the perspective scenes each marker is tilted about its own `u` or `v` axis and seen through a pinhole camera (`synth::PerspectiveMarker`): the position truth is the image of the sectors' junction, exact; rotation and scale are scored against the first-order (affine) truth at the centre, whose axes a tilt off the optical axis shears by up to about 25 degrees, so those columns there measure the affine model's mismatch more than the estimators.\n\n{t}"
        );
        std::fs::write(&path, text).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}
