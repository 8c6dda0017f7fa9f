//! The streaming pipeline: sensor rows in, marker poses out, as soon as the
//! rows a marker needs have arrived (DESIGN.md: detect → capture → grid →
//! refine → pose).
//!
//! ```text
//! push_row ─► RowRing (capture) ─┐
//!         └─► Detector ──► candidates ──► (rows ready) grid ─► scale ─► refine ─► accept ─► emit
//! ```
//!
//! A candidate whose centre lies in row band `k = floor(y)` is estimated
//! right after row `k + extent + 1` has been pushed, where `extent` is the
//! half side of the largest pixel box a later stage reads; the ring keeps the
//! `2 extent + 2` rows that box can span. The frame's last row (or
//! [`Pipeline::finish`]) estimates every band still waiting.
//!
//! # Work bound
//! Per frame: the detector's fixed per-row work ([`DetectWork::bound`]),
//! plus a grid search ([`candidate_work`]'s `grid_evals`, its coarse
//! screen's included; a window the coarse screen turns away takes that
//! screen's evaluations only) for every
//! candidate the detector confirms (at most `CAP`: its list's capacity) and
//! a scale ladder for every one that passes the grid screen, plus, for at
//! most `max_estimates` of them, the refinement, and for each accepted fit
//! the junction stage twice (the exact lines, and the blurred lines where
//! the blur stage's fit wins) and the blur stage ([`candidate_work`]'s model
//! evaluations over their boxes).
//!
//! The counts are exact whatever the pixels; the instructions per count
//! are not (a pixel on an edge costs more than a flat one), so the time of
//! the worst case is measured on the case that maximises them: the largest
//! marker the configuration accepts, through every pass of the blur stage
//! ([`crate::selftest::large_digest`]: 88–92 px, a 1.5 px lens blur and a
//! light fall-off that frees the stage's light plane, alone in a 640x480
//! frame of the 16–96 px configuration). On the emulated Cortex-M4 that
//! frame takes 784 M instructions, of which the detector about 137 M (its
//! work on any 640x480 frame): about 647 M for the one candidate, 3.2 s at
//! 200 MHz and one instruction a cycle (466 M before the light plane's two
//! trials); on x86-64 (callgrind) 264 M for the frame, 25 M of them the
//! detector and the candidate's grid search. A frame's worst case is then the detector's plus
//! `max_estimates` such candidates: the budget is what bounds a control
//! loop's latency, and a configuration's `d_max` what sets each
//! candidate's share.
//!
//! # Screens and budget
//! The grid and the scale ladder are the screens, as the reference's early
//! exits: a candidate whose grid window leaves the frame, holds no
//! contrast, fails the grid's coarse screen (81 of its evaluations before
//! the other 3969: [`crate::grid`], *Coarse screen*; most of a noisy
//! frame's saddles stop there), or fits the two crossing lines with `r2` below
//! [`AcceptConfig::min_screen_r2`] (half the final `min_r2`) is no marker;
//! nor is one whose scale ladder finds no rung, or whose start fits with
//! `r2` below [`AcceptConfig::min_start_r2`] (0.2, a little below the
//! grid's screen: strongly tilted markers start there) or
//! shows a ring contrast below [`AcceptConfig::min_screen_ring`] (half the
//! final `min_ring`). Only the
//! candidates that pass both take a place in the `max_estimates` budget,
//! first come (in band order) first served; the rest are counted
//! (`over_budget`). The screens cost about a third of an estimate's
//! instructions (the grid a fifth, the ladder a fourteenth), so a frame
//! full of noise, clutter or a checkerboard's crossings (saddles that pass
//! the grid screen but have no ring around them) no longer exhausts the
//! budget before the markers lower in the frame. The ring screen turns
//! away most ring-less look-alikes: on the robustness scenes (10 frames
//! each, the f64 engine) every marker's start shows a ring contrast of at
//! least 0.50 (a 16–24 px marker under a 2 px blur; 0.94 and more without
//! blur), while the other candidates that pass the `r2` screen show at most
//! 0.57, and 0.3 turns away 78 % of them (262 of 334). Every estimated
//! candidate does the full work of every stage it reaches, so the bound is
//! never exceeded.
//!
//! # Repeats and shadowed candidates
//! A candidate inside the mask disk (1.3 of the smaller semi-axis: the
//! outer edge of the quiet zone) of a marker already reported this frame
//! is that marker again, or a response of its ring, quiet-zone edge or
//! sector lines' ends, and costs nothing (as in the reference): printed
//! markers do not overlap, so no other marker's centre lies there. The
//! reference estimates its candidates strongest first, so a marker's centre
//! comes before those responses; here they come in band order, and the
//! ones above the centre come first. A candidate with a candidate at least
//! twice as strong within [`PipelineConfig::shadow`] in a later band is
//! *shadowed*: not estimated, counted (`shadowed`). The radius, `min(0.45
//! d_max, 1.3 d_min)`, reaches the sector lines' ends of the largest
//! marker (0.74 of a semi-axis up to `0.6 d_max`) and stays below the
//! closest another marker's centre can lie (`1.3 (s_a + s_b) >= 1.3
//! d_min`) and the closest another marker's sector-line end can lie (`1.3
//! s_a + 0.56 s_b >= 0.93 d_min`); only clutter outside the quiet zone, at
//! least `0.65 d_min` from the centre, can lie closer, and it shadows the
//! marker only by answering twice as strongly as its centre (never in the
//! robustness scenes). On the bench frame the detector's outer circle
//! makes 26 candidates at the ends of the sector lines: 13 are repeats, 13
//! shadowed, none costs a grid search (without the rule the frame took
//! 25 % longer; on one 48 px marker, with the radius at `0.65 d_min`, 49 %).
//! A twice-as-strong partner is required because under a heavy motion blur
//! a marker's own sector-line ends can respond about as strongly as its
//! smeared centre (with any stronger partner, 2 more of the 80 markers
//! smeared by 8 px were lost). Even a twice-as-strong partner can be one
//! end of a sector line along the smear, stronger than the centre between
//! its two ends; it then fails its own screen and the marker is lost (2 of
//! the 80 markers smeared by 8 px at 30 degrees, which the reference, with
//! no such rule, found). So a candidate is not shadowed by a partner `o`
//! where another stronger candidate `p` stands about symmetrically about it
//! (the midpoint of `o` and `p` within `max(2 px, 0.15 |o - c|)` of it):
//! the two ends of one line about its centre. A line end above its centre
//! has no such pair (its mirror of the centre lies out in the quiet zone),
//! and stays shadowed. On the robustness scenes (10 frames each) this finds
//! those 2 markers and costs 2 more estimates of 2,136, and fewer grid
//! evaluations. Checking a candidate scans the
//! candidate list once (at most `CAP`), and once more per partner that
//! would shadow it (at most `CAP^2` pair tests); per row, finding the
//! candidates of the band that became ready scans it once too.
//!
//! # Acceptance
//! A refined fit is reported when ([`AcceptConfig`]) its contrast `yw - yb`,
//! its `r2`, the share of its mask inside the frame and its ring contrast
//! ([`Fit::ring`]: the ring and the quiet zone on the sectors' scale, which
//! turns away ring-less look-alikes that the model fits well otherwise)
//! reach their thresholds, its centre lies within `max_shift` of the
//! candidate, and both semi-axes lie strictly inside the refinement's
//! bounds ([`RefineConfig::s_min`], [`RefineConfig::s_max`]): a fit held
//! on a bound is a marker the configuration cannot represent (a marker
//! near `d_max` foreshortened so that its long semi-axis exceeds `0.6
//! d_max`), whose scale would be reported biased (by up to 4 % at `sy /
//! sx = 0.5` in the Monte Carlo); it is turned away, as the reference does.
//!
//! # RAM
//! [`Pipeline::RAM_BYTES`]: the ring (`W x H` bytes), the detector's line
//! buffers ([`line_buffer_bytes`]: its box-sum rows and responses, two
//! `u16` lines a slot, and one scratch line; it reads its raw rows from the ring,
//! so nothing the ring holds is stored twice) and candidate list, and the
//! list of accepted centres. The grid's window and band lists (`92 N`
//! bytes) are a candidate's scratch, on the stack of the grid search only
//! (`Pipeline::grid_search`). For 640x480 frames and
//! diameters 16–96 px without the detector's outer circle
//! ([`DetectConfig::without_outer`], `Pipeline<640, 162, 7, 64, 51>`):
//! 126,192 bytes (ring 103,688; detector about 21,500, of which line
//! buffers 20,480, candidates 768 and the noise histogram of the adaptive
//! threshold 132; accepted centres, counters and
//! configuration), at most 128 KiB (tested: 4,880 bytes to spare; the
//! stages' normal equations live on the stack, the blur stage's two 13 x 13
//! systems about 2.7 KiB); it was 143,584 with the detector's own raw
//! rows, box-sum rows and a second scratch line, and 130,936 with the grid's
//! buffers in the state. The default configuration
//! adds the outer circle (radius 5 at `d_min` 16): 11 detector lines,
//! `Pipeline<640, 162, 11, 64, 51>`, 136,432 bytes, 5,360 over 128 KiB.
//!
//! The stack comes on top. Measured on the emulated Cortex-M4
//! (`firmware/mcu`: the free stack painted, the VGA self-test frame
//! [`crate::selftest::vga_digest`] run, 9 markers of which 4 blurred, the
//! deepest overwritten word found): 24,620 bytes below the caller's frame,
//! the same for either detector, the scale ladder's deepest (its radial
//! profile, 321 bins of 32 bytes, about 21.8 KiB of its frame) just above
//! the refinement's (24,068: its fit-pixel bitmaps and the exact
//! coverage's polygons) and the grid search's (its buffers and its table
//! of partial sums, about 18 KiB for `N` = 51); the detector alone takes
//! 3,700. On the 32-bit target the state is 16 bytes smaller:
//! 136,416 + 24,620 = 161,036 bytes in all for the
//! default configuration, 126,176 + 24,620 = 150,796 for the 7-line
//! detector (about 165,800 and 155,500 with the grid's buffers in the
//! state).
//!
//! What fits 128 KiB, state and stack together, is set by the ring: 640
//! bytes a row, `2 extent + 2` rows, `extent` about `0.78 d_max + 6` (the
//! mask's `1.3 s_max`, `s_max = 0.6 d_max`, the 3 px shift and the box's
//! margins). At `d_max` 96 the ring alone takes 79 % of 128 KiB, and the
//! detector, 20–31 KB, and the stack, 24.6 KB, do not fit beside it. At
//! `d_max` 64, 112 rows (71,680 bytes): the default detector's build
//! [`crate::selftest::VgaPipeline64`] (`Pipeline<640, 112, 11, 64, 51>`)
//! has 104,416 bytes of state on the 32-bit target and took 23,092 bytes
//! of stack on the VGA frame: 127,508 bytes, within 128 KiB (the emulated
//! Cortex-M4 checks it on every run). With the inner circle alone the
//! ring may reach `d_max` 72 (126 rows: 103,136 + the stack).

