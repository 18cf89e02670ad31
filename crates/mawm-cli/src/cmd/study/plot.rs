//! Pictures of a study, as SVG and PNG: the learning curves (mean evaluation return against
//! agent steps, the 95 % interval as a band, one colour per variant and one panel per
//! environment) and, beside them, the final score of every seed (a strip plot: one column per
//! variant, a dot per seed labelled with its number, the mean and its 95 % interval as a bar).
//!
//! plotters measures (SVG) and rasterises (PNG) the labels with a TrueType font found at run
//! time — `MAWM_FONT`, else DejaVu Sans or Liberation Sans where Debian-like systems keep them —
//! through ab_glyph, so nothing links against fontconfig or freetype. Without a font no
//! picture is drawn and the report says which package to install.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::report::{CurvePoint, EnvRow, Normalization, Report};

/// Where the PNG's font may be.
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// What [`draw`] wrote.
#[derive(Debug, Clone, Default)]
pub struct Written {
    pub svg: Option<PathBuf>,
    pub png: Option<PathBuf>,
    /// Why no picture was drawn, if none was.
    pub skipped: Option<String>,
}

/// Draws the curves of `r` to `stem.svg` and `stem.png`. Nothing is written when the report
/// has no curve points.
pub fn draw(r: &Report, stem: &Path) -> Result<Written> {
    if r.curves.is_empty() {
        return Ok(Written::default());
    }
    let envs = first_seen(r.curves.iter().map(|c| &c.env));
    let size = (520 * envs.len() as u32, 380);
    render(
        stem,
        size,
        |a| draw_on(a, r, &envs),
        |a| draw_on(a, r, &envs),
    )
}

/// Writes `stem.svg` and `stem.png` of `size`, drawn by `svg_draw` and `png_draw` (the same
/// drawing on the two backends); nothing, and the reason, without a font for the labels.
fn render(
    stem: &Path,
    size: (u32, u32),
    svg_draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
    png_draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<Written> {
    let mut w = Written::default();
    if let Err(why) = register_font() {
        w.skipped = Some(why);
        return Ok(w);
    }
    let svg = stem.with_extension("svg");
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        svg_draw(&root)?;
        root.present()
            .map_err(|e| anyhow!("writing {}: {e}", svg.display()))?;
    }
    w.svg = Some(svg);
    let png = stem.with_extension("png");
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        png_draw(&root)?;
        root.present()
            .map_err(|e| anyhow!("drawing the PNG: {e}"))?;
    }
    write_png(&png, size, &rgb)?;
    w.png = Some(png);
    Ok(w)
}

/// Draws the per-seed final scores of `r` to `stem.svg` and `stem.png`; nothing when no run
/// has finished.
pub fn draw_seeds(r: &Report, stem: &Path) -> Result<Written> {
    if r.envs.is_empty() {
        return Ok(Written::default());
    }
    let envs = first_seen(r.envs.iter().map(|e| &e.env));
    let size = (360 * envs.len() as u32, 380);
    render(
        stem,
        size,
        |a| draw_seeds_on(a, r, &envs),
        |a| draw_seeds_on(a, r, &envs),
    )
}

fn draw_seeds_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &Report,
    envs: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let variants = first_seen(r.envs.iter().map(|e| &e.variant));
    for (area, env) in root.split_evenly((1, envs.len())).iter().zip(envs) {
        let rows: Vec<&EnvRow> = r.envs.iter().filter(|e| &e.env == env).collect();
        draw_strip(area, env, &rows, &variants)?;
    }
    Ok(())
}

