//! Loading tensors from safetensors files: f32, f16 and bf16 (computed in f32), with every
//! failure a named error: malformed header, wrong dtype or shape, missing tensor, NaN or
//! infinite values, tensors the model does not use.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};

/// A host tensor in f32.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

struct Stored {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

/// The tensors of one file, by name, and its metadata. Tensors are converted on `take`,
/// and `finish` reports every tensor that was never taken.
pub struct TensorStore {
    file: String,
    /// When set, `take` of an absent tensor draws random values keyed by this seed and the
    /// name (random initialisation for tests and benchmarks).
    random_seed: Option<u32>,
    tensors: BTreeMap<String, Stored>,
    taken: BTreeSet<String>,
    pub metadata: HashMap<String, String>,
}

impl TensorStore {
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| Error::Io {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses a safetensors buffer; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        let format = |detail: String| Error::Format {
            file: file.to_string(),
            detail,
        };
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| format(format!("not a valid safetensors file: {e}")))?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| format(format!("not a valid safetensors file: {e}")))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            tensors.insert(
                name,
                Stored {
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                    bytes: view.data().to_vec(),
                },
            );
        }
        let metadata = header.metadata().clone().unwrap_or_default();
        Ok(TensorStore {
            file: file.to_string(),
            random_seed: None,
            tensors,
            taken: BTreeSet::new(),
            metadata,
        })
    }

    /// A store with no tensors, filled with `insert` (random weights, derived tensors).
    pub fn empty(file: &str) -> Self {
        TensorStore {
            file: file.to_string(),
            random_seed: None,
            tensors: BTreeMap::new(),
            taken: BTreeSet::new(),
            metadata: HashMap::new(),
        }
    }

    /// A store that invents every tensor it is asked for: normalisation scales 1 + 0.1 N(0,1),
    /// LayerScale 0.5 + 0.1 N, biases and embeddings 0.1 N, matrices N(0, 1 / fan_in).
    pub fn random(file: &str, seed: u32) -> Self {
        TensorStore {
            random_seed: Some(seed),
            ..Self::empty(file)
        }
    }

    fn invent(&mut self, name: &str, shape: &[usize]) {
        let Some(seed) = self.random_seed else { return };
        if self.tensors.contains_key(name) {
            return;
        }
        let stream = name.bytes().fold(0x811c_9dc5u32, |h, b| {
            (h ^ b as u32).wrapping_mul(0x0100_0193)
        });
        let n: usize = shape.iter().product();
        let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
        let is_norm = name.contains("norm") && name.ends_with("weight");
        let (offset, scale) = if is_norm {
            (1.0, 0.1)
        } else if name.contains("layer_scale") {
            (0.5, 0.1)
        } else if shape.len() >= 2 && !name.contains("embed") && !name.contains("token") {
            (0.0, 1.0 / (fan_in as f32).sqrt())
        } else {
            (0.0, 0.1)
        };
        let data = (0..n)
            .map(|i| offset + scale * crate::rng::normal(seed, stream, i as u32))
            .collect();
        self.insert(
            name,
            HostTensor {
                shape: shape.to_vec(),
                data,
            },
        );
    }

    pub fn file(&self) -> &str {
        &self.file
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Whether absent tensors are invented (see [`TensorStore::random`]).
    pub fn is_random(&self) -> bool {
        self.random_seed.is_some()
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(|s| s.as_str())
    }

    /// Renames a tensor (used by name mappings from other checkpoints' conventions).
    pub fn rename(&mut self, from: &str, to: &str) {
        if let Some(t) = self.tensors.remove(from) {
            self.tensors.insert(to.to_string(), t);
        }
    }

    /// Inserts a derived f32 tensor (e.g. one third of a fused projection).
    pub fn insert(&mut self, name: &str, t: HostTensor) {
        let bytes = bytemuck::cast_slice(&t.data).to_vec();
        self.tensors.insert(
            name.to_string(),
            Stored {
                dtype: Dtype::F32,
                shape: t.shape,
                bytes,
            },
        );
    }

    /// Removes a tensor without taking it (e.g. a source tensor that was split).
    pub fn remove(&mut self, name: &str) -> Option<HostTensor> {
        let t = self.tensors.remove(name)?;
        let data = convert_f32(&t).ok()?;
        Some(HostTensor {
            shape: t.shape,
            data,
        })
    }

    /// Marks a tensor as deliberately unused by the engine (e.g. DINOv2's mask token).
    pub fn ignore(&mut self, name: &str) {
        if self.tensors.contains_key(name) {
            self.taken.insert(name.to_string());
        }
    }

    /// Takes a tensor as f32, checking its shape and that every value is finite.
    pub fn take(&mut self, name: &str, shape: &[usize]) -> Result<HostTensor> {
        self.invent(name, shape);
        let t = self.take_any(name)?;
        if t.shape.iter().product::<usize>() != shape.iter().product::<usize>()
            || squeeze(&t.shape) != squeeze(shape)
        {
            return Err(Error::Shape {
                what: format!("tensor `{name}` in {}", self.file),
                expected: format!("{shape:?}"),
                got: format!("{:?}", t.shape),
            });
        }
        Ok(HostTensor {
            shape: shape.to_vec(),
            data: t.data,
        })
    }

    /// Takes a tensor as f32 with whatever shape it has (finite values checked).
    pub fn take_any(&mut self, name: &str) -> Result<HostTensor> {
        let t = self.read(name)?;
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidValue {
                what: format!("tensor `{name}` in {}", self.file),
                detail: format!("element {i} is {}", t.data[i]),
            });
        }
        self.taken.insert(name.to_string());
        Ok(t)
    }

    /// Takes a tensor as f32 without checking finiteness (data where NaN means "no value",
    /// such as holes in a depth image).
    pub fn take_raw(&mut self, name: &str) -> Result<HostTensor> {
        let t = self.read(name)?;
        self.taken.insert(name.to_string());
        Ok(t)
    }

    fn read(&self, name: &str) -> Result<HostTensor> {
        let stored = self.tensors.get(name).ok_or_else(|| Error::MissingTensor {
            name: format!("{name} (in {})", self.file),
        })?;
        let data = convert_f32(stored).map_err(|d| Error::Format {
            file: self.file.clone(),
            detail: format!("tensor `{name}`: {d}"),
        })?;
        Ok(HostTensor {
            shape: stored.shape.clone(),
            data,
        })
    }

    /// Takes a tensor of any numeric dtype as f64 (conformance vectors hold i64 and f64).
    pub fn take_f64(&mut self, name: &str) -> Result<(Vec<usize>, Vec<f64>)> {
        let stored = self.tensors.get(name).ok_or_else(|| Error::MissingTensor {
            name: format!("{name} (in {})", self.file),
        })?;
        let data: Vec<f64> = match stored.dtype {
            Dtype::F64 => stored
                .bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::I64 => stored
                .bytes
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::I32 => stored
                .bytes
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            _ => convert_f32(stored)
                .map_err(|d| Error::Format {
                    file: self.file.clone(),
                    detail: format!("tensor `{name}`: {d}"),
                })?
                .into_iter()
                .map(f64::from)
                .collect(),
        };
        self.taken.insert(name.to_string());
        Ok((stored.shape.clone(), data))
    }

    /// Serialises every tensor (prefixed) and the metadata to safetensors bytes.
    pub fn to_safetensors(
        &self,
        prefix: &str,
        metadata: Option<HashMap<String, String>>,
    ) -> Result<Vec<u8>> {
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                safetensors::tensor::TensorView::new(t.dtype, t.shape.clone(), &t.bytes)
                    .map(|v| (format!("{prefix}{n}"), v))
                    .map_err(|e| Error::Format {
                        file: self.file.clone(),
                        detail: format!("tensor `{n}`: {e}"),
                    })
            })
            .collect::<Result<_>>()?;
        safetensors::serialize(views, metadata).map_err(|e| Error::Format {
            file: self.file.clone(),
            detail: e.to_string(),
        })
    }

    /// Moves every tensor of `other` into this store under `prefix`.
    pub fn absorb(&mut self, prefix: &str, other: TensorStore) {
        for (n, t) in other.tensors {
            self.tensors.insert(format!("{prefix}{n}"), t);
        }
    }

    /// Fails, listing them, if some tensors were never taken.
    pub fn finish(&self) -> Result<()> {
        let unused: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| !self.taken.contains(*k))
            .cloned()
            .collect();
        if unused.is_empty() {
            Ok(())
        } else {
            Err(Error::UnexpectedTensors { names: unused })
        }
    }

    /// A store of the tensors under `prefix` (without it), sharing nothing with this one.
    pub fn split_prefix(&mut self, prefix: &str) -> TensorStore {
        let names: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| k.starts_with(prefix))
            .cloned()
            .collect();
        let mut tensors = BTreeMap::new();
        for n in names {
            let t = self.tensors.remove(&n).unwrap();
            tensors.insert(n[prefix.len()..].to_string(), t);
        }
        TensorStore {
            file: self.file.clone(),
            random_seed: self.random_seed,
            tensors,
            taken: BTreeSet::new(),
            metadata: self.metadata.clone(),
        }
    }
}