use crate::blur::{blur_work, deblur, BlurConfig, BlurOutcome};
use crate::capture::RowRing;
use crate::detect::{line_buffer_bytes, Candidate, DetectConfig, DetectWork, Detector};
use crate::error::Error;
use crate::format::{Coord, Length, Level, Ratio, Sample};
use crate::grid::{grid_work, Grid, GridConfig, GridResult};
use crate::junction::{junction, junction_blurred, junction_work, JunctionConfig, JunctionOutcome};
use crate::refine::{refine, refine_work, Fit, RefineConfig, WorkCount};
use crate::scale::{scale_work, search_scale, ScaleConfig, ScaleSeed, Start};
use heapless::Vec;

/// Where the junction stage would move a fit that the blur stage would
/// replace, the blurred fit wins only with a likelihood ratio above this
/// many times the junction's (the reference's rule,
/// `host::reference::estimator`). On sharp markers in perspective a wider
/// footprint absorbs part of the affine model's misfit: the ratio reached
/// 0.65 at 55 degrees of tilt and 1.79 at 35 degrees with a highlight, in
/// the robustness scenes. Under a lens blur the blurred model explains the
/// marker far better: 30 to 365 times the lines' ratio untilted, 5 to 7 at
/// 35 degrees of tilt, where the rule's earlier 8 kept the sharp lines on
/// 4 of 80 blurred markers, 0.19–0.26 px off (the scene's mean 0.059 ->
/// 0.050 px with 3, its max 0.257 -> 0.140; every other scene the same).
pub const BLUR_OVER_JUNCTION: u32 = 3;

