//! Frozen test vectors: regenerated with `REGENERATE=1`, otherwise checked
//! against what the generator makes today and against the pinned digests of
//! the firmware's self-test (which the emulated Cortex-M recomputes).

use quadmark_firmware::pipeline::PipelineConfig;
use quadmark_firmware::selftest;
use quadmark_host::reference::model::Params;
use quadmark_host::synth::{render, Scene, SceneConfig};

const VECTOR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker96.raw"
);
const VECTOR_BLUR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker96_blur.raw"
);

/// The generator's scene of a vector: one marker of 28–40 px, sigma 0.05.
fn scene(blur: f64, seed: u64) -> Scene {
    one_marker(selftest::VECTOR_WIDTH, (28.0, 40.0), (blur, 0.0), seed)
}

/// One marker of diameter `d.0..d.1` in a `side x side` frame, sigma 0.05,
/// the light falling off by `light` from corner to corner.
fn one_marker(side: u16, d: (f64, f64), (blur, light): (f64, f64), seed: u64) -> Scene {
    let s = render(&SceneConfig {
        width: usize::from(side),
        height: usize::from(side),
        markers: 1,
        d_min: d.0,
        d_max: d.1,
        sigma: 0.05,
        blur,
        light_gradient: light,
        seed,
        ..SceneConfig::default()
    });
    assert_eq!(s.truth.len(), 1);
    s
}

fn generate(blur: f64, seed: u64) -> Vec<u8> {
    scene(blur, seed).image.data
}

const VECTOR_LARGE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker192_blur.raw"
);

/// The generator's scene of the large vector: one marker of 88–92 px,
/// sigma 0.05, a Gaussian lens blur of 1.5 px, the light falling off by 0.3
/// across the frame (the blur stage's gain trials run).
fn large_scene() -> Scene {
    one_marker(selftest::LARGE_SIDE, (88.0, 92.0), (1.5, 0.3), 98)
}

#[test]
fn the_selftest_vectors_are_what_the_generator_makes() {
    for (path, blur, seed, have) in [
        (VECTOR, 0.0, 96, selftest::VECTOR),
        (VECTOR_BLUR, 1.5, 97, selftest::VECTOR_BLUR),
    ] {
        let want = generate(blur, seed);
        if std::env::var_os("REGENERATE").is_some() {
            std::fs::write(path, &want).unwrap();
        }
        assert_eq!(have, &want[..], "{path}: regenerate with REGENERATE=1");
    }
    let want = large_scene().image.data;
    if std::env::var_os("REGENERATE").is_some() {
        std::fs::write(VECTOR_LARGE, &want).unwrap();
    }
    assert_eq!(
        selftest::VECTOR_LARGE,
        &want[..],
        "{VECTOR_LARGE}: regenerate with REGENERATE=1"
    );
}

/// The worst-case frame of the 16–96 px configuration (the large vector in
/// a 640x480 frame): its one marker, refitted with the blur, within 0.05 px
/// and 0.5 % of the truth; nothing else; the digest pinned.
#[test]
fn the_large_blurred_marker_is_measured() {
    let t = large_scene().truth[0];
    let cfg = selftest::vga_config(true);
    let mut p = Box::new(selftest::VgaPipeline::new(cfg).unwrap());
    let mut row = [0u8; 640];
    let mut found = Vec::new();
    for y in 0..selftest::VGA_HEIGHT {
        selftest::large_row(y, &mut row);
        p.push_row(&row, |m| found.push(*m)).unwrap();
    }
    assert_eq!(found.len(), 1, "{:?}", p.stats());
    let m = &found[0];
    assert!(m.blur.accepted && m.blur.gains, "{:?}", m.blur);
    let q = &m.fit.params.pose;
    let (x0, y0) = selftest::LARGE_AT;
    let (tx, ty) = (t.pose.x + f64::from(x0), t.pose.y + f64::from(y0));
    let err = (q.x.to_num::<f64>() - tx).hypot(q.y.to_num::<f64>() - ty);
    let d = (q.sx + q.sy).to_num::<f64>();
    let d_true = t.pose.sx + t.pose.sy;
    eprintln!("large blurred marker: {err:.4} px, d {d:.3} ({d_true:.3})");
    assert!(err < 0.05, "{err}");
    assert!((d / d_true - 1.0).abs() < 0.005, "{d} {d_true}");
    let digest = selftest::large_digest(&mut p, &cfg).unwrap();
    assert_eq!((digest.1, digest.2), (1, 1));
    assert_eq!(digest.0, selftest::LARGE_DIGEST, "got {:#010x}", digest.0);
}

