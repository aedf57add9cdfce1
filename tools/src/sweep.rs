//! `poise sweep`: one lockstep experiment per value of a parameter (a plugin parameter such
//! as the Bessel/ITAE settling time `ts` or the LQR `cost_factor`, or the noise level
//! `noise_deg`, `process_noise_deg`), on all cores, with a progress bar on stderr; the results go to a CSV that
//! `poise report` reads back (table, metric curves).

use crate::experiment::{ExperimentArgs, run_lockstep};
use crate::plot::{self, Line, Panels};
use clap::Args;
use poise_control::Metrics;
use serde_json::{Value, json};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// How a sweep CSV starts (what `poise report` recognises).
pub const HEADER_START: &str = "param,value,seed,";
const HEADER: &str =
    "param,value,seed,samples,u_mean_abs_v,phi_err_mean_abs_deg,phi_std_deg,theta_rms_deg,fell";

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// NAME=FROM:TO:COUNT, e.g. ts=0.3:1.2:10 (a plugin parameter, or noise_deg, process_noise_deg, excite_v).
    #[arg(long)]
    pub vary: String,
    /// Runs per value, with seeds seed, seed+1, …
    #[arg(long, default_value_t = 1)]
    pub repeats: u32,
    /// Parallel runs (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The sweep's CSV.
    #[arg(long)]
    pub csv: PathBuf,
    #[command(flatten)]
    pub exp: ExperimentArgs,
}

#[derive(Debug, Clone)]
pub struct Row {
    pub value: f64,
    pub seed: u64,
    pub metrics: Metrics,
    pub fell: bool,
}

pub struct Table {
    pub param: String,
    pub rows: Vec<Row>,
}

/// Parse NAME=FROM:TO:COUNT into the name and the COUNT evenly spaced values.
pub fn parse_vary(text: &str) -> Result<(String, Vec<f64>), String> {
    let bad = || format!("--vary {text:?}: expected NAME=FROM:TO:COUNT, e.g. ts=0.3:1.2:10");
    let (name, range) = text.split_once('=').ok_or_else(bad)?;
    let parts: Vec<&str> = range.split(':').collect();
    if name.trim().is_empty() || parts.len() != 3 {
        return Err(bad());
    }
    let from: f64 = parts[0].trim().parse().map_err(|_| bad())?;
    let to: f64 = parts[1].trim().parse().map_err(|_| bad())?;
    let count: usize = parts[2].trim().parse().map_err(|_| bad())?;
    if !(from.is_finite() && to.is_finite()) || count == 0 || (count == 1 && from != to) {
        return Err(format!(
            "--vary {text:?}: FROM and TO must be finite and COUNT at least 1 (1 only when FROM = TO)"
        ));
    }
    if count > 10_000 {
        return Err(format!("--vary {text:?}: at most 10000 values"));
    }
    let values = (0..count)
        .map(|i| {
            if count == 1 {
                from
            } else {
                from + (to - from) * i as f64 / (count - 1) as f64
            }
        })
        .collect();
    Ok((name.trim().to_string(), values))
}

/// The experiment for one value of the swept parameter.
fn with_value(base: &ExperimentArgs, name: &str, value: f64, seed: u64) -> ExperimentArgs {
    let mut a = base.clone();
    a.lockstep = true;
    a.out = None;
    a.seed = Some(seed);
    match name {
        "noise_deg" => a.noise_deg = Some(value),
        "process_noise_deg" => a.process_noise_deg = Some(value),
        "pitch_offset_deg" => a.pitch_offset_deg = Some(value),
        "excite_v" => a.excite_v = Some(value),
        param => {
            a.params
                .retain(|p| p.split_once('=').is_none_or(|(k, _)| k.trim() != param));
            a.params.push(format!("{param}={value}"));
        }
    }
    a
}