/// One environment's strip: each variant's seeds as dots (spread sideways by seed so that
/// equal scores stay apart), its mean as a bar with the 95 % interval.
fn draw_strip<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    env: &str,
    rows: &[&EnvRow],
    variants: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let refs = reference_lines(env);
    let values = rows
        .iter()
        .flat_map(|e| e.scores.iter().copied().chain([e.mean.lo, e.mean.hi]))
        .chain(refs.iter().map(|r| r.1));
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let pad = ((hi - lo).abs() * 0.06).max(0.5);
    let n = variants.len() as f64;
    let names = variants.to_vec();
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{env}: final score per seed"), ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(-0.5..(n - 0.5), (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(variants.len() * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
                names[i as usize].clone()
            } else {
                String::new()
            }
        })
        .y_desc("final evaluation return")
        .label_style(("sans-serif", 12))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()?;
    for (label, y) in &refs {
        let grey = RGBColor(150, 150, 150);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(-0.5, *y), (n - 0.5, *y)],
            grey.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Text::new(
            label.clone(),
            (-0.45, *y),
            ("sans-serif", 11).into_font().color(&grey),
        )))?;
    }
    for (i, v) in variants.iter().enumerate() {
        let Some(row) = rows.iter().find(|e| &e.variant == v) else {
            continue;
        };
        let color = Palette99::pick(i).to_rgba();
        let x = i as f64;
        // The mean and its interval, drawn under the dots.
        chart.draw_series([
            PathElement::new(
                vec![(x + 0.3, row.mean.lo), (x + 0.3, row.mean.hi)],
                color.stroke_width(2),
            ),
            PathElement::new(
                vec![(x - 0.3, row.mean.point), (x + 0.3, row.mean.point)],
                color.stroke_width(2),
            ),
        ])?;
        for (k, (&seed, &score)) in row.seed_ids.iter().zip(&row.scores).enumerate() {
            let dx = ((k % 7) as f64 - 3.0) * 0.05;
            chart.draw_series(std::iter::once(Circle::new(
                (x + dx, score),
                4,
                color.filled(),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                seed.to_string(),
                (x + dx + 0.03, score),
                ("sans-serif", 10).into_font().color(&BLACK),
            )))?;
        }
    }
    Ok(())
}

pub(super) fn write_png(path: &Path, (w, h): (u32, u32), rgb: &[u8]) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("writing {}", path.display()))
}

/// The distinct values in the order they first appear.
fn first_seen<'a>(items: impl Iterator<Item = &'a String>) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for x in items {
        if !v.contains(x) {
            v.push(x.clone());
        }
    }
    v
}

pub(super) fn register_font() -> Result<(), String> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("MAWM_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(FONT_PATHS.iter().map(PathBuf::from))
            .collect();
        let Some(bytes) = candidates.iter().find_map(|p| std::fs::read(p).ok()) else {
            return Err(format!(
                "no TrueType font for the labels (set MAWM_FONT=FILE.ttf, or install \
                 fonts-dejavu-core); looked in {}",
                FONT_PATHS.join(", ")
            ));
        };
        // plotters keeps registered fonts for the process's lifetime.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "the font file could not be parsed".to_string())
    })
    .clone()
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &Report,
    envs: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, envs.len()));
    let variants = first_seen(r.curves.iter().map(|c| &c.variant));
    for (area, env) in panels.iter().zip(envs) {
        let panel = Panel {
            caption: format!("{env} ({} study)", r.study),
            points: r.curves.iter().filter(|c| &c.env == env).collect(),
            refs: reference_lines(env),
            x_min: 0.0,
            x_desc: "agent steps",
            y_desc: "evaluation return (mean, 95 % CI)",
            y_digits: 0,
            y_range: return_range,
        };
        draw_panel(area, &panel, &variants)?;
    }
    Ok(())
}

/// Draws an offline study's moving-pixel error against the open-loop horizon to `stem.svg`
/// and `stem.png`, a panel per environment; nothing without world-model evaluations.
pub fn draw_wm(r: &Report, stem: &Path) -> Result<Written> {
    if r.world_model_curves.is_empty() {
        return Ok(Written::default());
    }
    let envs = first_seen(r.world_model_curves.iter().map(|c| &c.env));
    let cols = envs.len().min(3);
    let rows = envs.len().div_ceil(cols);
    let size = (440 * cols as u32, 340 * rows as u32);
    render(
        stem,
        size,
        |a| draw_wm_on(a, r, &envs, (rows, cols)),
        |a| draw_wm_on(a, r, &envs, (rows, cols)),
    )
}

fn draw_wm_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &Report,
    envs: &[String],
    grid: (usize, usize),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let variants = first_seen(r.world_model_curves.iter().map(|c| &c.variant));
    for (area, env) in root.split_evenly(grid).iter().zip(envs) {
        let panel = Panel {
            caption: env.clone(),
            points: r
                .world_model_curves
                .iter()
                .filter(|c| &c.env == env)
                .collect(),
            refs: Vec::new(),
            x_min: 1.0,
            x_desc: "open-loop horizon k",
            y_desc: "moving-pixel MSE (mean, 95 % CI)",
            y_digits: 3,
            y_range: error_range,
        };
        draw_panel(area, &panel, &variants)?;
    }
    Ok(())
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What one panel shows: each variant's mean curve over x in its 95 % band.
struct Panel<'a> {
    caption: String,
    points: Vec<&'a CurvePoint>,
    /// Dashed horizontal lines, labelled.
    refs: Vec<(String, f64)>,
    /// Where the x axis starts (it ends at the last point).
    x_min: f64,
    x_desc: &'static str,
    y_desc: &'static str,
    /// Decimals of the y labels.
    y_digits: usize,
    /// The y axis from the lowest and highest value drawn.
    y_range: fn(f64, f64) -> (f64, f64),
}

