//! PNG charts (line, grouped bar, heat map) so that a run's results can be
//! judged at a glance without opening a CSV.
//!
//! Rendering uses plotters' bitmap backend. There are no system fonts on the
//! machines this runs on, so the DejaVu Sans font embedded by the `dejavu`
//! crate is registered with plotters (once per process) before any text is
//! drawn. Every file is written atomically: the chart is rendered to a
//! temporary `*.tmp.png` sibling and renamed onto the target, so a reader
//! never sees a half-written image.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};

use plotters::chart::{DualCoordChartContext, SeriesAnno};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The coordinate pair used by [`LineChart`] (primary and secondary).
type XY = Cartesian2d<RangedCoordf64, RangedCoordf64>;

/// Font family name under which DejaVu Sans is registered with plotters.
const FONT: &str = "sans-serif";
/// Smallest accepted image side, below which plotters' layout degenerates.
const MIN_SIDE: u32 = 200;
/// Largest accepted image side, to keep a typo from allocating gigabytes.
const MAX_SIDE: u32 = 10_000;

/// Series colours (Tableau 10), picked by series index so that the same
/// quantity keeps its colour across runs.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Marker colours: dark, so markers stand out against the series palette.
const MARKER_PALETTE: [RGBColor; 4] = [
    RGBColor(0, 0, 0),
    RGBColor(160, 0, 0),
    RGBColor(0, 0, 150),
    RGBColor(0, 110, 0),
];

/// Guide colours: muted, guides are references and not data.
const GUIDE_PALETTE: [RGBColor; 4] = [
    RGBColor(80, 80, 80),
    RGBColor(170, 0, 120),
    RGBColor(0, 120, 120),
    RGBColor(190, 95, 0),
];

/// Viridis control points at equal spacing (matplotlib's perceptually
/// uniform map), interpolated linearly by [`viridis`].
const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (72, 40, 120),
    (62, 74, 137),
    (49, 104, 142),
    (38, 130, 142),
    (31, 158, 137),
    (53, 183, 121),
    (109, 205, 89),
    (253, 231, 37),
];

/// Colour for heat-map cells that hold NaN/inf, so missing data is visible.
const MISSING: RGBColor = RGBColor(210, 210, 210);

/// Why a chart could not be rendered, with the file it was meant for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotError {
    /// The PNG that was to be written.
    pub path: PathBuf,
    /// What went wrong.
    pub message: String,
}

impl PlotError {
    fn new(path: &Path, message: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

impl fmt::Display for PlotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cannot write plot {}: {}",
            self.path.display(),
            self.message
        )
    }
}

impl std::error::Error for PlotError {}

/// How a [`Series`] is drawn: lines for dense curves, points for sparse or
/// scattered samples, both when the individual samples matter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SeriesStyle {
    /// Connected line; breaks where a point is NaN/inf.
    #[default]
    Line,
    /// Unconnected dots.
    Points,
    /// Line with a dot on every sample.
    LineAndPoints,
}

/// One labelled curve of a [`LineChart`]. Its colour comes from a fixed
/// palette by its index, so callers need not pick colours.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// `(x, y)` samples; non-finite ones are skipped.
    pub points: Vec<(f64, f64)>,
    /// Line, points or both.
    pub style: SeriesStyle,
}

impl Series {
    /// Convenience constructor.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, style: SeriesStyle) -> Self {
        Self {
            label: label.into(),
            points,
            style,
        }
    }
}

/// A single labelled point drawn as a distinct symbol, for values worth
/// singling out (e.g. "experimental yield" against "simulated yield").
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Marker {
    /// Legend text, also written next to the symbol.
    pub label: String,
    /// Abscissa in data units.
    pub x: f64,
    /// Ordinate in data units (primary axis).
    pub y: f64,
}

/// A reference line that is not data, e.g. the elastic line of slope E.
#[derive(Debug, Clone, PartialEq)]
pub enum GuideKind {
    /// `y = value` across the whole chart.
    Horizontal(f64),
    /// `x = value` across the whole chart.
    Vertical(f64),
    /// `y = slope * x + intercept` for `x` in `x_range`. Sloped guides never
    /// widen the axes (a long elastic line would squash the data); they are
    /// clipped to the plotted box unless the chart holds nothing else.
    Line {
        /// dy/dx in data units.
        slope: f64,
        /// y at x = 0.
        intercept: f64,
        /// First and last x of the segment.
        x_range: (f64, f64),
    },
}

/// A labelled dashed reference line on the primary axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Guide {
    /// Legend text.
    pub label: String,
    /// Where the line goes.
    pub kind: GuideKind,
}

/// Series drawn against a right-hand y axis, for a second quantity with its
/// own units beside the first (e.g. yielded contacts beside stress).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SecondaryAxis {
    /// Right-hand axis title.
    pub y_label: String,
    /// Series plotted against the right-hand axis (legend marks them).
    pub series: Vec<Series>,
}

