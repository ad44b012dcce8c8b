//! Networks to and from safetensors, named like a PyTorch `nn.Sequential` state_dict.
//!
//! An [`Mlp`] with layers `[in, h1, h2, out]` is saved as the state_dict of
//! `nn.Sequential(Linear, act, Linear, act, Linear[, act])`: `0.weight` `[h1, in]`,
//! `0.bias` `[h1]`, `2.weight`, `2.bias`, `4.weight`, `4.bias` (activations have no
//! parameters but take an index), each optionally prefixed (`actor.0.weight`). So
//! `model.load_state_dict(safetensors.torch.load_file(path))` works in Python. An
//! activation after the last layer (a tanh-squashed actor) takes index `2L - 1`, which has
//! no parameters, so the names do not change.
//!
//! Weights are stored `[in, out]` in memory (see [`crate::nn::Dense`]) and transposed to
//! PyTorch's `[out, in]` here. Loading validates every name, dtype and shape before touching
//! the network, so a bad file leaves it unchanged.

use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::error::NnError;
use super::mlp::Mlp;

/// The state_dict key of layer `l`'s weight, `{prefix}{2l}.weight`.
pub fn weight_name(prefix: &str, l: usize) -> String {
    format!("{prefix}{}.weight", 2 * l)
}

/// The state_dict key of layer `l`'s bias, `{prefix}{2l}.bias`.
pub fn bias_name(prefix: &str, l: usize) -> String {
    format!("{prefix}{}.bias", 2 * l)
}

/// One tensor ready to write: name, shape and little-endian f32 bytes.
struct OwnedTensor {
    name: String,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

fn le_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

fn tensors_of(mlp: &Mlp, prefix: &str, out: &mut Vec<OwnedTensor>) {
    for (l, layer) in mlp.layers().iter().enumerate() {
        let (n_in, n_out) = (layer.in_features, layer.out_features);
        let (w, b) = mlp.params()[mlp.layer_range(l)].split_at(layer.weight_len());
        // Panels in memory -> PyTorch's [out, in].
        let w_torch = (0..n_out).flat_map(|o| (0..n_in).map(move |i| w[layer.weight_index(i, o)]));
        out.push(OwnedTensor {
            name: weight_name(prefix, l),
            shape: vec![n_out, n_in],
            bytes: le_bytes(w_torch),
        });
        out.push(OwnedTensor {
            name: bias_name(prefix, l),
            shape: vec![n_out],
            bytes: le_bytes(b.iter().copied()),
        });
    }
}

/// Serialises several networks into one safetensors buffer, each under its prefix
/// (e.g. `[("actor.", &actor), ("critic.", &critic)]`).
///
/// The file's metadata maps `{prefix}module` to the PyTorch module to load it into, e.g.
/// `Sequential(Linear(4, 256), ReLU(), Linear(256, 1))`.
pub fn serialize(networks: &[(&str, &Mlp)]) -> Result<Vec<u8>, NnError> {
    let mut owned = Vec::new();
    let mut metadata = std::collections::HashMap::new();
    for (prefix, mlp) in networks {
        tensors_of(mlp, prefix, &mut owned);
        metadata.insert(format!("{prefix}module"), mlp.torch_repr());
    }
    let views = owned
        .iter()
        .map(|t| {
            Ok((
                t.name.as_str(),
                TensorView::new(Dtype::F32, t.shape.clone(), &t.bytes)?,
            ))
        })
        .collect::<Result<Vec<_>, NnError>>()?;
    Ok(safetensors::serialize(views, Some(metadata))?)
}

/// Loads several networks from one safetensors buffer, each from its prefix. All tensors
/// are checked before any network changes, so on error every network is as it was.
pub fn deserialize_into(bytes: &[u8], networks: &mut [(&str, &mut Mlp)]) -> Result<(), NnError> {
    let file = SafeTensors::deserialize(bytes)?;
    let mut loaded = Vec::with_capacity(networks.len());
    for (prefix, mlp) in networks.iter() {
        loaded.push(read_params(&file, prefix, mlp)?);
    }
    for ((_, mlp), params) in networks.iter_mut().zip(loaded) {
        mlp.params_mut().copy_from_slice(&params);
    }
    Ok(())
}

/// Reads and checks one network's parameters into a new flat vector (memory layout).
fn read_params(file: &SafeTensors<'_>, prefix: &str, mlp: &Mlp) -> Result<Vec<f32>, NnError> {
    let mut params = vec![0.0; mlp.num_params()];
    for (l, layer) in mlp.layers().iter().enumerate() {
        let (n_in, n_out) = (layer.in_features, layer.out_features);
        let range = mlp.layer_range(l);
        let (w, b) = params[range].split_at_mut(layer.weight_len());
        let w_torch = read_f32(file, &weight_name(prefix, l), &[n_out, n_in])?;
        for o in 0..n_out {
            for i in 0..n_in {
                w[layer.weight_index(i, o)] = w_torch[o * n_in + i];
            }
        }
        b.copy_from_slice(&read_f32(file, &bias_name(prefix, l), &[n_out])?);
    }
    Ok(params)
}

fn read_f32(file: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>, NnError> {
    let view = file
        .tensor(name)
        .map_err(|_| NnError::MissingTensor(name.to_string()))?;
    if view.dtype() != Dtype::F32 {
        return Err(NnError::WrongDtype {
            name: name.to_string(),
            found: format!("{:?}", view.dtype()),
        });
    }
    if view.shape() != shape {
        return Err(NnError::ShapeMismatch {
            name: name.to_string(),
            expected: shape.to_vec(),
            found: view.shape().to_vec(),
        });
    }
    // safetensors has already checked that the byte length matches shape and dtype.
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl Mlp {
    /// This network as a safetensors buffer, tensor names prefixed by `prefix` (may be "").
    pub fn to_safetensors(&self, prefix: &str) -> Result<Vec<u8>, NnError> {
        serialize(&[(prefix, self)])
    }

    /// Loads parameters from a safetensors buffer written by [`Mlp::to_safetensors`] or by
    /// PyTorch; the network is unchanged on error.
    pub fn load_safetensors(&mut self, bytes: &[u8], prefix: &str) -> Result<(), NnError> {
        deserialize_into(bytes, &mut [(prefix, self)])
    }

    /// Writes this network to a safetensors file (written in full, not atomically: the
    /// job store's checkpoint code owns atomic replacement).
    pub fn save_file(&self, path: impl AsRef<Path>, prefix: &str) -> Result<(), NnError> {
        let path = path.as_ref();
        let bytes = self.to_safetensors(prefix)?;
        std::fs::write(path, bytes).map_err(|source| NnError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Loads parameters from a safetensors file; the network is unchanged on error.
    pub fn load_file(&mut self, path: impl AsRef<Path>, prefix: &str) -> Result<(), NnError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| NnError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        self.load_safetensors(&bytes, prefix)
    }
}
