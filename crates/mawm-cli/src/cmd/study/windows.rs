//! An offline study's world models side by side on the same held-out window: for each
//! environment, the recorded frames, each variant's open-loop prediction and its error, the GMM
//! mask and the masks predicted by the variants that have a motion predictor, at the horizons
//! of `mawm eval-wm`'s pictures, labelled. Composed from each run's
//! `eval-wm/DATASET/window-0.png` (the same window for every run: windows are taken in
//! episode order).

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
/// The label column and the header row.
const LABEL_W: u32 = 200;
const HEADER_H: u32 = 56;

/// One band of the composed picture: a label and the row of `TILE`-high pixels it shows.
struct Band<'a> {
    label: String,
    image: &'a Image,
    row: u32,
}

/// What one run's window picture is.
struct RunPicture {
    variant: String,
    image: Image,
}

/// The pictures of one seed's runs, one per variant, and the evaluation's window.
struct Window {
    seed: u64,
    runs: Vec<RunPicture>,
    context: i64,
    horizon: i64,
}

/// Writes `dir/windows-<env>.png` for every environment whose runs of one seed all have their
/// first window's picture; returns what was written (and why nothing was, without a font).
pub fn draw(plan: &Plan, dir: &Path) -> Result<Vec<(String, Written)>> {
    let mut out = Vec::new();
    let Some(offline) = &plan.offline else {
        return Ok(out);
    };
    for env in &plan.envs {
        let Some(heldout) = offline.heldout_of(env) else {
            continue;
        };
        let Some(w) = first_complete_seed(plan, env, &heldout)? else {
            continue;
        };
        let stem = dir.join(format!("windows-{}", dir_name(env)));
        let caption = format!(
            "{env}: held-out window 0, seed {}, open loop after {} recorded frames",
            w.seed, w.context
        );
        out.push((env.clone(), compose(&stem, &caption, &w.runs, w.horizon)?));
    }
    Ok(out)
}

/// The first seed whose runs of every variant have the picture.
fn first_complete_seed(plan: &Plan, env: &str, heldout: &Path) -> Result<Option<Window>> {
    'seeds: for &seed in &plan.seeds {
        let mut runs = Vec::new();
        let mut horizon = (0, 0);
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
            let text = std::fs::read_to_string(&metrics)
                .with_context(|| format!("reading {}", metrics.display()))?;
            let m: WmReport = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", metrics.display()))?;
            horizon = (m.context, m.horizon);
            runs.push(RunPicture {
                variant: v.name.clone(),
                image,
            });
        }
        if !runs.is_empty() {
            return Ok(Some(Window {
                seed,
                runs,
                context: horizon.0,
                horizon: horizon.1,
            }));
        }
    }
    Ok(None)
}

/// Whether band `row` of `image` has any pixel that is not black (a run without a motion
/// predictor leaves its predicted-mask band black).
fn band_is_drawn(image: &Image, row: u32) -> bool {
    let stride = (image.width * image.channels) as usize;
    let (a, b) = ((row * TILE) as usize, ((row + 1) * TILE) as usize);
    image
        .data
        .get(a * stride..b.min(image.height as usize) * stride)
        .is_some_and(|d| d.iter().any(|&x| x > 0))
}

fn bands(runs: &[RunPicture]) -> Vec<Band<'_>> {
    let mut bands = vec![Band {
        label: PICTURE_ROWS[0].to_string(),
        image: &runs[0].image,
        row: 0,
    }];
    for r in runs {
        bands.push(Band {
            label: format!("{}: {}", r.variant, PICTURE_ROWS[1]),
            image: &r.image,
            row: 1,
        });
    }
    for r in runs {
        bands.push(Band {
            label: format!("{}: {}", r.variant, PICTURE_ROWS[2]),
            image: &r.image,
            row: 2,
        });
    }
    bands.push(Band {
        label: PICTURE_ROWS[3].to_string(),
        image: &runs[0].image,
        row: 3,
    });
    for r in runs.iter().filter(|r| band_is_drawn(&r.image, 4)) {
        bands.push(Band {
            label: format!("{}: {}", r.variant, PICTURE_ROWS[4]),
            image: &r.image,
            row: 4,
        });
    }
    bands
}

fn compose(stem: &Path, caption: &str, runs: &[RunPicture], horizon: i64) -> Result<Written> {
    let mut w = Written::default();
    if let Err(why) = register_font() {
        w.skipped = Some(why);
        return Ok(w);
    }
    let cols = picture_horizons(horizon);
    let width = runs.iter().map(|r| r.image.width).min().unwrap_or(0);
    let n = (width / TILE).min(cols.len() as u32);
    if n == 0
        || runs
            .iter()
            .any(|r| r.image.channels != 3 || r.image.height < 5 * TILE)
    {
        w.skipped = Some("the window pictures are not eval-wm's 5-band RGB grids".into());
        return Ok(w);
    }
    let bands = bands(runs);
    let size = (
        LABEL_W + n * (TILE + 4),
        HEADER_H + bands.len() as u32 * (TILE + 4),
    );
    let mut rgb = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| anyhow!("drawing the window picture: {e}"))?;
        let text = |s: &str, at: (i32, i32), px: u32| {
            root.draw(&Text::new(
                s.to_string(),
                at,
                ("sans-serif", px).into_font().color(&BLACK),
            ))
            .map_err(|e| anyhow!("drawing the window picture: {e}"))
        };
        text(caption, (8, 6), 16)?;
        for (c, k) in cols.iter().take(n as usize).enumerate() {
            let x = (LABEL_W + c as u32 * (TILE + 4) + TILE / 2 - 18) as i32;
            text(&format!("k = {k}"), (x, HEADER_H as i32 - 22), 14)?;
        }
        for (b, band) in bands.iter().enumerate() {
            let y = (HEADER_H + b as u32 * (TILE + 4) + TILE / 2 - 8) as i32;
            text(&band.label, (8, y), 14)?;
        }
        root.present()
            .map_err(|e| anyhow!("drawing the window picture: {e}"))?;
    }
    for (b, band) in bands.iter().enumerate() {
        for c in 0..n {
            blit(
                &mut rgb,
                size.0,
                band.image,
                (c * TILE, band.row * TILE),
                (LABEL_W + c * (TILE + 4), HEADER_H + b as u32 * (TILE + 4)),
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
    for (env, w) in written {
        if let Some(p) = &w.png {
            let rel: PathBuf = p.strip_prefix(dir).map_or(p.clone(), Path::to_path_buf);
            s += &format!("\n![{env}: one held-out window]({})\n", rel.display());
        }
    }
    if !s.is_empty() {
        s.insert_str(
            0,
            "\n## The same held-out window, imagined by each world model\n\nEach column is the \
             frame k steps into open-loop imagination with the recorded actions; the errors \
             are absolute per-pixel differences from the recorded frame.\n",
        );
    }
    s
}