/// An x-y chart with curves, markers, guides and an optional second y axis.
/// Axis ranges follow the data, so callers only supply the numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    /// Caption above the chart.
    pub title: String,
    /// x axis title (include units).
    pub x_label: String,
    /// Left y axis title (include units).
    pub y_label: String,
    /// Curves on the primary axes.
    pub series: Vec<Series>,
    /// Highlighted single points on the primary axes.
    pub markers: Vec<Marker>,
    /// Reference lines on the primary axes.
    pub guides: Vec<Guide>,
    /// Optional right-hand axis with its own series.
    pub secondary: Option<SecondaryAxis>,
    /// Logarithmic x axis (for quantities spanning decades, such as wall time); values
    /// at or below zero are not drawn.
    pub log_x: bool,
    /// Logarithmic primary y axis.
    pub log_y: bool,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl LineChart {
    /// An empty 1000x700 chart; fill the public fields, then render.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            markers: Vec::new(),
            guides: Vec::new(),
            secondary: None,
            log_x: false,
            log_y: false,
            width: 1000,
            height: 700,
        }
    }

    /// Renders the chart to a PNG at `path` (atomically replaced).
    pub fn render_png(&self, path: &Path) -> Result<(), PlotError> {
        check_size(path, self.width, self.height)?;
        let logged = self.in_log_units();
        render_atomically(path, (self.width, self.height), |root| {
            logged.draw(root).map_err(|e| PlotError::new(path, e))
        })
    }

    /// The chart with the log axes' data replaced by its base-10 logarithm (the tick
    /// labels turn it back), so one linear drawing routine serves both.
    fn in_log_units(&self) -> LineChart {
        let mut c = self.clone();
        let lg = |v: f64| if v > 0.0 { v.log10() } else { f64::NAN };
        let (lx, ly) = (self.log_x, self.log_y);
        let tx = move |v: f64| if lx { lg(v) } else { v };
        let ty = move |v: f64| if ly { lg(v) } else { v };
        for s in &mut c.series {
            for p in &mut s.points {
                *p = (tx(p.0), ty(p.1));
            }
        }
        if let Some(sec) = &mut c.secondary {
            for s in &mut sec.series {
                for p in &mut s.points {
                    p.0 = tx(p.0);
                }
            }
        }
        for m in &mut c.markers {
            (m.x, m.y) = (tx(m.x), ty(m.y));
        }
        c.guides.retain_mut(|g| match &mut g.kind {
            GuideKind::Horizontal(y) => {
                *y = ty(*y);
                true
            }
            GuideKind::Vertical(x) => {
                *x = tx(*x);
                true
            }
            // a straight line is not straight on log axes
            GuideKind::Line { .. } => !(lx || ly),
        });
        c
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let secondary = self.secondary.as_ref();
        let sec_series: &[Series] = secondary.map_or(&[], |s| &s.series);

        // Axis ranges: series, markers and axis-parallel guides count.
        let mut xs = Extent::default();
        let mut ys = Extent::default();
        let mut y2s = Extent::default();
        for s in &self.series {
            for &(x, y) in &s.points {
                if x.is_finite() && y.is_finite() {
                    xs.add(x);
                    ys.add(y);
                }
            }
        }
        for s in sec_series {
            for &(x, y) in &s.points {
                if x.is_finite() && y.is_finite() {
                    xs.add(x);
                    y2s.add(y);
                }
            }
        }
        for m in &self.markers {
            if m.x.is_finite() && m.y.is_finite() {
                xs.add(m.x);
                ys.add(m.y);
            }
        }
        for g in &self.guides {
            match g.kind {
                GuideKind::Horizontal(y) => ys.add(y),
                GuideKind::Vertical(x) => xs.add(x),
                GuideKind::Line { .. } => {}
            }
        }
        // Sloped guides only shape the axes when nothing else does.
        if xs.is_empty() || ys.is_empty() {
            for g in &self.guides {
                if let Some(((x0, y0), (x1, y1))) = guide_segment(&g.kind) {
                    let fill_x = xs.is_empty();
                    let fill_y = ys.is_empty();
                    if fill_x {
                        xs.add(x0);
                        xs.add(x1);
                    }
                    if fill_y {
                        ys.add(y0);
                        ys.add(y1);
                    }
                }
            }
        }
        let xr = xs.range();
        let yr = ys.range();
        let y2r = y2s.range();

        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut builder = ChartBuilder::on(root);
        builder
            .caption(&self.title, (FONT, 26))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(90);
        if secondary.is_some() {
            builder.right_y_label_area_size(90);
        }
        let mut chart = builder
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(|e| e.to_string())?
            .set_secondary_coord(xr.0..xr.1, y2r.0..y2r.1);

        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 19))
            .x_label_formatter(&|v| axis_tick(*v, self.log_x))
            .y_label_formatter(&|v| axis_tick(*v, self.log_y))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(200, 200, 200))
            .draw()
            .map_err(|e| e.to_string())?;
        if let Some(sec) = secondary {
            chart
                .configure_secondary_axes()
                .y_desc(&sec.y_label)
                .label_style((FONT, 15))
                .axis_desc_style((FONT, 19))
                .y_label_formatter(&|v| tick_label(*v))
                .draw()
                .map_err(|e| e.to_string())?;
        }

        let mut legend_entries = 0usize;

        // Guides first, so data is drawn over them.
        for (i, g) in self.guides.iter().enumerate() {
            let colour = GUIDE_PALETTE[i % GUIDE_PALETTE.len()];
            let style = colour.stroke_width(2);
            let seg = match g.kind {
                GuideKind::Horizontal(y) if y.is_finite() => Some(((xr.0, y), (xr.1, y))),
                GuideKind::Vertical(x) if x.is_finite() => Some(((x, yr.0), (x, yr.1))),
                GuideKind::Line { .. } => {
                    guide_segment(&g.kind).and_then(|(a, b)| clip_segment(a, b, xr, yr))
                }
                _ => None,
            };
            let elements = seg.map(|(a, b)| DashedPathElement::new(vec![a, b], 10, 6, style));
            chart
                .draw_series(elements)
                .map_err(|e| e.to_string())?
                .label(&g.label)
                .legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 20, y)], 6, 3, style)
                });
            legend_entries += 1;
        }

        for (i, s) in self.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let anno = draw_series_primary(&mut chart, s, colour)?;
            anno.label(&s.label);
            legend_entries += 1;
        }
        for (j, s) in sec_series.iter().enumerate() {
            let colour = PALETTE[(self.series.len() + j) % PALETTE.len()];
            let anno = draw_series_secondary(&mut chart, s, colour)?;
            anno.label(format!("{} (right axis)", s.label));
            legend_entries += 1;
        }

        for (i, m) in self.markers.iter().enumerate() {
            let colour = MARKER_PALETTE[i % MARKER_PALETTE.len()];
            let shape = marker_shape(i);
            let point = (m.x.is_finite() && m.y.is_finite()).then_some((m.x, m.y));
            let label = m.label.clone();
            let shape_for_point = shape.clone();
            let font = (FONT, 15).into_font().color(&colour);
            // A translucent box behind the text keeps it readable over lines.
            let (tw, th) = chart
                .plotting_area()
                .estimate_text_size(&label, &font)
                .map_err(|e| e.to_string())?;
            let (tw, th) = (tw as i32, th as i32);
            chart
                .draw_series(point.map(|p| {
                    EmptyElement::at(p)
                        + Rectangle::new([(9, -22), (15 + tw, -20 + th)], WHITE.mix(0.8).filled())
                        + Polygon::new(shape_for_point.clone(), colour.filled())
                        + PathElement::new(closed(&shape_for_point), WHITE.stroke_width(1))
                        + Text::new(label.clone(), (12, -20), font.clone())
                }))
                .map_err(|e| e.to_string())?
                .label(&m.label)
                .legend(move |(x, y)| {
                    let small: Vec<(i32, i32)> =
                        shape.iter().map(|&(a, b)| (a * 2 / 3, b * 2 / 3)).collect();
                    EmptyElement::at((x + 10, y)) + Polygon::new(small, colour.filled())
                });
            legend_entries += 1;
        }

        if legend_entries > 0 {
            let position = legend_corner(&self.series, sec_series, &self.markers, xr, yr, y2r);
            chart
                .configure_series_labels()
                .position(position)
                .margin(12)
                .label_font((FONT, 16))
                .background_style(WHITE.mix(0.9))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())
    }
}

