//! Figures for the scenarios: panels of line, step and marker series drawn to SVG (plotters),
//! each with the CSV table of exactly the signals it plots.

use super::ScenarioError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::io::Write;
use std::path::Path;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Line,
    /// Dashed: references, thresholds, baselines.
    Dashed,
    /// A piecewise-constant signal (0/1 flags): drawn as steps, every change kept.
    Step,
    /// A line through marked points (study results).
    Markers,
    /// Marked points, unconnected (snapshots).
    Points,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    /// Index into the palette; series that mean the same thing across panels share a colour.
    pub color: usize,
}

impl Series {
    pub fn new(label: impl Into<String>, style: Style, color: usize) -> Self {
        Self {
            label: label.into(),
            points: Vec::new(),
            style,
            color,
        }
    }

    pub fn with_points(mut self, points: Vec<(f64, f64)>) -> Self {
        self.points = points;
        self
    }

    pub fn push(&mut self, x: f64, y: f64) {
        self.points.push((x, y));
    }
}

#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed y range; otherwise the data's, padded.
    pub y_range: Option<(f64, f64)>,
    /// Same scale on both axes (trajectories in the plane).
    pub equal_aspect: bool,
}

impl Panel {
    pub fn new(title: impl Into<String>, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            ..Self::default()
        }
    }

    pub fn series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    pub fn equal_aspect(mut self) -> Self {
        self.equal_aspect = true;
        self
    }
}

/// A titled grid of panels.
#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub columns: usize,
    /// Size of one panel, px.
    pub panel_size: (u32, u32),
}

/// Tableau-10: distinguishable, and legible when printed in grey.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Plotted points per series at most: a browser stays responsive and the trace is unchanged
/// at any size the SVG is shown.
const MAX_POINTS: usize = 2500;

const TITLE_FONT: u32 = 22;
const CAPTION_FONT: u32 = 17;
const LABEL_FONT: u32 = 14;
const X_LABEL_AREA: u32 = 48;
const Y_LABEL_AREA: u32 = 72;
const MARGIN: u32 = 12;

impl Figure {
    pub fn new(title: impl Into<String>, columns: usize) -> Self {
        Self {
            title: title.into(),
            panels: Vec::new(),
            columns,
            panel_size: (640, 360),
        }
    }

    pub fn panel(mut self, p: Panel) -> Self {
        self.panels.push(p);
        self
    }

    pub fn panel_size(mut self, w: u32, h: u32) -> Self {
        self.panel_size = (w, h);
        self
    }

    pub fn write_svg(&self, path: &Path) -> Result<(), ScenarioError> {
        let columns = self.columns.clamp(1, self.panels.len().max(1));
        let rows = self.panels.len().div_ceil(columns).max(1);
        let (pw, ph) = self.panel_size;
        let size = (pw * columns as u32, ph * rows as u32 + TITLE_FONT * 2);
        let root = SVGBackend::new(path, size).into_drawing_area();
        let err = |e: &dyn std::fmt::Display| ScenarioError::Plot {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let body = root
            .titled(
                &self.title,
                ("sans-serif", TITLE_FONT).into_font().color(&BLACK),
            )
            .map_err(|e| err(&e))?;
        let areas = body.split_evenly((rows, columns));
        for (area, panel) in areas.iter().zip(&self.panels) {
            draw_panel(area, panel).map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))
    }
}

type DrawResult<'a> =
    Result<(), DrawingAreaErrorKind<<SVGBackend<'a> as DrawingBackend>::ErrorType>>;

fn draw_panel<'a>(area: &DrawingArea<SVGBackend<'a>, Shift>, panel: &Panel) -> DrawResult<'a> {
    let labelled: Vec<&Series> = panel
        .series
        .iter()
        .filter(|s| !s.label.is_empty())
        .collect();
    // The legend gets a column of its own, so that it never hides data.
    let (plot, legend) = if labelled.is_empty() {
        (area.clone(), None)
    } else {
        let longest = labelled
            .iter()
            .map(|s| s.label.chars().count())
            .max()
            .unwrap_or(0);
        let width = (longest as i32 * 7 + 44).clamp(100, 260);
        let (w, _) = area.dim_in_pixel();
        let (p, l) = area.split_horizontally(w as i32 - width);
        (p, Some(l))
    };
    let (xr, yr) = ranges(&plot, panel);
    let mut chart = ChartBuilder::on(&plot)
        .caption(&panel.title, ("sans-serif", CAPTION_FONT))
        .margin(MARGIN)
        .margin_right(2 * MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)?;
    let (x_fmt, y_fmt) = (tick_format(xr.1 - xr.0), tick_format(yr.1 - yr.0));
    chart
        .configure_mesh()
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", LABEL_FONT + 1))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(212, 212, 212))
        .draw()?;
    for s in &panel.series {
        let c = color(s.color);
        let pts = decimate(&s.points, s.style);
        let style = c.stroke_width(2);
        match s.style {
            Style::Line => {
                chart.draw_series(LineSeries::new(pts, style))?;
            }
            Style::Step => {
                chart.draw_series(LineSeries::new(steps(&pts), style))?;
            }
            Style::Dashed => {
                chart.draw_series(DashedLineSeries::new(pts, 8, 5, style))?;
            }
            Style::Markers => {
                chart.draw_series(LineSeries::new(pts.clone(), style))?;
                chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, c.filled())))?;
            }
            Style::Points => {
                chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 5, c.filled())))?;
            }
        }
    }
    if let Some(legend) = legend {
        draw_legend(&legend, &labelled)?;
    }
    Ok(())
}

