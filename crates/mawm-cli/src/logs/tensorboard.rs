//! TensorBoard event files (`events.out.tfevents.*`): every numeric metric as a scalar and the
//! image channels as PNG images, so a run's curves open where users of every DreamerV3
//! implementation already look. Written live by `mawm train --tensorboard` (next to the MCAP log)
//! and converted from an MCAP log by `mawm inspect LOG --tensorboard DIR`; both go through
//! [`TensorBoardRecorder`], so the two give the same tags and values.
//!
//! Format: TensorFlow's `Event` and `Summary` protos (only the fields TensorBoard reads; tag
//! numbers from `tensorflow/core/util/event.proto` and `framework/summary.proto`), each framed
//! as a TFRecord: length (u64 LE), masked CRC-32C of the length, the bytes, masked CRC-32C of them.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use mawm_core::trainer::recorder::Image;
use mawm_core::trainer::recorder::Recorder;
use prost::Message;
use serde_json::Value;

#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(oneof = "Payload", tags = "2, 4")]
    payload: Option<Payload>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum Payload {
    #[prost(float, tag = "2")]
    SimpleValue(f32),
    #[prost(message, tag = "4")]
    Image(SummaryImage),
}

#[derive(Clone, PartialEq, prost::Message)]
struct SummaryImage {
    #[prost(int32, tag = "1")]
    height: i32,
    #[prost(int32, tag = "2")]
    width: i32,
    /// 1 grey, 3 RGB.
    #[prost(int32, tag = "3")]
    colorspace: i32,
    #[prost(bytes = "vec", tag = "4")]
    encoded_image_string: Vec<u8>,
}

/// TFRecord's masked CRC-32C.
fn masked_crc(bytes: &[u8]) -> u32 {
    let c = crc32c::crc32c(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn now_secs() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Encodes an 8-bit RGB or grey image as PNG.
pub fn png(image: &Image) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, image.width, image.height);
        enc.set_color(if image.channels == 1 {
            png::ColorType::Grayscale
        } else {
            png::ColorType::Rgb
        });
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("PNG header")?;
        w.write_image_data(&image.data).context("PNG data")?;
    }
    Ok(out)
}

/// Decodes an 8-bit RGB or grey PNG (what [`png`] writes).
pub fn unpng(bytes: &[u8]) -> Result<Image> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .context("not a PNG")?;
    let mut data = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut data).context("PNG data")?;
    let channels = match (info.color_type, info.bit_depth) {
        (png::ColorType::Grayscale, png::BitDepth::Eight) => 1,
        (png::ColorType::Rgb, png::BitDepth::Eight) => 3,
        (c, d) => anyhow::bail!("a {c:?} {d:?} PNG (expected 8-bit RGB or grey)"),
    };
    data.truncate(info.buffer_size());
    Ok(Image {
        width: info.width,
        height: info.height,
        channels,
        data,
    })
}

/// One event file.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let secs = now_secs() as u64;
        let path = dir.join(format!(
            "events.out.tfevents.{secs}.mawm.{}",
            std::process::id()
        ));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .with_context(|| format!("creating {}", path.display()))?;
        let mut w = Self {
            out: BufWriter::new(file),
            path,
        };
        w.write(&Event {
            wall_time: now_secs(),
            step: 0,
            what: Some(What::FileVersion("brain.Event:2".into())),
        })?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: &Event) -> Result<()> {
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(&data)?;
        self.out.write_all(&masked_crc(&data).to_le_bytes())?;
        Ok(())
    }

    /// Scalars `(tag, value)` at `step`, in one event.
    pub fn scalars(&mut self, step: u64, wall_time: f64, values: &[(String, f64)]) -> Result<()> {
        let value = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| SummaryValue {
                tag: tag.clone(),
                payload: Some(Payload::SimpleValue(*v as f32)),
            })
            .collect::<Vec<_>>();
        if value.is_empty() {
            return Ok(());
        }
        self.write(&Event {
            wall_time,
            step: step as i64,
            what: Some(What::Summary(Summary { value })),
        })
    }

    /// An image (PNG-encoded) under `tag` at `step`.
    pub fn image(&mut self, tag: &str, step: u64, wall_time: f64, image: &Image) -> Result<()> {
        let encoded = png(image)?;
        self.write(&Event {
            wall_time,
            step: step as i64,
            what: Some(What::Summary(Summary {
                value: vec![SummaryValue {
                    tag: tag.to_string(),
                    payload: Some(Payload::Image(SummaryImage {
                        height: image.height as i32,
                        width: image.width as i32,
                        colorspace: image.channels as i32,
                        encoded_image_string: encoded,
                    })),
                }],
            })),
        })
    }

    pub fn flush(&mut self) -> Result<()> {
        self.out
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// The numeric fields of an event or metric message as `(channel/field, value)` tags: numbers
/// only (arrays such as an evaluation's per-episode returns, strings and flags are left out).
pub fn numeric_tags(channel: &str, value: &Value) -> Vec<(String, f64)> {
    let Some(o) = value.as_object() else {
        return Vec::new();
    };
    o.iter()
        .filter(|(k, _)| k.as_str() != "step")
        .filter_map(|(k, v)| v.as_f64().map(|x| (format!("{channel}/{k}"), x)))
        .collect()
}

/// A [`Recorder`] that writes TensorBoard events: scalars as `channel/name`, events' numeric
/// fields as `channel/field` (e.g. `eval/mean`, `episodes/return`), images as `channel`.
/// Write errors are kept and reported by [`TensorBoardRecorder::finish`] (a recorder cannot fail).
pub struct TensorBoardRecorder {
    writer: EventWriter,
    error: Option<String>,
    /// The wall time to stamp on the next message (`None`: now).
    wall_time: Option<f64>,
}

impl TensorBoardRecorder {
    pub fn create(dir: &Path) -> Result<Self> {
        Ok(Self {
            writer: EventWriter::create(dir)?,
            error: None,
            wall_time: None,
        })
    }

    /// Stamps the following messages with this wall time (a converted log keeps its times).
    pub fn set_wall_time(&mut self, secs: f64) {
        self.wall_time = Some(secs);
    }

    pub fn path(&self) -> &Path {
        self.writer.path()
    }

    fn keep(&mut self, r: Result<()>) {
        if let Err(e) = r {
            self.error.get_or_insert(format!("{e:#}"));
        }
    }

    fn wall(&self) -> f64 {
        self.wall_time.unwrap_or_else(now_secs)
    }

    /// Flushes and reports the first write error, if any.
    pub fn finish(&mut self) -> Result<()> {
        let r = self.writer.flush();
        self.keep(r);
        match self.error.take() {
            Some(e) => anyhow::bail!("TensorBoard events {}: {e}", self.path().display()),
            None => Ok(()),
        }
    }
}

impl Recorder for TensorBoardRecorder {
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]) {
        let tags: Vec<(String, f64)> = values
            .iter()
            .map(|(n, v)| (format!("{channel}/{n}"), *v))
            .collect();
        let r = self.writer.scalars(step, self.wall(), &tags);
        self.keep(r);
    }

    fn image(&mut self, channel: &str, step: u64, image: &Image) {
        let r = self.writer.image(channel, step, self.wall(), image);
        self.keep(r);
    }

    fn event(&mut self, channel: &str, step: u64, value: &Value) {
        let tags = numeric_tags(channel, value);
        let r = self.writer.scalars(step, self.wall(), &tags);
        self.keep(r);
    }

    fn flush(&mut self) -> mawm_core::Result<()> {
        let r = self.writer.flush();
        self.keep(r);
        Ok(())
    }
}

