//! Reading and writing checkpoints in the released layout.
//!
//! A released CAP checkpoint is a PyTorch zip pickle whose top level holds `cfg`, `epoch`,
//! `demos`, `model` (the timm encoder, names under `model.`), `optimizer`, `scheduler` and
//! `loss_fn` (the VQ-BeT head). capstan keeps both state dicts in one flat map, each name behind its
//! dict's name: `model.model.conv1.weight`, `loss_fn._rvq.vq_layer.layers.0._codebook.embed`. The
//! same map is what `capstan policy convert` writes as safetensors, with the few sizes the shapes
//! cannot say (the GPT's head count, the encoder's input size) in the safetensors metadata; for a
//! `.pt` they come from a sidecar `NAME.json` beside it, or the released defaults.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::{LearnedError, Result};

/// The state dict of the encoder in a released checkpoint.
pub const MODEL_DICT: &str = "model";
/// The state dict of the head in a released checkpoint.
pub const HEAD_DICT: &str = "loss_fn";

/// What the shapes cannot say. Absent values take the released ones (8 heads, 224 px).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Attention heads of the GPT.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gpt_heads: Option<usize>,
    /// Side of the square image the encoder sees, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<usize>,
}

/// All tensors of a checkpoint as f32, by full name (`model.…` and `loss_fn.…`).
#[derive(Debug, Clone)]
pub struct Checkpoint {
    tensors: BTreeMap<String, Tensor>,
    /// Sizes not in the shapes.
    pub meta: CheckpointMeta,
    /// How the model was made, where the file says (`capstan train` writes its task, size,
    /// seed, steps, demonstrations and the dataset's seeds); empty for released checkpoints.
    pub provenance: BTreeMap<String, String>,
}

fn read_error(path: &Path, reason: impl std::fmt::Display) -> LearnedError {
    LearnedError::Read { path: path.display().to_string(), reason: reason.to_string() }
}

impl Checkpoint {
    /// A checkpoint from named tensors (converted to f32).
    pub fn from_tensors(tensors: impl IntoIterator<Item = (String, Tensor)>, meta: CheckpointMeta) -> Result<Self> {
        let tensors =
            tensors.into_iter().map(|(k, t)| Ok((k, t.to_dtype(DType::F32)?))).collect::<Result<BTreeMap<_, _>>>()?;
        Ok(Self { tensors, meta, provenance: BTreeMap::new() })
    }

    /// Reads a `.safetensors` file (capstan's or any flat one with the same names), or else a
    /// PyTorch `.pt` zip pickle in the released layout.
    pub fn load(path: &Path) -> Result<Self> {
        if !path.is_file() {
            return Err(read_error(path, "no such file"));
        }
        let is_safetensors = path.extension().is_some_and(|e| e == "safetensors");
        let mut checkpoint = if is_safetensors { Self::load_safetensors(path)? } else { Self::load_pt(path)? };
        if let Some(sidecar) = Self::read_sidecar(path)? {
            checkpoint.meta.gpt_heads = checkpoint.meta.gpt_heads.or(sidecar.gpt_heads);
            checkpoint.meta.image_size = checkpoint.meta.image_size.or(sidecar.image_size);
        }
        Ok(checkpoint)
    }

