//! The options of a V4L2 source and their command-line form (compiled
//! without the `v4l2` feature, so the default `cargo test` covers the
//! parsing).
//!
//! A V4L2 source spec is a device path or index with optional
//! `,key=value` settings, in the style of the `synthetic` spec:
//!
//! ```text
//! /dev/video0
//! 2                                   (= /dev/video2)
//! /dev/video0,format=YUYV,size=640x480,fps=30
//! /dev/video0,format=GREY,width=320,height=240,bytesperline=384,buffers=6,timeout=2
//! ```
//!
//! | key | value | default |
//! |---|---|---|
//! | `format` | a four-character code or alias of [`PixelFormat`], or `auto` | `auto`: GREY if offered, else the first 8-bit YUV format in [`PixelFormat::PREFERENCE`] |
//! | `width`, `height`, `size=WxH` | the frame size to ask for (the driver picks the nearest it supports) | the driver's current size |
//! | `fps` | frames per second to ask for | the driver's current rate |
//! | `bytesperline` | a row stride to ask for (drivers may ignore it or round it; the one they report is always honoured) | the driver's choice |
//! | `buffers` | mmap buffers to request (1..=32) | 4 |
//! | `latest` | `1`: hand out the newest filled buffer, skipping (and counting as dropped) older ones; `0`: every buffer in order | 1 |
//! | `timeout` | seconds to wait for a frame before giving up | 5 |

use super::luma::PixelFormat;
use std::time::Duration;

/// What to ask a V4L2 device for. `None` fields leave the driver's current
/// setting.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Options {
    /// The pixel format; `None` chooses automatically (GREY first).
    pub format: Option<PixelFormat>,
    /// Requested frame width in pixels.
    pub width: Option<u32>,
    /// Requested frame height in pixels.
    pub height: Option<u32>,
    /// Requested frame rate.
    pub fps: Option<u32>,
    /// Requested stride of the first plane in bytes.
    pub bytes_per_line: Option<u32>,
    /// Number of mmap buffers to request.
    pub buffers: u32,
    /// How long to wait for one frame before reporting the device stalled.
    pub timeout: Duration,
    /// Hand out the newest frame the driver has filled, skipping older
    /// ones still queued (counted as dropped): the lowest latency when
    /// processing is slower than the camera. `false` hands out every
    /// buffer in order (until the driver runs out of them and drops).
    pub latest: bool,
}

impl Default for V4l2Options {
    fn default() -> Self {
        V4l2Options {
            format: None,
            width: None,
            height: None,
            fps: None,
            bytes_per_line: None,
            buffers: 4,
            timeout: Duration::from_secs(5),
            latest: true,
        }
    }
}

/// The device path of a spec's first field: `N` means `/dev/videoN`.
pub fn device_path(device: &str) -> String {
    if !device.is_empty() && device.bytes().all(|b| b.is_ascii_digit()) {
        format!("/dev/video{device}")
    } else {
        device.to_string()
    }
}