/// Draws one primary series; returns its legend annotation.
fn draw_series_primary<'a, 'b, DB: DrawingBackend + 'a>(
    chart: &'b mut DualCoordChartContext<'a, DB, XY, XY>,
    s: &Series,
    colour: RGBColor,
) -> Result<&'b mut SeriesAnno<'a, DB>, String> {
    let line = colour.stroke_width(2);
    let runs = finite_runs(&s.points);
    let dots: Vec<(f64, f64)> = runs.iter().flatten().copied().collect();
    let anno = match s.style {
        SeriesStyle::Line => chart
            .draw_series(runs.into_iter().map(|r| PathElement::new(r, line)))
            .map_err(|e| e.to_string())?
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], line)),
        SeriesStyle::Points => chart
            .draw_series(dots.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| e.to_string())?
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled())),
        SeriesStyle::LineAndPoints => {
            chart
                .draw_series(dots.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(runs.into_iter().map(|r| PathElement::new(r, line)))
                .map_err(|e| e.to_string())?
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (20, 0)], line)
                        + Circle::new((10, 0), 4, colour.filled())
                })
        }
    };
    Ok(anno)
}

/// Draws one right-axis series; returns its legend annotation.
fn draw_series_secondary<'a, 'b, DB: DrawingBackend + 'a>(
    chart: &'b mut DualCoordChartContext<'a, DB, XY, XY>,
    s: &Series,
    colour: RGBColor,
) -> Result<&'b mut SeriesAnno<'a, DB>, String> {
    let line = colour.stroke_width(2);
    let runs = finite_runs(&s.points);
    let dots: Vec<(f64, f64)> = runs.iter().flatten().copied().collect();
    let anno = match s.style {
        SeriesStyle::Line => chart
            .draw_secondary_series(runs.into_iter().map(|r| PathElement::new(r, line)))
            .map_err(|e| e.to_string())?
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], line)),
        SeriesStyle::Points => chart
            .draw_secondary_series(dots.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| e.to_string())?
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled())),
        SeriesStyle::LineAndPoints => {
            chart
                .draw_secondary_series(dots.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| e.to_string())?;
            chart
                .draw_secondary_series(runs.into_iter().map(|r| PathElement::new(r, line)))
                .map_err(|e| e.to_string())?
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (20, 0)], line)
                        + Circle::new((10, 0), 4, colour.filled())
                })
        }
    };
    Ok(anno)
}

