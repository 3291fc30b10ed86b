//! Mission figures in the style of Chitre (2010), Figs. 1–3.
//!
//! A figure has two panels stacked vertically: the vehicle paths in the local
//! frame (x east, y north, equal axis scale) and the position error of the
//! survey AUVs over time. Every figure is written both as SVG and as PNG.
//!
//! PNG text is rasterised with the DejaVu Sans font bundled in
//! `assets/fonts/`, registered with plotters' `ab_glyph` backend under the
//! family name `sans-serif`, which is the family plotters uses for its default
//! tick labels and legends and the one every text style here asks for.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{ensure, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::register_font;

/// One labelled polyline: a vehicle path or an error time series.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Legend text; an empty label keeps the series out of the legend.
    pub label: String,
    /// Points in drawing order. Non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
}

/// A closed polygon on the path panel (its last vertex joins its first).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Legend text.
    pub label: String,
    /// The vertices, in order (either way round).
    pub polygon: Vec<(f64, f64)>,
    /// How it is drawn.
    pub kind: RegionKind,
}

/// How a [`Region`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegionKind {
    /// An area to stay in: a green outline over a faint green fill.
    KeepIn,
    /// An area to stay out of: a red outline over a faint red fill.
    KeepOut,
}

impl RegionKind {
    fn colour(self) -> RGBColor {
        match self {
            Self::KeepIn => RGBColor(0x2c, 0xa0, 0x2c),
            Self::KeepOut => RGBColor(0xd6, 0x27, 0x28),
        }
    }
}

/// The beacon's geofences, labelled by kind and number as the mission file numbers them.
pub fn geofence_regions(mission: &navcore::mission::Mission) -> Vec<Region> {
    use navcore::options::GeofenceKind;
    mission
        .planning
        .geofences
        .iter()
        .enumerate()
        .map(|(k, g)| {
            let (kind, what) = match g.kind {
                GeofenceKind::KeepIn => (RegionKind::KeepIn, "keep in"),
                GeofenceKind::KeepOut => (RegionKind::KeepOut, "keep out"),
            };
            Region {
                label: format!("Geofence {k} ({what})"),
                polygon: g.polygon_m.iter().map(|v| (v.x, v.y)).collect(),
                kind,
            }
        })
        .collect()
}

/// A two-panel mission figure: vehicle paths above, position error below.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Figure {
    /// Figure title, drawn above both panels (omitted when empty).
    pub title: String,
    /// Top panel: paths in the local frame, x east / y north in metres, drawn with equal axis scale.
    ///
    /// Series whose label contains "beacon" (any case) count as beacon
    /// vehicles; the panel caption says "AUVs" when there is more than one
    /// other (survey) path.
    pub paths: Vec<Series>,
    /// Optional markers drawn on the path panel, e.g. start positions: (label, (x, y)).
    pub markers: Vec<(String, (f64, f64))>,
    /// Areas drawn under the paths, e.g. the beacon's geofences.
    pub regions: Vec<Region>,
    /// Bottom panel: error over time, x = time (s), y = error (m).
    ///
    /// A series with the same label as a path is drawn in that path's colour.
    pub errors: Vec<Series>,
}

/// Writes `<stem>.svg` and `<stem>.png` (e.g. stem = dir/fig1) and returns both paths.
///
/// The extensions are appended to `stem` (so `run.1` becomes `run.1.svg`),
/// and missing parent directories are created.
pub fn write_figure(figure: &Figure, stem: &Path) -> Result<Vec<PathBuf>> {
    ensure_font_registered()?;
    if let Some(dir) = stem.parent().filter(|dir| !dir.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating output directory {}", dir.display()))?;
    }

    let svg = with_suffix(stem, "svg");
    render(SVGBackend::new(&svg, FIGURE_SIZE), figure)
        .with_context(|| format!("writing figure {}", svg.display()))?;
    let png = with_suffix(stem, "png");
    render(BitMapBackend::new(&png, FIGURE_SIZE), figure)
        .with_context(|| format!("writing figure {}", png.display()))?;
    Ok(vec![svg, png])
}