/// The sector disk's radius in semi-axes (MARKER.md §1): an accepted fit
/// whose centre lies within it of a reported marker's (either one's) is a
/// repeat.
const SECTOR_SHARE: Length = Length::lit("0.7");
/// How much stronger a later candidate must respond to shadow one
/// ([`PipelineConfig::shadow`]).
const SHADOW_RATIO: i32 = 2;

/// `o - c` in raw [`Coord`] LSB (2^-16 px).
fn offset(c: &Candidate, o: &Candidate) -> (i64, i64) {
    (
        i64::from(o.x.to_bits()).saturating_sub(i64::from(c.x.to_bits())),
        i64::from(o.y.to_bits()).saturating_sub(i64::from(c.y.to_bits())),
    )
}

/// Whether `o` and `p` lie about symmetrically about `c`: the midpoint of
/// `o` and `p` within `max(2 px, 0.15 |o - c|)` of `c`, the signature of a
/// marker's centre between the two ends of one of its sector lines (module
/// docs, *Repeats and shadowed candidates*). A candidate a stronger one
/// would shadow is estimated where such a pair stands about it.
///
/// # Work bound
/// Constant: six saturating products.
fn mirrors(c: &Candidate, o: &Candidate, p: &Candidate) -> bool {
    let (ox, oy) = offset(c, o);
    let (px, py) = offset(c, p);
    // Twice the midpoint's offset from `c`, against twice the tolerance.
    let (mx, my) = (ox.saturating_add(px), oy.saturating_add(py));
    let m2 = mx.saturating_mul(mx).saturating_add(my.saturating_mul(my));
    let o2 = ox.saturating_mul(ox).saturating_add(oy.saturating_mul(oy));
    // (2 * 0.15)^2 = 0.09 = 9 / 100 of |o - c|^2, at least (2 * 2 px)^2.
    let floor = (4_i64 << 16).saturating_mul(4 << 16);
    m2.saturating_mul(100) <= o2.saturating_mul(9).max(floor.saturating_mul(100))
}

/// The mask disk's radius in semi-axes (MARKER.md §1): a candidate within
/// it of a reported marker's centre is skipped.
const MASK_SHARE: Length = Length::lit("1.3");

/// What a fit must show to be reported (the reference's `AcceptConfig`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AcceptConfig {
    /// Smallest fitted contrast `yw - yb`, grey levels: 20.4 (0.08 of full
    /// scale) by default. It was 0.15 (38.25): in a frame whose light falls
    /// off to 10 % in one corner (robustness scene `light fall-off 0.9`,
    /// fixed engine, 10 frames) that lost 3 of 80 markers, each fitted well
    /// (`r2` 0.5–0.7, ring 0.92–0.99) at a contrast of 29–37 levels, and one
    /// of 80 under a fall-off of 0.8 and a 1.5 px blur (36.5 levels). At
    /// 0.08 (and at 0.05 alike) all of them are found, and no scene shows a
    /// false positive more (also 40 frames of 20 markers among 30 clutter
    /// objects and 30 look-alikes, and 40 frames at noise sigma 0.3): the
    /// `r2` and ring tests, not the contrast, are what turn non-markers
    /// away.
    pub min_contrast: Level,
    /// Smallest `r2` of the fit.
    pub min_r2: Ratio,
    /// Smallest `r2` of the grid window: the screen before the scale ladder
    /// (the reference's first early exit).
    pub min_screen_r2: Ratio,
    /// Smallest `r2` of the scale ladder's start, with the ring screen the
    /// one before the budgeted stages: 0.2. The start is the affine model at
    /// the ladder's rung, and under a strong tilt (55 degrees) the
    /// perspective marker's ring and quiet zone lie off it by a pixel or
    /// more, so a start within 10 % of the true semi-axes fits with `r2`
    /// 0.05–0.24 where the refined fit reaches 0.64–0.81. Measured on the
    /// robustness scenes (fixed engine, 10 frames each): at 0.25 (half
    /// `min_r2`, the grid's screen) 76 of 80 markers tilted up to 55
    /// degrees were found, at 0.2 and 0.15 78, at 0 79; the estimates spent
    /// on other candidates, summed over the 22 scenes of the time, grow by 8
    /// at 0.2, 19 at 0.15 and 323 at 0 (+54 in 10 frames of 48–96 px
    /// markers alone, each with the largest box); no false positive with
    /// any of them.
    pub min_start_r2: Ratio,
    /// Smallest ring contrast of the scale ladder's start
    /// ([`Start::ring`](crate::scale::Start::ring)), half `min_ring`: the
    /// screen before the refinement, as the reference's third early exit.
    pub min_screen_ring: Ratio,
    /// Smallest share of the mask inside the frame.
    pub min_visible: Ratio,
    /// Smallest ring contrast on the sectors' scale ([`Fit::ring`]): a
    /// marker shows about 1 (0.7 under a blur of 2 px on a 24 px marker), a
    /// ring-less look-alike about 0.5 or less.
    pub min_ring: Ratio,
    /// Largest distance (per axis) of the fitted centre from its candidate, px.
    pub max_shift: Length,
}