/// Grouped bars: one cluster per category, one bar per group in each
/// cluster (e.g. contact counts per angle bin before and after loading).
#[derive(Debug, Clone, PartialEq)]
pub struct BarChart {
    /// Caption above the chart.
    pub title: String,
    /// x axis title.
    pub x_label: String,
    /// y axis title.
    pub y_label: String,
    /// Category names along x, left to right.
    pub categories: Vec<String>,
    /// `(legend label, one value per category)`; NaN/inf bars are omitted.
    pub groups: Vec<(String, Vec<f64>)>,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl BarChart {
    /// An empty 1000x700 bar chart; fill the public fields, then render.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            categories: Vec::new(),
            groups: Vec::new(),
            width: 1000,
            height: 700,
        }
    }

    /// Renders the chart to a PNG at `path` (atomically replaced). A group
    /// whose value count differs from the category count is an error.
    pub fn render_png(&self, path: &Path) -> Result<(), PlotError> {
        check_size(path, self.width, self.height)?;
        for (label, values) in &self.groups {
            if values.len() != self.categories.len() {
                return Err(PlotError::new(
                    path,
                    format!(
                        "bar group {label:?} has {} values for {} categories",
                        values.len(),
                        self.categories.len()
                    ),
                ));
            }
        }
        render_atomically(path, (self.width, self.height), |root| {
            self.draw(root).map_err(|e| PlotError::new(path, e))
        })
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let n = self.categories.len();
        let g = self.groups.len();
        let mut lo = 0.0f64;
        let mut hi = 0.0f64;
        for (_, values) in &self.groups {
            for &v in values.iter().filter(|v| v.is_finite()) {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        if lo == hi {
            hi = 1.0;
        }
        // Headroom for the value labels above the bars.
        let span = hi - lo;
        let yr = (
            if lo < 0.0 { lo - 0.08 * span } else { 0.0 },
            hi + 0.1 * span,
        );

        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FONT, 26))
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(90)
            .build_cartesian_2d(CategoryAxis { n: n.max(1) }, yr.0..yr.1)
            .map_err(|e| e.to_string())?;
        let categories = &self.categories;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 19))
            .x_label_formatter(&|v| {
                let i = (*v - 0.5).round();
                if i >= 0.0 && (i as usize) < categories.len() {
                    categories[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| tick_label(*v))
            .bold_line_style(RGBColor(215, 215, 215))
            .light_line_style(RGBColor(240, 240, 240))
            .draw()
            .map_err(|e| e.to_string())?;

        let cluster = 0.8;
        let width = if g > 0 { cluster / g as f64 } else { cluster };
        let show_values = n * g <= 48;
        for (j, (label, values)) in self.groups.iter().enumerate() {
            let colour = PALETTE[j % PALETTE.len()];
            let bars: Vec<(f64, f64, f64)> = values
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(i, &v)| {
                    let x0 = i as f64 + (1.0 - cluster) / 2.0 + j as f64 * width;
                    (x0, x0 + width, v)
                })
                .collect();
            chart
                .draw_series(bars.iter().map(|&(x0, x1, v)| {
                    Rectangle::new([(x0, v.max(0.0)), (x1, v.min(0.0))], colour.filled())
                }))
                .map_err(|e| e.to_string())?
                .label(label)
                .legend(move |(x, y)| {
                    Rectangle::new([(x + 2, y - 6), (x + 18, y + 6)], colour.filled())
                });
            chart
                .draw_series(bars.iter().map(|&(x0, x1, v)| {
                    Rectangle::new(
                        [(x0, v.max(0.0)), (x1, v.min(0.0))],
                        BLACK.mix(0.6).stroke_width(1),
                    )
                }))
                .map_err(|e| e.to_string())?;
            if show_values {
                let font = (FONT, 13)
                    .into_font()
                    .color(&BLACK)
                    .pos(Pos::new(HPos::Center, VPos::Bottom));
                chart
                    .draw_series(bars.iter().map(|&(x0, x1, v)| {
                        let anchor = if v >= 0.0 { v } else { 0.0 };
                        Text::new(value_label(v), ((x0 + x1) / 2.0, anchor), font.clone())
                    }))
                    .map_err(|e| e.to_string())?;
            }
        }
        if g > 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .margin(12)
                .label_font((FONT, 16))
                .background_style(WHITE.mix(0.9))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())
    }
}

/// A grid of coloured cells with a colour bar, e.g. a contact-normal rose
/// binned by azimuth and cos(polar angle). Colours follow a viridis-like
/// perceptual map so equal value steps look like equal colour steps.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatMap {
    /// Caption above the chart.
    pub title: String,
    /// x axis title.
    pub x_label: String,
    /// y axis title.
    pub y_label: String,
    /// Column boundaries, strictly increasing (columns + 1 entries).
    pub x_edges: Vec<f64>,
    /// Row boundaries, strictly increasing (rows + 1 entries).
    pub y_edges: Vec<f64>,
    /// Cell values as `values[row = y][col = x]`; NaN/inf cells are grey.
    pub values: Vec<Vec<f64>>,
    /// Colour bar title (what a cell's value means).
    pub colour_label: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl HeatMap {
    /// An empty 1000x700 heat map; fill edges and values, then render.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_edges: Vec::new(),
            y_edges: Vec::new(),
            values: Vec::new(),
            colour_label: String::new(),
            width: 1000,
            height: 700,
        }
    }

    /// Renders the heat map to a PNG at `path` (atomically replaced).
    /// Edges must be finite and strictly increasing and `values` must be
    /// `(y_edges.len() - 1) x (x_edges.len() - 1)`; no cells renders axes only.
    pub fn render_png(&self, path: &Path) -> Result<(), PlotError> {
        check_size(path, self.width, self.height)?;
        self.validate().map_err(|m| PlotError::new(path, m))?;
        render_atomically(path, (self.width, self.height), |root| {
            self.draw(root).map_err(|e| PlotError::new(path, e))
        })
    }

    fn validate(&self) -> Result<(), String> {
        if self.values.is_empty() && self.x_edges.len() < 2 && self.y_edges.len() < 2 {
            return Ok(());
        }
        for (name, edges) in [("x_edges", &self.x_edges), ("y_edges", &self.y_edges)] {
            if edges.len() < 2 {
                return Err(format!(
                    "{name} needs at least 2 entries, has {}",
                    edges.len()
                ));
            }
            if edges.iter().any(|e| !e.is_finite()) || edges.windows(2).any(|w| w[1] <= w[0]) {
                return Err(format!("{name} must be finite and strictly increasing"));
            }
        }
        let rows = self.y_edges.len() - 1;
        let cols = self.x_edges.len() - 1;
        if self.values.len() != rows {
            return Err(format!(
                "values has {} rows, y_edges imply {rows}",
                self.values.len()
            ));
        }
        if let Some((r, row)) = self
            .values
            .iter()
            .enumerate()
            .find(|(_, row)| row.len() != cols)
        {
            return Err(format!(
                "values row {r} has {} columns, x_edges imply {cols}",
                row.len()
            ));
        }
        Ok(())
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let has_cells = self.x_edges.len() >= 2 && self.y_edges.len() >= 2;
        let (xr, yr) = if has_cells {
            (
                (self.x_edges[0], self.x_edges[self.x_edges.len() - 1]),
                (self.y_edges[0], self.y_edges[self.y_edges.len() - 1]),
            )
        } else {
            ((0.0, 1.0), (0.0, 1.0))
        };
        let mut vs = Extent::default();
        for &v in self.values.iter().flatten() {
            if v.is_finite() {
                vs.add(v);
            }
        }
        let (vmin, vmax) = match vs.bounds() {
            Some((a, b)) if a < b => (a, b),
            Some((a, _)) => (a - 0.5 * a.abs().max(1.0), a + 0.5 * a.abs().max(1.0)),
            None => (0.0, 1.0),
        };

        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let body = root
            .margin(12, 0, 0, 0)
            .titled(&self.title, (FONT, 26))
            .map_err(|e| e.to_string())?;
        let bar_width = 160u32.min(self.width / 4);
        let split = body.dim_in_pixel().0.saturating_sub(bar_width);
        let (main, side) = body.split_horizontally(split);
        let (top, bottom, label_h) = (15, 15, 60);

        let mut chart = ChartBuilder::on(&main)
            .margin_top(top)
            .margin_bottom(bottom)
            .margin_left(20)
            .margin_right(10)
            .x_label_area_size(label_h)
            .y_label_area_size(90)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .set_all_tick_mark_size(6)
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 19))
            .x_label_formatter(&|v| tick_label(*v))
            .y_label_formatter(&|v| tick_label(*v))
            .draw()
            .map_err(|e| e.to_string())?;
        let mut cells = Vec::new();
        for (r, row) in self.values.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                let colour = if v.is_finite() {
                    viridis((v - vmin) / (vmax - vmin))
                } else {
                    MISSING
                };
                let corners = [
                    (self.x_edges[c], self.y_edges[r]),
                    (self.x_edges[c + 1], self.y_edges[r + 1]),
                ];
                cells.push(Rectangle::new(corners, colour.filled()));
            }
        }
        chart.draw_series(cells).map_err(|e| e.to_string())?;

        // Colour bar: its own chart so it gets a real labelled axis.
        let mut bar = ChartBuilder::on(&side)
            .margin_top(top)
            .margin_bottom(bottom)
            .margin_left(10)
            .margin_right(10)
            .x_label_area_size(label_h)
            .right_y_label_area_size(95)
            .build_cartesian_2d(0.0..1.0, vmin..vmax)
            .map_err(|e| e.to_string())?;
        bar.configure_mesh()
            .disable_mesh()
            .set_all_tick_mark_size(6)
            .disable_x_axis()
            .y_desc(&self.colour_label)
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 19))
            .y_label_formatter(&|v| tick_label(*v))
            .draw()
            .map_err(|e| e.to_string())?;
        let steps = 128;
        bar.draw_series((0..steps).map(|k| {
            let t0 = k as f64 / steps as f64;
            let t1 = (k + 1) as f64 / steps as f64;
            let y0 = vmin + t0 * (vmax - vmin);
            let y1 = vmin + t1 * (vmax - vmin);
            Rectangle::new([(0.0, y0), (1.0, y1)], viridis((t0 + t1) / 2.0).filled())
        }))
        .map_err(|e| e.to_string())?;
        bar.draw_series(std::iter::once(Rectangle::new(
            [(0.0, vmin), (1.0, vmax)],
            BLACK.stroke_width(1),
        )))
        .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    }
}

