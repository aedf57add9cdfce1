//! `poise autotune --plot FILE`: J per round (the set each round started on, and the one
//! it tried) in FILE, and the closed-loop poles each round designed, on the identified
//! model, in FILE-poles (same extension).

use crate::analysis::plot::{Line, Panels, PoleMap, render};
use crate::error::CliError;
use plotters::style::RGBColor;
use poise_autotune::machine::Report;
use std::path::{Path, PathBuf};

/// Where the pole map of `--plot FILE` goes: `FILE-poles.EXT`.
pub fn poles_path(p: &Path) -> PathBuf {
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("autotune");
    let ext = p.extension().and_then(|s| s.to_str()).unwrap_or("svg");
    p.with_file_name(format!("{stem}-poles.{ext}"))
}

/// Draw both figures.
///
/// # Errors
/// No font, a bad extension, a file that cannot be written.
pub fn plot(r: &Report, out: &Path) -> Result<(), CliError> {
    let pts = |f: &dyn Fn(&poise_autotune::machine::Round) -> f64| -> Vec<(f64, f64)> {
        r.rounds
            .iter()
            .enumerate()
            .map(|(i, x)| ((i + 1) as f64, f(x)))
            .filter(|p| p.1.is_finite())
            .collect()
    };
    let fig = Panels {
        title: format!(
            "autotune: J per round ({})",
            if r.kept { "kept" } else { "nothing kept" }
        ),
        x_label: "round".into(),
        panels: vec![(
            "J (mean of φ̃² + q·x_I² + R·u²)".into(),
            vec![
                Line {
                    label: "J0, the set running".into(),
                    color: RGBColor(31, 119, 180),
                    points: pts(&|x| x.j0),
                    markers: true,
                },
                Line {
                    label: "J1, the set tried".into(),
                    color: RGBColor(214, 39, 40),
                    points: pts(&|x| x.j1),
                    markers: true,
                },
                Line {
                    label: "J1 predicted on the identified model".into(),
                    color: RGBColor(127, 127, 127),
                    points: pts(&|x| x.j1_predicted),
                    markers: true,
                },
            ],
        )],
    };
    render(&fig, out).map_err(|e| CliError::Message(e.to_string()))?;
    let first = r.rounds.first().map(|x| &x.poles[..]).unwrap_or(&[]);
    let last = r.rounds.last().map(|x| &x.poles[..]).unwrap_or(&[]);
    let map = PoleMap {
        title: "autotune: closed-loop poles on the identified model".into(),
        desired: first.iter().map(|p| (p[0], p[1])).collect(),
        obtained: last.iter().map(|p| (p[0], p[1])).collect(),
        obtained_label: "last round's design (first round's: desired marks)".into(),
    };
    render(&map, &poles_path(out)).map_err(|e| CliError::Message(e.to_string()))
}