/// Output size in pixels (width, height).
const FIGURE_SIZE: (u32, u32) = (900, 1100);
/// Share of the height below the figure title given to the path panel.
const PATH_PANEL_SHARE: f64 = 0.62;
/// Fraction of the data span added on each side of the path panel.
const PATH_PAD: f64 = 0.05;
/// Smallest data span (m) shown on the path panel, so a single point or a
/// straight north–south line still gets a sensible window.
const MIN_PATH_SPAN: f64 = 10.0;

const TITLE_FONT_SIZE: f64 = 24.0;
const CAPTION_FONT_SIZE: f64 = 20.0;
const AXIS_DESC_FONT_SIZE: f64 = 18.0;
const LABEL_FONT_SIZE: f64 = 15.0;
const LINE_WIDTH: u32 = 2;

/// MATLAB's default line colour order, which reads well on white.
const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 189),
    RGBColor(217, 83, 25),
    RGBColor(237, 177, 32),
    RGBColor(126, 47, 142),
    RGBColor(119, 172, 48),
    RGBColor(77, 190, 238),
    RGBColor(162, 20, 47),
];
const GRID_COLOUR: RGBColor = RGBColor(225, 225, 225);

static FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font as `sans-serif`, once per process.
fn ensure_font_registered() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font("sans-serif", FontStyle::Normal, FONT_BYTES).is_ok());
    ensure!(
        ok,
        "the bundled font assets/fonts/DejaVuSans.ttf could not be parsed"
    );
    Ok(())
}

fn font(size: f64) -> TextStyle<'static> {
    TextStyle::from(FontDesc::new(
        FontFamily::SansSerif,
        size,
        FontStyle::Normal,
    ))
    .color(&BLACK)
}

fn with_suffix(stem: &Path, extension: &str) -> PathBuf {
    let mut path = stem.as_os_str().to_owned();
    path.push(".");
    path.push(extension);
    PathBuf::from(path)
}

type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Draws `figure` on `backend` and flushes it to its file.
fn render<DB: DrawingBackend>(backend: DB, figure: &Figure) -> DrawResult<DB> {
    let root = backend.into_drawing_area();
    draw_figure(&root, figure)?;
    root.present()
}

fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    figure: &Figure,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let root = root.margin(8, 0, 0, 0);
    let body = if figure.title.is_empty() {
        root
    } else {
        root.titled(&figure.title, font(TITLE_FONT_SIZE))?
    };
    let (_, body_height) = body.dim_in_pixel();
    // Truncation to whole pixels is intended.
    let split = (f64::from(body_height) * PATH_PANEL_SHARE) as u32;
    let (top, bottom) = body.split_vertically(split);

    let mut colours = Colours::default();
    draw_path_panel(&top, figure, &mut colours)?;
    draw_error_panel(&bottom, &figure.errors, &mut colours)?;
    Ok(())
}

