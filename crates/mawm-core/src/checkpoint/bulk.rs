//! Bulk numbers out of the manifest: long numeric arrays inside a JSON state (the MOG2 masker's
//! per-pixel model, an environment's buffers) move into the tensor file, and the manifest keeps
//! a small `{"$tensor": NAME}` reference in their place, so it stays small and readable.
//!
//! An array moves when it has at least [`MIN_LEN`] elements, all numbers. Its kind keeps every
//! value exact: u8 when all are integers in 0..=255, i64 for other integers, f32 when every
//! value is an f32 (as the states of f32 models are), f64 otherwise.

use serde_json::{Map, Number, Value};
use tch::{Kind, Tensor};

use crate::checkpoint::tensors::Loaded;
use crate::error::{MawmError, Result};

/// Shorter arrays stay in the manifest.
pub const MIN_LEN: usize = 64;
const KEY: &str = "$tensor";

/// `value` with its long numeric arrays replaced by references to tensors named
/// `prefix/path/to/array`, which are appended to `out`.
pub fn split(value: &Value, prefix: &str, out: &mut Vec<(String, Tensor)>) -> Value {
    match value {
        Value::Array(a) if a.len() >= MIN_LEN && a.iter().all(Value::is_number) => {
            out.push((prefix.to_string(), to_tensor(a)));
            let mut m = Map::new();
            m.insert(KEY.into(), Value::String(prefix.to_string()));
            Value::Object(m)
        }
        Value::Array(a) => Value::Array(
            a.iter()
                .enumerate()
                .map(|(i, v)| split(v, &format!("{prefix}/{i}"), out))
                .collect(),
        ),
        Value::Object(o) => Value::Object(
            o.iter()
                .map(|(k, v)| (k.clone(), split(v, &format!("{prefix}/{k}"), out)))
                .collect(),
        ),
        v => v.clone(),
    }
}

/// The inverse of [`split`]: every reference is replaced by the numbers of its tensor.
pub fn join(value: &Value, tensors: &Loaded) -> Result<Value> {
    Ok(match value {
        Value::Object(o) if o.len() == 1 && o.contains_key(KEY) => {
            let name = o[KEY].as_str().ok_or_else(|| MawmError::Checkpoint {
                path: tensors.file().to_path_buf(),
                reason: format!("a `{KEY}` reference that is not a name: {value}"),
            })?;
            from_tensor(tensors, name)?
        }
        Value::Array(a) => Value::Array(a.iter().map(|v| join(v, tensors)).collect::<Result<_>>()?),
        Value::Object(o) => Value::Object(
            o.iter()
                .map(|(k, v)| Ok((k.clone(), join(v, tensors)?)))
                .collect::<Result<_>>()?,
        ),
        v => v.clone(),
    })
}

fn to_tensor(a: &[Value]) -> Tensor {
    let ints: Option<Vec<i64>> = a.iter().map(Value::as_i64).collect();
    if let Some(ints) = ints {
        if ints.iter().all(|x| (0..=255).contains(x)) {
            let b: Vec<u8> = ints.iter().map(|&x| x as u8).collect();
            return Tensor::from_slice(&b);
        }
        return Tensor::from_slice(&ints);
    }
    let f: Vec<f64> = a.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
    if f.iter().all(|&x| (x as f32) as f64 == x) {
        let g: Vec<f32> = f.iter().map(|&x| x as f32).collect();
        return Tensor::from_slice(&g);
    }
    Tensor::from_slice(&f)
}

fn from_tensor(tensors: &Loaded, name: &str) -> Result<Value> {
    let t = tensors.get(name)?;
    let bad = || MawmError::Checkpoint {
        path: tensors.file().to_path_buf(),
        reason: format!(
            "tensor `{name}`: expected a 1-d u8, i64, f32 or f64 tensor, found {:?} {:?}",
            t.kind(),
            t.size()
        ),
    };
    if t.dim() != 1 {
        return Err(bad());
    }
    let nums: Vec<Value> = match t.kind() {
        Kind::Uint8 => Vec::<u8>::try_from(t)?
            .into_iter()
            .map(Value::from)
            .collect(),
        Kind::Int64 => Vec::<i64>::try_from(t)?
            .into_iter()
            .map(Value::from)
            .collect(),
        Kind::Float => Vec::<f32>::try_from(t)?
            .into_iter()
            .map(|x| {
                Number::from_f64(x as f64)
                    .map(Value::Number)
                    .unwrap_or(Value::Null)
            })
            .collect(),
        Kind::Double => Vec::<f64>::try_from(t)?
            .into_iter()
            .map(|x| {
                Number::from_f64(x)
                    .map(Value::Number)
                    .unwrap_or(Value::Null)
            })
            .collect(),
        _ => return Err(bad()),
    };
    Ok(Value::Array(nums))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn long_arrays_move_out_and_come_back_exactly() {
        let small: Vec<u8> = (0..100).map(|i| (i * 7 % 256) as u8).collect();
        let ints: Vec<i64> = (0..70).map(|i| i * 1000 - 5).collect();
        let f32s: Vec<f32> = (0..80).map(|i| i as f32 * 0.1 + 1e-3).collect();
        let f64s: Vec<f64> = (0..90).map(|i| i as f64 * 0.1 + 1e-12).collect();
        let v = serde_json::json!({
            "frames": 12, "short": [1, 2, 3], "used": small,
            "nested": [{"ints": ints, "name": "x"}], "comps": f32s, "d": f64s,
        });
        let mut out = Vec::new();
        let s = split(&v, "trainer/masker", &mut out);
        let kinds: Vec<(String, Kind)> = out.iter().map(|(n, t)| (n.clone(), t.kind())).collect();
        assert_eq!(
            kinds,
            vec![
                ("trainer/masker/comps".to_string(), Kind::Float),
                ("trainer/masker/d".to_string(), Kind::Double),
                ("trainer/masker/nested/0/ints".to_string(), Kind::Int64),
                ("trainer/masker/used".to_string(), Kind::Uint8),
            ]
        );
        assert_eq!(s["short"], serde_json::json!([1, 2, 3]));
        assert_eq!(
            s["used"],
            serde_json::json!({"$tensor": "trainer/masker/used"})
        );
        assert!(s.to_string().len() < 300, "{s}");
        let back = join(&s, &Loaded::from_tensors(Path::new("t"), out)).unwrap();
        assert_eq!(back, v);
        // A missing tensor is an error naming it.
        let e = join(&s, &Loaded::from_tensors(Path::new("t"), vec![])).unwrap_err();
        assert!(e.to_string().contains("trainer/masker/comps"), "{e}");
    }
}
