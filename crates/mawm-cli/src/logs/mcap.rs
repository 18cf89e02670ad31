//! The MCAP recorder: one file per run with JSON channels (JSON schemas) for metrics, episode
//! summaries and evaluations, `foxglove.CompressedImage` (PNG) channels for images — a third
//! to a tenth of the raw pixels' base64 on these 64×64 frames — and the resolved config
//! and environment protocol as metadata. Chunked, indexed, with a summary section, so standard
//! readers (and Foxglove) open it; a killed process leaves it readable up to its last chunk.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use base64::Engine;
use mawm_core::trainer::recorder::Image;
use mawm_core::trainer::recorder::Recorder;
use serde_json::{json, Map, Value};

/// JSON schema of foxglove.CompressedImage (JSON encoding: `data` is base64).
const COMPRESSED_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.CompressedImage","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#;

pub struct McapRecorder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: HashMap<String, u16>,
    /// Schemas announced by the trainer's typed records (`mawm_core::trainer::metrics`), by topic.
    announced: HashMap<String, Value>,
    sequence: u32,
    path: PathBuf,
    /// The first write error; reported by `flush` / `finish` (Recorder methods cannot fail).
    error: Option<String>,
    pub messages: u64,
    last_flush: std::time::Instant,
}

/// A killed process loses at most this much of the log: the open chunk is closed this often.
const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_secs(20);

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl McapRecorder {
    /// Creates `path` (refusing to overwrite) and writes `metadata` records (name → JSON value).
    pub fn create(path: &Path, metadata: &[(&str, Value)]) -> Result<Self> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("creating log {}", path.display()))?;
        let opts = mcap::WriteOptions::new()
            .library(format!("mawm {}", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(256 * 1024));
        let mut writer = opts
            .create(BufWriter::new(file))
            .context("starting the MCAP log")?;
        for (name, value) in metadata {
            let mut map = BTreeMap::new();
            map.insert("json".to_string(), value.to_string());
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: name.to_string(),
                    metadata: map,
                })
                .context("writing MCAP metadata")?;
        }
        Ok(Self {
            writer: Some(writer),
            channels: HashMap::new(),
            announced: HashMap::new(),
            sequence: 0,
            path: path.to_path_buf(),
            error: None,
            messages: 0,
            last_flush: std::time::Instant::now(),
        })
    }

    fn channel(&mut self, topic: &str, schema_name: &str, schema: &str) -> Option<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Some(*id);
        }
        let w = self.writer.as_mut()?;
        let r = w
            .add_schema(schema_name, "jsonschema", schema.as_bytes())
            .and_then(|sid| w.add_channel(sid, topic, "json", &BTreeMap::new()));
        match r {
            Ok(id) => {
                self.channels.insert(topic.to_string(), id);
                Some(id)
            }
            Err(e) => {
                self.error
                    .get_or_insert(format!("adding channel {topic}: {e}"));
                None
            }
        }
    }

    fn write(&mut self, id: u16, value: &Value) {
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        let t = now_ns();
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        match w.write_to_known_channel(&header, value.to_string().as_bytes()) {
            Ok(()) => {
                self.messages += 1;
                if self.last_flush.elapsed() >= FLUSH_EVERY {
                    self.last_flush = std::time::Instant::now();
                    if let Err(e) = w.flush() {
                        self.error.get_or_insert(format!("flushing: {e}"));
                    }
                }
            }
            Err(e) => {
                self.error.get_or_insert(format!("writing a message: {e}"));
            }
        }
    }

    /// Finishes the file (summary section, indexes).
    pub fn finish(&mut self) -> Result<()> {
        if let Some(mut w) = self.writer.take() {
            w.finish()
                .with_context(|| format!("finishing {}", self.path.display()))?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner).context("flushing the MCAP log")?;
        }
        match self.error.take() {
            Some(e) => anyhow::bail!("MCAP log {}: {e}", self.path.display()),
            None => Ok(()),
        }
    }
}

/// A typed record's schema as its channel's: the record's fields plus the `step` every message
/// carries, and, on metric channels, `null` allowed for every number (a non-finite value is
/// written as null).
pub fn channel_schema(record: &Value, metrics: bool) -> Value {
    let mut s = record.clone();
    if let Some(props) = s.get_mut("properties").and_then(Value::as_object_mut) {
        if metrics {
            for p in props.values_mut() {
                if let Some(o) = p.as_object_mut() {
                    if let Some(t @ Value::String(_)) = o.get("type").cloned() {
                        o.insert("type".into(), json!([t, "null"]));
                    }
                }
            }
        }
        props.insert("step".into(), json!({"type": "integer", "minimum": 0}));
    }
    s
}

fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