    fn read_sidecar(path: &Path) -> Result<Option<CheckpointMeta>> {
        let sidecar = path.with_extension("json");
        if !sidecar.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&sidecar).map_err(|e| read_error(&sidecar, e))?;
        serde_json::from_str(&text).map(Some).map_err(|e| read_error(&sidecar, format!("bad sidecar JSON: {e}")))
    }

    fn load_pt(path: &Path) -> Result<Self> {
        let mut tensors = Vec::new();
        for dict in [MODEL_DICT, HEAD_DICT] {
            let entries = candle_core::pickle::read_all_with_key(path, Some(dict)).map_err(|e| {
                read_error(
                    path,
                    format!("no `{dict}` state dict readable as a PyTorch zip checkpoint ({e}); the released layout has top-level `model` and `loss_fn`"),
                )
            })?;
            if entries.is_empty() {
                return Err(read_error(path, format!("the `{dict}` state dict holds no tensors")));
            }
            tensors.extend(entries.into_iter().map(|(k, t)| (format!("{dict}.{k}"), t)));
        }
        Self::from_tensors(tensors, CheckpointMeta::default())
    }

    fn load_safetensors(path: &Path) -> Result<Self> {
        // Read into memory and parse from the buffer: no mmap, no unsafe.
        let bytes = std::fs::read(path).map_err(|e| read_error(path, e))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| read_error(path, e))?;
        let meta = match header.metadata() {
            Some(m) => CheckpointMeta {
                gpt_heads: parse_meta(path, m, "gpt_heads")?,
                image_size: parse_meta(path, m, "image_size")?,
            },
            None => CheckpointMeta::default(),
        };
        let provenance: BTreeMap<String, String> = header
            .metadata()
            .iter()
            .flatten()
            .filter(|(k, _)| !matches!(k.as_str(), "format" | "gpt_heads" | "image_size"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| read_error(path, e))?;
        let mut checkpoint = Self::from_tensors(tensors, meta)?;
        checkpoint.provenance = provenance;
        Ok(checkpoint)
    }

    /// Writes the flat map as safetensors, with the meta sizes as metadata.
    pub fn save_safetensors(&self, path: &Path) -> Result<()> {
        self.save_safetensors_with(path, &[])
    }

    /// [`Checkpoint::save_safetensors`] with more metadata (how a trained model was made), written
    /// beside the target and renamed, so that a crash never leaves half a checkpoint.
    pub fn save_safetensors_with(&self, path: &Path, extra: &[(String, String)]) -> Result<()> {
        let mut meta: HashMap<String, String> = extra.iter().cloned().collect();
        meta.insert("format".to_owned(), "capstan-cap-policy".to_owned());
        if let Some(h) = self.meta.gpt_heads {
            meta.insert("gpt_heads".to_owned(), h.to_string());
        }
        if let Some(s) = self.meta.image_size {
            meta.insert("image_size".to_owned(), s.to_string());
        }
        let io = |e: std::io::Error| LearnedError::Io { path: path.display().to_string(), source: e };
        let tmp = path.with_extension("safetensors.partial");
        // The safetensors crate creates its file readable by its owner only; a model is meant to
        // be shared, so it gets the permissions any new file here gets (the umask's).
        let permissions = std::fs::File::create(&tmp).and_then(|f| f.metadata()).map_err(io)?.permissions();
        safetensors::serialize_to_file(self.tensors.iter(), Some(meta), &tmp)
            .map_err(|e| io(std::io::Error::other(e)))?;
        std::fs::set_permissions(&tmp, permissions).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// The tensor under a full name.
    pub fn get(&self, key: &str) -> Option<&Tensor> {
        self.tensors.get(key)
    }

    /// The tensor under a full name, or a missing-key error that names it.
    pub fn require(&self, key: &str) -> Result<&Tensor> {
        self.tensors.get(key).ok_or_else(|| LearnedError::MissingKey {
            key: key.to_owned(),
            expected: Vec::new(),
            unexpected: None,
        })
    }

    /// The shape of a tensor the configuration is read from.
    pub fn shape(&self, key: &str) -> Result<Vec<usize>> {
        Ok(self.require(key)?.dims().to_vec())
    }

    /// The f32 values of a tensor.
    pub fn values(&self, key: &str) -> Result<Vec<f32>> {
        Ok(self.require(key)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Whether a name is present.
    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// All names and shapes, sorted.
    pub fn layout(&self) -> Vec<(String, Vec<usize>)> {
        self.tensors.iter().map(|(k, t)| (k.clone(), t.dims().to_vec())).collect()
    }

    /// Replaces or adds a tensor (tests build broken checkpoints this way).
    pub fn insert(&mut self, key: String, tensor: Tensor) -> Result<()> {
        self.tensors.insert(key, tensor.to_dtype(DType::F32)?);
        Ok(())
    }

    /// Removes a tensor.
    pub fn remove(&mut self, key: &str) -> Option<Tensor> {
        self.tensors.remove(key)
    }

    /// Checks the names and shapes against what a configuration needs: every expected name present
    /// with its shape, nothing else. The first problem in name order is the error.
    pub fn check_layout(&self, expected: &[(String, Vec<usize>)]) -> Result<()> {
        let wanted: BTreeMap<&str, &Vec<usize>> = expected.iter().map(|(k, s)| (k.as_str(), s)).collect();
        let unexpected = self.tensors.keys().find(|k| !wanted.contains_key(k.as_str())).cloned();
        for (key, shape) in &wanted {
            match self.tensors.get(*key) {
                None => {
                    return Err(LearnedError::MissingKey {
                        key: (*key).to_owned(),
                        expected: (*shape).clone(),
                        unexpected,
                    });
                }
                Some(t) if t.dims() != shape.as_slice() => {
                    return Err(LearnedError::ShapeMismatch {
                        key: (*key).to_owned(),
                        expected: (*shape).clone(),
                        actual: t.dims().to_vec(),
                    });
                }
                Some(_) => {}
            }
        }
        if let Some(key) = unexpected {
            let shape = self.tensors[&key].dims().to_vec();
            return Err(LearnedError::UnexpectedKey { key, shape });
        }
        Ok(())
    }
}

fn parse_meta(path: &Path, meta: &HashMap<String, String>, key: &str) -> Result<Option<usize>> {
    meta.get(key)
        .map(|v| v.parse().map_err(|_| read_error(path, format!("metadata `{key}` is not a count: {v:?}"))))
        .transpose()
}
