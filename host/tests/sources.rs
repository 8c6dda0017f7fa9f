//! `quadmark stream`, `check` and `marker` run as a user runs them: every
//! frame source, the statistics files, and each kind of bad input (a clear
//! error naming the cause, the results before it kept, no panic).

mod common;
use common::{quadmark, text, TempDir};
use quadmark_host::gray::Gray8;
use quadmark_host::output::FrameRecord;
use quadmark_host::pgm;
use quadmark_host::reference::estimator::{estimate_frame, EstimatorConfig};
use quadmark_host::reference::model::rotation_error_deg;
use quadmark_host::source::synthetic::{SyntheticConfig, SyntheticSource};
use quadmark_host::source::y4m::{self, Chroma};
use std::path::Path;
use std::process::Output;

/// A small synthetic sequence: quick for both engines.
const SMALL: &str = "synthetic:4,w=160,h=120,markers=1,seed=3";

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn records(out: &Output) -> Vec<FrameRecord> {
    text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// Frames of the small synthetic sequence and their truth.
fn small_frames(n: u64) -> (SyntheticSource, Vec<Gray8>) {
    let src = SyntheticSource::new(SyntheticConfig::parse(SMALL).unwrap());
    let frames = (0..n).map(|t| src.frame_at(t).0).collect();
    (src, frames)
}

/// Run `args`, expect failure with status `code`, and stderr naming each of `want`.
fn fails(args: &[&str], code: i32, want: &[&str]) -> Output {
    let out = quadmark(args);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{args:?}: {err}");
    for w in want {
        assert!(err.contains(w), "{args:?}: stderr lacks {w:?}: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    out
}

#[test]
fn stream_synthetic_lines_and_stats_files() {
    let dir = TempDir::new("sources", "stream");
    let stats = dir.path("run.json");
    let out = quadmark(&["stream", "--stats", s(&stats), SMALL]);
    let err = text(&out.stderr);
    assert!(out.status.success(), "{err}");
    let recs = records(&out);
    assert_eq!(recs.len(), 4);
    let (src, _) = small_frames(0);
    for (k, r) in recs.iter().enumerate() {
        assert_eq!(r.image, format!("synthetic#{k}"));
        assert_eq!((r.width, r.height), (160, 120));
        let t = &src.truth_at(k as u64)[0].pose;
        assert_eq!(r.markers.len(), 1, "{r:?}");
        let m = &r.markers[0];
        assert!((m.x - t.x).hypot(m.y - t.y) < 0.1, "{m:?} vs {t:?}");
        assert!(rotation_error_deg(m.theta_deg, t.theta_deg()) < 1.0);
    }
    assert!(
        err.contains("fps") && err.contains("p99") && err.contains("dropped 0"),
        "{err}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(v["frames"], 4);
    let per = v["per_frame"].as_array().unwrap();
    assert_eq!(per.len(), 4);
    for f in per {
        let lat = f["latency_ms"].as_f64().unwrap();
        let parts = f["estimate_ms"].as_f64().unwrap() + f["output_ms"].as_f64().unwrap();
        assert!(lat >= parts && parts > 0.0, "{f}");
    }
    let svg = std::fs::read_to_string(dir.path("run.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{svg:.100}");

    // CSV with the fixed engine: its counters are filled in; --frames limits.
    let csv = dir.path("run.csv");
    let out = quadmark(&[
        "stream",
        "--engine",
        "fixed",
        "--frames",
        "2",
        "--stats",
        s(&csv),
        SMALL,
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(records(&out).len(), 2);
    let csv = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert!(rows[0].starts_with("sequence,markers,read_ms,estimate_ms,output_ms,latency_ms"));
    assert_eq!(rows[1].split(',').count(), 11);
    assert!(
        !rows[1].ends_with(",,"),
        "fixed counters missing: {}",
        rows[1]
    );
}

#[test]
fn stream_writes_one_overlay_per_frame() {
    let dir = TempDir::new("sources", "stream-overlay");
    let ov = dir.path("ov");
    let out = quadmark(&["stream", "--overlay", s(&ov), SMALL]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(records(&out).len(), 4);
    let mut names: Vec<String> = std::fs::read_dir(&ov)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 4, "{names:?}");
    assert!(names
        .iter()
        .all(|n| n.starts_with("frame-") && n.ends_with(".overlay.png")));
    // An overlay folder that cannot be created is a clear error before any frame.
    let blocker = dir.path("file");
    std::fs::write(&blocker, b"x").unwrap();
    let bad = blocker.join("sub");
    fails(
        &["stream", "--overlay", s(&bad), SMALL],
        1,
        &["overlay folder"],
    );
}

#[test]
fn stream_reads_y4m_and_folders() {
    let dir = TempDir::new("sources", "y4m");
    let (src, frames) = small_frames(3);
    let video = dir.path("v.y4m");
    std::fs::write(&video, y4m::encode(&frames, (30, 1), Chroma::C422).unwrap()).unwrap();
    let out = quadmark(&["stream", "--d-min", "19", "--d-max", "48", s(&video)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let recs = records(&out);
    assert_eq!(recs.len(), 3);
    for (k, r) in recs.iter().enumerate() {
        assert_eq!(r.image, format!("{}#{k}", s(&video)));
        let t = &src.truth_at(k as u64)[0].pose;
        assert!((r.markers[0].x - t.x).hypot(r.markers[0].y - t.y) < 0.1);
    }
    // A folder: its PGMs in name order.
    let folder = dir.path("frames");
    std::fs::create_dir_all(&folder).unwrap();
    for (k, f) in frames.iter().enumerate().rev() {
        pgm::write(&folder.join(format!("f{k:03}.pgm")), f).unwrap();
    }
    let out = quadmark(&["stream", "--d-min", "19", "--d-max", "48", s(&folder)]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let names: Vec<String> = records(&out).into_iter().map(|r| r.image).collect();
    let want: Vec<String> = (0..3)
        .map(|k| s(&folder.join(format!("f{k:03}.pgm"))).to_string())
        .collect();
    assert_eq!(names, want);
}

#[test]
fn missing_paths_and_empty_folders_are_named() {
    let dir = TempDir::new("sources", "missing");
    let file = dir.path("no-such.pgm");
    let folder = dir.path("no-such-folder");
    let video = dir.path("no-such.y4m");
    for p in [&file, &folder, &video] {
        fails(&["stream", s(p)], 1, &[s(p), "not found"]);
    }
    fails(
        &["stream", "/dev/video-quadmark-none"],
        1,
        &["/dev/video-quadmark-none", "not found"],
    );
    fails(&["check", s(&file)], 1, &[s(&file), "not found"]);
    let empty = dir.path("empty");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("readme.txt"), "no frames here").unwrap();
    fails(
        &["stream", s(&empty)],
        1,
        &[s(&empty), "no frames", "*.pgm"],
    );
    fails(
        &["stream", "synthetic:3,q=1"],
        1,
        &["synthetic:3,q=1", "unknown key"],
    );
}

#[test]
fn a_frame_of_another_size_stops_the_stream_after_the_frames_before() {
    let dir = TempDir::new("sources", "sizes");
    let (_, frames) = small_frames(2);
    pgm::write(&dir.path("a.pgm"), &frames[0]).unwrap();
    pgm::write(&dir.path("b.pgm"), &frames[1]).unwrap();
    let odd = dir.path("c.pgm");
    pgm::write(&odd, &Gray8::filled(100, 80, 128)).unwrap();
    pgm::write(&dir.path("d.pgm"), &frames[1]).unwrap();
    let out = fails(
        &["stream", "--d-min", "19", "--d-max", "48", s(&dir.0)],
        1,
        &[s(&odd), "100x80", "160x120", "2 frames before"],
    );
    let recs = records(&out);
    assert_eq!(recs.len(), 2, "the frames before are flushed");
    assert!(recs.iter().all(|r| r.markers.len() == 1));
}

#[test]
fn truncated_malformed_and_unsupported_y4m() {
    let dir = TempDir::new("sources", "bady4m");
    let (_, frames) = small_frames(3);
    let full = y4m::encode(&frames, (25, 1), Chroma::C420).unwrap();
    let frame_len = 6 + 160 * 120 * 3 / 2;
    let header_len = full.len() - 3 * frame_len;

    let cut_header = dir.path("cut-header.y4m");
    std::fs::write(&cut_header, &full[..12]).unwrap();
    let out = fails(
        &["stream", s(&cut_header)],
        1,
        &[s(&cut_header), "truncated", "stream header"],
    );
    assert!(out.stdout.is_empty());

    // Cut in the middle of the third frame's luma: two frames come out first.
    let cut_frame = dir.path("cut-frame.y4m");
    std::fs::write(&cut_frame, &full[..header_len + 2 * frame_len + 5000]).unwrap();
    let out = fails(
        &["stream", "--d-min", "19", "--d-max", "48", s(&cut_frame)],
        1,
        &[
            s(&cut_frame),
            "truncated",
            "frame 2 ends after 4994 of its 28800 bytes",
        ],
    );
    assert_eq!(records(&out).len(), 2);

    let malformed = dir.path("malformed.y4m");
    std::fs::write(&malformed, b"YUV4MPEG2 W160 Hx C420jpeg\nFRAME\n").unwrap();
    fails(
        &["stream", s(&malformed)],
        1,
        &[s(&malformed), "malformed", "Hx"],
    );

    let unsupported = dir.path("p10.y4m");
    std::fs::write(&unsupported, b"YUV4MPEG2 W160 H120 F25:1 C420p10\n").unwrap();
    fails(
        &["stream", s(&unsupported)],
        1,
        &[s(&unsupported), "unsupported", "C420p10"],
    );
}

#[test]
fn check_passes_on_synthetic_frames_and_fails_beyond_tolerances() {
    let out = quadmark(&["check", "--jobs", "2", SMALL]);
    let err = text(&out.stderr);
    assert!(out.status.success(), "{err}");
    let lines: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    for l in &lines {
        assert_eq!(l["pairs"].as_array().unwrap().len(), 1, "{l}");
        let dx = l["pairs"][0]["dx"].as_f64().unwrap();
        assert!(dx.abs() < 0.02, "{l}");
        assert_eq!(l["truth"]["fixed_missed"], 0, "{l}");
    }
    assert!(err.contains("|dpos| px") && err.contains("PASS"), "{err}");
    // The engines differ by a little, never by nothing: zero tolerances fail.
    fails(
        &[
            "check",
            "--frames",
            "2",
            "--tol-pos",
            "0",
            "--tol-theta",
            "0",
            "--tol-d",
            "0",
            SMALL,
        ],
        3,
        &["FAIL", "p99 |dpos|", "p99 |dd|"],
    );
    fails(&["check", "--tol-pos=-1", SMALL], 2, &["--tol-pos"]);
}

#[test]
fn marker_files_have_the_physical_size_and_the_model_pose() {
    let dir = TempDir::new("sources", "marker");
    let out = quadmark(&[
        "marker",
        "--diameter-mm",
        "10",
        "--dpi",
        "101.6",
        "--rotation-deg",
        "-30",
        "--out",
        s(&dir.0),
        "--name",
        "m",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let svg = std::fs::read_to_string(dir.path("m.svg")).unwrap();
    assert!(svg.contains(r#"width="13mm" height="13mm""#), "{svg}");
    assert!(svg.contains("rotate(-30)"), "{svg}");
    assert!(svg.trim_end().ends_with("</svg>"));
    // The PNG: 13 mm at 101.6 dpi is 52 px; the estimator finds the marker
    // centred, 40 px across (10 mm), turned by -30 = 150 degrees.
    let png = image::open(dir.path("m.png")).unwrap().to_luma8();
    assert_eq!((png.width(), png.height()), (52, 52));
    let pad = 16;
    let w = 52 + 2 * pad;
    let mut page = Gray8::filled(w, w, 255);
    for (x, y, p) in png.enumerate_pixels() {
        page.data[(y as usize + pad) * w + x as usize + pad] = p.0[0];
    }
    let found = estimate_frame(&page, &EstimatorConfig::for_diameters(30.0, 50.0));
    assert_eq!(found.len(), 1);
    let e = found[0].params.pose;
    let c = pad as f64 + 25.5;
    assert!((e.x - c).abs() < 0.01 && (e.y - c).abs() < 0.01, "{e:?}");
    assert!((e.diameter() - 40.0).abs() < 0.02, "{e:?}");
    assert!(rotation_error_deg(e.theta_deg(), 150.0) < 0.1, "{e:?}");

    fails(
        &["marker", "--diameter-mm", "0", "--out", s(&dir.0)],
        2,
        &["--diameter-mm"],
    );
    fails(
        &[
            "marker",
            "--dpi",
            "100000",
            "--diameter-mm",
            "500",
            "--out",
            s(&dir.0),
        ],
        2,
        &["px on a side"],
    );
}
