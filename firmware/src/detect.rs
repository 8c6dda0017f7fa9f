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
//! # Streaming
//! When row `y` arrives, the box sums of row `y - 1` are formed (from the two
//! previous raw rows, kept here, and row `y`), then the responses of row
//! `c = y - 1 - r` (they read box rows `c - r ..= c + r`), then the maxima of
//! row `j = c - n` are confirmed (they read response rows `j - n ..= j + n`).
//! Candidates of row `j` are therefore final [`Detector::latency_rows`] `= 1 +
//! r + n` rows later; the last row of the frame flushes the `n` rows still
//! open (rows past the frame are absent, as in the reference).
//!
//! Responses are zero where the ring does not fit (a margin of `r + 1`, as in
//! the reference): only rows and columns `r + 1 ..= len - r - 2` are evaluated.
//! As the ring reads box rows `c ± r` only, box rows 0 and `h - 1` (the only
//! ones where the reference's vertical edge replication matters) are never
//! read and never formed; columns are clamped exactly as the reference's
//! `box3` (they too are never read, but cost nothing).
//!
//! # Non-maximum suppression
//! A pixel is a candidate when its response is at least the threshold, larger
//! than every response before it in raster order within the `(2n+1)^2`
//! window, and not smaller than every response after it (ties go to the first
//! in raster order, as in the reference). Out-of-frame neighbours are absent
//! in the reference; here they read as zero, which is the same because the
//! threshold is positive ([`DetectConfig`] refuses anything else). The test is
//! separable and pixel-value independent: per centre row, the column maxima of
//! the `n` rows above and the `n` rows below, then the windowed row maxima of
//! those two lines and of the centre row's left and right halves.
//!
//! # RAM (line buffers)
//! `W * (2 + 6 L + 8)` bytes for `Detector<W, L, CAP>`: two raw rows (`u8`),
//! `L` rows of box sums (`u16`), `L` rows of responses (`i32`) and two `i32`
//! scratch lines of the suppression. `L = 2 max(r, n) + 1`
//! ([`DetectConfig::lines`]). Plus `CAP` candidates of 12 bytes. See
//! [`line_buffer_bytes`].

use heapless::Vec;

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
    /// Smallest response kept, in [`Response`] units (at least 1).
    pub threshold: Response,
    /// A candidate must be the largest response within this many pixels (at
    /// least 1).
    pub nms_radius: u16,
}

/// The reference's threshold `t / 1000` (intensity units) in [`Response`]
/// units, rounded up: the reference keeps `R >= t / 1000`, i.e. `R9 >=
/// t * 20655 / 1000`, i.e. `R9 >= ceil(t * 20655 / 1000)`. 600 (the default
/// 0.6) gives 12393 exactly.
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
    /// The reference's default threshold, 0.6 in intensity units.
    pub const DEFAULT_THRESHOLD: Response = threshold_from_thousandths(600);

    /// Defaults for markers of diameter at least `d_min` (the reference's
    /// `DetectConfig::for_diameters`): the circle at half the smallest
    /// sector-disk radius, `radius = max(3, round(0.175 d_min))` (exact
    /// rational rounding, half away from zero), `nms_radius = max(radius, 3)`,
    /// threshold 0.6.
    pub fn for_diameters(d_min: Length) -> DetectConfig {
        // 0.175 = 7 / 40; d_min < 2^15 px, so 7 * bits < 2^34.
        let bits = i128::from(d_min.to_bits()).max(0);
        let r = div_round(bits.saturating_mul(7), 40i128 << 16);
        let radius = u16::try_from(r).unwrap_or(u16::MAX).max(3);
        DetectConfig {
            radius,
            threshold: Self::DEFAULT_THRESHOLD,
            nms_radius: radius.max(3),
        }
    }

    /// Line buffers this configuration needs: `2 max(radius, nms_radius) + 1`
    /// (the `L` of [`Detector`]).
    pub const fn lines(&self) -> usize {
        let m = if self.radius > self.nms_radius {
            self.radius
        } else {
            self.nms_radius
        };
        (m as usize).saturating_mul(2).saturating_add(1)
    }

    /// Rows between the arrival of a row and the confirmation of that row's
    /// candidates: `1 + radius + nms_radius`.
    pub const fn latency_rows(&self) -> u32 {
        1u32.saturating_add(self.radius as u32)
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
}