/// Continuous x axis over `0..n` whose ticks sit at the category centres
/// `i + 0.5`, so bars can be placed at fractional offsets while the tick
/// labels name the categories (plotters' `with_key_points` cannot be
/// combined with a custom label formatter on `f64` axes).
struct CategoryAxis {
    n: usize,
}

impl Ranged for CategoryAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let t = value / self.n as f64;
        (limit.0 as f64 + t * (limit.1 - limit.0) as f64).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.max_num_points() == 0 {
            return Vec::new();
        }
        (0..self.n).map(|i| i as f64 + 0.5).collect()
    }

    fn range(&self) -> std::ops::Range<f64> {
        0.0..self.n as f64
    }
}

/// Maps `t` in [0, 1] (clamped) to the viridis colour map.
fn viridis(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let pos = t * (VIRIDIS.len() - 1) as f64;
    let i = (pos.floor() as usize).min(VIRIDIS.len() - 2);
    let f = pos - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + (q as f64 - p as f64) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Registers DejaVu Sans with plotters exactly once; later calls report the
/// outcome of the first.
fn ensure_font() -> Result<(), String> {
    static REGISTER: Once = Once::new();
    static OK: AtomicBool = AtomicBool::new(false);
    REGISTER.call_once(|| {
        let ok = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .is_ok();
        OK.store(ok, Ordering::Release);
    });
    if OK.load(Ordering::Acquire) {
        Ok(())
    } else {
        Err("embedded DejaVu Sans font could not be registered".to_string())
    }
}

fn check_size(path: &Path, width: u32, height: u32) -> Result<(), PlotError> {
    if !(MIN_SIDE..=MAX_SIDE).contains(&width) || !(MIN_SIDE..=MAX_SIDE).contains(&height) {
        return Err(PlotError::new(
            path,
            format!("image size {width}x{height} outside {MIN_SIDE}..={MAX_SIDE} pixels per side"),
        ));
    }
    Ok(())
}

/// `dir/name.png` -> `dir/name.<pid>.tmp.png`: same directory (so the rename
/// is atomic), `.png` last (the bitmap encoder picks the format from it), and
/// the pid keeps concurrent processes from clobbering each other's temp.
fn temp_path(path: &Path) -> Result<PathBuf, PlotError> {
    let name = path
        .file_name()
        .ok_or_else(|| PlotError::new(path, "path has no file name"))?;
    let stem = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(path.with_file_name(format!("{stem}.{}.tmp.png", std::process::id())))
}

/// Renders with `draw` into a temporary PNG next to `path`, then renames it
/// onto `path`; the temporary is removed on failure.
fn render_atomically<F>(path: &Path, size: (u32, u32), draw: F) -> Result<(), PlotError>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError>,
{
    ensure_font().map_err(|m| PlotError::new(path, m))?;
    let tmp = temp_path(path)?;
    let result = {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        draw(&root)
    };
    let result = result.and_then(|()| {
        std::fs::rename(&tmp, path)
            .map_err(|e| PlotError::new(path, format!("rename from {}: {e}", tmp.display())))
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Running min/max of finite values.
#[derive(Debug, Default, Clone, Copy)]
struct Extent {
    bounds: Option<(f64, f64)>,
}

impl Extent {
    fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        self.bounds = Some(match self.bounds {
            None => (v, v),
            Some((a, b)) => (a.min(v), b.max(v)),
        });
    }

    fn is_empty(&self) -> bool {
        self.bounds.is_none()
    }

    fn bounds(&self) -> Option<(f64, f64)> {
        self.bounds
    }

    /// Axis range with a 5 % margin; a single value gets a symmetric pad and
    /// no data gives 0..1, so an axis can always be drawn.
    fn range(&self) -> (f64, f64) {
        let (lo, hi) = match self.bounds {
            None => return (0.0, 1.0),
            Some((a, b)) if a == b => {
                let pad = if a == 0.0 { 1.0 } else { 0.1 * a.abs() };
                (a - pad, a + pad)
            }
            Some((a, b)) => {
                let m = 0.05 * (b - a);
                (a - m, b + m)
            }
        };
        if lo.is_finite() && hi.is_finite() && lo < hi {
            (lo, hi)
        } else {
            // Spans near f64::MAX overflow; fall back to the raw bounds.
            match self.bounds {
                Some((a, b)) if a < b => (a, b),
                _ => (0.0, 1.0),
            }
        }
    }
}

/// Endpoints of a sloped guide, if finite.
fn guide_segment(kind: &GuideKind) -> Option<((f64, f64), (f64, f64))> {
    match *kind {
        GuideKind::Line {
            slope,
            intercept,
            x_range: (x0, x1),
        } => {
            let a = (x0, slope * x0 + intercept);
            let b = (x1, slope * x1 + intercept);
            [a.0, a.1, b.0, b.1]
                .iter()
                .all(|v| v.is_finite())
                .then_some((a, b))
        }
        _ => None,
    }
}

/// Clips segment `a`-`b` to the box (Liang-Barsky); `None` if it misses.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    xr: (f64, f64),
    yr: (f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let mut t0 = 0.0f64;
    let mut t1 = 1.0f64;
    for (p, q) in [
        (-dx, a.0 - xr.0),
        (dx, xr.1 - a.0),
        (-dy, a.1 - yr.0),
        (dy, yr.1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// Splits a curve into runs of finite points, so a NaN breaks the line
/// instead of being joined across.
fn finite_runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut run = Vec::new();
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            run.push((x, y));
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

/// Marker outline in pixel offsets; the shape cycles with the marker index.
fn marker_shape(i: usize) -> Vec<(i32, i32)> {
    match i % 4 {
        0 => vec![(0, -10), (10, 0), (0, 10), (-10, 0)],
        1 => vec![(0, -11), (10, 7), (-10, 7)],
        2 => vec![(-8, -8), (8, -8), (8, 8), (-8, 8)],
        _ => vec![(0, 11), (10, -7), (-10, -7)],
    }
}

fn closed(shape: &[(i32, i32)]) -> Vec<(i32, i32)> {
    let mut v = shape.to_vec();
    if let Some(&first) = shape.first() {
        v.push(first);
    }
    v
}

/// Picks the legend corner that covers the fewest data samples (lines are
/// sampled between points too), preferring upper right on ties.
fn legend_corner(
    primary: &[Series],
    secondary: &[Series],
    markers: &[Marker],
    xr: (f64, f64),
    yr: (f64, f64),
    y2r: (f64, f64),
) -> SeriesLabelPosition {
    // Normalised [0,1]^2 positions of everything drawn.
    let mut samples: Vec<(f64, f64)> = Vec::new();
    let norm = |v: f64, r: (f64, f64)| (v - r.0) / (r.1 - r.0);
    let add_series = |series: &[Series], yr: (f64, f64), samples: &mut Vec<(f64, f64)>| {
        for s in series {
            for run in finite_runs(&s.points) {
                for w in run.windows(2) {
                    for k in 0..8 {
                        let t = k as f64 / 8.0;
                        let x = w[0].0 + t * (w[1].0 - w[0].0);
                        let y = w[0].1 + t * (w[1].1 - w[0].1);
                        samples.push((norm(x, xr), norm(y, yr)));
                    }
                }
                if let Some(&(x, y)) = run.last() {
                    samples.push((norm(x, xr), norm(y, yr)));
                }
            }
        }
    };
    add_series(primary, yr, &mut samples);
    add_series(secondary, y2r, &mut samples);
    for m in markers {
        samples.push((norm(m.x, xr), norm(m.y, yr)));
    }
    let (w, h) = (0.4, 0.35);
    let corners = [
        (
            SeriesLabelPosition::UpperRight,
            (1.0 - w, 1.0),
            (1.0 - h, 1.0),
        ),
        (SeriesLabelPosition::UpperLeft, (0.0, w), (1.0 - h, 1.0)),
        (SeriesLabelPosition::LowerRight, (1.0 - w, 1.0), (0.0, h)),
        (SeriesLabelPosition::LowerLeft, (0.0, w), (0.0, h)),
    ];
    let mut best = SeriesLabelPosition::UpperRight;
    let mut best_count = usize::MAX;
    for (pos, (x0, x1), (y0, y1)) in corners {
        let count = samples
            .iter()
            .filter(|&&(x, y)| x >= x0 && x <= x1 && y >= y0 && y <= y1)
            .count();
        if count < best_count {
            best_count = count;
            best = pos;
        }
    }
    best
}

/// Tick text: plain decimals for ordinary magnitudes, scientific notation
/// for very large or small ones so labels stay short.
fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || a < 1e-12 {
        "0".to_string()
    } else if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        // 1.50e6 -> 1.5e6, 2.00e-4 -> 2e-4
        match s.split_once('e') {
            Some((m, e)) => {
                let m = if m.contains('.') {
                    m.trim_end_matches('0').trim_end_matches('.')
                } else {
                    m
                };
                format!("{m}e{e}")
            }
            None => s,
        }
    } else {
        let s = format!("{v:.6}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

/// Tick text of an axis that may hold base-10 logarithms (then the value is shown, to
/// three significant digits).
fn axis_tick(v: f64, log: bool) -> String {
    if !log {
        return tick_label(v);
    }
    let x = 10f64.powf(v);
    let decimals = (2 - x.log10().floor() as i32).max(0) as usize;
    tick_label(format!("{x:.decimals$}").parse().unwrap_or(x))
}

/// Bar value text: integers as integers (counts), others to 3 significant
/// figures.
fn value_label(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else if v.abs() >= 1e5 || v.abs() < 1e-2 {
        format!("{v:.2e}")
    } else {
        let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
        format!("{v:.digits$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "csbdem_plot_tests_{}/{}",
            std::process::id(),
            name.trim_end_matches(".png")
        ));
        std::fs::create_dir_all(&dir).expect("create test dir");
        dir.join(name)
    }

    /// Checks the PNG signature and IHDR size; returns the file bytes.
    fn check_png(path: &Path, width: u32, height: u32) -> Vec<u8> {
        let bytes = std::fs::read(path).expect("read png");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
        let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
        assert_eq!((w, h), (width, height));
        assert!(
            bytes.len() > 5_000,
            "suspiciously small PNG: {} bytes",
            bytes.len()
        );
        bytes
    }

    fn stress_strain(scale: f64) -> LineChart {
        let mut c = LineChart::new("Stress-strain", "axial strain [-]", "axial stress [MPa]");
        let pts: Vec<(f64, f64)> = (0..200)
            .map(|i| {
                let e = i as f64 * 5e-5;
                (e, scale * 20.0 * (1.0 - (-e * 300.0).exp()))
            })
            .collect();
        c.series
            .push(Series::new("simulation", pts, SeriesStyle::Line));
        c.markers.push(Marker {
            label: "experimental yield".into(),
            x: 0.004,
            y: 17.0,
        });
        c.guides.push(Guide {
            label: "elastic, E = 6 GPa".into(),
            kind: GuideKind::Line {
                slope: 6000.0,
                intercept: 0.0,
                x_range: (0.0, 0.01),
            },
        });
        c.secondary = Some(SecondaryAxis {
            y_label: "yielded contacts".into(),
            series: vec![Series::new(
                "yielded contacts",
                (0..200)
                    .map(|i| (i as f64 * 5e-5, (i * i / 40) as f64))
                    .collect(),
                SeriesStyle::Points,
            )],
        });
        c
    }

    #[test]
    fn line_chart_renders_valid_distinct_pngs() {
        let a = scratch("line_a.png");
        let b = scratch("line_b.png");
        stress_strain(1.0).render_png(&a).expect("render a");
        stress_strain(2.0).render_png(&b).expect("render b");
        let ba = check_png(&a, 1000, 700);
        let bb = check_png(&b, 1000, 700);
        assert_ne!(ba, bb, "different data must give different images");
        // No temp file left behind.
        let leftovers: Vec<_> = std::fs::read_dir(a.parent().expect("parent"))
            .expect("list")
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp."))
            .collect();
        assert!(leftovers.is_empty(), "temp files left: {leftovers:?}");
    }

    #[test]
    fn empty_chart_and_empty_series_render() {
        let p = scratch("empty.png");
        LineChart::new("nothing", "x", "y")
            .render_png(&p)
            .expect("empty chart");
        check_png(&p, 1000, 700);
        let mut c = LineChart::new("empty series", "x", "y");
        c.series
            .push(Series::new("none", vec![], SeriesStyle::LineAndPoints));
        c.secondary = Some(SecondaryAxis {
            y_label: "right".into(),
            series: vec![Series::new("also none", vec![], SeriesStyle::Line)],
        });
        let q = scratch("empty_series.png");
        c.render_png(&q).expect("empty series");
        check_png(&q, 1000, 700);
    }

    #[test]
    fn nan_points_are_skipped() {
        let mut c = LineChart::new("nan", "x", "y");
        c.series.push(Series::new(
            "gappy",
            vec![
                (0.0, 0.0),
                (1.0, f64::NAN),
                (2.0, 2.0),
                (f64::INFINITY, 3.0),
                (3.0, 1.0),
                (4.0, f64::NEG_INFINITY),
            ],
            SeriesStyle::LineAndPoints,
        ));
        c.series.push(Series::new(
            "all nan",
            vec![(f64::NAN, f64::NAN)],
            SeriesStyle::Points,
        ));
        c.markers.push(Marker {
            label: "nan marker".into(),
            x: f64::NAN,
            y: 1.0,
        });
        c.guides.push(Guide {
            label: "nan guide".into(),
            kind: GuideKind::Horizontal(f64::NAN),
        });
        let p = scratch("nan.png");
        c.render_png(&p).expect("nan chart");
        check_png(&p, 1000, 700);
    }

    #[test]
    fn single_point_and_constant_data_render() {
        let mut c = LineChart::new("one point", "x", "y");
        c.series
            .push(Series::new("p", vec![(5.0, 5.0)], SeriesStyle::Line));
        c.guides.push(Guide {
            label: "v".into(),
            kind: GuideKind::Vertical(5.0),
        });
        let p = scratch("one.png");
        c.render_png(&p).expect("single point");
        check_png(&p, 1000, 700);
    }

    #[test]
    fn unwritable_path_names_the_path() {
        let p = Path::new("/nonexistent_dir_csbdem/sub/chart.png");
        let err = LineChart::new("t", "x", "y")
            .render_png(p)
            .expect_err("must fail");
        assert_eq!(err.path, p);
        assert!(
            err.to_string()
                .contains("/nonexistent_dir_csbdem/sub/chart.png"),
            "{err}"
        );
        let err = BarChart::new("t", "x", "y")
            .render_png(p)
            .expect_err("must fail");
        assert_eq!(err.path, p);
        let err = HeatMap::new("t", "x", "y")
            .render_png(p)
            .expect_err("must fail");
        assert_eq!(err.path, p);
    }

    #[test]
    fn bad_size_is_an_error() {
        let mut c = LineChart::new("t", "x", "y");
        c.width = 0;
        let err = c.render_png(&scratch("zero.png")).expect_err("zero width");
        assert!(err.message.contains("size"));
    }

    fn bars(after: f64) -> BarChart {
        let mut b = BarChart::new("Contact orientation", "angle to loading axis", "contacts");
        b.categories = ["0-15°", "15-30°", "30-45°", "45-60°", "60-75°", "75-90°"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        b.groups.push((
            "before loading".into(),
            vec![120.0, 118.0, 125.0, 119.0, 121.0, 117.0],
        ));
        b.groups.push((
            "after loading".into(),
            vec![after, 140.0, 128.0, 110.0, 90.0, f64::NAN],
        ));
        b
    }

    #[test]
    fn bar_chart_renders() {
        let a = scratch("bars_a.png");
        let b = scratch("bars_b.png");
        bars(160.0).render_png(&a).expect("bars a");
        bars(60.0).render_png(&b).expect("bars b");
        assert_ne!(check_png(&a, 1000, 700), check_png(&b, 1000, 700));
        let e = scratch("bars_empty.png");
        BarChart::new("empty", "x", "y")
            .render_png(&e)
            .expect("empty bars");
        check_png(&e, 1000, 700);
    }

    #[test]
    fn bar_chart_rejects_ragged_groups() {
        let mut b = bars(1.0);
        b.groups[0].1.pop();
        let err = b.render_png(&scratch("ragged.png")).expect_err("ragged");
        assert!(err.message.contains("before loading"), "{err}");
    }

    fn rose(phase: f64) -> HeatMap {
        let mut h = HeatMap::new("Contact normal rose", "azimuth [deg]", "cos(polar angle)");
        h.x_edges = (0..=16).map(|i| i as f64 * 22.5).collect();
        h.y_edges = (0..=16).map(|i| -1.0 + i as f64 / 8.0).collect();
        h.values = (0..16)
            .map(|r| {
                (0..16)
                    .map(|c| {
                        let cz = -1.0 + (r as f64 + 0.5) / 8.0;
                        100.0 + 50.0 * cz * cz + 10.0 * ((c as f64) * 0.4 + phase).sin()
                    })
                    .collect()
            })
            .collect();
        h.colour_label = "contacts per bin".into();
        h
    }

    #[test]
    fn heat_map_renders() {
        let a = scratch("heat_a.png");
        let b = scratch("heat_b.png");
        rose(0.0).render_png(&a).expect("heat a");
        let mut hb = rose(1.0);
        hb.values[3][4] = f64::NAN;
        hb.render_png(&b).expect("heat b");
        assert_ne!(check_png(&a, 1000, 700), check_png(&b, 1000, 700));
        let e = scratch("heat_empty.png");
        HeatMap::new("empty", "x", "y")
            .render_png(&e)
            .expect("empty heat");
        check_png(&e, 1000, 700);
        let mut flat = rose(0.0);
        for row in &mut flat.values {
            row.iter_mut().for_each(|v| *v = 3.0);
        }
        flat.render_png(&scratch("heat_flat.png"))
            .expect("flat heat");
    }

    #[test]
    fn heat_map_rejects_bad_shape() {
        let mut h = rose(0.0);
        h.values[2].pop();
        let err = h.render_png(&scratch("bad_heat.png")).expect_err("ragged");
        assert!(err.message.contains("row 2"), "{err}");
        let mut h = rose(0.0);
        h.x_edges.swap(0, 1);
        assert!(h.render_png(&scratch("bad_heat2.png")).is_err());
    }

    #[test]
    fn helpers() {
        assert_eq!(tick_label(0.0), "0");
        assert_eq!(tick_label(1500000.0), "1.5e6");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(0.0001), "1e-4");
        assert_eq!(value_label(120.0), "120");
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(f64::NAN), RGBColor(68, 1, 84));
        let c = clip_segment((0.0, 0.0), (10.0, 100.0), (0.0, 10.0), (0.0, 50.0)).expect("hits");
        assert!((c.1.0 - 5.0).abs() < 1e-12 && (c.1.1 - 50.0).abs() < 1e-12);
        assert!(clip_segment((0.0, 60.0), (10.0, 70.0), (0.0, 10.0), (0.0, 50.0)).is_none());
        assert_eq!(
            finite_runs(&[(0.0, 0.0), (1.0, f64::NAN), (2.0, 2.0)]).len(),
            2
        );
    }

    /// Writes one example of each chart for eyeballing, into
    /// `$CSBDEM_PLOT_EXAMPLES` (default: `<tmp>/csbdem_plot_examples`); run
    /// with `cargo test -- --ignored write_examples`.
    #[test]
    #[ignore]
    fn write_examples() {
        let dir = std::env::var_os("CSBDEM_PLOT_EXAMPLES")
            .map(PathBuf::from)
            .unwrap_or_else(|| std::env::temp_dir().join("csbdem_plot_examples"));
        std::fs::create_dir_all(&dir).expect("examples dir");
        let mut c = stress_strain(1.0);
        c.markers.push(Marker {
            label: "simulated yield".into(),
            x: 0.006,
            y: 16.5,
        });
        c.guides.push(Guide {
            label: "yield stress".into(),
            kind: GuideKind::Horizontal(17.0),
        });
        c.render_png(&dir.join("line.png")).expect("line");
        // SI units: large stresses and tiny strains exercise the tick format.
        let mut si = stress_strain(1e6);
        si.y_label = "axial stress [Pa]".into();
        for p in si.series[0].points.iter_mut() {
            p.0 *= 1e-3;
        }
        si.secondary = None;
        si.markers.clear();
        si.guides.clear();
        si.render_png(&dir.join("line_si.png")).expect("line si");
        bars(160.0).render_png(&dir.join("bars.png")).expect("bars");
        rose(0.0).render_png(&dir.join("heat.png")).expect("heat");
    }
}
