//! Plots of `poise report`, as SVG or PNG (by the file extension): a run (φ and r, θ, u over
//! time), a sweep (metric curves over the swept parameter), and a pole map (unit circle,
//! desired against obtained discrete poles). Every axis is titled with its unit and every
//! figure has a legend. Text needs a TTF font, loaded at run time (DejaVu Sans from
//! Debian's fonts-dejavu-core, or the file named by `POISE_FONT`).

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Where the font is looked for, after `POISE_FONT`.
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Why a plot could not be drawn.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PlotError {
    /// No font for the text.
    #[error(
        "plots need a TTF font for their text: none at {searched} (install fonts-dejavu-core, or set POISE_FONT to a .ttf file)"
    )]
    NoFont {
        /// The paths looked at, comma-separated.
        searched: String,
    },
    /// A font file that plotters cannot use.
    #[error("{path}: not a usable TTF font")]
    BadFont {
        /// The font file.
        path: String,
    },
    /// `--plot` names neither an SVG nor a PNG file.
    #[error("--plot {}: the file must end in .svg or .png", .path.display())]
    Extension {
        /// The file given.
        path: std::path::PathBuf,
    },
    /// Drawing or writing failed (plotters' own error, which is generic over the backend).
    #[error("plot: {0}")]
    Draw(String),
}

fn register_font() -> Result<(), PlotError> {
    static DONE: OnceLock<Result<(), PlotError>> = OnceLock::new();
    DONE.get_or_init(|| {
        let env = std::env::var("POISE_FONT").ok();
        let candidates = env
            .iter()
            .map(String::as_str)
            .chain(FONT_PATHS.iter().copied());
        for p in candidates {
            if let Ok(bytes) = std::fs::read(p) {
                // Registered once per process and used until exit.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                return plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                    .map_err(|_| PlotError::BadFont {
                        path: p.to_string(),
                    });
            }
        }
        Err(PlotError::NoFont {
            searched: FONT_PATHS.join(", "),
        })
    })
    .clone()
}

/// Something that draws itself on any plotters backend.
pub trait Figure {
    /// Width and height [px].
    fn size(&self) -> (u32, u32);
    /// Draw on `root`.
    ///
    /// # Errors
    /// [`PlotError::Draw`] when the backend fails.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError>;
}

fn e<E: std::fmt::Debug>(err: E) -> PlotError {
    PlotError::Draw(format!("{err:?}"))
}

/// Draw `fig` to `out`: `.svg` or `.png`.
///
/// # Errors
/// No font, another extension, or a drawing that fails.
pub fn render(fig: &impl Figure, out: &Path) -> Result<(), PlotError> {
    register_font()?;
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("svg") => {
            let root = SVGBackend::new(out, fig.size()).into_drawing_area();
            fig.draw(&root)?;
            root.present().map_err(e)
        }
        Some("png") => {
            let root = BitMapBackend::new(out, fig.size()).into_drawing_area();
            fig.draw(&root)?;
            root.present().map_err(e)
        }
        _ => Err(PlotError::Extension {
            path: out.to_path_buf(),
        }),
    }
}

fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 + lo.abs() * 1e-3);
    (lo - pad, hi + pad)
}

/// One line of a panel.
pub struct Line {
    /// The legend's text.
    pub label: String,
    /// Its colour.
    pub color: RGBColor,
    /// (x, y) points in order.
    pub points: Vec<(f64, f64)>,
    /// Draw markers at the points (sweeps) instead of a plain line.
    pub markers: bool,
}

/// A figure of panels stacked vertically, sharing the x axis.
pub struct Panels {
    /// The figure's title.
    pub title: String,
    /// The shared x axis' title, with its unit.
    pub x_label: String,
    /// Per panel: the y axis' title (with its unit) and its lines.
    pub panels: Vec<(String, Vec<Line>)>,
}

impl Figure for Panels {
    fn size(&self) -> (u32, u32) {
        (1000, 300 * self.panels.len() as u32 + 60)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(&self.title, ("sans-serif", 26)).map_err(e)?;
        let areas = root.split_evenly((self.panels.len(), 1));
        let x_range = span(
            self.panels
                .iter()
                .flat_map(|(_, ls)| ls.iter().flat_map(|l| l.points.iter().map(|p| p.0))),
        );
        for (area, (y_label, lines)) in areas.iter().zip(&self.panels) {
            let y_range = span(lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)));
            let mut chart = ChartBuilder::on(area)
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(80)
                .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(y_label)
                .axis_desc_style(("sans-serif", 18))
                .label_style(("sans-serif", 15))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(e)?;
            for l in lines {
                let color = l.color;
                let style = ShapeStyle::from(&color).stroke_width(2);
                chart
                    .draw_series(LineSeries::new(l.points.iter().copied(), style))
                    .map_err(e)?
                    .label(&l.label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                    });
                if l.markers {
                    chart
                        .draw_series(l.points.iter().map(|&p| Circle::new(p, 4, color.filled())))
                        .map_err(e)?;
                }
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 16))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(e)?;
        }
        Ok(())
    }
}

/// Desired and obtained discrete poles on the unit circle.
pub struct PoleMap {
    /// The figure's title.
    pub title: String,
    /// The desired poles (re, im).
    pub desired: Vec<(f64, f64)>,
    /// The obtained poles (re, im).
    pub obtained: Vec<(f64, f64)>,
    /// The legend's text for the obtained poles.
    pub obtained_label: String,
}

impl Figure for PoleMap {
    fn size(&self) -> (u32, u32) {
        (800, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(&self.title, ("sans-serif", 24)).map_err(e)?;
        // Square axes that hold the unit circle and every pole.
        let reach = self
            .desired
            .iter()
            .chain(&self.obtained)
            .map(|p| p.0.abs().max(p.1.abs()))
            .fold(1.0_f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(-reach..reach, -reach..reach)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("Re z")
            .y_desc("Im z")
            .axis_desc_style(("sans-serif", 18))
            .label_style(("sans-serif", 15))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let circle: Vec<(f64, f64)> = (0..=360)
            .map(|d| {
                let a = (d as f64).to_radians();
                (a.cos(), a.sin())
            })
            .collect();
        chart
            .draw_series(LineSeries::new(circle, BLACK.stroke_width(1)))
            .map_err(e)?
            .label("unit circle |z| = 1")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK));
        let blue = RGBColor(31, 119, 180);
        let red = RGBColor(214, 39, 40);
        chart
            .draw_series(
                self.desired
                    .iter()
                    .map(|&p| Cross::new(p, 9, blue.stroke_width(3))),
            )
            .map_err(e)?
            .label("desired poles")
            .legend(move |(x, y)| Cross::new((x + 12, y), 7, blue.stroke_width(3)));
        chart
            .draw_series(
                self.obtained
                    .iter()
                    .map(|&p| Circle::new(p, 7, red.stroke_width(3))),
            )
            .map_err(e)?
            .label(&self.obtained_label)
            .legend(move |(x, y)| Circle::new((x + 12, y), 6, red.stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        Ok(())
    }
}

/// The colours of the figures (matplotlib's first four).
pub const BLUE: RGBColor = RGBColor(31, 119, 180);
/// Orange.
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
/// Green.
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
/// Red.
pub const RED: RGBColor = RGBColor(214, 39, 40);