pub fn run(json_out: bool, a: SweepArgs) -> Result<(), String> {
    let (name, values) = parse_vary(&a.vary)?;
    if a.repeats == 0 {
        return Err("--repeats 0: at least one run per value".into());
    }
    let seed0 = a.exp.seed.unwrap_or(1);
    let jobs: Vec<(f64, u64)> = values
        .iter()
        .flat_map(|&v| (0..a.repeats as u64).map(move |r| (v, seed0 + r)))
        .collect();
    // Check the arguments once before fanning out, so a typo fails at once.
    crate::experiment::lockstep_config(&with_value(&a.exp, &name, values[0], seed0))?;
    let threads = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, jobs.len());
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Row, String>>>> = Mutex::new(vec![None; jobs.len()]);
    let tty = std::io::stderr().is_terminal();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(value, seed)) = jobs.get(i) else {
                        break;
                    };
                    let r = run_lockstep(&with_value(&a.exp, &name, value, seed)).map(|o| Row {
                        value,
                        seed,
                        metrics: o.metrics,
                        fell: o.fell,
                    });
                    results.lock().expect("no panics hold it")[i] = Some(r);
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    progress(n, jobs.len(), tty);
                }
            });
        }
    });
    if tty {
        eprintln!();
    }
    let mut rows = Vec::with_capacity(jobs.len());
    for (r, &(value, seed)) in results
        .into_inner()
        .expect("threads joined")
        .into_iter()
        .zip(&jobs)
    {
        match r.expect("every job ran") {
            Ok(row) => rows.push(row),
            Err(e) => return Err(format!("{name} = {value}, seed {seed}: {e}")),
        }
    }
    let table = Table { param: name, rows };
    write_csv(&a.csv, &table)?;
    if json_out {
        println!("{}", table_json(&table));
    } else {
        print_table(&table);
        println!("sweep written to {}", a.csv.display());
    }
    Ok(())
}

fn progress(done: usize, total: usize, tty: bool) {
    const WIDTH: usize = 30;
    let filled = done * WIDTH / total.max(1);
    let bar = format!(
        "[{}{}] {done}/{total} runs",
        "#".repeat(filled),
        ".".repeat(WIDTH - filled)
    );
    if tty {
        eprint!("\r\x1b[2Kpoise sweep {bar}");
    } else {
        eprintln!("poise sweep {bar}");
    }
    let _ = std::io::stderr().flush();
}

pub fn write_csv(path: &Path, t: &Table) -> Result<(), String> {
    let mut text = format!("{HEADER}\n");
    for r in &t.rows {
        let m = &r.metrics;
        text.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            t.param,
            r.value,
            r.seed,
            m.samples,
            m.u_mean_abs_v,
            m.phi_err_mean_abs_deg,
            m.phi_std_deg,
            m.theta_rms_deg,
            r.fell
        ));
    }
    std::fs::write(path, text).map_err(|e| format!("--csv {}: {e}", path.display()))
}

pub fn read_csv(path: &Path) -> Result<Table, String> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| format!("{name}: cannot read: {e}"))?;
    let mut lines = text.lines();
    if lines.next() != Some(HEADER) {
        return Err(format!("{name}:1: not a sweep CSV (expected {HEADER})"));
    }
    let mut param = String::new();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let at = format!("{name}:{}", i + 2);
        if f.len() != 9 {
            return Err(format!("{at}: {} fields, expected 9", f.len()));
        }
        let num = |j: usize| -> Result<f64, String> {
            f[j].parse()
                .map_err(|_| format!("{at}: field {j} is not a number: {:?}", f[j]))
        };
        param = f[0].to_string();
        rows.push(Row {
            value: num(1)?,
            seed: f[2]
                .parse()
                .map_err(|_| format!("{at}: seed is not an integer: {:?}", f[2]))?,
            metrics: Metrics {
                samples: f[3]
                    .parse()
                    .map_err(|_| format!("{at}: samples is not an integer: {:?}", f[3]))?,
                u_mean_abs_v: num(4)?,
                phi_err_mean_abs_deg: num(5)?,
                phi_std_deg: num(6)?,
                theta_rms_deg: num(7)?,
            },
            fell: f[8]
                .parse()
                .map_err(|_| format!("{at}: fell is not true/false: {:?}", f[8]))?,
        });
    }
    if rows.is_empty() {
        return Err(format!("{name}: no rows"));
    }
    Ok(Table { param, rows })
}

/// One value of the sweep: the mean metrics over the runs that did not fall (over all of
/// them when every run fell), how many runs there were and how many fell.
#[derive(Debug, Clone, Copy)]
pub struct Point {
    pub value: f64,
    pub metrics: Metrics,
    pub runs: usize,
    pub fell: usize,
}