/// Tick labels with as many decimals as the axis span needs, and never "-0".
fn tick_format(span: f64) -> impl Fn(&f64) -> String {
    let decimals = (-(span / 20.0).log10().floor()).clamp(0.0, 8.0) as usize;
    move |v: &f64| {
        let s = format!("{v:.decimals$}");
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            s.trim_start_matches('-').to_string()
        } else {
            s
        }
    }
}

/// One line per labelled series: a sample of its stroke, then its label.
fn draw_legend<'a>(
    area: &DrawingArea<SVGBackend<'a>, Shift>,
    series: &[&Series],
) -> DrawResult<'a> {
    let top = (CAPTION_FONT * 2 + MARGIN) as i32;
    let font = ("sans-serif", LABEL_FONT).into_font().color(&BLACK);
    for (i, s) in series.iter().enumerate() {
        let y = top + i as i32 * (LABEL_FONT as i32 + 8);
        let c = color(s.color);
        let style = c.stroke_width(2);
        match s.style {
            Style::Dashed => {
                area.draw(&PathElement::new(vec![(0, y), (9, y)], style))?;
                area.draw(&PathElement::new(vec![(14, y), (24, y)], style))?;
            }
            Style::Points => area.draw(&Circle::new((12, y), 5, c.filled()))?,
            Style::Markers => {
                area.draw(&PathElement::new(vec![(0, y), (24, y)], style))?;
                area.draw(&Circle::new((12, y), 4, c.filled()))?;
            }
            Style::Line | Style::Step => {
                area.draw(&PathElement::new(vec![(0, y), (24, y)], style))?
            }
        }
        area.draw(&Text::new(
            s.label.clone(),
            (32, y - LABEL_FONT as i32 / 2 - 1),
            font.clone(),
        ))?;
    }
    Ok(())
}

/// Data ranges, padded; with equal aspect the shorter side grows to match the plot area.
fn ranges<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> ((f64, f64), (f64, f64)) {
    let all = || panel.series.iter().flat_map(|s| s.points.iter());
    let bounds = |f: fn(&(f64, f64)) -> f64| {
        all()
            .map(f)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    };
    let pad = |(lo, hi): (f64, f64), frac: f64| {
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let span = (hi - lo).max(1e-9 * hi.abs().max(1.0)).max(1e-12);
        (lo - frac * span, hi + frac * span)
    };
    let mut x = pad(bounds(|p| p.0), if panel.equal_aspect { 0.05 } else { 0.0 });
    let mut y = panel.y_range.unwrap_or_else(|| pad(bounds(|p| p.1), 0.08));
    if panel.equal_aspect {
        let (w, h) = area.dim_in_pixel();
        let pw = w.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(1) as f64;
        let ph = h
            .saturating_sub(X_LABEL_AREA + 2 * MARGIN + CAPTION_FONT * 2)
            .max(1) as f64;
        let (sx, sy) = ((x.1 - x.0) / pw, (y.1 - y.0) / ph);
        if sx > sy {
            let grow = (sx * ph - (y.1 - y.0)) / 2.0;
            y = (y.0 - grow, y.1 + grow);
        } else {
            let grow = (sy * pw - (x.1 - x.0)) / 2.0;
            x = (x.0 - grow, x.1 + grow);
        }
    }
    (x, y)
}

/// At most [`MAX_POINTS`] by stride; a step series keeps every point where its value changes.
fn decimate(points: &[(f64, f64)], style: Style) -> Vec<(f64, f64)> {
    let points: Vec<_> = points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let stride = points.len().div_ceil(MAX_POINTS).max(1);
    if stride == 1 {
        return points;
    }
    let last = points.len() - 1;
    points
        .iter()
        .enumerate()
        .filter(|&(i, p)| {
            i % stride == 0
                || i == last
                || (style == Style::Step && (i == 0 || points[i - 1].1 != p.1))
                || (style == Style::Step && i < last && points[i + 1].1 != p.1)
        })
        .map(|(_, p)| *p)
        .collect()
}