#[test]
fn the_blurred_pipeline_digest_is_pinned() {
    let (digest, markers, blurred) = selftest::pipeline_blur_digest().unwrap();
    assert_eq!((markers, blurred), (1, 1));
    assert_eq!(digest, selftest::PIPELINE_BLUR_DIGEST, "got {digest:#010x}");
}

#[test]
fn the_pipeline_digest_is_pinned() {
    let (digest, markers) = selftest::pipeline_digest().unwrap();
    assert_eq!(markers, 1);
    assert_eq!(digest, selftest::PIPELINE_DIGEST, "got {digest:#010x}");
}

/// The two vectors' true markers.
fn vector_truths() -> [Params; 2] {
    [scene(0.0, 96).truth[0], scene(1.5, 97).truth[0]]
}

/// A reported centre and whether the blur stage refitted it.
type Found = (f64, f64, bool);

/// The VGA self-test frame through a pipeline of either detector, its
/// reported centres and blur refits, and `vga_digest`'s digest, marker
/// count and refits.
fn vga_run<const H: usize, const L: usize>(cfg: PipelineConfig) -> (Vec<Found>, (u32, u32, u32)) {
    let mut p =
        Box::new(quadmark_firmware::pipeline::Pipeline::<640, H, L, 64, 51>::new(cfg).unwrap());
    let mut row = [0u8; 640];
    let mut found = Vec::new();
    for y in 0..selftest::VGA_HEIGHT {
        selftest::vga_row(y, &mut row);
        p.push_row(&row, |m| {
            let q = &m.fit.params.pose;
            found.push((q.x.to_num::<f64>(), q.y.to_num::<f64>(), m.blur.accepted));
        })
        .unwrap();
    }
    let digest = selftest::vga_digest(&mut p, &cfg).unwrap();
    (found, digest)
}

/// The VGA frame (640x480, diameters 16–96 px, the configuration the RAM
/// figures are for, which the emulated Cortex-M4 runs too), with either
/// detector: each of its six whole tiles gives its marker within 0.05 px
/// of the truth, the three whose marker the frame's border cuts 8 px from
/// its centre (about 73 % of its mask inside, above the 60 % the pipeline
/// asks for) within 0.1 px, the blurred ones refitted with the blur,
/// nothing else is reported, and the digests are pinned.
#[test]
fn the_vga_frame_gives_its_tiles_markers() {
    let [sharp, blurred] = vector_truths();
    // A tile is cut where it reaches past the frame.
    let (w, h) = (
        i32::from(selftest::VGA_WIDTH),
        i32::from(selftest::VGA_HEIGHT),
    );
    let tiles = selftest::VGA_TILES
        .map(|(blur, x0, y0)| (blur, x0, y0, x0 < 0 || x0 + 96 > w || y0 + 96 > h));
    assert_eq!(tiles.iter().filter(|t| t.3).count(), 3);
    type Run = fn() -> (Vec<Found>, (u32, u32, u32));
    let builds: [(&str, Run, u32); 3] = [
        (
            "d 16-96, 11 lines",
            || vga_run::<162, 11>(selftest::vga_config(true)),
            selftest::VGA_DIGEST,
        ),
        (
            "d 16-96, 7 lines",
            || vga_run::<162, 7>(selftest::vga_config(false)),
            selftest::VGA7_DIGEST,
        ),
        (
            "d 16-64, 11 lines",
            || vga_run::<112, 11>(selftest::vga_config_64()),
            selftest::VGA64_DIGEST,
        ),
    ];
    for (build, run, pinned) in builds {
        let (found, digest) = run();
        assert_eq!(found.len(), tiles.len(), "{build}: {found:?}");
        for (blur, x0, y0, cut) in tiles {
            let t = if blur { &blurred } else { &sharp }.pose;
            let (tx, ty) = (t.x + f64::from(x0), t.y + f64::from(y0));
            let hit = found
                .iter()
                .find(|f| (f.0 - tx).hypot(f.1 - ty) < 1.0)
                .unwrap_or_else(|| panic!("{build}: no marker at ({tx}, {ty})"));
            let err = (hit.0 - tx).hypot(hit.1 - ty);
            let tol = if cut { 0.1 } else { 0.05 };
            assert!(err < tol, "{build}: ({tx}, {ty}) off by {err}");
            assert_eq!(hit.2, blur, "{build}: blur refit at ({tx}, {ty})");
        }
        assert_eq!((digest.1, digest.2), (9, 4), "{build}");
        assert_eq!(digest.0, pinned, "{build}: got {:#010x}", digest.0);
    }
}
