//! Stage 1, detect: candidate marker centres from a stream of rows.
//!
//! The integer counterpart of `quadmark_host::reference::detect`: the same
//! ChESS response on the same 16 ring samples of a 3x3 box-filtered frame, the
//! same non-maximum suppression and the same quadratic sub-pixel peak, fed
//! one row at a time with no frame buffer.
//!
//! # Arithmetic
//! The box filter keeps the 3x3 SUM of raw samples ([`BoxSum`], `0..=2295`),
//! and the response is scaled to be exact in integers:
//!
//! `R9 = 9 SR - 9 DR - |9 sum(ring) - 16 sum(3x3 of box sums)|`
//!
//! with `SR`, `DR` the reference's sum and diff responses on box sums. The
//! reference works on box MEANS of intensities (`sample / 255`), i.e. on box
//! sums divided by `9 * 255`, and its mean response is `16 MR = |sum(ring) / 16
//! \- sum(3x3) / 9| * 16`; multiplying its `R = SR - DR - 16 MR` by `9 * 9 * 255`
//! gives `R9` exactly ([`RESPONSE_PER_UNIT`] = 20655). The threshold is
//! converted once ([`threshold_from_thousandths`]).
//!
//! # Outer circle
//! A marker smeared by motion blur (or a strong lens blur) blends its
//! sectors over a circle shorter than the smear: under 8 px of motion the
//! response of the `round(0.175 d_min)` circle at the centre falls to about
//! zero and 39 of 80 markers of 24–48 px were never candidates (robustness
//! scenes, `d_min` 20, circle of 4 px). With [`DetectConfig::outer_radius`]
//! (`round(0.3 d_min)` by default, 6 px there) a second circle of 16
//! samples is evaluated on the same box sums and the same 3x3 neighbourhood,
//! and a pixel's response is the larger of the two circles' responses: the
//! wide circle still sees the sectors of a smeared marker (its samples lie
//! beyond the smear's half length), the small one keeps the smallest and
//! most foreshortened markers, whose sector disk the wide circle overreaches.
//! Measured: 78 of 80 smeared markers found, no other scene's count lower.
//! Where the frame has room for the inner circle only (the `R - r` rows and
//! columns inside the wider margin, `R` the outer radius), the inner
//! circle's response stands alone, so a marker centred there is found as
//! before. The suppression and the threshold take the combined response.
//!
//! The wide circle also responds at the ends of a marker's sector lines
//! (0.64–0.74 semi-axes from its centre), where it sees the white sector,
//! the black ring and the white quiet zone as four alternating regions: the
//! bench frame's 8 markers make 26 such candidates (3 with the small circle
//! alone). They never become markers (the scale ladder's start there fits
//! with `r2` at most 0.09, a marker's at least 0.72) and the pipeline spends
//! no grid search on them: those below their centre are repeats of the
//! reported marker, those above are shadowed by it ([`crate::pipeline`]).
//!
//! # Streaming
//! Below, `R` = [`DetectConfig::reach`] (the larger radius; `r` without an
//! outer circle) and `r` the inner radius. When row `y` arrives, box row
//! `y - 1` is formed (from raw rows `y - 2 ..= y` of the [`RowSource`]:
//! each box sum once), then the responses of row `c = y - 1 - R` (they read
//! box rows `c - R ..= c + R`), then the maxima of row `j = c - n` are
//! confirmed (they read response rows `j - n ..= j + n`). Candidates of
//! row `j` are therefore final [`Detector::latency_rows`] `= 1 + R + n`
//! rows later. The last row of the frame forms the `R - r` response rows
//! left (the inner circle alone: the outer one does not fit there), each
//! followed by the suppression of the row `n` above it, then flushes the `n`
//! rows still open (rows past the frame are absent, as in the reference).
//!
//! Responses are zero where the inner circle does not fit (a margin of `r +
//! 1`, as in the reference): only rows and columns `r + 1 ..= len - r - 2`
//! are evaluated, and the other columns of a response row are written as
//! zero; the outer circle is evaluated in rows and columns `R + 1 ..= len -
//! R - 2`. As a circle reads box rows `c ± R` at most, box rows 0 and `h -
//! 1` (the only ones where the reference's vertical edge replication
//! matters) are never read and never formed; likewise the box columns
//! read, `1 ..= len - 2`, never reach the edge, so no box sum needs the
//! reference's column clamp.
//!
//! # Evaluation order
//! Every stage runs as whole-row passes over slices (no per-pixel branch or
//! bounds check), which a compiler maps to SIMD and an FPGA to a pipeline:
//! the box sums of the new box row by blocks of `BLOCK` (128) columns, a
//! vertical and a horizontal 3-tap pass over its three raw rows (its columns
//! `1 ..= w - 2` are all interior: no clamp); the responses by blocks of
//! `BLOCK` columns straight from the stored box-sum rows, one pass over the
//! 25 shifted box-sum lines (each masked to its 12 box-sum bits) accumulating
//! `SR - DR` (as maxima, see `responses`), the ring sum and the local sum,
//! exact in 16 bits, then one pass to `R9` in `i32`, biased and stored
//! straight into the `lows` line (its top 4 bits into a stack block, then
//! or-ed into the box row, which the ring also reads); the suppression by
//! chunks, as described below (its one branch per chunk skips the chunks
//! without a response above the threshold). Counters are added per row.
//!
//! # Line slots
//! Slot `b % L` holds box row `b` (`boxes`, 12 bits of each `u16`) and
//! response row `b - R`, biased to 20 unsigned bits (the response plus
//! `2^19`, [`RESPONSE_BIAS`]): its low 16 bits in `lows`, its top 4 in the
//! top bits of the `boxes` word. Both are written at the arrival of row
//! `b + 1`. Box row `b` is last read by the responses of row `b + R` (at the
//! arrival of row `b + 2R + 1`), response row `b - R` by the suppression of
//! row `b - R + n` (at the arrival of row `b + 2n + 1`, the flush of the
//! last row reading no later row); the slot is rewritten at the arrival of
//! row `b + L + 1`, after both, as `L >= 2 max(R, n) + 1`. At the frame's
//! end the last `R - r` response rows go into the slots of box rows past
//! the frame (keeping the 12 box-sum bits there, which no later response
//! reads as `L >= R + r + 1`), and the suppression then reads `2n` rows
//! above them (`L >= R - r + 2n + 1`, [`DetectConfig::lines`]). The biased
//! response is monotonic in the response, so the suppression takes its
//! column maxima on the biased words and unbiases once.

//! # Non-maximum suppression
//! A pixel is a candidate when its response is at least the threshold, larger
//! than every response before it in raster order within the `(2n+1)^2`
//! window, and not smaller than every response after it (ties go to the first
//! in raster order, as in the reference). Out-of-frame neighbours are absent
//! in the reference; here they read as zero, which is the same because the
//! threshold is positive ([`DetectConfig`] refuses anything else). For
//! integers `v >= x` is `v > x - 1`, so the whole test is `v > M` with `M` the
//! maximum of: the threshold minus one, the responses of the `n` rows above
//! and of the `n` columns before the pixel in its row, and those of the `n`
//! rows below and of the pixel's row (itself included: `v > v - 1`), minus
//! one, all within the window. It is separable and pixel-value independent. Per
//! centre row, the row's responses are unbiased into the scratch line once;
//! then by chunks of `CHUNK` (128) columns, on the stack:
//! 1. a chunk with no response above the threshold minus one has no
//!    candidate and is skipped (one pass over its centre responses): the
//!    steps below, the bulk of the suppression, run only where a response
//!    reaches the threshold, the work bound being the frame where every
//!    chunk does;
//! 2. `D` of the chunk's columns and `n` either side (recomputed, not
//!    carried) = column maxima of the rows above, and of the rows below and
//!    the centre row minus one (passes over up to five rows at a time); 0
//!    in the columns outside `c0 ..= c1` (below the positive threshold, it
//!    never decides a test, as the reference's absent neighbours do not);
//! 3. the windowed maxima of `D` over `2n + 1` columns, by passes that widen
//!    the window up to three times each (`ceil(log3(2n + 1))` widenings, the
//!    last one left to step 4), the first from `D` into a second stack line,
//!    the others in place;
//! 4. the test, `v` above each remaining term: the taps of the last
//!    widening, the `n` centre-row columns before the pixel (from the
//!    scratch line) and the threshold minus one (for `n <= 4` no maximum is
//!    formed; for `n > 4` it is, in the flag line), as flags on the stack;
//!    the (rare) columns that pass become candidates one by one, in column
//!    order.
//!
//! Columns whose window would reach left of column 0 (only when `n > r + 1`)
//! are tested one at a time on the stored rows, before the chunks.
//!
//! # Adaptive threshold
//! With [`DetectConfig::adaptive`] (the default), the threshold follows the
//! frame's noise: on a sensor image the ChESS response of the background
//! is noise, its median magnitude grows with the noise (about `0.03 + 4.2
//! sigma` intensity units on the robustness scenes) and structure barely
//! moves it (a marker or a clutter object covers a small part of a frame),
//! and the noise's own local maxima lie a fixed factor above it. Every
//! [`NOISE_STRIDE`]-th evaluated column of each response row goes into a
//! histogram of `|R|` ([`NoiseMeter`]: [`NOISE_BINS`] bins of `2^10`
//! [`Response`] units, [`NOISE_METER_BYTES`]); each row's suppression takes
//! [`NoiseMeter::threshold`] of the rows formed so far (the response rows up
//! to `j + n` for centre row `j`): `clamp(ceil(gain * med / 1000), floor,
//! cap)`. Until [`NOISE_WARMUP`] samples are in, [`DetectConfig::threshold`]
//! applies: the first 13 response rows of a 640-wide frame, every row of a
//! window narrower than about 100 px (a Monte Carlo window, the 96x96 test
//! vector). At the end of a row with [`NOISE_HALVE_AT`] samples or more the
//! bins are halved (rounded up),
//! which keeps them in `u16` and weighs the latest rows most: on a frame
//! whose noise changes from top to bottom the threshold follows it. The
//! frame's candidates then depend on the rows above them only, and the
//! reference does the same integer bookkeeping on `round(20655 R)`.
//! Candidates are confirmed as before: the work per row grows by `w / 16`
//! histogram updates and one scan of the bins, fixed by the configuration.
//!
//! # RAM (line buffers)
//! `W * (4 L + 4)` bytes for `Detector<W, L, CAP>`: `L` slots of a box-sum
//! row and a response row (two `u16` lines, see above) and one `i32`
//! scratch line of the suppression (the centre row's unbiased responses). `L =
//! 2 max(r, n) + 1` ([`DetectConfig::lines`]), `r` the larger radius: the
//! outer circle costs `8 W` bytes per pixel of radius it adds (640 px,
//! `d_min` 16: 5 px instead of 3, 11 slots instead of 7, 10,240 bytes; see
//! [`DetectConfig::without_outer`] for a build that cannot hold them). Plus `CAP` candidates of 12
//! bytes and the noise histogram ([`NOISE_METER_BYTES`], 132 bytes). See
//! [`line_buffer_bytes`]. The raw rows are not copied:
//! [`Detector::push_row`] reads the 3 it needs from a [`RowSource`] (the
//! pipeline's ring).
//!
//! # Stack
//! During [`Detector::push_row`] only, fixed by the build (`W`, `L`, not the
//! pixels), the larger of: the response passes' block (its biased responses,
//! 512 bytes, their top bits, 256 bytes, three `u16` accumulators, 768
//! bytes, and the per-row tables of both circles' positions, 656 bytes), the
//! box pass's vertical sums (260 bytes), and
//! the suppression's chunk lines (`D` and its window maxima, 768 bytes each,
//! the test flags, 512 bytes, the in-place passes' chunk for `n > 4`, 516
//! bytes) and `4 L` row references: about 4 KiB for `Detector<640, 15, _>`
//! on a 64-bit host, less on a 32-bit MCU.

use heapless::Vec;

use crate::capture::RowRing;
use crate::error::Error;
use crate::format::{
    sin_cos, Angle, BoxSum, Coord, Length, Response, Sample, Trig, RESPONSE_PER_UNIT,
};
use crate::model::div_round;

/// Detector settings, fixed for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetectConfig {
    /// Radius of the sampling circle, pixels (at least 1).
    pub radius: u16,
    /// Radius of a second, wider circle, pixels; 0: none. With it, a
    /// pixel's response is the larger of the two circles' (module docs,
    /// *Outer circle*).
    pub outer_radius: u16,
    /// Smallest response kept, in [`Response`] units (at least 1).
    pub threshold: Response,
    /// A candidate must be the largest response within this many pixels (at
    /// least 1).
    pub nms_radius: u16,
    /// The threshold that follows the frame's noise (see *Adaptive
    /// threshold* in the module docs); `None`: `threshold` throughout.
    /// While it has too few samples, `threshold` applies.
    pub adaptive: Option<Adaptive>,
}

/// The noise-following threshold: `clamp(ceil(gain * med / 1000), floor,
/// cap)`, `med` the median `|R|` of the frame's rows so far (module docs,
/// *Adaptive threshold*).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Adaptive {
    /// Lowest threshold, [`Response`] units (at least 1).
    pub floor: Response,
    /// Highest threshold, [`Response`] units (at least `floor`).
    pub cap: Response,
    /// Threshold per unit of the median `|R|`, thousandths (at least 1).
    pub gain: u16,
}

