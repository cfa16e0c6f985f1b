//! The figures drawn with plotters (feature `figures`). The font is embedded (DejaVu Sans)
//! so figures look the same on machines without system fonts.
use super::{colors, BoxPanel, Panel, PathPanel};
use anyhow::{anyhow, Result};
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../../../assets/DejaVuSans.ttf"),
        )
        .unwrap_or_else(|_| panic!("the embedded DejaVu Sans font is valid"));
    });
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// Finite, and positive on a log axis.
fn usable(v: f64, log: bool) -> bool {
    v.is_finite() && (!log || v > 0.0)
}

/// The largest magnitude (and on a log axis the inverse of the smallest) an axis spans. A
/// diverged model's series reaches 1e308, where the padding and headroom overflow to
/// infinity and plotters' tick search never ends; values beyond are drawn at this bound,
/// pinned to the frame, which shows a divergence as plainly as any number could.
const AXIS_LIMIT: f64 = 1e100;

/// `v` within the drawable range of its axis ([`AXIS_LIMIT`]).
fn bounded(v: f64, log: bool) -> f64 {
    if log {
        v.clamp(1.0 / AXIS_LIMIT, AXIS_LIMIT)
    } else {
        v.clamp(-AXIS_LIMIT, AXIS_LIMIT)
    }
}

fn y_range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| usable(*v, log)).map(|v| bounded(v, log)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (a, b) = (lo.log10().floor(), hi.log10().ceil());
        let b = if b <= a { a + 1.0 } else { b };
        (10f64.powf(a), 10f64.powf(b))
    } else {
        let pad = ((hi - lo) * 0.05).max(1e-9 * hi.abs().max(1.0));
        (lo - pad, hi + pad)
    }
}

fn x_range(panel: &Panel) -> (f64, f64) {
    if !panel.categories.is_empty() {
        // Half a slot beyond the first and last category, so their markers and bands are
        // not cut at the frame.
        return (-0.5, panel.categories.len() as f64 - 0.5);
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for x in s.points.iter().map(|(x, _)| *x).filter(|x| x.is_finite()) {
            lo = lo.min(bounded(x, false));
            hi = hi.max(bounded(x, false));
        }
    }
    if !lo.is_finite() || hi <= lo {
        return (0.0, 1.0);
    }
    (lo, hi)
}

/// Axis tick text: at most three significant digits, trailing zeros trimmed, and values
/// within rounding noise of zero shown as 0.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.0e}");
        return s;
    }
    let decimals = (2 - a.log10().floor() as i32).clamp(0, 4) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Room above the data for the legend: a decade on a log axis, a quarter on a linear one.
fn headroom((lo, hi): (f64, f64), log: bool) -> (f64, f64) {
    if log {
        (lo, hi * 10.0)
    } else {
        (lo, hi + 0.25 * (hi - lo))
    }
}

/// Writes the figure file `path` through the workspace's one atomic writer: `draw` renders
/// into a temporary beside it (same extension: the encoder picks the format by it), which
/// is put in place only when complete. The encoder flushes its last bytes as it is dropped
/// and loses that error (a full disk), so the PNG's end is checked before the rename.
fn save(path: &Path, draw: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    delan_core::io::artifact::write_path_atomic(path, |tmp: &Path| {
        draw(tmp)?;
        let bytes = std::fs::read(tmp)?;
        if !bytes.ends_with(b"IEND\xaeB`\x82") {
            return Err(anyhow!(
                "the image encoder wrote {} bytes without the PNG's end (a write failed)",
                bytes.len()
            ));
        }
        Ok(())
    })?;
    Ok(())
}

/// A `cols`-column grid of `items` under a figure title, each drawn by `draw`.
fn grid_figure<T>(
    path: &Path,
    title: &str,
    items: &[T],
    cols: usize,
    panel_size: (u32, u32),
    draw: impl Fn(&DrawingArea<BitMapBackend, Shift>, &T) -> Result<()>,
) -> Result<()> {
    save(path, |tmp| {
        draw_grid_figure(tmp, title, items, cols, panel_size, draw)
    })
}

