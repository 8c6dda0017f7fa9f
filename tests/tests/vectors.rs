//! Frozen test vectors: regenerated with `REGENERATE=1`, otherwise checked
//! against what the generator makes today and against the pinned digests of
//! the firmware's self-test (which the emulated Cortex-M recomputes).

use quadmark_firmware::selftest;
use quadmark_host::synth::{render, SceneConfig};

const VECTOR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker96.raw"
);
const VECTOR_BLUR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker96_blur.raw"
);

fn generate(blur: f64, seed: u64) -> Vec<u8> {
    let s = render(&SceneConfig {
        width: selftest::VECTOR_WIDTH as usize,
        height: selftest::VECTOR_HEIGHT as usize,
        markers: 1,
        d_min: 28.0,
        d_max: 40.0,
        sigma: 0.05,
        blur,
        seed,
        ..SceneConfig::default()
    });
    assert_eq!(s.truth.len(), 1);
    s.image.data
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
