//! The fixed-point engine on the host: the very firmware pipeline
//! (`quadmark-firmware`) fed a frame row by row, its results converted to the
//! f64 types the rest of the host uses.

use crate::gray::Gray8;
use crate::reference::crlb::PoseStd;
use crate::reference::estimator::Estimate;
use crate::reference::model::{Contrast, Params, Pose};
use quadmark_firmware::format::Length;
use quadmark_firmware::pipeline::{FrameStats, Marker, Pipeline, PipelineConfig};
use quadmark_firmware::refine::Fit;
use std::cell::RefCell;

/// Widest frame the host build of the pipeline takes, samples.
pub const MAX_WIDTH: usize = 2048;
/// Ring rows of the host build: enough for diameters up to 96 px (the
/// refinement box of `d_max = 96` is 159 px: semi-axes up to `0.6 d_max`,
/// the quiet zone at 1.3 of them, 3 px of shift).
pub const RING_ROWS: usize = 162;
/// Detector line buffers (enough for `d_min` up to 64 px).
pub const LINES: usize = 23;
/// Candidates per frame the detector keeps.
pub const CANDIDATES: usize = 256;
/// Grid window capacity, pixels (enough for `d_min` up to 48 px).
pub const WINDOW: usize = 700;

type HostPipeline = Pipeline<MAX_WIDTH, RING_ROWS, LINES, CANDIDATES, WINDOW>;

/// Why the fixed-point engine could not run on a frame.
#[derive(Debug, thiserror::Error)]
pub enum FixedEngineError {
    /// The frame is wider or taller than the build supports.
    #[error("frame {width}x{height} is larger than the fixed-point engine's {max_w}x65535")]
    TooLarge {
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
        /// Widest supported.
        max_w: usize,
    },
    /// The pipeline's thread could not be started.
    #[error("cannot start the fixed-point engine's thread: {0}")]
    Thread(std::io::Error),
    /// The pipeline's thread panicked (a bug: the firmware does not panic).
    #[error("the fixed-point engine's thread panicked")]
    Panicked,
    /// The firmware refused the configuration or a row.
    #[error("firmware: {0} (this build's pixel boxes hold 160 px: diameters up to 96 px)")]
    Firmware(quadmark_firmware::error::Error),
}

impl From<quadmark_firmware::error::Error> for FixedEngineError {
    fn from(e: quadmark_firmware::error::Error) -> Self {
        FixedEngineError::Firmware(e)
    }
}

/// Firmware parameters in host units (`theta` in radians, `Yb`/`Yw` as
/// intensities `0..1`).
pub fn params_from_fixed(p: &quadmark_firmware::model::Params) -> Params {
    // FineAngle: 2^32 LSB = 180 degrees.
    let rad_per_lsb = std::f64::consts::PI / 4_294_967_296.0;
    Params {
        pose: Pose {
            x: p.pose.x.to_num(),
            y: p.pose.y.to_num(),
            theta: f64::from(p.pose.theta.0) * rad_per_lsb,
            sx: p.pose.sx.to_num(),
            sy: p.pose.sy.to_num(),
        },
        contrast: Contrast {
            xb: p.contrast.xb.to_num(),
            yb: p.contrast.yb.to_num::<f64>() / 255.0,
            xw: p.contrast.xw.to_num(),
            yw: p.contrast.yw.to_num::<f64>() / 255.0,
        },
    }
}

/// A firmware fit in host units.
pub fn fit_to_estimate(f: &Fit) -> Estimate {
    Estimate {
        params: params_from_fixed(&f.params),
        l2: f.l2.to_num(),
        std: f.std.map(|s| PoseStd {
            x: s.x.to_num(),
            y: s.y.to_num(),
            theta_deg: s.theta_deg.to_num(),
            d: s.d.to_num(),
        }),
        n_pixels: f.n_pixels as usize,
        r2: f.r2.to_num(),
        blur_px: None,
    }
}