fn draw_grid_figure<T>(
    path: &Path,
    title: &str,
    items: &[T],
    cols: usize,
    panel_size: (u32, u32),
    draw: impl Fn(&DrawingArea<BitMapBackend, Shift>, &T) -> Result<()>,
) -> Result<()> {
    register_font();
    let cols = cols.max(1);
    let rows = items.len().div_ceil(cols);
    let size = (panel_size.0 * cols as u32, panel_size.1 * rows as u32 + 50);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let body = root.titled(title, (FONT, 22)).map_err(err)?;
    let areas = body.split_evenly((rows, cols));
    for (item, area) in items.iter().zip(areas.iter()) {
        draw(area, item)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The category name at an integer x of a categorical axis, blank between categories.
fn category_label(categories: &[String], v: f64) -> String {
    let i = v.round();
    if (v - i).abs() < 1e-6 && i >= 0.0 {
        categories.get(i as usize).cloned().unwrap_or_default()
    } else {
        String::new()
    }
}

/// Draws `panels` in a grid of `cols` columns under a figure title.
pub fn line_figure(
    path: &Path,
    title: &str,
    panels: &[Panel],
    cols: usize,
    panel_size: (u32, u32),
) -> Result<()> {
    grid_figure(path, title, panels, cols, panel_size, draw_line_panel)
}

fn draw_line_panel(area: &DrawingArea<BitMapBackend, Shift>, p: &Panel) -> Result<()> {
    let (x0, x1) = x_range(p);
    let values = p.series.iter().flat_map(|s| {
        s.points.iter().map(|(_, y)| *y).chain(
            s.band
                .iter()
                .flat_map(|b| b.iter().flat_map(|(_, l, h)| [*l, *h])),
        )
    });
    let (y0, y1) = y_range(values, p.log_y);
    let (y0, y1) = if p.series.iter().any(|s| !s.name.is_empty()) {
        headroom((y0, y1), p.log_y)
    } else {
        (y0, y1)
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&p.title, (FONT, 19))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(78);
    if p.log_y {
        let mut chart = builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(err)?;
        mesh(&mut chart, p)?;
        series(&mut chart, p, y0)?;
        legend(&mut chart, p)?;
    } else {
        let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
        mesh(&mut chart, p)?;
        series(&mut chart, p, y0)?;
        legend(&mut chart, p)?;
    }
    Ok(())
}

type Chart<'a, Y> =
    ChartContext<'a, BitMapBackend<'a>, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>;

fn mesh<Y>(chart: &mut Chart<'_, Y>, p: &Panel) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let cats = &p.categories;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.08));
    let name = |v: &f64| category_label(cats, *v);
    if cats.is_empty() {
        mesh.x_label_formatter(&|v| tick(*v)).draw().map_err(err)?;
    } else {
        // Ticks at the half slots too, labelled blank: only the categories get names.
        mesh.x_labels(2 * cats.len() + 1)
            .x_label_formatter(&name)
            .disable_x_mesh()
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

fn series<Y>(chart: &mut Chart<'_, Y>, p: &Panel, floor: f64) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (ylo, yhi) = {
        let r = chart.y_range();
        (r.start, r.end)
    };
    let log = p.log_y;
    let clamp = move |y: f64| {
        if usable(y, log) {
            y.clamp(ylo, yhi)
        } else {
            floor
        }
    };
    for &(a, b) in &p.shade {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a, ylo), (b, yhi)],
                BLACK.mix(0.07).filled(),
            )))
            .map_err(err)?;
    }
    for (x, label) in &p.marks {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(*x, ylo), (*x, yhi)],
                BLACK.mix(0.3),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                label.clone(),
                (*x, yhi),
                (FONT, 15).into_font().color(&BLACK),
            )))
            .map_err(err)?;
    }
    for s in &p.series {
        if let (Some(band), false) = (&s.band, s.joined) {
            // Error bars: a whisker per point with short caps.
            for &(x, l, h) in band {
                let (l, h) = (clamp(l), clamp(h));
                chart
                    .draw_series([
                        PathElement::new(vec![(x, l), (x, h)], s.color.stroke_width(2)),
                        PathElement::new(
                            vec![(x - 0.03, l), (x + 0.03, l)],
                            s.color.stroke_width(2),
                        ),
                        PathElement::new(
                            vec![(x - 0.03, h), (x + 0.03, h)],
                            s.color.stroke_width(2),
                        ),
                    ])
                    .map_err(err)?;
            }
        } else if let Some(band) = &s.band {
            let mut poly: Vec<(f64, f64)> = band.iter().map(|(x, l, _)| (*x, clamp(*l))).collect();
            poly.extend(band.iter().rev().map(|(x, _, h)| (*x, clamp(*h))));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, s.color.mix(0.18))))
                .map_err(err)?;
        }
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && usable(*y, log))
            .map(|(x, y)| (bounded(*x, false), y.clamp(ylo, yhi)))
            .collect();
        let style = s.color.stroke_width(s.width);
        let color = s.color;
        let anno = if !s.joined {
            // No line: an empty series that carries the legend entry.
            chart
                .draw_series(LineSeries::new(Vec::<(f64, f64)>::new(), style))
                .map_err(err)?
        } else if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(pts.clone(), 8, 5, style))
                .map_err(err)?
        } else {
            chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map_err(err)?
        };
        if !s.name.is_empty() {
            // A dashed line gets a dashed legend entry: two dashes with the line's gap.
            let dashed = s.dashed;
            anno.label(&s.name).legend(move |(x, y)| {
                let style = color.stroke_width(3);
                // Solid: the first segment spans the entry and the second is empty.
                let (end, start) = if dashed { (8, 13) } else { (22, 22) };
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (end, 0)], style)
                    + PathElement::new(vec![(start, 0), (22, 0)], style)
            });
        }
        if s.markers {
            chart
                .draw_series(
                    pts.iter()
                        .map(|&(x, y)| Circle::new((x, y), 4, color.filled())),
                )
                .map_err(err)?;
        }
    }
    Ok(())
}