impl Recorder for McapRecorder {
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]) {
        let topic = format!("/{channel}");
        if !self.channels.contains_key(&topic) {
            let schema = match self.announced.get(&topic) {
                Some(s) => channel_schema(s, true),
                None => {
                    // A channel without a typed record: the schema of its first message.
                    let mut props = Map::new();
                    props.insert("step".into(), json!({"type": "integer"}));
                    for (n, _) in values {
                        props.insert(n.to_string(), json!({"type": ["number", "null"]}));
                    }
                    json!({"title": channel, "type": "object", "properties": props})
                }
            };
            if self.channel(&topic, channel, &schema.to_string()).is_none() {
                return;
            }
        }
        let mut msg = Map::new();
        msg.insert("step".into(), json!(step));
        for (n, v) in values {
            msg.insert(n.to_string(), finite(*v));
        }
        let id = self.channels[&topic];
        self.write(id, &Value::Object(msg));
    }

    fn image(&mut self, channel: &str, step: u64, image: &Image) {
        let topic = format!("/{channel}");
        let Some(id) = self.channel(&topic, "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA)
        else {
            return;
        };
        let png = match crate::logs::tensorboard::png(image) {
            Ok(p) => p,
            Err(e) => {
                self.error
                    .get_or_insert(format!("encoding an image: {e:#}"));
                return;
            }
        };
        let t = now_ns();
        let msg = json!({
            "timestamp": {"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000},
            "frame_id": format!("env_step_{step}"),
            "format": "png",
            "data": base64::engine::general_purpose::STANDARD.encode(&png),
        });
        self.write(id, &msg);
    }

    fn schema(&mut self, channel: &str, schema: &Value) {
        self.announced.insert(format!("/{channel}"), schema.clone());
    }

    fn event(&mut self, channel: &str, step: u64, value: &Value) {
        let topic = format!("/{channel}");
        let schema = match self.announced.get(&topic) {
            Some(s) => channel_schema(s, false),
            None => json!({"title": channel, "type": "object"}),
        }
        .to_string();
        let Some(id) = self.channel(&topic, channel, &schema) else {
            return;
        };
        let mut v = value.clone();
        if let Some(o) = v.as_object_mut() {
            o.insert("step".into(), json!(step));
        }
        self.write(id, &v);
    }

    fn flush(&mut self) -> mawm_core::Result<()> {
        if let Some(w) = self.writer.as_mut() {
            if let Err(e) = w.flush() {
                self.error.get_or_insert(format!("flushing: {e}"));
            }
        }
        Ok(())
    }
}

/// What `mawm inspect` reports about a log.
#[derive(Debug, Default, serde::Serialize)]
pub struct LogSummary {
    pub path: String,
    pub channels: BTreeMap<String, ChannelSummary>,
    pub metadata: BTreeMap<String, Value>,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub messages: u64,
    /// Set when the file ended early (e.g. the process was killed): messages up to there count.
    pub truncated: Option<String>,
}

#[derive(Debug, Default, serde::Serialize)]
pub struct ChannelSummary {
    pub schema: String,
    pub messages: u64,
    /// Last value of every numeric field (metric channels).
    pub last: BTreeMap<String, Value>,
    #[serde(skip)]
    pub rows: Vec<Value>,
}

/// Reads a log message by message (schemas included).
pub fn read_log(path: &Path, keep_rows: bool) -> Result<LogSummary> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    // A log cut short keeps what it has; a file that does not even start as MCAP is an error.
    if !bytes.starts_with(mcap::MAGIC) {
        anyhow::bail!(
            "{} is not an MCAP log (it does not start with the MCAP magic bytes)",
            path.display()
        );
    }
    let mut s = LogSummary {
        path: path.display().to_string(),
        ..Default::default()
    };
    for msg in mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", path.display()))?
    {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                s.truncated = Some(e.to_string());
                break;
            }
        };
        s.messages += 1;
        s.start_ns = Some(s.start_ns.map_or(msg.log_time, |t| t.min(msg.log_time)));
        s.end_ns = Some(s.end_ns.map_or(msg.log_time, |t| t.max(msg.log_time)));
        let schema = msg
            .channel
            .schema
            .as_ref()
            .map(|x| x.name.clone())
            .unwrap_or_default();
        let entry = s
            .channels
            .entry(msg.channel.topic.clone())
            .or_insert_with(|| ChannelSummary {
                schema,
                ..Default::default()
            });
        entry.messages += 1;
        let value: Value = serde_json::from_slice(&msg.data)
            .with_context(|| format!("message on {} is not JSON", msg.channel.topic))?;
        if !entry.schema.ends_with("Image") {
            if let Some(o) = value.as_object() {
                for (k, v) in o {
                    if v.is_number() || v.is_null() {
                        entry.last.insert(k.clone(), v.clone());
                    }
                }
            }
            if keep_rows {
                entry.rows.push(value);
            }
        }
    }
    // Metadata records.
    if let Ok(mut reader) = mcap::read::LinearReader::new(&bytes) {
        for rec in reader.by_ref() {
            match rec {
                Ok(mcap::records::Record::Metadata(m)) => {
                    let v = m
                        .metadata
                        .get("json")
                        .and_then(|j| serde_json::from_str(j).ok())
                        .unwrap_or(Value::Null);
                    s.metadata.insert(m.name.clone(), v);
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    Ok(s)
}