/// A firmware marker in host units (with the lens' blur where the blur
/// stage replaced its fit).
pub fn to_estimate(m: &Marker) -> Estimate {
    Estimate {
        blur_px: m.blur.accepted.then(|| m.blur.sigma_lens().to_num()),
        ..fit_to_estimate(&m.fit)
    }
}

/// Run the firmware pipeline on `img`, markers of diameter `d_min..=d_max`
/// px, at most `max_estimates` estimates.
///
/// # Errors
/// [`FixedEngineError::TooLarge`] for frames the build cannot take,
/// [`FixedEngineError::Firmware`] when the firmware refuses the configuration
/// (for example a diameter range its buffers do not cover).
pub fn estimate_frame_fixed(
    img: &Gray8,
    d_min: f64,
    d_max: f64,
    max_estimates: u16,
) -> Result<(Vec<Estimate>, FrameStats), FixedEngineError> {
    estimate_frame_fixed_with(img, d_min, d_max, max_estimates, |_| {})
}

/// [`estimate_frame_fixed`] with the configuration changed by `adjust`
/// first (for example the detector's threshold).
///
/// # Errors
/// As [`estimate_frame_fixed`].
pub fn estimate_frame_fixed_with(
    img: &Gray8,
    d_min: f64,
    d_max: f64,
    max_estimates: u16,
    adjust: impl FnOnce(&mut PipelineConfig),
) -> Result<(Vec<Estimate>, FrameStats), FixedEngineError> {
    let too_large = FixedEngineError::TooLarge {
        width: img.width,
        height: img.height,
        max_w: MAX_WIDTH,
    };
    let (Ok(w), Ok(h)) = (u16::try_from(img.width), u16::try_from(img.height)) else {
        return Err(too_large);
    };
    if img.width > MAX_WIDTH {
        return Err(too_large);
    }
    let mut cfg = PipelineConfig::new(
        w,
        h,
        Length::from_num(d_min),
        Length::from_num(d_max),
        max_estimates,
    );
    adjust(&mut cfg);
    PIPELINE.with(|slot| {
        let mut slot = slot.borrow_mut();
        let pipe = match slot.take() {
            Some(p) if *p.config() == cfg => p,
            _ => build(cfg)?,
        };
        let pipe = slot.insert(pipe);
        pipe.reset();
        let mut out = Vec::new();
        for row in img.data.chunks_exact(img.width) {
            pipe.push_row(row, |m| out.push(to_estimate(m)))?;
        }
        Ok((out, pipe.stats()))
    })
}

thread_local! {
    /// The pipeline this thread ran last: the next frame of the same
    /// configuration reuses it (reset, as a camera's frames do), so that a
    /// frame costs the pipeline's work and not the building of its state.
    static PIPELINE: RefCell<Option<Box<HostPipeline>>> = const { RefCell::new(None) };
}

/// A pipeline for `cfg`. Its state (about 530 KB) is built by value; a
/// thread of its own holds it and its temporaries whatever the caller's
/// stack (rayon workers and test threads have 2 MiB). Running it takes
/// about 100 KB of stack (the grid searcher's window and band lists, 64 KB
/// for [`WINDOW`] pixels, live in its search's frame).
fn build(cfg: PipelineConfig) -> Result<Box<HostPipeline>, FixedEngineError> {
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .name("quadmark-fixed".into())
            .stack_size(PIPELINE_STACK)
            .spawn_scoped(s, || -> Result<Box<HostPipeline>, FixedEngineError> {
                Ok(Box::new(Pipeline::new(cfg)?))
            })
            .map_err(FixedEngineError::Thread)?
            .join()
            .unwrap_or(Err(FixedEngineError::Panicked))
    })
}

/// Stack of the thread that builds a pipeline: room for its state built by
/// value (about 530 KB) several times over.
const PIPELINE_STACK: usize = 16 << 20;
