//! `mawm inspect LOG --csv FILE`: a run's metrics as one table, one row per step and one column
//! per `channel/field` (e.g. `train/world_model/loss`, `eval/mean`, `episodes/return`), written
//! with the `csv` crate. A cell is empty where that channel logged nothing at that step and `NaN`
//! where the logged value was not finite.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;

use anyhow::{Context, Result};
use serde_json::Value;

use crate::logs::mcap::LogSummary;

/// One row: a step and its values by column.
pub type Row = (u64, BTreeMap<String, f64>);

/// The table: rows in step order, and the sorted column names.
pub fn table(log: &LogSummary) -> (Vec<Row>, Vec<String>) {
    let mut rows: BTreeMap<u64, BTreeMap<String, f64>> = BTreeMap::new();
    let mut columns = BTreeSet::new();
    for (topic, ch) in &log.channels {
        let channel = topic.trim_start_matches('/');
        for row in &ch.rows {
            let (Some(step), Some(o)) = (row.get("step").and_then(Value::as_u64), row.as_object())
            else {
                continue;
            };
            for (k, v) in o {
                if k == "step" || !(v.is_number() || v.is_null()) {
                    continue;
                }
                let col = format!("{channel}/{k}");
                rows.entry(step)
                    .or_default()
                    .insert(col.clone(), v.as_f64().unwrap_or(f64::NAN));
                columns.insert(col);
            }
        }
    }
    (rows.into_iter().collect(), columns.into_iter().collect())
}

/// Writes the table as CSV (header `step,<columns…>`).
pub fn write(log: &LogSummary, out: impl Write) -> Result<()> {
    let (rows, columns) = table(log);
    let mut w = csv::Writer::from_writer(out);
    let mut header = vec!["step".to_string()];
    header.extend(columns.iter().cloned());
    w.write_record(&header).context("writing the CSV header")?;
    for (step, values) in rows {
        let mut record = vec![step.to_string()];
        record.extend(
            columns
                .iter()
                .map(|c| values.get(c).map(|v| v.to_string()).unwrap_or_default()),
        );
        w.write_record(&record).context("writing a CSV row")?;
    }
    w.flush().context("writing the CSV")?;
    Ok(())
}
