//! `poise report FILE`: the reference work's metrics (ū, |ε_φ|, σ_φ, σ_θ) of any recording —
//! ours (CSV, MCAP) or the reference firmware's log — over a time window, and plots: φ and
//! r, θ, u over time for a run; the metric curves of a sweep CSV; the pole map of a saved
//! `poise tune dd --json` result.

use crate::analysis::metrics::{metrics_json, print_metrics, recording_metrics, window_of};
use crate::analysis::plot::{self, Line, Panels, PoleMap};
use crate::analysis::sweep_table;
use crate::error::CliError;
use clap::Args;
use poise_control::Window;
use poise_record::recording::Recording;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// `poise report FILE [--window START:END] [--plot OUT]`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// A recording (poise CSV or MCAP, or a firmware log), a sweep CSV, or a saved
    /// `poise tune dd --json` result; or a directory or several files of one recording
    /// (`poise record --out DIR/`), read in tick order.
    #[arg(required = true, num_args = 1..)]
    pub files: Vec<PathBuf>,
    /// Time window START:END [s] of a recording (default: all of it).
    #[arg(long)]
    pub window: Option<String>,
    /// Write a plot: OUT.svg or OUT.png.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

enum Kind {
    Recording,
    Sweep,
    DdResult(Value),
}

fn kind_of(path: &Path) -> Result<Kind, CliError> {
    let bytes = std::fs::read(path)
        .map_err(|e| CliError::io_at(format_args!("{}: cannot read", path.display()), e))?;
    let text_start = String::from_utf8_lossy(&bytes[..bytes.len().min(64)]).to_string();
    if text_start.trim_start().starts_with('{') {
        let v: Value = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{}: not a JSON result: {e}", path.display()))?;
        if v.get("k").is_some() && v.get("poles").is_some() {
            return Ok(Kind::DdResult(v));
        }
        return Err(CliError::Message(format!(
            "{}: JSON without \"k\" and \"poles\": not a `poise tune dd --json` result",
            path.display()
        )));
    }
    if text_start.starts_with(sweep_table::HEADER_START) {
        return Ok(Kind::Sweep);
    }
    Ok(Kind::Recording)
}

/// Report on a recording, a sweep CSV or a `poise tune dd --json` result.
///
/// # Errors
/// An unreadable or unrecognised file, a bad window, or a plot that cannot be written.
pub fn run(json_out: bool, a: ReportArgs) -> Result<(), CliError> {
    if a.files.len() > 1 || a.files[0].is_dir() {
        return report_recording(json_out, &a);
    }
    match kind_of(&a.files[0])? {
        Kind::Recording => report_recording(json_out, &a),
        Kind::Sweep => report_sweep(json_out, &a),
        Kind::DdResult(v) => report_dd(json_out, &a, &v),
    }
}

fn report_recording(json_out: bool, a: &ReportArgs) -> Result<(), CliError> {
    let rec = Recording::load_all(&a.files)?;
    let w = window_of(&rec, a.window.as_deref())?;
    let m = recording_metrics(&rec, w)?;
    if let Some(out) = &a.plot {
        plot::render(&run_figure(&rec, w), out)?;
    }
    if json_out {
        let mut v = metrics_json(&m);
        // Named only when there are some: a recording of many files may have them.
        if !rec.gaps.is_empty() {
            v["gaps"] = serde_json::json!(rec.gaps);
        }
        if !rec.torn.is_empty() {
            v["torn"] = serde_json::json!(rec.torn);
        }
        println!("{v}");
        return Ok(());
    }
    println!(
        "{} ({}), window {}–{} s: {} samples",
        rec.name,
        rec.format.name(),
        w.start_s,
        w.end_s,
        m.samples
    );
    if !rec.gaps.is_empty() {
        let lost: u64 = rec.gaps.iter().map(|(a, b)| b - a - 1).sum();
        println!("gaps: {} ({lost} ticks lost)", rec.gaps.len());
        for (a, b) in &rec.gaps {
            println!("  after tick {a}, next tick {b}");
        }
    }
    for t in &rec.torn {
        println!("torn: {}: {}", t.file, t.why);
    }
    print_metrics(&m);
    if let Some(out) = &a.plot {
        println!("plot: {}", out.display());
    }
    Ok(())
}

