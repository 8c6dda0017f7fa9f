//! A small Monte Carlo run end to end: trials, aggregation, files, figures.
//! Sanity only (counts add up, numbers are finite, the estimator is not
//! wildly off at low noise); accuracy is what the full run reports.

use quadmark_tools::montecarlo::{
    aggregate, on_fixed_engine_stack, run, run_trial, Engine, McConfig, FINAL_STEP,
};
use quadmark_tools::output::write_run;

const TRIALS: usize = 8;

#[test]
fn small_run_aggregates_sanely_and_writes_its_files() {
    let cfg = McConfig {
        sigma: 0.05,
        ..McConfig::protocol(TRIALS, 7)
    };
    let trials = run(&cfg, &|| {}).unwrap();
    assert_eq!(trials.len(), TRIALS);
    assert!(trials.iter().enumerate().all(|(k, t)| t.index == k));

    // Deterministic: the same trial twice gives the same truth and estimate.
    let again = run_trial(&cfg, 3);
    assert_eq!(again.truth, trials[3].truth);
    assert_eq!(again.estimate(), trials[3].estimate());

    let r = aggregate(&trials);
    assert_eq!(r.trials, TRIALS);
    assert_eq!(r.estimated + r.detector_misses + r.rejected, TRIALS);
    assert!(
        r.estimated >= TRIALS - 1,
        "{} of {TRIALS} estimated",
        r.estimated
    );
    let fin = r.steps.last().unwrap();
    assert_eq!(fin.step, FINAL_STEP);
    assert!(r.steps.len() >= 2, "at least the grid and the final step");
    assert!(r.steps.iter().all(|s| s.n == r.estimated));
    for s in &r.steps {
        for v in [s.pos, s.rot, s.scale].into_iter().flatten() {
            assert!(
                v.mean.is_finite() && v.max.is_finite() && v.mean >= 0.0,
                "{s:?}"
            );
        }
        assert!(s.l2_median.is_some_and(f64::is_finite));
    }
    let pos = fin.pos.unwrap();
    assert!(
        pos.median < 0.5,
        "median final position error {} px",
        pos.median
    );
    assert!(fin.crlb_ratio_pos.is_some_and(|x| x.is_finite() && x > 0.0));
    let ms = r.estimate_ms.unwrap();
    assert!(ms.median > 0.0 && ms.max.is_finite());

    let dir = std::env::temp_dir().join(format!("quadmark-mc-test-{}", std::process::id()));
    let w = write_run(&dir, &cfg, &trials, "test").unwrap();
    for name in [
        "summary.md",
        "trials.jsonl",
        "report.json",
        "fig14_l2.svg",
        "fig15_l2_boxplot.svg",
        "fig16_position_error.svg",
        "fig17_rotation_error.svg",
        "fig18_scale_error.svg",
        "fig19_l2_vs_error.svg",
    ] {
        let p = dir.join(name);
        assert!(w.files.contains(&p), "{name} not reported");
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(!text.is_empty(), "{name} is empty");
        if name.ends_with(".svg") {
            assert!(
                text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
                "{name}"
            );
            assert!(
                text.contains("<text") && text.contains("Fig 1"),
                "{name} has no title"
            );
            assert!(
                text.contains("<rect") || text.contains("<circle"),
                "{name} has no marks"
            );
        }
    }
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("trials.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), TRIALS);
    assert!(lines[0]["truth"]["theta_deg"].is_number());
    assert!(lines[0]["steps"].is_array());
    assert!(w.summary.contains("| final |"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fixed_engine_run_compares_with_the_reference_and_writes_one_step() {
    const N: usize = 4;
    let cfg = McConfig {
        sigma: 0.05,
        engine: Engine::Fixed,
        compare: true,
        ..McConfig::protocol(N, 7)
    };
    cfg.check().unwrap();
    let trials = run(&cfg, &|| {}).unwrap();
    assert_eq!(trials.len(), N);
    // Same images as the float engine: the truth does not depend on the engine.
    let float = run_trial(&McConfig::protocol(N, 7), 2);
    assert_eq!(float.truth.pose, trials[2].truth.pose);
    // Deterministic, on a thread with the stack the pipeline needs.
    let again = on_fixed_engine_stack(|| run_trial(&cfg, 1)).unwrap();
    assert_eq!(again.estimate(), trials[1].estimate());

    let r = aggregate(&trials);
    assert_eq!(r.engine, Engine::Fixed);
    assert_eq!((r.detector_misses, r.rejected), (0, 0));
    assert_eq!(r.estimated + r.no_estimate, N);
    assert!(r.estimated >= N - 1, "{} of {N} estimated", r.estimated);
    assert_eq!(r.steps.len(), 1);
    let fin = &r.steps[0];
    assert_eq!((fin.step.as_str(), fin.n), (FINAL_STEP, r.estimated));
    assert!(fin.pos.unwrap().median < 0.5);
    let c = r.comparison.as_ref().unwrap();
    assert_eq!(c.trials, N);
    assert_eq!(c.rows.len(), 6);
    let centre = c.rows[0].summary.unwrap();
    assert!(
        centre.max < 0.1,
        "fixed and float differ by {} px",
        centre.max
    );
    assert!(r.fixed_ms.unwrap().median > 0.0 && r.float_ms.unwrap().median > 0.0);

    let dir = std::env::temp_dir().join(format!("quadmark-mc-fixed-test-{}", std::process::id()));
    let w = write_run(&dir, &cfg, &trials, "test fixed").unwrap();
    assert!(w.summary.contains("## fixed vs float"));
    assert!(w.summary.contains("| final |"));
    assert!(w.summary.contains("no estimate"));
    assert_eq!(w.files.len(), 9);
    for p in &w.files {
        let text = std::fs::read_to_string(p).unwrap();
        assert!(!text.is_empty(), "{} is empty", p.display());
    }
    let line: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(dir.join("trials.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(line["engine"], "fixed");
    assert!(line["fixed_counts"]["estimated"].is_number());
    let _ = std::fs::remove_dir_all(&dir);
}