impl Adaptive {
    /// The defaults: floor 0.4 (the fixed threshold's), cap 2.0 (intensity
    /// units), gain 1.2: the threshold rises with the noise, never below
    /// where it was.
    ///
    /// Measured on the robustness scenes (10 frames each, the f64 detector
    /// with the same row thresholds): the median `|R|` is about `0.03 + 4.2
    /// sigma` for noise `sigma`, and structure barely moves it (0.28 with 40
    /// clutter objects and 16 look-alikes against 0.23 without, at sigma
    /// 0.05). Other candidates per frame at sigma 0.2: 68.6 with a fixed
    /// 0.6, 10.7 with this rule and a floor of 0.6; at sigma 0.3: 268.7 and
    /// 13.5 (most of them in the warm-up rows), every marker kept, the
    /// weakest at 1.26 times its row's threshold (with a gain of 1.4 one
    /// marker of 80 fell below it at sigma 0.3).
    ///
    /// The floor decides where the noise is low, and small blurred markers
    /// respond weakly: 16–20 px markers under a 2 px blur peak at 0.14–0.58
    /// with the default circles of 3 and 5 px. With a floor of 0.6, 102 of
    /// 120 such markers were found (fixed engine, robustness scene); with
    /// 0.4, 111 (0.3: 113), and one more of 80 under a 3 px blur and under
    /// 8 px of motion blur, with no false positive in any scene. The cost:
    /// on the bench frame nothing (no other candidate lies between 0.4 and
    /// 0.6), under noise sigma 0.2 about 7 more candidates per frame for the
    /// grid screen (+7 % time; +21 % with 0.3).
    pub const DEFAULT: Adaptive = Adaptive {
        floor: threshold_from_thousandths(400),
        cap: threshold_from_thousandths(2000),
        gain: 1200,
    };
}

/// The reference's threshold `t / 1000` (intensity units) in [`Response`]
/// units, rounded up: the reference keeps `R >= t / 1000`, i.e. `R9 >=
/// t * 20655 / 1000`, i.e. `R9 >= ceil(t * 20655 / 1000)`. 600 (the default
/// 0.6) gives 12393 exactly, the default 400 8262.
pub const fn threshold_from_thousandths(t: u32) -> Response {
    // t < 2^32 and 20655 < 2^15: the product fits u64.
    let v = (t as u64).saturating_mul(RESPONSE_PER_UNIT as u64);
    let q = match v.saturating_add(999).checked_div(1000) {
        Some(q) => q,
        None => 0,
    };
    if q > i32::MAX as u64 {
        i32::MAX
    } else {
        q as i32
    }
}

impl DetectConfig {
    /// The reference's default threshold, 0.4 in intensity units (see [`Adaptive::DEFAULT`]).
    pub const DEFAULT_THRESHOLD: Response = threshold_from_thousandths(400);

    /// Defaults for markers of diameter at least `d_min` (the reference's
    /// `DetectConfig::for_diameters`): the circle at half the smallest
    /// sector-disk radius, `radius = max(3, round(0.175 d_min))` (exact
    /// rational rounding, half away from zero), `nms_radius = max(radius, 3)`,
    /// threshold 0.4 until the [`Adaptive::DEFAULT`] threshold has its
    /// samples; the outer circle at `round(0.3 d_min)` where that exceeds
    /// `radius + 1` (from `d_min` = 15 px on), else none.
    pub fn for_diameters(d_min: Length) -> DetectConfig {
        // 0.175 = 7 / 40; d_min < 2^15 px, so 7 * bits < 2^34.
        let bits = i128::from(d_min.to_bits()).max(0);
        let r = div_round(bits.saturating_mul(7), 40i128 << 16);
        let radius = u16::try_from(r).unwrap_or(u16::MAX).max(3);
        // 0.3 = 3 / 10.
        let o = div_round(bits.saturating_mul(3), 10i128 << 16);
        let outer = u16::try_from(o).unwrap_or(u16::MAX);
        DetectConfig {
            radius,
            outer_radius: if outer > radius.saturating_add(1) {
                outer
            } else {
                0
            },
            threshold: Self::DEFAULT_THRESHOLD,
            nms_radius: radius.max(3),
            adaptive: Some(Adaptive::DEFAULT),
        }
    }

    /// The larger circle's radius, `max(radius, outer_radius)`: a response
    /// reads the box sums that far from its pixel.
    pub const fn reach(&self) -> u16 {
        if self.outer_radius > self.radius {
            self.outer_radius
        } else {
            self.radius
        }
    }

    /// The same configuration without the outer circle.
    pub const fn without_outer(self) -> DetectConfig {
        DetectConfig {
            outer_radius: 0,
            ..self
        }
    }

    /// Line buffers this configuration needs (the `L` of [`Detector`]):
    /// `2 max(reach, nms_radius) + 1`, and at least `reach - radius + 2
    /// nms_radius + 1` (at the frame's end the rows where only the inner
    /// circle fits are formed after the last regular one, and the
    /// suppression then reads `2 nms_radius` rows below them; more than
    /// the first only where `nms_radius` exceeds `radius`).
    pub const fn lines(&self) -> usize {
        let reach = self.reach() as usize;
        let n = self.nms_radius as usize;
        let m = if reach > n { reach } else { n };
        let base = m.saturating_mul(2).saturating_add(1);
        let end = reach
            .saturating_sub(self.radius as usize)
            .saturating_add(n.saturating_mul(2))
            .saturating_add(1);
        if end > base {
            end
        } else {
            base
        }
    }

    /// Rows between the arrival of a row and the confirmation of that row's
    /// candidates: `1 + reach + nms_radius`.
    pub const fn latency_rows(&self) -> u32 {
        1u32.saturating_add(self.reach() as u32)
            .saturating_add(self.nms_radius as u32)
    }
}

/// A candidate centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
// defmt::Format: by hand in `defmt_impls` (fixed-point fields print as raw bits).
pub struct Candidate {
    /// Column, pixels (sub-pixel from a quadratic fit of the response peak,
    /// within half a pixel of the peak pixel).
    pub x: Coord,
    /// Row, pixels.
    pub y: Coord,
    /// Response at the peak pixel.
    pub response: Response,
}

/// The work of a frame, counted as it is done: each count is a number of
/// inner-loop evaluations whose cost is fixed (see [`Detector`]'s `# Work
/// bound`). It depends on the frame size and the configuration only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetectWork {
    /// 3x3 box sums formed.
    pub box_sums: u32,
    /// ChESS responses evaluated.
    pub responses: u32,
    /// Pixels tested for a local maximum.
    pub nms_tests: u32,
    /// Of the responses, those that evaluated the outer circle too.
    pub outer_responses: u32,
}

impl DetectWork {
    /// The work of a whole `width x height` frame: `m = width - 2r - 2`
    /// responses in each of the `height - 2r - 2` rows where the (inner)
    /// ring fits and as many suppression tests (zero where negative), of
    /// them `(width - 2R - 2) (height - 2R - 2)` with the outer circle
    /// (radius `R`) too; when there is any response, each box sum the rings
    /// read once: `(width - 2) (height - 2)`.
    ///
    /// # Work bound
    /// Constant: no loop.
    pub const fn bound(width: u16, height: u16, cfg: &DetectConfig) -> DetectWork {
        let (w, h) = (width as u32, height as u32);
        let inner = evaluated(w, h, cfg.radius);
        let outer = if cfg.outer_radius > 0 {
            evaluated(w, h, cfg.reach())
        } else {
            0
        };
        let boxes = if inner > 0 {
            w.saturating_sub(2).saturating_mul(h.saturating_sub(2))
        } else {
            0
        };
        DetectWork {
            box_sums: boxes,
            responses: inner,
            nms_tests: inner,
            outer_responses: outer,
        }
    }
}

/// Pixels of a `w x h` frame where a circle of radius `r` fits (a margin
/// of `r + 1`).
const fn evaluated(w: u32, h: u32, r: u16) -> u32 {
    let m2 = (r as u32).saturating_add(1).saturating_mul(2);
    w.saturating_sub(m2).saturating_mul(h.saturating_sub(m2))
}

/// Bytes of line buffers a `Detector<W, L, _>` holds: `W * (4 L + 4)` (`L`
/// slots of a box-sum row and a response row, two `u16` lines, and one
/// `i32` scratch line; the raw rows are read from the caller's
/// [`RowSource`]).
pub const fn line_buffer_bytes(w: usize, lines: usize) -> usize {
    let per_column = lines.saturating_mul(4).saturating_add(4);
    w.saturating_mul(per_column)
}

/// The streaming detector for frames up to `W` samples wide, with `L` line
/// buffers (`L >= DetectConfig::lines()`) and room for `CAP` candidates.
///
/// # Work bound
/// Per row pushed: `width - 2` box sums (6 adds each; none in frames too
/// small for a response); for rows `r+1..=h-r-2` (`r` the inner radius),
/// `width - 2r - 2` responses (25 box-sum reads, 13 absolute values, about
/// 50 adds and 4 multiplies each; where the outer circle of radius `R`
/// fits, rows and columns `R+1..=len-R-2`, 16 reads, 12 maxima, about 30
/// adds and one maximum more) and, `n` rows later, as many suppression
/// tests (per column about `2n + 1` maxima for `D`, `2 ceil(log3(2n + 1))`
/// for its window and, for `n <= 4`, 8 comparisons for the test); the last
/// row adds the `R - r` response rows left and the suppression of `R - r +
/// n` rows (the suppression's maxima and test are skipped
/// in the chunks of `CHUNK` columns with no response above the threshold
/// minus one: the bound is that of a frame where none is skipped). Each
/// candidate found adds one quadratic peak (2 divisions) and one ordered
/// insertion (at most `CAP` moves). [`DetectWork::bound`] gives the per-frame
/// counts, which [`Detector::work`] reproduces whatever the pixels hold.
#[derive(Debug, Clone)]
pub struct Detector<const W: usize, const L: usize, const CAP: usize> {
    cfg: DetectConfig,
    width: u16,
    height: u16,
    /// `(dx, dy)` of ring samples `0..8`; sample `k + 8` lies at `(-dx, -dy)`.
    pairs: Offsets,
    /// The outer circle's, where it has one.
    outer: Option<Offsets>,
    /// Box-sum row `b` in slot `b % L` (its low 12 bits), below the top 4
    /// bits of the biased response row `b - r` ([`RESPONSE_BIAS`]).
    boxes: [[BoxSum; W]; L],
    /// The low 16 bits of the biased response row `b - r`, slot `b % L`.
    lows: [[u16; W]; L],
    /// Scratch line of the suppression (the centre row's unbiased responses).
    scratch: [Response; W],
    /// Rows pushed since the last reset.
    rows: u16,
    candidates: Vec<Candidate, CAP>,
    dropped: u32,
    work: DetectWork,
    /// The frame's `|R|` histogram, for the adaptive threshold.
    noise: NoiseMeter,
}

/// Bins of the `|R|` histogram of the adaptive threshold.
pub const NOISE_BINS: usize = 64;
/// Index of the last bin.
const LAST_NOISE_BIN: u32 = NOISE_BINS as u32 - 1;
/// log2 of a bin's width in [`Response`] units: 1024 = 0.0496 intensity
/// units; the last bin takes every `|R|` from 63 widths (3.12) on.
pub const NOISE_BIN_SHIFT: u32 = 10;
/// Every this many evaluated columns of a response row is a sample.
pub const NOISE_STRIDE: usize = 16;
/// Most samples a row gives: `2^15 / NOISE_STRIDE` (frames are narrower
/// than `2^15`).
pub const MAX_ROW_SAMPLES: usize = (1 << 15) / NOISE_STRIDE;
/// Samples the histogram needs before the adaptive threshold applies.
pub const NOISE_WARMUP: u32 = 512;
/// At the end of a row with this many samples every bin is halved (rounded
/// up), so that the counts stay within `u16` and the latest rows weigh the
/// most.
pub const NOISE_HALVE_AT: u32 = 16384;

/// Bytes of a [`NoiseMeter`]: the bins and the total.
pub const NOISE_METER_BYTES: usize = 2 * NOISE_BINS + 4;

/// The histogram of `|R|` over the sampled responses of the rows so far
/// (module docs, *Adaptive threshold*).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoiseMeter {
    bins: [u16; NOISE_BINS],
    total: u32,
}

impl Default for NoiseMeter {
    fn default() -> Self {
        Self::new()
    }
}

impl NoiseMeter {
    /// An empty histogram.
    pub const fn new() -> Self {
        NoiseMeter {
            bins: [0; NOISE_BINS],
            total: 0,
        }
    }

    /// Count response `r` ([`Response`] units): [`NoiseMeter::add_row`] of
    /// one sample.
    pub fn add(&mut self, r: Response) {
        self.add_row(core::iter::once(r));
    }

    /// Count the samples of one row ([`Response`] units, at most
    /// [`MAX_ROW_SAMPLES`]), then halve every bin (rounded up) if the total
    /// has reached [`NOISE_HALVE_AT`].
    ///
    /// # Work bound
    /// Constant per sample; [`NOISE_BINS`] halvings every `NOISE_HALVE_AT /
    /// 2` samples or so.
    pub fn add_row(&mut self, samples: impl Iterator<Item = Response>) {
        for r in samples.take(MAX_ROW_SAMPLES) {
            let b = (r.unsigned_abs() >> NOISE_BIN_SHIFT).min(LAST_NOISE_BIN);
            if let Some(x) = self.bins.get_mut(b as usize) {
                // Every bin is below NOISE_HALVE_AT = 2^14 before the row
                // and gains at most MAX_ROW_SAMPLES = 2^11: below 2^16.
                *x = x.wrapping_add(1);
            }
            // Below 2^14 + 2^11 likewise.
            self.total = self.total.wrapping_add(1);
        }
        if self.total >= NOISE_HALVE_AT {
            let mut total = 0u32;
            for x in &mut self.bins {
                *x = x.div_ceil(2);
                total = total.saturating_add(u32::from(*x));
            }
            self.total = total;
        }
    }

