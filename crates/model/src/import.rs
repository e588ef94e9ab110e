//! Importing the published StraightPCF VelocityModule (PyTorch state dict as
//! safetensors) into our LongModule. The key map is explicit; every source
//! tensor must be used and every target filled, with matching shapes.

use std::collections::BTreeMap;

use burn::module::{Param, RunningState};
use burn::nn::{BatchNorm, Linear};
use burn::prelude::*;
use safetensors::{Dtype, SafeTensors};
use thiserror::Error;

use crate::network::HybridPf;

#[derive(Debug, Error)]
pub enum ImportError {
    #[error("cannot read safetensors: {0}")]
    Format(String),
    #[error("tensor '{0}' is missing")]
    Missing(String),
    #[error("tensor '{key}' has shape {got:?}, the model expects {want:?}")]
    Shape {
        key: String,
        got: Vec<usize>,
        want: Vec<usize>,
    },
    #[error("tensor '{key}' is {dtype}, expected F32")]
    Dtype { key: String, dtype: String },
    #[error("tensors not used by the key map: {0:?}")]
    Unused(Vec<String>),
}

/// A float32 tensor read from a safetensors file.
#[derive(Clone, Debug)]
pub struct RawTensor {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// A tensor of any integer type, widened to i64.
#[derive(Clone, Debug)]
pub struct RawIndices {
    pub shape: Vec<usize>,
    pub values: Vec<i64>,
}

/// All tensors of a safetensors buffer: float32 ones as `RawTensor`, integer ones as `RawIndices`.
pub fn read_safetensors(
    bytes: &[u8],
) -> Result<(BTreeMap<String, RawTensor>, BTreeMap<String, RawIndices>), ImportError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| ImportError::Format(e.to_string()))?;
    let mut floats = BTreeMap::new();
    let mut ints = BTreeMap::new();
    for (name, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let data = view.data();
        match view.dtype() {
            Dtype::F32 => {
                let values = data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                floats.insert(name, RawTensor { shape, values });
            }
            Dtype::I64 => {
                let values = data
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                ints.insert(name, RawIndices { shape, values });
            }
            Dtype::I32 => {
                let values = data
                    .chunks_exact(4)
                    .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as i64)
                    .collect();
                ints.insert(name, RawIndices { shape, values });
            }
            other => {
                return Err(ImportError::Dtype {
                    key: name,
                    dtype: format!("{other:?}"),
                });
            }
        }
    }
    Ok((floats, ints))
}

/// Source (PyTorch) module → our LongModule path, for the record and the docs.
pub const STRAIGHTPCF_KEY_MAP: [(&str, &str); 14] = [
    ("encoder.conv1.mlp.0", "long_encoder.conv1.edge_in"),
    ("encoder.conv1.mlp.2", "long_encoder.conv1.edge_out"),
    ("encoder.conv1.lin.0", "long_encoder.conv1.node"),
    ("encoder.conv2.mlp.0", "long_encoder.conv2.edge_in"),
    ("encoder.conv2.mlp.2", "long_encoder.conv2.edge_out"),
    ("encoder.conv2.lin.0", "long_encoder.conv2.node"),
    ("encoder.conv3.mlp.0", "long_encoder.conv3.edge_in"),
    ("encoder.conv3.mlp.2", "long_encoder.conv3.edge_out"),
    ("encoder.conv3.lin", "long_encoder.conv3.node"),
    ("decoder.lin_1", "long_decoder.lin1"),
    ("decoder.bn_1_out", "long_decoder.bn1"),
    ("decoder.lin_2", "long_decoder.lin2"),
    ("decoder.bn_2_out", "long_decoder.bn2"),
    ("decoder.lin_3", "long_decoder.lin3"),
];

struct Source<'a> {
    tensors: &'a BTreeMap<String, RawTensor>,
    used: Vec<String>,
    device: Device,
}

impl Source<'_> {
    fn take(&mut self, key: &str, want: &[usize]) -> Result<Vec<f32>, ImportError> {
        let t = self
            .tensors
            .get(key)
            .ok_or_else(|| ImportError::Missing(key.into()))?;
        if t.shape != want {
            return Err(ImportError::Shape {
                key: key.into(),
                got: t.shape.clone(),
                want: want.to_vec(),
            });
        }
        self.used.push(key.into());
        Ok(t.values.clone())
    }

    fn vector(&mut self, key: &str, len: usize) -> Result<Tensor<1>, ImportError> {
        Ok(Tensor::from_data(
            TensorData::new(self.take(key, &[len])?, [len]),
            &self.device,
        ))
    }

    /// PyTorch stores Linear weights [out, in]; burn stores [in, out].
    fn linear(&mut self, prefix: &str, lin: &mut Linear) -> Result<(), ImportError> {
        let [d_in, d_out] = lin.weight.dims();
        let w = self.take(&format!("{prefix}.weight"), &[d_out, d_in])?;
        let w = Tensor::<2>::from_data(TensorData::new(w, [d_out, d_in]), &self.device).transpose();
        lin.weight = Param::from_tensor(w);
        let b = self.vector(&format!("{prefix}.bias"), d_out)?;
        lin.bias = Some(Param::from_tensor(b));
        Ok(())
    }

    fn batch_norm(&mut self, prefix: &str, bn: &mut BatchNorm) -> Result<(), ImportError> {
        let c = bn.gamma.dims()[0];
        bn.gamma = Param::from_tensor(self.vector(&format!("{prefix}.weight"), c)?);
        bn.beta = Param::from_tensor(self.vector(&format!("{prefix}.bias"), c)?);
        bn.running_mean = RunningState::new(self.vector(&format!("{prefix}.running_mean"), c)?);
        bn.running_var = RunningState::new(self.vector(&format!("{prefix}.running_var"), c)?);
        Ok(())
    }
}

/// Loads the StraightPCF VelocityModule weights (`vm.safetensors`) into the
/// LongModule of `model` (its E_L widths must be 32/64/256 and D_L 256/64).
pub fn import_straightpcf_long_module(
    mut model: HybridPf,
    bytes: &[u8],
    device: &Device,
) -> Result<HybridPf, ImportError> {
    let (tensors, _) = read_safetensors(bytes)?;
    let mut src = Source {
        tensors: &tensors,
        used: Vec::new(),
        device: device.clone(),
    };
    let enc = &mut model.long_encoder;
    for (i, conv) in [&mut enc.conv1, &mut enc.conv2, &mut enc.conv3]
        .into_iter()
        .enumerate()
    {
        let n = i + 1;
        src.linear(&format!("encoder.conv{n}.mlp.0"), &mut conv.edge_in)?;
        src.linear(&format!("encoder.conv{n}.mlp.2"), &mut conv.edge_out)?;
        let lin = if n == 3 {
            "encoder.conv3.lin".to_string()
        } else {
            format!("encoder.conv{n}.lin.0")
        };
        src.linear(&lin, &mut conv.node)?;
    }
    let dec = &mut model.long_decoder;
    src.linear("decoder.lin_1", &mut dec.lin1)?;
    src.batch_norm("decoder.bn_1_out", &mut dec.bn1)?;
    src.linear("decoder.lin_2", &mut dec.lin2)?;
    src.batch_norm("decoder.bn_2_out", &mut dec.bn2)?;
    src.linear("decoder.lin_3", &mut dec.lin3)?;
    let unused: Vec<String> = tensors
        .keys()
        .filter(|k| !src.used.contains(k) && !k.ends_with("num_batches_tracked"))
        .cloned()
        .collect();
    if !unused.is_empty() {
        return Err(ImportError::Unused(unused));
    }
    Ok(model)
}
