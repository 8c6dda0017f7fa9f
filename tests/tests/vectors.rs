//! Frozen test vectors: regenerated with `REGENERATE=1`, otherwise checked
//! against what the generator makes today and against the pinned digests of
//! the firmware's self-test (which the emulated Cortex-M recomputes).

use quadmark_firmware::selftest;
use quadmark_host::synth::{render, SceneConfig};

const VECTOR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../firmware/vectors/marker96.raw"
);

fn generate() -> Vec<u8> {
    let s = render(&SceneConfig {
        width: selftest::VECTOR_WIDTH as usize,
        height: selftest::VECTOR_HEIGHT as usize,
        markers: 1,
        d_min: 28.0,
        d_max: 40.0,
        sigma: 0.05,
        seed: 96,
        ..SceneConfig::default()
    });
    assert_eq!(s.truth.len(), 1);
    s.image.data
}

#[test]
fn the_selftest_vector_is_what_the_generator_makes() {
    let want = generate();
    if std::env::var_os("REGENERATE").is_some() {
        std::fs::write(VECTOR, &want).unwrap();
    }
    assert_eq!(selftest::VECTOR, &want[..], "regenerate with REGENERATE=1");
}

#[test]
fn the_pipeline_digest_is_pinned() {
    let (digest, markers) = selftest::pipeline_digest().unwrap();
    assert_eq!(markers, 1);
    assert_eq!(digest, selftest::PIPELINE_DIGEST, "got {digest:#010x}");
}
