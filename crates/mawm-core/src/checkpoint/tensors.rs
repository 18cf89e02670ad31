//! Checked reading of a tensor file: every tensor taken from a checkpoint is checked for its
//! name, kind and shape, and a mismatch is a [`MawmError::Checkpoint`] naming the file, the
//! tensor, what was expected and what was found — never a libtorch abort.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::{Device, Kind, Tensor};

use crate::error::{MawmError, Result};

/// One CPU tensor as the safetensors serialiser sees it.
struct CpuView<'a> {
    tensor: &'a Tensor,
    shape: Vec<usize>,
    dtype: Dtype,
}

impl View for CpuView<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        let mut data = vec![0; self.data_len()];
        // The tensor is contiguous and on the CPU (see `serialize`); a failed copy leaves
        // zeros, which the checksum of what was written then records as written.
        let _ = self.tensor.f_copy_data_u8(&mut data, self.tensor.numel());
        data.into()
    }
    fn data_len(&self) -> usize {
        self.tensor.numel() * self.tensor.kind().elt_size_in_bytes()
    }
}

/// `tensors` (contiguous, on the CPU) as the bytes of a safetensors file, as tch writes it.
pub fn serialize(tensors: &[(String, Tensor)]) -> Result<Vec<u8>> {
    let mut views = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let dtype = Dtype::try_from(t.kind())?;
        if !t.is_contiguous() || t.device() != Device::Cpu {
            return Err(MawmError::Shape(format!(
                "tensor `{name}` must be contiguous and on the CPU to be written"
            )));
        }
        let shape = t.size().iter().map(|&d| d as usize).collect();
        views.push((
            name.as_str(),
            CpuView {
                tensor: t,
                shape,
                dtype,
            },
        ));
    }
    safetensors::tensor::serialize(views, &None)
        .map_err(|e| MawmError::Shape(format!("serialising tensors: {e:?}")))
}

/// The tensors of one file, read and checked on access.
#[derive(Debug)]
pub struct Loaded {
    file: PathBuf,
    map: HashMap<String, Tensor>,
}

impl Loaded {
    /// Reads a safetensors file onto `device`.
    pub fn read(file: &Path, device: Device) -> Result<Self> {
        Self::read_checked(file, device, None)
    }