pub fn means(t: &Table) -> Vec<Point> {
    let mut values: Vec<f64> = Vec::new();
    for r in &t.rows {
        if !values.contains(&r.value) {
            values.push(r.value);
        }
    }
    values.sort_by(f64::total_cmp);
    values
        .into_iter()
        .map(|value| {
            let all: Vec<&Row> = t.rows.iter().filter(|r| r.value == value).collect();
            let fell = all.iter().filter(|r| r.fell).count();
            let kept: Vec<&&Row> = if fell < all.len() {
                all.iter().filter(|r| !r.fell).collect()
            } else {
                all.iter().collect()
            };
            let n = kept.len() as f64;
            let mean = |f: fn(&Metrics) -> f64| kept.iter().map(|r| f(&r.metrics)).sum::<f64>() / n;
            Point {
                value,
                metrics: Metrics {
                    samples: kept[0].metrics.samples,
                    u_mean_abs_v: mean(|m| m.u_mean_abs_v),
                    phi_err_mean_abs_deg: mean(|m| m.phi_err_mean_abs_deg),
                    phi_std_deg: mean(|m| m.phi_std_deg),
                    theta_rms_deg: mean(|m| m.theta_rms_deg),
                },
                runs: all.len(),
                fell,
            }
        })
        .collect()
}

