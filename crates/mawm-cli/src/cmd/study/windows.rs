//! An offline study's world models side by side on the same held-out window, composed from each
//! run's `eval-wm/DATASET/window-0.png` (the same window for every run: windows are taken in
//! episode order), labelled:
//! - `windows-<env>.png`: the recorded frames, each variant's open-loop prediction and its
//!   error, the GMM mask and the masks predicted by the variants that have a motion predictor,
//!   at the horizons of `mawm eval-wm`'s pictures;
//! - `shifts-<env>.png` (studies with shifts): a row per held-out set, clean and each shift, with
//!   the recorded frames and each variant's prediction at horizons 1, 5 and 15.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;

use super::plan::{dir_name, Plan};
use super::plot::{register_font, write_png, Written};
use crate::cmd::eval_wm::{out_dir_of, picture_horizons, Report as WmReport, PICTURE_ROWS};
use crate::logs::tensorboard::unpng;
use mawm_core::trainer::recorder::Image;

/// One 64 × 64 frame at 2 × 2 in the eval-wm pictures.
const TILE: u32 = 128;
/// Between tiles.
const GAP: u32 = 4;
/// The label column and the header row.
const LABEL_W: u32 = 200;
const HEADER_H: u32 = 56;
/// The horizons of the shift picture's columns.
const SHIFT_HORIZONS: [i64; 3] = [1, 5, 15];

/// One run's picture of the first window.
struct RunPicture {
    variant: String,
    image: Image,
    /// Whether the variant has a motion predictor (else its predicted-mask band is empty).
    predicts_masks: bool,
}

/// The pictures of one seed's runs on one dataset, one per variant, and the evaluation's window.
struct Window {
    seed: u64,
    runs: Vec<RunPicture>,
    context: i64,
    horizon: i64,
}

/// A tile of an eval-wm picture: its band (row) and its column.
#[derive(Clone, Copy)]
struct Tile<'a> {
    image: &'a Image,
    band: u32,
    col: u32,
}

/// A labelled picture: column headings, and rows of tiles with a label each.
struct Grid<'a> {
    caption: String,
    columns: Vec<String>,
    rows: Vec<(String, Vec<Tile<'a>>)>,
}

/// Writes the pictures for every environment whose runs of one seed all have their first
/// window's picture; returns what was written (and why nothing was, without a font).
pub fn draw(plan: &Plan, dir: &Path) -> Result<Vec<(String, Written)>> {
    let mut out = Vec::new();
    let Some(offline) = &plan.offline else {
        return Ok(out);
    };
    for env in &plan.envs {
        let Some(heldout) = offline.heldout_of(env) else {
            continue;
        };
        let Some(w) = first_complete_seed(plan, env, &heldout, &plan.seeds)? else {
            continue;
        };
        let stem = dir.join(format!("windows-{}", dir_name(env)));
        if let Some(grid) = window_grid(env, &w) {
            out.push((format!("{env}: one held-out window"), render(&stem, &grid)?));
        }
        // The shifts: the clean window's seed first, so that every row is the same runs.
        let mut sets = vec![("clean".to_string(), w)];
        for (shift, d) in offline.shifted_heldouts_of(env) {
            if let Some(s) = first_complete_seed(plan, env, &d, &[sets[0].1.seed])? {
                sets.push((shift, s));
            }
        }
        if sets.len() > 1 {
            let stem = dir.join(format!("shifts-{}", dir_name(env)));
            let grid = shift_grid(env, &sets);
            out.push((
                format!("{env}: the window under each shift"),
                render(&stem, &grid)?,
            ));
        }
    }
    Ok(out)
}