impl DetectWork {
    /// The work of a whole `width x height` frame: `width * (height - 2)` box
    /// sums, `(width - 2r - 2) * (height - 2r - 2)` responses and as many
    /// suppression tests (zero where negative).
    ///
    /// # Work bound
    /// Constant: no loop.
    pub const fn bound(width: u16, height: u16, cfg: &DetectConfig) -> DetectWork {
        let m2 = (cfg.radius as u32).saturating_add(1).saturating_mul(2);
        let (w, h) = (width as u32, height as u32);
        let inner = w.saturating_sub(m2).saturating_mul(h.saturating_sub(m2));
        DetectWork {
            box_sums: w.saturating_mul(h.saturating_sub(2)),
            responses: inner,
            nms_tests: inner,
        }
    }
}

/// Bytes of line buffers a `Detector<W, L, _>` holds: `W * (2 + 6 L + 8)`.
pub const fn line_buffer_bytes(w: usize, lines: usize) -> usize {
    let per_column = 2usize
        .saturating_add(lines.saturating_mul(2 + 4))
        .saturating_add(8);
    w.saturating_mul(per_column)
}

/// The streaming detector for frames up to `W` samples wide, with `L` line
/// buffers (`L >= DetectConfig::lines()`) and room for `CAP` candidates.
///
/// # Work bound
/// Per row pushed: `width` box sums (6 adds each); for rows `r+1..=h-r-2`,
/// `width - 2r - 2` responses (25 box-sum reads, 13 absolute values, about 50
/// adds and 4 multiplies each) and, `n` rows later, as many suppression tests
/// (at most `6n + 2` comparisons each, after `2n` comparisons per column for
/// the column maxima); the last row adds the suppression of `n` rows. Each
/// candidate found adds one quadratic peak (2 divisions) and one ordered
/// insertion (at most `CAP` moves). [`DetectWork::bound`] gives the per-frame
/// counts, which [`Detector::work`] reproduces whatever the pixels hold.
#[derive(Debug, Clone)]
pub struct Detector<const W: usize, const L: usize, const CAP: usize> {
    cfg: DetectConfig,
    width: u16,
    height: u16,
    /// `(dx, dy)` of ring samples `0..8`; sample `k + 8` lies at `(-dx, -dy)`.
    pairs: [(isize, isize); 8],
    /// The two previous raw rows, slot `row % 2`.
    raw: [[Sample; W]; 2],
    /// Box sums, slot `row % L`.
    boxes: [[BoxSum; W]; L],
    /// Responses, slot `row % L`.
    resp: [[Response; W]; L],
    /// Column maxima of the `n` response rows above the centre row.
    above: [Response; W],
    /// Column maxima of the `n` response rows below the centre row.
    below: [Response; W],
    /// Rows pushed since the last reset.
    rows: u16,
    candidates: Vec<Candidate, CAP>,
    dropped: u32,
    work: DetectWork,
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
            || cfg.lines() > L
            || cfg.threshold < 1
        {
            return Err(Error::BadConfig);
        }
        Ok(Detector {
            cfg,
            width,
            height,
            pairs: ring_pairs(cfg.radius),
            raw: [[0; W]; 2],
            boxes: [[0; W]; L],
            resp: [[0; W]; L],
            above: [0; W],
            below: [0; W],
            rows: 0,
            candidates: Vec::new(),
            dropped: 0,
            work: DetectWork {
                box_sums: 0,
                responses: 0,
                nms_tests: 0,
            },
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
    /// See [`Detector`]: fixed per row, the last row adds `n` suppression rows.
    pub fn push_row(&mut self, row: &[Sample]) -> Result<(), Error> {
        let w = usize::from(self.width);
        if row.len() != w {
            return Err(Error::RowLength {
                expected: self.width,
                got: u32::try_from(row.len()).unwrap_or(u32::MAX),
            });
        }
        if self.rows >= self.height {
            return Err(Error::TooManyRows);
        }
        let y = usize::from(self.rows);
        if y >= 2 {
            self.box_row(y.saturating_sub(1), row);
        }
        if let Some(dst) = slot::<2>(y)
            .and_then(|s| self.raw.get_mut(s))
            .and_then(|r| r.get_mut(..w))
        {
            dst.copy_from_slice(row);
        }
        let (r, n) = (
            usize::from(self.cfg.radius),
            usize::from(self.cfg.nms_radius),
        );
        let rows = self.valid_rows();
        if let Some(c) = y.checked_sub(r.saturating_add(1)) {
            if within(rows, c) {
                self.response_row(c);
            }
            let last = y.saturating_add(1) == usize::from(self.height);
            let extra = if last { n } else { 0 };
            for k in 0..=extra {
                match c.saturating_add(k).checked_sub(n) {
                    Some(j) if within(rows, j) => self.nms_row(j),
                    _ => {}
                }
            }
        }
        self.rows = self.rows.saturating_add(1);
        Ok(())
    }

    fn margin(&self) -> usize {
        usize::from(self.cfg.radius).saturating_add(1)
    }

    /// Rows where the response is evaluated.
    fn valid_rows(&self) -> Option<(usize, usize)> {
        span(self.height, self.margin())
    }

    /// Columns where the response is evaluated.
    fn valid_cols(&self) -> Option<(usize, usize)> {
        span(self.width, self.margin())
    }

    /// Box sums of row `b` (`1 <= b`), from raw rows `b - 1`, `b` (kept) and
    /// `b + 1` (`cur`), columns clamped at the frame edge.
    fn box_row(&mut self, b: usize, cur: &[Sample]) {
        let w = usize::from(self.width);
        let last = w.saturating_sub(1);
        let p2 = slot::<2>(b.saturating_sub(1)).and_then(|s| self.raw.get(s));
        let p1 = slot::<2>(b).and_then(|s| self.raw.get(s));
        let (Some(p2), Some(p1)) = (p2, p1) else {
            return;
        };
        let Some(dst) = slot::<L>(b).and_then(|s| self.boxes.get_mut(s)) else {
            return;
        };
        let v3 = |col: usize| -> BoxSum {
            let at = |r: &[Sample]| BoxSum::from(r.get(col).copied().unwrap_or(0));
            at(p2).saturating_add(at(p1)).saturating_add(at(cur))
        };
        // Rolling window of column sums: left, middle, right (clamped).
        let mut left = v3(0);
        let mut mid = left;
        for (col, out) in dst.iter_mut().enumerate().take(w) {
            let right = v3(col.saturating_add(1).min(last));
            *out = left.saturating_add(mid).saturating_add(right);
            left = mid;
            mid = right;
            self.work.box_sums = self.work.box_sums.saturating_add(1);
        }
    }

    /// Responses of row `c` (a valid row: box rows `c - r ..= c + r` exist).
    fn response_row(&mut self, c: usize) {
        let Some((c0, c1)) = self.valid_cols() else {
            return;
        };
        let boxes = &self.boxes;
        let row_at = |dy: isize| -> Option<&[BoxSum; W]> {
            c.checked_add_signed(dy)
                .and_then(slot::<L>)
                .and_then(|s| boxes.get(s))
        };
        let mut plus: [Option<&[BoxSum; W]>; 8] = [None; 8];
        let mut minus: [Option<&[BoxSum; W]>; 8] = [None; 8];
        for ((p, m), &(_, dy)) in plus.iter_mut().zip(minus.iter_mut()).zip(&self.pairs) {
            *p = row_at(dy);
            *m = row_at(dy.saturating_neg());
        }
        let local = [row_at(-1), row_at(0), row_at(1)];
        let Some(out) = slot::<L>(c).and_then(|s| self.resp.get_mut(s)) else {
            return;
        };
        for i in c0..=c1 {
            let at = |row: Option<&[BoxSum; W]>, dx: isize| -> i32 {
                row.and_then(|r| i.checked_add_signed(dx).and_then(|col| r.get(col)))
                    .map_or(0, |&v| i32::from(v))
            };
            // Ranges: box sums <= 2295, so every sum below is < 2^19.
            let mut p = [0i32; 8];
            let (mut dr, mut ring) = (0i32, 0i32);
            for (((pk, rp), rm), &(dx, _)) in p.iter_mut().zip(&plus).zip(&minus).zip(&self.pairs) {
                let a = at(*rp, dx);
                let b = at(*rm, dx.saturating_neg());
                dr = dr.saturating_add(a.saturating_sub(b).saturating_abs());
                *pk = a.saturating_add(b);
                ring = ring.saturating_add(*pk);
            }
            // SR: |I_n + I_{n+8} - I_{n+4} - I_{n+12}| = |p_n - p_{n+4}|, n < 4.
            let sr = p.iter().zip(p.iter().skip(4)).fold(0i32, |acc, (x, y)| {
                acc.saturating_add(x.saturating_sub(*y).saturating_abs())
            });
            let mut loc = 0i32;
            for row in local {
                for dx in -1..=1 {
                    loc = loc.saturating_add(at(row, dx));
                }
            }
            let mr = ring
                .saturating_mul(9)
                .saturating_sub(loc.saturating_mul(16))
                .saturating_abs();
            let r9 = sr
                .saturating_mul(9)
                .saturating_sub(dr.saturating_mul(9))
                .saturating_sub(mr);
            if let Some(o) = out.get_mut(i) {
                *o = r9;
            }
            self.work.responses = self.work.responses.saturating_add(1);
        }
    }

    /// Confirm the local maxima of row `j` (a valid row; response rows up to
    /// `j + n` exist, or lie past the last valid row).
    fn nms_row(&mut self, j: usize) {
        let Some((c0, c1)) = self.valid_cols() else {
            return;
        };
        let rows = self.valid_rows();
        let n = usize::from(self.cfg.nms_radius);
        let count = c1.saturating_sub(c0).saturating_add(1);
        for v in self.above.iter_mut().skip(c0).take(count) {
            *v = 0;
        }
        for v in self.below.iter_mut().skip(c0).take(count) {
            *v = 0;
        }
        // Rows outside the valid rows hold zero responses: skipping them is
        // taking the maximum with 0, which never changes the outcome for a
        // response at or above the (positive) threshold.
        let resp = &self.resp;
        let valid_row = |row: Option<usize>| {
            row.filter(|&r| within(rows, r))
                .and_then(slot::<L>)
                .and_then(|s| resp.get(s))
        };
        for d in 1..=n {
            for (dst, row) in [
                (&mut self.above, j.checked_sub(d)),
                (&mut self.below, j.checked_add(d)),
            ] {
                if let Some(src) = valid_row(row) {
                    for (t, s) in dst.iter_mut().zip(src).skip(c0).take(count) {
                        *t = (*t).max(*s);
                    }
                }
            }
        }
        let Some(centre) = valid_row(Some(j)) else {
            return;
        };
        let up = valid_row(j.checked_sub(1));
        let down = valid_row(j.checked_add(1));
        let threshold = self.cfg.threshold;
        let in_cols = |col: &usize| (c0..=c1).contains(col);
        for i in c0..=c1 {
            let v = centre.get(i).copied().unwrap_or(0);
            let lo = i.saturating_sub(n).max(c0);
            let hi = i.saturating_add(n).min(c1);
            let wmax = |line: &[Response; W], from: usize, to: usize| {
                line.iter()
                    .skip(from)
                    .take(to.saturating_sub(from))
                    .fold(0, |m: Response, &x| m.max(x))
            };
            let span_n = hi.saturating_add(1);
            let m_above = wmax(&self.above, lo, span_n);
            let m_below = wmax(&self.below, lo, span_n);
            let m_left = wmax(centre, lo, i);
            let m_right = wmax(centre, i.saturating_add(1), span_n);
            self.work.nms_tests = self.work.nms_tests.saturating_add(1);
            if v >= threshold && v > m_above && v >= m_below && v > m_left && v >= m_right {
                let h = |col: Option<usize>| {
                    col.filter(in_cols)
                        .and_then(|c| centre.get(c))
                        .copied()
                        .unwrap_or(0)
                };
                let vert =
                    |r: Option<&[Response; W]>| r.and_then(|r| r.get(i)).copied().unwrap_or(0);
                let cand = Candidate {
                    x: coord(i, peak(h(i.checked_sub(1)), v, h(i.checked_add(1)))),
                    y: coord(j, peak(vert(up), v, vert(down))),
                    response: v,
                };
                if keep(&mut self.candidates, cand) {
                    self.dropped = self.dropped.saturating_add(1);
                }
            }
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
        for row in pix.chunks(w) {
            det.push_row(row).unwrap();
        }
        assert!(det.is_complete());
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
        let r = cfg.radius as i64;
        let offs: StdVec<(i64, i64)> = (0..16)
            .map(|k| {
                let a = k as f64 * core::f64::consts::TAU / 16.0;
                (
                    (r as f64 * a.cos()).round() as i64,
                    (r as f64 * a.sin()).round() as i64,
                )
            })
            .collect();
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
                let ring: StdVec<f64> = offs.iter().map(|o| at(o.0, o.1)).collect();
                let sr: f64 = (0..4)
                    .map(|n| (ring[n] + ring[n + 8] - ring[n + 4] - ring[n + 12]).abs())
                    .sum();
                let dr: f64 = (0..8).map(|n| (ring[n] - ring[n + 8]).abs()).sum();
                let mean = ring.iter().sum::<f64>() / 16.0;
                let mut local = 0.0;
                for dj in -1..=1 {
                    for di in -1..=1 {
                        local += at(di, dj);
                    }
                }
                resp[j as usize * w + i as usize] = sr - dr - 16.0 * (mean - local / 9.0).abs();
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
        assert_eq!(DetectConfig::DEFAULT_THRESHOLD, 12393);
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
            if got.radius != want {
                let tie = (7 * (i64::from(q) << 12)) % (40 << 16) == 20 << 16;
                assert!(tie && got.radius == want + 1, "d_min = {d}");
                diverged.push(d);
            }
        }
        assert_eq!(diverged, [180.0, 340.0]);
        let c = DetectConfig::for_diameters(Length::from_bits(24 << 16));
        assert_eq!(
            (c.radius, c.nms_radius, c.lines(), c.latency_rows()),
            (4, 4, 9, 9)
        );
        assert_eq!((cfg16().radius, cfg16().lines()), (3, 7));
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
        let mut det = Detector::<40, 7, 8>::new(w as u16, h as u16, cfg16()).unwrap();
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
        let mut det = Detector::<33, 7, 8>::new(33, 33, cfg16()).unwrap();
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
            let mut det = Detector::<64, 7, 16>::new(w as u16, h as u16, cfg16()).unwrap();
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
        let mut all = Detector::<96, 7, 3>::new(96, 32, cfg16()).unwrap();
        run(&mut all, &pix, w);
        assert_eq!(all.candidates().len(), 3);
        assert_eq!(all.dropped(), 0);
        assert!(all
            .candidates()
            .windows(2)
            .all(|p| p[0].response > p[1].response));
        let mut few = Detector::<96, 7, 2>::new(96, 32, cfg16()).unwrap();
        run(&mut few, &pix, w);
        assert_eq!(few.candidates(), &all.candidates()[..2]);
        assert_eq!(few.dropped(), 1);
        assert_eq!(few.work(), all.work());
        // Equal responses: the first in raster order is kept.
        let mut twin = std::vec![128u8; w * h];
        saddle(&mut twin, w, 16, 16, 10, 200);
        saddle(&mut twin, w, 80, 16, 10, 200);
        let mut one = Detector::<96, 7, 1>::new(96, 32, cfg16()).unwrap();
        run(&mut one, &twin, w);
        assert_eq!(one.candidates().len(), 1);
        assert_eq!(one.candidates()[0].x, Coord::from_num(16));
        assert_eq!(one.dropped(), 1);
        let mut none = Detector::<96, 7, 0>::new(96, 32, cfg16()).unwrap();
        run(&mut none, &twin, w);
        assert!(none.candidates().is_empty());
        assert_eq!(none.dropped(), 2);
    }

    #[test]
    fn rows_of_the_wrong_length_and_extra_rows_are_refused() {
        let mut det = Detector::<16, 7, 4>::new(12, 3, cfg16()).unwrap();
        assert_eq!(
            det.push_row(&[0; 11]),
            Err(Error::RowLength {
                expected: 12,
                got: 11
            })
        );
        assert_eq!(det.push_row(&[0; 16]).unwrap_err().kind(), "row length");
        assert_eq!(det.rows_pushed(), 0);
        for _ in 0..3 {
            det.push_row(&[7; 12]).unwrap();
        }
        assert_eq!(det.push_row(&[7; 12]), Err(Error::TooManyRows));
        det.reset();
        assert_eq!(det.rows_pushed(), 0);
        assert!(det.push_row(&[7; 12]).is_ok());
    }

    #[test]
    fn configurations_outside_the_build_are_refused() {
        let c = cfg16();
        assert!(Detector::<16, 7, 4>::new(17, 10, c).is_err());
        assert!(Detector::<16, 7, 4>::new(0, 10, c).is_err());
        assert!(Detector::<16, 7, 4>::new(16, 0, c).is_err());
        assert!(Detector::<16, 5, 4>::new(16, 10, c).is_err(), "L < 2r + 1");
        let big_nms = DetectConfig { nms_radius: 4, ..c };
        assert!(
            Detector::<16, 7, 4>::new(16, 10, big_nms).is_err(),
            "L < 2n + 1"
        );
        assert!(Detector::<16, 7, 4>::new(16, 10, DetectConfig { threshold: 0, ..c }).is_err());
        assert!(Detector::<16, 7, 4>::new(16, 10, DetectConfig { radius: 0, ..c }).is_err());
        assert!(Detector::<16, 7, 4>::new(16, 10, DetectConfig { nms_radius: 0, ..c }).is_err());
        // Frames smaller than the ring: no response, no candidate, no error.
        let mut tiny = Detector::<16, 7, 4>::new(5, 5, c).unwrap();
        run(&mut tiny, &[255; 25], 5);
        assert!(tiny.candidates().is_empty());
        assert_eq!(tiny.work().responses, 0);
    }

    #[test]
    fn line_buffer_bytes_are_the_arrays() {
        type D = Detector<640, 9, 0>;
        assert_eq!(D::LINE_BUFFER_BYTES, 640 * (2 + 6 * 9 + 8));
        assert!(core::mem::size_of::<D>() >= D::LINE_BUFFER_BYTES);
        assert!(core::mem::size_of::<D>() < D::LINE_BUFFER_BYTES + 256);
    }
}