/// Holds each value until the next point's time.
fn steps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len() * 2);
    for w in points.windows(2) {
        out.push(w[0]);
        if w[1].1 != w[0].1 {
            out.push((w[1].0, w[0].1));
        }
    }
    out.extend(points.last());
    out
}

/// Named columns of numbers, written as CSV; optionally led by one text column (a label).
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
    label_column: Option<String>,
    labels: Vec<String>,
}

impl Table {
    pub fn new<S: Into<String>>(columns: impl IntoIterator<Item = S>) -> Self {
        Self {
            columns: columns.into_iter().map(Into::into).collect(),
            ..Self::default()
        }
    }

    /// A table whose rows start with a text label in a column named `label`.
    pub fn labelled<S: Into<String>>(label: &str, columns: impl IntoIterator<Item = S>) -> Self {
        Self {
            label_column: Some(label.into()),
            ..Self::new(columns)
        }
    }

    pub fn push(&mut self, row: Vec<f64>) {
        debug_assert!(
            self.label_column.is_none(),
            "a labelled table takes push_labelled"
        );
        debug_assert_eq!(row.len(), self.columns.len());
        self.rows.push(row);
    }

    pub fn push_labelled(&mut self, label: &str, row: Vec<f64>) {
        debug_assert!(self.label_column.is_some());
        debug_assert_eq!(row.len(), self.columns.len());
        self.labels.push(label.into());
        self.rows.push(row);
    }

    pub fn write_csv(&self, path: &Path) -> Result<(), ScenarioError> {
        let err = ScenarioError::writing(path);
        let file = std::fs::File::create(path).map_err(&err)?;
        let mut out = std::io::BufWriter::new(file);
        let mut header: Vec<&str> = self.label_column.iter().map(String::as_str).collect();
        header.extend(self.columns.iter().map(String::as_str));
        writeln!(out, "{}", header.join(",")).map_err(&err)?;
        for (k, row) in self.rows.iter().enumerate() {
            let mut line: Vec<String> = self.labels.get(k).cloned().into_iter().collect();
            line.extend(row.iter().map(|v| format_number(*v)));
            writeln!(out, "{}", line.join(",")).map_err(&err)?;
        }
        out.flush().map_err(&err)
    }
}

/// Shortest text that reads back to the same number; empty for a missing value (NaN).
fn format_number(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        v.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_every_change_of_a_step_series() {
        let pts: Vec<_> = (0..20_000)
            .map(|i| (i as f64, if (7001..7003).contains(&i) { 1.0 } else { 0.0 }))
            .collect();
        let d = decimate(&pts, Style::Step);
        assert!(d.len() < 2 * MAX_POINTS);
        assert!(d.contains(&(7001.0, 1.0)) && d.contains(&(7002.0, 1.0)));
        assert!(d.contains(&(7000.0, 0.0)) && d.contains(&(7003.0, 0.0)));
        assert_eq!(d.last(), Some(&(19_999.0, 0.0)));
        let line = decimate(&pts, Style::Line);
        assert!(line.len() <= MAX_POINTS + 1);
    }

    #[test]
    fn tick_labels_fit_the_span() {
        let f = tick_format(100.0);
        assert_eq!((f(&10.0), f(&-0.0)), ("10".to_string(), "0".to_string()));
        let f = tick_format(2.0);
        assert_eq!(
            (f(&0.5), f(&-0.04), f(&1.0)),
            ("0.5".into(), "0.0".into(), "1.0".into())
        );
        let f = tick_format(0.04);
        assert_eq!(f(&0.015), "0.015");
    }

    #[test]
    fn steps_hold_until_the_next_time() {
        let s = steps(&[(0.0, 0.0), (1.0, 1.0), (2.0, 1.0), (3.0, 0.0)]);
        assert_eq!(
            s,
            vec![
                (0.0, 0.0),
                (1.0, 0.0),
                (1.0, 1.0),
                (2.0, 1.0),
                (3.0, 1.0),
                (3.0, 0.0)
            ]
        );
    }

    #[test]
    fn svg_has_title_labels_and_legend() {
        let dir = std::env::temp_dir().join(format!("ugv-fdi-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.svg");
        let s = Series::new("sine", Style::Line, 0).with_points(
            (0..100)
                .map(|i| (i as f64, (i as f64 / 10.0).sin()))
                .collect(),
        );
        Figure::new("A figure", 1)
            .panel(Panel::new("a panel", "time t (s)", "value (m)").series(s))
            .write_svg(&path)
            .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        for needle in [
            "A figure",
            "a panel",
            "time t (s)",
            "value (m)",
            "sine",
            "<polyline",
        ] {
            assert!(text.contains(needle), "{needle} missing");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
