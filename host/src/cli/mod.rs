//! The commands beyond `detect` and `demo`, one module each.

pub mod check;
pub mod marker;
pub mod stream;

use quadmark_host::source::synthetic::SyntheticConfig;

/// The diameter range to search: the one given on the command line; where
/// a bound is not given, for a `synthetic` source a margin around the
/// diameters it draws (0.8 `dmin` to 1.2 `dmax`, rounded outward to whole pixels), else `default`.
pub fn diameters(
    spec: &str,
    d_min: Option<f64>,
    d_max: Option<f64>,
    default: (f64, f64),
) -> (f64, f64) {
    let (lo, hi) = if spec.starts_with("synthetic") {
        SyntheticConfig::parse(spec).map_or(default, |c| {
            ((0.8 * c.d_min).floor(), (1.2 * c.d_max).ceil())
        })
    } else {
        default
    };
    let (lo, hi) = (d_min.unwrap_or(lo), d_max.unwrap_or(hi));
    crate::check_diameters(lo, hi);
    (lo, hi)
}
