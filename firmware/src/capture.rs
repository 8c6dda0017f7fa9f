//! Capture: the row ring buffer that holds the most recent rows of a frame,
//! and the [`Window`] view through which the later stages read pixels.
//!
//! No full frame is ever stored: the ring holds `H` rows of up to `W` samples
//! (`W * H` bytes of RAM), enough for the tallest marker the configuration
//! looks for plus the detector's latency.

use crate::error::Error;
use crate::format::Sample;

/// Read access to the pixels of a frame region. `None` outside the frame or
/// outside the buffered rows: callers treat such pixels as missing, never as
/// a value.
pub trait Window {
    /// Sample at column `x`, row `y` of the frame.
    fn sample(&self, x: i32, y: i32) -> Option<Sample>;

    /// Row `y` from column 0, when the window holds it as one slice: then
    /// `sample(x, y)` is `None` for `x < 0` and `row_samples(y)?.get(x)`
    /// otherwise, and a caller scanning the row may index it instead (the
    /// same values, without the per-sample row lookup). `None` (the
    /// default) when it does not, or when row `y` is missing.
    ///
    /// # Work bound
    /// Constant.
    fn row_samples(&self, _y: i32) -> Option<&[Sample]> {
        None
    }
}

/// Samples of one row of a [`Window`] read column by column: through
/// [`Window::row_samples`] where the window has it, else
/// [`Window::sample`]; the same values either way.
#[derive(Debug, Clone, Copy)]
pub struct RowReader<'a, W: Window + ?Sized> {
    win: &'a W,
    row: Option<&'a [Sample]>,
    y: i32,
}

impl<'a, W: Window + ?Sized> RowReader<'a, W> {
    /// A reader of row `y` of `win`.
    ///
    /// # Work bound
    /// Constant: one row lookup.
    pub fn new(win: &'a W, y: i32) -> Self {
        RowReader {
            win,
            row: win.row_samples(y),
            y,
        }
    }

    /// `win.sample(x, y)`.
    ///
    /// # Work bound
    /// Constant.
    pub fn get(&self, x: i32) -> Option<Sample> {
        match self.row {
            Some(r) => usize::try_from(x).ok().and_then(|x| r.get(x)).copied(),
            None => self.win.sample(x, self.y),
        }
    }
}

/// The last `H` rows of a frame at most `W` samples wide.
#[derive(Debug, Clone)]
pub struct RowRing<const W: usize, const H: usize> {
    rows: [[Sample; W]; H],
    width: u16,
    /// Frame index of the next row to be pushed (= rows pushed so far).
    next: u32,
}

impl<const W: usize, const H: usize> RowRing<W, H> {
    /// An empty ring for rows of `width` samples.
    ///
    /// # Errors
    /// [`Error::BadConfig`] when `width` is 0 or more than `W`.
    pub const fn new(width: u16) -> Result<Self, Error> {
        const { assert!(W > 0 && H > 0 && W <= u16::MAX as usize && H <= u16::MAX as usize) };
        if width == 0 || width as usize > W {
            return Err(Error::BadConfig);
        }
        Ok(RowRing {
            rows: [[0; W]; H],
            width,
            next: 0,
        })
    }

    /// Forget all rows (start of a frame).
    pub fn reset(&mut self) {
        self.next = 0;
    }

    /// Configured row width.
    pub const fn width(&self) -> u16 {
        self.width
    }

    /// Rows pushed since the last reset.
    pub const fn rows_pushed(&self) -> u32 {
        self.next
    }

    /// Append the next row, overwriting the oldest when full.
    ///
    /// # Errors
    /// [`Error::RowLength`] when `row` is not exactly `width` samples; the
    /// ring is unchanged.
    ///
    /// # Work bound
    /// One copy of `width` samples.
    pub fn push(&mut self, row: &[Sample]) -> Result<(), Error> {
        if row.len() != usize::from(self.width) {
            return Err(Error::RowLength {
                expected: self.width,
                got: u32::try_from(row.len()).unwrap_or(u32::MAX),
            });
        }
        let slot = (self.next as usize).checked_rem(H).unwrap_or(0);
        if let Some(dst) = self.rows.get_mut(slot).and_then(|r| r.get_mut(..row.len())) {
            dst.copy_from_slice(row);
        }
        self.next = self.next.saturating_add(1);
        Ok(())
    }

    /// Whether frame row `y` is still (or already) in the ring.
    pub const fn holds_row(&self, y: i32) -> bool {
        if y < 0 || (y as u32) >= self.next {
            return false;
        }
        // No underflow: y < next was checked above.
        (self.next.wrapping_sub(y as u32)) as usize <= H
    }

    /// Frame row `y` if it is buffered.
    pub fn row(&self, y: i32) -> Option<&[Sample]> {
        if !self.holds_row(y) {
            return None;
        }
        self.rows
            .get((y as usize).checked_rem(H).unwrap_or(0))
            .and_then(|r| r.get(..usize::from(self.width)))
    }
}

impl<const W: usize, const H: usize> Window for RowRing<W, H> {
    fn sample(&self, x: i32, y: i32) -> Option<Sample> {
        if x < 0 {
            return None;
        }
        self.row(y)?.get(x as usize).copied()
    }

    fn row_samples(&self, y: i32) -> Option<&[Sample]> {
        self.row(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_last_h_rows() {
        let mut r = RowRing::<4, 3>::new(4).unwrap();
        for y in 0..5u8 {
            r.push(&[y, y + 10, y + 20, y + 30]).unwrap();
        }
        assert_eq!(r.sample(0, 1), None, "row 1 was overwritten");
        assert_eq!(r.sample(1, 2), Some(12));
        assert_eq!(r.sample(3, 4), Some(34));
        assert_eq!(r.sample(0, 5), None, "row 5 has not arrived");
        assert_eq!(r.sample(4, 4), None, "column 4 is outside the frame");
        assert_eq!(r.sample(-1, 4), None);
        assert_eq!(r.sample(0, -1), None);
        // The row reader gives the same samples, both ways.
        struct PerSample<'a>(&'a RowRing<4, 3>);
        impl Window for PerSample<'_> {
            fn sample(&self, x: i32, y: i32) -> Option<Sample> {
                self.0.sample(x, y)
            }
        }
        let per = PerSample(&r);
        for y in -1..7 {
            let (a, b) = (RowReader::new(&r, y), RowReader::new(&per, y));
            for x in -2..6 {
                assert_eq!(a.get(x), r.sample(x, y), "{x} {y}");
                assert_eq!(b.get(x), r.sample(x, y), "{x} {y}");
            }
        }
    }

    #[test]
    fn rows_of_the_wrong_length_are_refused() {
        let mut r = RowRing::<8, 2>::new(6).unwrap();
        assert_eq!(
            r.push(&[0; 5]),
            Err(Error::RowLength {
                expected: 6,
                got: 5
            })
        );
        assert_eq!(
            r.push(&[0; 7]),
            Err(Error::RowLength {
                expected: 6,
                got: 7
            })
        );
        assert_eq!(r.rows_pushed(), 0);
        assert!(r.push(&[1; 6]).is_ok());
        assert!(RowRing::<8, 2>::new(9).is_err());
        assert!(RowRing::<8, 2>::new(0).is_err());
    }
}