impl Default for AcceptConfig {
    /// The reference's thresholds: contrast 0.08 of full scale, `r2 >= 0.5`
    /// (`0.25` for the grid's screen, `0.2` for the start's), ring contrast
    /// 0.6 (0.3 for the start's screen), 60 % visible, 3 px.
    fn default() -> Self {
        AcceptConfig {
            min_contrast: Level::lit("20.4"),
            min_r2: Ratio::lit("0.5"),
            min_screen_r2: Ratio::lit("0.25"),
            min_start_r2: Ratio::lit("0.2"),
            min_screen_ring: Ratio::lit("0.3"),
            min_visible: Ratio::lit("0.6"),
            min_ring: Ratio::lit("0.6"),
            max_shift: Length::lit("3"),
        }
    }
}

/// Everything the pipeline is configured with, once per frame geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PipelineConfig {
    /// Row width, samples.
    pub width: u16,
    /// Rows per frame.
    pub height: u16,
    /// Stage 1.
    pub detect: DetectConfig,
    /// Stage 2 (phase 1).
    pub grid: GridConfig,
    /// Scale ladder.
    pub scale: ScaleConfig,
    /// Stage 3 (phase 2).
    pub refine: RefineConfig,
    /// Stage 3b: the sector lines' crossing of an accepted fit
    /// ([`crate::junction`]).
    pub junction: JunctionConfig,
    /// Stage 3c: the blurred model's refit of an accepted fit
    /// ([`crate::blur`]).
    pub blur: BlurConfig,
    /// Acceptance.
    pub accept: AcceptConfig,
    /// Most candidates estimated per frame (the work budget).
    pub max_estimates: u16,
    /// Radius of the candidates' wide suppression, px (`min(0.45 d_max, 1.3
    /// d_min)`; module docs, *Repeats and shadowed candidates*): a candidate
    /// with one at least twice as strong within it, in a band not yet
    /// estimated, is not estimated, unless another stronger one stands about
    /// symmetrically to it about the candidate. 0 turns it off.
    pub shadow: Length,
}

impl PipelineConfig {
    /// Defaults for `width x height` frames with markers of diameter
    /// `d_min..=d_max` px, at most `max_estimates` estimates per frame.
    pub fn new(width: u16, height: u16, d_min: Length, d_max: Length, max_estimates: u16) -> Self {
        PipelineConfig {
            width,
            height,
            detect: DetectConfig::for_diameters(d_min),
            grid: GridConfig::for_diameters(d_min),
            scale: ScaleConfig::for_diameters(d_min, d_max),
            refine: RefineConfig::for_diameters(d_min, d_max),
            junction: JunctionConfig::for_s_max(RefineConfig::for_diameters(d_min, d_max).s_max),
            blur: BlurConfig::for_s_max(RefineConfig::for_diameters(d_min, d_max).s_max),
            accept: AcceptConfig::default(),
            max_estimates,
            shadow: d_max
                .saturating_mul(Length::lit("0.45"))
                .min(d_min.saturating_mul(Length::lit("1.3"))),
        }
    }

    /// Rows above and below a candidate's band that the later stages read.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when the scale or refine configuration is invalid.
    pub fn extent(&self) -> Result<u32, Error> {
        let refine = u32::try_from(self.refine.box_half()?).map_err(|_| Error::BadConfig)?;
        let scale = crate::scale::Ladder::new(&self.scale)?.box_side() / 2;
        let grid = u32::from(self.grid.window.ceil().to_num::<u16>()).saturating_add(2);
        Ok(refine.max(scale).max(grid).saturating_add(1))
    }

    /// Ring rows the configuration needs: `2 extent + 2`.
    ///
    /// # Errors
    /// As [`PipelineConfig::extent`].
    pub fn ring_rows(&self) -> Result<u32, Error> {
        Ok(self.extent()?.saturating_mul(2).saturating_add(2))
    }
}

/// The worst-case work of one estimated candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CandidateWork {
    /// Grid evaluations (each over the grid window).
    pub grid_evals: u32,
    /// Scale-ladder model evaluations and pixel visits.
    pub scale: (u32, u32),
    /// Refinement model evaluations and pixel visits.
    pub refine: (u32, u32),
    /// Junction passes and pixel visits (of an accepted fit only): twice
    /// [`junction_work`], the exact lines' fit and the blurred lines' (run
    /// where the blur stage's fit wins, counted on every accepted fit).
    pub junction: (u32, u32),
    /// Blur-stage model evaluations and pixel visits (of an accepted fit
    /// only).
    pub blur: (u32, u32),
}

/// The worst-case work of one estimated candidate under `cfg`.
///
/// # Errors
/// [`Error::BadConfig`] when a stage's configuration is invalid.
pub fn candidate_work(cfg: &PipelineConfig) -> Result<CandidateWork, Error> {
    let s: WorkCount = scale_work(&cfg.scale)?;
    let r: WorkCount = refine_work(&cfg.refine)?;
    // The exact lines' fit and the blurred lines' (run where the blur
    // stage's fit wins, counted on every accepted fit).
    let j1: WorkCount = junction_work(&cfg.junction);
    let j = WorkCount {
        model_evals: j1.model_evals.saturating_mul(2),
        pixel_visits: j1.pixel_visits.saturating_mul(2),
    };
    let b: WorkCount = blur_work(&cfg.blur);
    Ok(CandidateWork {
        grid_evals: grid_work(&cfg.grid),
        scale: (s.model_evals, s.pixel_visits),
        refine: (r.model_evals, r.pixel_visits),
        junction: (j.model_evals, j.pixel_visits),
        blur: (b.model_evals, b.pixel_visits),
    })
}