/// φ and r, θ, u over the window.
pub fn run_figure(rec: &Recording, w: Window) -> Panels {
    let range = w.range(&rec.t_s);
    let t = &rec.t_s[range.clone()];
    let col = |f: &dyn Fn(usize) -> f64| -> Vec<(f64, f64)> {
        range.clone().zip(t).map(|(i, &t)| (t, f(i))).collect()
    };
    let line = |label: &str, color, points| Line {
        label: label.into(),
        color,
        points,
        markers: false,
    };
    let name = Path::new(&rec.name)
        .file_name()
        .map_or(rec.name.clone(), |n| n.to_string_lossy().to_string());
    Panels {
        title: format!("{name}: {}–{} s", w.start_s, w.end_s),
        x_label: "time t [s]".into(),
        panels: vec![
            (
                "wheel angle [rad]".into(),
                vec![
                    line("φ (wheel angle)", plot::BLUE, col(&|i| rec.x[i][0])),
                    line("r (reference)", plot::ORANGE, col(&|i| rec.r_rad[i])),
                ],
            ),
            (
                "body pitch θ [deg]".into(),
                vec![line("θ", plot::GREEN, col(&|i| rec.x[i][1].to_degrees()))],
            ),
            (
                "motor voltage u [V]".into(),
                vec![line("u", plot::RED, col(&|i| rec.u_v[i]))],
            ),
        ],
    }
}

fn report_sweep(json_out: bool, a: &ReportArgs) -> Result<(), CliError> {
    if a.window.is_some() {
        return Err("--window applies to a recording, not to a sweep CSV".into());
    }
    let table = sweep_table::read_csv(&a.files[0])?;
    if let Some(out) = &a.plot {
        plot::render(&sweep_table::figure(&table), out)?;
    }
    if json_out {
        println!("{}", sweep_table::table_json(&table));
        return Ok(());
    }
    sweep_table::print_table(&table);
    if let Some(out) = &a.plot {
        println!("plot: {}", out.display());
    }
    Ok(())
}

fn pairs(v: &Value, key: &str) -> Result<Vec<(f64, f64)>, CliError> {
    let arr = v
        .get(key)
        .and_then(Value::as_array)
        .ok_or_else(|| CliError::Message(format!("the result has no array {key:?}")))?;
    arr.iter()
        .map(|p| {
            match (
                p.get(0).and_then(Value::as_f64),
                p.get(1).and_then(Value::as_f64),
            ) {
                (Some(re), Some(im)) => Ok((re, im)),
                _ => Err(CliError::Message(format!("{key}: {p} is not [re, im]"))),
            }
        })
        .collect()
}

fn report_dd(json_out: bool, a: &ReportArgs, v: &Value) -> Result<(), CliError> {
    if a.window.is_some() {
        return Err("--window applies to a recording, not to a tune dd result".into());
    }
    let obtained = pairs(v, "poles")?;
    let desired = pairs(v, "poles_desired").unwrap_or_default();
    let mre = v.get("mre").and_then(Value::as_f64);
    if let Some(out) = &a.plot {
        let title = format!(
            "data-driven design: closed-loop poles on the model{}",
            mre.map_or(String::new(), |m| format!(" (MRE {m:.3})"))
        );
        plot::render(
            &PoleMap {
                title,
                desired: desired.clone(),
                obtained: obtained.clone(),
                obtained_label: "obtained (K on the model)".into(),
            },
            out,
        )?;
    }
    if json_out {
        println!(
            "{}",
            json!({"k": v.get("k"), "mre": mre, "poles": obtained.iter().map(|p| [p.0, p.1]).collect::<Vec<_>>(), "poles_desired": desired.iter().map(|p| [p.0, p.1]).collect::<Vec<_>>()})
        );
        return Ok(());
    }
    println!("K = {}", v.get("k").map_or("?".into(), |k| k.to_string()));
    if let Some(m) = mre {
        println!("MRE against the model-based gain: {m:.6}");
    }
    for (label, ps) in [("desired", &desired), ("obtained", &obtained)] {
        println!(
            "{label} poles: {}",
            ps.iter()
                .map(|p| format!("{:.4}{:+.4}i (|z| {:.4})", p.0, p.1, p.0.hypot(p.1)))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some(out) = &a.plot {
        println!("plot: {}", out.display());
    }
    Ok(())
}