/// The first of `seeds` whose runs of every variant have the picture of `heldout`.
fn first_complete_seed(
    plan: &Plan,
    env: &str,
    heldout: &Path,
    seeds: &[u64],
) -> Result<Option<Window>> {
    'seeds: for &seed in seeds {
        let mut runs = Vec::new();
        let mut window = (0, 0);
        for v in &plan.variants {
            let Some(r) = plan
                .runs
                .iter()
                .find(|r| r.env == env && r.variant == v.name && r.seed == seed)
            else {
                continue 'seeds;
            };
            let out = out_dir_of(&plan.dir_of(r), heldout);
            let (png, metrics) = (out.join("window-0.png"), out.join("metrics.json"));
            if !png.is_file() || !metrics.is_file() {
                continue 'seeds;
            }
            let bytes =
                std::fs::read(&png).with_context(|| format!("reading {}", png.display()))?;
            let image = unpng(&bytes).with_context(|| format!("decoding {}", png.display()))?;
            if image.channels != 3 || image.height < 5 * TILE || image.width < TILE {
                anyhow::bail!(
                    "{} is not one of eval-wm's 5-band RGB pictures",
                    png.display()
                );
            }
            let text = std::fs::read_to_string(&metrics)
                .with_context(|| format!("reading {}", metrics.display()))?;
            let m: WmReport = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", metrics.display()))?;
            window = (m.context, m.horizon);
            runs.push(RunPicture {
                variant: v.name.clone(),
                image,
                predicts_masks: v.config(env)?.wm.motion_predictor,
            });
        }
        if !runs.is_empty() {
            return Ok(Some(Window {
                seed,
                runs,
                context: window.0,
                horizon: window.1,
            }));
        }
    }
    Ok(None)
}

/// The columns of a picture `width` pixels wide that show horizons up to `horizon`.
fn columns_of(width: u32, horizon: i64) -> Vec<i64> {
    let mut cols = picture_horizons(horizon);
    cols.truncate((width / TILE) as usize);
    cols
}

fn window_grid<'a>(env: &str, w: &'a Window) -> Option<Grid<'a>> {
    let width = w.runs.iter().map(|r| r.image.width).min()?;
    let cols = columns_of(width, w.horizon);
    let row = |image: &'a Image, band: u32| -> Vec<Tile<'a>> {
        (0..cols.len() as u32)
            .map(|col| Tile { image, band, col })
            .collect()
    };
    let first = &w.runs[0].image;
    let mut rows = vec![(PICTURE_ROWS[0].to_string(), row(first, 0))];
    for band in [1, 2] {
        for r in &w.runs {
            let label = format!("{}: {}", r.variant, PICTURE_ROWS[band as usize]);
            rows.push((label, row(&r.image, band)));
        }
    }
    rows.push((PICTURE_ROWS[3].to_string(), row(first, 3)));
    for r in w.runs.iter().filter(|r| r.predicts_masks) {
        rows.push((
            format!("{}: {}", r.variant, PICTURE_ROWS[4]),
            row(&r.image, 4),
        ));
    }
    Some(Grid {
        caption: format!(
            "{env}: held-out window 0, seed {}, open loop after {} recorded frames",
            w.seed, w.context
        ),
        columns: cols.iter().map(|k| format!("k = {k}")).collect(),
        rows,
    })
}

fn shift_grid<'a>(env: &str, sets: &'a [(String, Window)]) -> Grid<'a> {
    let w = &sets[0].1;
    let cols = columns_of(w.runs[0].image.width, w.horizon);
    let ks: Vec<(i64, u32)> = SHIFT_HORIZONS
        .iter()
        .filter_map(|k| Some((*k, cols.iter().position(|c| c == k)? as u32)))
        .collect();
    let mut columns: Vec<String> = ks.iter().map(|(k, _)| format!("recorded k={k}")).collect();
    for r in &w.runs {
        columns.extend(ks.iter().map(|(k, _)| format!("{} k={k}", r.variant)));
    }
    let rows = sets
        .iter()
        .map(|(name, s)| {
            let mut tiles: Vec<Tile<'a>> = ks
                .iter()
                .map(|&(_, col)| Tile {
                    image: &s.runs[0].image,
                    band: 0,
                    col,
                })
                .collect();
            for r in &s.runs {
                tiles.extend(ks.iter().map(|&(_, col)| Tile {
                    image: &r.image,
                    band: 1,
                    col,
                }));
            }
            (name.clone(), tiles)
        })
        .collect();
    Grid {
        caption: format!(
            "{env}: held-out window 0 clean and under each shift, seed {}: recorded and imagined frames",
            w.seed
        ),
        columns,
        rows,
    }
}