/// One reported marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Marker {
    /// The candidate it grew from.
    pub candidate: Candidate,
    /// The fit: pose, contrast, `l2`, `r2`, `std`, work (the junction
    /// stage's moves or the blur stage's refit applied).
    pub fit: Fit,
    /// What the junction stage did: its tests' statistics and what moved.
    pub junction: JunctionOutcome,
    /// What the blur stage did: the footprint it fitted and its test.
    pub blur: BlurOutcome,
    /// Frame rows pushed when it was emitted (its latency in rows).
    pub emitted_at_row: u16,
}

/// Counters of the frame so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameStats {
    /// Rows pushed.
    pub rows: u16,
    /// Candidates the detector dropped because its list was full.
    pub dropped: u32,
    /// Candidates the grid screen turned away (window outside the frame or
    /// the ring, no contrast, or `r2` below the screen): no estimate spent.
    pub screened: u16,
    /// Candidates estimated (passed the grid screen, within the budget).
    pub estimated: u16,
    /// Candidates that passed the grid screen but found the budget spent.
    pub over_budget: u16,
    /// Estimates rejected (no fit, or the acceptance test failed).
    pub rejected: u16,
    /// Candidates or accepted estimates that repeated a reported marker.
    pub duplicates: u16,
    /// Candidates not estimated for a stronger one nearby in a later band
    /// ([`PipelineConfig::shadow`]).
    pub shadowed: u16,
    /// Markers reported.
    pub reported: u16,
    /// Grid evaluations done.
    pub grid_evals: u32,
    /// Model evaluations done by the scale ladder and the refinement, and
    /// the junction and blur stages' passes (counted whole).
    pub model_evals: u32,
    /// Reported markers whose centre the junction stage moved to the sector
    /// lines' crossing.
    pub junction_moves: u16,
    /// Reported markers whose fit the blur stage replaced.
    pub blur_fits: u16,
    /// Of those, the fits whose light-plane gains the score test freed
    /// ([`crate::blur`]).
    pub blur_gains: u16,
}

/// The pipeline for frames up to `W` samples wide, with a ring of `H` rows,
/// a detector of `L` line buffers and `CAP` candidates, and a grid window of
/// up to `N` pixels.
#[derive(Debug, Clone)]
pub struct Pipeline<
    const W: usize,
    const H: usize,
    const L: usize,
    const CAP: usize,
    const N: usize,
> {
    cfg: PipelineConfig,
    extent: u32,
    ring: RowRing<W, H>,
    detector: Detector<W, L, CAP>,
    /// The next candidate band to estimate.
    next_band: u32,
    /// Centres and smaller semi-axes of the markers reported this frame.
    reported: Vec<(Coord, Coord, Length), CAP>,
    stats: FrameStats,
}

