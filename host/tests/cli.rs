//! The `quadmark` binary, run as a user runs it: JSON lines on stdout, errors
//! naming each bad file on stderr, the exit status, the demo's files.

mod common;
use common::{quadmark, text, TempDir};
use quadmark_host::output::{FrameRecord, TruthRecord};
use quadmark_host::reference::model::rotation_error_deg;
use quadmark_host::{pgm, synth};
use std::path::Path;

/// Position tolerance against the truth, pixels. At sigma 0.05 and diameters
/// of 24 px and more the one-sigma error is below 0.01 px (the estimator's
/// own Fisher-information `std`), so 0.3 px only fails on a wrong fit.
const POSITION_TOL_PX: f64 = 0.3;

/// A small synthetic frame with a few markers, written as PGM.
fn write_scene(path: &Path, seed: u64) -> synth::Scene {
    let cfg = synth::SceneConfig {
        width: 220,
        height: 160,
        markers: 3,
        d_min: 24.0,
        d_max: 36.0,
        seed,
        ..synth::SceneConfig::default()
    };
    let scene = synth::render(&cfg);
    pgm::write(path, &scene.image).unwrap();
    scene
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn detect_finds_the_markers_of_a_synthetic_frame() {
    let dir = TempDir::new("cli", "detect");
    let file = dir.path("scene.pgm");
    let scene = write_scene(&file, 7);
    assert!(
        scene.truth.len() >= 2,
        "scene too small: {} markers",
        scene.truth.len()
    );
    let out = quadmark(&[
        "detect",
        "--json",
        "--d-min",
        "20",
        "--d-max",
        "40",
        s(&file),
    ]);
    assert!(
        out.status.success(),
        "status {:?}, stderr: {}",
        out.status,
        text(&out.stderr)
    );
    let stdout = text(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let rec: FrameRecord = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(rec.image, s(&file));
    assert_eq!((rec.width, rec.height), (220, 160));
    assert_eq!(rec.markers.len(), scene.truth.len(), "{stdout}");
    for t in &scene.truth {
        let p = &t.pose;
        let m = rec
            .markers
            .iter()
            .min_by(|a, b| {
                (a.x - p.x)
                    .hypot(a.y - p.y)
                    .total_cmp(&(b.x - p.x).hypot(b.y - p.y))
            })
            .unwrap();
        let err = (m.x - p.x).hypot(m.y - p.y);
        assert!(
            err < POSITION_TOL_PX,
            "marker at ({:.3}, {:.3}) found {err:.3} px off",
            p.x,
            p.y
        );
        assert!(
            rotation_error_deg(m.theta_deg, p.theta_deg()) < 1.0,
            "{m:?} vs {p:?}"
        );
        assert!((0.0..180.0).contains(&m.theta_deg));
        assert!(m.std.is_some(), "no std in {m:?}");
    }

    // The text form: a header naming the file, then one line per marker.
    let out = quadmark(&["detect", "--d-min", "20", "--d-max", "40", s(&file)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(
        stdout.starts_with(&format!(
            "{}: 220x160, {} markers",
            s(&file),
            scene.truth.len()
        )),
        "{stdout}"
    );
    assert_eq!(stdout.lines().count(), 2 + scene.truth.len(), "{stdout}");
}

#[test]
fn bad_files_are_named_and_skipped() {
    let dir = TempDir::new("cli", "bad");
    let good = dir.path("good.pgm");
    write_scene(&good, 11);
    let missing = dir.path("missing.pgm");
    let truncated = dir.path("truncated.pgm");
    std::fs::write(&truncated, b"P5\n100 80\n255\n\x01\x02\x03").unwrap();
    let not_pgm = dir.path("not-a-pgm.png");
    std::fs::write(&not_pgm, b"\x89PNG\r\n\x1a\n not really").unwrap();
    let overlays = dir.path("overlays");

    let out = quadmark(&[
        "detect",
        "--json",
        "--d-min",
        "20",
        "--d-max",
        "40",
        "--overlay",
        s(&overlays),
        s(&missing),
        s(&truncated),
        s(&good),
        s(&not_pgm),
    ]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "only the good file has a line: {stdout}");
    let rec: FrameRecord = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(rec.image, s(&good));
    assert!(!rec.markers.is_empty());
    for bad in [&missing, &truncated, &not_pgm] {
        assert!(
            stderr.contains(s(bad)),
            "stderr does not name {}: {stderr}",
            bad.display()
        );
    }
    // The truncated file's message says how short it is.
    assert!(
        stderr.contains("8000") && stderr.contains("100x80"),
        "{stderr}"
    );
    assert!(stderr.contains("3 of 4 inputs"), "{stderr}");
    // Only the good file gets an overlay.
    let pngs: Vec<_> = std::fs::read_dir(&overlays)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(pngs, vec![std::ffi::OsString::from("good.overlay.png")]);
}

#[test]
fn bad_command_lines_are_refused() {
    for args in [
        &["detect"][..],
        &["detect", "--engine", "nope", "x.pgm"][..],
        &["detect", "--d-min", "50", "--d-max", "20", "x.pgm"][..],
        &["detect", "--d-min", "-3", "x.pgm"][..],
        &["detect", "--d-min", "NaN", "x.pgm"][..],
    ] {
        let out = quadmark(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(out.stdout.is_empty(), "{args:?}");
        assert!(!out.stderr.is_empty(), "{args:?}");
    }
}

#[test]
fn demo_writes_its_files_and_finds_the_markers() {
    let dir = TempDir::new("cli", "demo");
    let out_dir = dir.path("out");
    let out = quadmark(&["demo", "--seed", "2", "--out", s(&out_dir)]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "stderr: {stderr}");
    let rec: FrameRecord = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!((rec.width, rec.height), (640, 480));

    let frame = pgm::read(&out_dir.join("demo.pgm")).unwrap();
    assert_eq!((frame.width, frame.height), (640, 480));
    let truth: TruthRecord = serde_json::from_str(
        std::fs::read_to_string(out_dir.join("demo.truth.json"))
            .unwrap()
            .trim(),
    )
    .unwrap();
    assert_eq!(truth.markers.len(), 8);
    let saved: FrameRecord = serde_json::from_str(
        std::fs::read_to_string(out_dir.join("demo.json"))
            .unwrap()
            .trim(),
    )
    .unwrap();
    assert_eq!(saved, rec);
    let png = std::fs::read(out_dir.join("demo.overlay.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"));

    assert!(stderr.contains("found"), "{stderr}");
    assert!(stderr.contains("position"), "{stderr}");
    // The clean demo scene: every marker found, none invented.
    assert!(
        stderr.contains("8 matched, 0 missed, 0 false positives"),
        "{stderr}"
    );
}

/// `--threshold` sets the detector's threshold for both engines: on small
/// markers under a 2 px blur the default 0.4 finds markers whose detector
/// response lies below 0.6 (with no false positive), and a threshold
/// outside 0.001..=1000 is refused with a message naming it.
#[test]
fn a_lower_threshold_finds_weak_markers() {
    let dir = TempDir::new("cli", "threshold");
    let file = dir.path("blurred.pgm");
    let scene = synth::render(&synth::SceneConfig {
        markers: 12,
        clutter: 20,
        lookalikes: 8,
        d_min: 16.0,
        d_max: 24.0,
        blur: 2.0,
        sigma: 0.05,
        seed: 0,
        ..synth::SceneConfig::default()
    });
    pgm::write(&file, &scene.image).unwrap();
    let found = |extra: &[&str]| -> usize {
        let mut args = vec!["detect", "--json", "--d-min", "16", "--d-max", "56"];
        args.extend_from_slice(extra);
        args.push(s(&file));
        let out = quadmark(&args);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let rec: FrameRecord = serde_json::from_str(text(&out.stdout).trim()).unwrap();
        for m in &rec.markers {
            assert!(
                scene
                    .truth
                    .iter()
                    .any(|t| (t.pose.x - m.x).hypot(t.pose.y - m.y) < 2.0),
                "false positive at ({}, {})",
                m.x,
                m.y
            );
        }
        rec.markers.len()
    };
    let default = found(&[]);
    let high = found(&["--threshold", "0.6"]);
    let fixed = found(&["--fixed-threshold"]);
    eprintln!(
        "{} markers: {default} found at the default 0.4, {high} at 0.6, {fixed} at a fixed 0.4",
        scene.truth.len()
    );
    assert!(default > high, "{default} vs {high}");
    assert_eq!(
        fixed, default,
        "low noise: the threshold stays at its floor"
    );
    for bad in ["0", "-1", "nan", "2000"] {
        let arg = format!("--threshold={bad}");
        let out = quadmark(&["detect", &arg, s(&file)]);
        assert!(!out.status.success(), "--threshold {bad} accepted");
        assert!(
            text(&out.stderr).contains("--threshold"),
            "{}",
            text(&out.stderr)
        );
    }
}

/// The detector's outer circle (the default) finds markers smeared by
/// motion blur that one circle misses (`--detector-outer-radius 0`), in both
/// engines; values outside 3..=11 (or 0) are refused with an error naming
/// the option, as are `--detector-radius` values outside 3..=11.
#[test]
fn the_outer_detector_circle_survives_motion_blur() {
    let dir = TempDir::new("cli", "radius");
    let file = dir.path("motion.pgm");
    let scene = synth::render(&synth::SceneConfig {
        markers: 8,
        motion_blur: 8.0,
        motion_angle: 30f64.to_radians(),
        seed: 2,
        ..synth::SceneConfig::default()
    });
    pgm::write(&file, &scene.image).unwrap();
    let found = |engine: &str, extra: &[&str]| -> usize {
        let mut args = vec![
            "detect", "--json", "--engine", engine, "--d-min", "20", "--d-max", "56",
        ];
        args.extend_from_slice(extra);
        args.push(s(&file));
        let out = quadmark(&args);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let rec: FrameRecord = serde_json::from_str(text(&out.stdout).trim()).unwrap();
        let hits = rec
            .markers
            .iter()
            .filter(|m| {
                scene
                    .truth
                    .iter()
                    .any(|t| (t.pose.x - m.x).hypot(t.pose.y - m.y) < 2.0)
            })
            .count();
        assert_eq!(hits, rec.markers.len(), "{engine}: a false positive");
        hits
    };
    for engine in ["fixed", "float"] {
        let default = found(engine, &[]);
        let one = found(engine, &["--detector-outer-radius", "0"]);
        eprintln!(
            "{engine}: {} markers under 8 px of motion blur: {default} found with circles of \
             4 and 6 px, {one} with the 4 px one alone",
            scene.truth.len()
        );
        assert!(default > one, "{engine}: {default} vs {one}");
        assert!(default + 1 >= scene.truth.len(), "{engine}: {default}");
    }
    for bad in ["1", "2", "12", "-1"] {
        let arg = format!("--detector-outer-radius={bad}");
        let out = quadmark(&["detect", &arg, s(&file)]);
        assert!(
            !out.status.success(),
            "--detector-outer-radius {bad} accepted"
        );
        assert!(
            text(&out.stderr).contains("--detector-outer-radius"),
            "{}",
            text(&out.stderr)
        );
    }
    for bad in ["0", "2", "12", "-1"] {
        let arg = format!("--detector-radius={bad}");
        let out = quadmark(&["detect", &arg, s(&file)]);
        assert!(!out.status.success(), "--detector-radius {bad} accepted");
        assert!(
            text(&out.stderr).contains("--detector-radius"),
            "{}",
            text(&out.stderr)
        );
    }
}