fn draw_path_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    figure: &Figure,
    colours: &mut Colours,
) -> DrawResult<DB> {
    let area = area.titled(path_panel_caption(&figure.paths), font(CAPTION_FONT_SIZE))?;
    let mut builder = ChartBuilder::on(&area);
    builder
        .margin_top(5)
        .margin_left(10)
        .margin_right(30)
        .margin_bottom(10)
        .x_label_area_size(50)
        .y_label_area_size(75);

    // Building a chart draws nothing by itself, so a probe chart tells us the
    // plotting area's pixel size, from which the equal-scale ranges follow.
    let plot_px = builder
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)?
        .plotting_area()
        .dim_in_pixel();
    let extent = Extent::of(
        figure
            .paths
            .iter()
            .flat_map(|series| finite(&series.points))
            .chain(figure.markers.iter().map(|(_, p)| *p).filter(is_finite))
            .chain(regions_points(&figure.regions)),
    );
    let (x_range, y_range) = equal_aspect_ranges(extent, plot_px);
    let mut chart = builder.build_cartesian_2d(x_range.clone(), y_range.clone())?;

    chart
        .configure_mesh()
        .x_desc("X Position / m")
        .y_desc("Y Position / m")
        .axis_desc_style(font(AXIS_DESC_FONT_SIZE))
        .label_style(font(LABEL_FONT_SIZE))
        .bold_line_style(GRID_COLOUR)
        .light_line_style(TRANSPARENT)
        .x_label_formatter(&format_tick)
        .y_label_formatter(&format_tick)
        .x_labels(10)
        .y_labels(10)
        .draw()?;

    for region in &figure.regions {
        let colour = region.kind.colour();
        let polygon: Vec<(f64, f64)> = finite(&region.polygon).collect();
        if polygon.len() < 3 {
            continue;
        }
        chart.draw_series(std::iter::once(Polygon::new(
            polygon.clone(),
            colour.mix(0.12).filled(),
        )))?;
        let outline = polygon.iter().chain(polygon.first()).copied();
        chart
            .draw_series(std::iter::once(PathElement::new(
                outline.collect::<Vec<_>>(),
                colour.stroke_width(2),
            )))?
            .label(region.label.clone())
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], colour.mix(0.5).filled())
            });
    }
    draw_series(&mut chart, &figure.paths, colours)?;

    let marker_font = font(LABEL_FONT_SIZE);
    chart.draw_series(
        figure
            .markers
            .iter()
            .filter(|(_, p)| is_finite(p))
            .map(|(label, p)| {
                EmptyElement::at(*p)
                    + Circle::new((0, 0), 5, BLACK.filled())
                    + Text::new(label.clone(), (8, -18), marker_font.clone())
            }),
    )?;

    let legend_points = figure
        .paths
        .iter()
        .flat_map(|series| finite(&series.points))
        .chain(figure.markers.iter().map(|(_, p)| *p))
        .chain(regions_points(&figure.regions));
    let position = legend_position(legend_points, &x_range, &y_range, plot_px, &figure.paths);
    draw_legend(&mut chart, &figure.paths, position)
}

fn draw_error_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    errors: &[Series],
    colours: &mut Colours,
) -> DrawResult<DB> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin_top(15)
        .margin_left(10)
        .margin_right(30)
        .margin_bottom(10)
        .x_label_area_size(50)
        .y_label_area_size(75);
    let plot_px = builder
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)?
        .plotting_area()
        .dim_in_pixel();
    let extent = Extent::of(errors.iter().flat_map(|series| finite(&series.points)));
    let (x_range, y_range) = error_ranges(extent);
    let mut chart = builder.build_cartesian_2d(x_range.clone(), y_range.clone())?;

    chart
        .configure_mesh()
        .x_desc("Time / s")
        .y_desc("Error / m")
        .axis_desc_style(font(AXIS_DESC_FONT_SIZE))
        .label_style(font(LABEL_FONT_SIZE))
        .bold_line_style(GRID_COLOUR)
        .light_line_style(TRANSPARENT)
        .x_label_formatter(&format_tick)
        .y_label_formatter(&format_tick)
        .x_labels(10)
        .y_labels(6)
        .draw()?;

    draw_series(&mut chart, errors, colours)?;

    let points = errors.iter().flat_map(|series| finite(&series.points));
    let position = legend_position(points, &x_range, &y_range, plot_px, errors);
    draw_legend(&mut chart, errors, position)
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws each series as a line (or as a dot when it has a single point) and
/// registers the labelled ones for the legend.
fn draw_series<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    series: &[Series],
    colours: &mut Colours,
) -> DrawResult<DB> {
    for s in series {
        let style = colours.get(&s.label).stroke_width(LINE_WIDTH);
        let points: Vec<(f64, f64)> = finite(&s.points).collect();
        let annotation = match points.as_slice() {
            [point] => {
                chart.draw_series(std::iter::once(Circle::new(*point, 4, style.filled())))?
            }
            _ => chart.draw_series(LineSeries::new(points, style))?,
        };
        if !s.label.is_empty() {
            annotation
                .label(s.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], style));
        }
    }
    Ok(())
}

fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    series: &[Series],
    position: SeriesLabelPosition,
) -> DrawResult<DB> {
    if series.iter().all(|s| s.label.is_empty()) {
        return Ok(());
    }
    chart
        .configure_series_labels()
        .position(position)
        .margin(12)
        .label_font(font(LABEL_FONT_SIZE))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
}

/// Tick label without trailing zeros ("600", "2.5") and without "-0".
fn format_tick(value: &f64) -> String {
    let text = format!("{value:.6}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    match text {
        "-0" => "0".to_owned(),
        other => other.to_owned(),
    }
}

fn path_panel_caption(paths: &[Series]) -> &'static str {
    let survey_paths = paths
        .iter()
        .filter(|s| !s.label.to_lowercase().contains("beacon"))
        .count();
    if survey_paths > 1 {
        "Path of survey AUVs and beacon vehicle"
    } else {
        "Path of survey AUV and beacon vehicle"
    }
}

/// Assigns palette colours by label, so a vehicle keeps its colour in both
/// panels. Unlabelled series each get the next colour.
#[derive(Default)]
struct Colours {
    labels: Vec<String>,
    next: usize,
}

impl Colours {
    fn get(&mut self, label: &str) -> RGBColor {
        if !label.is_empty() {
            if let Some(index) = self.labels.iter().position(|l| l == label) {
                return PALETTE[index % PALETTE.len()];
            }
        }
        let index = self.next;
        self.next += 1;
        self.labels.push(label.to_owned());
        PALETTE[index % PALETTE.len()]
    }
}

/// Axis-aligned bounding box of a point set.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extent {
    min: (f64, f64),
    max: (f64, f64),
}

impl Extent {
    fn of(points: impl IntoIterator<Item = (f64, f64)>) -> Option<Self> {
        points.into_iter().fold(None, |extent, (x, y)| {
            Some(match extent {
                None => Self {
                    min: (x, y),
                    max: (x, y),
                },
                Some(Self { min, max }) => Self {
                    min: (min.0.min(x), min.1.min(y)),
                    max: (max.0.max(x), max.1.max(y)),
                },
            })
        })
    }
}

fn regions_points(regions: &[Region]) -> impl Iterator<Item = (f64, f64)> + '_ {
    regions.iter().flat_map(|r| finite(&r.polygon))
}

fn is_finite(point: &(f64, f64)) -> bool {
    point.0.is_finite() && point.1.is_finite()
}

fn finite(points: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    points.iter().copied().filter(is_finite)
}

/// Ranges that show `extent` (padded) with the same metres per pixel on both
/// axes of a plotting area of `pixels` (width, height).
fn equal_aspect_ranges(extent: Option<Extent>, pixels: (u32, u32)) -> (Range<f64>, Range<f64>) {
    let Extent { min, max } = extent.unwrap_or(Extent {
        min: (0.0, 0.0),
        max: (0.0, 0.0),
    });
    let span_x = (max.0 - min.0).max(MIN_PATH_SPAN) * (1.0 + 2.0 * PATH_PAD);
    let span_y = (max.1 - min.1).max(MIN_PATH_SPAN) * (1.0 + 2.0 * PATH_PAD);
    // plotters maps a range onto pixels 0..=n-1, i.e. n-1 pixel steps.
    let width = f64::from(pixels.0.saturating_sub(1).max(1));
    let height = f64::from(pixels.1.saturating_sub(1).max(1));
    let metres_per_pixel = (span_x / width).max(span_y / height);
    let half_x = 0.5 * metres_per_pixel * width;
    let half_y = 0.5 * metres_per_pixel * height;
    let centre = (0.5 * (min.0 + max.0), 0.5 * (min.1 + max.1));
    (
        centre.0 - half_x..centre.0 + half_x,
        centre.1 - half_y..centre.1 + half_y,
    )
}

/// Time axis from zero (or the earliest sample) to the last sample; error
/// axis from zero to just above the largest error.
fn error_ranges(extent: Option<Extent>) -> (Range<f64>, Range<f64>) {
    let Some(Extent { min, max }) = extent else {
        return (0.0..1.0, 0.0..1.0);
    };
    let t0 = min.0.min(0.0);
    let t1 = if max.0 > t0 { max.0 } else { t0 + 1.0 };
    let e0 = min.1.min(0.0);
    let e1 = if max.1 > e0 {
        e0 + (max.1 - e0) * 1.08
    } else {
        e0 + 1.0
    };
    (t0..t1, e0..e1)
}