fn legend<Y>(chart: &mut Chart<'_, Y>, p: &Panel) -> Result<()>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    if p.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Five-number summary drawn as a box: whiskers at the 5th/95th percentile.
#[derive(Clone, Copy, Debug)]
pub struct BoxStats {
    pub p5: f64,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub p95: f64,
}

impl BoxStats {
    pub fn of(values: &[f64]) -> Option<Self> {
        let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        let q = |p| super::super::stats::quantile(&v, p);
        Some(Self {
            p5: q(0.05),
            q1: q(0.25),
            median: q(0.5),
            q3: q(0.75),
            p95: q(0.95),
        })
    }
}

/// Draws box panels (log y) in a grid of `cols` columns.
pub fn box_figure(
    path: &Path,
    title: &str,
    panels: &[BoxPanel],
    cols: usize,
    panel_size: (u32, u32),
) -> Result<()> {
    grid_figure(path, title, panels, cols, panel_size, draw_box_panel)
}

fn draw_box_panel(area: &DrawingArea<BitMapBackend, Shift>, p: &BoxPanel) -> Result<()> {
    let all = p
        .groups
        .iter()
        .flat_map(|g| g.values.iter().flatten().copied());
    // The four-row legend needs about two decades above the data.
    let (y0, y1) = y_range(all, true);
    let y1 = y1 * 100.0;
    let k = p.categories.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 19))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(78)
        .build_cartesian_2d(-0.5..(k as f64 - 0.5), (y0..y1).log_scale())
        .map_err(err)?;
    let cats = p.categories.clone();
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .x_labels(2 * k + 1)
        .x_label_formatter(&|v: &f64| category_label(&cats, *v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .disable_x_mesh()
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.08))
        .draw()
        .map_err(err)?;
    let ng = p.groups.len().max(1) as f64;
    let slot = 0.8 / ng;
    for (gi, g) in p.groups.iter().enumerate() {
        let color = g.color;
        let mut first = true;
        for (ci, vals) in g.values.iter().enumerate() {
            let Some(b) = BoxStats::of(vals) else {
                continue;
            };
            let clamp = |y: f64| y.clamp(y0, y1);
            let xc = ci as f64 - 0.4 + slot * (gi as f64 + 0.5);
            let (xa, xb) = (xc - 0.38 * slot, xc + 0.38 * slot);
            let anno = chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(xa, clamp(b.q1)), (xb, clamp(b.q3))],
                    color.mix(0.35).filled(),
                )))
                .map_err(err)?;
            if first {
                anno.label(&g.name).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 18, y + 5)], color.filled())
                });
                first = false;
            }
            let stroke = color.stroke_width(2);
            chart
                .draw_series([
                    PathElement::new(
                        vec![(xa, clamp(b.median)), (xb, clamp(b.median))],
                        BLACK.stroke_width(2),
                    ),
                    PathElement::new(vec![(xc, clamp(b.p5)), (xc, clamp(b.q1))], stroke),
                    PathElement::new(vec![(xc, clamp(b.q3)), (xc, clamp(b.p95))], stroke),
                    PathElement::new(vec![(xa, clamp(b.q1)), (xb, clamp(b.q1))], stroke),
                    PathElement::new(vec![(xa, clamp(b.q3)), (xb, clamp(b.q3))], stroke),
                ])
                .map_err(err)?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(err)?;
    Ok(())
}