/// Drops size-1 dims so that [1, 1, D] and [D] compare equal in shape checks.
fn squeeze(shape: &[usize]) -> Vec<usize> {
    shape.iter().copied().filter(|&d| d != 1).collect()
}

fn convert_f32(t: &Stored) -> std::result::Result<Vec<f32>, String> {
    let n: usize = t.shape.iter().product();
    let data: Vec<f32> = match t.dtype {
        Dtype::F32 => t
            .bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        Dtype::F16 => t
            .bytes
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::BF16 => t
            .bytes
            .chunks_exact(2)
            .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::F64 => t
            .bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        other => {
            return Err(format!(
                "dtype {other:?} is not supported (use f32, f16 or bf16)"
            ))
        }
    };
    if data.len() != n {
        return Err(format!(
            "holds {} values for shape {:?}",
            data.len(),
            t.shape
        ));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(tensors: &[(&str, Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
        let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
            .iter()
            .map(|(n, d, s, b)| {
                (
                    n.to_string(),
                    safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, None).unwrap()
    }

    #[test]
    fn converts_half_precision_and_checks_shapes() {
        let f16: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
            .collect();
        let bf16: Vec<u8> = [0.25f32]
            .iter()
            .flat_map(|v| half::bf16::from_f32(*v).to_le_bytes())
            .collect();
        let bytes = file(&[
            ("a", Dtype::F16, vec![2], f16),
            ("b", Dtype::BF16, vec![1, 1], bf16),
        ]);
        let mut s = TensorStore::from_bytes(&bytes, "test").unwrap();
        assert_eq!(s.take("a", &[2]).unwrap().data, vec![1.5, -2.0]);
        assert!(matches!(s.take("b", &[3]), Err(Error::Shape { .. })));
        assert_eq!(s.take("b", &[1]).unwrap().data, vec![0.25]);
        s.finish().unwrap();
    }

    #[test]
    fn reports_missing_unused_and_non_finite_tensors() {
        let nan: Vec<u8> = [1.0f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let ok: Vec<u8> = 1.0f32.to_le_bytes().to_vec();
        let bytes = file(&[
            ("bad", Dtype::F32, vec![2], nan),
            ("extra", Dtype::F32, vec![1], ok),
        ]);
        let mut s = TensorStore::from_bytes(&bytes, "test").unwrap();
        assert!(matches!(
            s.take("missing", &[1]),
            Err(Error::MissingTensor { .. })
        ));
        let e = s.take("bad", &[2]).unwrap_err();
        assert!(
            e.to_string().contains("`bad`") && e.to_string().contains("NaN"),
            "{e}"
        );
        match s.finish() {
            Err(Error::UnexpectedTensors { names }) => {
                assert_eq!(names, vec!["bad".to_string(), "extra".to_string()])
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn malformed_files_are_errors_not_panics() {
        for bytes in [vec![], vec![1, 2, 3], b"\xff\xff\xff\xff\xff\xff\xff\x7f{}".to_vec(), b"\x20\x00\x00\x00\x00\x00\x00\x00{\"a\":{\"dtype\":\"F32\",\"shape\":[1000000000],\"data_offsets\":[0,4]}}".to_vec()] {
            assert!(matches!(TensorStore::from_bytes(&bytes, "x"), Err(Error::Format { .. })), "{bytes:?}");
        }
    }
}