/// Picks the plot corner whose legend-sized box covers the fewest points.
fn legend_position(
    points: impl IntoIterator<Item = (f64, f64)>,
    x_range: &Range<f64>,
    y_range: &Range<f64>,
    plot_px: (u32, u32),
    series: &[Series],
) -> SeriesLabelPosition {
    use SeriesLabelPosition::{LowerLeft, LowerRight, UpperLeft, UpperRight};

    let entries = series.iter().filter(|s| !s.label.is_empty()).count();
    let longest = series
        .iter()
        .map(|s| s.label.chars().count())
        .max()
        .unwrap_or(0);
    // Rough legend box size in pixels (entry height, text width, margins).
    let box_w = 70.0 + LABEL_FONT_SIZE * 0.6 * longest as f64;
    let box_h = 30.0 + 22.0 * entries as f64;
    let frac_w = (box_w / f64::from(plot_px.0.max(1))).clamp(0.05, 1.0);
    let frac_h = (box_h / f64::from(plot_px.1.max(1))).clamp(0.05, 1.0);

    let mut counts = [0usize; 4];
    let (x_span, y_span) = (x_range.end - x_range.start, y_range.end - y_range.start);
    for (x, y) in points {
        let u = (x - x_range.start) / x_span;
        let v = (y - y_range.start) / y_span;
        let (left, right) = (u <= frac_w, u >= 1.0 - frac_w);
        let (lower, upper) = (v <= frac_h, v >= 1.0 - frac_h);
        counts[0] += usize::from(upper && right);
        counts[1] += usize::from(upper && left);
        counts[2] += usize::from(lower && right);
        counts[3] += usize::from(lower && left);
    }
    let corners = [UpperRight, UpperLeft, LowerRight, LowerLeft];
    counts
        .iter()
        .zip(corners)
        .min_by_key(|(count, _)| **count)
        .map_or(UpperRight, |(_, corner)| corner)
}

/// One curve of a sweep plot: at each x, the mean, the standard deviation and the worst case.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BandSeries {
    /// Legend text.
    pub label: String,
    /// (x, mean, sd, max), in any order (sorted by x when drawn).
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// A one-panel figure of a statistic against a swept value: mean lines, ±1 sd bands, worst-case marks.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SweepFigure {
    /// Drawn above the panel.
    pub title: String,
    /// The swept value's name.
    pub x_label: String,
    /// What is plotted.
    pub y_label: String,
    /// One curve per AUV and combination of the other swept values.
    pub series: Vec<BandSeries>,
}

/// Output size of a sweep figure in pixels.
const SWEEP_SIZE: (u32, u32) = (900, 600);

/// Writes `<stem>.svg` and `<stem>.png` of a sweep figure and returns both paths.
pub fn write_sweep_figure(figure: &SweepFigure, stem: &Path) -> Result<Vec<PathBuf>> {
    ensure_font_registered()?;
    let svg = with_suffix(stem, "svg");
    render_sweep(SVGBackend::new(&svg, SWEEP_SIZE), figure)
        .with_context(|| format!("writing figure {}", svg.display()))?;
    let png = with_suffix(stem, "png");
    render_sweep(BitMapBackend::new(&png, SWEEP_SIZE), figure)
        .with_context(|| format!("writing figure {}", png.display()))?;
    Ok(vec![svg, png])
}