    /// Samples counted (after the halvings).
    pub const fn total(&self) -> u32 {
        self.total
    }

    /// The threshold `a` gives for these samples, `None` below
    /// [`NOISE_WARMUP`] of them: the median bin `b` (the first whose
    /// cumulative count reaches half the total), its centre `med = 1024 b +
    /// 512`, then `clamp(ceil(gain med / 1000), floor, cap)`.
    ///
    /// # Work bound
    /// At most [`NOISE_BINS`] additions.
    pub fn threshold(&self, a: &Adaptive) -> Option<Response> {
        if self.total < NOISE_WARMUP {
            return None;
        }
        let mut cum = 0u32;
        let mut med = LAST_NOISE_BIN;
        for (b, &x) in (0u32..).zip(&self.bins) {
            cum = cum.saturating_add(u32::from(x));
            if cum.saturating_mul(2) >= self.total {
                med = b;
                break;
            }
        }
        // med < 2^16 and gain < 2^16: below 2^32 in u64.
        let centre = u64::from(med << NOISE_BIN_SHIFT | 1 << (NOISE_BIN_SHIFT - 1));
        let t = (centre.saturating_mul(u64::from(a.gain))).div_ceil(1000);
        let t = Response::try_from(t).unwrap_or(Response::MAX);
        Some(t.clamp(a.floor, a.cap.max(a.floor)))
    }
}

/// Inclusive index range `margin ..= len - 1 - margin`, `None` when empty.
const fn span(len: u16, margin: usize) -> Option<(usize, usize)> {
    match (len as usize).checked_sub(margin.saturating_add(1)) {
        Some(hi) if hi >= margin => Some((margin, hi)),
        _ => None,
    }
}

const fn within(s: Option<(usize, usize)>, v: usize) -> bool {
    match s {
        Some((lo, hi)) => v >= lo && v <= hi,
        None => false,
    }
}

/// Ring-buffer slot of `row` among `K`.
fn slot<const K: usize>(row: usize) -> Option<usize> {
    row.checked_rem(K)
}

/// `round(r * t)`, half away from zero (as `f64::round`); `t` has 30
/// fractional bits and is exact at the table points used (multiples of 22.5
/// deg), so this equals the reference's rounding of `r cos`, `r sin` (tested
/// for every radius up to 255).
fn round_mul(r: u16, t: Trig) -> isize {
    let p = i64::from(r).saturating_mul(i64::from(t.to_bits()));
    let mag = p.unsigned_abs().saturating_add(1 << 29) >> 30;
    let mag = isize::try_from(mag).unwrap_or(isize::MAX);
    if p < 0 {
        mag.saturating_neg()
    } else {
        mag
    }
}

/// The reference's `ring_offsets` for samples `0..8`, counter-clockwise from
/// `+x` (y down); sample `k + 8` is the point reflection of sample `k`.
fn ring_pairs(r: u16) -> [(isize, isize); 8] {
    let mut out = [(0, 0); 8];
    for (k, o) in (0u16..).zip(out.iter_mut()) {
        // 22.5 deg = 2^16 / 8 LSB; k < 8 stays below 180 deg.
        let (s, c) = sin_cos(Angle(k.wrapping_mul(8192)));
        *o = (round_mul(r, c), round_mul(r, s));
    }
    out
}

/// Ring offsets as stored: `|dx|, |dy| <= MAX_RADIUS = 32`, exact in `i8`.
type Offsets = [(i8, i8); 8];

/// [`ring_pairs`] as [`Offsets`] (radius at most [`MAX_RADIUS`]).
fn offsets(r: u16) -> Offsets {
    ring_pairs(r).map(|(dx, dy)| {
        (
            i8::try_from(dx).unwrap_or(i8::MAX),
            i8::try_from(dy).unwrap_or(i8::MAX),
        )
    })
}

/// Offset of the vertex of the parabola through `(-1, a), (0, b), (1, c)`
/// from 0, as [`Coord`] bits: `0.5 (a - c) / (a - 2b + c)` when the parabola
/// opens downward, else 0; clamped to `±0.5` (the reference's `peak`),
/// rounded half away from zero at `2^-16` px.
fn peak(a: Response, b: Response, c: Response) -> i32 {
    let (a, b, c) = (i128::from(a), i128::from(b), i128::from(c));
    let den = a.saturating_sub(b.saturating_mul(2)).saturating_add(c);
    if den >= 0 {
        return 0;
    }
    // |a - c| < 2^21, so the numerator (times 2^15) fits easily.
    let q = div_round(a.saturating_sub(c).saturating_mul(1 << 15), den);
    let half = 1i128 << 15;
    // Within ±2^15 after the clamp.
    q.clamp(half.saturating_neg(), half) as i32
}

/// `i + offset` as a [`Coord`], `i < 2^15` (the frame width's bound).
fn coord(i: usize, offset_bits: i32) -> Coord {
    let whole = i32::try_from(i).unwrap_or(i32::MAX).saturating_mul(1 << 16);
    Coord::from_bits(whole.saturating_add(offset_bits))
}

/// Insert `c` into the strongest-first list, keeping the strongest `CAP`;
/// among equal responses the one found first (earlier in raster order) stays
/// first and is kept. Returns whether a candidate was dropped.
fn keep<const CAP: usize>(list: &mut Vec<Candidate, CAP>, c: Candidate) -> bool {
    let mut dropped = false;
    if list.is_full() {
        match list.last() {
            Some(last) if c.response > last.response => {
                list.pop();
                dropped = true;
            }
            _ => return true,
        }
    }
    let at = list.partition_point(|o| o.response >= c.response);
    // `at <= len` (partition_point) and there is room: insert cannot fail.
    let _ = list.insert(at, c);
    dropped
}

/// The rows of the frame the detector reads: the one just pushed and the two
/// before it. The pipeline's [`RowRing`] is one: the detector keeps no copy
/// of the raw rows.
pub trait RowSource {
    /// Frame row `y`, `None` when it is not (or no longer) held.
    fn frame_row(&self, y: u32) -> Option<&[Sample]>;
}

impl<const W: usize, const H: usize> RowSource for RowRing<W, H> {
    fn frame_row(&self, y: u32) -> Option<&[Sample]> {
        self.row(i32::try_from(y).ok()?)
    }
}

impl<const W: usize, const L: usize, const CAP: usize> Detector<W, L, CAP> {
    /// Line-buffer RAM of this detector type, bytes ([`line_buffer_bytes`]).
    pub const LINE_BUFFER_BYTES: usize = line_buffer_bytes(W, L);

    /// A detector for `width x height` frames.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `width` is 0 or above `W`, `height` is 0, the
    /// radius or the suppression radius is 0, `L < cfg.lines()`, or the
    /// threshold is not positive.
    pub fn new(width: u16, height: u16, cfg: DetectConfig) -> Result<Self, Error> {
        const { assert!(W > 0 && W < (1 << 15) && L >= 3) };
        if width == 0
            || usize::from(width) > W
            || height == 0
            || cfg.radius == 0
            || cfg.nms_radius == 0
            || usize::from(cfg.radius) > MAX_RADIUS
            || usize::from(cfg.outer_radius) > MAX_RADIUS
            || usize::from(cfg.nms_radius) > MAX_RADIUS
            || cfg.lines() > L
            || cfg.threshold < 1
            || cfg
                .adaptive
                .is_some_and(|a| a.floor < 1 || a.cap < a.floor || a.gain == 0)
        {
            return Err(Error::BadConfig);
        }
        Ok(Detector {
            cfg,
            width,
            height,
            pairs: offsets(cfg.radius),
            outer: (cfg.outer_radius > 0).then(|| offsets(cfg.outer_radius)),
            boxes: [[0; W]; L],
            lows: [[0; W]; L],
            scratch: [0; W],
            rows: 0,
            candidates: Vec::new(),
            dropped: 0,
            work: DetectWork {
                box_sums: 0,
                responses: 0,
                nms_tests: 0,
                outer_responses: 0,
            },
            noise: NoiseMeter::new(),
        })
    }

    /// Start a new frame: forget rows, candidates and counters.
    ///
    /// # Work bound
    /// Constant (the line buffers are not cleared: every slot is written in a
    /// frame before it is read).
    pub fn reset(&mut self) {
        self.rows = 0;
        self.candidates.clear();
        self.dropped = 0;
        self.work = DetectWork::default();
        self.noise = NoiseMeter::new();
    }

    /// The threshold the suppression applies now: the adaptive one once it
    /// has its samples, else [`DetectConfig::threshold`].
    ///
    /// # Work bound
    /// At most [`NOISE_BINS`] additions.
    pub fn threshold(&self) -> Response {
        self.cfg
            .adaptive
            .and_then(|a| self.noise.threshold(&a))
            .unwrap_or(self.cfg.threshold)
    }

    /// The frame's `|R|` histogram so far.
    pub const fn noise(&self) -> &NoiseMeter {
        &self.noise
    }

    /// The configuration.
    pub const fn config(&self) -> &DetectConfig {
        &self.cfg
    }

    /// Rows pushed since the last reset.
    pub const fn rows_pushed(&self) -> u16 {
        self.rows
    }

    /// Whether the whole frame has been pushed (the candidates are final).
    pub const fn is_complete(&self) -> bool {
        self.rows >= self.height
    }

    /// Rows between a row's arrival and the confirmation of its candidates
    /// ([`DetectConfig::latency_rows`]).
    pub const fn latency_rows(&self) -> u32 {
        self.cfg.latency_rows()
    }

    /// The candidates confirmed so far, strongest first (ties: earlier in
    /// raster order first), at most `CAP`: the reference's sorted and
    /// truncated list once the frame is complete.
    pub fn candidates(&self) -> &[Candidate] {
        &self.candidates
    }

    /// Candidates that passed the suppression but were dropped (or later
    /// evicted) for lack of room.
    pub const fn dropped(&self) -> u32 {
        self.dropped
    }

    /// The work done since the last reset.
    pub const fn work(&self) -> DetectWork {
        self.work
    }

    /// Feed the next row of the frame.
    ///
    /// # Errors
    /// [`Error::RowLength`] when `row` is not `width` samples,
    /// [`Error::TooManyRows`] when the frame is already complete; the detector
    /// is unchanged in both cases.
    ///
    /// # Work bound
    /// See [`Detector`]: fixed per row, the last row adds `R - r` response
    /// rows and `R - r + n` suppression rows.
    pub fn push_row<R: RowSource + ?Sized>(&mut self, rows: &R) -> Result<(), Error> {
        let w = usize::from(self.width);
        if self.rows >= self.height {
            return Err(Error::TooManyRows);
        }
        let y = usize::from(self.rows);
        let newest = rows.frame_row(u32::from(self.rows));
        if newest.is_none_or(|row| row.len() != w) {
            return Err(Error::RowLength {
                expected: self.width,
                got: newest.map_or(0, |row| u32::try_from(row.len()).unwrap_or(u32::MAX)),
            });
        }
        let (r, n) = (
            usize::from(self.cfg.reach()),
            usize::from(self.cfg.nms_radius),
        );
        let valid = self.valid_rows();
        let active = valid.is_some() && self.valid_cols().is_some();
        // Box row `y - 1` (rows `1 ..= h - 2`, the only ones a ring reads),
        // from raw rows `y - 2 ..= y`.
        if let Some(b) = y
            .checked_sub(1)
            .filter(|&b| active && b >= 1 && b.saturating_add(1) < usize::from(self.height))
        {
            let mut raw: [&[Sample]; 3] = [&[]; 3];
            for (k, dst) in (b.saturating_sub(1)..=y).zip(raw.iter_mut()) {
                let row = u32::try_from(k)
                    .ok()
                    .and_then(|k| rows.frame_row(k))
                    .filter(|row| row.len() == w);
                match row {
                    Some(row) => *dst = row,
                    None => return Err(Error::NotBuffered),
                }
            }
            self.box_row(b, &raw);
        }
        let last = y.saturating_add(1) == usize::from(self.height);
        let c = y.checked_sub(r.saturating_add(1));
        if let Some(c) = c.filter(|&c| within(valid, c)) {
            self.response_row(c);
        }
        match c.and_then(|c| c.checked_sub(n)) {
            Some(j) if within(valid, j) => self.nms_row(j),
            _ => {}
        }
        if let (true, Some((_, r1))) = (last, valid) {
            // The frame's end: the rows after `c` where the inner circle
            // fits and the outer one does not (`r - radius` of them: none
            // without an outer circle), each followed by the suppression
            // of the row `n` above it, as in the regular order; then the
            // `n` rows still open (rows past `r1` are absent).
            let first = c.map_or(0, |c| c.saturating_add(1));
            for k in first..=r1 {
                if within(valid, k) {
                    self.response_row(k);
                }
                match k.checked_sub(n) {
                    Some(j) if within(valid, j) => self.nms_row(j),
                    _ => {}
                }
            }
            // Suppressed so far: the rows up to `r1 - n` (`c <= r1` always).
            for j in r1.saturating_sub(n).saturating_add(1)..=r1 {
                if within(valid, j) {
                    self.nms_row(j);
                }
            }
        }
        self.rows = self.rows.saturating_add(1);
        Ok(())
    }

