//! The Monte Carlo [`Report`] as markdown tables (`summary.md`, and stdout).

use crate::montecarlo::{Comparison, Engine, McConfig, Report, FINAL_STEP, GROSS_SCALE_ERROR};
use crate::stats::Summary;
use std::fmt::Write;

fn f(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        _ => "–".into(),
    }
}

fn pct(v: Option<f64>, digits: usize) -> String {
    f(v.map(|v| 100.0 * v), digits)
}

/// Render the report as markdown. `command` is the command line that produced
/// it, quoted at the top.
pub fn markdown(cfg: &McConfig, r: &Report, command: &str) -> String {
    let mut s = String::new();
    // Writing to a String cannot fail; the results are ignored deliberately.
    let _ = writeln!(
        s,
        "# quadmark Monte Carlo (seed paper §7, Figs 14–19): {} engine\n",
        r.engine
    );
    let _ = writeln!(s, "```\n{command}\n```\n");
    let _ = writeln!(
        s,
        "Protocol: {} trials, sigma = {}, diameter uniform in [{}, {}) px, aniso = {}, \
         theta uniform in [0, 180) deg, sub-pixel centre uniform, contrast from \
         `ContrastRange::PROTOCOL`, one marker per {}x{} px window, seed {}.\n",
        cfg.trials,
        cfg.sigma,
        cfg.d_min,
        cfg.d_max,
        cfg.aniso,
        cfg.window_side(),
        cfg.window_side(),
        cfg.seed
    );
    let engine_line = match r.engine {
        Engine::Float => "Engine: `float`, the f64 reference: its detector on the window, the \
             candidate nearest the window centre, `estimate_at` with a step trace."
            .to_string(),
        Engine::Fixed => format!(
            "Engine: `fixed`, the firmware pipeline (`estimate_frame_fixed` on the window, \
             diameters {}..{} px, at most {} estimates); the reported marker nearest the \
             window centre is the estimate. The pipeline has no step trace: `{FINAL_STEP}` \
             is its only step.",
            cfg.d_min, cfg.d_max, cfg.max_estimates
        ),
    };
    let _ = writeln!(s, "{engine_line}\n");
    match r.engine {
        Engine::Float => {
            let _ = writeln!(
                s,
                "Outcomes: **{} estimated**, {} detector misses (no candidate in the window), \
                 {} rejected by the estimator, of {} trials. Misses and rejections are \
                 excluded from every error statistic below.",
                r.estimated, r.detector_misses, r.rejected, r.trials
            );
        }
        Engine::Fixed => {
            let _ = writeln!(
                s,
                "Outcomes: **{} estimated**, {} with no estimate, of {} trials. The fixed \
                 engine runs its own detector inside the pipeline, so its detector misses \
                 and its rejections are counted together as *no estimate* (by the \
                 pipeline's own counters, {} of them had no detector candidate at all, \
                 the rest were rejected by its acceptance test; {} windows refused by the \
                 pipeline). No-estimate trials are excluded from every error statistic below.",
                r.estimated, r.no_estimate, r.trials, r.no_estimate_no_candidate, r.engine_errors
            );
        }
    }
    let _ = writeln!(
        s,
        "Estimated trials without a `std`: {}; without a CRLB (singular information): {}.\n",
        r.std_missing, r.crlb_missing
    );
    if let Some(o) = r.candidate_offset {
        let _ = writeln!(
            s,
            "Float detector candidate to true centre: median {:.2} px, p95 {:.2} px, max {:.2} px.\n",
            o.median, o.p95, o.max
        );
    }

    let _ = writeln!(s, "## Errors per step\n");
    let _ = writeln!(
        s,
        "Position: Euclidean centre distance (px). Rotation: `|theta_est - theta_true|` \
         folded into [0, 90] deg. `{FINAL_STEP}` is the estimate returned. A trial \
         whose refinement stopped early keeps its last state in later steps.\n"
    );
    let _ = writeln!(
        s,
        "| step | n | l2 median | pos mean | pos median | pos p95 | rot mean | rot median | rot p95 |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for st in &r.steps {
        let (p, q) = (st.pos, st.rot);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            st.step,
            st.n,
            f(st.l2_median, 3),
            f(p.map(|v| v.mean), 4),
            f(p.map(|v| v.median), 4),
            f(p.map(|v| v.p95), 4),
            f(q.map(|v| v.mean), 3),
            f(q.map(|v| v.median), 3),
            f(q.map(|v| v.p95), 3),
        );
    }
    let _ = writeln!(
        s,
        "\nScale error `|d_est - d_true| / d_true`, percent; `> {:.0} %` counts trials.\n",
        100.0 * GROSS_SCALE_ERROR
    );
    let _ = writeln!(
        s,
        "| step | scale mean % | scale median % | scale p95 % | scale max % | > {:.0} % |",
        100.0 * GROSS_SCALE_ERROR
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    for st in &r.steps {
        let c = st.scale;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            st.step,
            pct(c.map(|v| v.mean), 3),
            pct(c.map(|v| v.median), 3),
            pct(c.map(|v| v.p95), 3),
            pct(c.map(|v| v.max), 3),
            st.scale_gross
        );
    }

    let _ = writeln!(
        s,
        "\n## Against the Cramér–Rao bound, and l2 as a quality measure\n"
    );
    let _ = writeln!(
        s,
        "CRLB ratio = mean error / mean over the same trials of the error the CRLB \
         predicts for an efficient unbiased estimator (1 is the best possible). \
         R = Pearson correlation of `l2` with the error (the paper: 0.24 position, \
         0.12 rotation, 0.30 scale).\n"
    );
    let _ = writeln!(
        s,
        "| step | CRLB ratio pos | CRLB ratio rot | CRLB ratio scale | R(l2, pos) | R(l2, rot) | R(l2, scale) |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
    for st in &r.steps {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            st.step,
            f(st.crlb_ratio_pos, 2),
            f(st.crlb_ratio_rot, 2),
            f(st.crlb_ratio_scale, 2),
            f(st.r_l2_pos, 3),
            f(st.r_l2_rot, 3),
            f(st.r_l2_scale, 3),
        );
    }
    if let Some(c) = r.crlb {
        let _ = writeln!(s, "\nMean CRLB over the estimated trials:\n");
        let _ = writeln!(
            s,
            "| std x px | std y px | std theta deg | std d px | mean pos err px | mean rot err deg | mean scale err % |"
        );
        let _ = writeln!(s, "|---:|---:|---:|---:|---:|---:|---:|");
        let _ = writeln!(
            s,
            "| {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |",
            c.std_x,
            c.std_y,
            c.std_theta_deg,
            c.std_d,
            c.mean_pos_err,
            c.mean_rot_err_deg,
            100.0 * c.mean_rel_d_err
        );
    }

    let _ = writeln!(
        s,
        "\n## Does the reported `std` predict the error? (final step)\n"
    );
    let _ = writeln!(
        s,
        "z = (est - true) / std, rotation difference folded into [-90, 90) deg. \
         Ideal: std(z) = 1, share |z| < 1 = 0.683, R(std, |err|) > 0. \
         std / CRLB is the median ratio of the reported std to the bound.\n"
    );
    let _ = writeln!(
        s,
        "| param | n | std(z) | share abs(z) < 1 | R(std, abs err) | std / CRLB |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    for c in &r.calibration {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            c.param,
            c.n,
            f(c.z_std, 3),
            f(c.within_1, 3),
            f(c.r_std_err, 3),
            f(c.std_over_crlb, 3)
        );
    }

    if let Some(c) = &r.comparison {
        comparison(&mut s, c);
    }

    let _ = writeln!(s, "\n## Run time per marker\n");
    let _ = writeln!(
        s,
        "Wall time measured inside each worker around the single-threaded call; \
         trials ran on {} worker threads, so with more than one the timings include \
         contention for cores and caches (`--threads 1` gives uncontended ones).\n",
        rayon::current_num_threads()
    );
    let _ = writeln!(s, "| what | n | median ms | p95 ms | max ms | mean ms |");
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
    let row = |s: &mut String, name: &str, v: Option<Summary>| {
        if let Some(v) = v {
            let _ = writeln!(
                s,
                "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} |",
                v.n, v.median, v.p95, v.max, v.mean
            );
        }
    };
    if r.fixed_ms.is_some() {
        row(
            &mut s,
            "fixed: `estimate_frame_fixed` on the window (detector included)",
            r.fixed_ms,
        );
        row(
            &mut s,
            "fixed: per candidate estimated (window time / candidates the pipeline estimated)",
            r.fixed_per_candidate_ms,
        );
    }
    if r.float_ms.is_some() {
        let trace = if r.float_traced {
            "with trace"
        } else {
            "no trace"
        };
        row(
            &mut s,
            &format!("float: detector + `estimate_at` on the window ({trace})"),
            r.float_ms,
        );
        row(
            &mut s,
            &format!("float: `estimate_at` ({trace})"),
            r.estimate_ms,
        );
        row(&mut s, "float: detector, whole window", r.detect_ms);
    }
    if let (Some(a), Some(b)) = (r.fixed_ms, r.float_ms) {
        let _ = writeln!(
            s,
            "\nfixed / float (whole window): median {:.2}, p95 {:.2}, max {:.2}. The \
             float engine estimates only the candidate nearest the window centre; the \
             fixed pipeline estimates every candidate its detector confirms (up to \
             its budget), so a window with look-alike candidates costs it several \
             estimates.",
            a.median / b.median,
            a.p95 / b.p95,
            a.max / b.max
        );
    }
    s
}

