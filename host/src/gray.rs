//! An 8-bit greyscale image, row-major, the one frame type every stage reads.

/// An 8-bit greyscale image stored row by row (`data[y * width + x]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gray8 {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` samples, row-major.
    pub data: Vec<u8>,
}

impl Gray8 {
    /// A `width x height` image filled with `value`.
    pub fn filled(width: usize, height: usize, value: u8) -> Self {
        Gray8 {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Sample at column `x`, row `y`, or `None` outside the image.
    pub fn get(&self, x: i64, y: i64) -> Option<u8> {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            None
        } else {
            self.data.get(y as usize * self.width + x as usize).copied()
        }
    }

    /// Sample at `(x, y)` as an intensity in `0..1`, or `None` outside.
    pub fn intensity(&self, x: i64, y: i64) -> Option<f64> {
        self.get(x, y).map(|v| f64::from(v) / 255.0)
    }

    /// The image as intensities in `0..1`, row-major.
    pub fn to_f64(&self) -> Vec<f64> {
        self.data.iter().map(|&v| f64::from(v) / 255.0).collect()
    }
}