/// A grid of path panels with one row per `rows` entry (row label, panels). All panels
/// share one square extent so shapes compare across models.
pub fn path_figure(
    path: &Path,
    title: &str,
    rows: &[(String, Vec<PathPanel>)],
    axis: (&str, &str),
    cell: u32,
) -> Result<()> {
    save(path, |tmp| draw_path_figure(tmp, title, rows, axis, cell))
}

fn draw_path_figure(
    path: &Path,
    title: &str,
    rows: &[(String, Vec<PathPanel>)],
    axis: (&str, &str),
    cell: u32,
) -> Result<()> {
    register_font();
    let cols = rows.iter().map(|(_, p)| p.len()).max().unwrap_or(1).max(1);
    let label_w = 150u32;
    let size = (
        (label_w + cell * cols as u32).max(900),
        cell * rows.len() as u32 + 80,
    );
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let body = root.titled(title, (FONT, 22)).map_err(err)?;
    let (legend_area, body) = body.split_vertically(30);
    legend_area
        .draw(&Text::new(
            format!(
                "black: desired path, red: executed path; axes {} and {} in m",
                axis.0, axis.1
            ),
            (label_w as i32, 5),
            (FONT, 16).into_font(),
        ))
        .map_err(err)?;
    let (labels, grid) = body.split_horizontally(label_w);
    let label_cells = labels.split_evenly((rows.len().max(1), 1));
    let cells = grid.split_evenly((rows.len().max(1), cols));
    for (r, (name, panels)) in rows.iter().enumerate() {
        label_cells[r]
            .draw(&Text::new(
                name.clone(),
                (8, cell as i32 / 2 - 8),
                (FONT, 16).into_font(),
            ))
            .map_err(err)?;
        for (c, p) in panels.iter().enumerate() {
            let area = &cells[r * cols + c];
            let (mut xl, mut xh, mut yl, mut yh) = (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            );
            for (x, y) in p
                .desired
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| (bounded(x, false), bounded(y, false)))
            {
                xl = xl.min(x);
                xh = xh.max(x);
                yl = yl.min(y);
                yh = yh.max(y);
            }
            if !xl.is_finite() {
                continue;
            }
            // Centred on the desired path, wide enough for the executed one up to 3x.
            let half = ((xh - xl).max(yh - yl) * 0.5 * 1.6).max(1e-3);
            let (cx, cy) = ((xl + xh) / 2.0, (yl + yh) / 2.0);
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, (FONT, 15))
                .margin(6)
                .x_label_area_size(22)
                .y_label_area_size(40)
                .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_labels(3)
                .y_labels(3)
                .x_label_formatter(&|v| format!("{v:.1}"))
                .y_label_formatter(&|v| format!("{v:.1}"))
                .label_style((FONT, 11))
                .light_line_style(WHITE.mix(0.0))
                .bold_line_style(BLACK.mix(0.06))
                .draw()
                .map_err(err)?;
            let inside = |&(x, y): &(f64, f64)| {
                (x.clamp(cx - half, cx + half), y.clamp(cy - half, cy + half))
            };
            chart
                .draw_series(LineSeries::new(
                    p.desired.iter().map(inside),
                    colors::TRUTH.stroke_width(2),
                ))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    p.executed.iter().map(inside),
                    colors::DELAN.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Vertical bars: one panel, categories on x, one bar per group within a category.
pub fn bar_figure(
    path: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    groups: &[(String, RGBColor, Vec<f64>)],
    y_max: f64,
) -> Result<()> {
    save(path, |tmp| {
        draw_bar_figure(tmp, title, y_label, categories, groups, y_max)
    })
}

fn draw_bar_figure(
    path: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    groups: &[(String, RGBColor, Vec<f64>)],
    y_max: f64,
) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let k = categories.len().max(1);
    let cats = categories.to_vec();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 22))
        .margin(14)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(
            -0.5..(k as f64 - 0.5),
            // An absurd or non-finite bound would never finish its ticks either.
            0.0..if y_max.is_finite() && y_max > 0.0 {
                y_max.min(AXIS_LIMIT)
            } else {
                1.0
            },
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .y_desc(y_label)
        .x_labels(2 * k + 1)
        .x_label_formatter(&|v: &f64| category_label(&cats, *v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .disable_x_mesh()
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    let ng = groups.len().max(1) as f64;
    let slot = 0.8 / ng;
    for (gi, (name, color, values)) in groups.iter().enumerate() {
        let color = *color;
        chart
            .draw_series(values.iter().enumerate().map(|(ci, v)| {
                let xa = ci as f64 - 0.4 + slot * gi as f64 + 0.05 * slot;
                Rectangle::new([(xa, 0.0), (xa + 0.9 * slot, v.min(y_max))], color.filled())
            }))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], color.filled()));
        // The value above each bar, so a zero is visible as "0".
        chart
            .draw_series(values.iter().enumerate().map(|(ci, v)| {
                let xa = ci as f64 - 0.4 + slot * gi as f64 + 0.3 * slot;
                Text::new(
                    tick((v * 10.0).round() / 10.0),
                    (xa, v.min(y_max) + 0.06 * y_max),
                    (FONT, 15).into_font(),
                )
            }))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::{BoxGroup, Series};
    use super::*;

    #[test]
    fn ticks_are_short_and_clean() {
        assert_eq!(tick(-6e-17), "0");
        assert_eq!(tick(0.8), "0.8");
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(2.5), "2.5");
        assert_eq!(tick(1000.0), "1000");
        assert_eq!(tick(1e-5), "1e-5");
        assert_eq!(tick(1e6), "1e6");
    }

    fn is_png(path: &Path) -> bool {
        std::fs::read(path).is_ok_and(|b| b.len() > 1000 && b.starts_with(b"\x89PNG"))
    }

    /// A diverged model's numbers (±1e308, as issue 32 found) render within seconds on
    /// every kind of figure; plotters' tick search on the overflowing range never ended.
    #[test]
    fn diverged_series_at_1e308_render_in_bounded_time() {
        let dir = std::env::temp_dir().join(format!("delan-plot-huge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let d = dir.clone();
        std::thread::spawn(move || {
            let huge = vec![(0.0, -1e308), (1.0, 1e308), (2.0, 3.0)];
            for log_y in [false, true] {
                let panel = Panel {
                    title: "t".into(),
                    x_label: "x".into(),
                    y_label: "y".into(),
                    log_y,
                    series: vec![Series::line("a", colors::DELAN, huge.clone())
                        .with_band(vec![(0.0, -1e308, 1e308), (2.0, 1.0, 1e308)])],
                    shade: Vec::new(),
                    marks: Vec::new(),
                    categories: Vec::new(),
                };
                line_figure(
                    &d.join(format!("l{log_y}.png")),
                    "t",
                    &[panel],
                    1,
                    (300, 200),
                )
                .unwrap();
            }
            let bx = BoxPanel {
                title: "b".into(),
                x_label: "x".into(),
                y_label: "y".into(),
                categories: vec!["c".into()],
                groups: vec![BoxGroup {
                    name: "g".into(),
                    color: colors::FFNN,
                    values: vec![vec![1e-308, 1.0, 1e308]],
                }],
            };
            box_figure(&d.join("b.png"), "b", &[bx], 1, (300, 200)).unwrap();
            let path = PathPanel {
                title: "p".into(),
                desired: vec![(-1e308, 0.0), (1e308, 1e308)],
                executed: vec![(0.0, 1e308)],
            };
            path_figure(
                &d.join("p.png"),
                "p",
                &[("r".into(), vec![path])],
                ("x", "y"),
                200,
            )
            .unwrap();
            bar_figure(
                &d.join("bar.png"),
                "b",
                "y",
                &["c".into()],
                &[("g".into(), colors::PD, vec![1e308])],
                1e308,
            )
            .unwrap();
            tx.send(()).unwrap();
        });
        rx.recv_timeout(std::time::Duration::from_secs(60))
            .expect("drawing ±1e308 finished within 60 s");
        for f in ["lfalse.png", "ltrue.png", "b.png", "p.png", "bar.png"] {
            assert!(is_png(&dir.join(f)), "{f}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_figure_kind_renders() {
        let dir = std::env::temp_dir().join(format!("delan-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let line = dir.join("line.png");
        let panel = Panel {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_y: true,
            series: vec![Series::line(
                "a",
                colors::DELAN,
                vec![(1.0, 1e-3), (2.0, 0.0), (3.0, 1.0)],
            )
            .with_band(vec![(1.0, 1e-4, 1e-2), (3.0, 0.5, 2.0)])
            .with_markers()],
            shade: vec![(2.0, 3.0)],
            marks: vec![(1.5, "m".into())],
            categories: Vec::new(),
        };
        // The categorical form: separate conditions, error bars, a dashed fixed row.
        let categorical = Panel {
            categories: vec!["own".into(), "mirrored".into()],
            series: vec![
                Series::line("a", colors::DELAN, vec![(0.0, 1.0), (1.0, 2.0)])
                    .unjoined()
                    .with_band(vec![(0.0, 0.5, 2.0), (1.0, 1.0, 4.0)]),
                Series::line("pd", colors::PD, vec![(0.0, 9.0), (1.0, 9.0)]).dashed(),
            ],
            ..panel.clone()
        };
        line_figure(
            &dir.join("categorical.png"),
            "c",
            &[categorical],
            1,
            (300, 200),
        )
        .unwrap();
        assert!(is_png(&dir.join("categorical.png")));
        line_figure(
            &line,
            "title",
            &[
                panel.clone(),
                Panel {
                    log_y: false,
                    ..panel
                },
            ],
            2,
            (400, 300),
        )
        .unwrap();
        let boxes = dir.join("box.png");
        box_figure(
            &boxes,
            "boxes",
            &[BoxPanel {
                title: "b".into(),
                y_label: "y".into(),
                x_label: "x".into(),
                categories: vec!["a".into(), "b".into()],
                groups: vec![BoxGroup {
                    name: "g".into(),
                    color: colors::FFNN,
                    values: vec![vec![1.0, 2.0, 3.0], vec![]],
                }],
            }],
            1,
            (400, 300),
        )
        .unwrap();
        let paths = dir.join("paths.png");
        let p = PathPanel {
            title: "'a'".into(),
            desired: vec![(0.0, 0.0), (1.0, 1.0)],
            executed: vec![(0.0, 0.1), (f64::NAN, 0.0), (1.0, 0.9)],
        };
        path_figure(&paths, "paths", &[("row".into(), vec![p])], ("y", "z"), 150).unwrap();
        let bars = dir.join("bars.png");
        bar_figure(
            &bars,
            "bars",
            "%",
            &["a".into()],
            &[("g".into(), colors::PD, vec![50.0])],
            100.0,
        )
        .unwrap();
        for f in [&line, &boxes, &paths, &bars] {
            assert!(is_png(f), "{} is not a PNG", f.display());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