/// Returns: 5 % of the span (at least 0.5) on either side.
fn return_range(lo: f64, hi: f64) -> (f64, f64) {
    let pad = ((hi - lo).abs() * 0.05).max(0.5);
    (lo - pad, hi + pad)
}

/// An error: 8 % of the span (at least 2 % of the top) on either side, never below 0.
fn error_range(lo: f64, hi: f64) -> (f64, f64) {
    let pad = ((hi - lo).abs() * 0.08).max(hi.abs() * 0.02).max(1e-6);
    ((lo - pad).max(0.0), hi + pad)
}

/// One panel: each variant's mean curve in its 95 % band, over the dashed reference lines.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    variants: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let pts = &p.points;
    let x_max = pts.iter().map(|c| c.step).max().unwrap_or(1).max(1) as f64;
    let x_min = p.x_min;
    let lo = pts
        .iter()
        .map(|c| c.mean.lo)
        .chain(p.refs.iter().map(|r| r.1))
        .fold(f64::INFINITY, f64::min);
    let hi = pts
        .iter()
        .map(|c| c.mean.hi)
        .chain(p.refs.iter().map(|r| r.1))
        .fold(f64::NEG_INFINITY, f64::max);
    let (y_lo, y_hi) = (p.y_range)(lo, hi);
    // Labels with decimals need a wider column.
    let label_w = if p.y_digits == 0 { 48 } else { 56 };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.caption, ("sans-serif", 18))
        .margin(10)
        .margin_right(24)
        .x_label_area_size(36)
        .y_label_area_size(label_w)
        .build_cartesian_2d(x_min..x_max, y_lo..y_hi)?;
    let digits = p.y_digits;
    chart
        .configure_mesh()
        .x_desc(p.x_desc)
        .y_desc(p.y_desc)
        .label_style(("sans-serif", 12))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.digits$}"))
        .draw()?;
    for (k, (label, y)) in p.refs.iter().enumerate() {
        let color = if k == 0 {
            RGBColor(150, 150, 150)
        } else {
            RGBColor(60, 60, 60)
        };
        // Dashed: short segments along the line.
        let dash = (x_max - x_min) / 60.0;
        chart
            .draw_series((0..60).step_by(2).map(|j| {
                let x0 = x_min + j as f64 * dash;
                PathElement::new(vec![(x0, *y), (x0 + dash, *y)], color.stroke_width(1))
            }))?
            .label(label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 7, y)], color.stroke_width(1))
            });
    }
    for (i, v) in variants.iter().enumerate() {
        let line: Vec<&CurvePoint> = pts.iter().copied().filter(|c| &c.variant == v).collect();
        draw_curve(&mut chart, line, v, Palette99::pick(i).to_rgba())?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    Ok(())
}

/// The normalisation's two ends as reference lines (random and optimal or human scores),
/// except DMC's 0 and 1000, which would only flatten the curves.
fn reference_lines(env: &str) -> Vec<(String, f64)> {
    match Normalization::of(env) {
        Some(n) if !env.starts_with("dmc:") => {
            let top = if n.name == "human-normalised" {
                "human"
            } else {
                "optimal"
            };
            vec![
                (format!("random ({:.1})", n.low), n.low),
                (format!("{top} ({:.1})", n.high), n.high),
            ]
        }
        _ => Vec::new(),
    }
}

/// One variant's curve: its band (the interval's ends) and its mean line, labelled.
fn draw_curve<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    mut line: Vec<&CurvePoint>,
    label: &str,
    color: RGBAColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    if line.is_empty() {
        return Ok(());
    }
    line.sort_by_key(|c| c.step);
    let band: Vec<(f64, f64)> = line
        .iter()
        .map(|c| (c.step as f64, c.mean.hi))
        .chain(line.iter().rev().map(|c| (c.step as f64, c.mean.lo)))
        .collect();
    chart.draw_series(std::iter::once(Polygon::new(
        band,
        color.mix(0.18).filled(),
    )))?;
    chart
        .draw_series(LineSeries::new(
            line.iter().map(|c| (c.step as f64, c.mean.point)),
            color.stroke_width(2),
        ))?
        .label(label.to_string())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    Ok(())
}