    /// Reads a safetensors file onto `device`; where `expect` gives (what the file holds, its
    /// checksum when written), the bytes read are checked against it before they are parsed.
    /// A missing or unparseable file with an expected checksum is [`MawmError::Damaged`].
    pub fn read_checked(file: &Path, device: Device, expect: Option<(&str, &str)>) -> Result<Self> {
        let bytes = match (std::fs::read(file), expect) {
            (Ok(b), _) => b,
            (Err(e), Some((holds, _))) => {
                return Err(super::checksum::damaged(
                    file,
                    holds,
                    format!("cannot read it: {e}"),
                ))
            }
            (Err(e), None) => {
                return Err(MawmError::Checkpoint {
                    path: file.to_path_buf(),
                    reason: format!("cannot read the tensor file: {e}"),
                })
            }
        };
        if let Some((holds, sum)) = expect {
            super::checksum::verify(file, holds, &bytes, sum)?;
        }
        let bad = |e: String| MawmError::Checkpoint {
            path: file.to_path_buf(),
            reason: format!("cannot read the tensor file: {e}"),
        };
        let parsed = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("{e:?}")))?;
        let mut map = HashMap::new();
        for (name, view) in parsed.tensors() {
            let t = Tensor::try_from(view).map_err(|e| bad(format!("tensor `{name}`: {e}")))?;
            map.insert(name, t.to_device(device));
        }
        Ok(Self {
            file: file.to_path_buf(),
            map,
        })
    }

    /// Tensors that did not come from a file (tests, in-memory round trips).
    pub fn from_tensors(file: &Path, tensors: Vec<(String, Tensor)>) -> Self {
        Self {
            file: file.to_path_buf(),
            map: tensors.into_iter().collect(),
        }
    }

    /// The file the tensors were read from.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// The names, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut n: Vec<String> = self.map.keys().cloned().collect();
        n.sort();
        n
    }

    /// Whether a tensor of that name is in the file.
    pub fn contains(&self, name: &str) -> bool {
        self.map.contains_key(name)
    }

    fn err(&self, reason: String) -> MawmError {
        MawmError::Checkpoint {
            path: self.file.clone(),
            reason,
        }
    }

    /// The tensor `name`, of any kind and shape.
    pub fn get(&self, name: &str) -> Result<&Tensor> {
        self.map.get(name).ok_or_else(|| {
            self.err(format!(
                "lacks tensor `{name}` (a different model, preset or action space?)"
            ))
        })
    }

    /// The tensor `name`, which must have `kind` and `shape`.
    pub fn checked(&self, name: &str, kind: Kind, shape: &[i64]) -> Result<&Tensor> {
        let t = self.get(name)?;
        if t.kind() != kind || t.size() != shape {
            return Err(self.err(format!(
                "tensor `{name}`: expected {kind:?} {shape:?}, found {:?} {:?}",
                t.kind(),
                t.size()
            )));
        }
        Ok(t)
    }

    /// The tensor `name`, which must have the kind and shape of `like` (e.g. the parameter it
    /// will be copied into).
    pub fn checked_like(&self, name: &str, like: &Tensor) -> Result<&Tensor> {
        self.checked(name, like.kind(), &like.size())
    }

    /// The leading size of `name`, which must have `kind` and the trailing sizes `rest`.
    pub fn rows(&self, name: &str, kind: Kind, rest: &[i64]) -> Result<i64> {
        let t = self.get(name)?;
        let s = t.size();
        if t.kind() != kind || s.is_empty() || s[1..] != *rest {
            return Err(self.err(format!(
                "tensor `{name}`: expected {kind:?} [n, {}], found {:?} {:?}",
                rest.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                t.kind(),
                s
            )));
        }
        Ok(s[0])
    }

    /// The `n` values of the 1-d f64 tensor `name`.
    pub fn f64s(&self, name: &str, n: i64) -> Result<Vec<f64>> {
        let t = self.checked(name, Kind::Double, &[n])?;
        Ok(Vec::<f64>::try_from(t)?)
    }

    /// The `n` values of the 1-d i64 tensor `name`.
    pub fn i64s(&self, name: &str, n: i64) -> Result<Vec<i64>> {
        let t = self.checked(name, Kind::Int64, &[n])?;
        Ok(Vec::<i64>::try_from(t)?)
    }

    /// The tensors whose names start with `prefix`, with the prefix removed (same file).
    pub fn with_prefix(&self, prefix: &str) -> Loaded {
        Loaded {
            file: self.file.clone(),
            map: self
                .map
                .iter()
                .filter_map(|(k, v)| {
                    k.strip_prefix(prefix)
                        .map(|r| (r.to_string(), v.shallow_clone()))
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mismatches_name_the_file_tensor_expectation_and_finding() {
        let l = Loaded::from_tensors(
            Path::new("/runs/a/tensors.safetensors"),
            vec![
                (
                    "w".into(),
                    Tensor::zeros([2, 3], (Kind::Float, Device::Cpu)),
                ),
                ("n".into(), Tensor::from_slice(&[1.0f64, 2.0])),
            ],
        );
        let e = l
            .checked("w", Kind::Float, &[3, 2])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("/runs/a/tensors.safetensors") && e.contains("`w`"),
            "{e}"
        );
        assert!(e.contains("[3, 2]") && e.contains("[2, 3]"), "{e}");
        let e = l
            .f64s("w", 6)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("Double") && e.contains("Float"), "{e}");
        let e = l
            .get("missing")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("lacks tensor `missing`"), "{e}");
        assert_eq!(l.f64s("n", 2).unwrap(), vec![1.0, 2.0]);
        assert_eq!(l.rows("w", Kind::Float, &[3]).unwrap(), 2);
        assert!(l.rows("w", Kind::Float, &[4]).is_err());
        assert!(l.i64s("n", 2).is_err());
    }
}