    fn margin(&self) -> usize {
        usize::from(self.cfg.radius).saturating_add(1)
    }

    fn outer_margin(&self) -> usize {
        usize::from(self.cfg.reach()).saturating_add(1)
    }

    /// Rows where the response is evaluated (where the inner circle fits).
    fn valid_rows(&self) -> Option<(usize, usize)> {
        span(self.height, self.margin())
    }

    /// Columns where the response is evaluated.
    fn valid_cols(&self) -> Option<(usize, usize)> {
        span(self.width, self.margin())
    }

    /// Rows where the outer circle fits too (none without one).
    fn outer_rows(&self) -> Option<(usize, usize)> {
        self.outer.and(span(self.height, self.outer_margin()))
    }

    /// Columns where the outer circle fits too.
    fn outer_cols(&self) -> Option<(usize, usize)> {
        self.outer.and(span(self.width, self.outer_margin()))
    }

    /// Box row `b` (`1 ..= h - 2`; `raw` its raw rows `b - 1 ..= b + 1`) into
    /// slot `b % L`, its response bits zero: columns `1 ..= w - 2` (the ones
    /// a ring reads), by blocks of [`BLOCK`] (a vertical 3-tap pass into a
    /// stack line, then a horizontal one), and a box sum of 0 in columns 0
    /// and `w - 1` (never read).
    fn box_row(&mut self, b: usize, raw: &[&[Sample]; 3]) {
        let w = usize::from(self.width);
        let Some(line) = slot::<L>(b)
            .and_then(|s| self.boxes.get_mut(s))
            .and_then(|o| o.get_mut(..w))
        else {
            return;
        };
        // `w >= 2r + 3 >= 5` (the caller forms box rows only then).
        let Some((first, rest)) = line.split_first_mut() else {
            return;
        };
        *first = 0;
        let Some((last, inner)) = rest.split_last_mut() else {
            return;
        };
        *last = 0;
        let mut vert = [0 as BoxSum; BLOCK + 2];
        let mut from = 1usize;
        for block in inner.chunks_mut(BLOCK) {
            box_line(block, &mut vert, raw, from);
            from = from.saturating_add(BLOCK);
        }
        let formed = u32::try_from(inner.len()).unwrap_or(u32::MAX);
        self.work.box_sums = self.work.box_sums.saturating_add(formed);
    }

    /// Responses of row `c` (a valid row: box rows `c - r ..= c + r` are in
    /// their slots, `r` the larger radius), biased ([`RESPONSE_BIAS`]), the
    /// larger of the two circles' where there is an outer one, into slot `(c + r) % L`:
    /// the low 16 bits into `lows`, the top 4 into the top bits of box row
    /// `c + r` (formed in this push: they are zero). By blocks of [`BLOCK`]
    /// columns, straight from the box-sum rows (the kernel masks the box
    /// sums out). The columns of the row where the ring does not fit get
    /// `lows` 0, i.e. a response of `-2^19`: below the threshold, it never
    /// decides a suppression test (the reference's zero would not either).
    fn response_row(&mut self, c: usize) {
        let Some((c0, c1)) = self.valid_cols() else {
            return;
        };
        let w = usize::from(self.width);
        let r = usize::from(self.cfg.reach());
        let m = c1.saturating_sub(c0).saturating_add(1);
        // Where the ring samples and the 3x3 neighbourhood lie: `(slot,
        // dx)` of `(dx, dy)` from the centre, box row `c + dy` in slot `(c +
        // dy) % L` (`|dy| <= r < c`: never negative, the `unwrap_or` never
        // taken), once per row.
        let at = |(dx, dy): (isize, isize)| {
            (
                slot::<L>(c.checked_add_signed(dy).unwrap_or(0)).unwrap_or(0),
                dx,
            )
        };
        let neg = |(dx, dy): (isize, isize)| (dx.saturating_neg(), dy.saturating_neg());
        // Per group n < 4: samples n, n + 8, n + 4, n + 12.
        let groups = |pairs: &Offsets| {
            let mut ring_at = [[(0usize, 0isize); 4]; 4];
            let wide = |(dx, dy): (i8, i8)| (isize::from(dx), isize::from(dy));
            for (g, (&p0, &p4)) in ring_at
                .iter_mut()
                .zip(pairs.iter().zip(pairs.iter().skip(4)))
            {
                let (p0, p4) = (wide(p0), wide(p4));
                *g = [at(p0), at(neg(p0)), at(p4), at(neg(p4))];
            }
            ring_at
        };
        let ring_at = groups(&self.pairs);
        let outer_at = self.outer.as_ref().map(groups);
        let mut local_at = [(0usize, 0isize); 9];
        for (d, &o) in local_at.iter_mut().zip(LOCAL.iter()) {
            *d = at(o);
        }
        let Some(out_slot) = slot::<L>(c.saturating_add(r)) else {
            return;
        };
        // The columns (offsets from `c0`) where the outer circle fits in
        // this row: none in the rows and columns of the wider margin, where
        // the inner circle's response stands alone.
        let outer_span = match (&outer_at, self.outer_rows(), self.outer_cols()) {
            (Some(_), Some((r0, r1)), Some((o0, o1))) if c >= r0 && c <= r1 => {
                Some((o0.saturating_sub(c0), o1.saturating_sub(c0)))
            }
            _ => None,
        };
        let mut top = [0 as BoxSum; BLOCK];
        let mut t = 0usize;
        let mut outer_count = 0usize;
        while t < m {
            let len = m.saturating_sub(t).min(BLOCK);
            let boxes = &self.boxes;
            // The box-sum line at `(dx, dy)` from the ring centre: box row
            // `c + dy` from column `c0 + from + dx`, `len` long (each circle
            // is evaluated only where it fits: the columns read lie in `1
            // ..= w - 2`, the `unwrap_or` is never taken).
            let line = |(s, dx): (usize, isize), from: usize, len: usize| -> &[BoxSum] {
                let a = c0.saturating_add(from).checked_add_signed(dx).unwrap_or(0);
                boxes
                    .get(s)
                    .and_then(|row| row.get(a..a.saturating_add(len)))
                    .unwrap_or(&[])
            };
            let lines = |ring_at: &[[(usize, isize); 4]; 4], from: usize, len: usize| {
                let mut ring: [[&[BoxSum]; 4]; 4] = [[&[]; 4]; 4];
                for (g, a) in ring.iter_mut().zip(ring_at) {
                    for (l, &p) in g.iter_mut().zip(a) {
                        *l = line(p, from, len);
                    }
                }
                ring
            };
            let mut local: [&[BoxSum]; 9] = [&[]; 9];
            for (l, &p) in local.iter_mut().zip(&local_at) {
                *l = line(p, t, len);
            }
            let mut biased = [0 as Response; BLOCK];
            let out = biased.get_mut(..len).unwrap_or(&mut []);
            let mut sums = [0u16; BLOCK];
            let loc = sums.get_mut(..len).unwrap_or(&mut []);
            local_sums(&local, loc);
            responses(&lines(&ring_at, t, len), loc, out, false);
            // The outer circle over this block's columns where it fits.
            if let (Some(outer_at), Some((o0, o1))) = (&outer_at, outer_span) {
                let (from, to) = (o0.max(t), o1.min(t.saturating_add(len).saturating_sub(1)));
                if from <= to {
                    let n = to.saturating_sub(from).saturating_add(1);
                    let k = from.saturating_sub(t);
                    let span = k..k.saturating_add(n);
                    if let (Some(o), Some(l)) = (out.get_mut(span.clone()), loc.get(span)) {
                        responses(&lines(outer_at, from, n), l, o, true);
                    }
                    outer_count = outer_count.saturating_add(n);
                }
            }
            let at = c0.saturating_add(t);
            let to = at.saturating_add(len);
            let lo = self
                .lows
                .get_mut(out_slot)
                .and_then(|row| row.get_mut(at..to))
                .unwrap_or(&mut []);
            let top = top.get_mut(..lo.len()).unwrap_or(&mut []);
            split(out, lo, top);
            let hi = self
                .boxes
                .get_mut(out_slot)
                .and_then(|row| row.get_mut(at..to))
                .unwrap_or(&mut []);
            for (h, &x) in hi.iter_mut().zip(top.iter()) {
                // The slot's box row keeps its 12 bits (the rows past the
                // frame's last box row, at its end, overwrite older top
                // bits).
                *h = (*h & BOX_MASK) | x;
            }
            t = t.saturating_add(BLOCK);
        }
        if self.cfg.adaptive.is_some() {
            // Every NOISE_STRIDE-th evaluated column into the histogram.
            if let (Some(lo), Some(hi)) = (self.lows.get(out_slot), self.boxes.get(out_slot)) {
                let cols = (c0..=c1).step_by(NOISE_STRIDE);
                self.noise.add_row(cols.filter_map(|x| {
                    // Biased responses lie in [28568, 689528]: no wrap.
                    Some(key(*lo.get(x)?, *hi.get(x)?).wrapping_sub(RESPONSE_BIAS))
                }));
            }
        }
        if let Some(row) = self.lows.get_mut(out_slot) {
            let (head, tail) = (c0, c1.saturating_add(1));
            if let Some(x) = row.get_mut(..head) {
                x.fill(0);
            }
            if let Some(x) = row.get_mut(tail..w) {
                x.fill(0);
            }
        }
        self.work.responses = self
            .work
            .responses
            .saturating_add(u32::try_from(m).unwrap_or(u32::MAX));
        self.work.outer_responses = self
            .work
            .outer_responses
            .saturating_add(u32::try_from(outer_count).unwrap_or(u32::MAX));
    }