fn render_sweep<DB: DrawingBackend>(backend: DB, figure: &SweepFigure) -> DrawResult<DB> {
    let root = backend.into_drawing_area();
    root.fill(&WHITE)?;
    let area = root.margin(8, 0, 0, 0);
    let area = if figure.title.is_empty() {
        area
    } else {
        area.titled(&figure.title, font(TITLE_FONT_SIZE))?
    };
    let mut series: Vec<BandSeries> = figure.series.clone();
    for s in &mut series {
        s.points.retain(|p| p.0.is_finite() && p.1.is_finite());
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let corners = series.iter().flat_map(|s| {
        s.points.iter().flat_map(|&(x, mean, sd, max)| {
            let sd = if sd.is_finite() { sd } else { 0.0 };
            [
                (x, mean - sd),
                (x, (mean + sd).max(if max.is_finite() { max } else { mean })),
            ]
        })
    });
    let extent = Extent::of(corners);
    let (mut x_range, y_range) = error_ranges(extent);
    if let Some(e) = extent {
        // Pad x on both sides, so end points are not on the frame.
        let span = (e.max.0 - e.min.0).max(1e-9);
        x_range = e.min.0 - 0.05 * span..e.max.0 + 0.05 * span;
    }
    let mut chart = ChartBuilder::on(&area)
        .margin_top(15)
        .margin_left(10)
        .margin_right(30)
        .margin_bottom(10)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(x_range, y_range)?;
    chart
        .configure_mesh()
        .x_desc(figure.x_label.as_str())
        .y_desc(figure.y_label.as_str())
        .axis_desc_style(font(AXIS_DESC_FONT_SIZE))
        .label_style(font(LABEL_FONT_SIZE))
        .bold_line_style(GRID_COLOUR)
        .light_line_style(TRANSPARENT)
        .x_label_formatter(&format_tick)
        .y_label_formatter(&format_tick)
        .x_labels(10)
        .y_labels(6)
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let band: Vec<(f64, f64)> = s
            .points
            .iter()
            .map(|p| (p.0, p.1 + p.2))
            .chain(s.points.iter().rev().map(|p| (p.0, p.1 - p.2)))
            .filter(is_finite)
            .collect();
        if s.points.len() > 1 {
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                colour.mix(0.18).filled(),
            )))?;
        }
        let style = colour.stroke_width(LINE_WIDTH);
        chart
            .draw_series(LineSeries::new(s.points.iter().map(|p| (p.0, p.1)), style))?
            .label(format!("{} mean ± sd", s.label))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 25, y)], style));
        chart.draw_series(
            s.points
                .iter()
                .map(|p| Circle::new((p.0, p.1), 4, colour.filled())),
        )?;
        chart
            .draw_series(
                s.points
                    .iter()
                    .filter(|p| p.3.is_finite())
                    .map(|p| Cross::new((p.0, p.3), 5, colour.stroke_width(2))),
            )?
            .label(format!("{} worst", s.label))
            .legend(move |(x, y)| Cross::new((x + 12, y), 5, colour.stroke_width(2)));
    }
    if !series.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .margin(12)
            .label_font(font(LABEL_FONT_SIZE))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A unique scratch directory under the system temp dir, removed on drop.
    struct ScratchDir(PathBuf);

    impl ScratchDir {
        fn new(tag: &str) -> Self {
            static COUNTER: AtomicUsize = AtomicUsize::new(0);
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos());
            let dir = std::env::temp_dir().join(format!(
                "navstack-plot-{tag}-{}-{nanos}-{}",
                std::process::id(),
                COUNTER.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&dir).expect("create scratch dir");
            Self(dir)
        }
    }

    impl Drop for ScratchDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn series(label: &str, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.to_owned(),
            points,
        }
    }

    fn sample_figure() -> Figure {
        let survey = (0..=200)
            .map(|i| {
                let s = f64::from(i) * 25.0;
                let leg = (s / 500.0).floor();
                let along = s - leg * 500.0;
                let y = if leg % 2.0 == 0.0 {
                    along
                } else {
                    500.0 - along
                };
                (leg * 50.0, y)
            })
            .collect();
        let beacon = (0..=100)
            .map(|i| {
                let t = f64::from(i) / 100.0;
                (-140.0 + 400.0 * t, 250.0 + 150.0 * (6.0 * t).sin())
            })
            .collect();
        let error = (0..=100)
            .map(|i| (f64::from(i) * 70.0, 2.0 + (f64::from(i) / 5.0).sin().abs()))
            .collect();
        Figure {
            title: "Test mission figure".to_owned(),
            paths: vec![
                series("Survey AUV", survey),
                series("Beacon vehicle", beacon),
            ],
            markers: vec![("Start".to_owned(), (0.0, 0.0))],
            regions: vec![],
            errors: vec![series("Survey AUV", error)],
        }
    }

    #[test]
    fn geofences_are_drawn_and_framed() {
        let dir = ScratchDir::new("regions");
        let mut figure = sample_figure();
        let plain =
            std::fs::read_to_string(&write_figure(&figure, &dir.0.join("plain")).unwrap()[0])
                .unwrap();
        figure.regions = vec![
            Region {
                label: "Geofence 0 (keep in)".into(),
                polygon: vec![
                    (-200.0, -50.0),
                    (600.0, -50.0),
                    (600.0, 650.0),
                    (-200.0, 650.0),
                ],
                kind: RegionKind::KeepIn,
            },
            Region {
                label: "Geofence 1 (keep out)".into(),
                // Far beyond every path: the panel must grow to show it.
                polygon: vec![(2000.0, 2000.0), (2100.0, 2000.0), (2050.0, 2100.0)],
                kind: RegionKind::KeepOut,
            },
        ];
        let svg =
            std::fs::read_to_string(&write_figure(&figure, &dir.0.join("fenced")).unwrap()[0])
                .unwrap();
        for text in ["Geofence 0 (keep in)", "Geofence 1 (keep out)"] {
            assert!(svg.contains(text), "SVG lacks the legend entry {text:?}");
            assert!(!plain.contains(text));
        }
        let polygons = |svg: &str, colour: &str| {
            svg.lines()
                .filter(|l| l.contains("<polygon") && l.contains(colour))
                .count()
        };
        // One filled polygon each (plus none before), in its kind's colour.
        assert_eq!(polygons(&svg, "#2CA02C"), 1, "{svg}");
        assert_eq!(polygons(&svg, "#D62728"), 1);
        assert_eq!(polygons(&plain, "#2CA02C") + polygons(&plain, "#D62728"), 0);
        // The panel grew to show the keep-out area far beyond the paths: plotters clips what lies
        // outside the panel to its edge, which would flatten the triangle.
        let keep_out = svg
            .lines()
            .find(|l| l.contains("<polygon") && l.contains("#D62728"))
            .expect("a keep-out polygon");
        let points = keep_out.split("points=\"").nth(1).expect("points");
        let v: Vec<(f64, f64)> = points
            .split('"')
            .next()
            .unwrap()
            .split_whitespace()
            .map(|xy| {
                let (x, y) = xy.split_once(',').expect("x,y");
                (x.parse().unwrap(), y.parse().unwrap())
            })
            .collect();
        assert_eq!(v.len(), 3, "{keep_out}");
        let area_px = 0.5
            * ((v[1].0 - v[0].0) * (v[2].1 - v[0].1) - (v[2].0 - v[0].0) * (v[1].1 - v[0].1)).abs();
        assert!(
            area_px > 50.0,
            "the keep-out area is not in view: {keep_out}"
        );
    }

    fn png_dimensions(bytes: &[u8]) -> Option<(u32, u32)> {
        const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
        if bytes.len() < 24 || &bytes[..8] != SIGNATURE || &bytes[12..16] != b"IHDR" {
            return None;
        }
        let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
        Some((be(&bytes[16..20]), be(&bytes[20..24])))
    }

    #[test]
    fn writes_svg_and_png() {
        let dir = ScratchDir::new("full");
        let stem = dir.0.join("fig1");
        let files = write_figure(&sample_figure(), &stem).expect("write figure");
        assert_eq!(files, vec![dir.0.join("fig1.svg"), dir.0.join("fig1.png")]);

        let png = std::fs::read(&files[1]).expect("read png");
        assert_eq!(png_dimensions(&png), Some(FIGURE_SIZE));
        assert!(
            png.len() > 8 * 1024,
            "PNG suspiciously small: {} bytes",
            png.len()
        );

        let svg = std::fs::read_to_string(&files[0]).expect("read svg");
        for text in [
            "Test mission figure",
            "Path of survey AUV and beacon vehicle",
            "Survey AUV",
            "Beacon vehicle",
            "Start",
            "X Position / m",
            "Y Position / m",
            "Time / s",
            "Error / m",
        ] {
            assert!(svg.contains(text), "SVG lacks text {text:?}");
        }
    }

    #[test]
    fn degenerate_figures_do_not_panic() {
        let dir = ScratchDir::new("degenerate");
        let figures = [
            Figure::default(),
            Figure {
                title: "Single points".to_owned(),
                paths: vec![series("Survey AUV", vec![(3.0, 4.0)]), series("", vec![])],
                markers: vec![("Nowhere".to_owned(), (f64::NAN, 1.0))],
                regions: vec![Region {
                    label: "Degenerate".into(),
                    polygon: vec![(0.0, 0.0), (f64::NAN, 1.0), (1.0, 1.0)],
                    kind: RegionKind::KeepOut,
                }],
                errors: vec![series("Survey AUV", vec![(0.0, 0.0)])],
            },
        ];
        for (i, figure) in figures.iter().enumerate() {
            let files = write_figure(figure, &dir.0.join(format!("fig{i}"))).expect("write figure");
            assert!(files.iter().all(|f| f.is_file()));
        }
    }

    #[test]
    fn creates_missing_directories_and_reports_failures() {
        let dir = ScratchDir::new("dirs");
        let nested = dir.0.join("a").join("b").join("fig");
        write_figure(&Figure::default(), &nested).expect("write into new directories");
        assert!(with_suffix(&nested, "png").is_file());

        let blocker = dir.0.join("blocker");
        std::fs::write(&blocker, b"not a directory").expect("write blocker file");
        let err = write_figure(&Figure::default(), &blocker.join("fig"))
            .expect_err("a file in the way must be an error");
        assert!(
            format!("{err:#}").contains("blocker"),
            "unhelpful error: {err:#}"
        );
    }

    #[test]
    fn path_ranges_have_equal_scale() {
        let extent = Extent::of([(0.0, 0.0), (500.0, 100.0)]);
        let pixels = (801, 401);
        let (x, y) = equal_aspect_ranges(extent, pixels);
        let x_scale = (x.end - x.start) / 800.0;
        let y_scale = (y.end - y.start) / 400.0;
        assert!((x_scale - y_scale).abs() < 1e-9);
        assert!(x.start < 0.0 && x.end > 500.0 && y.start < 0.0 && y.end > 100.0);

        let (x, y) = equal_aspect_ranges(Extent::of([(7.0, 7.0)]), pixels);
        assert!(x.start < 7.0 && 7.0 < x.end && y.start < 7.0 && 7.0 < y.end);
    }

    #[test]
    fn tick_labels_are_trimmed() {
        assert_eq!(format_tick(&600.0), "600");
        assert_eq!(format_tick(&-200.0), "-200");
        assert_eq!(format_tick(&2.5), "2.5");
        assert_eq!(format_tick(&(0.1 + 0.2)), "0.3");
        assert_eq!(format_tick(&-1e-12), "0");
    }

    #[test]
    fn colours_follow_labels() {
        let mut colours = Colours::default();
        let auv = colours.get("AUV");
        let beacon = colours.get("Beacon");
        assert_ne!(auv, beacon);
        assert_eq!(colours.get("AUV"), auv);
        assert_ne!(colours.get(""), colours.get(""));
    }

    #[test]
    fn caption_counts_survey_paths() {
        let one = [series("Survey AUV", vec![]), series("Beacon", vec![])];
        let two = [
            series("AUV 1", vec![]),
            series("AUV 2", vec![]),
            series("beacon vehicle", vec![]),
        ];
        assert_eq!(
            path_panel_caption(&one),
            "Path of survey AUV and beacon vehicle"
        );
        assert_eq!(
            path_panel_caption(&two),
            "Path of survey AUVs and beacon vehicle"
        );
    }
}