/// What [`convert`] wrote.
#[derive(Debug, Default, serde::Serialize)]
pub struct Converted {
    pub path: PathBuf,
    pub scalar_messages: u64,
    pub images: u64,
    /// Set when the log ended early (e.g. a killed run): everything up to there is converted.
    pub truncated: Option<String>,
}

/// Converts the MCAP log at `log` into a new event file in `dir`: every metric and event
/// channel's numeric fields as scalars and every image channel as images, at their steps and
/// with their logged wall times.
pub fn convert(log: &Path, dir: &Path) -> Result<Converted> {
    let bytes = std::fs::read(log).with_context(|| format!("reading {}", log.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        anyhow::bail!(
            "{} is not an MCAP log (it does not start with the MCAP magic bytes)",
            log.display()
        );
    }
    let mut rec = TensorBoardRecorder::create(dir)?;
    let mut out = Converted {
        path: rec.path().to_path_buf(),
        ..Default::default()
    };
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", log.display()))?;
    for msg in stream {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        let channel = msg.channel.topic.trim_start_matches('/');
        let value: Value = serde_json::from_slice(&msg.data)
            .with_context(|| format!("message on {} is not JSON", msg.channel.topic))?;
        rec.set_wall_time(msg.log_time as f64 / 1e9);
        let schema = msg.channel.schema.as_ref().map(|s| s.name.as_str());
        if let Some(kind @ ("foxglove.RawImage" | "foxglove.CompressedImage")) = schema {
            let (step, image) = image_of(&value, kind == "foxglove.CompressedImage")
                .with_context(|| format!("an image on {} is malformed", msg.channel.topic))?;
            rec.image(channel, step, &image);
            out.images += 1;
        } else {
            let step = value.get("step").and_then(Value::as_u64).unwrap_or(0);
            rec.event(channel, step, &value);
            out.scalar_messages += 1;
        }
    }
    rec.finish()?;
    Ok(out)
}

/// The step (from `frame_id` = `env_step_N`) and pixels of a logged `foxglove.CompressedImage`
/// (PNG) or, in logs written before PNG, `foxglove.RawImage`.
fn image_of(v: &Value, compressed: bool) -> Result<(u64, Image)> {
    use base64::Engine;
    let field = |k: &str| v.get(k).with_context(|| format!("no `{k}`"));
    let step = field("frame_id")?
        .as_str()
        .and_then(|f| f.strip_prefix("env_step_"))
        .and_then(|n| n.parse().ok())
        .context("`frame_id` is not env_step_N")?;
    let data = base64::engine::general_purpose::STANDARD
        .decode(field("data")?.as_str().context("`data` is not a string")?)
        .context("`data` is not base64")?;
    if compressed {
        let format = field("format")?;
        anyhow::ensure!(
            format.as_str() == Some("png"),
            "format {format} (expected png)"
        );
        return Ok((step, unpng(&data)?));
    }
    let number = |k: &str| -> Result<u32> {
        Ok(field(k)?
            .as_u64()
            .with_context(|| format!("`{k}` is not a number"))? as u32)
    };
    let (width, height) = (number("width")?, number("height")?);
    let channels = match field("encoding")?.as_str() {
        Some("mono8") => 1,
        Some("rgb8") => 3,
        other => anyhow::bail!("encoding {other:?} (expected mono8 or rgb8)"),
    };
    anyhow::ensure!(
        data.len() == (width * height * channels) as usize,
        "{} bytes for {width}×{height}×{channels}",
        data.len()
    );
    Ok((
        step,
        Image {
            width,
            height,
            channels,
            data,
        },
    ))
}

#[cfg(test)]
mod tests;