/// Draws `grid` to `stem.png`: the labels with plotters, then the tiles copied in.
fn render(stem: &Path, grid: &Grid) -> Result<Written> {
    let mut w = Written::default();
    if let Err(why) = register_font() {
        w.skipped = Some(why);
        return Ok(w);
    }
    let n = grid.columns.len() as u32;
    let size = (
        LABEL_W + n * (TILE + GAP),
        HEADER_H + grid.rows.len() as u32 * (TILE + GAP),
    );
    let mut rgb = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        let fail = |e| anyhow!("drawing {}: {e}", stem.display());
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let text = |s: &str, at: (i32, i32), px: u32| {
            root.draw(&Text::new(
                s.to_string(),
                at,
                ("sans-serif", px).into_font().color(&BLACK),
            ))
            .map_err(|e| fail(e.to_string()))
        };
        text(&grid.caption, (8, 6), 16)?;
        for (c, label) in grid.columns.iter().enumerate() {
            let x = (LABEL_W + c as u32 * (TILE + GAP) + 4) as i32;
            text(label, (x, HEADER_H as i32 - 22), 13)?;
        }
        for (r, (label, _)) in grid.rows.iter().enumerate() {
            let y = (HEADER_H + r as u32 * (TILE + GAP) + TILE / 2 - 8) as i32;
            text(label, (8, y), 14)?;
        }
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    for (r, (_, tiles)) in grid.rows.iter().enumerate() {
        for (c, t) in tiles.iter().enumerate() {
            blit(
                &mut rgb,
                size.0,
                t.image,
                (t.col * TILE, t.band * TILE),
                (
                    LABEL_W + c as u32 * (TILE + GAP),
                    HEADER_H + r as u32 * (TILE + GAP),
                ),
            );
        }
    }
    let png = stem.with_extension("png");
    write_png(&png, size, &rgb)?;
    w.png = Some(png);
    Ok(w)
}

/// Copies the `TILE` × `TILE` square of `src` at `from` into the RGB buffer `dst` (`dst_w`
/// pixels wide) at `to`.
fn blit(dst: &mut [u8], dst_w: u32, src: &Image, from: (u32, u32), to: (u32, u32)) {
    for y in 0..TILE {
        let s = (((from.1 + y) * src.width + from.0) * 3) as usize;
        let d = (((to.1 + y) * dst_w + to.0) * 3) as usize;
        let len = (TILE * 3) as usize;
        if let (Some(src), Some(dst)) = (src.data.get(s..s + len), dst.get_mut(d..d + len)) {
            dst.copy_from_slice(src);
        }
    }
}

/// The markdown that shows the pictures `draw` wrote (paths relative to the report).
pub fn markdown(written: &[(String, Written)], dir: &Path) -> String {
    let mut s = String::new();
    for (what, w) in written {
        if let Some(p) = &w.png {
            let rel: PathBuf = p.strip_prefix(dir).map_or(p.clone(), Path::to_path_buf);
            s += &format!("\n![{what}]({})\n", rel.display());
        }
    }
    if !s.is_empty() {
        s.insert_str(
            0,
            "\n## The same held-out window, imagined by each world model\n\nEach column is the \
             frame k steps into open-loop imagination with the recorded actions; the errors \
             are absolute per-pixel differences from the recorded frame. Under a shift, the \
             same trajectory recorded with other pixels.\n",
        );
    }
    s
}