impl<const W: usize, const H: usize, const L: usize, const CAP: usize, const N: usize>
    Pipeline<W, H, L, CAP, N>
{
    /// RAM of the pipeline's state, bytes.
    pub const RAM_BYTES: usize = core::mem::size_of::<Self>();

    /// A pipeline for `cfg`.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when a stage rejects its configuration, the ring
    /// has fewer than [`PipelineConfig::ring_rows`] rows, or the detector's
    /// latency exceeds the extent (the later stages would run before the
    /// detector has confirmed the candidate).
    pub fn new(cfg: PipelineConfig) -> Result<Self, Error> {
        let extent = cfg.extent()?;
        let needed = usize::try_from(cfg.ring_rows()?).map_err(|_| Error::BadConfig)?;
        let latency = cfg.detect.latency_rows();
        if H < needed || latency.saturating_add(1) > extent {
            return Err(Error::BadConfig);
        }
        candidate_work(&cfg)?;
        // The grid searcher is built per candidate ([`Pipeline::grid_search`]):
        // its configuration and `N` are checked here once.
        Grid::<N>::new(cfg.grid)?;
        Ok(Pipeline {
            cfg,
            extent,
            ring: RowRing::new(cfg.width)?,
            detector: Detector::new(cfg.width, cfg.height, cfg.detect)?,
            next_band: 0,
            reported: Vec::new(),
            stats: FrameStats::default(),
        })
    }

    /// The configuration.
    pub const fn config(&self) -> &PipelineConfig {
        &self.cfg
    }

    /// Counters of the current frame.
    pub const fn stats(&self) -> FrameStats {
        self.stats
    }

    /// The detector's work so far this frame.
    pub const fn detect_work(&self) -> DetectWork {
        self.detector.work()
    }

    /// The detector's per-frame work bound.
    pub const fn detect_work_bound(&self) -> DetectWork {
        DetectWork::bound(self.cfg.width, self.cfg.height, &self.cfg.detect)
    }

    /// Start a new frame.
    pub fn reset(&mut self) {
        self.ring.reset();
        self.detector.reset();
        self.next_band = 0;
        self.reported.clear();
        self.stats = FrameStats::default();
    }

    /// Push the next row; `emit` receives each marker as soon as it is
    /// estimated. After the frame's last row every waiting candidate has been
    /// estimated; call [`Pipeline::reset`] before the next frame.
    ///
    /// # Errors
    /// [`Error::RowLength`] for a row of the wrong length and
    /// [`Error::TooManyRows`] past the frame's height; the pipeline is
    /// unchanged and the frame can go on.
    ///
    /// # Work bound
    /// The detector's per-row work, plus one scan of the candidate list per
    /// band that became ready, plus the estimation of its candidates (see the
    /// module's `# Work bound`).
    pub fn push_row<F: FnMut(&Marker)>(
        &mut self,
        row: &[Sample],
        mut emit: F,
    ) -> Result<(), Error> {
        if row.len() != usize::from(self.cfg.width) {
            return Err(Error::RowLength {
                expected: self.cfg.width,
                got: u32::try_from(row.len()).unwrap_or(u32::MAX),
            });
        }
        if self.detector.is_complete() {
            return Err(Error::TooManyRows);
        }
        // The detector reads its raw rows from the ring (it keeps no copy):
        // the row goes into the ring first. Neither can fail now (length and
        // height checked; the ring holds the detector's 3 rows).
        self.ring.push(row)?;
        self.detector.push_row(&self.ring)?;
        self.stats.rows = self.stats.rows.saturating_add(1);
        let pushed = self.ring.rows_pushed();
        if pushed >= u32::from(self.cfg.height) {
            self.drain(u32::from(self.cfg.height), &mut emit);
        } else if let Some(ready) = pushed.checked_sub(self.extent.saturating_add(1)) {
            // Bands up to `ready - 1` have all their rows: band k needs rows
            // up to k + extent + 1 < pushed.
            self.drain(ready, &mut emit);
        }
        Ok(())
    }

    /// End the frame early (a sensor that stopped): estimate every waiting
    /// candidate on the rows that did arrive (missing rows count as outside
    /// the frame).
    pub fn finish<F: FnMut(&Marker)>(&mut self, mut emit: F) {
        self.drain(u32::from(self.cfg.height), &mut emit);
    }

    /// Estimate the candidates of bands `next_band..end`.
    fn drain<F: FnMut(&Marker)>(&mut self, end: u32, emit: &mut F) {
        // Bands advance by one per row, so this loop runs once per row except
        // at the frame's end, where it covers the last `extent + 1` bands.
        let first = self.next_band;
        let last = end.min(u32::from(self.cfg.height));
        for band in first..last {
            self.band(band, emit);
        }
        self.next_band = self.next_band.max(last);
        self.stats.dropped = self.detector.dropped();
    }

    /// Estimate the candidates whose centre row band is `band`, strongest first.
    fn band<F: FnMut(&Marker)>(&mut self, band: u32, emit: &mut F) {
        let mut todo: Vec<Candidate, CAP> = Vec::new();
        for c in self.detector.candidates() {
            let k = c.y.floor().to_num::<i32>();
            if u32::try_from(k).ok() == Some(band) {
                // `todo` has the capacity of the candidate list.
                let _ = todo.push(*c);
            }
        }
        for c in &todo {
            // A candidate inside a reported marker's mask disk is that
            // marker again (the reference skips it the same way): no work.
            if self.repeats_reported(c.x, c.y, MASK_SHARE, Length::ZERO) {
                self.stats.duplicates = self.stats.duplicates.saturating_add(1);
                continue;
            }
            if self.shadowed(c, band) {
                self.stats.shadowed = self.stats.shadowed.saturating_add(1);
                continue;
            }
            let Some(start) = self.screen(c) else {
                self.stats.screened = self.stats.screened.saturating_add(1);
                continue;
            };
            if self.stats.estimated >= self.cfg.max_estimates {
                self.stats.over_budget = self.stats.over_budget.saturating_add(1);
                continue;
            }
            self.stats.estimated = self.stats.estimated.saturating_add(1);
            match self.estimate(c, &start) {
                Some((fit, outcome, blur)) => self.report(c, fit, outcome, blur, emit),
                None => self.stats.rejected = self.stats.rejected.saturating_add(1),
            }
        }
    }

    /// The screens of one candidate: its grid search, then (where the grid
    /// window is in the frame, holds contrast and fits with `r2 >=
    /// min_screen_r2`) the scale ladder, whose start must fit with `r2 >=
    /// min_start_r2` and show a ring contrast of `min_screen_ring`. The
    /// start, or `None`.
    ///
    /// # Work bound
    /// At most [`grid_work`] evaluations and one scale ladder
    /// ([`scale_work`]).
    fn screen(&mut self, c: &Candidate) -> Option<Start> {
        let (g, done) = self.grid_search(c);
        self.stats.grid_evals = self.stats.grid_evals.saturating_add(done);
        let g = g.filter(|g| g.r2 >= self.cfg.accept.min_screen_r2)?;
        let start = search_scale(&self.ring, &ScaleSeed::from(&g), &self.cfg.scale);
        if let Ok(s) = &start {
            self.stats.model_evals = self.stats.model_evals.saturating_add(s.work.model_evals);
        }
        let a = &self.cfg.accept;
        start
            .ok()
            .filter(|s| s.r2 >= a.min_start_r2 && s.ring >= a.min_screen_ring)
    }

    /// The grid search of candidate `c` and its evaluations. The searcher's
    /// window and band lists (`92 N` bytes, [`crate::grid`], *RAM*) are the
    /// candidate's scratch: they live in this function's frame, which is
    /// gone before the scale ladder runs (it is never inlined, so that its
    /// frame is not the caller's), not in the pipeline's state.
    ///
    /// # Work bound
    /// At most [`grid_work`] evaluations.
    #[inline(never)]
    fn grid_search(&self, c: &Candidate) -> (Option<GridResult>, u32) {
        // `Pipeline::new` checked the configuration against `N`.
        let mut grid = Grid::<N>::checked(self.cfg.grid);
        let g = grid.search(&self.ring, c.x, c.y).ok().flatten();
        (g, grid.evaluations())
    }

    /// Refinement and acceptance of a candidate whose screens gave `start`.
    fn estimate(
        &mut self,
        c: &Candidate,
        start: &Start,
    ) -> Option<(Fit, JunctionOutcome, BlurOutcome)> {
        let fit = refine(&self.ring, &start.params, &self.cfg.refine).ok()?;
        self.stats.model_evals = self.stats.model_evals.saturating_add(fit.work.model_evals);
        let a = &self.cfg.accept;
        let p = &fit.params;
        let contrast = p.contrast.yw.saturating_sub(p.contrast.yb);
        let lim = a.max_shift.to_bits().unsigned_abs();
        let shift_ok =
            p.pose.x.abs_diff(c.x).to_bits() <= lim && p.pose.y.abs_diff(c.y).to_bits() <= lim;
        let r = &self.cfg.refine;
        let inside = |s: Length| s > r.s_min && s < r.s_max;
        let accepted = contrast >= a.min_contrast
            && fit.r2 >= a.min_r2
            && fit.visible >= a.min_visible
            && fit.ring >= a.min_ring
            && shift_ok
            && inside(p.pose.sx)
            && inside(p.pose.sy);
        if !accepted {
            return None;
        }
        let before = fit.work.model_evals;
        // Both stages run on every accepted fit (their work is counted
        // whole); where both would change it, the blurred fit wins only
        // with a likelihood ratio above [`BLUR_OVER_JUNCTION`] times the
        // junction's: under blur the blurred model's wins, in perspective
        // the lines'; where the blurred model's wins, its crossing is
        // fitted again with blurred lines.
        let (jfit, junction_outcome) = junction(&self.ring, &fit, &self.cfg.junction);
        let (bfit, blur) = deblur(&self.ring, &fit, &self.cfg.blur);
        let extra = bfit.work.model_evals.wrapping_sub(before);
        let moved = junction_outcome.moved_centre || junction_outcome.moved_theta;
        let blur_wins = blur.accepted
            && !(moved && blur.lr <= junction_outcome.lr.saturating_mul(BLUR_OVER_JUNCTION));
        let (mut out, outcome, blur) = if blur_wins {
            // The blurred fit's crossing: the blur stage's lines
            // ([`junction_blurred`]), so that a tilted marker under a lens
            // blur keeps the junction's position.
            let (bj, bo) = junction_blurred(&self.ring, &bfit, &self.cfg.junction, blur.w);
            (bj, bo, blur)
        } else {
            (
                jfit,
                junction_outcome,
                BlurOutcome {
                    accepted: false,
                    ..blur
                },
            )
        };
        // The blurred lines' fit is counted whole on every accepted fit
        // (run where the blur stage's fit wins), as the blur stage's.
        let jw = junction_work(&self.cfg.junction);
        out.work = jfit.work;
        out.work.model_evals = out
            .work
            .model_evals
            .saturating_add(extra)
            .saturating_add(jw.model_evals);
        out.work.pixel_visits = out
            .work
            .pixel_visits
            .saturating_add(bfit.work.pixel_visits.wrapping_sub(fit.work.pixel_visits))
            .saturating_add(jw.pixel_visits);
        self.stats.model_evals = self
            .stats
            .model_evals
            .saturating_add(out.work.model_evals.wrapping_sub(before));
        if outcome.moved_centre {
            self.stats.junction_moves = self.stats.junction_moves.saturating_add(1);
        }
        if blur.accepted {
            self.stats.blur_fits = self.stats.blur_fits.saturating_add(1);
            if blur.gains {
                self.stats.blur_gains = self.stats.blur_gains.saturating_add(1);
            }
        }
        Some((out, outcome, blur))
    }

    /// Whether a candidate at least [`SHADOW_RATIO`] times as strong as
    /// `c` (of band `band`) lies within [`PipelineConfig::shadow`] of it in
    /// a later band: that one is estimated after `c`, and `c` lies inside
    /// its mask disk if it is a marker (module docs, *Repeats and shadowed
    /// candidates*), unless another stronger candidate stands about
    /// symmetrically to that one about `c` ([`mirrors`]): `c` is then the
    /// centre between a sector line's two ends.
    ///
    /// # Work bound
    /// One pass over the candidate list (at most `CAP`) and one more per
    /// partner that would shadow `c`: at most `CAP^2` pair tests.
    fn shadowed(&self, c: &Candidate, band: u32) -> bool {
        let lim = i64::from(self.cfg.shadow.to_bits());
        if lim <= 0 {
            return false;
        }
        let lim2 = lim.saturating_mul(lim);
        // Strongest first (ties: earlier in raster order first): the
        // stronger candidates are the ones before `c`.
        let stronger = || self.detector.candidates().iter().take_while(|o| *o != c);
        stronger().any(|o| {
            let strong = o.response >= c.response.saturating_mul(SHADOW_RATIO);
            let later =
                strong && u32::try_from(o.y.floor().to_num::<i32>()).is_ok_and(|k| k > band);
            let (dx, dy) = offset(c, o);
            later
                && dx.saturating_mul(dx).saturating_add(dy.saturating_mul(dy)) < lim2
                && !stronger().any(|p| p != o && mirrors(c, o, p))
        })
    }

    /// Whether `(x, y)` lies within `share` of the smaller semi-axis of a
    /// marker reported this frame, or within `r` of its centre.
    fn repeats_reported(&self, x: Coord, y: Coord, share: Length, r: Length) -> bool {
        self.reported.iter().any(|&(rx, ry, rs)| {
            let dx = i64::from(rx.to_bits()).saturating_sub(i64::from(x.to_bits()));
            let dy = i64::from(ry.to_bits()).saturating_sub(i64::from(y.to_bits()));
            let d2 = dx.saturating_mul(dx).saturating_add(dy.saturating_mul(dy));
            let lim = i64::from(r.max(rs.saturating_mul(share)).to_bits());
            d2 < lim.saturating_mul(lim)
        })
    }

    /// Emit `fit` unless it repeats a marker already reported (a centre
    /// within 0.7 of the smaller semi-axis of either).
    fn report<F: FnMut(&Marker)>(
        &mut self,
        c: &Candidate,
        fit: Fit,
        junction: JunctionOutcome,
        blur: BlurOutcome,
        emit: &mut F,
    ) {
        let p = &fit.params.pose;
        let s = p.sx.min(p.sy);
        let r = s.saturating_mul(SECTOR_SHARE);
        if self.repeats_reported(p.x, p.y, SECTOR_SHARE, r) {
            self.stats.duplicates = self.stats.duplicates.saturating_add(1);
            return;
        }
        let _ = self.reported.push((p.x, p.y, s));
        self.stats.reported = self.stats.reported.saturating_add(1);
        emit(&Marker {
            candidate: *c,
            fit,
            junction,
            blur,
            emitted_at_row: self.stats.rows,
        });
    }

    /// Line-buffer RAM of the detector, bytes.
    pub const fn detector_ram() -> usize {
        line_buffer_bytes(W, L)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(x: f64, y: f64) -> Candidate {
        Candidate {
            x: Coord::from_num(x),
            y: Coord::from_num(y),
            response: 1,
        }
    }

    /// The symmetric pair test: the midpoint of `o` and `p` within
    /// `max(2 px, 0.15 |o - c|)` of `c`, whatever the direction; the pairs
    /// measured about the two smeared centres the rule saves (robustness
    /// scene *motion blur 8 px*, frames 6 and 9) pass, a line end's own
    /// outward mirror does not.
    #[test]
    fn a_pair_mirrors_about_a_centre_within_its_tolerance() {
        let c = cand(100.0, 200.0);
        for deg in (0..360).step_by(15) {
            let (sn, cs) = f64::from(deg).to_radians().sin_cos();
            for r in [5.0, 12.0, 20.0, 40.0] {
                let o = cand(100.0 + r * cs, 200.0 + r * sn);
                // The tolerance on the midpoint, less and more a hair.
                let tol = f64::max(2.0, 0.15 * r);
                let (tn, tc) = f64::from(deg + 90).to_radians().sin_cos();
                for (k, want) in [(0.98, true), (1.02, false)] {
                    let m = k * tol;
                    // `p` such that the midpoint is `m` off `c`, sideways.
                    let p = cand(100.0 - r * cs + 2.0 * m * tc, 200.0 - r * sn + 2.0 * m * tn);
                    assert_eq!(mirrors(&c, &o, &p), want, "{deg} deg, r {r}, k {k}");
                }
            }
        }
        // Frame 6: the centre candidate and its sector line's two ends.
        let c6 = cand(492.8, 67.1);
        assert!(mirrors(&c6, &cand(474.9, 69.9), &cand(508.2, 65.1)));
        // Frame 9.
        let c9 = cand(503.2, 100.6);
        assert!(mirrors(&c9, &cand(492.9, 108.0), &cand(511.2, 96.1)));
        // A sector line's end between its centre and nothing: a candidate
        // twice as far out does not pair with the centre.
        assert!(!mirrors(
            &cand(100.0, 210.0),
            &cand(100.0, 200.0),
            &cand(100.0, 240.0)
        ));
    }

    /// The 640x480 configuration for diameters 16–96 px: the ring its
    /// extent needs (162 rows), the detector lines of `d_min = 16` (7), 64
    /// candidates and the grid window of `d_min = 16` (51 pixels) fit in
    /// 128 KiB of state.
    #[test]
    fn ram_of_640x480_d16_96_is_at_most_128_kib() {
        let mut cfg = PipelineConfig::new(640, 480, Length::lit("16"), Length::lit("96"), 64);
        assert_eq!(cfg.ring_rows(), Ok(162));
        // The default's outer circle (radius 5) needs 11 lines: 10,240
        // bytes more than the 128 KiB build holds.
        assert_eq!(cfg.detect.lines(), 11);
        type Wide = Pipeline<640, 162, 11, 64, 51>;
        assert!(Wide::new(cfg).is_ok());
        assert_eq!(Wide::RAM_BYTES, 136_432);
        cfg.detect = cfg.detect.without_outer();
        assert_eq!(cfg.detect.lines(), 7);
        assert_eq!(crate::grid::window_capacity(cfg.grid.window), 51);
        type P = Pipeline<640, 162, 7, 64, 51>;
        assert!(P::new(cfg).is_ok());
        // Ring 103,680, detector line buffers 640 * (4 * 7 + 4) = 20,480.
        assert_eq!(P::detector_ram(), 20_480);
        assert_eq!(P::RAM_BYTES, 126_192);
        const { assert!(P::RAM_BYTES <= 131_072) };
    }

    /// The 640x480 configuration for diameters 16–64 px with the default
    /// detector: a 112-row ring, and state plus the stack the emulated
    /// Cortex-M4 measured on the VGA frame (23,092 bytes; `firmware/mcu`
    /// fails when the sum passes 128 KiB) within 128 KiB.
    #[test]
    fn ram_of_640x480_d16_64_with_its_stack_is_at_most_128_kib() {
        let cfg = crate::selftest::vga_config_64();
        assert_eq!(cfg.ring_rows(), Ok(112));
        assert_eq!(cfg.detect.lines(), 11);
        type P = crate::selftest::VgaPipeline64;
        assert!(P::new(cfg).is_ok());
        // Ring 71,680, detector line buffers 640 * (4 * 11 + 4) = 30,720;
        // 16 bytes more than on the 32-bit target (104,416 there).
        assert_eq!(P::detector_ram(), 30_720);
        assert_eq!(P::RAM_BYTES, 104_432);
        const { assert!(P::RAM_BYTES - 16 + 23_092 <= 131_072) };
    }
}