    /// Confirm the local maxima of row `j` (a valid row; response rows up to
    /// `j + n` exist, or lie past the last valid row).
    fn nms_row(&mut self, j: usize) {
        let (Some((c0, c1)), Some((r0, r1))) = (self.valid_cols(), self.valid_rows()) else {
            return;
        };
        let n = usize::from(self.cfg.nms_radius);
        let count = c1.saturating_sub(c0).saturating_add(1);
        self.work.nms_tests = self
            .work
            .nms_tests
            .saturating_add(u32::try_from(count).unwrap_or(u32::MAX));
        let (boxes, lows) = (&self.boxes, &self.lows);
        let radius = usize::from(self.cfg.reach());
        // Response row `r` is in slot `(r + reach) % L` (biased, split).
        let row = |r: usize| -> Option<Split<'_, W>> {
            if within(Some((r0, r1)), r) {
                let s = slot::<L>(r.saturating_add(radius))?;
                Some((lows.get(s)?, boxes.get(s)?))
            } else {
                None
            }
        };
        let Some((cl, ch)) = row(j) else {
            return;
        };
        // The centre row's responses, unbiased, into the scratch line
        // (columns `c0 ..= c1`; the others are never read).
        let cdst = self.scratch.get_mut(c0..=c1).unwrap_or(&mut []);
        let csrc = (
            cl.get(c0..=c1).unwrap_or(&[]),
            ch.get(c0..=c1).unwrap_or(&[]),
        );
        for (d, k) in cdst.iter_mut().zip(keys(csrc)) {
            *d = k.wrapping_sub(RESPONSE_BIAS);
        }
        let centre = &self.scratch;
        let up = j.checked_sub(1).and_then(row);
        let down = j.checked_add(1).and_then(row);
        // D = max(column maxima of the n rows above, column maxima of the n
        // rows below and the centre row, minus one): `v > D` is `v > above`
        // and `v >= below` (itself too) at once; the strict part of the
        // centre row, its left half, are taps of the test.
        let mut above: [Pair<'_>; L] = [(&[], &[]); L];
        let mut below: [Pair<'_>; L] = [(&[], &[]); L];
        let (mut na, mut nb) = (0usize, 0usize);
        for r in j.saturating_sub(n)..j {
            if let (Some(src), Some(dst)) = (row(r), above.get_mut(na)) {
                *dst = (src.0.as_slice(), src.1.as_slice());
                na = na.saturating_add(1);
            }
        }
        for r in j.saturating_add(1)..=j.saturating_add(n) {
            if let (Some(src), Some(dst)) = (row(r), below.get_mut(nb)) {
                *dst = (src.0.as_slice(), src.1.as_slice());
                nb = nb.saturating_add(1);
            }
        }
        if let Some(dst) = below.get_mut(nb) {
            *dst = (cl, ch);
            nb = nb.saturating_add(1);
        }
        let (above, below) = (
            above.get(..na).unwrap_or(&[]),
            below.get(..nb).unwrap_or(&[]),
        );
        let t1 = self.threshold().saturating_sub(1);
        let ctx = Confirm {
            centre,
            up,
            down,
            c0,
            c1,
            j,
        };
        let (cands, dropped) = (&mut self.candidates, &mut self.dropped);
        // Columns `x < n` (only when `n > r + 1`): their window reaches left
        // of column 0, so they are tested here one at a time, on the stored
        // rows.
        let first = c0.max(n);
        for x in c0..first.min(c1.saturating_add(1)) {
            let v = centre.get(x).copied().unwrap_or(0);
            let mut m = t1;
            for r in j.saturating_sub(n)..=j.saturating_add(n) {
                let Some((l, h)) = row(r) else {
                    continue;
                };
                let cols = x.saturating_sub(n)..=x.saturating_add(n).min(c1);
                for (col, (&l, &h)) in cols.clone().zip(l.get(cols).unwrap_or(&[]).iter().zip(h)) {
                    // Responses are >= -495720: minus one cannot wrap.
                    let k = key(l, h).wrapping_sub(RESPONSE_BIAS);
                    let strict = r < j || (r == j && col < x);
                    m = m.max(if strict { k } else { k.wrapping_sub(1) });
                }
            }
            if v > m {
                ctx.confirm(cands, dropped, x);
            }
        }
        // The other columns by chunks of CHUNK: D of the chunk's columns and
        // `n` either side on the stack (0 past the valid columns: below the
        // threshold, it never decides a test), widened into window maxima,
        // then the test.
        let w2 = n.saturating_mul(2).saturating_add(1);
        let (steps, k) = widenings(w2);
        let last = steps
            .get(k.saturating_sub(1))
            .copied()
            .unwrap_or(([0; 3], 1));
        let left = {
            let mut left = [0usize; MAX_RADIUS];
            for (i, l) in left.iter_mut().enumerate() {
                *l = i;
            }
            left
        };
        let mut d = [0 as Response; CHUNK + 2 * MAX_RADIUS];
        let mut g = [0 as Response; CHUNK + 2 * MAX_RADIUS];
        let mut mx = [0 as Response; CHUNK];
        let mut rows_a: [Pair<'_>; L] = [(&[], &[]); L];
        let mut rows_b: [Pair<'_>; L] = [(&[], &[]); L];
        for a in (first..=c1).step_by(CHUNK) {
            let len = c1.saturating_add(1).saturating_sub(a).min(CHUNK);
            // A chunk with no response above the threshold minus one has no
            // candidate: skipped.
            let cen = centre.get(a..a.saturating_add(len)).unwrap_or(&[]);
            if !cen.iter().fold(false, |h, &v| h | (v > t1)) {
                continue;
            }
            // d[i] is D of column `a - n + i` (a >= n), `len + 2n` columns,
            // those within `c0 ..= c1` from the rows.
            let dlen = len.saturating_add(n.saturating_mul(2));
            let x0 = a.saturating_sub(n).max(c0);
            let x1 = a
                .saturating_add(len)
                .saturating_add(n)
                .min(c1.saturating_add(1));
            let (i0, i1) = (
                x0.saturating_add(n).saturating_sub(a),
                x1.saturating_add(n).saturating_sub(a),
            );
            let Some(dl) = d.get_mut(..dlen) else {
                return;
            };
            if let Some(z) = dl.get_mut(..i0) {
                z.fill(0);
            }
            if let Some(z) = dl.get_mut(i1..) {
                z.fill(0);
            }
            fn cut<'a>(p: &Pair<'a>, x0: usize, x1: usize) -> Pair<'a> {
                (
                    p.0.get(x0..x1).unwrap_or(&[]),
                    p.1.get(x0..x1).unwrap_or(&[]),
                )
            }
            for (dst, src) in rows_a.iter_mut().zip(above) {
                *dst = cut(src, x0, x1);
            }
            for (dst, src) in rows_b.iter_mut().zip(below) {
                *dst = cut(src, x0, x1);
            }
            column_max(
                dl.get_mut(i0..i1).unwrap_or(&mut []),
                rows_a.get(..na).unwrap_or(&[]),
                rows_b.get(..nb).unwrap_or(&[]),
            );
            let dl: &[Response] = dl;
            // The window maxima but the last widening, whose taps go to the
            // test.
            let line: &[Response] = match steps.get(..k.saturating_sub(1)) {
                Some([(s0, c), rest @ ..]) => {
                    let Some(gl) = g.get_mut(..dlen) else {
                        return;
                    };
                    fold_taps(gl, dl, s0.get(..*c).unwrap_or(&[]), |_, x| x);
                    for (s, c) in rest {
                        fold_in_place(gl, s.get(..*c).unwrap_or(&[]));
                    }
                    gl
                }
                _ => dl,
            };
            let [f0, f1, f2] = last.0;
            fn from(line: &[Response], at: usize) -> &[Response] {
                line.get(at..).unwrap_or(&[])
            }
            let s0 = a.saturating_sub(n);
            let v = from(centre, a);
            let Some(flags) = mx.get_mut(..len) else {
                return;
            };
            if n <= 4 {
                // v > each tap: the last widening, the `n` columns before
                // the pixel (repeated up to 4) and the threshold minus one.
                let c = |o: usize| from(centre, s0.saturating_add(o.min(n.saturating_sub(1))));
                let it = from(line, f0)
                    .iter()
                    .zip(from(line, f1))
                    .zip(from(line, f2))
                    .zip(c(0))
                    .zip(c(1))
                    .zip(c(2))
                    .zip(c(3));
                for ((o, &v), ((((((&x0, &x1), &x2), &x3), &x4), &x5), &x6)) in
                    flags.iter_mut().zip(v).zip(it)
                {
                    // v > x is x <= v - 1, i.e. not x > v - 1 (responses are
                    // >= -495720: v - 1 cannot wrap).
                    let m = v.wrapping_sub(1);
                    let fail = (t1 > m)
                        | (x0 > m)
                        | (x1 > m)
                        | (x2 > m)
                        | (x3 > m)
                        | (x4 > m)
                        | (x5 > m)
                        | (x6 > m);
                    *o = Response::from(!fail);
                }
            } else {
                // M = max(last widening, left taps, threshold - 1), then v > M.
                let taps = last.0.get(..last.1).unwrap_or(&[]);
                fold_taps(flags, line, taps, |_, x| x.max(t1));
                for gr in left.get(..n).unwrap_or(&[]).chunks(4) {
                    fold_taps(flags, from(centre, s0), gr, |d, x| d.max(x));
                }
                for (o, &v) in flags.iter_mut().zip(v) {
                    *o = Response::from(v > *o);
                }
            }
            let flags: &[Response] = flags;
            if flags.iter().fold(0, |a, &x| a | x) != 0 {
                for (x, _) in (a..).zip(flags).filter(|(_, &f)| f != 0) {
                    ctx.confirm(cands, dropped, x);
                }
            }
        }
    }
}

/// Added to a response to store it as a 20-bit unsigned number: `R + 2^19`
/// lies in `[28568, 689528]` (`R` in `[-495720, 165240]`).
pub const RESPONSE_BIAS: Response = 1 << 19;

/// The box-sum bits of a `boxes` word (box sums `<= 2295 < 2^12`).
const BOX_MASK: BoxSum = 0x0fff;

/// A stored response row: its `lows` and `boxes` slots.
type Split<'a, const W: usize> = (&'a [u16; W], &'a [BoxSum; W]);

/// Columns of a stored response row: `lows` and `boxes` words.
type Pair<'a> = (&'a [u16], &'a [BoxSum]);

/// The biased response of a `lows` word `lo` and a `boxes` word `hi`: `(hi
/// >> 12) * 2^16 + lo`, in `[0, 2^20)`, monotonic in the response.
#[inline(always)]
fn key(lo: u16, hi: BoxSum) -> Response {
    (Response::from(hi >> 12).wrapping_shl(16)) | Response::from(lo)
}

/// The biased responses of a stored row's columns.
#[inline(always)]
fn keys<'a>(p: Pair<'a>) -> impl Iterator<Item = Response> + 'a {
    p.0.iter().zip(p.1).map(|(&l, &h)| key(l, h))
}

/// Offsets `(dx, dy)` of the 3x3 neighbourhood.
const LOCAL: [(isize, isize); 9] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (0, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// Columns per chunk of the suppression (its test flags on the stack).
const CHUNK: usize = 128;

/// Columns per block of the box and response passes (three 16-bit
/// accumulators of this many columns on the stack: 768 bytes).
const BLOCK: usize = 128;

/// Largest ring and suppression radius a [`Detector`] takes.
pub const MAX_RADIUS: usize = 32;

/// Responses of the first `out.len()` columns of the lines (`out` at most
/// [`BLOCK`] long), as whole-block passes over per-column accumulators,
/// biased ([`RESPONSE_BIAS`]) into `out`.
///
/// With `|u - v| = 2 max(u, v) - u - v`, `DR = 2 sum_k max(I_k, I_{k+8}) -
/// ring` and `SR = 2 sum_n max(p_n, p_{n+4}) - ring` (`p_k = I_k + I_{k+8}`,
/// `ring = sum_k p_k`), so `SR - DR = 2 H` with `H = sum_n max(p_n, p_{n+4}) -
/// sum_k max(I_k, I_{k+8})`: three maxima and no absolute value per group.
///
/// Ranges (box sums `<= 2295`): `p <= 4590`, both sums of `H` `<= 18360`, so
/// `H` and its partial sums lie in `[-22950, 22950]`, exact in `i16`; ring sum
/// `<= 16 * 2295 = 36720` and local sum `<= 9 * 2295 = 20655`, exact in `u16`
/// (the saturating ops never saturate). Then in `i32`: `|18 H| <= 330480`,
/// `9 ring <= 330480`, `16 local <= 330480`, `R9` in `[-495720, 165240]`, all
/// within `2^19`: the wrapping ops below never wrap, and the biased `R9 +
/// 2^19` lies in `[28568, 689528]`, below `2^20`.
fn responses<'a>(ring: &[[&'a [BoxSum]; 4]; 4], loc: &[u16], out: &mut [Response], widen: bool) {
    let len = out.len().min(loc.len()).min(BLOCK);
    // The lines are `m` long and `len <= m`: never empty.
    let part = |s: &'a [BoxSum]| -> &'a [BoxSum] { s.get(..len).unwrap_or(&[]) };
    let (mut half, mut sum) = ([0i16; BLOCK], [0u16; BLOCK]);
    let group = |g: &[&'a [BoxSum]; 4]| {
        let [a0, b0, a4, b4] = *g;
        part(a0).iter().zip(part(b0)).zip(part(a4)).zip(part(b4))
    };
    let [g0, g1, g2, g3] = ring;
    let ring = group(g0).zip(group(g1)).zip(group(g2)).zip(group(g3));
    let acc = half.iter_mut().zip(sum.iter_mut());
    for ((half, sum), (((q0, q1), q2), q3)) in acc.zip(ring) {
        let (mut h, mut u) = (0i16, 0u16);
        for (((&a0, &b0), &a4), &b4) in [q0, q1, q2, q3] {
            // Box sums are below 2^15: exact as i16.
            let (a0, b0, a4, b4) = (
                (a0 & BOX_MASK) as i16,
                (b0 & BOX_MASK) as i16,
                (a4 & BOX_MASK) as i16,
                (b4 & BOX_MASK) as i16,
            );
            let (p0, p4) = (a0.saturating_add(b0), a4.saturating_add(b4));
            h = h
                .saturating_add(p0.max(p4))
                .saturating_sub(a0.max(b0))
                .saturating_sub(a4.max(b4));
            // 0 <= p <= 4590: exact as u16.
            u = u.saturating_add(p0 as u16).saturating_add(p4 as u16);
        }
        (*half, *sum) = (h, u);
    }
    let acc = half.iter().zip(&sum).zip(loc);
    for (o, ((&half, &sum), &loc)) in out.iter_mut().zip(acc) {
        let s9 = i32::from(half).wrapping_mul(18);
        let mr = i32::from(sum)
            .wrapping_mul(9)
            .wrapping_sub(i32::from(loc).wrapping_mul(16));
        // R9 in [-495720, 165240]: biased in [28568, 689528] < 2^20.
        let u = s9
            .wrapping_sub(mr.wrapping_abs())
            .wrapping_add(RESPONSE_BIAS);
        // The outer circle: the larger of the two (biased alike).
        *o = if widen { (*o).max(u) } else { u };
    }
}

/// The 3x3 sums of box sums (`<= 9 * 2295 = 20655`, exact in `u16`) of the
/// first `loc.len()` columns of the neighbourhood's lines.
fn local_sums<'a>(local: &[&'a [BoxSum]; 9], loc: &mut [u16]) {
    let len = loc.len().min(BLOCK);
    let part = |s: &'a [BoxSum]| -> &'a [BoxSum] { s.get(..len).unwrap_or(&[]) };
    let [l0, l1, l2] = local_rows(local);
    let three = |r: [&'a [BoxSum]; 3]| {
        let [x, y, z] = r;
        part(x).iter().zip(part(y)).zip(part(z))
    };
    let lines = three(l0).zip(three(l1)).zip(three(l2));
    for (l, ((((&a, &b), &c), ((&d, &e), &f)), ((&g, &h), &i))) in loc.iter_mut().zip(lines) {
        *l = [a, b, c, d, e, f, g, h, i]
            .iter()
            .fold(0u16, |acc, &x| acc.saturating_add(x & BOX_MASK));
    }
}

/// Biased responses `u` (in `[0, 2^20)`, see [`responses`]) stored as their
/// low 16 bits into `lo` and their top 4 into the top bits of `top` (its
/// other bits zero).
fn split(u: &[Response], lo: &mut [u16], top: &mut [BoxSum]) {
    for ((l, h), &u) in lo.iter_mut().zip(top.iter_mut()).zip(u) {
        *l = u as u16;
        *h = (u.wrapping_shr(16) as BoxSum).wrapping_shl(12);
    }
}