/// The "fixed vs float" section.
fn comparison(s: &mut String, c: &Comparison) {
    let _ = writeln!(s, "\n## fixed vs float\n");
    let _ = writeln!(
        s,
        "Both engines on the same {} images: both estimated {}, only fixed {}, only \
         float {}, neither {}. Differences `|fixed - float|` of the final estimates \
         over the {} trials both estimated: centre = Euclidean distance, rotation \
         folded with `rotation_error_deg` into [0, 90] deg, d = `sx + sy`; then the \
         same over the float reference's reported std (the centre over \
         `hypot(std x, std y)`).\n",
        c.trials, c.both, c.fixed_only, c.float_only, c.neither, c.both
    );
    let _ = writeln!(s, "| quantity | unit | n | p50 | p99 | max | mean |");
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|");
    for row in &c.rows {
        let v = row.summary;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            row.quantity,
            row.unit,
            v.map_or(0, |v| v.n),
            f(v.map(|v| v.median), 4),
            f(v.map(|v| v.p99), 4),
            f(v.map(|v| v.max), 4),
            f(v.map(|v| v.mean), 4),
        );
    }
    if let Some([x, y, th, d]) = c.bias {
        let _ = writeln!(
            s,
            "\nMean signed difference fixed - float: x {x:+.4} px, y {y:+.4} px, \
             theta {th:+.4} deg, d {d:+.4} px.\n"
        );
    }
    let _ = writeln!(
        s,
        "Each engine's final errors on the {} trials both estimated (CRLB ratios \
         over the same trials):\n",
        c.both
    );
    let _ = writeln!(
        s,
        "| engine | n | pos mean | pos p95 | rot mean | rot p95 | scale mean % | scale max % | > {:.0} % | CRLB ratio pos | CRLB ratio rot | CRLB ratio scale |",
        100.0 * GROSS_SCALE_ERROR
    );
    let _ = writeln!(
        s,
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for e in &c.engines {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            e.engine,
            e.n,
            f(e.pos.map(|v| v.mean), 4),
            f(e.pos.map(|v| v.p95), 4),
            f(e.rot.map(|v| v.mean), 3),
            f(e.rot.map(|v| v.p95), 3),
            pct(e.scale.map(|v| v.mean), 3),
            pct(e.scale.map(|v| v.max), 3),
            e.scale_gross,
            f(e.crlb_ratio_pos, 2),
            f(e.crlb_ratio_rot, 2),
            f(e.crlb_ratio_scale, 2),
        );
    }
}