/// Split a V4L2 source spec into the device path and the options: the
/// `,key=value` settings of the spec override `base`.
///
/// # Errors
/// A message naming the bad setting (unknown key, bad number, unknown
/// format, empty device, a NUL byte in the path).
pub fn parse_spec(spec: &str, base: &V4l2Options) -> Result<(String, V4l2Options), String> {
    let mut parts = spec.split(',');
    let device = device_path(parts.next().unwrap_or("").trim());
    if device.is_empty() {
        return Err("no device given".to_string());
    }
    if device.contains('\0') {
        return Err("device path contains a NUL byte".to_string());
    }
    let mut opts = base.clone();
    for part in parts {
        let part = part.trim();
        if part.is_empty() {
            continue;
        }
        let Some((key, value)) = part.split_once('=') else {
            return Err(format!("setting {part:?} is not key=value"));
        };
        let (key, value) = (key.trim(), value.trim());
        let number = |what: &str| -> Result<u32, String> {
            match value.parse::<u32>() {
                Ok(n) if n > 0 => Ok(n),
                _ => Err(format!("{what}={value:?}: expected a positive integer")),
            }
        };
        match key {
            "format" | "fourcc" => {
                opts.format = if value.eq_ignore_ascii_case("auto") {
                    None
                } else {
                    Some(value.parse::<PixelFormat>().map_err(|e| e.to_string())?)
                };
            }
            "width" => opts.width = Some(number("width")?),
            "height" => opts.height = Some(number("height")?),
            "size" => {
                let (w, h) = value
                    .split_once(['x', 'X'])
                    .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
                    .filter(|&(w, h)| w > 0 && h > 0)
                    .ok_or_else(|| format!("size={value:?}: expected WIDTHxHEIGHT"))?;
                opts.width = Some(w);
                opts.height = Some(h);
            }
            "fps" => opts.fps = Some(number("fps")?),
            "bytesperline" | "stride" => opts.bytes_per_line = Some(number("bytesperline")?),
            "buffers" => {
                let n = number("buffers")?;
                if n > 32 {
                    return Err(format!("buffers={n}: at most 32"));
                }
                opts.buffers = n;
            }
            "latest" => {
                opts.latest = match value {
                    "1" | "true" | "yes" | "on" => true,
                    "0" | "false" | "no" | "off" => false,
                    _ => return Err(format!("latest={value:?}: expected 0 or 1")),
                }
            }
            "timeout" => {
                let secs = value
                    .parse::<f64>()
                    .ok()
                    .filter(|s| s.is_finite() && *s > 0.0 && *s <= 3600.0)
                    .ok_or_else(|| format!("timeout={value:?}: expected seconds in (0, 3600]"))?;
                opts.timeout = Duration::from_secs_f64(secs);
            }
            _ => {
                return Err(format!(
                    "unknown setting {key:?} (known: format, width, height, size, fps, bytesperline, buffers, latest, timeout)"
                ))
            }
        }
    }
    Ok((device, opts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_paths_and_indices() {
        let d = V4l2Options::default();
        assert_eq!(
            parse_spec("/dev/video0", &d),
            Ok(("/dev/video0".into(), d.clone()))
        );
        assert_eq!(parse_spec("3", &d).unwrap().0, "/dev/video3");
        assert_eq!(
            parse_spec("/dev/v4l/by-id/usb-cam", &d).unwrap().0,
            "/dev/v4l/by-id/usb-cam"
        );
    }

    #[test]
    fn settings_override_the_base() {
        let base = V4l2Options {
            fps: Some(15),
            ..V4l2Options::default()
        };
        let (dev, o) = parse_spec(
            "/dev/video1,format=yuyv,size=640x480,bytesperline=1408,buffers=6,timeout=0.5",
            &base,
        )
        .unwrap();
        assert_eq!(dev, "/dev/video1");
        assert_eq!(o.format, Some(PixelFormat::Yuyv));
        assert_eq!((o.width, o.height, o.fps), (Some(640), Some(480), Some(15)));
        assert_eq!(o.bytes_per_line, Some(1408));
        assert_eq!(o.buffers, 6);
        assert_eq!(o.timeout, Duration::from_millis(500));
        assert!(o.latest);
        let (_, o) = parse_spec("0,width=320,height=240,fps=60,format=auto,latest=0", &o).unwrap();
        assert!(!o.latest);
        assert_eq!(
            (o.width, o.height, o.fps, o.format),
            (Some(320), Some(240), Some(60), None)
        );
    }

    #[test]
    fn bad_settings_are_named() {
        let d = V4l2Options::default();
        for (spec, word) in [
            ("", "no device"),
            (",fps=3", "no device"),
            ("0,fps", "key=value"),
            ("0,fps=0", "fps"),
            ("0,width=-3", "width"),
            ("0,size=640", "size"),
            ("0,format=MJPG", "MJPG"),
            ("0,buffers=99", "buffers"),
            ("0,timeout=nan", "timeout"),
            ("0,zoom=2", "zoom"),
            ("0,latest=maybe", "latest"),
            ("/dev/vi\0deo0", "NUL"),
        ] {
            let e = parse_spec(spec, &d).unwrap_err();
            assert!(e.contains(word), "{spec:?}: {e}");
        }
    }
}