/// The 3x3 neighbourhood's lines by rows of three.
fn local_rows<'b>(local: &[&'b [BoxSum]; 9]) -> [[&'b [BoxSum]; 3]; 3] {
    let [a, b, c, d, e, f, g, h, i] = *local;
    [[a, b, c], [d, e, f], [g, h, i]]
}

/// 3x3 box sums of the three raw rows `src` into `dst`: `dst[k]` is the box
/// sum centred on column `from + k` (columns `from - 1 ..= from + dst.len()`
/// must lie in the rows; `dst` at most [`BLOCK`] long). A vertical pass
/// (sums of three samples, into `vert`, reused by the caller's blocks) then a
/// horizontal one; sums of 9 samples are `<= 2295`, exact in `u16` (the
/// saturating adds never saturate).
fn box_line<'a>(
    dst: &mut [BoxSum],
    vert: &mut [BoxSum; BLOCK + 2],
    src: &[&'a [Sample]],
    from: usize,
) {
    let n = dst.len().saturating_add(2);
    let at = from.saturating_sub(1);
    let cols = |r: Option<&&'a [Sample]>| -> &'a [Sample] {
        r.and_then(|r| r.get(at..at.saturating_add(n)))
            .unwrap_or(&[])
    };
    let (a, b, c) = (cols(src.first()), cols(src.get(1)), cols(src.get(2)));
    let v = vert.get_mut(..n).unwrap_or(&mut []);
    for (v, ((&x, &y), &z)) in v.iter_mut().zip(a.iter().zip(b).zip(c)) {
        *v = BoxSum::from(x)
            .saturating_add(BoxSum::from(y))
            .saturating_add(BoxSum::from(z));
    }
    let v: &[BoxSum] = v;
    let (v1, v2) = (v.get(1..).unwrap_or(&[]), v.get(2..).unwrap_or(&[]));
    for (d, ((&x, &y), &z)) in dst.iter_mut().zip(v.iter().zip(v1).zip(v2)) {
        *d = x.saturating_add(y).saturating_add(z);
    }
}

/// `dst = max(column maxima of above, column maxima of below - 1)` (0 where
/// both are empty), by whole-line passes over groups of up to five rows;
/// every line as long as `dst`. The rows are stored biased and split: the
/// maxima are taken on the biased keys (monotonic) and unbiased once;
/// responses are `>= -495720`: minus one cannot wrap.
fn column_max(dst: &mut [Response], above: &[Pair<'_>], below: &[Pair<'_>]) {
    let b1 = RESPONSE_BIAS.wrapping_add(1);
    let mut groups = above.chunks(5);
    match groups.next() {
        Some(g) => fold_rows(dst, g, |_, x| x.wrapping_sub(RESPONSE_BIAS)),
        None => dst.fill(0),
    }
    for g in groups {
        fold_rows(dst, g, |d, x| d.max(x.wrapping_sub(RESPONSE_BIAS)));
    }
    for g in below.chunks(5) {
        fold_rows(dst, g, |d, x| d.max(x.wrapping_sub(b1)));
    }
}

/// `dst[t] = f(dst[t], max of the keys of rows[..][t])` for one to five rows.
#[inline(always)]
fn fold_rows(dst: &mut [Response], rows: &[Pair<'_>], f: impl Fn(Response, Response) -> Response) {
    let d = dst.iter_mut();
    match *rows {
        [a] => {
            for (d, a) in d.zip(keys(a)) {
                *d = f(*d, a);
            }
        }
        [a, b] => {
            for ((d, a), b) in d.zip(keys(a)).zip(keys(b)) {
                *d = f(*d, a.max(b));
            }
        }
        [a, b, c] => {
            for (((d, a), b), c) in d.zip(keys(a)).zip(keys(b)).zip(keys(c)) {
                *d = f(*d, a.max(b).max(c));
            }
        }
        [a, b, c, e] => {
            let it = keys(a).zip(keys(b)).zip(keys(c)).zip(keys(e));
            for (d, (((a, b), c), e)) in d.zip(it) {
                *d = f(*d, a.max(b).max(c.max(e)));
            }
        }
        [a, b, c, e, g] => {
            let it = keys(a).zip(keys(b)).zip(keys(c)).zip(keys(e)).zip(keys(g));
            for (d, ((((a, b), c), e), g)) in d.zip(it) {
                *d = f(*d, a.max(b).max(c.max(e)).max(g));
            }
        }
        _ => {}
    }
}

/// `dst[s] = f(dst[s], max over the offsets o of src[s + o])` for one to four
/// ascending offsets; near the end of `src` the taps past it are left out
/// (and `dst[s]` is kept where none is left).
#[inline(always)]
fn fold_taps(
    dst: &mut [Response],
    src: &[Response],
    offs: &[usize],
    f: impl Fn(Response, Response) -> Response,
) {
    let Some(&last) = offs.last() else {
        return;
    };
    let cut = src.len().saturating_sub(last).min(dst.len());
    let Some((head, tail)) = dst.split_at_mut_checked(cut) else {
        return;
    };
    let at = |o: usize| src.get(o..).unwrap_or(&[]);
    let d = head.iter_mut();
    match *offs {
        [a] => {
            for (d, &a) in d.zip(at(a)) {
                *d = f(*d, a);
            }
        }
        [a, b] => {
            for ((d, &a), &b) in d.zip(at(a)).zip(at(b)) {
                *d = f(*d, a.max(b));
            }
        }
        [a, b, c] => {
            for (((d, &a), &b), &c) in d.zip(at(a)).zip(at(b)).zip(at(c)) {
                *d = f(*d, a.max(b).max(c));
            }
        }
        [a, b, c, e] => {
            for ((((d, &a), &b), &c), &e) in d.zip(at(a)).zip(at(b)).zip(at(c)).zip(at(e)) {
                *d = f(*d, a.max(b).max(c.max(e)));
            }
        }
        _ => {}
    }
    for (s, d) in (cut..).zip(tail.iter_mut()) {
        let present = offs.iter().filter_map(|&o| src.get(s.saturating_add(o)));
        if let Some(&m) = present.max() {
            *d = f(*d, m);
        }
    }
}

/// The widenings that build forward window maxima of width `w` (`F[t] =
/// max a[t ..= t + w - 1]`) from a line: each widens the window from `p` to
/// `q <= 3p` with the taps `0`, `(q - p) / 2` and `q - p` (or `0`, `q - p`
/// when `q <= 2p`; the windows overlap, the maximum does not mind), as (taps,
/// their count), and how many (`ceil(log3 w)`, at least 1: a width of 1 is
/// one widening with the single tap 0).
fn widenings(w: usize) -> ([([usize; 3], usize); 5], usize) {
    let mut out = [([0usize; 3], 1usize); 5];
    let mut p = 1usize;
    let mut k = 0usize;
    for o in out.iter_mut() {
        if p >= w {
            break;
        }
        let q = w.min(p.saturating_mul(3));
        let hi = q.saturating_sub(p);
        *o = if hi <= p {
            ([0, hi, hi], 2)
        } else {
            ([0, hi >> 1, hi], 3)
        };
        k = k.saturating_add(1);
        p = q;
    }
    (out, k.max(1))
}

/// Columns per chunk of [`fold_in_place`].
const FOLD_CHUNK: usize = 64;

/// Most columns past a chunk that [`fold_in_place`] reads (its largest tap:
/// below the window `2 MAX_RADIUS + 1`).
const FOLD_HALO: usize = 2 * MAX_RADIUS + 1;

/// `a[s] = max over the offsets o of a[s + o]` in place (`offs` ascending
/// from 0, at most [`FOLD_HALO`]; the taps past the end left out), by chunks
/// of [`FOLD_CHUNK`] columns copied to the stack first: a chunk reads only
/// columns at or after its own, which no earlier chunk has written.
fn fold_in_place(a: &mut [Response], offs: &[usize]) {
    let last = offs.last().copied().unwrap_or(0).min(FOLD_HALO);
    let len = a.len();
    let mut tmp = [0 as Response; FOLD_CHUNK + FOLD_HALO];
    for k in (0..len).step_by(FOLD_CHUNK) {
        let end = k.saturating_add(FOLD_CHUNK).saturating_add(last).min(len);
        let n = end.saturating_sub(k);
        let (Some(src), Some(t)) = (a.get(k..end), tmp.get_mut(..n)) else {
            return;
        };
        t.copy_from_slice(src);
        let to = k.saturating_add(FOLD_CHUNK).min(len);
        let (Some(dst), Some(t)) = (a.get_mut(k..to), tmp.get(..n)) else {
            return;
        };
        fold_taps(dst, t, offs, |_, x| x);
    }
}

/// What the candidate of a confirmed pixel of row `j` is made from.
struct Confirm<'a, const W: usize> {
    centre: &'a [Response; W],
    up: Option<Split<'a, W>>,
    down: Option<Split<'a, W>>,
    c0: usize,
    c1: usize,
    j: usize,
}

impl<const W: usize> Confirm<'_, W> {
    /// Add the candidate at column `i` (the quadratic peak on the responses
    /// left and right, above and below; zero outside the valid ones).
    fn confirm<const CAP: usize>(
        &self,
        list: &mut Vec<Candidate, CAP>,
        dropped: &mut u32,
        i: usize,
    ) {
        let h = |col: Option<usize>| {
            col.filter(|c| (self.c0..=self.c1).contains(c))
                .and_then(|c| self.centre.get(c))
                .copied()
                .unwrap_or(0)
        };
        let vert = |r: Option<Split<'_, W>>| {
            r.and_then(|(l, h)| Some(key(*l.get(i)?, *h.get(i)?)))
                .map_or(0, |k| k.wrapping_sub(RESPONSE_BIAS))
        };
        let v = h(Some(i));
        let cand = Candidate {
            x: coord(i, peak(h(i.checked_sub(1)), v, h(i.checked_add(1)))),
            y: coord(self.j, peak(vert(self.up), v, vert(self.down))),
            response: v,
        };
        if keep(list, cand) {
            *dropped = dropped.saturating_add(1);
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec as StdVec;

    const D16: Length = Length::from_bits(16 << 16);

    fn cfg16() -> DetectConfig {
        DetectConfig::for_diameters(D16)
    }

    /// Push a whole frame and return the detector.
    fn run<const W: usize, const L: usize, const CAP: usize>(
        det: &mut Detector<W, L, CAP>,
        pix: &[u8],
        w: usize,
    ) {
        det.reset();
        for y in 0..pix.len() / w {
            det.push_row(&Frame(pix, w, y + 1)).unwrap();
        }
        assert!(det.is_complete());
    }

    /// The first `.2` rows of a `.1`-wide frame, as a [`RowSource`].
    struct Frame<'a>(&'a [u8], usize, usize);

    impl RowSource for Frame<'_> {
        fn frame_row(&self, y: u32) -> Option<&[Sample]> {
            let y = y as usize;
            (y < self.2).then(|| self.0.chunks(self.1).nth(y)).flatten()
        }
    }

    /// A saddle of contrast `amp` around 128 centred on pixel `(cx, cy)`,
    /// painted into the square of half-size `half`.
    fn saddle(pix: &mut [u8], w: usize, cx: usize, cy: usize, half: usize, amp: u8) {
        for y in cy - half..=cy + half {
            for x in cx - half..=cx + half {
                let s = (x as i64 - cx as i64) * (y as i64 - cy as i64);
                pix[y * w + x] = match s.signum() {
                    1 => 128 + amp / 2,
                    -1 => 128 - amp / 2,
                    _ => 128,
                };
            }
        }
    }

    /// The reference's response and detection in f64 (a transcription of
    /// `quadmark_host::reference::detect`, without truncation).
    fn reference(pix: &[u8], w: usize, h: usize, cfg: &DetectConfig) -> StdVec<(f64, f64, f64)> {
        let circle = |r: u16| -> StdVec<(i64, i64)> {
            (0..16)
                .map(|k| {
                    let a = k as f64 * core::f64::consts::TAU / 16.0;
                    (
                        (f64::from(r) * a.cos()).round() as i64,
                        (f64::from(r) * a.sin()).round() as i64,
                    )
                })
                .collect()
        };
        let mut circles = std::vec![(circle(cfg.radius), i64::from(cfg.radius) + 1)];
        if cfg.outer_radius > 0 {
            circles.push((circle(cfg.outer_radius), i64::from(cfg.reach()) + 1));
        }
        let r = i64::from(cfg.radius);
        let p: StdVec<f64> = pix.iter().map(|&v| f64::from(v) / 255.0).collect();
        let mut s = std::vec![0.0; w * h];
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                let mut acc = 0.0;
                for dj in -1..=1i64 {
                    for di in -1..=1i64 {
                        let ii = (i + di).clamp(0, w as i64 - 1) as usize;
                        let jj = (j + dj).clamp(0, h as i64 - 1) as usize;
                        acc += p[jj * w + ii];
                    }
                }
                s[j as usize * w + i as usize] = acc / 9.0;
            }
        }
        let mut resp = std::vec![0.0; w * h];
        let m = r + 1;
        for j in m..(h as i64 - m) {
            for i in m..(w as i64 - m) {
                let at = |di: i64, dj: i64| s[((j + dj) as usize) * w + (i + di) as usize];
                let mut local = 0.0;
                for dj in -1..=1 {
                    for di in -1..=1 {
                        local += at(di, dj);
                    }
                }
                let chess = |offs: &StdVec<(i64, i64)>| {
                    let ring: StdVec<f64> = offs.iter().map(|o| at(o.0, o.1)).collect();
                    let sr: f64 = (0..4)
                        .map(|n| (ring[n] + ring[n + 8] - ring[n + 4] - ring[n + 12]).abs())
                        .sum();
                    let dr: f64 = (0..8).map(|n| (ring[n] - ring[n + 8]).abs()).sum();
                    let mean = ring.iter().sum::<f64>() / 16.0;
                    sr - dr - 16.0 * (mean - local / 9.0).abs()
                };
                let fits = |m: i64| i >= m && i < w as i64 - m && j >= m && j < h as i64 - m;
                resp[j as usize * w + i as usize] = circles
                    .iter()
                    .filter(|(_, m)| fits(*m))
                    .map(|(o, _)| chess(o))
                    .fold(f64::NEG_INFINITY, f64::max);
            }
        }
        let n = cfg.nms_radius as i64;
        let thr = f64::from(cfg.threshold) / f64::from(RESPONSE_PER_UNIT);
        let mut out = StdVec::new();
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                let v = resp[j as usize * w + i as usize];
                if v < thr - 1e-12 {
                    continue;
                }
                let mut is_max = true;
                for dj in -n..=n {
                    for di in -n..=n {
                        let (ii, jj) = (i + di, j + dj);
                        if (di, dj) == (0, 0)
                            || ii < 0
                            || jj < 0
                            || ii >= w as i64
                            || jj >= h as i64
                        {
                            continue;
                        }
                        let o = resp[jj as usize * w + ii as usize];
                        if o > v + 1e-12
                            || ((o - v).abs() <= 1e-12 && (dj < 0 || (dj == 0 && di < 0)))
                        {
                            is_max = false;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                let g = |di: i64, dj: i64| resp[(j + dj) as usize * w + (i + di) as usize];
                let pk = |a: f64, b: f64, c: f64| {
                    let den = a - 2.0 * b + c;
                    if den < 0.0 {
                        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                };
                out.push((
                    i as f64 + pk(g(-1, 0), v, g(1, 0)),
                    j as f64 + pk(g(0, -1), v, g(0, 1)),
                    v,
                ));
            }
        }
        out.sort_by(|a, b| b.2.total_cmp(&a.2));
        out
    }

    /// A small deterministic pseudo-random generator (64-bit LCG).
    fn lcg(state: &mut u64) -> u8 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 56) as u8
    }

    #[test]
    fn defaults_mirror_the_reference() {
        assert_eq!(threshold_from_thousandths(600), 12393);
        assert_eq!(DetectConfig::DEFAULT_THRESHOLD, 8262);
        assert_eq!(threshold_from_thousandths(1), 21);
        // The reference rounds 0.5 * 0.35 * d_min in f64, where 0.35 is
        // 2.2e-17 low: at exact ties (d_min = 20 (2k + 1), 7 | 2k + 1) it can
        // round down where the exact rational rounds up. Below d_min = 180 px
        // (r = 31.5) the two agree; divergence D1 in the PARITY sense.
        let mut diverged = StdVec::new();
        for q in 1..=(400 * 16) {
            let d = q as f64 / 16.0;
            let want = ((0.5 * 0.35 * d).round() as u16).max(3);
            let got = DetectConfig::for_diameters(Length::from_bits(q << 12));
            assert_eq!(got.nms_radius, got.radius.max(3));
            // The outer circle: 0.3 d_min = 3 d_min / 10, exact in f64 at
            // the ties (multiples of 1/16 px), rounded half away from zero.
            let outer = (3.0 * d / 10.0).round() as u16;
            let outer = if outer > got.radius + 1 { outer } else { 0 };
            assert_eq!(got.outer_radius, outer, "d_min = {d}");
            if got.radius != want {
                let tie = (7 * (i64::from(q) << 12)) % (40 << 16) == 20 << 16;
                assert!(tie && got.radius == want + 1, "d_min = {d}");
                diverged.push(d);
            }
        }
        assert_eq!(diverged, [180.0, 340.0]);
        let c = DetectConfig::for_diameters(Length::from_bits(24 << 16));
        assert_eq!(
            (
                c.radius,
                c.outer_radius,
                c.nms_radius,
                c.lines(),
                c.latency_rows()
            ),
            (4, 7, 4, 15, 12)
        );
        assert_eq!(
            (cfg16().radius, cfg16().outer_radius, cfg16().lines()),
            (3, 5, 11)
        );
        assert_eq!(cfg16().without_outer().lines(), 7);
        // From d_min = 15 px on (below, 0.3 d_min is at most radius + 1).
        let outer_of =
            |d: i32| DetectConfig::for_diameters(Length::from_bits(d << 16)).outer_radius;
        assert_eq!((outer_of(12), outer_of(14), outer_of(15)), (0, 0, 5));
    }

    #[test]
    fn ring_matches_the_reference_offsets() {
        for r in 1..=255u16 {
            let pairs = ring_pairs(r);
            for k in 0..16usize {
                let a = k as f64 * core::f64::consts::TAU / 16.0;
                let want = (
                    (f64::from(r) * a.cos()).round() as isize,
                    (f64::from(r) * a.sin()).round() as isize,
                );
                let (dx, dy) = pairs[k % 8];
                let got = if k < 8 { (dx, dy) } else { (-dx, -dy) };
                assert_eq!(got, want, "r={r} k={k}");
            }
        }
    }

    #[test]
    fn flat_frames_give_no_candidates() {
        let (w, h) = (40usize, 30usize);
        let mut det = Detector::<40, 11, 8>::new(w as u16, h as u16, cfg16()).unwrap();
        for v in [0u8, 255, 128] {
            run(&mut det, &std::vec![v; w * h], w);
            assert!(det.candidates().is_empty(), "value {v}");
            assert_eq!(det.dropped(), 0);
            assert_eq!(det.work(), DetectWork::bound(w as u16, h as u16, &cfg16()));
        }
    }

    #[test]
    fn a_saddle_is_found_at_its_centre() {
        let (w, h) = (33usize, 33usize);
        let mut pix = std::vec![128u8; w * h];
        saddle(&mut pix, w, 16, 16, 12, 200);
        let mut det = Detector::<33, 11, 8>::new(33, 33, cfg16()).unwrap();
        run(&mut det, &pix, w);
        let c = det.candidates();
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].x, c[0].y), (Coord::from_num(16), Coord::from_num(16)));
        let want = reference(&pix, w, h, &cfg16());
        assert_eq!(want.len(), 1);
        assert!(
            (f64::from(c[0].response) / f64::from(RESPONSE_PER_UNIT) - want[0].2).abs() < 1e-12
        );
    }

    #[test]
    fn agrees_with_the_f64_transcription_on_noisy_saddles() {
        let (w, h) = (64usize, 48usize);
        let mut worst: f64 = 0.0;
        for seed in 0..6u64 {
            let mut st = seed;
            let mut pix: StdVec<u8> = (0..w * h).map(|_| 128).collect();
            saddle(&mut pix, w, 14 + seed as usize, 15, 9, 180);
            saddle(&mut pix, w, 44, 30 - seed as usize, 10, 120);
            for v in pix.iter_mut() {
                *v = v.saturating_add(lcg(&mut st) % 40).saturating_sub(20);
            }
            let mut det = Detector::<64, 11, 16>::new(w as u16, h as u16, cfg16()).unwrap();
            run(&mut det, &pix, w);
            let want = reference(&pix, w, h, &cfg16());
            let got = det.candidates();
            assert_eq!(got.len(), want.len(), "seed {seed}");
            assert!(!got.is_empty());
            for (g, r) in got.iter().zip(&want) {
                worst = worst.max((g.x.to_num::<f64>() - r.0).abs());
                worst = worst.max((g.y.to_num::<f64>() - r.1).abs());
                assert!((f64::from(g.response) / f64::from(RESPONSE_PER_UNIT) - r.2).abs() < 1e-9);
            }
            assert_eq!(det.work(), DetectWork::bound(w as u16, h as u16, &cfg16()));
        }
        // Q16.16 rounding of the quadratic peak: half an LSB.
        assert!(worst <= 0.5 / 65536.0 + 1e-12, "{worst}");
    }

    #[test]
    fn overflow_keeps_the_strongest_and_counts_the_dropped() {
        let (w, h) = (96usize, 32usize);
        let mut pix = std::vec![128u8; w * h];
        saddle(&mut pix, w, 16, 16, 10, 120);
        saddle(&mut pix, w, 48, 16, 10, 250);
        saddle(&mut pix, w, 80, 16, 10, 180);
        // At 0.6: the three saddles' centres alone (at the default 0.4 the
        // point between the two right ones, at 0.47, passes too).
        let cfg = DetectConfig {
            threshold: threshold_from_thousandths(600),
            ..cfg16()
        };
        let mut all = Detector::<96, 11, 3>::new(96, 32, cfg).unwrap();
        run(&mut all, &pix, w);
        assert_eq!(all.candidates().len(), 3);
        assert_eq!(all.dropped(), 0);
        assert!(all
            .candidates()
            .windows(2)
            .all(|p| p[0].response > p[1].response));
        let mut few = Detector::<96, 11, 2>::new(96, 32, cfg).unwrap();
        run(&mut few, &pix, w);
        assert_eq!(few.candidates(), &all.candidates()[..2]);
        assert_eq!(few.dropped(), 1);
        assert_eq!(few.work(), all.work());
        // Equal responses: the first in raster order is kept.
        let mut twin = std::vec![128u8; w * h];
        saddle(&mut twin, w, 16, 16, 10, 200);
        saddle(&mut twin, w, 80, 16, 10, 200);
        let mut one = Detector::<96, 11, 1>::new(96, 32, cfg).unwrap();
        run(&mut one, &twin, w);
        assert_eq!(one.candidates().len(), 1);
        assert_eq!(one.candidates()[0].x, Coord::from_num(16));
        assert_eq!(one.dropped(), 1);
        let mut none = Detector::<96, 11, 0>::new(96, 32, cfg).unwrap();
        run(&mut none, &twin, w);
        assert!(none.candidates().is_empty());
        assert_eq!(none.dropped(), 2);
    }

    #[test]
    fn rows_of_the_wrong_length_and_extra_rows_are_refused() {
        let mut det = Detector::<16, 11, 4>::new(12, 3, cfg16()).unwrap();
        assert_eq!(
            det.push_row(&Frame(&[0; 11], 11, 1)),
            Err(Error::RowLength {
                expected: 12,
                got: 11
            })
        );
        let short = det.push_row(&Frame(&[0; 16], 16, 1));
        assert_eq!(short.unwrap_err().kind(), "row length");
        let missing = det.push_row(&Frame(&[0; 12], 12, 0));
        assert_eq!(
            missing,
            Err(Error::RowLength {
                expected: 12,
                got: 0
            })
        );
        assert_eq!(det.rows_pushed(), 0);
        let frame = [7u8; 36];
        for y in 0..3 {
            det.push_row(&Frame(&frame, 12, y + 1)).unwrap();
        }
        assert_eq!(det.push_row(&Frame(&frame, 12, 3)), Err(Error::TooManyRows));
        det.reset();
        assert_eq!(det.rows_pushed(), 0);
        assert!(det.push_row(&Frame(&frame, 12, 1)).is_ok());
        // A source that no longer holds the rows a response row reads.
        let mut det = Detector::<16, 11, 4>::new(16, 20, cfg16()).unwrap();
        let frame = [7u8; 16 * 20];
        for y in 0..8 {
            det.push_row(&Frame(&frame, 16, y + 1)).unwrap();
        }
        struct Newest<'a>(&'a [u8]);
        impl RowSource for Newest<'_> {
            fn frame_row(&self, y: u32) -> Option<&[Sample]> {
                (y == 8).then_some(self.0)
            }
        }
        assert_eq!(det.push_row(&Newest(&[7; 16])), Err(Error::NotBuffered));
        assert_eq!(det.rows_pushed(), 8);
    }

    #[test]
    fn configurations_outside_the_build_are_refused() {
        /// Whether a 16-wide detector of `L` lines refuses `c` for 16 x 10.
        fn refused<const L: usize>(c: DetectConfig) -> bool {
            Detector::<16, L, 4>::new(16, 10, c).is_err()
        }
        let c = cfg16();
        assert!(Detector::<16, 11, 4>::new(17, 10, c).is_err());
        assert!(Detector::<16, 11, 4>::new(0, 10, c).is_err());
        assert!(Detector::<16, 11, 4>::new(16, 0, c).is_err());
        assert!(refused::<5>(c), "L < 2r + 1");
        assert!(
            refused::<11>(DetectConfig { nms_radius: 6, ..c }),
            "L < 2n + 1"
        );
        let wide = DetectConfig {
            outer_radius: 6,
            ..c
        };
        assert!(refused::<11>(wide), "L < 2 outer + 1");
        let huge = DetectConfig {
            outer_radius: 33,
            ..c
        };
        assert!(refused::<67>(huge), "above MAX_RADIUS");
        assert!(!refused::<7>(c.without_outer()));
        assert!(refused::<11>(DetectConfig { threshold: 0, ..c }));
        assert!(refused::<11>(DetectConfig { radius: 0, ..c }));
        assert!(refused::<11>(DetectConfig { nms_radius: 0, ..c }));
        // Frames smaller than the ring: no response, no candidate, no error.
        let mut tiny = Detector::<16, 11, 4>::new(5, 5, c).unwrap();
        run(&mut tiny, &[255; 25], 5);
        assert!(tiny.candidates().is_empty());
        assert_eq!(tiny.work().responses, 0);
    }

    /// A per-pixel integer transcription of the detector on a whole frame
    /// (the arithmetic of the module doc, one pixel at a time, no lines):
    /// candidates in the order `keep` leaves them, and the dropped count.
    fn oracle<const CAP: usize>(
        pix: &[u8],
        w: usize,
        h: usize,
        cfg: &DetectConfig,
    ) -> (StdVec<Candidate>, u32) {
        let (wi, hi) = (w as i64, h as i64);
        let px = |x: i64, y: i64| {
            i64::from(pix[(y.clamp(0, hi - 1) * wi + x.clamp(0, wi - 1)) as usize])
        };
        let bx = |x: i64, y: i64| -> i64 {
            let mut s = 0;
            for dy in -1..=1 {
                for dx in -1..=1 {
                    s += px(x + dx, y + dy);
                }
            }
            s
        };
        let mut circles = std::vec![(ring_pairs(cfg.radius), i64::from(cfg.radius) + 1)];
        if cfg.outer_radius > 0 {
            circles.push((ring_pairs(cfg.outer_radius), i64::from(cfg.reach()) + 1));
        }
        let fits = |x: i64, y: i64, m: i64| x >= m && x <= wi - 1 - m && y >= m && y <= hi - 1 - m;
        let m = i64::from(cfg.radius) + 1;
        let valid = |x: i64, y: i64| fits(x, y, m);
        let mut resp = std::vec![0i64; w * h];
        for y in 0..hi {
            for x in 0..wi {
                if !valid(x, y) {
                    continue;
                }
                let mut loc = 0;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        loc += bx(x + dx, y + dy);
                    }
                }
                let chess = |pairs: &[(isize, isize); 8]| {
                    let (mut sr, mut dr, mut ring) = (0, 0, 0);
                    let mut p = [0i64; 8];
                    for (k, &(dx, dy)) in pairs.iter().enumerate() {
                        let (dx, dy) = (dx as i64, dy as i64);
                        let (a, b) = (bx(x + dx, y + dy), bx(x - dx, y - dy));
                        dr += (a - b).abs();
                        p[k] = a + b;
                        ring += a + b;
                    }
                    for k in 0..4 {
                        sr += (p[k] - p[k + 4]).abs();
                    }
                    9 * sr - 9 * dr - (9 * ring - 16 * loc).abs()
                };
                // Each circle where it fits (the inner one wherever a
                // response is evaluated).
                resp[(y * wi + x) as usize] = circles
                    .iter()
                    .filter(|(_, m)| fits(x, y, *m))
                    .map(|(p, _)| chess(p))
                    .max()
                    .unwrap_or(0);
            }
        }
        let at = |x: i64, y: i64| -> i64 {
            if x < 0 || y < 0 || x >= wi || y >= hi {
                0
            } else {
                resp[(y * wi + x) as usize]
            }
        };
        let n = i64::from(cfg.nms_radius);
        // The threshold of each row: with `adaptive`, from the |R|
        // histogram of every 16th valid column of the valid rows up to `y +
        // n` (the last valid row at the frame's end), halved at the end of a row
        // with 16384 samples or more; `threshold` below 512 samples.
        let mut thr = std::vec![i64::from(cfg.threshold); h];
        if let Some(a) = cfg.adaptive {
            let mut bins = [0u32; 64];
            let mut total = 0u32;
            let t_of = |bins: &[u32; 64], total: u32| -> i64 {
                if total < 512 {
                    return i64::from(cfg.threshold);
                }
                let (mut cum, mut b) = (0, 63);
                for (k, &x) in bins.iter().enumerate() {
                    cum += x;
                    if 2 * cum >= total {
                        b = k as i64;
                        break;
                    }
                }
                let t = (i64::from(a.gain) * (1024 * b + 512) + 999) / 1000;
                t.clamp(i64::from(a.floor), i64::from(a.cap))
            };
            let last = hi - 1 - m;
            for y in m..=last {
                let mut x = m;
                while x <= wi - 1 - m {
                    bins[((resp[(y * wi + x) as usize].abs() >> 10).min(63)) as usize] += 1;
                    total += 1;
                    x += 16;
                }
                if total >= 16384 {
                    for b in bins.iter_mut() {
                        *b = b.div_ceil(2);
                    }
                    total = bins.iter().sum();
                }
                if y - n >= m {
                    thr[(y - n) as usize] = t_of(&bins, total);
                }
            }
            for y in (last - n + 1).max(m)..=last {
                thr[y as usize] = t_of(&bins, total);
            }
        }
        let mut list: Vec<Candidate, CAP> = Vec::new();
        let mut dropped = 0;
        for y in 0..hi {
            for x in 0..wi {
                let v = at(x, y);
                if !valid(x, y) || v < thr[y as usize] {
                    continue;
                }
                let mut is_max = true;
                for dy in -n..=n {
                    for dx in -n..=n {
                        let o = at(x + dx, y + dy);
                        let before = dy < 0 || (dy == 0 && dx < 0);
                        let after = dy > 0 || (dy == 0 && dx > 0);
                        if (before && o >= v) || (after && o > v) {
                            is_max = false;
                        }
                    }
                }
                if is_max {
                    let g = |dx: i64, dy: i64| at(x + dx, y + dy) as i32;
                    let v = v as i32;
                    let c = Candidate {
                        x: coord(x as usize, peak(g(-1, 0), v, g(1, 0))),
                        y: coord(y as usize, peak(g(0, -1), v, g(0, 1))),
                        response: v,
                    };
                    if keep(&mut list, c) {
                        dropped += 1;
                    }
                }
            }
        }
        (list.iter().copied().collect(), dropped)
    }

    /// Random frames (noise, saddles, stripes and checkers that make ties)
    /// in many sizes and configurations, down to widths below the vectorised
    /// kernels' chunk and suppression radii past the margin: the streaming
    /// detector gives the transcription's candidates bit for bit.
    #[test]
    fn bit_identical_to_the_per_pixel_transcription() {
        let mut st = 7u64;
        let mut checked = 0;
        for case in 0..240u32 {
            let w = 5 + (lcg(&mut st) as usize * 76) / 256;
            let h = 5 + (lcg(&mut st) as usize * 40) / 256;
            let radius = 1 + u16::from(lcg(&mut st) % 5);
            let nms_radius = 1 + u16::from(lcg(&mut st) % 6);
            // Half the cases with an outer circle, wider or narrower
            // (the larger response wins either way).
            let outer_radius = match lcg(&mut st) % 4 {
                0 | 1 => 0,
                _ => 1 + u16::from(lcg(&mut st) % 6),
            };
            let threshold = match case % 3 {
                0 => DetectConfig::DEFAULT_THRESHOLD,
                1 => 1,
                _ => 1 + i32::from(lcg(&mut st)) * 40,
            };
            let cfg = DetectConfig {
                radius,
                outer_radius,
                threshold,
                nms_radius,
                adaptive: None,
            };
            let mut pix: StdVec<u8> = std::vec![128; w * h];
            match case % 4 {
                0 => pix.iter_mut().for_each(|v| *v = lcg(&mut st)),
                1 => {
                    let s = 2 + (lcg(&mut st) % 6) as usize;
                    for (k, v) in pix.iter_mut().enumerate() {
                        *v = if ((k % w) / s + (k / w) / s) % 2 == 0 {
                            40
                        } else {
                            220
                        };
                    }
                }
                2 => {
                    for (k, v) in pix.iter_mut().enumerate() {
                        *v = if (k % w) % 3 == 0 { 255 } else { 0 };
                    }
                }
                _ => {
                    for _ in 0..4 {
                        let half = 2 + (lcg(&mut st) % 8) as usize;
                        if w > 2 * half + 1 && h > 2 * half + 1 {
                            let cx = half + (lcg(&mut st) as usize) % (w - 2 * half);
                            let cy = half + (lcg(&mut st) as usize) % (h - 2 * half);
                            saddle(&mut pix, w, cx, cy, half, lcg(&mut st));
                        }
                    }
                    for v in pix.iter_mut() {
                        *v = v.saturating_add(lcg(&mut st) % 16).saturating_sub(8);
                    }
                }
            }
            let mut det = Detector::<80, 18, 24>::new(w as u16, h as u16, cfg).unwrap();
            run(&mut det, &pix, w);
            let (want, dropped) = oracle::<24>(&pix, w, h, &cfg);
            assert_eq!(det.candidates(), &want[..], "case {case}: {w}x{h} {cfg:?}");
            assert_eq!(det.dropped(), dropped, "case {case}");
            assert_eq!(det.work(), DetectWork::bound(w as u16, h as u16, &cfg));
            checked += want.len();
        }
        assert!(checked > 500, "{checked}");
    }

    /// Frames large enough for the adaptive threshold (640 x 448: warm-up
    /// after 13 response rows, a halving of the histogram near the bottom),
    /// noise that grows from top to bottom, saddles and a checker patch:
    /// the streaming detector gives the transcription's candidates bit for
    /// bit; the threshold follows the noise (the floor on a clean frame,
    /// higher the noisier the frame, held at the cap).
    #[test]
    fn adaptive_threshold_matches_the_transcription() {
        let (w, h) = (640usize, 448usize);
        let mut st = 11u64;
        let mut thresholds = StdVec::new();
        for case in 0..4u32 {
            let amp = [0u32, 160, 220, 255][case as usize];
            let mut pix: StdVec<u8> = std::vec![128; w * h];
            for (k, v) in pix.iter_mut().enumerate() {
                // Noise of amplitude up to `amp`, growing down the frame.
                let a = amp * (k / w) as u32 / h as u32;
                let e = (u32::from(lcg(&mut st)) * (2 * a + 1)) >> 8;
                *v = (128 + e as i32 - a as i32).clamp(0, 255) as u8;
            }
            for _ in 0..12 {
                let half = 3 + (lcg(&mut st) % 10) as usize;
                let cx = half + (lcg(&mut st) as usize * 2) % (w - 2 * half);
                let cy = half + (lcg(&mut st) as usize) % (h - 2 * half);
                saddle(&mut pix, w, cx, cy, half, 60 + lcg(&mut st) / 2);
            }
            let base = DetectConfig {
                radius: 4,
                outer_radius: 0,
                threshold: DetectConfig::DEFAULT_THRESHOLD,
                nms_radius: 4,
                adaptive: Some(Adaptive::DEFAULT),
            };
            let capped = DetectConfig {
                adaptive: Some(Adaptive {
                    cap: 13_000,
                    ..Adaptive::DEFAULT
                }),
                ..base
            };
            let variants = [
                base,
                DetectConfig {
                    adaptive: Some(Adaptive {
                        floor: 1,
                        cap: Response::MAX,
                        gain: 3000,
                    }),
                    radius: 3,
                    ..base
                },
                capped,
                DetectConfig {
                    outer_radius: 6,
                    ..base
                },
            ];
            for cfg in variants {
                let mut det = Detector::<640, 13, 400>::new(w as u16, h as u16, cfg).unwrap();
                run(&mut det, &pix, w);
                let (want, dropped) = oracle::<400>(&pix, w, h, &cfg);
                assert_eq!(det.candidates(), &want[..], "case {case} {cfg:?}");
                assert_eq!(det.dropped(), dropped, "case {case}");
                assert!(det.noise().total() > 8192, "{}", det.noise().total());
                let t = det.threshold();
                if cfg == base {
                    thresholds.push(t);
                }
                if cfg == capped && amp > 0 {
                    assert_eq!(t, 13_000, "held at the cap");
                }
            }
        }
        assert_eq!(thresholds[0], Adaptive::DEFAULT.floor, "clean frame");
        assert!(
            thresholds.windows(2).all(|p| p[0] < p[1]),
            "noisier frames, higher thresholds: {thresholds:?}"
        );
    }

    /// The histogram's threshold: none before the warm-up, the median bin's
    /// centre times the gain, clamped; halving keeps the median bin.
    #[test]
    fn noise_meter_threshold_is_the_scaled_median() {
        let a = Adaptive {
            floor: 1,
            cap: 1 << 20,
            gain: 1000,
        };
        let mut m = NoiseMeter::new();
        for k in 0..NOISE_WARMUP - 1 {
            m.add(if k % 2 == 0 {
                5 * 1024 + 7
            } else {
                -(9 * 1024)
            });
        }
        assert_eq!(m.threshold(&a), None);
        m.add(-(5 * 1024));
        // 256 samples in bin 5, 256 in bin 9: the median bin is 5.
        assert_eq!(m.threshold(&a), Some(5 * 1024 + 512));
        let a14 = Adaptive { gain: 1400, ..a };
        assert_eq!(
            m.threshold(&a14),
            Some((1400 * (5 * 1024 + 512) + 999) / 1000)
        );
        assert_eq!(
            m.threshold(&Adaptive {
                cap: 100,
                floor: 50,
                ..a
            }),
            Some(100)
        );
        assert_eq!(
            m.threshold(&Adaptive {
                floor: 9000,
                cap: 1 << 20,
                ..a
            }),
            Some(9000)
        );
        // Extremes go to the last bin; halving keeps the total bounded.
        for _ in 0..3 * NOISE_HALVE_AT {
            m.add(Response::MIN);
        }
        assert!(m.total() < NOISE_HALVE_AT);
        assert_eq!(m.threshold(&a), Some(63 * 1024 + 512));
    }

    #[test]
    fn line_buffer_bytes_are_the_arrays() {
        type D = Detector<640, 9, 0>;
        assert_eq!(D::LINE_BUFFER_BYTES, 640 * (4 * 9 + 4));
        assert!(core::mem::size_of::<D>() >= D::LINE_BUFFER_BYTES);
        assert!(core::mem::size_of::<D>() < D::LINE_BUFFER_BYTES + 256 + NOISE_METER_BYTES);
        assert_eq!(core::mem::size_of::<NoiseMeter>(), NOISE_METER_BYTES);
    }
}