/// The balanced optimum: among the values with the fewest falls (none, normally), the one
/// minimising ū/min ū + σ_φ/min σ_φ (voltage and wheel deviation weighed alike, each
/// against its best).
pub fn optimum(t: &Table) -> Option<Point> {
    let all = means(t);
    let least = all.iter().map(|p| p.fell).min()?;
    let m: Vec<&Point> = all
        .iter()
        .filter(|p| p.fell == least && p.fell < p.runs)
        .collect();
    let u_min = m
        .iter()
        .map(|p| p.metrics.u_mean_abs_v)
        .fold(f64::INFINITY, f64::min);
    let s_min = m
        .iter()
        .map(|p| p.metrics.phi_std_deg)
        .fold(f64::INFINITY, f64::min);
    m.into_iter()
        .map(|p| {
            (
                p,
                p.metrics.u_mean_abs_v / u_min + p.metrics.phi_std_deg / s_min,
            )
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(p, _)| *p)
}

pub fn table_json(t: &Table) -> Value {
    let rows: Vec<Value> = means(t)
        .iter()
        .map(|p| {
            let mut j = crate::report::metrics_json(&p.metrics);
            j["value"] = json!(p.value);
            j["runs"] = json!(p.runs);
            j["fell"] = json!(p.fell);
            j
        })
        .collect();
    json!({"param": t.param, "rows": rows, "optimum": optimum(t).map(|p| p.value)})
}

pub fn print_table(t: &Table) {
    println!(
        "{:>10} {:>5} {:>9} {:>11} {:>9} {:>9} {:>5}",
        t.param, "runs", "ū [V]", "|ε_φ| [°]", "σ_φ [°]", "σ_θ [°]", "fell"
    );
    for p in means(t) {
        let m = &p.metrics;
        println!(
            "{:>10.4} {:>5} {:>9.4} {:>11.3} {:>9.3} {:>9.4} {:>5}",
            p.value,
            p.runs,
            m.u_mean_abs_v,
            m.phi_err_mean_abs_deg,
            m.phi_std_deg,
            m.theta_rms_deg,
            p.fell
        );
    }
    println!("(means over the runs that did not fall)");
    if let Some(p) = optimum(t) {
        let m = &p.metrics;
        println!(
            "optimum (min ū/ū_min + σ_φ/σ_φ,min among the values with fewest falls): {} = {} with ū = {:.3} V, σ_φ = {:.2}°, σ_θ = {:.3}°",
            t.param, p.value, m.u_mean_abs_v, m.phi_std_deg, m.theta_rms_deg
        );
    }
}

/// Metric curves over the swept value (means over repeats).
pub fn figure(t: &Table) -> Panels {
    let m = means(t);
    // Values where every run fell have no meaningful metrics: leave them off the curves.
    let pts = |f: fn(&Metrics) -> f64| {
        m.iter()
            .filter(|p| p.fell < p.runs)
            .map(|p| (p.value, f(&p.metrics)))
            .collect::<Vec<_>>()
    };
    let line = |label: &str, color, points| Line {
        label: label.into(),
        color,
        points,
        markers: true,
    };
    // Say which values are missing from the curves and why.
    let all_fell: Vec<String> = m
        .iter()
        .filter(|p| p.fell == p.runs)
        .map(|p| format!("{}", p.value))
        .collect();
    let title = if all_fell.is_empty() {
        format!("sweep over {}", t.param)
    } else {
        format!(
            "sweep over {} (every run fell at {} = {})",
            t.param,
            t.param,
            all_fell.join(", ")
        )
    };
    Panels {
        title,
        x_label: format!("{} ({})", t.param, unit_of(&t.param)),
        panels: vec![
            (
                "mean |u| [V]".into(),
                vec![line("ū = mean|u|", plot::RED, pts(|m| m.u_mean_abs_v))],
            ),
            (
                "wheel deviation [deg]".into(),
                vec![
                    line("σ_φ = std(φ − r)", plot::BLUE, pts(|m| m.phi_std_deg)),
                    line(
                        "|ε_φ| = |mean(φ − r)|",
                        plot::ORANGE,
                        pts(|m| m.phi_err_mean_abs_deg),
                    ),
                ],
            ),
            (
                "pitch [deg]".into(),
                vec![line("σ_θ = rms(θ)", plot::GREEN, pts(|m| m.theta_rms_deg))],
            ),
        ],
    }
}

fn unit_of(param: &str) -> &'static str {
    match param {
        "ts" => "settling time [s]",
        "cost_factor" => "LQR cost factor R",
        "noise_deg" => "measurement noise σ [deg]",
        "process_noise_deg" => "process noise σ [deg]",
        "pitch_offset_deg" => "pitch offset [deg]",
        "excite_v" => "excitation σ [V]",
        _ => "plugin parameter",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vary_parses_and_rejects() {
        let (n, v) = parse_vary("ts=0.3:1.2:10").unwrap();
        assert_eq!(n, "ts");
        assert_eq!(v.len(), 10);
        assert!((v[0] - 0.3).abs() < 1e-12 && (v[9] - 1.2).abs() < 1e-12);
        assert!((v[1] - 0.4).abs() < 1e-12);
        assert_eq!(parse_vary("noise_deg=0.5:0.5:1").unwrap().1, vec![0.5]);
        for bad in ["ts", "ts=1:2", "=1:2:3", "ts=a:2:3", "ts=1:2:0", "ts=1:2:1"] {
            assert!(parse_vary(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn csv_round_trip_means_and_optimum() {
        let m = |u, s| Metrics {
            samples: 4000,
            u_mean_abs_v: u,
            phi_err_mean_abs_deg: 1.0,
            phi_std_deg: s,
            theta_rms_deg: 0.5,
        };
        let t = Table {
            param: "ts".into(),
            rows: vec![
                Row {
                    value: 0.3,
                    seed: 1,
                    metrics: m(2.0, 1.0),
                    fell: false,
                },
                Row {
                    value: 0.3,
                    seed: 2,
                    metrics: m(4.0, 1.0),
                    fell: false,
                },
                Row {
                    value: 0.6,
                    seed: 1,
                    metrics: m(1.0, 2.0),
                    fell: false,
                },
                Row {
                    value: 1.2,
                    seed: 1,
                    metrics: m(0.5, 8.0),
                    fell: true,
                },
            ],
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.csv");
        write_csv(&p, &t).unwrap();
        let back = read_csv(&p).unwrap();
        assert_eq!(back.param, "ts");
        assert_eq!(back.rows.len(), 4);
        let mm = means(&back);
        assert_eq!(mm.len(), 3);
        assert_eq!((mm[0].metrics.u_mean_abs_v, mm[0].runs), (3.0, 2));
        assert_eq!((mm[2].fell, mm[2].runs), (1, 1));
        // 0.3: 3/1 + 1/1 = 4; 0.6: 1/1 + 2/1 = 3; 1.2 fell.
        assert_eq!(optimum(&back).unwrap().value, 0.6);
        // The value where every run fell is named in the title and left off the curves.
        let f = figure(&back);
        assert!(
            f.title.ends_with("(every run fell at ts = 1.2)"),
            "{}",
            f.title
        );
        assert!(f.panels.iter().all(|(_, lines)| {
            lines
                .iter()
                .all(|l| l.points.iter().all(|(x, _)| *x != 1.2))
        }));
        std::fs::write(&p, "param,value\n").unwrap();
        assert!(read_csv(&p).err().unwrap().contains("not a sweep CSV"));
    }
}
