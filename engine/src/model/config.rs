//! Reading model configs from JSON (HF `config.json` / diffusers `config` fields) with errors
//! that name the field.

use serde_json::Value;

use crate::error::{Error, Result};

/// The weights file's metadata key holding the network's config JSON.
pub const METADATA_KEY: &str = "embodied_diffusion";

pub(crate) struct Json<'a> {
    pub what: &'a str,
    pub v: &'a Value,
}

impl<'a> Json<'a> {
    pub fn new(what: &'a str, v: &'a Value) -> Result<Self> {
        if !v.is_object() {
            return Err(Error::Format {
                file: what.into(),
                detail: "the config is not a JSON object".into(),
            });
        }
        Ok(Json { what, v })
    }

    fn bad(&self, key: &str, want: &str) -> Error {
        Error::Format {
            file: self.what.into(),
            detail: format!("config field `{key}` must be {want}, got {}", self.v[key]),
        }
    }

    pub fn has(&self, key: &str) -> bool {
        !self.v[key].is_null()
    }

    pub fn usize(&self, key: &str) -> Result<usize> {
        self.v[key]
            .as_u64()
            .map(|x| x as usize)
            .ok_or_else(|| self.bad(key, "a non-negative integer"))
    }

    pub fn usize_or(&self, key: &str, default: usize) -> Result<usize> {
        if self.has(key) {
            self.usize(key)
        } else {
            Ok(default)
        }
    }

    pub fn f32_or(&self, key: &str, default: f32) -> Result<f32> {
        if !self.has(key) {
            return Ok(default);
        }
        self.v[key]
            .as_f64()
            .map(|x| x as f32)
            .ok_or_else(|| self.bad(key, "a number"))
    }

    pub fn bool_or(&self, key: &str, default: bool) -> Result<bool> {
        if !self.has(key) {
            return Ok(default);
        }
        self.v[key]
            .as_bool()
            .ok_or_else(|| self.bad(key, "true or false"))
    }

    pub fn strings(&self, key: &str) -> Result<Vec<String>> {
        let arr = self.v[key]
            .as_array()
            .ok_or_else(|| self.bad(key, "a list of strings"))?;
        arr.iter()
            .map(|x| {
                x.as_str()
                    .map(String::from)
                    .ok_or_else(|| self.bad(key, "a list of strings"))
            })
            .collect()
    }

    /// An integer or a list of integers, expanded to `n` entries.
    pub fn usizes_or_one(&self, key: &str, n: usize) -> Result<Vec<usize>> {
        match &self.v[key] {
            Value::Number(x) => Ok(vec![
                x.as_u64()
                    .ok_or_else(|| self.bad(key, "a positive integer"))?
                    as usize;
                n
            ]),
            Value::Array(a) => {
                let v: Option<Vec<usize>> =
                    a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect();
                let v = v.ok_or_else(|| self.bad(key, "a list of integers"))?;
                if v.len() != n {
                    return Err(self.bad(key, &format!("a list of {n} integers")));
                }
                Ok(v)
            }
            _ => Err(self.bad(key, "an integer or a list of integers")),
        }
    }

    /// Fails with `Error::Unsupported` unless the field is absent or equals one of `allowed`.
    pub fn require(&self, key: &str, allowed: &[Value]) -> Result<()> {
        let v = &self.v[key];
        if v.is_null() || allowed.contains(v) {
            Ok(())
        } else {
            Err(Error::Unsupported {
                option: key.to_string(),
                value: v.to_string(),
            })
        }
    }
}
